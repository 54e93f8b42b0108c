"""The hand-eye a user applies at the robot's reported poses (issue 19): simulation to keep the
real captures' choice honest.

Scenes: ``sim.board.random_board_scene`` (checkerboard or ChArUco, 8-30 free-motion stations
used, 0.2-1 px, a random plumb_bob lens), in each setup, with the reported poses off the reached
ones by

- ``independent``: independent noise per station (0.02-0.1 deg, 0.1-0.5 mm per axis:
  board_options.py's robot rows);
- ``smooth``: ``random_smooth_robot_error`` (smooth 0.1-0.4 deg / 0.5-2 mm per axis, correlated
  over 0.1-0.4 m and 30-90 deg, plus independent 0.005-0.02 deg / 0.02-0.1 mm);

neither ``pixel_sigma`` nor ``robot_sigma`` given.  Each scene has :data:`HELD` more stations,
drawn from the same workspace and the same robot error, that the calibration does not see: the
prediction of their true corners (no pixel noise) at their REPORTED poses from the hand-eye, the
board and the camera alone is the user's criterion.

Per method: the hand-eye's RMS rotation / translation error against the truth, the held-out
prediction RMS [px], and for fg_handeye the mean NEES of the reported hand-eye (6 dof) and its
RMS error over the Cramer-Rao bound of the model with the robot's noise (the graph's covariance
at the truth, the robot's covariance the true one: independent, or the smooth model's joint
covariance; a ratio of RMS error to RMS bound over the scenes).  fg_handeye's rows:

- ``fg_handeye``: the result file's hand-eye;
- ``fg robot metric``: where the smooth model is chosen, the constant transform in the robot
  error's metric (board_noise.CONSTANT_METRIC = "robot": the estimator before issue 19), else the
  same as the result;
- ``fg joint (GLS)``: where the smooth model is chosen, the joint estimate under it (what the
  error model pairs with, ``cal.robot_error.m_T_camera``), else the same as the result.

The three come from one calibration (board_calibrate's constant_transform wrapped to run both
metrics).

    python benchmarks/reported_handeye.py [--scenes 8] [--seed 0] [--setups eye_in_hand,eye_to_hand]
                                          [--kinds independent,smooth]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import replace

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from fg_handeye.core.camera import make_lens  # noqa: E402
from fg_handeye.core.geometry import pose_error  # noqa: E402
from fg_handeye.core.robot_error import RobotErrorModel  # noqa: E402
from fg_handeye.errors import HandEyeError  # noqa: E402
from fg_handeye.sim.board import random_board_scene, random_smooth_robot_error  # noqa: E402
from fg_handeye.solve import board_calibrate, board_noise  # noqa: E402
from fg_handeye.solve.board_capture import board_capture, robot_covariance_white  # noqa: E402
from fg_handeye.solve.graph import BoardEstimate, board_covariance_at  # noqa: E402
from fg_handeye.vision.opencv_handeye import CameraModel, opencv_methods, predict_corners  # noqa: E402

#: stations per scene held out of the calibration, predicted at their reported poses
HELD = 6

_VARIANTS: dict[str, tuple[np.ndarray, np.ndarray]] = {}
_constant_transform = board_noise.constant_transform


def _both_metrics(b, ref_gls, sigma, model, params):  # noqa: ANN001, ANN202
    """constant_transform in the robot error's metric and in the pixels' (the result's); records both."""
    keep = board_noise.CONSTANT_METRIC
    try:
        board_noise.CONSTANT_METRIC = "robot"
        r = _constant_transform(b, ref_gls, sigma, model, params)[0].estimate
        _VARIANTS["fg robot metric"] = (r.m_T_c, r.w_T_t)
        board_noise.CONSTANT_METRIC = "pixels"
        return _constant_transform(b, ref_gls, sigma, model, params)
    finally:
        board_noise.CONSTANT_METRIC = keep


def scene(setup: str, kind: str, seed: int, k: int):  # noqa: ANN201
    rng = np.random.default_rng([seed, k, ("eye_in_hand", "eye_to_hand").index(setup),
                                 ("independent", "smooth").index(kind)])
    mrng = np.random.default_rng([seed, k, 7])
    if kind == "smooth":
        model = random_smooth_robot_error(mrng)
    else:
        model = RobotErrorModel(white_rot=math.radians(mrng.uniform(0.02, 0.1)), white_tra=mrng.uniform(1e-4, 5e-4))
    n = int(rng.integers(8, 31))
    ds, truth = random_board_scene(rng, setup=setup, n_stations=n + HELD, robot_error=model)
    fit = replace(ds, stations=ds.stations[:n], pixel_sigma=None, robot_sigma=None)
    return ds, fit, truth, model, n


def bound(fit, truth, model: RobotErrorModel) -> np.ndarray:  # noqa: ANN001
    """The Cramer-Rao bound (hand-eye block, 6 x 6) at the truth, the robot's covariance the true one."""
    b = board_capture(fit)
    if model.smooth:
        S = board_noise.robot_cov_smooth(b, model)
    else:
        S = robot_covariance_white(b, model.white_rot, model.white_tra)
    K = b.model.vector(truth.intrinsics.vector(), make_lens("plumb_bob", truth.distortion))
    est = BoardEstimate(m_T_c=truth.m_T_camera, K=K, w_T_t=truth.w_T_target)
    return board_covariance_at(b.problem(truth.pixel_sigma, S), est)[:6, :6]


def held_rms(ds, truth, n: int, X: np.ndarray, B: np.ndarray, cam: CameraModel) -> tuple[float, int]:  # noqa: ANN001
    """Sum of squared errors [px^2] and the count of the held-out stations' true corners predicted at
    their reported poses."""
    ss, m = 0.0, 0
    for i in range(n, len(ds.stations)):
        st = ds.stations[i]
        if st.corners is None or len(st.corners) == 0:
            continue
        true = truth.corners_true[i]
        st = replace(st, corners=true)
        e = predict_corners(st, ds.target, ds.setup, X, B, cam) - true[:, 1:3]
        ss += float(np.sum(e ** 2))
        m += len(e)
    return ss, m


def run(n_scenes: int, seed: int, setups: tuple[str, ...], kinds: tuple[str, ...]) -> int:
    board_calibrate.constant_transform = _both_metrics
    t0 = time.perf_counter()
    print(f"{n_scenes} scenes per setup and robot error (seed {seed}), {HELD} held-out stations each; "
          f"neither noise given")
    for setup in setups:
        for kind in kinds:
            rows: dict[str, dict[str, list[float]]] = {}
            nees, crb_rot, crb_tra, chosen, fails = [], [], [], 0, []
            for k in range(n_scenes):
                ds, fit, truth, model, n = scene(setup, kind, seed, k)
                _VARIANTS.clear()
                try:
                    cal = board_calibrate.calibrate_board(fit)
                except HandEyeError as e:
                    fails.append(f"scene {k}: {type(e).__name__}: {e}")
                    continue
                cam = CameraModel(intrinsics=cal.intrinsics, distortion=np.asarray(cal.lens.coefficients, float))
                answers = {"fg_handeye": (cal.m_T_camera, cal.w_T_target, cam)}
                rf = cal.robot_error
                chosen += rf is not None
                answers["fg robot metric"] = (*_VARIANTS.get("fg robot metric", (cal.m_T_camera, cal.w_T_target)), cam)
                answers["fg joint (GLS)"] = ((rf.m_T_camera, rf.w_T_target, cam) if rf is not None
                                             else answers["fg_handeye"])
                try:
                    run_cv = opencv_methods(fit)
                    ccam = run_cv.inputs.camera
                    for name, r in run_cv.results.items():
                        answers[name] = (r.m_T_camera, r.w_T_target, ccam)
                except Exception as e:  # noqa: BLE001  (a method's failure is a result)
                    fails.append(f"scene {k}: OpenCV: {e}")
                for name, (X, B, c) in answers.items():
                    xi = pose_error(X, truth.m_T_camera)
                    ss, m = held_rms(ds, truth, n, X, B, c)
                    o = rows.setdefault(name, {"rot": [], "tra": [], "ss": [], "m": []})
                    o["rot"].append(float(xi[:3] @ xi[:3]))
                    o["tra"].append(float(xi[3:] @ xi[3:]))
                    o["ss"].append(ss)
                    o["m"].append(m)
                xi = pose_error(cal.m_T_camera, truth.m_T_camera)
                nees.append(float(xi @ np.linalg.solve(cal.cov_m_T_camera, xi)))
                C = bound(fit, truth, model)
                crb_rot.append(float(np.trace(C[:3, :3])))
                crb_tra.append(float(np.trace(C[3:, 3:])))
            s = len(nees)
            half = 3 * math.sqrt(12.0 / max(s, 1))
            print(f"\n## {setup}, {kind} robot error: {s} of {n_scenes} scenes solved, smooth model chosen in "
                  f"{chosen}; fg_handeye's mean NEES {np.mean(nees):.2f} (band {6 - half:.2f}-{6 + half:.2f}; "
                  f"per scene {' '.join(f'{x:.1f}' for x in nees)})")
            print(f"  {'method':<18} {'rot deg':>9} {'tra mm':>8} {'rot/CRB':>8} {'tra/CRB':>8} {'held-out px':>11}")
            for name, o in rows.items():
                r, t = math.sqrt(np.mean(o["rot"])), math.sqrt(np.mean(o["tra"]))
                px = math.sqrt(np.sum(o["ss"]) / max(np.sum(o["m"]), 1))
                ratio = (f"{r / math.sqrt(np.mean(crb_rot)):>8.2f} {t / math.sqrt(np.mean(crb_tra)):>8.2f}"
                         if len(o["rot"]) == len(crb_rot) else f"{'-':>8} {'-':>8}")
                print(f"  {name:<18} {math.degrees(r):>9.4f} {1e3 * t:>8.3f} {ratio} {px:>11.3f}")
            for f in fails[:4]:
                print(f"  {f}")
            print(f"  ({time.perf_counter() - t0:.0f} s so far)", flush=True)
    board_calibrate.constant_transform = _constant_transform
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--setups", default="eye_in_hand,eye_to_hand")
    p.add_argument("--kinds", default="independent,smooth")
    a = p.parse_args(argv)
    return run(a.scenes, a.seed, tuple(a.setups.split(",")), tuple(a.kinds.split(",")))


if __name__ == "__main__":
    sys.exit(main())
