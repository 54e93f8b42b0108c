"""Accuracy at the physical limit under every option: errors against an independent Cramer-Rao
bound, NEES, false alarms, exits.

Random simulated scenes (fg_handeye.sim.point.random_scene: random intrinsics, image sizes from
640x480 to 1920x1080, hand-eye poses, point distances 0.3-1.5 m, 6-30 translations, 4-30
rotations, 0.2-1 px noise, both setups; a quarter shuffled without motion hints, a quarter in
millimetres, half without pixel_sigma), no outliers. Each case changes what the file says or
what the robot did:

- baseline: as drawn;
- camera_prior: a `camera` prior with `sigma` (fx, fy 1 %, skew 0.2 px, cx, cy 1 % of the image),
  its values drawn from that prior around the truth (as real priors are off), no pixel_sigma;
- robot: robot_sigma 0.03 deg / 0.3 mm, the reached poses really that far off, pixel_sigma given;
- robot_no_sigma: the same without pixel_sigma;
- robot_small_sigma: the same robot noise, robot_sigma stated at half of it, pixel_sigma given
  (a datasheet's repeatability taken for the pose error);
- small_sigma / large_sigma: pixel_sigma stated 4x smaller / larger than the real noise;
- wrong_hint: the first station of the file is a rotation hinted `translation`;
- lens_fixed (with --lens): a random plumb_bob lens with k3 (k1 in [-0.4, 0.1], k2 in [-0.1,
  0.25], p1, p2 up to 1e-3, k3 up to 0.05) held fixed from the dataset's `camera.distortion`, the
  intrinsics from a noisy prior as in camera_prior;
- lens_estimated (with --lens): a random lens without k3, nothing about it in the file, estimated
  with `--distortion plumb_bob` (k1 k2 p1 p2, no prior);
- lens_auto (with --lens): the same scenes calibrated with the default `--distortion auto`.

Every case without a lens runs with the default `--distortion auto`, which (issue 20) carries a
plumb_bob lens as a nuisance with a prior spanning real lenses wherever the dataset gives none:
the column "lens" is the share of scenes with an estimated lens (100 % under the default).

Each scene is written to a file and calibrated from it as a user would. The bound is
benchmarks/yardstick.py (numpy only, no estimator code) at the TRUE values with the true pixel
sigma, the case's priors and robot noise, of the model the result says it estimated (its
estimated lens coefficients, with the zero-mean prior its ``lens_model`` states; on the pinhole
cases "pin" is the ratio against the pinhole bound, what the default's nuisance lens costs). Prints one row per case: scenes, exits (failed), RMS
over scenes of error / bound for the hand-eye rotation and translation (1 = efficient), mean
NEES of the reported hand-eye (6 dof) and intrinsics (5 dof) covariances (median in brackets),
the share of good stations flagged as outliers and of scenes whose summary warns about
pixel_sigma.

    python benchmarks/accuracy.py [--scenes 100] [--seed 0] [--cases baseline,robot,...]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import yardstick  # noqa: E402
from lens_default import prior_of  # noqa: E402

from fg_handeye import calibrate, load_dataset  # noqa: E402
from fg_handeye.solve.pipeline import Options  # noqa: E402
from fg_handeye.sim.point import random_lens  # noqa: E402
from fg_handeye.io.dataset import CameraPrior, Intrinsics, RobotSigma, save_dataset  # noqa: E402
from fg_handeye.core.geometry import pose_error  # noqa: E402
from fg_handeye.sim.point import random_scene  # noqa: E402

CASES = ("baseline", "camera_prior", "robot", "robot_no_sigma", "small_sigma", "large_sigma", "wrong_hint",
         "robot_small_sigma")
LENS_CASES = ("lens_fixed", "lens_estimated", "lens_auto")
#: each case's generator is default_rng([seed, its index here]): cases added later go last, so
#: every other case keeps its scenes
SEED_ORDER = ("baseline", "camera_prior", "robot", "robot_no_sigma", "small_sigma", "large_sigma", "wrong_hint",
              *LENS_CASES, "robot_small_sigma")
#: rotation stations put the point up to this fraction of the image size from the reference pixel
LENS_VIEW_SPREAD = 0.9
#: what lens_estimated asks for (--distortion)
LENS_ESTIMATED_MODE = "plumb_bob"
ROBOT = RobotSigma(rotation_rad=math.radians(0.03), translation_m=0.3e-3)
#: the targets of issue 8 (NEES of a 6- and a 5-dof Gaussian: 6 and 5)
NEES_HE, NEES_K, RATIO, FLAGGED = (4.5, 8.0), (3.5, 7.0), 1.1, 0.01


def make_case(case: str, rng: np.random.Generator):
    """(dataset, truth, bound keywords, calibration options) of one scene of ``case``."""
    if case in LENS_CASES:
        lens = random_lens(rng, k3=case == "lens_fixed")
        # a lens capture spreads the point over the image (what the observability advice asks)
        ds, truth = random_scene(rng, lens=lens, view_spread=LENS_VIEW_SPREAD)
        if case == "lens_fixed":
            w, h = ds.image_size
            K = truth.intrinsics.vector()
            sig = np.array([0.01 * K[0], 0.01 * K[1], 0.2, 0.01 * w, 0.01 * h])
            prior = Intrinsics.from_vector(K + rng.normal(0.0, sig))
            ds = replace(ds, camera=CameraPrior(intrinsics=prior, sigma=sig, lens=lens))
            return ds, truth, dict(camera_sigma=sig, lens=lens.coefficients), Options()
        options = Options(distortion=LENS_ESTIMATED_MODE) if case == "lens_estimated" else Options()
        # the bound of the model actually estimated: its free coefficients are read from the result
        return ds, truth, dict(lens=lens.coefficients, lens_free="estimated"), options
    kw = {}
    if case in ("robot", "robot_no_sigma", "robot_small_sigma"):
        kw = dict(robot_sigma=ROBOT, write_pixel_sigma=case != "robot_no_sigma")
    if case in ("camera_prior",):
        kw = dict(write_pixel_sigma=False)
    if case in ("small_sigma", "large_sigma"):
        kw = dict(write_pixel_sigma=True)
    if case == "wrong_hint":
        kw = dict(shuffle=False, hints=True)
    ds, truth = random_scene(rng, **kw)
    bound_kw = {}
    if case == "camera_prior":
        w, h = ds.image_size
        K = truth.intrinsics.vector()
        sig = np.array([0.01 * K[0], 0.01 * K[1], 0.2, 0.01 * w, 0.01 * h])
        prior = Intrinsics.from_vector(K + rng.normal(0.0, sig))
        ds = replace(ds, camera=CameraPrior(intrinsics=prior, sigma=sig))
        bound_kw = dict(camera_sigma=sig)
    elif case in ("robot", "robot_no_sigma", "robot_small_sigma"):
        bound_kw = dict(robot_sigma=(ROBOT.rotation_rad, ROBOT.translation_m))
        if case == "robot_small_sigma":
            ds = replace(ds, robot_sigma=RobotSigma(rotation_rad=ROBOT.rotation_rad / 2,
                                                    translation_m=ROBOT.translation_m / 2))
    elif case == "small_sigma":
        ds = replace(ds, pixel_sigma=truth.pixel_sigma / 4)
    elif case == "large_sigma":
        ds = replace(ds, pixel_sigma=truth.pixel_sigma * 4)
    elif case == "wrong_hint":
        st = list(ds.stations)
        k = next(i for i, s in enumerate(st) if s.motion == "rotation")
        first = replace(st.pop(k), motion="translation")
        ds = replace(ds, stations=tuple([first] + st))
        perm = [k] + [i for i in range(len(st) + 1) if i != k]
        truth = replace(truth, outliers=None if truth.outliers is None else truth.outliers[perm])
    return ds, truth, bound_kw, Options()


def run_case(case: str, n_scenes: int, seed: int, tmp: Path) -> dict:
    rng = np.random.default_rng([seed, SEED_ORDER.index(case)])
    rows, failures = [], []
    t0 = time.perf_counter()
    for k in range(n_scenes):
        ds, truth, bkw, options = make_case(case, rng)
        path = tmp / f"{case}{k}.{'json' if k % 2 else 'yaml'}"
        save_dataset(ds, path)
        try:
            cal = calibrate(load_dataset(path), options)
        except Exception as e:  # a failure is a result of the benchmark, not a crash
            failures.append(f"{case} scene {k}: {type(e).__name__}: {e}")
            continue
        est = cal.lens_estimated if cal.lens is not None else np.zeros(5, bool)
        pin_kw = dict(bkw)
        if "lens" not in bkw and est.any():   # the default's nuisance lens on a pinhole scene
            bkw = dict(bkw, lens=np.zeros(5), lens_free="estimated")
        if bkw.get("lens_free") == "estimated":
            names = [c for c, e in zip(("k1", "k2", "p1", "p2", "k3"), est) if e]
            bkw = dict(bkw, lens_free=est, lens_sigma=prior_of(cal.lens_choice, names) if names else None)
        args = (ds.setup.value, ds.base_T_flange(), truth.m_T_camera, truth.intrinsics.vector(), truth.w_p_point,
                truth.pixel_sigma)
        crb = yardstick.bound(*args, **bkw)
        pin = yardstick.bound(*args, **pin_kw) if "lens" not in pin_kw else crb
        xi1 = pose_error(cal.m_T_camera, truth.m_T_camera)
        xi0 = pose_error(cal.initial.m_T_camera, truth.m_T_camera)
        dk = cal.intrinsics.vector() - truth.intrinsics.vector()
        flagged = sum(s.outlier for s in cal.stations)
        rows.append(dict(
            rot_bound=np.trace(crb[:3, :3]), tra_bound=np.trace(crb[3:6, 3:6]),
            rot_pin=np.trace(pin[:3, :3]), tra_pin=np.trace(pin[3:6, 3:6]),
            rot0=xi0[:3] @ xi0[:3], tra0=xi0[3:] @ xi0[3:], rot1=xi1[:3] @ xi1[:3], tra1=xi1[3:] @ xi1[3:],
            nees_he=xi1 @ np.linalg.solve(cal.cov_m_T_camera, xi1),
            nees_k=dk @ np.linalg.solve(cal.cov_intrinsics, dk),
            flagged=flagged, n=len(ds.stations), estimated=cal.pixel_sigma_estimated,
            warned=any("pixel_sigma" in n and "residuals show" in n for n in cal.notes),
            converged=cal.converged, lens=cal.lens is not None and bool(np.any(cal.lens_estimated))))
    col = lambda key: np.array([r[key] for r in rows], dtype=float)  # noqa: E731
    out = dict(case=case, scenes=n_scenes, ok=len(rows), failures=failures, seconds=time.perf_counter() - t0)
    if rows:
        out.update(
            ratio_rot=float(np.sqrt(np.mean(col("rot1") / col("rot_bound")))),
            ratio_tra=float(np.sqrt(np.mean(col("tra1") / col("tra_bound")))),
            ratio_rot_pin=float(np.sqrt(np.mean(col("rot1") / col("rot_pin")))),
            ratio_tra_pin=float(np.sqrt(np.mean(col("tra1") / col("tra_pin")))),
            ratio_rot0=float(np.sqrt(np.mean(col("rot0") / col("rot_bound")))),
            ratio_tra0=float(np.sqrt(np.mean(col("tra0") / col("tra_bound")))),
            nees_he=float(np.mean(col("nees_he"))), nees_k=float(np.mean(col("nees_k"))),
            med_he=float(np.median(col("nees_he"))), med_k=float(np.median(col("nees_k"))),
            flagged=float(col("flagged").sum() / col("n").sum()), warned=float(np.mean(col("warned"))),
            not_converged=int(np.sum(~col("converged").astype(bool))), lens_share=float(np.mean(col("lens"))),
            crb_rot_deg=float(np.degrees(np.median(np.sqrt(col("rot_bound"))))),
            crb_tra_mm=float(1e3 * np.median(np.sqrt(col("tra_bound")))))
    return out


def judge(r: dict) -> list[str]:
    """The issue-8 targets this case misses (the large_sigma case keeps the stated, larger sigma
    by design, so its NEES is about 1/16 of the honest value: only its ratio is judged)."""
    miss = []
    if r["failures"]:
        miss.append(f"{len(r['failures'])} exits")
    if not r["ok"]:
        return miss
    if r["ratio_rot"] > RATIO or r["ratio_tra"] > RATIO:
        miss.append("error/bound")
    if r["case"] != "large_sigma":
        if not NEES_HE[0] <= r["nees_he"] <= NEES_HE[1]:
            miss.append("NEES hand-eye")
        if not NEES_K[0] <= r["nees_k"] <= NEES_K[1]:
            miss.append("NEES intrinsics")
    if r["flagged"] > FLAGGED:
        miss.append("false alarms")
    if r["case"] in ("small_sigma", "large_sigma") and r["warned"] < 1.0:
        miss.append("warning")
    if r["not_converged"]:
        miss.append("LM cap")
    return miss


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=100, help="scenes per case")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cases", default=None, help="comma-separated: " + ", ".join(CASES + LENS_CASES))
    p.add_argument("--lens", action="store_true", help="the lens cases (" + ", ".join(LENS_CASES) + ")")
    a = p.parse_args()
    cases = [c for c in (a.cases or ",".join(LENS_CASES if a.lens else CASES)).split(",") if c]
    for c in cases:
        if c not in CASES + LENS_CASES:
            p.error(f"unknown case {c!r}")
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for c in cases:
            results.append(run_case(c, a.scenes, a.seed, Path(tmp)))
    print(f"fg_handeye accuracy benchmark: {a.scenes} random scenes per case (seed {a.seed}); "
          f"bound: benchmarks/yardstick.py at the truth")
    print(f"{'case':16s}{'ok':>8s}{'rot/CRB':>9s}{'tra/CRB':>9s}{'(closed form)':>15s}"
          f"{'NEES he (med)':>16s}{'NEES K (med)':>15s}{'flagged':>9s}{'warned':>8s}{'lens':>6s}{'s':>6s}"
          f"{'pin rot/tra':>13s}  verdict")
    all_ok = True
    for r in results:
        miss = judge(r)
        all_ok &= not miss
        if not r["ok"]:
            print(f"{r['case']:16s}{r['ok']:>4d}/{r['scenes']:<3d} (every scene failed)  MISSED: {', '.join(miss)}")
            continue
        print(f"{r['case']:16s}{r['ok']:>4d}/{r['scenes']:<3d}{r['ratio_rot']:9.3f}{r['ratio_tra']:9.3f}"
              f"{r['ratio_rot0']:7.2f}/{r['ratio_tra0']:<7.2f}"
              f"{r['nees_he']:8.2f} ({r['med_he']:5.2f}){r['nees_k']:8.2f} ({r['med_k']:4.2f})"
              f"{100 * r['flagged']:8.2f}%{100 * r['warned']:7.0f}%{100 * r['lens_share']:5.0f}%{r['seconds']:6.0f}"
              f"{r['ratio_rot_pin']:7.2f}/{r['ratio_tra_pin']:<5.2f}  "
              f"{'ok' if not miss else 'MISSED: ' + ', '.join(miss)}")
    for r in results:
        for f in r["failures"][:5]:
            print("  FAILED", f)
    print("targets: rot/CRB, tra/CRB <= 1.1 (bound of the model the result estimated, with the prior it states); "
          "NEES hand-eye 4.5-8, intrinsics 3.5-7 (not for large_sigma, which keeps the stated larger sigma); "
          "flagged <= 1 %; no exits; small/large_sigma warn in every scene; 'pin': against the pinhole bound "
          "(no target: the cost of the default's nuisance lens, issue 20)")
    print("targets met" if all_ok else "TARGETS MISSED")
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
