"""Speed of a board calibration against OpenCV on the same corners, each a whole process (issue 21).

A simulated 30-station checkerboard capture like a real arm's (28 x 17 = 476 inner corners per
view, 14,280 corners, 1440 x 1080, eye-in-hand, 0.3 px, the robot's error smooth over poses as
simulate_board.random_smooth_robot_error draws it; no camera, no pixel_sigma, no robot_sigma
given: everything estimated, as for ../shared/datasets/ur5_checkerboard_chjohnkim), written to a
temporary folder as a dataset; then, in one run:

- ``fg-handeye calibrate DATASET -o result.yaml`` (``python -m fg_handeye.cli``), a fresh process;
- OpenCV on the same corners and poses (read from an .npz written beside the dataset), a fresh
  interpreter importing numpy and cv2 only: ``cv2.calibrateCamera`` on every station (k3 held,
  as fg_handeye's start does), ``solvePnP`` (IPPE, then LM refinement) per station and
  ``cv2.calibrateHandEye`` with its five methods; run before and after fg-handeye, the mean of
  the two (the machine's load drifts);
- ``fg-handeye validate DATASET`` (leave-one-out by 20 folds), a fresh process.

Printed: each wall time, fg-handeye / OpenCV (target <= 10) and validate / calibrate (target <= 10),
and the same as CPU time (user + system of each process): on a loaded machine OpenCV's wall time
is mostly waiting (0.7 s of CPU in 5-19 s here), so the CPU ratio is the steadier figure.

    python benchmarks/speed_board.py [--stations 30] [--cols 28] [--rows 17] [--seed 21] [--no-validate]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fg_handeye.io.dataset import Setup
from fg_handeye.sim.board import random_smooth_robot_error, simulate_board, write_board_simulation
from fg_handeye.core.target import Checkerboard

ROOT = Path(__file__).resolve().parents[1]

#: the OpenCV side, run as ``python -c`` (numpy and cv2 only, nothing of fg_handeye)
OPENCV = r"""
import sys
import numpy as np
import cv2
z = np.load(sys.argv[1])
n = int(z["n"])
obj = [z[f"obj{i}"] for i in range(n)]
img = [z[f"img{i}"] for i in range(n)]
size = tuple(int(v) for v in z["image_size"])
rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, size, None, None, flags=cv2.CALIB_FIX_K3)
R_t2c, t_t2c = [], []
for o, m in zip(obj, img):
    ok, rvec, tvec = cv2.solvePnP(o.astype(np.float64), m.astype(np.float64), K, dist, flags=cv2.SOLVEPNP_IPPE)
    rvec, tvec = cv2.solvePnPRefineLM(o.astype(np.float64), m.astype(np.float64), K, dist, rvec, tvec)
    R_t2c.append(cv2.Rodrigues(rvec)[0])
    t_t2c.append(tvec)
bTf = z["base_T_flange"]
R_g2b = [T[:3, :3] for T in bTf]
t_g2b = [T[:3, 3].reshape(3, 1) for T in bTf]
for m in ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS"):
    R, t = cv2.calibrateHandEye(R_g2b, t_g2b, R_t2c, t_t2c, method=getattr(cv2, "CALIB_HAND_EYE_" + m))
print(f"opencv: rms {rms:.3f} px, fx {K[0, 0]:.2f}, hand-eye t {np.ravel(t) * 1e3} mm")
"""


def write_capture(out: Path, stations: int, cols: int, rows: int, seed: int) -> tuple[Path, Path, int]:
    """The dataset (YAML) and the same corners and poses for OpenCV (.npz); the number of corners."""
    model = random_smooth_robot_error(np.random.default_rng(seed + 100))
    ds, truth = simulate_board(setup=Setup.EYE_IN_HAND, seed=seed, board=Checkerboard(cols, rows, 0.02),
                               n_stations=stations, image_size=(1440, 1080), sigma_px=0.3,
                               write_pixel_sigma=False, robot_error=model)
    ds_path, _ = write_board_simulation(out, ds, truth)
    arrays: dict[str, np.ndarray] = {"n": np.array(len(ds.stations)), "image_size": np.array(ds.image_size),
                                     "base_T_flange": ds.base_T_flange()}
    for i, st in enumerate(ds.stations):
        arrays[f"obj{i}"] = ds.target.points_target(st.corners[:, 0].astype(int)).astype(np.float32)
        arrays[f"img{i}"] = st.corners[:, 1:3].astype(np.float32).reshape(-1, 1, 2)
    npz = out / "corners.npz"
    np.savez(npz, **arrays)
    return ds_path, npz, sum(len(s.corners) for s in ds.stations)


#: the CPU time [s] (user + system) of the processes run so far, by :func:`timed`
CPU: list[float] = []


def timed(cmd: list[str], env: dict[str, str]) -> tuple[float, str]:
    """Wall time of one whole process [s] and its last output line (its CPU time, user + system,
    appended to :data:`CPU`: on a loaded machine the steadier figure); a failure stops the
    benchmark."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    run = subprocess.run(cmd, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    CPU.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    if run.returncode != 0:
        sys.exit(f"speed_board: {' '.join(cmd[:4])} ... failed ({run.returncode}):\n{run.stderr[-2000:]}")
    lines = [x for x in (run.stdout + run.stderr).splitlines() if x.strip()]
    return dt, lines[-1] if lines else ""


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--stations", type=int, default=30)
    p.add_argument("--cols", type=int, default=28)
    p.add_argument("--rows", type=int, default=17)
    p.add_argument("--seed", type=int, default=21)
    p.add_argument("--no-validate", action="store_true", help="skip the validate run")
    a = p.parse_args()
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        ds_path, npz, n_corners = write_capture(out, a.stations, a.cols, a.rows, a.seed)
        print(f"capture: {a.stations} stations, {n_corners} corners ({a.cols} x {a.rows} checkerboard), "
              f"no camera / pixel_sigma / robot_sigma given")
        cv_a, line = timed([py, "-c", OPENCV, str(npz)], env)
        print(f"OpenCV (calibrateCamera + 5 calibrateHandEye, fresh interpreter): {cv_a:.2f} s  [{line}]")
        fg, line = timed([py, "-m", "fg_handeye.cli", "calibrate", str(ds_path), "-o", str(out / "result.yaml")], env)
        print(f"fg-handeye calibrate (whole process): {fg:.2f} s  [{line}]")
        cv_b, _ = timed([py, "-c", OPENCV, str(npz)], env)
        cv = 0.5 * (cv_a + cv_b)
        print(f"OpenCV again: {cv_b:.2f} s; mean {cv:.2f} s")
        ratio = fg / cv
        print(f"fg-handeye / OpenCV = {ratio:.1f} (target <= 10)")
        print(f"CPU time (user + system): fg-handeye {CPU[1]:.2f} s, OpenCV {CPU[0]:.2f} / {CPU[2]:.2f} s: "
              f"ratio {CPU[1] / (0.5 * (CPU[0] + CPU[2])):.1f}")
        ok = ratio <= 10
        if not a.no_validate:
            val, line = timed([py, "-m", "fg_handeye.cli", "validate", str(ds_path)], env)
            print(f"fg-handeye validate (whole process): {val:.2f} s  [{line}]")
            print(f"validate / calibrate = {val / fg:.1f} (target <= 10); CPU time {CPU[3]:.2f} s, "
                  f"{CPU[3] / CPU[1]:.1f} x calibrate's (validate's own process only: its folds run in "
                  f"worker processes, whose time the wall ratio counts and this does not)")
            ok &= val / fg <= 10
    print("targets met" if ok else "TARGETS MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
