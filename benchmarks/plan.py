"""Planning benchmark (issue 12): planned captures against random ones, the prediction against
calibrations of simulated captures, the robustness to a rough guess, and the time to plan.

For each random scene (``plan.random_request``: either setup, image 640x480 to 1920x1080, random
intrinsics, hand-eye guess and point, start 0.4-1.0 m from the point, a box of 0.25-0.5 times that
distance, 25-40 deg of tilt, 20-50 px margin, 0.3-1 px noise) and N = 20 and 40, pinhole scenes
first, then (``--lens-scenes``) the same kind of scenes through a strong lens (plumb_bob, k1 = -0.3,
held fixed: the request's ``camera.distortion``):

1. the plan, and 20 random captures of N stations from the same candidate pool (the start, then
   N - 1 drawn without replacement, redrawn until the closed form's needs are met: 5 translations
   besides the start and 2 rotations); ratio = median over the random captures of the predicted
   total 1-sigma (``sqrt(tr C)`` of the rotation and of the translation block) / the plan's
   (target >= 3);
2. the prediction check: the planned capture simulated with noise (through the lens) at a truth
   2 cm / 10 deg / 10 % (focal) away from the guess in random directions (``plan.perturbed_truth``),
   ``--draws`` noise draws each, calibrated with ``calibrate`` (robust default); RMS error /
   predicted 1-sigma = ``sqrt(mean(|err|^2 / tr C_pred))`` over all draws (target 0.8-1.2);
3. the time to plan (``plan.plan``: pool, selection, refinement, order, prediction; target < 10 s for 40);
4. robustness: ``--truths`` truths per plan with the hand-eye (10 deg, 2 cm), the focal length
   (10 %) and the start distance (10 %) all off at once, in random directions: the (station,
   truth) pairs whose point leaves the margin (target: none); and the adversarial truths: for
   each planned station and side of the view, the worst truth of that set found by a
   conditional-gradient ascent on the exact projection (10 steps from the first-order
   maximiser, and 6 steps from each of 6 random starts): the (station, side) pairs whose point
   it moves out of the margin (target: none);
5. diagnostics: the ratio of the selection from the pool alone (``refine=False``), and the
   distance criterion's selection's criterion over the convex-relaxation lower bound of every
   capture of N pool stations (``/bound``, whatever ``--criterion`` is: a check of the selection
   method; robot noise left out of the bound's model: the random scenes have none; pinhole
   scenes only); the
   closed form's start from the plan's translations alone (``cf deg``: its hand-eye rotation
   1-sigma, predicted at the guess: a capture whose closed form is this poorly determined may
   not calibrate from noisy pixels).

6. issue 22 (``--hidden N``, first): N scenes drawn like the issue's hidden ones, the plans against
   an operator who keeps the point in view under the true camera, the one-shot plan (the robust
   view from ``guess_sigma``), the worst case, a naive greedy, the 2- and 3-phase captures
   (``benchmarks/plan_operator.py``, whose docstring says how each is made and measured).

Usage: ``python benchmarks/plan.py [--hidden 12] [--scenes 24] [--lens-scenes 8] [--draws 3] [--seed 0]
[--criterion minimax|distance|balanced]`` (the plans' criterion, ``plan.plan``'s default)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fg_handeye import plan as P  # noqa: E402
from fg_handeye.solve.pipeline import calibrate  # noqa: E402
from fg_handeye.core.camera import make_lens  # noqa: E402
from fg_handeye.solve.closed_form import MIN_ROTATIONS, MIN_TRANSLATIONS  # noqa: E402
from fg_handeye.io.dataset import moving_frame  # noqa: E402
from fg_handeye.errors import HandEyeError  # noqa: E402
from fg_handeye.core.geometry import pose_error  # noqa: E402
from fg_handeye.plan import view as V  # noqa: E402

#: the lens of the lens scenes (issue 12's check): strong barrel distortion, held fixed
STRONG_LENS = make_lens("plumb_bob", [-0.3, 0.0, 0.0, 0.0, 0.0])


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


def closed_form_sigma(req: P.PlanRequest, plan: P.Plan) -> float:
    """The closed form's step 1 from the plan's translations alone (pinhole, at the guess): the
    predicted 1-sigma of the hand-eye rotation [deg] (the hand-eye translation only shifts the
    point there: held)."""
    T = plan.dataset.base_T_flange()
    is_t = np.array([st.motion == "translation" for st in plan.dataset.stations])
    A = P.station_information(req.setup, T[is_t], plan.guess, req.pixel_sigma, None)
    keep = np.r_[0:3, 6:14]
    C = np.linalg.inv(np.einsum("nji,njk->ik", A[:, :, keep], A[:, :, keep]))
    return float(np.degrees(np.sqrt(np.trace(C[:3, :3]))))


def coordinates(req: P.PlanRequest, w_T_m: np.ndarray, truth: P.Guess) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The point's pixel (through the truth's lens), depth and normalised radius at the stations."""
    return P.pixels(w_T_m, truth.m_T_camera, truth.intrinsics.vector(), truth.w_p_point, truth.lens)


def adversarial(req: P.PlanRequest, w_T_m: np.ndarray, guess: P.Guess, rng: np.random.Generator) -> tuple[int, int, float]:
    """(pairs lost, pairs, smallest slack [px or normalised]) of the stations' sides of the view
    under the worst truth of the rough set the search finds (module docstring, item 4)."""
    T0, uv0, d0 = req.base_T_flange_start, req.point_pixel, req.point_distance_m
    sc = P.perturbed_scenes(req.setup, T0, guess, uv0, d0, P.Roughness())
    J = V.jacobian(w_T_m, guess, sc)
    uv, z, r = coordinates(req, w_T_m, guess)
    f = np.column_stack([uv, z, r])
    w, h = req.image_size
    m = req.margin_px
    limits = {(0, -1.0): m, (0, 1.0): w - 1 - m, (1, -1.0): m, (1, 1.0): h - 1 - m,
              (2, -1.0): V.MIN_DEPTH_FRACTION * d0, (3, 1.0): P.radius_limit(guess.lens)}
    lost, pairs, slack_min = 0, 0, np.inf
    for side, lim in limits.items():
        if not np.isfinite(lim):
            continue
        sd = np.tile(side, (len(w_T_m), 1))
        best, _ = V.worst_case(req.setup, w_T_m, guess, T0, uv0, d0, sd, J=J, iterations=10)
        for _ in range(6):
            th0 = rng.uniform(-1, 1, size=(len(w_T_m), 8)) * P.Roughness().sizes()
            b2, _ = V.worst_case(req.setup, w_T_m, guess, T0, uv0, d0, sd, theta0=th0, iterations=6)
            best = np.fmax(best, b2)
        slack = side[1] * (lim - f[:, side[0]]) - best
        lost += int((slack < 0).sum())
        pairs += len(slack)
        if side[0] < 2:
            slack_min = min(slack_min, float(slack.min()))
    return lost, pairs, slack_min


def run(label: str, scenes: int, args: argparse.Namespace, lens=None) -> bool:  # noqa: ANN001
    print(f"\n{label}: {scenes} random scenes (seed {args.seed}), N = 20 and 40")
    print(f"{'N':>3} {'scene':>5} {'setup':<11} {'plan s':>6} {'cand':>5} {'n_t':>3} {'rot deg':>8} "
          f"{'tra mm':>7} {'ratio rot':>9} {'ratio tra':>9}  {'pool only: rot':>14} {'tra':>5} {'/bound':>6} {'cf deg':>6}")
    rows: dict[int, list[tuple[float, ...]]] = {20: [], 40: []}
    checks: dict[int, list[tuple[float, float, int, int]]] = {20: [], 40: []}
    bounds: dict[int, list[tuple[float, float]]] = {20: [], 40: []}
    robust: dict[int, list[tuple[int, int, int, float]]] = {20: [], 40: []}
    adv: dict[int, list[tuple[int, int, float]]] = {20: [], 40: []}
    failed: list[str] = []
    for n in (20, 40):
        for s in range(scenes):
            rng = np.random.default_rng([args.seed, s] if lens is None else [args.seed, 1000 + s])
            req = P.random_request(rng, stations=n, lens=lens)
            t0 = time.perf_counter()
            plan = P.plan(req, seed=s, criterion=args.criterion)
            t_plan = time.perf_counter() - t0
            pred = plan.prediction
            guess, pool = P.request_pool(req, seed=s)
            rand = random_captures(req, pool, guess, n, 20, rng)
            r_rot = float(np.median([q.sigma_rotation_deg() for q in rand])) / pred.sigma_rotation_deg()
            r_tra = float(np.median([q.sigma_translation_mm() for q in rand])) / pred.sigma_translation_mm()
            # the selection alone (no refinement), and how close it is to the best any pool capture can do
            sel = P.plan(req, seed=s, refine=False, criterion=args.criterion).prediction
            s_rot = float(np.median([q.sigma_rotation_deg() for q in rand])) / sel.sigma_rotation_deg()
            s_tra = float(np.median([q.sigma_translation_mm() for q in rand])) / sel.sigma_translation_mm()
            gap = np.nan
            if lens is None:     # the selection method against its bound: the distance criterion's selection
                sel_d = sel if args.criterion == "distance" else P.plan(req, seed=s, refine=False,
                                                                         criterion="distance").prediction
                w = P.criterion_weights(req.point_distance_m)
                A = P.station_information(req.setup, pool.base_T_flange, guess, req.pixel_sigma, None)
                gap = float(w @ np.diag(sel_d.covariance)) / relaxation_bound(A, w, n)
            rows[n].append((r_rot, r_tra, t_plan, s_rot, s_tra, gap, pred.sigma_rotation_deg(),
                            pred.sigma_translation_mm(), closed_form_sigma(req, plan)))
            n_t = sum(st.motion == "translation" for st in plan.dataset.stations)
            print(f"{n:>3} {s:>5} {req.setup.value:<11} {t_plan:>6.2f} {plan.pool['candidates']:>5} {n_t:>3} "
                  f"{pred.sigma_rotation_deg():>8.3f} {pred.sigma_translation_mm():>7.2f} {r_rot:>9.2f} {r_tra:>9.2f}  "
                  f"{s_rot:>14.2f} {s_tra:>5.2f} {gap:>6.3f} {rows[n][-1][8]:>6.2f}", flush=True)
            # robustness: truths with the hand-eye, focal length and start distance all off at once
            T_plan = moving_frame(req.setup, plan.dataset.base_T_flange())
            w_img, h_img = req.image_size
            r_lim = P.radius_limit(lens)
            for _ in range(args.truths):
                t = P.perturbed_truth(req, rng)
                d = req.point_distance_m * (1 + P.ROUGH_DISTANCE * rng.choice([-1.0, 1.0]))
                w_p = P.guess_point(req.setup, req.base_T_flange_start, t.m_T_camera, t.intrinsics, req.point_pixel, d,
                                    lens)
                uv, z, rr = P.pixels(T_plan, t.m_T_camera, t.intrinsics.vector(), w_p, lens)
                inner = np.minimum.reduce([uv[:, 0], uv[:, 1], w_img - 1 - uv[:, 0], h_img - 1 - uv[:, 1]])
                beyond = rr >= r_lim if lens is not None else np.zeros(len(z), bool)
                robust[n].append((int(((z <= 0) | (inner < req.margin_px) | beyond).sum()),
                                  int(((z <= 0) | (inner < 0) | beyond).sum()), len(z),
                                  float(np.min(inner - req.margin_px))))
            adv[n].append(adversarial(req, T_plan, guess, np.random.default_rng([args.seed, s, n])))
            truth = P.perturbed_truth(req, rng)
            C_rot, C_tra = np.trace(pred.block("rotation")), np.trace(pred.block("translation"))
            crb = P.predict_capture(plan.dataset, truth)      # the Cramer-Rao bound at the truth
            bounds[n].append((np.sqrt(np.trace(crb.block("rotation")) / C_rot),
                              np.sqrt(np.trace(crb.block("translation")) / C_tra)))
            for d in range(args.draws):
                ds = P.observe_plan(plan.dataset, truth, rng, pixel_sigma=req.pixel_sigma, robot_sigma=req.robot_sigma)
                try:
                    cal = calibrate(ds)
                except HandEyeError as e:
                    failed.append(f"{label} N={n} scene {s} draw {d}: {e}")
                    continue
                xi = pose_error(cal.m_T_camera, truth.m_T_camera)
                checks[n].append((float(xi[:3] @ xi[:3] / C_rot), float(xi[3:] @ xi[3:] / C_tra), s, cal.n_used))
    print()
    met = True
    for n in (20, 40):
        a = np.array(rows[n])
        c = np.array(checks[n])
        rms = np.sqrt(c[:, :2].mean(axis=0))
        print(f"{label}, N = {n}: ratio random/planned predicted 1-sigma over {len(a)} scenes (target >= 3):")
        print(f"  rotation    median {np.median(a[:, 0]):.2f}  min {a[:, 0].min():.2f}  max {a[:, 0].max():.2f}  "
              f"scenes >= 3: {int((a[:, 0] >= 3).sum())}/{len(a)}")
        print(f"  translation median {np.median(a[:, 1]):.2f}  min {a[:, 1].min():.2f}  max {a[:, 1].max():.2f}  "
              f"scenes >= 3: {int((a[:, 1] >= 3).sum())}/{len(a)}")
        print(f"  the plans' predicted 1-sigma: rotation median {np.median(a[:, 6]):.3f} deg, translation median "
              f"{np.median(a[:, 7]):.2f} mm; the closed form's start from their translations alone: hand-eye "
              f"rotation 1-sigma median {np.median(a[:, 8]):.2f} deg, max {a[:, 8].max():.2f} deg")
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
        gap = (f"; its criterion / the convex-relaxation bound over the pool: median {np.nanmedian(a[:, 5]):.3f}, "
               f"max {np.nanmax(a[:, 5]):.3f}") if lens is None else ""
        print(f"  selection from the pool alone (no refinement): ratio rotation median {np.median(a[:, 3]):.2f}, "
              f"translation {np.median(a[:, 4]):.2f}{gap}")
        rb = np.array(robust[n])
        lens_txt = " or beyond the lens' monotonic radius" if lens is not None else ""
        print(f"  robustness: {int(rb[:, 2].sum())} (station, truth) pairs, truths 10 deg / 2 cm / 10 % focal / 10 % "
              f"distance off the guess at once: margin lost in {int(rb[:, 0].sum())}, point out of the image"
              f"{lens_txt} in {int(rb[:, 1].sum())}; closest to the margin: {rb[:, 3].min():+.1f} px")
        ad = np.array(adv[n])
        print(f"  adversarial truths: {int(ad[:, 1].sum())} (station, side) pairs, margin lost in {int(ad[:, 0].sum())}; "
              f"closest to the margin: {ad[:, 2].min():+.2f} px")
        met &= bool(rb[:, 0].sum() == 0 and ad[:, 0].sum() == 0)
        print(f"  time to plan: median {np.median(a[:, 2]):.2f} s, max {a[:, 2].max():.2f} s (target < 10 s at N = 40)")
        met &= bool(np.median(a[:, 0]) >= 3 and np.median(a[:, 1]) >= 3 and np.all((rms > 0.8) & (rms < 1.2)))
        met &= n != 40 or bool(a[:, 2].max() < 10)
    for f in failed:
        print(f"calibration failed: {f}")
    return met and not failed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=24)
    ap.add_argument("--lens-scenes", type=int, default=8, help="scenes through the strong lens (0: none)")
    ap.add_argument("--draws", type=int, default=3, help="noise draws per planned capture")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--truths", type=int, default=40, help="perturbed truths per plan for the robustness check")
    ap.add_argument("--criterion", choices=P.CRITERIA, default="minimax", help="the plans' design criterion")
    ap.add_argument("--hidden", type=int, default=12, help="issue 22's hidden-like scenes against the operator "
                    "(0: none; benchmarks/plan_operator.py)")
    ap.add_argument("--hidden-draws", type=int, default=2, help="noisy captures per plan there")
    args = ap.parse_args(argv)
    t_all = time.perf_counter()
    print(f"fg_handeye planning benchmark (criterion: {args.criterion})")
    met = True
    if args.hidden:
        from plan_operator import run_hidden

        met &= run_hidden(args.hidden, args.seed, args.hidden_draws, None, [])
    met &= run("pinhole", args.scenes, args) if args.scenes else True
    if args.lens_scenes:
        met &= run("lens plumb_bob k1 -0.3 (held fixed)", args.lens_scenes, args, STRONG_LENS)
    print(f"total {time.perf_counter() - t_all:.1f} s; " + ("targets met" if met else "targets NOT met"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
