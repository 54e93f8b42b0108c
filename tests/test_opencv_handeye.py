"""OpenCV's hand-eye conventions both ways, and the seven methods on simulated board captures."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fg_handeye.io.dataset import Setup
from fg_handeye.errors import DegenerateMotionError, InvalidInputError
from fg_handeye.core.geometry import inv_T, pose_error
from fg_handeye.sim.board import simulate_board
from fg_handeye.vision.opencv_handeye import (METHODS, CameraModel, dataset_from_opencv, mean_pose,
                                              opencv_inputs, opencv_methods, poses_from_opencv, poses_to_opencv,
                                              pose_spread, predict_corners, robot_from_opencv, robot_to_opencv,
                                              run_method, target_in_world)

cv2 = pytest.importorskip("cv2")


def _errors(T_hat, T_true):
    xi = pose_error(T_hat, T_true)
    return np.degrees(np.linalg.norm(xi[:3])), 1e3 * np.linalg.norm(T_hat[:3, 3] - T_true[:3, 3])


def _exact(seed, setup, board="checkerboard"):
    ds, truth = simulate_board(seed=seed, setup=setup, board=board, sigma_px=1.0)
    st = tuple(replace(s, corners=c.copy()) for s, c in zip(ds.stations, truth.corners_true))
    return replace(ds, stations=st), truth, CameraModel(intrinsics=truth.intrinsics, distortion=truth.distortion)


@pytest.mark.parametrize("setup", [Setup.EYE_IN_HAND, Setup.EYE_TO_HAND], ids=lambda s: s.value)
@pytest.mark.parametrize("seed", range(3))
def test_every_method_recovers_exact_data(seed, setup):
    ds, truth, camera = _exact(seed, setup, "checkerboard" if seed % 2 else "charuco")
    run = opencv_methods(ds, camera)
    assert set(run.results) == set(METHODS)
    np.testing.assert_allclose(run.inputs.camera_T_target, truth.camera_T_target, atol=1e-6)  # LM stop
    for name, r in run.results.items():
        rot, tra = _errors(r.m_T_camera, truth.m_T_camera)
        assert rot < 1e-5 and tra < 1e-4, (name, rot, tra)
        rot, tra = _errors(r.w_T_target, truth.w_T_target)
        assert rot < 1e-5 and tra < 1e-4, (name, rot, tra)
        uv = predict_corners(ds.stations[0], ds.target, setup, r.m_T_camera, r.w_T_target, camera)
        np.testing.assert_allclose(uv, ds.stations[0].corners[:, 1:], atol=1e-4)


def test_the_eye_to_hand_trick_inverts_the_robot_poses():
    ds, truth, camera = _exact(4, Setup.EYE_TO_HAND)
    inputs = opencv_inputs(ds, camera)
    R, t = inputs.hand_eye_args()["R_gripper2base"], inputs.hand_eye_args()["t_gripper2base"]
    np.testing.assert_allclose(poses_from_opencv(R, t), inv_T(ds.base_T_flange()), atol=1e-12)
    R, t = inputs.robot_world_args()["R_base2gripper"], inputs.robot_world_args()["t_base2gripper"]
    np.testing.assert_allclose(poses_from_opencv(R, t), ds.base_T_flange(), atol=1e-12)  # flange_T_base inverted


@pytest.mark.parametrize("setup", [Setup.EYE_IN_HAND, Setup.EYE_TO_HAND], ids=lambda s: s.value)
def test_conversions_round_trip(setup):
    ds, truth, _ = _exact(5, setup)
    R, t = robot_to_opencv(ds.base_T_flange(), setup)
    np.testing.assert_allclose(robot_from_opencv(R, t, setup), ds.base_T_flange(), atol=1e-12)
    rvecs = [cv2.Rodrigues(r)[0] for r in R]  # Rodrigues vectors are accepted too
    np.testing.assert_allclose(robot_from_opencv(rvecs, t, setup), ds.base_T_flange(), atol=1e-9)
    R_c, t_c = poses_to_opencv(truth.camera_T_target)
    np.testing.assert_allclose(poses_from_opencv(R_c, t_c), truth.camera_T_target, atol=1e-15)
    back = dataset_from_opencv(R, t, setup=setup, image_size=ds.image_size, target=ds.target,
                               image_points=[s.corners[:, 1:].reshape(-1, 1, 2) for s in ds.stations],
                               ids=[s.corners[:, 0] for s in ds.stations], inverted=setup is Setup.EYE_TO_HAND)
    np.testing.assert_allclose(back.base_T_flange(), ds.base_T_flange(), atol=1e-12)
    for a, b in zip(back.stations, ds.stations):
        np.testing.assert_array_equal(a.corners, b.corners)
    with pytest.raises(InvalidInputError, match="3 rotations but 2 translations"):
        poses_from_opencv(R[:3], t[:2])
    with pytest.raises(InvalidInputError, match="unknown corner id"):
        dataset_from_opencv(R[:1], t[:1], setup=setup, image_size=ds.image_size, target=ds.target,
                            image_points=[np.zeros((3, 2))], ids=[[0, 1, 999]])


def test_calibrate_camera_and_methods_on_noisy_data():
    # 0.3 px noise, 25 stations: OpenCV's chain recovers the camera and the hand-eye closely
    ds, truth = simulate_board(seed=11, setup="eye_in_hand", board="checkerboard", n_stations=25, sigma_px=0.3)
    run = opencv_methods(ds)
    cam = run.inputs.camera
    assert abs(cam.intrinsics.fx - truth.intrinsics.fx) / truth.intrinsics.fx < 0.01
    assert abs(cam.distortion[0] - truth.distortion[0]) < 0.02
    assert cam.rms_px == pytest.approx(0.3 * np.sqrt(2), rel=0.15)  # RMS of 2-D residuals
    for name in ("TSAI", "PARK", "HORAUD", "DANIILIDIS", "SHAH"):
        rot, tra = _errors(run.results[name].m_T_camera, truth.m_T_camera)
        assert rot < 0.5 and tra < 5.0, (name, rot, tra)
        spread = pose_spread(target_in_world(run.inputs, run.results[name].m_T_camera))
        assert spread[0] < 0.5 and spread[1] < 5.0


def test_mean_pose_and_spread():
    rng = np.random.default_rng(0)
    from fg_handeye.core.geometry import exp_se3

    T0 = exp_se3([0.3, -0.2, 0.1, 0.5, 0.1, -0.3])
    Ts = np.stack([T0 @ exp_se3(np.r_[rng.normal(scale=1e-3, size=3), rng.normal(scale=1e-3, size=3)])
                   for _ in range(400)])
    rot, tra = _errors(mean_pose(Ts), T0)
    assert rot < 0.01 and tra < 0.3
    s_rot, s_tra = pose_spread(Ts)
    # RMS of a 3-D isotropic error of 1e-3 per axis: sqrt(3) mrad = 0.099 deg, sqrt(3) mm
    assert s_rot == pytest.approx(np.degrees(np.sqrt(3) * 1e-3), rel=0.1)
    assert s_tra == pytest.approx(np.sqrt(3), rel=0.1)


def test_too_few_stations_and_unknown_method():
    ds, truth, camera = _exact(6, Setup.EYE_IN_HAND)
    few = replace(ds, stations=ds.stations[:2])
    with pytest.raises(DegenerateMotionError, match="2 stations with a board pose"):
        opencv_methods(few, camera)
    with pytest.raises(DegenerateMotionError, match="at least 3"):
        opencv_methods(few)
    with pytest.raises(InvalidInputError, match="expected one of TSAI"):
        run_method(opencv_inputs(ds, camera), "MAGIC")


def test_cli_opencv_writes_every_method(tmp_path, capsys):
    from fg_handeye import cli
    from fg_handeye.io import files
    from fg_handeye.io.dataset import save_dataset
    from fg_handeye.core.geometry import make_T, quat_xyzw_to_matrix

    ds, truth = simulate_board(seed=8, setup="eye_to_hand", board="charuco", n_stations=20, sigma_px=0.3)
    save_dataset(ds, tmp_path / "d.yaml")
    assert cli.main(["opencv", str(tmp_path / "d.yaml"), "-o", str(tmp_path / "o.yaml")]) == 0
    out = capsys.readouterr().out
    assert "calibrateCamera on 20 stations" in out and all(m in out for m in METHODS)
    doc = files.read_document(tmp_path / "o.yaml")
    assert set(doc["methods"]) == set(METHODS) and doc["setup"] == "eye_to_hand"
    park = doc["methods"]["PARK"]
    assert park["hand_eye"]["frame"] == "base_T_camera" and park["target"]["frame"] == "flange_T_target"
    T = make_T(quat_xyzw_to_matrix(park["hand_eye"]["quaternion_xyzw"]), park["hand_eye"]["translation"])
    rot, tra = _errors(T, truth.m_T_camera)
    assert rot < 0.5 and tra < 10.0  # base_T_camera about a metre away, 0.3 px, 20 stations
    assert cli.main(["opencv", str(tmp_path / "d.yaml"), "-o", str(tmp_path / "nope" / "o.yaml")]) == 2
