"""The hand-eye a user applies at the robot's reported poses (issue 19): the eye-to-hand robot
covariance against the simulator's truth, and the error bars of the best constant transform
under a smooth robot error (its sandwich covariance), by Monte Carlo."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from fg_handeye.core.camera import make_lens
from fg_handeye.core.geometry import exp_se3, inv_T, log_se3, pose_error
from fg_handeye.core.noise import pose_covariance
from fg_handeye.core.robot_error import RobotErrorModel
from fg_handeye.io.dataset import Setup, moving_frame
from fg_handeye.sim.board import simulate_board
from fg_handeye.solve.board_capture import board_capture, flange_map, robot_covariance_white
from fg_handeye.solve.board_noise import constant_transform, robot_cov_smooth
from fg_handeye.solve.graph import BoardEstimate, Params, refine_board

SMOOTH = RobotErrorModel(white_rot=math.radians(0.01), white_tra=0.05e-3, smooth_rot=math.radians(0.3),
                         smooth_tra=1.5e-3, length_m=0.3, length_rad=math.radians(60))


def test_the_eye_to_hand_robot_covariance_is_that_of_the_reported_poses():
    """Eye-to-hand, the graph's unknowns are ``w_T_m = inv(base_T_flange)``: the robot's per-axis
    noise (flange tangent, as the simulator draws it: reported = reached Exp(-delta)) maps to
    their tangent by ``Ad``.  Against 4000 draws per pose: the reached pose's tangent, whitened by
    ``pose_covariance``, has the identity for covariance (sampling sd 0.02; the unmapped diagonal
    is off by 10 or more), and ``flange_map`` gives the simulator's delta back."""
    rng = np.random.default_rng(0)
    ds, truth = simulate_board(setup="eye_to_hand", seed=2, n_stations=8, sigma_px=0.3,
                               robot_error=RobotErrorModel(white_rot=math.radians(0.1), white_tra=0.5e-3))
    b = board_capture(ds)
    T = ds.base_T_flange()[b.idx]
    rot, tra = math.radians(0.1), 0.5e-3
    C = pose_covariance(Setup.EYE_TO_HAND, T, rot, tra)
    np.testing.assert_array_equal(C, robot_covariance_white(b, rot, tra))
    diag = np.diag([rot ** 2] * 3 + [tra ** 2] * 3)
    for i in range(len(T)):
        delta = rng.normal(size=(4000, 6)) * np.sqrt(np.diag(diag))
        reported = moving_frame(Setup.EYE_TO_HAND, np.stack([T[i] @ exp_se3(-d) for d in delta]))
        reached = moving_frame(Setup.EYE_TO_HAND, T[i])
        eta = np.stack([log_se3(inv_T(R) @ reached) for R in reported])     # reached = reported Exp(eta)
        for cov, ok in ((C[i], True), (diag, False)):
            z = np.linalg.solve(np.linalg.cholesky(cov), eta.T).T
            dev = np.abs(z.T @ z / len(z) - np.eye(6)).max()
            assert (dev < 0.1) if ok else (dev > 10), (i, ok, dev)
    # the simulator's own robot error, back in the flange tangent through flange_map
    M = flange_map(b)
    for k, i in enumerate(b.idx):
        reached = moving_frame(Setup.EYE_TO_HAND, ds.stations[i].base_T_flange @ exp_se3(truth.robot_delta[i]))
        eta = log_se3(inv_T(b.w_T_m[k]) @ reached)
        d = truth.robot_delta[i]
        assert np.abs(M[6 * k:6 * k + 6, 6 * k:6 * k + 6] @ eta - d).max() < 1e-2 * np.abs(d).max()


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_the_reported_hand_eyes_error_bars_cover_a_smooth_robot_error(setup):
    """One capture's geometry (10 stations), the smooth robot error (0.3 deg / 1.5 mm, correlated
    over 0.3 m and 60 deg) and the pixel noise (0.18 and 0.42 px, alternate stations: one sigma per
    station) drawn again 30 times: the best constant
    transform (board_noise.constant_transform, the model and sigmas known) against the true
    hand-eye under its sandwich covariance.  The mean of 30 chi-square(6) is 6 +- 1.9 (3 sigma);
    measured 5.46 in both setups on these 30 draws, 5.70 and 5.97 on 150.  (With the camera fitted
    at the reported poses instead, board_noise.CONSTANT_CAMERA "free", the estimate is less linear
    in the errors: 7.02 and 7.75 on 120 draws.)  The pixels' own covariance misses the robot's
    error (mean NEES in the thousands)."""
    ds0, truth = simulate_board(setup=setup, seed=3, n_stations=10, sigma_px=0.0)
    L = np.linalg.cholesky(SMOOTH.covariance(ds0.base_T_flange()))
    rng = np.random.default_rng(1)
    sig = 0.3
    rel = np.where(np.arange(len(ds0.stations)) % 2 == 0, 0.6, 1.4)
    nees, nees_pixels = [], []
    for _ in range(30):
        d = (L @ rng.normal(size=len(L))).reshape(-1, 6)
        st = tuple(replace(s, base_T_flange=s.base_T_flange @ exp_se3(-d[i]),
                           corners=np.column_stack([c[:, 0],
                                                    c[:, 1:3] + sig * rel[i] * rng.normal(size=c[:, 1:3].shape)]))
                   for i, (s, c) in enumerate(zip(ds0.stations, truth.corners_true)))
        b = replace(board_capture(replace(ds0, stations=st)), rel=rel)
        K = b.model.vector(truth.intrinsics.vector(), make_lens("plumb_bob", truth.distortion))
        est = BoardEstimate(m_T_c=truth.m_T_camera, K=K, w_T_t=truth.w_T_target)
        gls = refine_board(b.problem(sig, robot_cov_smooth(b, SMOOTH)), est, Params(), covariance=False)
        ref, cov = constant_transform(b, gls, sig, SMOOTH, Params())
        xi = pose_error(ref.estimate.m_T_c, truth.m_T_camera)
        nees.append(xi @ np.linalg.solve(cov[:6, :6], xi))
        pixels = refine_board(b.problem(sig, None), est, Params())
        nees_pixels.append(xi @ np.linalg.solve(pixels.covariance[:6, :6], xi))
    assert 6 - 1.9 < np.mean(nees) < 6 + 1.9, nees
    assert np.mean(nees_pixels) > 100
