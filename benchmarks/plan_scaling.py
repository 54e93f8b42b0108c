"""Why the planned/random ratio falls with N (issue 12): the plans and random captures at
N = 20, 40, 80, against the typical capture of the pool, and the criterion's trade-off.

For each random scene (``plan.random_request``, the scenes of benchmarks/plan.py, pinhole):

1. the plan (``plan.plan``, the distance and the minimax criteria) and 20 random captures of N pool stations
   (the start, then N - 1 drawn without replacement, redrawn until the closed form's needs are
   met: benchmarks/plan.py's baseline), at N = 20, 40 and 80; and the *typical capture*: the
   start plus N - 1 times the pool's mean information (what a random capture tends to as N
   grows).  Printed: the ratio random/planned (median of the random captures' total 1-sigma,
   ``sqrt(tr C)`` of the rotation and of the translation block, over the plan's), the ratio
   typical/planned, random/typical, and the plan's and random captures' 1-sigma times sqrt(N)
   (constant where they scale as 1/sqrt(N)).  ``sqrt(2N/(2N-p-1))`` is the same excess for a
   Gaussian design (the mean inverse of a Wishart matrix of 2N rows and p unknowns).
2. the criterion's trade-off at N = 20 and 40: the distance criterion (the default) against
   the balanced one (``design.balanced_weights``) with the rotation weighted 1 and 2, and the
   minimax (the weight chosen so that both blocks improve alike over the typical capture);
3. the refinement's freedom at N = 40: the distance criterion's plan with 16 passes of 256 tries
   (``design.REFINE_PASSES``/``REFINE_TRIES``, 6 and 64 by default).

The random captures' covariances are the information of ``design.station_information`` summed
and inverted (no robot noise in these scenes, no camera prior): the first of each scene is
checked against ``plan.predict_capture`` (the factor graph's covariance), printed as ``chk``.

Usage: ``python benchmarks/plan_scaling.py [--scenes 12] [--seed 0]``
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
from fg_handeye.solve.closed_form import MIN_ROTATIONS, MIN_TRANSLATIONS  # noqa: E402
from fg_handeye.plan import design as D  # noqa: E402

NS = (20, 40, 80)
DRAWS = 20
#: the criteria measured at every N (the balanced one at N = 20 and 40 only)
MAIN = ("distance", "minimax")


def sigmas(C: np.ndarray) -> np.ndarray:
    """Total 1-sigma of the hand-eye rotation [deg] and translation [mm]."""
    return np.array([np.degrees(np.sqrt(np.trace(C[:3, :3]))), 1e3 * np.sqrt(np.trace(C[3:6, 3:6]))])


def of(plan: P.Plan) -> np.ndarray:
    return np.array([plan.prediction.sigma_rotation_deg(), plan.prediction.sigma_translation_mm()])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    t_all = time.perf_counter()
    print(f"fg_handeye planning: the ratio against N, {args.scenes} random scenes (seed {args.seed}), pinhole")
    print(f"{'scene':>5} {'N':>3} {'criterion':<9}  {'ratio rot/tra':>13}  {'typical/plan':>12}  "
          f"{'random/typical':>14}  {'plan x sqrtN':>13}  {'random x sqrtN':>14}  {'chk':>7}")
    rows: dict[tuple[str, int], list[np.ndarray]] = {(c, n): [] for c in MAIN for n in NS}
    front: dict[tuple[int, str], list[np.ndarray]] = {}
    effort: list[np.ndarray] = []
    p_unknowns = 0
    for s in range(args.scenes):
        rng = np.random.default_rng([args.seed, s])
        req = P.random_request(rng, stations=20)
        guess, pool = P.request_pool(req, seed=s)
        A = P.station_information(req.setup, pool.base_T_flange, guess, req.pixel_sigma, None)
        p_unknowns = A.shape[2]
        infos = np.einsum("nji,njk->nik", A, A)
        mean_info = infos[1:].mean(axis=0)
        chk = np.nan
        for n in NS:
            rq = replace(req, stations=n)
            rand = []
            while len(rand) < DRAWS:
                idx = np.r_[0, 1 + rng.choice(len(A) - 1, n - 1, replace=False)]
                n_t = int(pool.is_translation[idx[1:]].sum())
                if n_t < MIN_TRANSLATIONS or n - 1 - n_t < MIN_ROTATIONS:
                    continue
                C = np.linalg.inv(infos[idx].sum(axis=0))
                if np.isnan(chk):       # the numpy information against the factor graph's covariance
                    ref = P.predict_capture(P.plan_model(rq, pool.base_T_flange[idx]), guess).covariance
                    chk = float(np.max(np.abs(sigmas(C) / sigmas(ref) - 1)))
                rand.append(sigmas(C))
            rand_med = np.median(rand, axis=0)
            typical = sigmas(np.linalg.inv(infos[0] + (n - 1) * mean_info))
            planned = {}
            for crit in MAIN:
                plan = planned[crit] = of(P.plan(rq, seed=s, criterion=crit))
                row = np.r_[rand_med / plan, typical / plan, rand_med / typical, plan * np.sqrt(n),
                            rand_med * np.sqrt(n)]
                rows[crit, n].append(row)
                print(f"{s:>5} {n:>3} {crit:<9}  {row[0]:>6.2f} {row[1]:>6.2f}  {row[2]:>5.2f} {row[3]:>6.2f}  "
                      f"{row[4]:>6.2f} {row[5]:>7.2f}  {row[6]:>5.3f} {row[7]:>7.2f}  {row[8]:>6.3f} {row[9]:>7.2f}  "
                      f"{chk:>7.1e}", flush=True)
                if n < 80:
                    front.setdefault((n, crit), []).append(row[:2])
            if n == 80:
                continue
            for lam in (1.0, 2.0):
                b = of(P.plan(rq, seed=s, criterion="balanced", rotation_weight=lam))
                front.setdefault((n, f"balanced, rotation x {lam:g}"), []).append(rand_med / b)
            if n == 40:
                passes, tries = D.REFINE_PASSES, D.REFINE_TRIES
                D.REFINE_PASSES, D.REFINE_TRIES = 16, 256
                try:
                    long = of(P.plan(rq, seed=s, criterion="distance"))
                finally:
                    D.REFINE_PASSES, D.REFINE_TRIES = passes, tries
                effort.append(long / planned["distance"])
    print()
    print("medians over the scenes (rotation / translation):")
    for crit, n in rows:
        a = np.median(np.array(rows[crit, n]), axis=0)
        gauss = np.sqrt(2 * n / (2 * n - p_unknowns - 1))
        print(f"  {crit:<9} N = {n:>2}: ratio random/planned {a[0]:.2f} / {a[1]:.2f}; typical/planned {a[2]:.2f} / "
              f"{a[3]:.2f}; random/typical {a[4]:.2f} / {a[5]:.2f} (Gaussian design: {gauss:.2f}); plan x sqrt(N) "
              f"{a[6]:.3f} deg / {a[7]:.2f} mm; random x sqrt(N) {a[8]:.3f} deg / {a[9]:.2f} mm")
    print("the criterion's trade-off (ratio random/planned, medians; rotation / translation):")
    for (n, name), v in front.items():
        a = np.median(np.array(v), axis=0)
        print(f"  N = {n}: {name:<26} {a[0]:.2f} / {a[1]:.2f}   min of the two per scene, median "
              f"{np.median(np.min(np.array(v), axis=1)):.2f}")
    e = np.array(effort)
    print(f"the refinement at 16 passes x 256 tries (N = 40, distance) / at 6 x 64: 1-sigma rotation median "
          f"{np.median(e[:, 0]):.3f} (min {e[:, 0].min():.3f}), translation median {np.median(e[:, 1]):.3f} "
          f"(min {e[:, 1].min():.3f})")
    print(f"total {time.perf_counter() - t_all:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
