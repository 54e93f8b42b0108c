"""Each shared real capture imports through ``fg-handeye import-folder`` and ``detect`` (the recipes of
benchmarks/real_captures.py) and calibrates once: the board stays put in the base, the corners fit."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from fg_handeye.solve.pipeline import calibrate
from fg_handeye.core.geometry import inv_T, log_so3
from fg_handeye.vision.opencv_handeye import CameraModel, solve_pnp

pytest.importorskip("cv2")
ROOT = Path(__file__).resolve().parents[1]
DATASETS = ROOT / ".." / "shared" / "datasets"
_spec = importlib.util.spec_from_file_location("real_captures", ROOT / "benchmarks" / "real_captures.py")
real_captures = importlib.util.module_from_spec(_spec)
sys.modules["real_captures"] = real_captures   # its dataclasses look their module up
_spec.loader.exec_module(real_captures)

#: per capture: its images, and bounds set from the measured values (in brackets) with a margin a
#: wrong corner order, a transposed pose or a mis-read unit would blow through (degrees, metres)
EXPECT = {
    # board in base about the calibrated one: RMS rotation deg, translation mm; residual RMS px;
    # the hand-eye translation [mm] the capture's SOURCE.txt reports for OpenCV's Tsai
    "ur5_checkerboard_chjohnkim": dict(images=20, spread_deg=0.5, spread_mm=6.0, rms_px=0.2,   # (0.33, 4.04, 0.120)
                                       tsai_mm=None),
    # the KUKA's rotation spread 0.178 deg since issue 19's constant transform (fitted in the pixels'
    # metric at the reported poses; 0.050 in the robot error's): a wrong order at one station gives tens
    "kuka_checkerboard_rwhe": dict(images=28, spread_deg=0.3, spread_mm=1.5, rms_px=0.2,       # (0.178, 0.92, 0.103)
                                   tsai_mm=(14.5, -108.0, -82.0)),                              # (0.4 mm away)
}


@pytest.mark.parametrize("name", sorted(real_captures.RECIPES))
def test_shared_capture_imports_and_calibrates(name, tmp_path):
    if not (DATASETS / name).is_dir():
        pytest.skip(f"the shared capture {name} is not at {DATASETS / name} (../shared/datasets from the repository)")
    ds, lines = real_captures.import_capture(name, tmp_path, DATASETS)
    exp = EXPECT[name]
    assert f"found the checkerboard in {exp['images']} of {exp['images']} images" in " ".join(lines), lines
    cal = calibrate(ds)
    # the corners fit (with the robot's pose error estimated): a wrong order at one station, or a
    # pose read column-major, leaves tens of pixels
    assert cal.rms_px < exp["rms_px"], cal.rms_px
    # the board stays put in the base: each station's own board pose (PnP through the calibrated
    # camera, carried to the base through its reported pose and the hand-eye) about the calibrated one
    cam = CameraModel(intrinsics=cal.intrinsics, distortion=np.asarray(cal.lens.coefficients, float)[:5])
    rot, tra = [], []
    for st in ds.stations:
        w_T_t = st.base_T_flange @ cal.m_T_camera @ solve_pnp(st.corners, ds.target, cam, st.id)
        d = inv_T(cal.w_T_target) @ w_T_t
        rot.append(np.linalg.norm(log_so3(d[:3, :3])))
        tra.append(np.linalg.norm(d[:3, 3]))
    rot_deg = math.degrees(float(np.sqrt(np.mean(np.square(rot)))))
    tra_mm = 1e3 * float(np.sqrt(np.mean(np.square(tra))))
    assert rot_deg < exp["spread_deg"] and tra_mm < exp["spread_mm"], (rot_deg, tra_mm)
    if exp["tsai_mm"] is not None:   # SOURCE.txt's OpenCV run: fg_handeye within a few mm of it
        assert np.linalg.norm(cal.m_T_camera[:3, 3] * 1e3 - exp["tsai_mm"]) < 2.0, cal.m_T_camera[:3, 3]
    # the robot-error model travels in the result file: read back, its kriged poses (with the
    # model's joint estimate) fit the capture's corners far better than the reported ones (in
    # sample; benchmarks/real_captures.py measured 0.391 against 5.434 px on the UR5, 0.485 against
    # 1.716 on the KUKA, 2-D RMS)
    from fg_handeye.io.result import load_result

    cal.save(tmp_path / "result.yaml")
    back = load_result(tmp_path / "result.yaml")
    assert back.robot_error is not None and len(back.robot_error.station_ids) == cal.n_used
    at = back.for_reached_poses()
    every = list(range(len(ds.stations)))
    bare = real_captures.residuals(ds, every, real_captures.Answer(back.m_T_camera, back.w_T_target,
                                                                   back.intrinsics.vector(), back.lens))
    kriged = real_captures.residuals(ds, every, real_captures.Answer(at.m_T_camera, at.w_T_target,
                                                                     at.intrinsics.vector(), at.lens, cal=back))
    assert real_captures.rms(kriged) < 0.5 * real_captures.rms(bare), (real_captures.rms(kriged), real_captures.rms(bare))
