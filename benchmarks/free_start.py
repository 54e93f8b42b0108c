"""One fixed point in free motions with a known camera (issue 10): does the start converge, and
are the refined errors at the bound and within the reported covariance?

Random simulated free-motion scenes (fg_handeye.sim.point with ``motion="free"``: every station
views the point from its own direction, 10-40 deg from the reference's, with its own roll,
distance and pixel; no pure translations, so the seed's closed form cannot start them): random
intrinsics, image sizes 640x480 to 1920x1080, hand-eye poses, point distances 0.3-1.5 m, 8-30
stations, 0.2-1 px noise, either setup, half without ``pixel_sigma``. Cases (what the file
says of the camera):

- fixed: the true intrinsics as a fixed ``camera`` (no lens);
- prior: a ``camera`` with sigma (fx, fy 1 %, skew 1 px, cx, cy 1 % of the image), its values
  drawn from that prior about the truth;
- lens_fixed: a random plumb_bob lens (k1 in [-0.4, 0.1], k2 in [-0.1, 0.25], p1, p2 up to
  1e-3) and the true intrinsics held fixed from ``camera.distortion``; the point spread over
  the image (view_spread 0.9);
- outliers: as fixed, 12-30 stations, 10 % of them moved by 15-60 px (below 12 stations, and
  without ``pixel_sigma`` below 15, the pipeline keeps every station: too little redundancy to
  judge outliers, ``calibrate.MIN_DOF_FOR_REJECTION``);
- robot: as prior, the robot's reached poses off the commanded ones by ``robot_sigma`` 0.03 deg
  / 0.3 mm per axis, which the dataset states.

Each scene is written to a file and calibrated from it (the default options: robust,
``--distortion auto``). Per case: scenes calibrated (the others exit, each listed with its
message), the share of them where the start converged (the refined hand-eye within its
reported covariance of the truth: NEES below 27.86, the 1 - 1e-4 quantile of chi-square with
6 dof), the start's and the
refined RMS error / Cramer-Rao bound (benchmarks/yardstick.py at the truth, the case's camera
prior), the mean and median NEES of the reported hand-eye covariance, the share of good
stations flagged and of outliers caught, and the seconds.

Then the start alone (``free_start.free_motion_start``, no refinement) on harder scenes: 0.5-2
px, viewing directions 3-60 deg from the reference's, distances 0.6-1.6 times the reference's,
the camera fixed; 6-10 stations without outliers, 15-30 stations with 20 or 40 % outliers
(15-60 px; 40 % of 10 stations would leave fewer inliers than the start's minimum of 6): the
share of scenes whose start converged (within 3 deg of the true hand-eye rotation), the share
with every station classified right (inlier or outlier; an outlier of 15 px is within the
start's threshold of 8 sigma at 2 px noise), the exits and the median start error.

    python benchmarks/free_start.py [--scenes 100] [--start-scenes 100] [--seed 0]
                                    [--cases fixed,prior,lens_fixed,outliers] [--verbose]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import yardstick  # noqa: E402

from fg_handeye import calibrate, load_dataset  # noqa: E402
from fg_handeye.solve.closed_form import classify_motions  # noqa: E402
from fg_handeye.io.dataset import RobotSigma, moving_frame, save_dataset  # noqa: E402
from fg_handeye.errors import HandEyeError  # noqa: E402
from fg_handeye.solve.free_start import free_motion_start  # noqa: E402
from fg_handeye.core.geometry import pose_error  # noqa: E402
from fg_handeye.sim.point import IMAGE_SIZES, random_lens, simulate  # noqa: E402

CASES = ("fixed", "prior", "lens_fixed", "outliers", "robot")
#: the robot case's pose noise, per axis (as benchmarks/accuracy.py's)
ROBOT = RobotSigma(rotation_rad=math.radians(0.03), translation_m=0.3e-3)
#: chi-square with 6 dof, 1 - 1e-4 quantile: beyond it the start led to another optimum
CONVERGED_NEES = 27.86
#: targets: the start converges on >= 99 % of the scenes; refined error / bound <= 1.1; mean NEES 4.5-8
CONVERGED_SHARE, RATIO, NEES = 0.99, 1.1, (4.5, 8.0)


def make_scene(case: str, rng: np.random.Generator):
    """(dataset, truth, yardstick keywords) of one random free-motion scene of ``case``."""
    n = int(rng.integers(12 if case == "outliers" else 8, 31))
    kw = dict(setup="eye_in_hand" if rng.random() < 0.5 else "eye_to_hand", n_translations=0, n_rotations=n - 1,
              sigma_px=float(rng.uniform(0.2, 1.0)), image_size=IMAGE_SIZES[rng.integers(len(IMAGE_SIZES))],
              distance_m=float(rng.uniform(0.3, 1.5)), write_pixel_sigma=bool(rng.random() < 0.5), motion="free")
    if case == "lens_fixed":
        lens = random_lens(rng)
        ds, truth = simulate(rng=rng, seed=None, lens=lens, lens_in_file="fixed", view_spread=0.9, **kw)
        return ds, truth, dict(camera_sigma="fixed", lens=lens.coefficients)
    if case == "outliers":
        kw["outlier_fraction"] = 0.1
    if case == "robot":
        kw["robot_sigma"] = ROBOT
    prior = case in ("prior", "robot")
    ds, truth = simulate(rng=rng, seed=None, camera_in_file="prior" if prior else "fixed", **kw)
    bkw = dict(camera_sigma=ds.camera.sigma if prior else "fixed")
    if case == "robot":
        bkw["robot_sigma"] = (ROBOT.rotation_rad, ROBOT.translation_m)
    return ds, truth, bkw


def run_case(case: str, n_scenes: int, seed: int, tmp: Path, verbose: bool = False) -> dict:
    rng = np.random.default_rng([seed, CASES.index(case), 10])
    rows, failures = [], []
    t0 = time.perf_counter()
    for k in range(n_scenes):
        ds, truth, bkw = make_scene(case, rng)
        path = tmp / f"{case}{k}.yaml"
        save_dataset(ds, path)
        try:
            cal = calibrate(load_dataset(path))
        except Exception as e:  # a failure is a result of the benchmark, not a crash
            failures.append(f"{case} scene {k}: {type(e).__name__}: {e}")
            continue
        if not any(note.startswith("start: free motions") for note in cal.notes):
            failures.append(f"{case} scene {k}: not started by the free-motion start")
            continue
        flagged = np.array([s.outlier for s in cal.stations])
        bad = truth.outliers if truth.outliers is not None else np.zeros(len(flagged), bool)
        # the bound of the good stations (what an estimator that knew the outliers could reach)
        crb = yardstick.bound(ds.setup.value, ds.base_T_flange()[~bad], truth.m_T_camera, truth.intrinsics.vector(),
                              truth.w_p_point, truth.pixel_sigma, **bkw)
        xi1 = pose_error(cal.m_T_camera, truth.m_T_camera)
        xi0 = pose_error(cal.initial.m_T_camera, truth.m_T_camera)
        nees = float(xi1 @ np.linalg.solve(cal.cov_m_T_camera, xi1))
        rows.append(dict(rot_bound=np.trace(crb[:3, :3]), tra_bound=np.trace(crb[3:6, 3:6]),
                         rot0=xi0[:3] @ xi0[:3], tra0=xi0[3:] @ xi0[3:], rot1=xi1[:3] @ xi1[:3],
                         tra1=xi1[3:] @ xi1[3:], nees=nees, converged=nees < CONVERGED_NEES,
                         false_alarms=int(np.sum(flagged & ~bad)), good=int(np.sum(~bad)),
                         caught=int(np.sum(flagged & bad)), outliers=int(np.sum(bad))))
        if verbose and (rows[-1]["rot1"] > 9 * rows[-1]["rot_bound"] or not rows[-1]["converged"]):
            print(f"  {case} scene {k}: {len(ds.stations)} stations, NEES {nees:.1f}, rot/CRB "
                  f"{np.sqrt(rows[-1]['rot1'] / rows[-1]['rot_bound']):.2f}, flagged {np.flatnonzero(flagged)}, "
                  f"outliers {np.flatnonzero(bad)}, sigma {cal.pixel_sigma:.3g} (true {truth.pixel_sigma:.3g})")
    col = lambda key: np.array([r[key] for r in rows], dtype=float)  # noqa: E731
    out = dict(case=case, scenes=n_scenes, ok=len(rows), failures=failures, seconds=time.perf_counter() - t0)
    if rows:
        conv = col("converged").astype(bool)
        out.update(
            converged=float(conv.mean()),
            ratio_rot=float(np.sqrt(np.mean(col("rot1")[conv] / col("rot_bound")[conv]))),
            ratio_tra=float(np.sqrt(np.mean(col("tra1")[conv] / col("tra_bound")[conv]))),
            ratio_rot0=float(np.sqrt(np.mean(col("rot0") / col("rot_bound")))),
            ratio_tra0=float(np.sqrt(np.mean(col("tra0") / col("tra_bound")))),
            start_rot_deg=float(np.degrees(np.median(np.sqrt(col("rot0"))))),
            nees=float(np.mean(col("nees")[conv])), med=float(np.median(col("nees"))),
            false_alarms=float(col("false_alarms").sum() / col("good").sum()),
            caught=float(col("caught").sum() / col("outliers").sum()) if col("outliers").sum() else float("nan"))
    return out


#: the start alone: outlier fractions, and what counts as converged
START_FRACTIONS = (0.0, 0.2, 0.4)
START_CONVERGED_DEG = 3.0


def run_start(fraction: float, n_scenes: int, seed: int) -> dict:
    """The start alone on hard scenes (module docstring)."""
    rng = np.random.default_rng([seed, int(round(100 * fraction)), 11])
    ok, right, errs, exits = 0, 0, [], 0
    t0 = time.perf_counter()
    for _ in range(n_scenes):
        n = int(rng.integers(6, 11) if fraction == 0 else rng.integers(15, 31))
        sigma = float(rng.uniform(0.5, 2.0))
        ds, truth = simulate(setup="eye_in_hand" if rng.random() < 0.5 else "eye_to_hand", rng=rng, seed=None,
                             n_translations=0, n_rotations=n - 1, sigma_px=sigma, motion="free",
                             camera_in_file="fixed", rotation_deg=(3.0, 60.0), distance_range=(0.6, 1.6),
                             image_size=IMAGE_SIZES[rng.integers(len(IMAGE_SIZES))], outlier_fraction=fraction)
        w_T_m = moving_frame(ds.setup, ds.base_T_flange())
        try:
            fs = free_motion_start(w_T_m, ds.uv_px(), ds.camera.intrinsics.vector(),
                                   classify_motions(w_T_m[:, :3, :3]), threshold_px=max(8.0, 8.0 * sigma))
        except HandEyeError:
            exits += 1
            continue
        err = float(np.degrees(np.linalg.norm(pose_error(fs.consensus.start.m_T_camera, truth.m_T_camera)[:3])))
        errs.append(err)
        ok += err < START_CONVERGED_DEG
        right += bool(np.all(fs.consensus.inliers == ~truth.outliers))
    return dict(fraction=fraction, scenes=n_scenes, converged=ok / n_scenes, classified=right / n_scenes, exits=exits,
                median_deg=float(np.median(errs)) if errs else float("nan"), seconds=time.perf_counter() - t0)


def judge(r: dict) -> list[str]:
    miss = []
    if r["failures"]:
        miss.append(f"{len(r['failures'])} exits")
    if not r["ok"]:
        return miss
    if r["converged"] < CONVERGED_SHARE:
        miss.append("start converged")
    if r["ratio_rot"] > RATIO or r["ratio_tra"] > RATIO:
        miss.append("error/bound")
    if not NEES[0] <= r["nees"] <= NEES[1]:
        miss.append("NEES")
    return miss


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=100, help="scenes per case")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cases", default=",".join(CASES), help="comma-separated: " + ", ".join(CASES))
    p.add_argument("--start-scenes", type=int, default=100, help="scenes per outlier fraction for the start alone")
    p.add_argument("--verbose", action="store_true", help="a line for each scene far from the bound")
    a = p.parse_args()
    cases = [c for c in a.cases.split(",") if c]
    for c in cases:
        if c not in CASES:
            p.error(f"unknown case {c!r}")
    with tempfile.TemporaryDirectory() as tmp:
        results = [run_case(c, a.scenes, a.seed, Path(tmp), a.verbose) for c in cases]
    print(f"fg_handeye free-motion start benchmark: {a.scenes} random free-motion scenes per case (seed {a.seed}); "
          f"bound: benchmarks/yardstick.py at the truth")
    print(f"{'case':12s}{'ok':>8s}{'converged':>10s}{'rot/CRB':>9s}{'tra/CRB':>9s}{'(start)':>13s}"
          f"{'start deg':>10s}{'NEES (med)':>14s}{'false al.':>10s}{'caught':>8s}{'s':>6s}  verdict")
    all_ok = True
    for r in results:
        miss = judge(r)
        all_ok &= not miss
        if not r["ok"]:
            print(f"{r['case']:12s}{r['ok']:>4d}/{r['scenes']:<3d} (every scene failed)  MISSED: {', '.join(miss)}")
            continue
        print(f"{r['case']:12s}{r['ok']:>4d}/{r['scenes']:<3d}{100 * r['converged']:9.1f}%{r['ratio_rot']:9.3f}"
              f"{r['ratio_tra']:9.3f}{r['ratio_rot0']:7.2f}/{r['ratio_tra0']:<6.2f}{r['start_rot_deg']:9.3f}"
              f"{r['nees']:8.2f} ({r['med']:4.2f}){100 * r['false_alarms']:9.2f}%{100 * r['caught']:7.0f}%"
              f"{r['seconds']:6.0f}  {'ok' if not miss else 'MISSED: ' + ', '.join(miss)}")
    for r in results:
        for f in r["failures"][:5]:
            print("  FAILED", f)
    print(f"converged: the refined hand-eye within its covariance of the truth (NEES < {CONVERGED_NEES}); "
          f"rot/CRB, tra/CRB and NEES over the converged scenes; (start): the start's error / bound, all scenes")
    print(f"targets: converged >= {100 * CONVERGED_SHARE:g} %, rot/CRB, tra/CRB <= {RATIO}, mean NEES "
          f"{NEES[0]}-{NEES[1]}, no exits")
    if a.start_scenes:
        print(f"the start alone: {a.start_scenes} hard scenes per outlier fraction (0.5-2 px, views 3-60 deg apart, "
              f"camera fixed; 6-10 stations without outliers, 15-30 with)")
        print(f"{'outliers':>9s}{'converged':>11s}{'classified':>12s}{'exits':>7s}{'median deg':>12s}{'s':>6s}")
        for f in START_FRACTIONS:
            r = run_start(f, a.start_scenes, a.seed)
            all_ok &= r["converged"] >= CONVERGED_SHARE
            print(f"{100 * f:8.0f}%{100 * r['converged']:10.1f}%{100 * r['classified']:11.1f}%{r['exits']:7d}"
                  f"{r['median_deg']:12.3f}{r['seconds']:6.0f}")
        print(f"converged: the start within {START_CONVERGED_DEG:g} deg of the true hand-eye rotation (target >= "
              f"{100 * CONVERGED_SHARE:g} %); classified: every station on the right side of the start's threshold")
    print("targets met" if all_ok else "TARGETS MISSED")
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
