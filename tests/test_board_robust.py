"""Boards: a corner or a station that disagrees is flagged, and the answer stays within its error
bars; good corners are rarely flagged.  Against the simulator's truth."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fg_handeye import cli
from fg_handeye.solve.pipeline import calibrate
from fg_handeye.io.dataset import save_dataset
from fg_handeye.core.geometry import exp_se3, pose_error
from fg_handeye.io.result import load_result
from fg_handeye.sim.board import move_corners, simulate_board

#: chi-square with 6 dof, 99.9 %: a capture's hand-eye NEES beyond it is a failure of the error bars
CHI2_6_999 = 22.46


def _spoil(ds, rng, n_corners=3, pose_error_xi=None, robot=None):
    """Reported poses off by the robot's noise (``robot``: per-axis rad, m), one station's pose
    wrong by ``pose_error_xi``, and ``n_corners`` corners (in other stations) moved 5-30 px."""
    st = list(ds.stations)
    if robot is not None:
        sig = np.r_[[robot[0]] * 3, [robot[1]] * 3]
        st = [replace(s, base_T_flange=s.base_T_flange @ exp_se3(rng.normal(0, sig))) for s in st]
    wrong = None
    if pose_error_xi is not None:
        wrong = int(rng.integers(len(st)))
        st[wrong] = replace(st[wrong], base_T_flange=st[wrong].base_T_flange @ exp_se3(pose_error_xi))
    moved = move_corners(st, rng, rng.choice([i for i in range(len(st)) if i != wrong], n_corners, replace=False))
    return replace(ds, stations=tuple(st)), (None if wrong is None else st[wrong].id), moved


@pytest.mark.parametrize("seed,setup,board", [(0, "eye_in_hand", "checkerboard"), (1, "eye_to_hand", "charuco"),
                                              (2, "eye_in_hand", "charuco")])
def test_outlier_corners_and_a_wrong_station_are_flagged(seed, setup, board):
    """Robot noise 0.1 deg / 0.5 mm per axis (estimated), one station's pose wrong by 0.7 deg and
    5 mm (7 and 10 of its sigmas), three corners moved 5-30 px: all four are named and the hand-eye
    stays within its error bars (measured NEES 9.5, 1.9, 5.7; a good station also flagged in the
    first)."""
    ds, truth = simulate_board(seed=seed, setup=setup, board=board, n_stations=14, sigma_px=0.4)
    rng = np.random.default_rng(100 + seed)
    bad, wrong, moved = _spoil(ds, rng, pose_error_xi=np.r_[np.radians([0.0, 0.7, 0.0]), 0.005, 0, 0],
                               robot=(np.radians(0.1), 0.5e-3))
    cal = calibrate(replace(bad, pixel_sigma=None))
    flagged = [s.id for s in cal.stations if s.outlier]
    found = {(s.id, i) for s in cal.stations for i in s.rejected_corners}
    assert wrong in flagged and len(flagged) <= 2, flagged
    assert moved <= found and len(found - moved) <= 1, (moved, found)
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    assert xi @ np.linalg.solve(cal.cov_m_T_camera, xi) < CHI2_6_999
    assert any(wrong in n and "outlier station" in n for n in cal.notes)


def test_the_cli_names_what_it_rejected(tmp_path, capsys):
    ds, truth = simulate_board(seed=5, n_stations=12, sigma_px=0.5)
    bad, wrong, moved = _spoil(ds, np.random.default_rng(5), pose_error_xi=np.r_[0, 0, np.radians(2.0), 0, 0, 0.02])
    p, out = tmp_path / "board.yaml", tmp_path / "r.yaml"
    save_dataset(bad, p)
    assert cli.main(["calibrate", str(p), "-o", str(out)]) == 0
    text = capsys.readouterr()
    printed = text.out + text.err
    assert f"skipped {wrong}: rejected as an outlier station" in printed
    assert "outlier corner(s)" in printed and all(sid in printed for sid, _ in moved)
    cal = load_result(out)
    assert [s.id for s in cal.stations if s.outlier] == [wrong]
    assert {(s.id, i) for s in cal.stations for i in s.rejected_corners} == moved
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    assert xi @ np.linalg.solve(cal.cov_m_T_camera, xi) < CHI2_6_999


def test_good_corners_are_rarely_flagged():
    """Clean captures, 0.2-1 px (stated) and no robot noise: at 1e-4 false alarms per corner the
    2590 corners of these captures expect 0.26 false corners (measured 0); a station false alarm
    (1e-3 each, 56 stations) is rarer still.  Poisson(0.3) > 2 has probability 0.4 %."""
    n_corners, flagged_corners, flagged_stations = 0, 0, 0
    for seed in range(4):
        ds, _ = simulate_board(seed=seed + 20, n_stations=14, board="checkerboard" if seed % 2 else "charuco")
        cal = calibrate(ds)
        n_corners += sum(len(s.corners) for s in ds.stations)
        flagged_corners += sum(len(s.rejected_corners) for s in cal.stations)
        flagged_stations += sum(s.outlier for s in cal.stations)
    assert n_corners > 2000
    assert flagged_corners <= 2 and flagged_stations <= 1, (flagged_corners, flagged_stations)


@pytest.mark.parametrize("seed", [1, 4])
def test_exact_poses_under_tiny_pixel_noise_pass_the_pose_test(seed):
    """Eye-to-hand, 0.02 px (the rendered images' noise), poses exact, neither sigma given: the
    robot's sigma goes to its floor, far below what the corners resolve, and the pose test's
    statistics must stay chi-square there: no station set aside, none counted as disagreeing.
    (Computed from the pose priors' rows, (I - H)^-1 with H -> I lost its digits: 10 (seed 1) and
    4 (seed 4, all 4 rejected) of 16 good stations failed the test, and 4-12 in every seed 0-7.)"""
    import math

    from fg_handeye.solve import board_calibrate as bc
    from fg_handeye.solve.graph import Params

    ds, _ = simulate_board(seed=seed, setup="eye_to_hand", sigma_px=0.02, write_pixel_sigma=False, n_stations=16)
    b = bc.board_capture(ds)
    *_, rej = bc.reject_outliers(b, bc.board_start(b), 1.0, math.radians(0.05), 0.5e-3, Params(), {})
    assert rej.stations == {} and rej.pose_spread == 0
    assert calibrate(ds).n_used == 16


@pytest.mark.parametrize("seed", [0, 2])
def test_an_outlier_corner_does_not_pass_for_a_noisy_image(seed):
    """One corner moved 20-30 px in each of 3 of 12 stations, iid 0.3 px otherwise: the robust
    rounds' per-station scales (each station's pose fitted to its own corners) must find one
    scale for every image.  (Before the own fit left such corners out, they pulled the station's
    pose and every residual with it: those stations came out 1.2-2.3x, the others 0.75-0.97x, and
    the good corners of the latter were then tested at too small a sigma: 18 false corners in the
    40 dirty scenes of board_outliers.py, design 1e-4 per corner, against 3 without outliers.)"""
    import math

    from fg_handeye.solve import board_calibrate as bc
    from fg_handeye.solve.graph import Params, refine_board

    ds, _ = simulate_board(seed=seed, sigma_px=0.3, n_stations=12, write_pixel_sigma=False)
    st = list(ds.stations)
    move_corners(st, np.random.default_rng(seed), [1, 4, 7], px=(20.0, 30.0))
    b = bc.board_capture(replace(ds, stations=tuple(st)))
    ls = refine_board(b.problem(1.0, bc.robot_covariance_white(b, math.radians(0.05), 0.5e-3)), bc.board_start(b), Params(),
                      covariance=False)
    from fg_handeye.solve.board_robust import robust_residual_scales

    assert robust_residual_scales(b, replace(ls.estimate, w_T_m=None)) is None


@pytest.mark.parametrize("seed", [23, 29])
def test_a_few_four_corner_views_do_not_spoil_the_start(seed):
    """Three partial ChArUco views cut to 4 neighbouring corners among 12 stations: on all
    stations cv2.calibrateCamera's closed-form start lands at a focal length a tenth of the truth
    or less (rms 9-51 px), and the graph, started there, called the capture singular. The start's
    camera now comes from the stations with 8 or more corners: the calibration holds its bounds."""
    from fg_handeye.core.target import board_stations
    from fg_handeye.vision import opencv_handeye as ocv

    ds, truth = simulate_board(seed=seed, board="charuco", n_stations=12, sigma_px=0.2)
    st = list(ds.stations)
    rng = np.random.default_rng(seed)
    for i in rng.choice(len(st), 3, replace=False):
        c = st[i].corners
        if len(c) >= 6:
            d = np.hypot(*(c[:, 1:3] - c[rng.integers(len(c)), 1:3]).T)
            st[i] = replace(st[i], corners=c[np.argsort(d)[:4]])
    ds = replace(ds, stations=tuple(st))
    f_all = ocv.calibrate_camera(ds, board_stations(ds.stations, ds.target)[0]).intrinsics.fx
    assert f_all < 0.2 * truth.intrinsics.fx             # the failure this guards against is there
    cal = calibrate(ds)
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    assert xi @ np.linalg.solve(cal.cov_m_T_camera, xi) < 22.5   # chi-square(6) 99.9 %
    assert all(s.used for s in cal.stations)
