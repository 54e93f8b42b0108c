"""Outliers, suspicious input, determinism: against the simulator's ground truth."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from fg_handeye import cli
from fg_handeye.solve.pipeline import Options, calibrate
from fg_handeye.io.dataset import save_dataset
from fg_handeye.core.geometry import pose_error
from fg_handeye.solve.robust import CHI2_2DOF_BOUND, deleted_residual_inliers, f2_bound

from conftest import hand_eye_errors, make_problem


@pytest.mark.parametrize("frac", [0.05, 0.15])
def test_outliers_are_flagged_and_do_not_move_the_answer(setup, frac):
    planted = flagged = false = 0
    nees = []
    for seed in range(8):
        ds, truth = make_problem(400 + seed, n_trans=15, n_rot=15, sigma_px=0.5, setup=setup,
                                 outlier_fraction=frac, write_pixel_sigma=seed % 2 == 0)
        cal = calibrate(ds)
        flags = np.array([s.outlier for s in cal.stations])
        planted += truth.outliers.sum()
        flagged += (flags & truth.outliers).sum()
        false += (flags & ~truth.outliers).sum()
        assert all(not s.used for s, f in zip(cal.stations, flags) if f)
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        nees.append(xi @ np.linalg.solve(cal.cov_m_T_camera, xi))
    assert flagged == planted and false <= 2
    assert np.mean(nees) < 12   # 8 draws of chi2(6): mean 6, std 1.2


def test_without_robust_an_outlier_moves_the_answer():
    ds, truth = make_problem(7, n_trans=12, n_rot=12, sigma_px=0.5, outlier_fraction=0.1)
    robust = calibrate(ds)
    plain = calibrate(ds, Options(robust=False))
    assert not any(s.outlier for s in plain.stations)
    r_robust, _ = hand_eye_errors(robust.m_T_camera, truth)
    r_plain, _ = hand_eye_errors(plain.m_T_camera, truth)
    assert r_plain > 3 * r_robust


def test_no_outliers_no_rejections_and_same_answer_as_plain():
    ds, _ = make_problem(8, n_trans=12, n_rot=12, sigma_px=0.5)
    robust, plain = calibrate(ds), calibrate(ds, Options(robust=False))
    np.testing.assert_allclose(robust.m_T_camera, plain.m_T_camera, atol=1e-8)
    assert not any(s.outlier for s in robust.stations)


def test_rejected_station_reports_its_residual(tmp_path, capsys):
    ds, truth = make_problem(9, n_trans=12, n_rot=12, sigma_px=0.5, outlier_fraction=0.05)
    p = tmp_path / "d.yaml"
    save_dataset(ds, p)
    assert cli.main(["calibrate", str(p), "-o", str(tmp_path / "r.yaml")]) == 0
    out, err = capsys.readouterr()
    bad = [s.id for s, o in zip(ds.stations, truth.outliers) if o]
    assert "rejected" in err and all(b in err for b in bad)
    doc = yaml.safe_load((tmp_path / "r.yaml").read_text())
    for st in doc["residuals"]["stations"]:
        if st["id"] in bad:
            assert st["outlier"] is True and st["used"] is False and np.hypot(*st["residual_px"]) > 10
    assert cli.main(["calibrate", str(p), "--no-robust"]) == 0


def test_same_input_same_output_bit_for_bit(tmp_path):
    ds, _ = make_problem(10, n_trans=10, n_rot=10, sigma_px=0.7, outlier_fraction=0.1)
    p = tmp_path / "d.yaml"
    save_dataset(ds, p)
    for k in range(2):
        assert cli.main(["calibrate", str(p), "-o", str(tmp_path / f"r{k}.json")]) == 0
    a, b = (tmp_path / "r0.json").read_bytes(), (tmp_path / "r1.json").read_bytes()
    assert a == b


@pytest.mark.parametrize("known_sigma", [True, False])
def test_deleted_residual_test_has_its_size_and_power_for_a_linear_model(known_sigma):
    """A linear model y = J x + e: the false-alarm rate is the nominal 1e-3 (neither far above nor
    zero), a 7-sigma error at one station is caught, and so is one at a high-leverage station whose
    own fit absorbed most of it (its plain residual is below the chi-square bound)."""
    rng = np.random.default_rng(0)
    n, p = 40, 6
    J = rng.normal(size=(n, 2, p))
    J[0] *= 20.0                        # station 0: high leverage (about 0.9)
    A = J.reshape(-1, p)
    sigma = None if not known_sigma else 1.0
    flagged = caught = caught_lev = absorbed = 0
    trials = 400
    for _ in range(trials):
        y = rng.normal(size=(n, 2))
        x = np.linalg.lstsq(A, y.ravel(), rcond=None)[0]
        r = y - (A @ x).reshape(n, 2)
        flagged += (~deleted_residual_inliers(J, r, np.ones(n, bool), p, sigma)).sum()
        for k, size in ((5, 7.0), (0, 20.0)):
            yo = y.copy()
            yo[k] += size * np.array([np.cos(1.0), np.sin(1.0)])
            x = np.linalg.lstsq(A, yo.ravel(), rcond=None)[0]
            r = yo - (A @ x).reshape(n, 2)
            out = ~deleted_residual_inliers(J, r, np.ones(n, bool), p, sigma)
            if k == 5:
                caught += out[5]
            else:
                caught_lev += out[0]
                absorbed += np.sum(r[0] ** 2) < CHI2_2DOF_BOUND
    rate = flagged / (trials * n)
    assert 2e-4 < rate < 3e-3, rate
    assert caught / trials > 0.9, caught / trials
    assert absorbed / trials > 0.5 and caught_lev / trials > 0.9, (absorbed / trials, caught_lev / trials)
    assert abs(f2_bound(1e6) * 2 - CHI2_2DOF_BOUND) < 1e-3   # F(2, inf) * 2 = chi2(2)


def test_quaternions_in_wxyz_order_are_named(tmp_path, capsys, setup):
    ds, _ = make_problem(5, sigma_px=0.5, setup=setup)
    p = tmp_path / "d.yaml"
    save_dataset(ds, p)
    doc = yaml.safe_load(p.read_text())
    for st in doc["stations"]:
        x, y, z, w = st["base_T_flange"]["quaternion_xyzw"]
        st["base_T_flange"]["quaternion_xyzw"] = [w, x, y, z]
    p.write_text(yaml.safe_dump(doc))
    assert cli.main(["calibrate", str(p)]) == 2
    assert "quaternions look like [w, x, y, z]" in capsys.readouterr().err


def test_wrong_setup_is_named(tmp_path, capsys):
    ds, _ = make_problem(5, sigma_px=0.5)
    p = tmp_path / "d.yaml"
    save_dataset(ds, p)
    doc = yaml.safe_load(p.read_text())
    doc["setup"] = "eye_to_hand"
    p.write_text(yaml.safe_dump(doc))
    assert cli.main(["calibrate", str(p)]) == 2
    assert "the data fit setup eye_in_hand, not eye_to_hand" in capsys.readouterr().err


@pytest.mark.parametrize("unit,scale,message", [("m", 1000.0, "looks like millimetres"),
                                                ("mm", 1e-3, "looks like metres")])
def test_units_that_contradict_length_unit(tmp_path, capsys, unit, scale, message):
    ds, _ = make_problem(5, sigma_px=0.5, length_unit="m" if unit == "m" else "mm")
    p = tmp_path / "d.yaml"
    save_dataset(ds, p)
    doc = yaml.safe_load(p.read_text())
    for st in doc["stations"]:
        st["base_T_flange"]["translation"] = [v * scale for v in st["base_T_flange"]["translation"]]
    p.write_text(yaml.safe_dump(doc))
    assert cli.main(["calibrate", str(p)]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("axis", [0, 1])
def test_mirrored_pixels_are_named(tmp_path, capsys, axis):
    ds, _ = make_problem(3, sigma_px=0.5)
    size = ds.image_size
    st = []
    for s in ds.stations:
        uv = s.uv_px.copy()
        uv[axis] = size[axis] - 1 - uv[axis]
        st.append(replace(s, uv_px=uv))
    p = tmp_path / "d.yaml"
    save_dataset(replace(ds, stations=tuple(st)), p)
    assert cli.main(["calibrate", str(p)]) == 2
    assert "the pixels look mirrored (one image axis flipped)" in capsys.readouterr().err


def _masking_scenes():
    """The two scenes (of 440 small ones tried) where two gross outliers hid each other: scene 179
    of ``benchmarks/outliers.py`` (15 %, seed 0) and a 7 + 7 station scene of seed 1030."""
    from fg_handeye.sim.point import random_scene
    rng = np.random.default_rng(0)
    for _ in range(180):
        ds, truth = random_scene(rng, outlier_fraction=0.15)
    yield ds, truth
    yield random_scene(np.random.default_rng(1030), n_translations=7, n_rotations=7, outlier_fraction=0.15,
                       write_pixel_sigma=False)


@pytest.mark.parametrize("mode", ["none", pytest.param("auto", marks=pytest.mark.xfail(
    strict=True, reason="issue 20: the default's nuisance lens (4 more unknowns on 14 stations) hides them"))])
def test_outliers_that_hide_each_other_are_found_without_a_stated_sigma(mode):
    """Two gross outliers among 14-15 stations and no pixel_sigma: each inflates the sigma the test
    of the other uses (masking), so the one-at-a-time test alone kept both (sigma 4.5 px where the
    truth is 0.4, the answer hundreds of millimetres off). The backward search finds both, on the
    pinhole; under the default's nuisance lens it does not (a known regression)."""
    for k, (ds, truth) in enumerate(_masking_scenes()):
        assert ds.pixel_sigma is None and truth.outliers.sum() == 2
        cal = calibrate(ds, Options(distortion=mode))
        flags = np.array([s.outlier for s in cal.stations])
        assert np.array_equal(flags, truth.outliers), f"scene {k}: flagged {np.flatnonzero(flags)}"
        assert 0.5 < cal.pixel_sigma / truth.pixel_sigma < 2.0
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        assert xi @ np.linalg.solve(cal.cov_m_T_camera, xi) < 22.5   # chi2(6) at 0.999


def test_f_tail_matches_sampling():
    from fg_handeye.core.noise import f_sf
    rng = np.random.default_rng(3)
    for d1, m, x in [(2, 5, 4.0), (4, 10, 3.0), (6, 7, 2.5), (8, 20, 1.5)]:
        F = (rng.chisquare(d1, 400_000) / d1) / (rng.chisquare(m, 400_000) / m)
        p = f_sf(x, d1, m)
        assert abs(p - np.mean(F > x)) < 4 * np.sqrt(p * (1 - p) / 400_000) + 1e-4
    assert abs(f_sf(f2_bound(12), 2, 12) - 1e-3) < 1e-12


def test_a_too_small_stated_sigma_does_not_reject_a_good_station():
    """Issue 8: 11 stations, pixel_sigma stated 4x too small. At the stated sigma one good station
    (s008) is an outlier and the other 10 then pass the test of fit (chi-square 6.3 on 6 dof), so
    it used to be rejected and no warning given. All 11 fit together at the residuals' sigma, and
    none is an outlier there: all are kept, and pixel_sigma is named as too small."""
    from fg_handeye.sim.point import random_scene
    rng = np.random.default_rng([0, 4])      # benchmarks/accuracy.py's small_sigma, scene 6
    for _ in range(7):
        ds, truth = random_scene(rng, write_pixel_sigma=True)
    ds = replace(ds, pixel_sigma=truth.pixel_sigma / 4)
    cal = calibrate(ds, Options(distortion="none"))   # the default's nuisance lens: no note (issue 20's report)
    assert not any(s.outlier for s in cal.stations)
    assert any("pixel_sigma" in n and "smaller than the residuals show" in n for n in cal.notes)
    # the residuals of this scene happen to be small: 8 dof give 0.35 px where the truth is 0.84
    assert 1.5 * ds.pixel_sigma < cal.pixel_sigma < truth.pixel_sigma
