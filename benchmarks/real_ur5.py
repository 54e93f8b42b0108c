"""OpenCV's seven hand-eye methods on the real UR5 capture (20 stations, eye-in-hand, 11 x 9 corners).

The capture (../shared/datasets/ur5_checkerboard_chjohnkim, see its SOURCE.txt) is converted
with fg_handeye.folder_import (poses "x, y, z, qx, qy, qz, qw" in metres = base_T_flange) and its
corners found by fg_handeye.vision.board (order made consistent across stations), into a
temporary folder: nothing is copied into the repository.

Per method (intrinsics and lens from cv2.calibrateCamera on all 20 stations, k3 held at 0):

- board-in-base spread: base_T_target[i] = base_T_flange[i] @ flange_T_camera @ camera_T_target[i]
  (camera_T_target from solvePnP), RMS rotation (deg) and translation (mm) about their mean;
- reprojection RMS (px): every corner of every station predicted from the method's hand-eye and
  board pose (its own for SHAH/LI, the mean over stations for calibrateHandEye) through
  calibrateCamera's intrinsics and lens, RMS of the 2-D residuals;
- leave-one-out prediction error (px): for each station i, calibrateCamera, PnP and the method
  without station i; station i's corners predicted with the mean board-in-base of the OTHER
  stations; RMS of the 2-D residuals over all corners of all stations;
- the difference of the method's flange_T_camera from the author's shipped result (ViSP,
  sample_output/hand2eye_transform.yaml): rotation (deg) and translation (mm).

fg_handeye's row plugs in as one more entry of SOLVERS once the graph takes boards (a function
``solve(dataset, idx) -> {name: (flange_T_camera, base_T_target, camera)}`` on the stations idx).

    python benchmarks/real_ur5.py [--data ../shared/datasets/ur5_checkerboard_chjohnkim]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from fg_handeye.dataset import Dataset
from fg_handeye.folder_import import import_folder
from fg_handeye.geometry import make_T, pose_error, quat_xyzw_to_matrix
from fg_handeye.target import Checkerboard
from fg_handeye.vision.board import detect_dataset_boards
from fg_handeye.vision.opencv_handeye import (CameraModel, mean_pose, opencv_methods, pose_spread, predict_corners,
                                              target_in_world)

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / ".." / "shared" / "datasets" / "ur5_checkerboard_chjohnkim"
AUTHOR = make_T(quat_xyzw_to_matrix([-0.513082, 0.495940, 0.497788, 0.492948]), [0.336266, -0.464124, 0.025891])

Result = tuple[np.ndarray, np.ndarray, CameraModel, np.ndarray]  # m_T_camera, w_T_target, camera, per-station w_T_target


def solve_opencv(ds: Dataset, idx: list[int]) -> dict[str, Result]:
    run = opencv_methods(ds, idx=idx)
    return {name: (r.m_T_camera, r.w_T_target, run.inputs.camera, target_in_world(run.inputs, r.m_T_camera))
            for name, r in run.results.items()}


SOLVERS: list[Callable[[Dataset, list[int]], dict[str, Result]]] = [solve_opencv]


def _rms(residuals: list[np.ndarray]) -> float:
    r = np.concatenate(residuals)
    return float(np.sqrt(np.mean(np.sum(r ** 2, axis=1))))


def run(data: Path) -> int:
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        res = import_folder(data / "sample_data", setup="eye_in_hand", target=Checkerboard(11, 9, 0.0424),
                            output=Path(tmp) / "ur5.yaml", image_glob="*.jpg", pose_suffix="_robot_pose.txt",
                            pose_layout="xyz_qxyzw", pose_unit="m")
        ds, reasons, order = detect_dataset_boards(res.dataset, workers=2)
    n = len(ds.stations)
    print(f"UR5 capture: {n} stations, board found in {n - len(reasons)}; {order.summary()}")
    every = list(range(n))
    full: dict[str, Result] = {}
    for solve in SOLVERS:
        full.update(solve(ds, every))
    cam = next(iter(full.values()))[2]
    print(f"calibrateCamera (20 stations): RMS {cam.rms_px:.3f} px; fx {cam.intrinsics.fx:.2f} fy "
          f"{cam.intrinsics.fy:.2f} cx {cam.intrinsics.cx:.2f} cy {cam.intrinsics.cy:.2f}; "
          f"k1 {cam.distortion[0]:.4f} k2 {cam.distortion[1]:.4f} p1 {cam.distortion[2]:.5f} p2 {cam.distortion[3]:.5f}")
    loo: dict[str, list[np.ndarray]] = {}
    for i in range(n):
        rest = [j for j in every if j != i]
        for solve in SOLVERS:
            for name, (m_T_c, _, cam_i, w_T_t_rest) in solve(ds, rest).items():
                uv = predict_corners(ds.stations[i], ds.target, ds.setup, m_T_c, mean_pose(w_T_t_rest), cam_i)
                loo.setdefault(name, []).append(uv - ds.stations[i].corners[:, 1:])
    print(f"{'method':<12} {'spread deg':>10} {'spread mm':>10} {'reproj px':>10} {'LOO px':>8} "
          f"{'vs author deg':>13} {'vs author mm':>12}")
    for name, (m_T_c, w_T_t, cam, per_station) in full.items():
        rot, tra = pose_spread(per_station)
        reproj = [predict_corners(s, ds.target, ds.setup, m_T_c, w_T_t, cam) - s.corners[:, 1:] for s in ds.stations]
        xi = pose_error(m_T_c, AUTHOR)
        print(f"{name:<12} {rot:>10.3f} {tra:>10.2f} {_rms(reproj):>10.3f} {_rms(loo[name]):>8.3f} "
              f"{np.degrees(np.linalg.norm(xi[:3])):>13.3f} {1e3 * np.linalg.norm(m_T_c[:3, 3] - AUTHOR[:3, 3]):>12.2f}")
    print(f"({time.perf_counter() - t0:.1f} s)")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT)
    args = p.parse_args(argv)
    if not (args.data / "sample_data").is_dir():
        print(f"the UR5 capture is not at {args.data}", file=sys.stderr)
        return 2
    return run(args.data)


if __name__ == "__main__":
    sys.exit(main())
