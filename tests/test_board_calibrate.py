"""Boards in the factor graph: every corner a fixed point of known geometry, free motions, the
lens and the robot's noise estimated; against the simulator's truth and on the real capture."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fg_handeye.solve import board_calibrate as bc
from fg_handeye import cli
from fg_handeye.solve.pipeline import calibrate
from fg_handeye.io.dataset import RobotSigma, load_dataset, save_dataset
from fg_handeye.errors import DegenerateMotionError
from fg_handeye.core.geometry import exp_se3, pose_error
from fg_handeye.io.result import load_result
from fg_handeye.sim.board import simulate_board

ROOT = Path(__file__).resolve().parents[1]
UR5 = ROOT / ".." / "shared" / "datasets" / "ur5_checkerboard_chjohnkim"
if not UR5.is_dir():   # a git worktree: /work/wt/NAME
    UR5 = ROOT.parents[1] / "shared" / "datasets" / "ur5_checkerboard_chjohnkim"


def test_exact_board_data_recover_the_truth(setup):
    ds, truth = simulate_board(setup=setup, seed=1, n_stations=12, sigma_px=0.0)
    cal = calibrate(replace(ds, pixel_sigma=0.5, robot_sigma=RobotSigma(rotation_rad=1e-9, translation_m=1e-9)))
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    assert np.abs(xi).max() < 1e-8
    np.testing.assert_allclose(cal.intrinsics.vector(), truth.intrinsics.vector(), atol=1e-6)
    np.testing.assert_allclose(cal.lens.coefficients, truth.distortion, atol=1e-8)
    assert np.abs(pose_error(cal.w_T_target, truth.w_T_target)).max() < 1e-8


def test_board_error_bars_are_honest_with_the_robots_noise_estimated():
    """Reported poses off the reached ones by 0.1 deg / 0.5 mm per axis, not said in the file:
    the noise is estimated (corners of one image share their station's pose error) and the
    hand-eye's NEES stays honest; 8 chi2(6) draws have a mean of 6 +- 1.2."""
    rng = np.random.default_rng(0)
    sig = np.r_[[np.radians(0.1)] * 3, [0.5e-3] * 3]
    nees, rot, tra, smooth = [], [], [], []
    for seed in range(8):
        ds, truth = simulate_board(seed=seed, n_stations=20, sigma_px=0.2)
        st = tuple(replace(s, base_T_flange=s.base_T_flange @ exp_se3(rng.normal(0, sig))) for s in ds.stations)
        cal = calibrate(replace(ds, stations=st, pixel_sigma=None))
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        nees.append(xi @ np.linalg.solve(cal.cov_m_T_camera, xi))
        rot.append(np.degrees(cal.robot_sigma_estimated[0]))
        tra.append(cal.robot_sigma_estimated[1] * 1e3)
        smooth.append(cal.robot_error)
        assert abs(cal.pixel_sigma - 0.2) < 0.02
    assert 3.0 < np.mean(nees) < 9.0, nees
    assert 0.08 < np.mean(rot) < 0.12 and 0.4 < np.mean(tra) < 0.6, (rot, tra)   # measured 0.097 / 0.49
    assert all(r is None for r in smooth)          # independent noise is not called smooth


def test_a_smooth_robot_error_is_found_and_its_error_bars_are_honest():
    """Reported poses off by an error smooth over poses (0.3 deg / 1.5 mm per axis, correlated
    over 0.25 m and 60 deg; benchmarks/robot_error.py has the NEES over many scenes), four
    scenes: the smooth model is chosen, the hand-eye lies within its 99.9 % ellipsoid (chi2(6)
    22.5), 4 held-out stations per scene are each predicted within their predicted covariance,
    and over the four scenes better at the poses the model expects than at the reported ones
    (measured RMS 0.25-0.52x per scene; in 2 of 10 seeds, 5 and 6, the expected poses predict
    worse, 1.2x and 2.0x: the simulator's stations differ by up to 180 deg in orientation, so
    their errors are only partly shared)."""
    import math

    from fg_handeye.core.robot_error import RobotErrorModel
    from fg_handeye.solve.validate import predict_station
    from fg_handeye.vision.opencv_handeye import CameraModel, predict_corners

    model = RobotErrorModel(white_rot=math.radians(0.01), white_tra=0.05e-3, smooth_rot=math.radians(0.3),
                            smooth_tra=1.5e-3, length_m=0.25, length_rad=math.radians(60))
    ss = {"reported": 0.0, "expected": 0.0}
    for seed in range(4):
        ds, truth = simulate_board(seed=seed, n_stations=24, sigma_px=0.3, robot_error=model)
        held = [3, 9, 15, 21]
        cal = calibrate(replace(ds, stations=tuple(s for i, s in enumerate(ds.stations) if i not in held),
                                pixel_sigma=None))
        assert cal.robot_error is not None
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        assert xi @ np.linalg.solve(cal.cov_m_T_camera, xi) < 22.5
        assert abs(cal.pixel_sigma - 0.3) < 0.03
        cam = CameraModel(intrinsics=cal.intrinsics, distortion=np.asarray(cal.lens.coefficients, float))
        at = cal.for_reached_poses()     # the estimate the model's station errors belong to
        for i in held:
            st = ds.stations[i]
            for name, T, c in (("reported", st.base_T_flange, cal), ("expected", cal.reached_pose(st.base_T_flange)[0], at)):
                e = predict_corners(replace(st, base_T_flange=T), ds.target, ds.setup, c.m_T_camera,
                                    c.w_T_target, cam) - st.corners[:, 1:]
                ss[name] += float(np.sum(e ** 2))
            obs, hat, C = predict_station(ds, cal, i)
            e = (obs - hat).ravel()
            assert 0.6 < e @ np.linalg.solve(C, e) / len(e) < 1.5         # measured 0.66-1.30
    assert ss["expected"] < 0.5 * ss["reported"], ss


def test_board_calibration_from_the_cli_writes_the_target(tmp_path):
    ds, truth = simulate_board(seed=3, n_stations=12, sigma_px=0.5)
    p = tmp_path / "board.yaml"
    save_dataset(ds, p)
    out = tmp_path / "r.yaml"
    assert cli.main(["calibrate", str(p), "-o", str(out)]) == 0
    cal = load_result(out)
    assert cal.w_T_target is not None and cal.cov_w_T_target.shape == (6, 6)
    xt = pose_error(cal.w_T_target, truth.w_T_target)
    assert xt @ np.linalg.solve(cal.cov_w_T_target, xt) < 22.5      # chi2(6) 99.9 %
    assert cal.lens.name == "plumb_bob" and list(cal.lens_estimated) == [True, True, True, True, False]
    doc = out.read_text()
    assert "target:" in doc and ("frame: base_T_target" in doc or "frame: flange_T_target" in doc)


def test_too_few_board_stations():
    ds, _ = simulate_board(seed=4, n_stations=8, sigma_px=0.5)
    st = list(ds.stations)
    for i in range(2, len(st)):
        st[i] = replace(st[i], corners=st[i].corners[:3])      # 3 corners: skipped and named
    with pytest.raises(DegenerateMotionError, match="a board calibration needs at least 3"):
        calibrate(replace(ds, stations=tuple(st)))


@pytest.mark.skipif(not (UR5 / "sample_data").is_dir(), reason=f"the real UR5 capture is not at {UR5}")
def test_the_real_capture_calibrates(tmp_path, capsys):
    out = tmp_path / "ur5.yaml"
    assert cli.main(["import-folder", str(UR5 / "sample_data"), "-o", str(out), "--setup", "eye_in_hand",
                     "--target", "checkerboard", "--cols", "11", "--rows", "9", "--square", "0.0424",
                     "--pose-layout", "xyz_qxyzw", "--pose-unit", "m", "--detect"]) == 0
    capsys.readouterr()
    ds = load_dataset(out)
    cal = calibrate(ds)
    assert cal.n_used == 20
    # measured: pixel sigma 0.123 px; the robot's error smooth over poses (likelihood ratio 229 against
    # independent noise): 0.46 deg / 2.4 mm per axis per station, of which 0.01 deg / 0.18 mm independent
    assert 0.08 < cal.pixel_sigma < 0.2
    assert cal.robot_error is not None
    assert 0.25 < np.degrees(cal.robot_sigma_estimated[0]) < 0.8 and 1e-3 < cal.robot_sigma_estimated[1] < 5e-3
    assert cal.robot_error.model.white_rot < 0.1 * cal.robot_error.model.smooth_rot
    assert cal.lens.coefficients[0] == pytest.approx(-0.28, abs=0.02)       # MATLAB's k1: -0.2818
    # the hand-eye and board written out are the best constant transform at the reported poses:
    # measured 5.44 px RMS there (OpenCV's methods 4.8-10.2; the estimate under the error model, kept
    # with it in memory, 11.0)
    from fg_handeye.vision.opencv_handeye import CameraModel

    cam = CameraModel(intrinsics=cal.intrinsics, distortion=np.asarray(cal.lens.coefficients, float))
    bare = _bare_rms(ds, range(20), cal.m_T_camera, cal.w_T_target, cam)
    gls = _bare_rms(ds, range(20), cal.robot_error.m_T_camera, cal.robot_error.w_T_target, cam)
    assert bare < 6.0 and gls > 1.5 * bare, (bare, gls)


def test_every_camera_model_gives_the_board_the_same_bound():
    """The board factor projects through numpy for every model: the Cal3DS2 calibration variable
    and the same lens as a plain vector (the models GTSAM has no class for) give one bound at the
    truth, to rounding."""
    from fg_handeye.solve import board_calibrate as bc
    from fg_handeye.solve import graph
    from fg_handeye.core.camera import MODELS, make_lens
    from fg_handeye.core.projection import CameraModel

    ds, truth = simulate_board(seed=1, n_stations=10, sigma_px=0.5)
    b = bc.board_capture(ds)
    est = graph.BoardEstimate(m_T_c=truth.m_T_camera, w_T_t=truth.w_T_target,
                              K=b.model.vector(truth.intrinsics.vector(), make_lens("plumb_bob", truth.distortion)))
    native = graph.board_covariance_at(b.problem(0.5, None), est)
    custom = CameraModel(MODELS["plumb_bob"], ("k1", "k2", "p1", "p2"), "custom")
    other = graph.board_covariance_at(replace(b.problem(0.5, None), camera_model=custom), est)
    d = np.sqrt(np.diag(native))
    assert np.max(np.abs(native - other) / np.outer(d, d)) < 1e-9


def test_a_stated_pixel_sigma_too_small_is_not_believed():
    """pixel_sigma stated at half the real noise: the residuals show it, the sigma is estimated
    and the error bars are those of the true sigma (the stated one would halve them), and the
    notes say so; stated at twice the noise, the larger stated one is kept and the notes say so."""
    ds, truth = simulate_board(seed=3, n_stations=12, sigma_px=0.5)
    ref = calibrate(ds)                                      # stated at the truth
    half = calibrate(replace(ds, pixel_sigma=0.25))
    double = calibrate(replace(ds, pixel_sigma=1.0))
    assert not any("smaller than the residuals" in n for n in ref.notes)
    assert any("pixel_sigma 0.25 px is smaller than the residuals show" in n for n in half.notes), half.notes
    assert abs(half.pixel_sigma - 0.5) < 0.05 and half.pixel_sigma_estimated
    ratio = np.sqrt(np.trace(half.cov_m_T_camera) / np.trace(ref.cov_m_T_camera))
    assert 0.9 < ratio < 1.15, ratio                        # 0.5 without the test
    assert double.pixel_sigma == 1.0 and not double.pixel_sigma_estimated
    assert any("outside its range for pixel_sigma 1 px (too large)" in n for n in double.notes), double.notes


def test_a_stated_robot_sigma_too_small_is_not_believed():
    """Reported poses off by 0.1 deg / 0.5 mm per axis, robot_sigma stated at a third of that
    (a datasheet's repeatability): the stations' poses show it, the robot's noise is estimated
    and the error bars are about those of the true noise, and the notes say so; stated at the
    truth, nothing is said.  (Before, the stated noise was used: NEES 9-24, mean 16, in these
    four scenes, and the notes blamed the pixel sigma, 0.31 px against the true 0.3.)"""
    sig = np.r_[[np.radians(0.1)] * 3, [0.5e-3] * 3]
    nees, nees_low = [], []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        ds, truth = simulate_board(seed=seed, n_stations=16, sigma_px=0.3)
        st = tuple(replace(s, base_T_flange=s.base_T_flange @ exp_se3(rng.normal(0, sig))) for s in ds.stations)
        ds = replace(ds, stations=st)
        right = calibrate(replace(ds, robot_sigma=RobotSigma(rotation_rad=sig[0], translation_m=sig[3])))
        low = calibrate(replace(ds, robot_sigma=RobotSigma(rotation_rad=sig[0] / 3, translation_m=sig[3] / 3)))
        assert not any("smaller than the stations' poses show" in n for n in right.notes), right.notes
        assert any("robot_sigma 0.0333 deg / 0.167 mm is smaller than the stations' poses show" in n
                   for n in low.notes), low.notes
        rot, tra = low.robot_sigma_estimated
        assert 0.6 < np.degrees(rot) / 0.1 < 1.5 and 0.6 < tra / 0.5e-3 < 1.5, (np.degrees(rot), tra)
        for cal, out in ((right, nees), (low, nees_low)):
            xi = pose_error(cal.m_T_camera, truth.m_T_camera)
            out.append(xi @ np.linalg.solve(cal.cov_m_T_camera, xi))
    assert np.mean(nees_low) < 12.0 and np.mean(nees) < 12.0, (nees_low, nees)


#: a smooth robot error correlated over more than the workspace (the UR5 capture's kind: 0.73 m,
#: 65 deg): much of it is a mean offset over the capture, which a constant transform takes up
_LONG = dict(white_rot=np.radians(0.01), white_tra=0.05e-3, smooth_rot=np.radians(0.3), smooth_tra=1.5e-3,
             length_m=0.7, length_rad=np.radians(65))


def _bare_rms(ds, idx, m_T_camera, w_T_target, cam) -> float:  # noqa: ANN001
    from fg_handeye.vision.opencv_handeye import predict_corners

    e = np.concatenate([predict_corners(ds.stations[i], ds.target, ds.setup, m_T_camera, w_T_target, cam)
                        - ds.stations[i].corners[:, 1:] for i in idx])
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))


def test_the_reported_hand_eye_predicts_at_the_bare_poses_better_than_the_gls_one():
    """Under a smooth robot error the reported hand-eye and board are the best constant transform
    at the reported poses; the generalised least squares estimate (kept with the error model,
    ``cal.robot_error.m_T_camera``) is off by the capture's mean pose error when used without the
    model: at the reported poses the reported one predicts better in each of three scenes
    (measured 5.15 / 9.05 / 5.12 px against 5.27 / 9.62 / 5.72 px).  (At 4 held-out stations it
    is a wash in simulation, 2 of 4 scenes better; on the UR5 capture's leave-one-out 5.8 px
    against 10.9: benchmarks/real_ur5.py.)"""
    from fg_handeye.core.robot_error import RobotErrorModel
    from fg_handeye.vision.opencv_handeye import CameraModel

    held = [3, 9, 15, 21]
    for seed in (5, 7, 10):
        ds, _ = simulate_board(seed=seed, n_stations=24, sigma_px=0.3, robot_error=RobotErrorModel(**_LONG))
        ds = replace(ds, stations=tuple(s for i, s in enumerate(ds.stations) if i not in held), pixel_sigma=None)
        cal = calibrate(ds)
        fit = cal.robot_error
        assert fit is not None and fit.m_T_camera is not None
        cam = CameraModel(intrinsics=cal.intrinsics, distortion=np.asarray(cal.lens.coefficients, float))
        used = range(len(ds.stations))
        mine = _bare_rms(ds, used, cal.m_T_camera, cal.w_T_target, cam)
        gls = _bare_rms(ds, used, fit.m_T_camera, fit.w_T_target, cam)
        assert mine < 0.99 * gls, (seed, mine, gls)


def test_the_reported_hand_eye_is_the_direct_least_squares_at_the_reported_poses():
    """The reported hand-eye and board against a direct Gauss-Newton written here (numpy, numeric
    Jacobians) on the corners at the reported poses, every corner alike, the camera the joint
    estimate's under the error model (which the result gives).  They agree to 1 % of the
    hand-eye's 1 sigma."""
    from fg_handeye.core.camera import project
    from fg_handeye.core.geometry import inv_T
    from fg_handeye.core.robot_error import RobotErrorModel

    ds, _ = simulate_board(seed=5, n_stations=20, sigma_px=0.3, robot_error=RobotErrorModel(**_LONG))
    cal = calibrate(replace(ds, pixel_sigma=None))
    assert cal.robot_error is not None
    np.testing.assert_allclose(cal.intrinsics.vector(), cal.robot_error.camera[:5], rtol=1e-12, atol=1e-9)
    K5, lens = cal.intrinsics.vector(), cal.lens
    n = len(ds.stations)
    T = np.stack([s.base_T_flange for s in ds.stations])
    pts = [ds.target.points_target(s.corners[:, 0].astype(int)) for s in ds.stations]
    uv = np.concatenate([s.corners[:, 1:3] for s in ds.stations])
    X0, B0 = cal.robot_error.m_T_camera, cal.robot_error.w_T_target      # start from the GLS answer

    def residuals(x: np.ndarray) -> np.ndarray:
        X, B = X0 @ exp_se3(x[:6]), B0 @ exp_se3(x[6:12])
        out = []
        for i in range(n):
            c_T_w = inv_T(T[i] @ X)
            w_p = pts[i] @ B[:3, :3].T + B[:3, 3]
            out.append(project(w_p @ c_T_w[:3, :3].T + c_T_w[:3, 3], K5, lens))
        return (np.concatenate(out) - uv).ravel()

    x = np.zeros(12)
    for _ in range(10):
        r = residuals(x)
        J = np.empty((len(r), len(x)))
        for k in range(len(x)):
            h = np.zeros(len(x))
            h[k] = 1e-7
            J[:, k] = (residuals(x + h) - residuals(x - h)) / 2e-7
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        x = x + step
        if np.abs(step).max() < 1e-10:
            break
    xi = pose_error(cal.m_T_camera, X0 @ exp_se3(x[:6]))
    sd = np.sqrt(np.diag(cal.cov_m_T_camera))
    assert np.abs(xi / sd).max() < 0.01, xi / sd
    xb = pose_error(cal.w_T_target, B0 @ exp_se3(x[6:12]))
    assert np.abs(xb / np.sqrt(np.diag(cal.cov_w_T_target))).max() < 0.01
    # and it is not the GLS answer it started from
    assert np.abs(pose_error(X0, cal.m_T_camera) / sd).max() > 0.1


def test_the_two_stage_covariance_is_the_graphs_where_the_pose_priors_are_the_truth():
    """The sandwich of board_calibrate.two_stage_covariance, with the working pose priors the true
    ones and the camera held at the joint answer, is the graph's own joint covariance."""
    from fg_handeye.solve import board_calibrate as bc

    ds, _ = simulate_board(seed=2, n_stations=10, sigma_px=0.3)
    b = bc.board_capture(ds)
    W = bc.robot_covariance_white(b, np.radians(0.05), 0.3e-3)
    ref = bc.refine_board(b.problem(0.3, W), bc.board_start(b))
    S = np.zeros((6 * len(b.idx),) * 2)
    for i in range(len(b.idx)):
        S[6 * i:6 * i + 6, 6 * i:6 * i + 6] = W[i]
    from fg_handeye.solve.board_noise import two_stage_covariance

    cov = two_stage_covariance(b, ref.estimate, ref.estimate, 0.3, S, W)
    free = b.free()
    sd = np.sqrt(np.diag(ref.covariance))
    # in units of the graph's sigmas; measured: up to 3.1e-3 on the focal lengths and principal point
    # (the dense Jacobian against the graph's own linearisation), below 1e-3 on the hand-eye
    np.testing.assert_allclose(cov[np.ix_(free, free)] / np.outer(sd[free], sd[free]),
                               ref.covariance[np.ix_(free, free)] / np.outer(sd[free], sd[free]), atol=6e-3)
    np.testing.assert_allclose(cov[:6, :6] / np.outer(sd[:6], sd[:6]), ref.covariance[:6, :6] / np.outer(sd[:6], sd[:6]),
                               atol=1e-3)


def _noisy_per_station(ds, truth, sigmas, rng):
    """The simulated capture with each station's corners re-drawn at its own pixel sigma."""
    st = tuple(replace(s, corners=np.column_stack([c[:, 0], c[:, 1:3] + rng.normal(scale=sg, size=c[:, 1:3].shape)]))
               for s, c, sg in zip(ds.stations, truth.corners_true, sigmas))
    return replace(ds, stations=st, pixel_sigma=None)


def test_images_of_different_noise_get_their_own_pixel_sigma():
    """Half the images at 0.15 px, half at 0.6 px (blur differs from image to image): Bartlett's
    test sees it, each station gets its own sigma (the note's range spans the two), the hand-eye's
    error bars stay honest (6 scenes: NEES of 6 draws of chi2(6) averages 6 +- 2.4 at 2 sigma), and
    a capture of one noise level keeps one sigma."""
    rng = np.random.default_rng(7)
    nees = []
    for seed in range(6):
        ds, truth = simulate_board(seed=seed, n_stations=14, sigma_px=0.3)
        sig = np.where(np.arange(len(ds.stations)) % 2 == 0, 0.15, 0.6)
        cal = calibrate(_noisy_per_station(ds, truth, sig, rng))
        note = next((n for n in cal.notes if "pixel noise differs between the images" in n), None)
        assert note is not None, cal.notes
        lo, hi = (float(x) for x in re.search(r"one pixel sigma per station, ([0-9.]+) to ([0-9.]+) px", note).groups())
        assert 0.1 < lo < 0.2 and 0.45 < hi < 0.75, note
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        nees.append(float(xi @ np.linalg.solve(cal.cov_m_T_camera, xi)))
    assert 2.5 < np.mean(nees) < 10.0, nees
    ds, truth = simulate_board(seed=1, n_stations=14, sigma_px=0.3)
    cal = calibrate(replace(ds, pixel_sigma=None))
    assert not any("pixel noise differs" in n for n in cal.notes), cal.notes


def test_exact_poses_show_no_robot_noise():
    """Poses exactly where the robot went, robot_sigma not given: the pose residuals agree with the
    corners' noise, so no robot noise is estimated (a variance component left free comes out
    positive by chance and loosens every pose): the note says so and the level is the floor."""
    ds, truth = simulate_board(seed=5, n_stations=16, sigma_px=0.3, setup="eye_to_hand")
    cal = calibrate(ds)
    assert any("no robot noise is seen" in n for n in cal.notes), cal.notes
    np.testing.assert_allclose(cal.robot_sigma_estimated, bc.ROBOT_FLOOR)
