"""Outliers: accuracy and flagging with 0 %, 5 % and 15 % gross outliers (15-60 px off).

Random scenes as in accuracy.py (fg_handeye.sim.point.random_scene), a fraction of the stations'
pixels replaced by a gross error of 15-60 px in a random direction. For each fraction it prints
the RMS error / Cramer-Rao bound (the bound computed on the true inliers only, at the true
values) for the hand-eye rotation and translation, the share of planted outliers flagged, the
share of good stations flagged, and the mean NEES. Targets: ratio <= 1.2, >= 99 % of outliers
flagged, <= 1 % of good stations flagged; without outliers the robust default still <= 1.1.

    python benchmarks/outliers.py [--scenes 200] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from fg_handeye import calibrate
from fg_handeye.io.dataset import moving_frame
from fg_handeye.core.geometry import pose_error
from fg_handeye.solve.graph import Estimate, Problem, covariance_at
from fg_handeye.sim.point import random_scene


def run_fraction(frac: float, n_scenes: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    rot, tra, nees, failures = [], [], [], []
    planted = flagged_out = good = flagged_good = 0
    for k in range(n_scenes):
        ds, truth = random_scene(rng, outlier_fraction=frac)
        try:
            cal = calibrate(ds)
        except Exception as e:
            failures.append(f"scene {k}: {type(e).__name__}: {e}")
            continue
        out = truth.outliers
        flags = np.array([s.outlier for s in cal.stations])
        planted += int(out.sum())
        flagged_out += int((flags & out).sum())
        good += int((~out).sum())
        flagged_good += int((flags & ~out).sum())
        w_T_m = moving_frame(ds.setup, ds.base_T_flange())
        crb = covariance_at(Problem(w_T_m=w_T_m[~out], uv_px=ds.uv_px()[~out], pixel_sigma=truth.pixel_sigma),
                            Estimate(m_T_c=truth.m_T_camera, K=truth.intrinsics.vector(), w_p=truth.w_p_point))
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        rot.append(xi[:3] @ xi[:3] / np.trace(crb[:3, :3]))
        tra.append(xi[3:] @ xi[3:] / np.trace(crb[3:6, 3:6]))
        nees.append(xi @ np.linalg.solve(cal.cov_m_T_camera, xi))
    return dict(frac=frac, rot=float(np.sqrt(np.mean(rot))), tra=float(np.sqrt(np.mean(tra))),
                nees=float(np.mean(nees)), planted=planted, flagged_out=flagged_out, good=good,
                flagged_good=flagged_good, failures=failures, scenes=n_scenes)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    ok = True
    refused = crashed = 0
    t0 = time.perf_counter()
    print(f"fg_handeye outlier benchmark: {a.scenes} random scenes per fraction (seed {a.seed})")
    print(f"{'outliers':>9s} {'rot/CRB':>8s} {'tra/CRB':>8s} {'NEES':>6s} {'flagged outliers':>18s} "
          f"{'flagged good':>16s} {'failed':>7s}")
    for frac in (0.0, 0.05, 0.15):
        r = run_fraction(frac, a.scenes, a.seed)
        fo = r["flagged_out"] / r["planted"] if r["planted"] else 1.0
        fg = r["flagged_good"] / r["good"]
        print(f"{100 * frac:8.0f}% {r['rot']:8.3f} {r['tra']:8.3f} {r['nees']:6.2f} "
              f"{r['flagged_out']:6d}/{r['planted']:<5d} {100 * fo:5.1f}% {r['flagged_good']:5d}/{r['good']:<5d} "
              f"{100 * fg:4.2f}% {len(r['failures']):7d}")
        for f in r["failures"][:5]:
            print("   FAILED", f)
        limit = 1.1 if frac == 0 else 1.2
        ok &= (r["rot"] <= limit and r["tra"] <= limit and fo >= 0.99 and fg <= 0.01)
        refused += sum("DegenerateMotionError" in f for f in r["failures"])
        crashed += sum("DegenerateMotionError" not in f for f in r["failures"])
    print(f"{time.perf_counter() - t0:.1f} s; the issue's targets (ratio, flagged outliers, flagged good "
          f"stations): " + ("met" if ok else "MISSED"))
    print(f"scenes that exit 3 (refused, no answer): {refused}; other failures: {crashed}")
    ok &= crashed == 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
