"""The refinement against simulator ground truth: exact data, consistency (NEES), options."""

from dataclasses import replace

import numpy as np
import pytest

from fg_handeye.solve.pipeline import Options, calibrate
from fg_handeye.io.dataset import CameraPrior, Intrinsics, RobotSigma, Setup, moving_frame
from fg_handeye.solve.graph import Estimate, Problem, covariance_at
from fg_handeye.errors import DegenerateMotionError
from fg_handeye.core.geometry import exp_se3, inv_T, pose_error

from conftest import hand_eye_errors, make_problem

#: the pinhole these tests of the pixel noise, the robot's noise and the refinement were written
#: for: the default (issue 20) carries a nuisance lens, which on these pinhole scenes costs
#: precision and makes the error bars conservative (NEES 3.8 where these expect 4-8.5)
PINHOLE = Options(distortion="none")


@pytest.mark.parametrize("seed", range(3))
def test_exact_data_after_refinement(setup, seed):
    ds, truth = make_problem(seed, setup=setup)
    cal = calibrate(ds)
    rot, tra = hand_eye_errors(cal.m_T_camera, truth)
    assert rot < 1e-6 and tra < 1e-6
    np.testing.assert_allclose(cal.intrinsics.vector(), truth.intrinsics.vector(), atol=1e-6)
    np.testing.assert_allclose(cal.w_p_point, truth.w_p_point, atol=1e-6)
    assert cal.rms_px < 1e-6


def _nees(cal, truth):
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    dk = cal.intrinsics.vector() - truth.intrinsics.vector()
    return (xi @ np.linalg.solve(cal.cov_m_T_camera, xi), dk @ np.linalg.solve(cal.cov_intrinsics, dk))


@pytest.mark.parametrize("known_sigma", [True, False], ids=["pixel_sigma", "estimated"])
def test_covariance_is_consistent(setup, known_sigma):
    """Mean NEES over 50 noisy draws: chi-square with 6 (hand-eye) and 5 (intrinsics) dof.

    The mean of 50 chi2(6) draws has std 0.49; the band [4.5, 8] allows the nonlinearity
    of weak captures while failing a covariance off by a factor 1.4 either way."""
    h, k = [], []
    for seed in range(50):
        ds, truth = make_problem(100 + seed, n_trans=12, n_rot=12, sigma_px=0.5, setup=setup,
                                 write_pixel_sigma=known_sigma)
        a, b = _nees(calibrate(ds), truth)
        h.append(a)
        k.append(b)
    assert 4.5 < np.mean(h) < 8.0, np.mean(h)
    assert 3.5 < np.mean(k) < 7.0, np.mean(k)


def test_refinement_beats_the_closed_form():
    gains = []
    for seed in range(10):
        ds, truth = make_problem(200 + seed, n_trans=10, n_rot=10, sigma_px=1.0)
        cal = calibrate(ds, PINHOLE)   # the default's nuisance lens: 7 of 10
        from fg_handeye.io.result import InitialEstimate  # noqa: F401
        r0, _ = hand_eye_errors(cal.initial.m_T_camera, truth)
        r1, _ = hand_eye_errors(cal.m_T_camera, truth)
        gains.append(r0 > r1)
    assert sum(gains) >= 8


def test_pixel_sigma_is_estimated_when_absent():
    ds, truth = make_problem(5, n_trans=30, n_rot=30, sigma_px=0.8, write_pixel_sigma=False)
    cal = calibrate(ds)
    assert cal.pixel_sigma_estimated and abs(cal.pixel_sigma - 0.8) < 0.15
    assert any("pixel_sigma not given" in n for n in cal.notes)
    assert "estimated from the residuals" in cal.summary()


def test_station_order_does_not_matter():
    ds, _ = make_problem(6, sigma_px=0.5)
    cal = calibrate(ds)
    perm = np.random.default_rng(0).permutation(len(ds.stations))
    ds2 = replace(ds, stations=tuple(ds.stations[i] for i in perm))
    cal2 = calibrate(ds2)
    np.testing.assert_allclose(cal2.m_T_camera, cal.m_T_camera, atol=1e-7)
    np.testing.assert_allclose(cal2.cov_m_T_camera, cal.cov_m_T_camera, rtol=1e-4, atol=1e-14)


def test_rebasing_keeps_the_hand_eye(setup):
    """Eye-in-hand: moving the base by W keeps flange_T_camera and maps the point to W p.
    Eye-to-hand: moving the flange frame keeps base_T_camera... so there re-base the base."""
    ds, _ = make_problem(8, sigma_px=0.5, setup=setup)
    cal = calibrate(ds)
    W = exp_se3([0.3, -0.2, 0.5, 1.0, 2.0, -0.5])
    st = tuple(replace(s, base_T_flange=W @ s.base_T_flange) for s in ds.stations)
    cal2 = calibrate(replace(ds, stations=st))
    if setup is Setup.EYE_IN_HAND:
        np.testing.assert_allclose(cal2.m_T_camera, cal.m_T_camera, atol=1e-7)
        np.testing.assert_allclose(cal2.w_p_point, W[:3, :3] @ cal.w_p_point + W[:3, 3], atol=1e-7)
    else:
        np.testing.assert_allclose(cal2.m_T_camera, W @ cal.m_T_camera, atol=1e-7)
        np.testing.assert_allclose(cal2.w_p_point, cal.w_p_point, atol=1e-7)


def test_camera_held_fixed_and_as_prior():
    ds, truth = make_problem(9, sigma_px=0.5)
    fixed = calibrate(replace(ds, camera=CameraPrior(intrinsics=truth.intrinsics)))
    np.testing.assert_allclose(fixed.intrinsics.vector(), truth.intrinsics.vector(), atol=1e-5)
    assert np.all(np.sqrt(np.diag(fixed.cov_intrinsics)) < 1e-6)
    free = calibrate(ds)
    rng = np.random.default_rng(9)
    off = Intrinsics.from_vector(truth.intrinsics.vector() + rng.normal(0.0, 2.0, 5))   # a prior 2 px off
    prior = calibrate(replace(ds, camera=CameraPrior(intrinsics=off, sigma=np.full(5, 2.0))))
    sd_free = np.sqrt(np.diag(free.cov_intrinsics))
    sd_prior = np.sqrt(np.diag(prior.cov_intrinsics))
    assert np.all(sd_prior < sd_free) and np.all(sd_prior < 2.0)
    # knowing the camera shrinks the hand-eye uncertainty
    assert np.trace(fixed.cov_m_T_camera[:3, :3]) < np.trace(free.cov_m_T_camera[:3, :3])


def test_robot_sigma_inflates_the_covariance_honestly(setup):
    rs = RobotSigma(rotation_rad=np.radians(0.02), translation_m=0.2e-3)
    nees = []
    for seed in range(30):
        ds, truth = make_problem(300 + seed, n_trans=12, n_rot=12, sigma_px=0.3, setup=setup, robot_sigma=rs)
        cal = calibrate(ds, PINHOLE)   # the default's nuisance lens: mean NEES 3.83 (eye_in_hand)
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        nees.append(xi @ np.linalg.solve(cal.cov_m_T_camera, xi))
        if seed == 0:
            # the robot's noise widens the error bars beyond the pixels' alone (the bound at the truth)
            w_T_m = moving_frame(ds.setup, ds.base_T_flange())
            pixels_only = covariance_at(Problem(w_T_m=w_T_m, uv_px=ds.uv_px(), pixel_sigma=0.3),
                                        Estimate(m_T_c=truth.m_T_camera, K=truth.intrinsics.vector(),
                                                 w_p=truth.w_p_point))
            assert np.trace(cal.cov_m_T_camera) > 1.2 * np.trace(pixels_only[:6, :6])
            # the same data with the robot's noise left undeclared fail the test of fit
            undeclared = calibrate(replace(ds, robot_sigma=None), PINHOLE)
            assert any("is smaller than the residuals show" in n for n in undeclared.notes)
    assert 4.0 < np.mean(nees) < 8.5, np.mean(nees)


def test_too_few_observations_to_estimate_sigma():
    ds, _ = make_problem(1, n_trans=5, n_rot=2, sigma_px=0.5, write_pixel_sigma=False)
    with pytest.raises(DegenerateMotionError, match="pixel_sigma"):
        calibrate(ds)


def test_skipped_stations_are_named():
    ds, truth = make_problem(10, sigma_px=0.5)
    st = list(ds.stations)
    st[4] = replace(st[4], uv_px=None)
    cal = calibrate(replace(ds, stations=tuple(st)))
    assert not cal.stations[4].used and cal.stations[4].note == "no pixel"
    assert cal.n_used == len(st) - 1
    assert f"skipped {st[4].id}: no pixel" in cal.summary()


def test_a_noisy_camera_prior_keeps_the_error_bars_honest():
    """A camera prior whose values are off by its own sigma (as real priors are), pixel_sigma not
    given: the pixel sigma is estimated jointly with the prior in the graph.  Before, the fit ran
    at 1 px and was scaled afterwards: NEES 11 / 15.  The mean of 24 chi2(6) draws has std 0.71."""
    nees_he, nees_k = [], []
    rng = np.random.default_rng(5)
    for seed in range(24):
        ds, truth = make_problem(600 + seed, n_trans=10, n_rot=10, sigma_px=float(rng.uniform(0.2, 1.0)),
                                 setup=Setup.EYE_IN_HAND if seed % 2 else Setup.EYE_TO_HAND,
                                 write_pixel_sigma=False)
        K = truth.intrinsics.vector()
        w, h = ds.image_size
        sig = np.array([0.01 * K[0], 0.01 * K[1], 0.2, 0.01 * w, 0.01 * h])
        cam = CameraPrior(intrinsics=Intrinsics.from_vector(K + rng.normal(0.0, sig)), sigma=sig)
        cal = calibrate(replace(ds, camera=cam), PINHOLE)   # the default's nuisance lens: NEES K 3.18
        assert cal.pixel_sigma_estimated
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        dk = cal.intrinsics.vector() - K
        nees_he.append(xi @ np.linalg.solve(cal.cov_m_T_camera, xi))
        nees_k.append(dk @ np.linalg.solve(cal.cov_intrinsics, dk))
    assert 4.5 < np.mean(nees_he) < 8.0, np.mean(nees_he)
    assert 3.5 < np.mean(nees_k) < 7.0, np.mean(nees_k)


def test_a_stated_robot_sigma_too_small_is_named_beside_the_pixel_sigma():
    """The reached poses off by 0.03 deg / 0.3 mm, robot_sigma stated at half and pixel_sigma at
    the truth: with one point per station the excess is one pixel error per station, as pixel
    noise is, so the note names both; without robot_sigma in the file it names the pixel sigma
    alone."""
    import math

    from fg_handeye.sim.point import random_scene

    truth_robot = RobotSigma(rotation_rad=math.radians(0.03), translation_m=0.3e-3)
    ds, _ = random_scene(np.random.default_rng(3), robot_sigma=truth_robot, write_pixel_sigma=True)
    half = RobotSigma(rotation_rad=truth_robot.rotation_rad / 2, translation_m=truth_robot.translation_m / 2)
    # under the default's nuisance lens no note: the lens absorbs the excess (issue 20's report)
    note = next(n for n in calibrate(replace(ds, robot_sigma=half), PINHOLE).notes if "residuals show" in n)
    assert "or robot_sigma (0.015 deg / 0.15 mm) is understated" in note, note
    ds0, _ = make_problem(31, n_trans=12, n_rot=12, sigma_px=0.8)
    note0 = next(n for n in calibrate(replace(ds0, pixel_sigma=0.2), PINHOLE).notes if "residuals show" in n)
    assert "robot_sigma" not in note0


def test_a_stated_noise_4x_too_small_is_named_and_not_believed(capsys):
    ds, truth = make_problem(31, n_trans=12, n_rot=12, sigma_px=0.8)
    small = replace(ds, pixel_sigma=0.2)
    cal = calibrate(small, PINHOLE)   # a prior (the default's nuisance lens) makes the optimum depend on sigma
    note = next(n for n in cal.notes if "residuals show" in n)
    assert note.startswith("pixel_sigma 0.2 px is smaller than the residuals show (")
    assert 0.6 < cal.pixel_sigma < 1.0 and cal.pixel_sigma_estimated
    assert not any(s.outlier for s in cal.stations)      # good stations stay good
    honest = calibrate(replace(ds, pixel_sigma=None), PINHOLE)
    np.testing.assert_allclose(cal.cov_m_T_camera, honest.cov_m_T_camera, rtol=1e-6)
    large = calibrate(replace(ds, pixel_sigma=3.2), PINHOLE)
    assert any(n.startswith("pixel_sigma 3.2 px is larger than the residuals show") for n in large.notes)
    assert large.pixel_sigma == 3.2    # the larger of the two


def test_an_iteration_cap_is_reported():
    from fg_handeye.solve.pipeline import Options
    from fg_handeye.solve.graph import Params

    ds, _ = make_problem(32, n_trans=12, n_rot=12, sigma_px=0.5)
    cal = calibrate(ds, Options(lm=Params(max_iterations=1), robust=False))
    assert not cal.converged
    assert any("stopped at its cap of 1" in n for n in cal.notes)
    assert "WARNING: the refinement stopped at its iteration cap" in cal.summary()
    doc = cal.to_document()
    assert doc["converged"] is False and doc["optimizer"]["converged"] is False and doc["length_unit"] == "m"
    assert calibrate(ds).converged


def test_a_wrong_first_hint_never_decides():
    """The first station is a rotation hinted 'translation': the reference comes from the poses."""
    ds, truth = make_problem(33, n_trans=10, n_rot=10, sigma_px=0.5)
    st = list(ds.stations)
    k = next(i for i, s in enumerate(st) if s.motion == "rotation")
    st.insert(0, replace(st.pop(k), motion="translation"))
    cal = calibrate(replace(ds, stations=tuple(st)))
    assert any("is not in the largest group" in n for n in cal.notes)
    rot, tra = hand_eye_errors(cal.m_T_camera, truth)
    ref = calibrate(ds)
    np.testing.assert_allclose(cal.m_T_camera, ref.m_T_camera, atol=1e-9)


def test_translations_recognised_within_the_robots_noise():
    """Reported poses of a pure translation never share one orientation exactly: with robot_sigma
    0.03 deg the translation stations jitter by about 0.07 deg, above the 0.05 deg default."""
    from fg_handeye.solve.pipeline import Options
    from fg_handeye.errors import HandEyeError

    rs = RobotSigma(rotation_rad=np.radians(0.03), translation_m=0.3e-3)
    ds, truth = make_problem(34, n_trans=12, n_rot=12, sigma_px=0.3, robot_sigma=rs)
    # the file reports poses read back from the robot (its encoders: off the commanded ones by the
    # robot's noise too) instead of the commanded ones: jittered orientations, each off the
    # reached pose by sqrt(2) robot_sigma
    rng = np.random.default_rng(34)
    sig = np.r_[[rs.rotation_rad] * 3, [rs.translation_m] * 3]
    st = tuple(replace(s, base_T_flange=s.base_T_flange @ exp_se3(rng.normal(0.0, sig))) for s in ds.stations)
    jittered = replace(ds, stations=st, robot_sigma=RobotSigma(rotation_rad=rs.rotation_rad * np.sqrt(2),
                                                               translation_m=rs.translation_m * np.sqrt(2)))
    cal = calibrate(jittered)
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    assert xi @ np.linalg.solve(cal.cov_m_T_camera, xi) < 25   # within 5 sigma (6 dof: 99.95 %)
    # a tolerance below the jitter splits the translations (the user's --translation-tol-deg)
    with pytest.raises(HandEyeError, match="only 1 translation stations besides the reference"):
        calibrate(replace(jittered, robot_sigma=None), Options(translation_tol_deg=0.01))
