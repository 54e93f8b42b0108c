"""The lens in the calibration: held fixed (every model, exactly), estimated (from a prior or
without), chosen by --distortion auto, written and read back, named where weak."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fg_handeye import cli
from fg_handeye.solve.pipeline import Options, calibrate
from fg_handeye.core.camera import make_lens
from fg_handeye.io.camera_info import write_camera_info
from fg_handeye.io.dataset import save_dataset
from fg_handeye.errors import InvalidInputError
from fg_handeye.core.geometry import pose_error
from fg_handeye.io.result import load_result
from fg_handeye.sim.point import random_lens, simulate
from fg_handeye.solve import lens_choice
from fg_handeye.solve.lens_choice import (LENS_ADVICE, LENS_PRIOR_SIGMA, lens_advice, lens_widening,
                                          marginalise_lens, refit_from)
from fg_handeye.solve.point_capture import Capture
from fg_handeye.core.projection import camera_model
from fg_handeye.errors import OptimizationError

STRONG = make_lens("plumb_bob", [-0.28, 0.19, 5e-4, -3e-4, 0.0])


def _errors(cal, truth):
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    return float(np.linalg.norm(xi[:3])), float(np.linalg.norm(cal.m_T_camera[:3, 3] - truth.m_T_camera[:3, 3]))


@pytest.mark.parametrize("model,k3", [("plumb_bob", True), ("rational_polynomial", True), ("equidistant", False)])
def test_a_lens_held_fixed_is_exact_for_every_model(model, k3):
    rng = np.random.default_rng(3)
    lens = random_lens(rng, model, k3=k3)
    ds, truth = simulate(seed=5, sigma_px=0.0, lens=lens, lens_in_file="fixed", view_spread=0.9)
    cal = calibrate(replace(ds, pixel_sigma=0.5))
    rot, tra = _errors(cal, truth)
    assert rot < 1e-9 and tra < 1e-9
    assert cal.lens.name == model and np.array_equal(cal.lens.coefficients, lens.coefficients)
    assert not cal.lens_estimated.any() and cal.cov_lens.shape == (0, 0)
    # the same data as a pinhole is visibly wrong: the lens matters here
    pin = calibrate(replace(ds, pixel_sigma=0.5, camera=None), Options(distortion="none"))
    assert _errors(pin, truth)[0] > 1e-4


def test_a_lens_estimated_without_a_prior_recovers_the_truth_exactly():
    ds, truth = simulate(seed=6, n_translations=15, n_rotations=15, sigma_px=0.0, lens=STRONG, view_spread=0.9)
    cal = calibrate(replace(ds, pixel_sigma=0.5), Options(distortion="plumb_bob"))
    rot, tra = _errors(cal, truth)
    assert rot < 1e-8 and tra < 1e-8
    np.testing.assert_allclose(cal.lens.coefficients, STRONG.coefficients, atol=1e-8)
    assert list(cal.lens_estimated) == [True, True, True, True, False]
    assert cal.cov_lens.shape == (4, 4)


def test_the_default_carries_a_lens_and_none_is_an_explicit_pinhole():
    """No lens in the dataset: the default estimates k1 k2 p1 p2 with the nuisance prior (a strong
    lens over the image: honest), --distortion none stays a pinhole (and is wrong there)."""
    ds, truth = simulate(seed=7, n_translations=15, n_rotations=15, sigma_px=0.5, lens=STRONG, view_spread=0.9)
    cal = calibrate(ds)
    assert cal.lens is not None and list(cal.lens_estimated) == [True, True, True, True, False], cal.lens_choice
    assert "with a prior spanning real lenses" in cal.lens_choice and "k1 0.25" in cal.lens_choice
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    assert xi @ np.linalg.solve(cal.cov_m_T_camera, xi) < 22.5   # chi2(6) 99.9 %
    assert abs(cal.lens.coefficients[0] - STRONG.coefficients[0]) < 4 * np.sqrt(cal.cov_lens[0, 0])
    pin = calibrate(ds, Options(distortion="none"))
    assert pin.lens is None and pin.lens_choice == "lens model: pinhole (--distortion none)"
    xp = pose_error(pin.m_T_camera, truth.m_T_camera)
    assert xp @ np.linalg.solve(pin.cov_m_T_camera, xp) > 22.5   # the pinhole's error bars are false here


def test_a_strong_lens_with_the_point_in_the_middle_gets_honest_error_bars_and_the_advice():
    """Issue 20: k1 -0.4, the point within 0.46-0.92 of the image's half-size from the centre
    (small translations, rotation stations aimed at the reference pixel), where a residual test
    cannot see the lens.  Over 8 scenes the default's hand-eye NEES is honest (the mean of 8
    chi2(6) draws: 6 +- 1.2; measured 6.9; the pinhole's: hundreds), none beyond the 99.9 % point,
    and the scenes whose capture cannot determine the lens say so in one line, with the advice
    (4 of the 8); the nuisance lens' coefficients are not named one by one."""
    lens = make_lens("plumb_bob", [-0.4, 0.15, 0.0, 0.0, 0.0])
    nees, nees_pin, advised = [], [], 0
    for seed in range(8):
        ds, truth = simulate(seed=60 + seed, n_translations=12, n_rotations=12, sigma_px=0.5, lens=lens,
                             view_spread=0.1, translation_extent=(0.18, 0.18, 0.25),
                             setup="eye_in_hand" if seed % 2 else "eye_to_hand")
        cal = calibrate(ds)
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        nees.append(xi @ np.linalg.solve(cal.cov_m_T_camera, xi))
        advice = [n for n in cal.notes if "cannot determine the lens" in n]
        assert len(advice) <= 1, cal.notes
        if advice:
            advised += 1
            assert advice[0].endswith(LENS_ADVICE) and "widens the hand-eye's error bars" in advice[0]
        assert not any("weak direction: the lens coefficient" in n for n in cal.notes), cal.notes
        pin = calibrate(ds, Options(distortion="none"))
        xp = pose_error(pin.m_T_camera, truth.m_T_camera)
        nees_pin.append(xp @ np.linalg.solve(pin.cov_m_T_camera, xp))
    assert 3.0 < np.mean(nees) < 10.0 and max(nees) < 22.5, nees
    assert np.median(nees_pin) > 50, nees_pin
    assert advised >= 3


def test_a_second_basin_is_found():
    """Point near the centre, translations of +-0.1 of the distance: from the closed form (no
    distortion) the refinement stops in an optimum 10.8 deg off (NEES 55); the refit from k1 held at
    -0.3 finds the better posterior (NEES 4.7)."""
    lens = make_lens("plumb_bob", [-0.4, 0.15, 0.0, 0.0, 0.0])
    ds, truth = simulate(seed=60, n_translations=12, n_rotations=12, sigma_px=0.5, lens=lens, view_spread=0.1,
                         translation_extent=(0.1, 0.1, 0.25), setup="eye_to_hand")
    cal = calibrate(ds)
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    assert xi @ np.linalg.solve(cal.cov_m_T_camera, xi) < 22.5
    assert np.degrees(np.linalg.norm(xi[:3])) < 5.0    # the other optimum: 10.8 deg


def test_sigma_points_never_shrink_the_covariance(monkeypatch):
    """marginalise_lens adds only what the conditional optima spread beyond the linear part; a
    sigma point the data cannot fit keeps the linear covariance; refit_from gives None where a
    stage fails."""
    ds, _ = simulate(seed=15, n_translations=12, n_rotations=12, sigma_px=0.5, lens=STRONG, view_spread=0.3)
    cal = calibrate(ds)
    free = Capture(ds, np.ones(len(ds.stations), bool), {}, camera_model("plumb_bob"), (), dict(LENS_PRIOR_SIGMA))
    again = marginalise_lens(free, cal, Options())
    assert np.linalg.eigvalsh(again.covariance - cal.covariance).min() > -1e-12 * np.abs(cal.covariance).max()
    np.testing.assert_allclose(again.cov_m_T_camera, again.covariance[:6, :6])
    pin = calibrate(ds, Options(distortion="none"))
    assert marginalise_lens(free, pin, Options()) is pin
    assert marginalise_lens(free, replace(cal, covariance=None), Options()).covariance is None

    def fails(*args, **kwargs):
        raise OptimizationError("test: the refinement diverged")

    monkeypatch.setattr(lens_choice, "least_squares", fails)
    assert marginalise_lens(free, cal, Options()) is cal
    assert refit_from(free, cal, -0.3, Options()) is None


def test_no_advice_where_the_point_covers_the_image():
    """The point spread to the corners determines the lens: no advice note."""
    ds, _ = simulate(seed=13, n_translations=15, n_rotations=25, sigma_px=0.3, lens=STRONG, view_spread=0.9)
    cal = calibrate(ds)
    assert not any("cannot determine the lens" in n for n in cal.notes), cal.notes


def test_lens_advice_needs_an_estimated_lens_and_a_covariance():
    """lens_advice and lens_widening on results without a lens, without a joint covariance, or
    with the lens held: no advice, no widening."""
    ds, _ = simulate(seed=14, n_translations=10, n_rotations=10, sigma_px=0.5)
    pin = calibrate(ds, Options(distortion="none"))
    assert lens_advice(pin) is None and lens_widening(pin) == (1.0, 1.0)
    cal = calibrate(ds)
    assert lens_advice(replace(cal, covariance=None)) is None
    assert lens_widening(replace(cal, covariance=None)) == (1.0, 1.0)
    held = replace(cal, lens_estimated=np.zeros(5, bool))
    assert lens_widening(held) == (1.0, 1.0)
    rot, tra = lens_widening(cal)
    assert rot >= 1.0 and tra >= 1.0


def test_an_estimated_lens_keeps_its_error_bars_honest():
    """12 scenes, the lens estimated without a prior: the mean NEES of 12 chi2(6) draws has std 1."""
    rng = np.random.default_rng(8)
    nees = []
    for seed in range(12):
        lens = random_lens(rng)
        ds, truth = simulate(seed=40 + seed, n_translations=15, n_rotations=15, sigma_px=0.5, lens=lens,
                             view_spread=0.9, setup="eye_in_hand" if seed % 2 else "eye_to_hand")
        cal = calibrate(ds, Options(distortion="plumb_bob"))
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        nees.append(xi @ np.linalg.solve(cal.cov_m_T_camera, xi))
    assert 3.0 < np.mean(nees) < 9.5, nees


def test_the_lens_is_written_and_read_back(tmp_path):
    ds, _ = simulate(seed=9, n_translations=12, n_rotations=12, sigma_px=0.5, lens=STRONG, view_spread=0.9)
    cal = calibrate(ds, Options(distortion="k1k2"))
    p = tmp_path / "r.yaml"
    cal.save(p)
    back = load_result(p)
    assert back.lens.name == "plumb_bob"
    np.testing.assert_allclose(back.lens.coefficients, cal.lens.coefficients)
    assert list(back.lens_estimated) == [True, True, False, False, False]
    np.testing.assert_allclose(back.cov_lens, cal.cov_lens)
    assert back.joint_order == cal.joint_order and back.covariance.shape == (18, 18)
    assert "lens (plumb_bob, 1 sigma)" in cal.summary() and "k3 +0.00000 (held)" in cal.summary()


def test_cli_distortion_and_camera_info(tmp_path, capsys):
    ds, truth = simulate(seed=10, n_translations=12, n_rotations=12, sigma_px=0.5, lens=STRONG, view_spread=0.9)
    p = tmp_path / "d.yaml"
    save_dataset(ds, p)
    info = tmp_path / "camera_info.yaml"
    write_camera_info(info, truth.intrinsics, STRONG, ds.image_size, "cam")
    out = tmp_path / "r.yaml"
    assert cli.main(["calibrate", str(p), "-o", str(out), "--camera-info", str(info)]) == 0
    cal = load_result(out)
    np.testing.assert_allclose(cal.lens.coefficients, STRONG.coefficients)
    assert "lens model: plumb_bob from the dataset (held fixed)" in cal.lens_choice
    capsys.readouterr()
    # a lens from the dataset and --distortion: one line, exit 2
    assert cli.main(["calibrate", str(p), "--camera-info", str(info), "--distortion", "k1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--distortion k1: the dataset gives its lens" in err[0]
    assert cli.main(["calibrate", str(p), "--distortion", "k9"]) == 2


def test_a_lens_the_capture_cannot_see_is_named():
    """The point never leaves the image centre: the lens coefficients are named as weak, with the
    advice to spread the point over the image."""
    ds, _ = simulate(seed=11, n_translations=12, n_rotations=12, sigma_px=0.5, view_spread=0.1,
                     translation_extent=(0.1, 0.1, 0.25))
    cal = calibrate(ds, Options(distortion="k1k2"))
    weak = [n for n in cal.notes if "lens coefficient" in n]
    assert weak and "Spread the point over the whole image" in weak[0], cal.notes
    assert "inf" not in weak[0]


def test_unknown_distortion_mode_in_the_api():
    ds, _ = simulate(seed=12)
    with pytest.raises(InvalidInputError, match="--distortion: expected one of"):
        calibrate(ds, Options(distortion="fisheye"))


def test_a_lens_the_data_determine_is_fitted_once_and_a_poorly_determined_one_is_marginalised():
    """Where every radial coefficient's posterior 1-sigma is below WELL_DETERMINED of its prior's
    (the point over the whole image, 200 stations), neither the second start nor the sigma points
    run (they would not move the fit); near the image centre (the second-basin scene) both do."""
    from fg_handeye.solve.lens_choice import WELL_DETERMINED, well_determined

    ds, _ = simulate(seed=14, n_translations=100, n_rotations=100, sigma_px=0.5, lens=STRONG, view_spread=0.9)
    cal = calibrate(ds)
    sd = np.sqrt(np.diag(cal.cov_lens))[:2]
    assert np.all(sd / np.array([LENS_PRIOR_SIGMA["k1"], LENS_PRIOR_SIGMA["k2"]]) < WELL_DETERMINED), sd
    assert well_determined(cal) and "lens_sigma_points" not in cal.timings_s
    lens = make_lens("plumb_bob", [-0.4, 0.15, 0.0, 0.0, 0.0])
    ds, _ = simulate(seed=60, n_translations=12, n_rotations=12, sigma_px=0.5, lens=lens, view_spread=0.1,
                     translation_extent=(0.1, 0.1, 0.25), setup="eye_to_hand")
    cal = calibrate(ds)
    assert not well_determined(cal) and "lens_sigma_points" in cal.timings_s
