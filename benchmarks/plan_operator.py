"""Planning against an operator (issue 22), on scenes drawn like the issue's hidden ones.

Each scene (``plan.hidden_like_request``: eye-in-hand, a 0.6 x 0.6 x 0.45 m box about the start,
35 deg of tilt, a 40 px margin, random intrinsics, image, hand-eye and point as in issue 12's
scenes) has a truth DRAWN about the guess as its ``guess_sigma`` states (``plan.drawn_truth``:
hand-eye rotation and translation Gaussian per axis, 10 / sqrt(3) deg and 20 / sqrt(3) mm, i.e.
10 deg and 2 cm RMS; focal length 8 %; start distance 5 %). For N = 20 and 40 stations:

- the operator (the baseline): 20 captures of the start plus N - 1 stations, half pure
  translations (the start orientation), half tilted (a random axis, 5 deg to the largest tilt),
  the flange uniform in the box, each station kept only where the TRUE camera sees the point
  inside the margin (rejection sampling); the median over the 20 of the Cramer-Rao bound at the
  truth (1-sigma, sqrt of the trace of the hand-eye rotation / translation block);
- ``one-shot``: ``plan.plan`` of the request with its ``guess_sigma`` (the robust view: the
  ellipsoid of ``view.VIEW_Z`` sigmas, or ``--view-z``); ``worst``: the same request without
  ``guess_sigma`` (the worst case of 10 deg / 2 cm / 10 % / 10 %, the default before); ``naive``:
  a greedy selection (greedy + exchange, balanced criterion, no refinement, the closed form's
  needs kept) from a pool kept in view by 1.5 x the margin under the guess alone;
- ``2-phase``: the smallest plan (10 stations) captured at the truth (simulated, noisy) and
  calibrated, then ``plan.plan_additions`` (``plan --add``) of the rest from that result, with
  the request's workspace; ``3-phase`` (``--phases``): the same with a calibration in between
  at each listed station count;
- for each: the bound at the truth of the stations whose point the true camera sees (in the
  image; lost ones are counted and dropped), its ratio to the operator's median (rotation,
  translation; higher is better), the stations lost (out of the image) and those out of the
  margin under the true camera, and the planning time (the one-shot plan; the phases' plans
  summed);
- the prediction check: ``--draws`` noisy captures of the one-shot plan and of the final 2-phase
  capture at the truth, calibrated with ``calibrate``; ``sqrt(mean(|err|^2 / tr C_pred))`` per
  block, the prediction being the plan's (at the guess; for the 2-phase, at the first phase's
  calibration).

Usage: ``python benchmarks/plan_operator.py [--scenes 12] [--seed 0] [--draws 2] [--view-z Z]
[--phases 10,20] [--no-compare]`` (``benchmarks/plan.py --hidden N`` runs the same).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fg_handeye import plan as P  # noqa: E402
from fg_handeye.solve.pipeline import calibrate  # noqa: E402
from fg_handeye.io.dataset import Dataset, moving_frame  # noqa: E402
from fg_handeye.errors import HandEyeError  # noqa: E402
from fg_handeye.core.geometry import exp_so3_many, pose_error  # noqa: E402

OPERATOR_CAPTURES = 20
FIRST_PHASE = P.MIN_PLAN_STATIONS


def view_at(req: P.PlanRequest, b_T_f: np.ndarray, truth: P.Guess) -> tuple[np.ndarray, np.ndarray]:
    """(seen: in the image and in front, inside: within the margin) under the true camera."""
    uv, z, _ = P.pixels(moving_frame(req.setup, b_T_f), truth.m_T_camera, truth.intrinsics.vector(),
                        truth.w_p_point, truth.lens)
    w, h = req.image_size
    with np.errstate(invalid="ignore"):
        inner = np.minimum.reduce([uv[:, 0], uv[:, 1], w - 1 - uv[:, 0], h - 1 - uv[:, 1]])
        seen = (z > 0) & (inner >= -0.5)
        inside = (z > 0) & (inner >= req.margin_px)
    return seen, inside


def bound(req: P.PlanRequest, b_T_f: np.ndarray, truth: P.Guess) -> tuple[float, float]:
    """The Cramer-Rao bound at the truth (1-sigma rotation deg, translation mm) of a capture."""
    pred = P.predict_capture(P.plan_model(req, b_T_f), truth)
    return pred.sigma_rotation_deg(), pred.sigma_translation_mm()


def operator(req: P.PlanRequest, truth: P.Guess, n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """The operator's captures: the start, then (n - 1) stations, half pure translations, half
    tilted, the flange uniform in the box, kept where the true camera sees the point inside the
    margin."""
    ws, T0 = req.workspace, req.base_T_flange_start
    n_t = (n - 1) // 2
    out = []

    def draw(k: int, tilted: bool) -> np.ndarray:
        got: list[np.ndarray] = []
        for _ in range(400):
            if sum(len(g) for g in got) >= k:
                break
            m = 4000
            T = np.tile(T0, (m, 1, 1))
            T[:, :3, 3] = rng.uniform(ws.box_min, ws.box_max, size=(m, 3))
            if tilted:
                axis = rng.normal(size=(m, 3))
                axis /= np.linalg.norm(axis, axis=1, keepdims=True)
                ang = rng.uniform(P.MIN_TILT_RAD, ws.max_tilt_rad, m)
                T[:, :3, :3] = np.einsum("ij,njk->nik", T0[:3, :3], exp_so3_many(axis * ang[:, None]))
            _, inside = view_at(req, T, truth)
            got.append(T[inside])
        T = np.concatenate(got)
        if len(T) < k:
            raise RuntimeError(f"the operator found only {len(T)} of {k} stations")
        return T[:k]

    for _ in range(OPERATOR_CAPTURES):
        out.append(np.concatenate([T0[None], draw(n_t, False), draw(n - 1 - n_t, True)]))
    return out


def naive_greedy(req: P.PlanRequest, guess: P.Guess, seed: int) -> np.ndarray:
    """A greedy selection from a pool kept in view by 1.5 x the margin under the guess alone."""
    pool = P.candidate_pool(req.setup, guess, req.image_size, req.workspace, 1.5 * req.margin_px,
                            req.base_T_flange_start, req.point_pixel, req.point_distance_m,
                            np.random.default_rng(seed), rough=P.Roughness(rotation_rad=0.0, translation_m=0.0,
                                                                           focal=0.0, distance=0.0))
    A = P.station_information(req.setup, pool.base_T_flange, guess, req.pixel_sigma, None)
    p = A.shape[2]
    prior = np.zeros((p, p))
    w = P.balanced_weights(A, req.stations, prior)
    reg = P.regulariser(guess, req.image_size, req.point_distance_m, P.camera_setup(P.plan_model(req)).layout)
    chosen = P.select(A, pool.is_translation, req.stations, prior=prior, weights=w, regulariser=reg)
    return pool.base_T_flange[chosen]


def observed(ds: Dataset, truth: P.Guess, req: P.PlanRequest, rng: np.random.Generator) -> Dataset:
    return P.observe_plan(ds, truth, rng, pixel_sigma=req.pixel_sigma, robot_sigma=req.robot_sigma)


def error_ratio(cal, truth: P.Guess, pred: P.Prediction) -> tuple[float, float]:  # noqa: ANN001
    """|err|^2 / tr C_pred of the hand-eye rotation and translation."""
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    return (float(xi[:3] @ xi[:3] / np.trace(pred.block("rotation"))),
            float(xi[3:] @ xi[3:] / np.trace(pred.block("translation"))))


def phased(req: P.PlanRequest, truth: P.Guess, counts: list[int], seed: int,
           rng: np.random.Generator, view_z: float | None) -> dict:
    """The capture in phases: the smallest plan, calibrated at the truth (simulated), then
    ``plan --add`` to each count in ``counts`` (the last is the total), calibrating in between.
    Returns the per-phase bounds at the truth, the stations lost, the time, the final capture
    (observed) and its prediction."""
    t0 = time.perf_counter()
    first = P.plan(replace(req, stations=FIRST_PHASE), seed=seed, view_z=view_z)
    t_plan = time.perf_counter() - t0
    ds = observed(first.dataset, truth, req, rng)
    lost = int(sum(s.uv_px is None for s in ds.stations))
    phases = [(FIRST_PHASE, *bound(req, ds.base_T_flange()[[s.uv_px is not None for s in ds.stations]], truth))]
    pred = first.prediction
    for count in counts:
        cal = calibrate(ds)
        t0 = time.perf_counter()
        add = P.plan_additions(ds, cal, count - len(ds.stations), request=req, seed=seed, view_z=view_z)
        t_plan += time.perf_counter() - t0
        new = observed(add.dataset, truth, req, rng)
        lost += int(sum(s.uv_px is None for s in new.stations))
        ds = replace(ds, stations=ds.stations + new.stations)
        seen = np.array([s.uv_px is not None for s in ds.stations])
        phases.append((count, *bound(req, ds.base_T_flange()[seen], truth)))
        pred = add.prediction
    return {"phases": phases, "lost": lost, "time": t_plan, "dataset": ds, "prediction": pred}


def run_hidden(scenes: int, seed: int, draws: int, view_z: float | None, extra: list[int],
               compare: bool = True) -> bool:
    z_txt = f"{view_z:g}" if view_z is not None else f"{P.VIEW_Z:g} (view.VIEW_Z)"
    print(f"\nissue 22: {scenes} hidden-like scenes (seed {seed}), eye-in-hand, box 0.6 x 0.6 x 0.45 m, tilt 35 deg, "
          f"margin 40 px, guess errors drawn (10 deg / 2 cm RMS, 8 % focal, 5 % distance); robust view z = {z_txt}")
    print("ratio = the operator's median bound at the truth / the capture's (rotation/translation); "
          "lost = stations out of the image under the true camera (margin: out of the margin)")
    head = (f"{'N':>3} {'sc':>2} {'f px':>5} {'d0':>4} {'one-shot':>11} {'lost':>4} {'marg':>4} {'s':>5}  "
            + (f"{'worst-case':>11} {'lost':>4}  {'naive':>11} {'lost':>4}  " if compare else "")
            + f"{'2-phase':>11} {'lost':>4} {'s':>5}  {'3-phase':>11} {'lost':>4}  phases (stations: rot/tra ratio)")
    print(head)
    res: dict[int, dict[str, list]] = {}
    checks: dict[str, list[tuple[float, float]]] = {"one-shot": [], "2-phase": []}
    fails: list[str] = []
    for n in (20, 40):
        rows = res.setdefault(n, {k: [] for k in ("one", "worst", "naive", "two", "three", "t_one", "t_two",
                                                   "lost_one", "lost_worst", "lost_naive", "lost_two",
                                                   "lost_three", "margin_one")})
        for s in range(scenes):
            rng = np.random.default_rng([seed, 22, s])   # the same scene at N = 20 and 40
            req = replace(P.hidden_like_request(rng, 20), stations=n)
            truth = P.drawn_truth(req, rng)
            rng_n = np.random.default_rng([seed, 22, s, n])
            ops = [bound(req, T, truth) for T in operator(req, truth, n, rng_n)]
            op = np.median(np.array(ops), axis=0)

            def ratio(T: np.ndarray) -> tuple[np.ndarray, int, int]:
                seen, inside = view_at(req, T, truth)
                b = bound(req, T[seen], truth)
                return op / np.array(b), int((~seen).sum()), int((~inside).sum())

            t0 = time.perf_counter()
            one = P.plan(req, seed=s, view_z=view_z)
            t_one = time.perf_counter() - t0
            r_one, l_one, m_one = ratio(one.dataset.base_T_flange())
            rows["one"].append(r_one)
            rows["t_one"].append(t_one)
            rows["lost_one"].append(l_one)
            rows["margin_one"].append(m_one)
            txt = ""
            if compare:
                worst = P.plan(replace(req, guess_sigma=None), seed=s)
                r_w, l_w, _ = ratio(worst.dataset.base_T_flange())
                r_n, l_n, _ = ratio(naive_greedy(req, P.request_guess(req), s))
                rows["worst"].append(r_w)
                rows["naive"].append(r_n)
                rows["lost_worst"].append(l_w)
                rows["lost_naive"].append(l_n)
                txt = f"{r_w[0]:>5.2f}/{r_w[1]:<5.2f} {l_w:>4}  {r_n[0]:>5.2f}/{r_n[1]:<5.2f} {l_n:>4}  "
            for d in range(draws):
                ds = observed(one.dataset, truth, req, rng_n)
                try:
                    checks["one-shot"].append(error_ratio(calibrate(ds), truth, one.prediction))
                except HandEyeError as e:
                    fails.append(f"N={n} scene {s} one-shot draw {d}: {e}")
            try:
                two = phased(req, truth, [n], s, rng_n, view_z)
                three = phased(req, truth, extra_counts(extra, n), s, rng_n, view_z)
            except HandEyeError as e:
                fails.append(f"N={n} scene {s} phases: {e}")
                continue
            r_two = op / np.array(two["phases"][-1][1:])
            r_three = op / np.array(three["phases"][-1][1:])
            rows["two"].append(r_two)
            rows["three"].append(r_three)
            rows["t_two"].append(two["time"])
            rows["lost_two"].append(two["lost"])
            rows["lost_three"].append(three["lost"])
            for d in range(draws):
                # the final 2-phase capture, observed afresh at the truth (new noise, the same stations)
                ds = observed(replace(two["dataset"], stations=tuple(replace(st, uv_px=None)
                                                                     for st in two["dataset"].stations)),
                              truth, req, rng_n)
                try:
                    checks["2-phase"].append(error_ratio(calibrate(ds), truth, two["prediction"]))
                except HandEyeError as e:
                    fails.append(f"N={n} scene {s} 2-phase draw {d}: {e}")
            ph = "  ".join(f"{c}: {op[0] / r:.2f}/{op[1] / t:.2f}" for c, r, t in three["phases"])
            f = float(np.mean(req.intrinsics.vector()[:2]))
            print(f"{n:>3} {s:>2} {f:>5.0f} {req.point_distance_m:>4.2f} {r_one[0]:>5.2f}/{r_one[1]:<5.2f} {l_one:>4} "
                  f"{m_one:>4} {t_one:>5.2f}  {txt}{r_two[0]:>5.2f}/{r_two[1]:<5.2f} {two['lost']:>4} "
                  f"{two['time']:>5.2f}  {r_three[0]:>5.2f}/{r_three[1]:<5.2f} {three['lost']:>4}  {ph}", flush=True)
    print()
    met = True
    for n in (20, 40):
        rows = res[n]
        print(f"N = {n}, {len(rows['one'])} scenes: ratio to the operator's median, median / worst scene "
              f"(rotation, translation):")
        for key, label in (("one", "one-shot (guess_sigma)"), ("worst", "worst case (no guess_sigma)"),
                           ("naive", "naive greedy (1.5 x margin)"), ("two", f"2-phase ({FIRST_PHASE} + rest)"),
                           ("three", f"3-phase ({FIRST_PHASE}, {', '.join(map(str, extra_counts(extra, n)))})")):
            if not rows[key]:
                continue
            a = np.array(rows[key])
            lost = rows.get(f"lost_{key}", [])
            print(f"  {label:<30} median {np.median(a[:, 0]):5.2f} / {np.median(a[:, 1]):5.2f}   worst "
                  f"{a[:, 0].min():5.2f} / {a[:, 1].min():5.2f}   stations lost: {int(np.sum(lost))}")
        print(f"  one-shot: stations out of the margin under the true camera {int(np.sum(rows['margin_one']))} of "
              f"{n * len(rows['one'])}; planning time median {np.median(rows['t_one']):.2f} s, max "
              f"{np.max(rows['t_one']):.2f} s; the 2-phase plans' time (both phases) median "
              f"{np.median(rows['t_two']):.2f} s, max {np.max(rows['t_two']):.2f} s")
        one, two = np.array(rows["one"]), np.array(rows["two"])
        met &= bool(np.all(np.median(one, axis=0) >= 2) and one.min() >= 1.3 and np.sum(rows["lost_one"]) == 0)
        met &= bool(np.all(np.median(two, axis=0) >= 4) and two.min() >= 3)
        met &= bool(n != 40 or np.max(rows["t_one"]) < 10)
    for key, c in checks.items():
        if c:
            rms = np.sqrt(np.array(c).mean(axis=0))
            print(f"prediction check, {key}: {len(c)} calibrations of captures simulated at the truth: actual / "
                  f"predicted error (RMS) rotation {rms[0]:.3f}, translation {rms[1]:.3f} (target 0.8-1.25)")
            met &= bool(np.all((rms >= 0.8) & (rms <= 1.25)))
    for f in fails:
        print(f"failed: {f}")
    print("issue 22 targets " + ("met" if met and not fails else "NOT met"))
    return met and not fails


def z_sweep(scenes: int, seed: int, zs: list[float], truths: int, n: int = 20) -> None:
    """The robust view's trade: for each z, the one-shot plans' ratio to the operator (at the
    scene's truth) and, over ``truths`` further truths drawn per plan, the fraction of (station,
    truth) pairs whose point leaves the margin / the image."""
    print(f"\nthe robust view's trade, N = {n}, {scenes} hidden-like scenes, {truths} drawn truths per plan:")
    print(f"{'z':>5} {'ratio rot':>9} {'tra':>5} {'worst':>11} {'out of margin':>14} {'out of image':>13} "
          f"{'expected (first order)':>22} {'time s':>6}")
    for z in zs:
        r, lost_m, lost_i, pairs, times, risk = [], 0, 0, 0, [], np.zeros(2)
        for s in range(scenes):
            rng = np.random.default_rng([seed, 22, s])
            req = replace(P.hidden_like_request(rng, 20), stations=n)
            truth = P.drawn_truth(req, rng)
            op = np.median(np.array([bound(req, T, truth) for T in operator(req, truth, n,
                                                                             np.random.default_rng([seed, 22, s, n]))]),
                           axis=0)
            t0 = time.perf_counter()
            pl = P.plan(req, seed=s, view_z=z) if np.isfinite(z) else P.plan(replace(req, guess_sigma=None), seed=s)
            times.append(time.perf_counter() - t0)
            T = pl.dataset.base_T_flange()
            if pl.risk is not None:
                risk += np.array(pl.risk) * truths
            seen, _ = view_at(req, T, truth)
            r.append(op / np.array(bound(req, T[seen], truth)))
            rng_t = np.random.default_rng([seed, 22, s, 7])
            for _ in range(truths):
                seen, inside = view_at(req, T, P.drawn_truth(req, rng_t))
                lost_m += int((~inside).sum())
                lost_i += int((~seen).sum())
                pairs += len(T)
        a = np.array(r)
        name = f"{z:g}" if np.isfinite(z) else "worst"
        print(f"{name:>5} {np.median(a[:, 0]):>9.2f} {np.median(a[:, 1]):>5.2f} {a[:, 0].min():>5.2f}/{a[:, 1].min():<5.2f} "
              f"{lost_m / pairs:>14.4f} {lost_i / pairs:>13.4f} {risk[0] / pairs:>11.4f} {risk[1] / pairs:>10.4f} "
              f"{np.median(times):>6.2f}", flush=True)


def coupling(scenes: int, seed: int, n: int = 20) -> None:
    """What holds the 2-phase rotation: its 1-sigma at the truth with every unknown free, and
    with the principal point, the focal lengths or the hand-eye translation known (the
    conditional covariance), for the 2-phase capture and the operator's median."""
    print(f"\nthe hand-eye rotation 1-sigma [deg] at the truth, N = {n}: free / cx, cy known / fx, fy known / "
          f"translation known / all else known")
    L = P.layout()
    he_r = list(range(L.rotation.start, L.rotation.stop))
    rest = [i for i in range(L.size) if i not in he_r]
    groups = {"cx cy": [L.intrinsics.start + 3, L.intrinsics.start + 4],
              "fx fy": [L.intrinsics.start, L.intrinsics.start + 1],
              "translation": list(range(L.translation.start, L.translation.stop)), "all else": rest}

    def sigmas(T: np.ndarray, truth: P.Guess, req: P.PlanRequest) -> np.ndarray:
        C = P.predict_capture(P.plan_model(req, T), truth).covariance
        H = np.linalg.inv(C)
        out = [np.trace(C[:3, :3])]
        for known in groups.values():
            keep = [i for i in range(L.size) if i not in known]
            out.append(np.trace(np.linalg.inv(H[np.ix_(keep, keep)])[:3, :3]))
        return np.degrees(np.sqrt(out))

    for s in range(scenes):
        rng = np.random.default_rng([seed, 22, s])
        req = replace(P.hidden_like_request(rng, 20), stations=n)
        truth = P.drawn_truth(req, rng)
        rng_n = np.random.default_rng([seed, 22, s, n])
        ops = operator(req, truth, n, rng_n)
        two = phased(req, truth, [n], s, rng_n, None)["dataset"]
        T = two.base_T_flange()[[st.uv_px is not None for st in two.stations]]
        a = sigmas(T, truth, req)
        o = np.median(np.array([sigmas(Tx, truth, req) for Tx in ops]), axis=0)
        print(f"  scene {s}: 2-phase " + " / ".join(f"{v:.4f}" for v in a) + "; operator "
              + " / ".join(f"{v:.4f}" for v in o) + "; ratio " + " / ".join(f"{v:.2f}" for v in o / a), flush=True)


def extra_counts(extra: list[int], n: int) -> list[int]:
    """The station counts after the first phase: ``extra`` (those below n; by default the larger
    of 15 and n / 2), then n."""
    return [c for c in (extra or [max(15, n // 2)]) if FIRST_PHASE < c < n] + [n]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--draws", type=int, default=2, help="noisy captures per plan for the prediction check")
    ap.add_argument("--view-z", type=float, default=None, help="the robust view's z (default view.VIEW_Z)")
    ap.add_argument("--phases", default="", help="the multi-phase capture's intermediate station counts (comma; "
                    "default the larger of 15 and N / 2)")
    ap.add_argument("--z-sweep", default="", help="measure the robust view's trade at these z (comma; 'inf': "
                    "the worst case without guess_sigma) instead of the comparison")
    ap.add_argument("--truths", type=int, default=50, help="with --z-sweep: drawn truths per plan")
    ap.add_argument("--coupling", type=int, default=0, help="instead: what holds the 2-phase rotation, on this "
                    "many scenes")
    ap.add_argument("--no-compare", action="store_true", help="skip the worst-case and naive greedy plans")
    args = ap.parse_args(argv)
    t = time.perf_counter()
    extra = [int(c) for c in args.phases.split(",") if c.strip()]
    if args.coupling:
        coupling(args.coupling, args.seed)
        print(f"total {time.perf_counter() - t:.1f} s")
        return 0
    if args.z_sweep:
        z_sweep(args.scenes, args.seed, [float(z) for z in args.z_sweep.split(",")], args.truths)
        print(f"total {time.perf_counter() - t:.1f} s")
        return 0
    run_hidden(args.scenes, args.seed, args.draws, args.view_z, extra, compare=not args.no_compare)
    print(f"total {time.perf_counter() - t:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
