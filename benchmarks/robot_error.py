"""The robot's error smooth over poses (fg_handeye/core/robot_error.py): honest in simulation?

Simulated eye-in-hand checkerboard captures (simulate_board, 20 free-motion stations, pixel
noise 0.2-0.5 px, not stated in the file, nor the robot's noise), the reported poses off the
reached ones by

- ``smooth``: a draw of the smooth-plus-independent model (smooth 0.1-0.4 deg / 0.5-2 mm per
  axis, correlation length 0.1-0.4 m and 30-90 deg, independent 0.005-0.02 deg / 0.02-0.1 mm):
  the kind of error the UR5 capture shows (benchmarks/real_ur5.py);
- ``white``: independent noise only, 0.1 deg / 0.5 mm per axis (tests/test_board_calibrate.py's
  case), where the smooth model must not be chosen by mistake (its test is at 1e-3).

Per kind: how often the calibration chose the smooth model, the hand-eye's mean NEES (6 for
honest error bars; 3-sigma band over N scenes 6 +- 3 sqrt(12 / N)) and RMS errors, of the
reported hand-eye (where the smooth model is chosen: the best constant transform at the
reported poses) and of the joint estimate under the model kept with it in memory
(``cal.robot_error.m_T_camera``, its covariance from ``joint_covariance``; "its joint estimate"),
beside the same with the smooth model switched off (independent noise estimated); and on the
first scenes of each kind, ``fg-handeye validate``'s consistency (5 folds) with and without it.

    python benchmarks/robot_error.py [--scenes 30] [--validate 4] [--setup eye_to_hand] [--kinds smooth,white]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace

import numpy as np

from fg_handeye.solve import board_calibrate as bc
from fg_handeye.solve.pipeline import calibrate
from fg_handeye.core.geometry import exp_se3, pose_error
from fg_handeye.sim.board import random_smooth_robot_error, simulate_board
from fg_handeye.solve.validate import validate


SETUP = "eye_in_hand"


def scene(kind: str, k: int):  # noqa: ANN201
    rng = np.random.default_rng(1000 + k)
    sigma = float(rng.uniform(0.2, 0.5))
    if kind == "smooth":
        model = random_smooth_robot_error(rng)
        ds, truth = simulate_board(setup=SETUP, seed=k, n_stations=20, sigma_px=sigma, robot_error=model)
    else:
        ds, truth = simulate_board(setup=SETUP, seed=k, n_stations=20, sigma_px=sigma)
        sig = np.r_[[np.radians(0.1)] * 3, [0.5e-3] * 3]
        ds = replace(ds, stations=tuple(replace(s, base_T_flange=s.base_T_flange @ exp_se3(rng.normal(0, sig)))
                                        for s in ds.stations))
    return replace(ds, pixel_sigma=None), truth


def run(n_scenes: int, n_validate: int, kinds: tuple[str, ...] = ("smooth", "white")) -> int:
    t0 = time.perf_counter()
    print(f"{SETUP}, {n_scenes} scenes per kind")
    limit = bc.MIN_SMOOTH_STATIONS
    print(f"{'robot error':<12} {'model':<22} {'smooth chosen':>13} {'NEES':>6} {'band':>13} "
          f"{'rot RMS deg':>11} {'tra RMS mm':>10}")
    for kind in kinds:
        chosen = -1
        for label, on in (("smooth model on", True), ("independent only", False)):
            if not on and kind == "white" and chosen == 0:
                print(f"{kind:<12} {label:<22} (the same calibrations: the smooth model was never chosen)")
                continue
            bc.MIN_SMOOTH_STATIONS = limit if on else 10 ** 9
            rows: dict[str, tuple[list, list, list]] = {"reported": ([], [], []), "joint": ([], [], [])}
            chosen = 0
            for k in range(n_scenes):
                ds, truth = scene(kind, k)
                cal = calibrate(ds)
                fit = cal.robot_error
                # the reported hand-eye (the best constant transform at the reported poses where the
                # smooth model is chosen) and the joint estimate under the model, kept with it
                joint = ((fit.m_T_camera, fit.joint_covariance[:6, :6]) if fit is not None
                         else (cal.m_T_camera, cal.cov_m_T_camera))
                for name, (X, C) in (("reported", (cal.m_T_camera, cal.cov_m_T_camera)), ("joint", joint)):
                    xi = pose_error(X, truth.m_T_camera)
                    rows[name][0].append(float(xi @ np.linalg.solve(C, xi)))
                    rows[name][1].append(np.linalg.norm(xi[:3]))
                    rows[name][2].append(np.linalg.norm(X[:3, 3] - truth.m_T_camera[:3, 3]))
                chosen += fit is not None
            half = 3 * math.sqrt(12 / n_scenes)
            for name in ("reported", "joint") if on else ("reported",):
                nees, rot, tra = rows[name]
                tag = label if name == "reported" else "  its joint estimate"
                print(f"{kind:<12} {tag:<22} {chosen:>6} of {n_scenes:<4} {np.mean(nees):>6.2f} "
                      f"{6 - half:>6.2f}-{6 + half:<6.2f} {np.degrees(np.sqrt(np.mean(np.square(rot)))):>11.4f} "
                      f"{1e3 * np.sqrt(np.mean(np.square(tra))):>10.3f}", flush=True)
    bc.MIN_SMOOTH_STATIONS = limit
    if n_validate:
        print(f"fg-handeye validate (5 folds) on the first {n_validate} scenes of each kind: consistency (1 is honest) "
              f"and prediction RMS px")
        for kind in kinds:
            for label, on in (("smooth model on", True), ("independent only", False)):
                bc.MIN_SMOOTH_STATIONS = limit if on else 10 ** 9
                cons, rms = [], []
                for k in range(n_validate):
                    ds, _ = scene(kind, k)
                    v = validate(ds, folds=5)
                    cons.append(v.consistency)
                    rms.append(math.sqrt(np.mean([h.rms_px ** 2 for h in v.stations])))
                print(f"  {kind:<8} {label:<18} consistency {' '.join(f'{c:.2f}' for c in cons)} (mean "
                      f"{np.mean(cons):.2f}); prediction RMS {np.mean(rms):.3f} px", flush=True)
        bc.MIN_SMOOTH_STATIONS = limit
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=30)
    p.add_argument("--validate", type=int, default=4)
    p.add_argument("--setup", choices=("eye_in_hand", "eye_to_hand"), default="eye_in_hand")
    p.add_argument("--kinds", default="smooth,white", help="comma-separated: smooth, white")
    a = p.parse_args(argv)
    global SETUP
    SETUP = a.setup
    return run(a.scenes, a.validate, tuple(a.kinds.split(",")))


if __name__ == "__main__":
    sys.exit(main())
