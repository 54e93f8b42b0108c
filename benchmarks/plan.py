"""Planning benchmark (issue 12): planned captures against random ones, the prediction against
calibrations of simulated captures, and the time to plan.

For each random scene (``plan.random_request``: either setup, image 640x480 to 1920x1080, random
intrinsics, hand-eye guess and point, start 0.4-1.0 m from the point, a box of 0.25-0.5 times that
distance, 25-40 deg of tilt, 20-50 px margin, 0.3-1 px noise) and N = 20 and 40:

1. the plan, and 20 random captures of N stations from the same candidate pool (the start, then
   N - 1 drawn without replacement, redrawn until the closed form's needs are met: 5 translations
   besides the start and 2 rotations); ratio = median over the random captures of the predicted
   total 1-sigma (``sqrt(tr C)`` of the rotation and of the translation block) / the plan's
   (target >= 3);
2. the prediction check: the planned capture simulated with noise at a truth 2 cm / 10 deg / 10 %
   (focal) away from the guess in random directions (``plan.perturbed_truth``), ``--draws`` noise
   draws each, calibrated with ``calibrate`` (robust default); RMS error / predicted 1-sigma =
   ``sqrt(mean(|err|^2 / tr C_pred))`` over all draws (target 0.8-1.2);
3. the time to plan (``plan.plan``: pool, selection, refinement, order, prediction; target < 10 s for 40);
4. robustness: ``--truths`` truths per plan with the hand-eye (10 deg, 2 cm), the focal length
   (10 %) and the start distance (10 %) all off at once, in random directions: the (station,
   truth) pairs whose point leaves the margin (target: none);
5. diagnostics: the ratio of the selection from the pool alone (``refine=False``), and its
   criterion over the convex-relaxation lower bound of every capture of N pool stations (robot
   noise left out of the bound's model: the random scenes have none).

Usage: ``python benchmarks/plan.py [--scenes 24] [--draws 3] [--seed 0]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fg_handeye import plan as P  # noqa: E402
from fg_handeye.calibrate import calibrate  # noqa: E402
from fg_handeye.closed_form import MIN_ROTATIONS, MIN_TRANSLATIONS  # noqa: E402
from fg_handeye.errors import HandEyeError  # noqa: E402
from fg_handeye.dataset import moving_frame  # noqa: E402
from fg_handeye.geometry import pose_error, project_point  # noqa: E402
from fg_handeye.simulate import observe  # noqa: E402


def random_captures(req: P.PlanRequest, pool: P.Pool, guess: P.Guess, n: int, k: int,
                    rng: np.random.Generator) -> list[P.Prediction]:
    out: list[P.Prediction] = []
    tries = 0
    while len(out) < k and tries < 50 * k:
        tries += 1
        idx = np.r_[0, 1 + rng.choice(len(pool.base_T_flange) - 1, n - 1, replace=False)]
        n_t = int(pool.is_translation[idx[1:]].sum())
        if n_t < MIN_TRANSLATIONS or n - 1 - n_t < MIN_ROTATIONS:
            continue
        try:
            out.append(P.predict_capture(P.plan_model(req, pool.base_T_flange[idx]), guess))
        except HandEyeError:
            continue
    return out


def relaxation_bound(A: np.ndarray, w: np.ndarray, n: int, iterations: int = 300) -> float:
    """Lower bound of ``tr(W C)`` over every capture of ``n`` pool stations (the start included):
    the convex relaxation (weights in [0, 1] summing to n) solved by Frank-Wolfe."""
    infos = np.einsum("nji,njk->nik", A, A)
    c = len(A)
    x = np.full(c, (n - 1) / (c - 1))
    x[0] = 1.0
    for it in range(iterations):
        Pm = np.linalg.inv(np.einsum("n,nij->ij", x, infos))
        grad = -np.einsum("nij,ji->n", infos, (Pm * w) @ Pm)
        s = np.zeros(c)
        s[0] = 1.0
        s[1 + np.argsort(grad[1:])[:n - 1]] = 1.0
        x += 2.0 / (it + 3) * (s - x)
    return float(w @ np.diag(np.linalg.inv(np.einsum("n,nij->ij", x, infos))))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=24)
    ap.add_argument("--draws", type=int, default=3, help="noise draws per planned capture")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--truths", type=int, default=40, help="perturbed truths per plan for the robustness check")
    args = ap.parse_args(argv)
    t_all = time.perf_counter()
    print(f"fg_handeye planning benchmark: {args.scenes} random scenes (seed {args.seed}), N = 20 and 40")
    print(f"{'N':>3} {'scene':>5} {'setup':<11} {'plan s':>6} {'cand':>5} {'n_t':>3} {'rot deg':>8} "
          f"{'tra mm':>7} {'ratio rot':>9} {'ratio tra':>9}  {'pool only: rot':>14} {'tra':>5} {'/bound':>6}")
    rows: dict[int, list[tuple[float, ...]]] = {20: [], 40: []}
    checks: dict[int, list[tuple[float, float]]] = {20: [], 40: []}
    bounds: dict[int, list[tuple[float, float]]] = {20: [], 40: []}
    robust: dict[int, list[tuple[int, int, int, float]]] = {20: [], 40: []}
    failed: list[str] = []
    for n in (20, 40):
        for s in range(args.scenes):
            rng = np.random.default_rng([args.seed, s])
            req = P.random_request(rng, stations=n)
            t0 = time.perf_counter()
            plan = P.plan(req, seed=s)
            t_plan = time.perf_counter() - t0
            pred = plan.prediction
            guess, pool = P.request_pool(req, seed=s)
            rand = random_captures(req, pool, guess, n, 20, rng)
            r_rot = float(np.median([q.sigma_rotation_deg() for q in rand])) / pred.sigma_rotation_deg()
            r_tra = float(np.median([q.sigma_translation_mm() for q in rand])) / pred.sigma_translation_mm()
            # the selection alone (no refinement), and how close it is to the best any pool capture can do
            sel = P.plan(req, seed=s, refine=False).prediction
            s_rot = float(np.median([q.sigma_rotation_deg() for q in rand])) / sel.sigma_rotation_deg()
            s_tra = float(np.median([q.sigma_translation_mm() for q in rand])) / sel.sigma_translation_mm()
            w = P.criterion_weights(req.point_distance_m)
            A = P.station_information(req.setup, pool.base_T_flange, guess, req.pixel_sigma, None)
            gap = float(w @ np.diag(sel.covariance)) / relaxation_bound(A, w, n)
            rows[n].append((r_rot, r_tra, t_plan, s_rot, s_tra, gap))
            n_t = sum(st.motion == "translation" for st in plan.dataset.stations)
            print(f"{n:>3} {s:>5} {req.setup.value:<11} {t_plan:>6.2f} {plan.pool['candidates']:>5} {n_t:>3} "
                  f"{pred.sigma_rotation_deg():>8.3f} {pred.sigma_translation_mm():>7.2f} {r_rot:>9.2f} {r_tra:>9.2f}  "
                  f"{s_rot:>14.2f} {s_tra:>5.2f} {gap:>6.3f}", flush=True)
            # robustness: truths with the hand-eye, focal length and start distance all off at once
            T_plan = moving_frame(req.setup, plan.dataset.base_T_flange())
            w_img, h_img = req.image_size
            for _ in range(args.truths):
                t = P.perturbed_truth(req, rng)
                d = req.point_distance_m * (1 + P.ROUGH_DISTANCE * rng.choice([-1.0, 1.0]))
                w_p = P.guess_point(req.setup, req.base_T_flange_start, t.m_T_camera, t.intrinsics, req.point_pixel, d)
                uv, z = project_point(T_plan, t.m_T_camera, t.intrinsics.vector(), w_p)
                inner = np.minimum.reduce([uv[:, 0], uv[:, 1], w_img - 1 - uv[:, 0], h_img - 1 - uv[:, 1]])
                robust[n].append((int(((z <= 0) | (inner < req.margin_px)).sum()), int(((z <= 0) | (inner < 0)).sum()),
                                  len(z), float(np.min(inner - req.margin_px))))
            truth = P.perturbed_truth(req, rng)
            C_rot, C_tra = np.trace(pred.block("rotation")), np.trace(pred.block("translation"))
            crb = P.predict_capture(plan.dataset, truth)      # the Cramer-Rao bound at the truth
            bounds[n].append((np.sqrt(np.trace(crb.block("rotation")) / C_rot),
                              np.sqrt(np.trace(crb.block("translation")) / C_tra)))
            for d in range(args.draws):
                ds, _ = observe(setup=req.setup, base_T_flange=plan.dataset.base_T_flange(),
                                m_T_camera=truth.m_T_camera, intrinsics=truth.intrinsics, w_p_point=truth.w_p_point,
                                image_size=req.image_size, sigma_px=req.pixel_sigma, robot_sigma=req.robot_sigma,
                                rng=rng, ids=[st.id for st in plan.dataset.stations],
                                motions=[st.motion for st in plan.dataset.stations])
                try:
                    cal = calibrate(ds)
                except HandEyeError as e:
                    failed.append(f"N={n} scene {s} draw {d}: {e}")
                    continue
                xi = pose_error(cal.m_T_camera, truth.m_T_camera)
                checks[n].append((float(xi[:3] @ xi[:3] / C_rot), float(xi[3:] @ xi[3:] / C_tra), s, cal.n_used))
    print()
    met = True
    for n in (20, 40):
        a = np.array(rows[n])
        c = np.array(checks[n])
        rms = np.sqrt(c[:, :2].mean(axis=0))
        print(f"N = {n}: ratio random/planned predicted 1-sigma over {len(a)} scenes (target >= 3):")
        print(f"  rotation    median {np.median(a[:, 0]):.2f}  min {a[:, 0].min():.2f}  max {a[:, 0].max():.2f}  "
              f"scenes >= 3: {int((a[:, 0] >= 3).sum())}/{len(a)}")
        print(f"  translation median {np.median(a[:, 1]):.2f}  min {a[:, 1].min():.2f}  max {a[:, 1].max():.2f}  "
              f"scenes >= 3: {int((a[:, 1] >= 3).sum())}/{len(a)}")
        print(f"  prediction check ({len(c)} calibrations of simulated planned captures, truth 2 cm / 10 deg / 10 % "
              f"off the guess): RMS error / predicted 1-sigma rotation {rms[0]:.3f}, translation {rms[1]:.3f} "
              f"(target 0.8-1.2)")
        worst = c[np.argsort(-c[:, 1])[:3]]
        print("  largest translation errors / predicted 1-sigma: " + ", ".join(
            f"{np.sqrt(w[1]):.2f} (scene {int(w[2])}, {int(w[3])}/{n} stations used)" for w in worst)
            + f"; stations rejected as outliers in {int((c[:, 3] < n).sum())} of {len(c)} calibrations")
        b = np.array(bounds[n])
        print(f"  the Cramer-Rao bound at the truth / the prediction at the guess (1-sigma, median over scenes): "
              f"rotation {np.median(b[:, 0]):.3f}, translation {np.median(b[:, 1]):.3f}")
        print(f"  selection from the pool alone (no refinement): ratio rotation median {np.median(a[:, 3]):.2f}, "
              f"translation {np.median(a[:, 4]):.2f}; its criterion / the convex-relaxation bound over the pool: "
              f"median {np.median(a[:, 5]):.3f}, max {a[:, 5].max():.3f}")
        rb = np.array(robust[n])
        print(f"  robustness: {int(rb[:, 2].sum())} (station, truth) pairs, truths 10 deg / 2 cm / 10 % focal / 10 % "
              f"distance off the guess at once: margin lost in {int(rb[:, 0].sum())}, point out of the image in "
              f"{int(rb[:, 1].sum())}; closest to the margin: {rb[:, 3].min():+.1f} px")
        met &= bool(rb[:, 0].sum() == 0)
        print(f"  time to plan: median {np.median(a[:, 2]):.2f} s, max {a[:, 2].max():.2f} s (target < 10 s at N = 40)")
        met &= bool(np.median(a[:, 0]) >= 3 and np.median(a[:, 1]) >= 3 and np.all((rms > 0.8) & (rms < 1.2)))
        met &= n != 40 or bool(a[:, 2].max() < 10)
    for f in failed:
        print(f"calibration failed: {f}")
    print(f"total {time.perf_counter() - t_all:.1f} s; " + ("targets met" if met and not failed else "targets NOT met"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
