"""The board simulator: OpenCV's projection, free motions, partial views, a consistent truth."""

from __future__ import annotations

import numpy as np
import pytest

from fg_handeye import cli
from fg_handeye.io.dataset import Setup, load_dataset, moving_frame
from fg_handeye.core.geometry import log_so3
from fg_handeye.sim.board import LENS_K1, LENS_K2, LENS_P, monotonic_radius, project_plumb_bob, simulate_board
from fg_handeye.sim.point import load_truth
from fg_handeye.core.target import Charuco, Checkerboard

cv2 = pytest.importorskip("cv2")


@pytest.mark.parametrize("seed", range(5))
def test_projection_is_opencvs(seed):
    rng = np.random.default_rng(seed)
    p = np.column_stack([rng.uniform(-0.4, 0.4, (50, 2)), rng.uniform(0.5, 2, 50)])
    K = np.array([[800.0, 0, 330], [0, 790, 250], [0, 0, 1]])
    d = np.array([rng.uniform(-0.4, 0.1), rng.uniform(-0.1, 0.25), 1e-3, -8e-4, rng.uniform(-0.05, 0.05)])
    want, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, d)
    got = project_plumb_bob(p, [800.0, 790.0, 0.0, 330.0, 250.0], d)
    np.testing.assert_allclose(got, want.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize("seed", range(12))
def test_scene_follows_its_specification(seed):
    setup = Setup.EYE_IN_HAND if seed % 2 else Setup.EYE_TO_HAND
    board = "checkerboard" if seed % 4 < 2 else "charuco"
    ds, truth = simulate_board(seed=seed, setup=setup, board=board)
    n = len(ds.stations)
    assert 8 <= n <= 30 and 0.2 <= truth.pixel_sigma <= 1.0 == (ds.pixel_sigma is not None)
    k1, k2, p1, p2, k3 = truth.distortion
    assert LENS_K1[0] <= k1 <= LENS_K1[1] and LENS_K2[0] <= k2 <= LENS_K2[1] and max(abs(p1), abs(p2)) <= LENS_P
    assert k3 == 0 and truth.intrinsics.skew == 0
    # the truth closes the loop: w_T_target = w_T_m[i] @ m_T_camera @ camera_T_target[i]
    w_T_m = moving_frame(setup, ds.base_T_flange())
    loop = w_T_m @ truth.m_T_camera @ truth.camera_T_target
    np.testing.assert_allclose(loop, np.broadcast_to(truth.w_T_target, loop.shape), atol=1e-9)
    # free motions: every pair of stations differs in orientation (no pure translations)
    R = ds.base_T_flange()[:, :3, :3]
    angles = [np.linalg.norm(log_so3(R[i].T @ R[j])) for i in range(n) for j in range(i)]
    assert min(angles) > np.radians(0.5)
    # corners: the exact projections (plus noise), all in the image; partial views only for ChArUco
    w, h = ds.image_size
    for st, true, T in zip(ds.stations, truth.corners_true, truth.camera_T_target):
        pts = truth.target.points_target(true[:, 0].astype(int))
        c_p = (T[:3, :3] @ pts.T).T + T[:3, 3]
        assert (c_p[:, 2] > 0).all()
        np.testing.assert_allclose(project_plumb_bob(c_p, truth.intrinsics, truth.distortion), true[:, 1:], atol=1e-9)
        assert ((true[:, 1] > 0) & (true[:, 1] < w - 1) & (true[:, 2] > 0) & (true[:, 2] < h - 1)).all()
        np.testing.assert_array_equal(st.corners[:, 0], true[:, 0])
        if isinstance(truth.target, Checkerboard):
            assert len(true) == truth.target.n_points
    if isinstance(truth.target, Charuco):
        assert any(len(s.corners) < truth.target.n_points for s in ds.stations)


def test_noise_has_the_stated_sigma():
    ds, truth = simulate_board(seed=7, board="checkerboard", n_stations=30, sigma_px=0.6)
    r = np.concatenate([s.corners[:, 1:] - t[:, 1:] for s, t in zip(ds.stations, truth.corners_true)]).ravel()
    # thousands of coordinates: the sample sigma is within a few percent of 0.6
    assert abs(r.std() - 0.6) < 0.03 and abs(r.mean()) < 0.03


def test_lens_stays_monotonic_over_the_image():
    for seed in range(20):
        ds, truth = simulate_board(seed=seed, n_stations=8)
        r_lim = monotonic_radius(truth.distortion)
        # undistort the image corners: their radius must lie inside the monotonic zone
        w, h = ds.image_size
        corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float).reshape(-1, 1, 2)
        xy = cv2.undistortPoints(corners, truth.intrinsics.K(), truth.distortion,
                                 criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14))
        back = project_plumb_bob(np.c_[xy.reshape(-1, 2), np.ones(4)], truth.intrinsics, truth.distortion)
        np.testing.assert_allclose(back, corners.reshape(-1, 2), atol=1e-6)
        assert np.linalg.norm(xy.reshape(-1, 2), axis=1).max() < r_lim


def test_cli_simulate_board_writes_dataset_and_truth(tmp_path, capsys):
    assert cli.main(["simulate-board", "-o", str(tmp_path), "--board", "charuco", "--seed", "2",
                     "--stations", "9", "--setup", "eye_to_hand"]) == 0
    ds = load_dataset(tmp_path / "dataset.yaml")
    truth = load_truth(tmp_path / "truth.yaml")
    assert len(ds.stations) == 9 and ds.target.type == "charuco" and ds.setup is Setup.EYE_TO_HAND
    assert truth["target"]["frame"] == "flange_T_target" and truth["hand_eye"]["frame"] == "base_T_camera"
    assert len(truth["distortion"]["coefficients"]) == 5
    assert cli.main(["simulate-board", "-o", str(tmp_path), "--stations", "2"]) == 2
    assert "--stations: expected at least 3" in capsys.readouterr().err
