"""OpenCV's seven hand-eye methods on the real UR5 capture (20 stations, eye-in-hand, 11 x 9 corners).

The capture (../shared/datasets/ur5_checkerboard_chjohnkim, see its SOURCE.txt) is converted
with fg_handeye.io.folder_import (poses "x, y, z, qx, qy, qz, qw" in metres = base_T_flange) and its
corners found by fg_handeye.vision.board (order made consistent across stations), into a
temporary folder: nothing is copied into the repository.

Per method (intrinsics and lens from cv2.calibrateCamera on all 20 stations, k3 held at 0):

- board-in-base spread: base_T_target[i] = base_T_flange[i] @ flange_T_camera @ camera_T_target[i]
  (camera_T_target from solvePnP), RMS rotation (deg) and translation (mm) about their mean;
- reprojection RMS (px): every corner of every station predicted from the method's hand-eye and
  board pose (its own for SHAH/LI, the mean over stations for calibrateHandEye) through
  calibrateCamera's intrinsics and lens, RMS of the 2-D residuals;
- leave-one-out prediction error (px): for each station i, calibrateCamera, PnP and the method
  without station i; station i's corners predicted at its reported pose with the mean
  board-in-base of the OTHER stations (fg_handeye: its own board estimate; both are what a user
  of the result gets); RMS of the 2-D residuals over all corners of all stations;
- kriged (px): the same at the pose a robot error model expects the robot to reach when it
  reports station i's pose: fg_handeye's own (``Calibration.reached_pose``: the smooth robot
  error found at the other stations, kriged to station i), and, to separate the error model from
  the joint estimate, DANIILIDIS and PARK with the same robot error model fitted to their own
  pose residuals after the fact (``KRIGED``);
- the difference of the method's flange_T_camera from the author's shipped result (ViSP,
  sample_output/hand2eye_transform.yaml): rotation (deg) and translation (mm).

fg_handeye's row plugs in as one more entry of SOLVERS once the graph takes boards (a function
``solve(dataset, idx) -> {name: (flange_T_camera, base_T_target, camera)}`` on the stations idx).

    python benchmarks/real_ur5.py [--data ../shared/datasets/ur5_checkerboard_chjohnkim]
"""

from __future__ import annotations

import argparse
import struct
from dataclasses import replace
import sys
import tempfile
import time
import zlib
from pathlib import Path
from typing import Callable

import numpy as np

from fg_handeye.io.dataset import Dataset
from fg_handeye.io.folder_import import import_folder
from fg_handeye.core.geometry import make_T, pose_error, quat_xyzw_to_matrix
from fg_handeye.core.target import Checkerboard
from fg_handeye.vision.board import detect_dataset_boards
from fg_handeye.vision.opencv_handeye import (CameraModel, mean_pose, opencv_methods, pose_spread, predict_corners,
                                              target_in_world)

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / ".." / "shared" / "datasets" / "ur5_checkerboard_chjohnkim"
if not DEFAULT.is_dir():   # a git worktree: /work/wt/NAME
    DEFAULT = ROOT.parents[1] / "shared" / "datasets" / "ur5_checkerboard_chjohnkim"
AUTHOR = make_T(quat_xyzw_to_matrix([-0.513082, 0.495940, 0.497788, 0.492948]), [0.336266, -0.464124, 0.025891])

Result = tuple[np.ndarray, np.ndarray, CameraModel, np.ndarray]  # m_T_camera, w_T_target, camera, per-station w_T_target


def solve_opencv(ds: Dataset, idx: list[int]) -> dict[str, Result]:
    run = opencv_methods(ds, idx=idx)
    return {name: (r.m_T_camera, r.w_T_target, run.inputs.camera, target_in_world(run.inputs, r.m_T_camera))
            for name, r in run.results.items()}


#: fg_handeye's calibrations of the last call, by name (their covariances and noise estimates)
FG: dict[str, object] = {}


def _subset(ds: Dataset, idx: list[int]) -> Dataset:
    from dataclasses import replace

    return replace(ds, stations=tuple(ds.stations[i] for i in idx))


def solve_fg(ds: Dataset, idx: list[int], camera_prior=None) -> dict[str, Result]:  # noqa: ANN001
    """fg_handeye: the board in the factor graph (lens k1 k2 p1 p2 and the robot's noise estimated)."""
    from dataclasses import replace

    from fg_handeye.solve.pipeline import calibrate
    from fg_handeye.vision.opencv_handeye import opencv_inputs

    sub = _subset(ds, idx)
    if camera_prior is not None:
        sub = replace(sub, camera=camera_prior)
    cal = calibrate(sub)
    name = "fg_handeye" if camera_prior is None else "fg+prior"
    FG[name] = cal
    cam = CameraModel(intrinsics=cal.intrinsics, distortion=np.asarray(cal.lens.coefficients, float))
    inputs = opencv_inputs(sub, cam)
    return {name: (cal.m_T_camera, cal.w_T_target, cam, target_in_world(inputs, cal.m_T_camera))}


def matlab_prior():  # noqa: ANN201
    """The author's MATLAB camera (SOURCE.txt; 1-based principal point made OpenCV's) as a prior with
    sigma: 5 px on the focal lengths and the principal point, 0.01 on k1, k2, 1e-3 on p1, p2."""
    from fg_handeye.core.camera import make_lens
    from fg_handeye.io.dataset import CameraPrior, Intrinsics

    intr = Intrinsics(fx=1748.594, fy=1749.605, skew=0.0, cx=712.051 - 1, cy=494.770 - 1)
    lens = make_lens("plumb_bob", [-0.28182, 0.19421, 0.0, 0.0, 0.0], [0.01, 0.01, 1e-3, 1e-3, 0.0])
    return CameraPrior(intrinsics=intr, sigma=np.array([5.0, 5.0, 0.0, 5.0, 5.0]), lens=lens)


SOLVERS: list[Callable[[Dataset, list[int]], dict[str, Result]]] = [solve_fg, solve_opencv]

#: OpenCV methods whose leave-one-out is also measured with the robot error model of
#: fg_handeye/core/robot_error.py fitted, after the fact, to their own pose residuals: how much of
#: fg_handeye's prediction is the error model, how much the joint estimate
KRIGED = ("DANIILIDIS", "PARK")


def kriged_pose(ds: Dataset, rest: list[int], i: int, m_T_camera: np.ndarray, w_T_target: np.ndarray,
                w_T_target_rest: np.ndarray) -> np.ndarray:
    """Station i's base_T_flange corrected by the smooth robot error (REML, robot_error.py) of the
    pose residuals the stations ``rest`` leave with a method's hand-eye and board: station j's
    flange pose as its own board pose says, ``w_T_target w_T_target_rest[j]^-1 base_T_flange[j]``
    (eye-in-hand), off the reported one."""
    from fg_handeye.core import robot_error
    from fg_handeye.core.geometry import adjoint, exp_se3, inv_T, log_se3

    F = np.stack([ds.stations[j].base_T_flange for j in rest])
    G = w_T_target @ inv_T(w_T_target_rest) @ F
    d = np.stack([log_se3(inv_T(F[k]) @ G[k]) for k in range(len(rest))])
    A = np.zeros((6 * len(rest), 12))
    for k in range(len(rest)):
        A[6 * k:6 * k + 6, :6] = -adjoint(m_T_camera)
        A[6 * k:6 * k + 6, 6:] = adjoint(inv_T(G[k]) @ w_T_target)
    model, _ = robot_error.fit(F, d, A, smooth=True)
    delta, _, _ = robot_error.RobotErrorFit(model=model, base_T_flange=F, delta=d).predict(
        ds.stations[i].base_T_flange[None])
    return ds.stations[i].base_T_flange @ exp_se3(delta[0])


# --- the author's MATLAB files (MAT v5, zlib-compressed elements): read here, nowhere else


def _elements(buf: bytes):  # noqa: ANN202
    k = 0
    while k + 8 <= len(buf):
        t, n = struct.unpack_from("<II", buf, k)
        if t >> 16:  # small data element: type and size packed in 4 bytes
            yield t & 0xFFFF, buf[k + 4:k + 4 + (t >> 16)]
            k += 8
            continue
        yield t, buf[k + 8:k + 8 + n]
        k += 8 + n + (-n % 8 if t != 15 else 0)

_DT = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 9: "f8", 12: "i8", 13: "u8"}

def read_mat(path: Path) -> dict:
    data = open(path, "rb").read()[128:]
    out = {}
    for t, body in _elements(data):
        if t == 15:
            body = zlib.decompress(body)
            t, body = next(_elements(body))
        if t != 14:
            continue
        sub = list(_elements(body))
        dims = np.frombuffer(sub[1][1], "<i4")
        name = sub[2][1].decode()
        if len(sub) > 3 and sub[3][0] in _DT:
            arr = np.frombuffer(sub[3][1], "<" + _DT[sub[3][0]]).astype(float)
            out[name] = arr.reshape(tuple(dims), order="F")
        else:
            out[name] = None
    return out



def matlab_comparison(data: Path, ds: Dataset, cam: CameraModel) -> None:
    """Our corners and camera against the author's MATLAB cameraCalibrator (sample_output/*.mat)."""
    out = data / "sample_data" / "sample_output"
    if not (out / "imagePoints.mat").is_file():
        return
    # MATLAB: 1-based pixels; its image order is the file names' lexicographic order (SOURCE.txt)
    pts = read_mat(out / "imagePoints.mat")["imagePoints"] - 1.0
    names = sorted(s.id for s in ds.stations)
    d = []
    for k, name in enumerate(names):
        mine = next(s for s in ds.stations if s.id == name).corners[:, 1:]
        theirs = pts[:, :, k][np.isfinite(pts[:, :, k]).all(axis=1)]
        d.extend(np.linalg.norm(theirs[:, None] - mine[None], axis=2).min(axis=1))
    d = np.array(d)
    print(f"corners vs MATLAB's detectCheckerboardPoints (imagePoints.mat, {len(d)} corners, NaN skipped, "
          f"matched by nearest): RMS {np.sqrt(np.mean(d ** 2)):.3f} px, max {d.max():.3f} px")
    K = read_mat(out / "camera_params.mat")["K"]
    rad = read_mat(out / "camera_params.mat")["radial_distortion"].ravel()
    print(f"MATLAB camera (0-based): fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2] - 1:.2f} cy {K[1, 2] - 1:.2f}; "
          f"k1 {rad[0]:.4f} k2 {rad[1]:.4f}, no tangential")
    from fg_handeye.vision.opencv_handeye import calibrate_camera

    zt = calibrate_camera(ds, zero_tangent=True)
    i = zt.intrinsics
    print(f"calibrateCamera with p1 = p2 = 0 (MATLAB's model): RMS {zt.rms_px:.3f} px; fx {i.fx:.2f} fy {i.fy:.2f} "
          f"cx {i.cx:.2f} cy {i.cy:.2f}; k1 {zt.distortion[0]:.4f} k2 {zt.distortion[1]:.4f}")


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
    cam = full["TSAI"][2]
    print(f"calibrateCamera (20 stations): RMS {cam.rms_px:.3f} px; fx {cam.intrinsics.fx:.2f} fy "
          f"{cam.intrinsics.fy:.2f} cx {cam.intrinsics.cx:.2f} cy {cam.intrinsics.cy:.2f}; "
          f"k1 {cam.distortion[0]:.4f} k2 {cam.distortion[1]:.4f} p1 {cam.distortion[2]:.5f} p2 {cam.distortion[3]:.5f}")
    matlab_comparison(data, ds, cam)
    loo: dict[str, list[np.ndarray]] = {}
    for i in range(n):
        rest = [j for j in every if j != i]
        for solve in SOLVERS:
            for name, (m_T_c, w_T_t, cam_i, w_T_t_rest) in solve(ds, rest).items():
                # OpenCV: the mean board-in-base of the other stations; fg_handeye: its own board estimate,
                # at the pose the robot is expected to reach when it reports station i's pose (its error
                # model, fitted without station i: the smooth robot error where one was found)
                board = w_T_t if name.startswith("fg") else mean_pose(w_T_t_rest)
                st = ds.stations[i]
                uv = predict_corners(st, ds.target, ds.setup, m_T_c, board, cam_i)
                loo.setdefault(name, []).append(uv - st.corners[:, 1:])
                if name.startswith("fg"):   # at the pose its error model expects the robot to reach, with the
                    # hand-eye and board its station errors belong to (Calibration.for_reached_poses)
                    c = FG[name]
                    if c.robot_error is not None:
                        m_T_c, board = c.for_reached_poses().m_T_camera, c.for_reached_poses().w_T_target
                        st_k = replace(st, base_T_flange=c.reached_pose(st.base_T_flange)[0])
                    else:
                        st_k = st
                elif name in KRIGED:        # the same robot error model fitted to OpenCV's pose residuals
                    st_k = replace(st, base_T_flange=kriged_pose(ds, rest, i, m_T_c, board, w_T_t_rest))
                else:
                    continue
                uv = predict_corners(st_k, ds.target, ds.setup, m_T_c, board, cam_i)
                loo.setdefault(name + "+kriged", []).append(uv - st.corners[:, 1:])
    print("reproj px: in sample, at the reported poses; LOO px: the held-out station predicted at its reported "
          "pose (the result's hand-eye and board alone); kriged px: at the pose the robot error model expects")
    print(f"{'method':<12} {'spread deg':>10} {'spread mm':>10} {'reproj px':>10} {'LOO px':>8} {'kriged px':>9} "
          f"{'vs author deg':>13} {'vs author mm':>12}")
    for name, (m_T_c, w_T_t, cam, per_station) in full.items():
        rot, tra = pose_spread(per_station)
        reproj = [predict_corners(s, ds.target, ds.setup, m_T_c, w_T_t, cam) - s.corners[:, 1:] for s in ds.stations]
        xi = pose_error(m_T_c, AUTHOR)
        kr = f"{_rms(loo[name + '+kriged']):>9.3f}" if name + "+kriged" in loo else f"{'-':>9}"
        print(f"{name:<12} {rot:>10.3f} {tra:>10.2f} {_rms(reproj):>10.3f} {_rms(loo[name]):>8.3f} {kr} "
              f"{np.degrees(np.linalg.norm(xi[:3])):>13.3f} {1e3 * np.linalg.norm(m_T_c[:3, 3] - AUTHOR[:3, 3]):>12.2f}")
    print(f"fg_handeye leave-one-out: {_rms(loo['fg_handeye']):.3f} px at the held-out station's reported pose "
          f"(the result file's hand-eye and board, what a user of the reported poses gets), "
          f"{_rms(loo['fg_handeye+kriged']):.3f} px with the robot error model kriged to it (Calibration.reached_pose)")
    for name in KRIGED:
        print(f"{name} with fg_handeye's robot error model fitted to its pose residuals (REML, kriged to the "
              f"held-out pose): LOO {_rms(loo[name + '+kriged']):.3f} px")
    full_fg = solve_fg(ds, every)
    cal = FG["fg_handeye"]
    for note in cal.notes:
        print(f"  note: {note}")
    solve_fg(ds, every, matlab_prior())
    cal_p = FG["fg+prior"]
    sd = np.sqrt(np.diag(cal.cov_m_T_camera))
    print(f"fg_handeye flange_T_camera: t = {np.round(cal.m_T_camera[:3, 3] * 1e3, 2)} mm +- {np.round(sd[3:] * 1e3, 2)} mm "
          f"(camera axes), rotation 1 sigma {np.round(np.degrees(sd[:3]), 3)} deg; pixel sigma {cal.pixel_sigma:.3f} px"
          + (f", robot noise {np.degrees(cal.robot_sigma_estimated[0]):.3g} deg / "
             f"{cal.robot_sigma_estimated[1] * 1e3:.3g} mm per axis" if cal.robot_sigma_estimated else ""))
    xi = pose_error(cal_p.m_T_camera, cal.m_T_camera)
    both = np.sqrt(np.diag(cal.cov_m_T_camera) + np.diag(cal_p.cov_m_T_camera))
    z = np.abs(xi) / both
    print(f"with the author's camera as a prior: differs by {np.round(np.degrees(xi[:3]), 3)} deg, "
          f"{np.round(xi[3:] * 1e3, 2)} mm: {np.round(z, 2)} combined sigmas (target: all <= 3)")
    del full_fg
    fit = cal.robot_error
    if fit is not None and fit.m_T_camera is not None:
        gls_cam = CameraModel(intrinsics=cal.intrinsics, distortion=np.asarray(cal.lens.coefficients, float))
        reproj = [predict_corners(s, ds.target, ds.setup, fit.m_T_camera, fit.w_T_target, gls_cam) - s.corners[:, 1:]
                  for s in ds.stations]
        xi = pose_error(fit.m_T_camera, AUTHOR)
        print(f"fg_handeye's estimate under the error model (GLS, kept with it in memory, not reported): in sample at "
              f"the reported poses {_rms(reproj):.3f} px; vs author {np.degrees(np.linalg.norm(xi[:3])):.3f} deg, "
              f"{1e3 * np.linalg.norm(fit.m_T_camera[:3, 3] - AUTHOR[:3, 3]):.2f} mm")
    from fg_handeye.solve.validate import validate

    v = validate(ds)
    print(f"fg-handeye validate (leave-one-out): consistency {v.consistency:.3f} (3-sigma range "
          f"{v.expected_range[0]:.3f}-{v.expected_range[1]:.3f}), prediction RMS {np.sqrt(2) * np.sqrt(np.mean([h.rms_px**2 for h in v.stations])):.3f} px (2-D)")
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
