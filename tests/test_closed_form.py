import numpy as np
import pytest

from fg_handeye.io.dataset import moving_frame
from fg_handeye.solve.closed_form import MIN_TRANSLATIONS, classify_motions, closed_form
from fg_handeye.errors import DegenerateMotionError
from fg_handeye.core.geometry import exp_so3, inv_T, make_T
from fg_handeye.sim.point import simulate

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import yardstick  # noqa: E402

from fg_handeye.core.geometry import pose_error  # noqa: E402

from conftest import hand_eye_errors, make_problem  # noqa: E402


def _cf(ds, **kw):
    w_T_m = moving_frame(ds.setup, ds.base_T_flange())
    return closed_form(w_T_m, ds.uv_px(), ids=[s.id for s in ds.stations],
                       hints=[s.motion for s in ds.stations], **kw)


@pytest.mark.parametrize("seed", range(5))
def test_exact_data_recovers_truth(setup, seed):
    ds, truth = make_problem(seed, setup=setup)
    cf = _cf(ds)
    rot, tra = hand_eye_errors(cf.m_T_camera, truth)
    assert rot < 1e-9 and tra < 1e-9
    np.testing.assert_allclose(cf.intrinsics.vector(), truth.intrinsics.vector(), atol=1e-7)
    np.testing.assert_allclose(cf.w_p_point, truth.w_p_point, atol=1e-9)
    assert np.all(cf.depths_m > 0)


def test_stations_in_random_order_without_hints(setup):
    ds, truth = make_problem(7, setup=setup, shuffle=True, hints=False)
    cf = _cf(ds)
    rot, tra = hand_eye_errors(cf.m_T_camera, truth)
    assert rot < 1e-9 and tra < 1e-9
    assert cf.motions.is_translation.sum() == 9   # 8 translations + the reference


def test_wrong_hints_are_reported():
    ds, truth = make_problem(2)
    hints = [s.motion for s in ds.stations]
    hints[3] = "rotation"        # a translation station hinted as a rotation
    hints[12] = "translation"    # a rotation station hinted as a translation
    w_T_m = moving_frame(ds.setup, ds.base_T_flange())
    cf = closed_form(w_T_m, ds.uv_px(), ids=[s.id for s in ds.stations], hints=hints)
    text = " ".join(cf.notes)
    assert "s003" in text and "s012" in text
    rot, _ = hand_eye_errors(cf.m_T_camera, truth)
    assert rot < 1e-9


def test_noise_gives_a_start_within_a_few_bounds(setup):
    """With 0.5 px noise the closed form is within a few Cramer-Rao bounds (the independent one of
    benchmarks/yardstick.py): measured RMS error / bound over these 10 scenes 2.7-3.5 (rotation),
    1.9-3.5 (translation); a start 2x worse than that fails."""
    ratios = []
    for seed in range(10):
        ds, truth = make_problem(seed, n_trans=15, n_rot=15, sigma_px=0.5, setup=setup)
        cf = _cf(ds)
        crb = yardstick.bound(ds.setup.value, ds.base_T_flange(), truth.m_T_camera, truth.intrinsics.vector(),
                              truth.w_p_point, 0.5)
        xi = pose_error(cf.m_T_camera, truth.m_T_camera)
        ratios.append((xi[:3] @ xi[:3] / np.trace(crb[:3, :3]), xi[3:] @ xi[3:] / np.trace(crb[3:6, 3:6])))
    rms = np.sqrt(np.mean(ratios, axis=0))
    assert np.all(rms < 7.0), rms
    assert np.all(rms > 1.0), rms   # the closed form is not efficient: above the bound


def test_too_few_translations():
    ds, _ = make_problem(1, n_trans=MIN_TRANSLATIONS - 1)
    with pytest.raises(DegenerateMotionError, match="translation stations"):
        _cf(ds)


def test_too_few_rotations():
    ds, _ = make_problem(1, n_rot=1)
    with pytest.raises(DegenerateMotionError, match="rotation station"):
        _cf(ds)


def _planar(ds):
    """Flatten the translations of the translation stations into the reference's xy plane."""
    T = ds.base_T_flange()
    ref = T[0]
    stations = list(ds.stations)
    from dataclasses import replace
    for i, s in enumerate(stations):
        if s.motion == "translation" and i > 0:
            Ti = T[i].copy()
            d = Ti[:3, 3] - ref[:3, 3]
            d[2] = 0.0
            Ti[:3, 3] = ref[:3, 3] + d
            stations[i] = replace(s, base_T_flange=Ti)
    return replace(ds, stations=tuple(stations))


def test_translations_in_one_plane():
    ds, _ = make_problem(1)
    with pytest.raises(DegenerateMotionError, match="one plane"):
        _cf(_planar(ds))


def test_rotations_about_one_axis():
    ds, truth = make_problem(1, n_rot=0)
    w_T_m = moving_frame(ds.setup, ds.base_T_flange())
    # add rotations of the moving frame about one axis (through various points)
    w_p = truth.w_p_point
    extra = []
    for k, ang in enumerate([15, -20, 30, 25]):
        R = w_T_m[0, :3, :3] @ exp_so3(np.radians(ang) * np.array([0, 0, 1.0]))
        extra.append(make_T(R, w_T_m[0, :3, 3] + 0.01 * k))
    extra = np.stack(extra)
    w_T_c = extra @ truth.m_T_camera
    c_p = np.einsum("nji,nj->ni", w_T_c[:, :3, :3], w_p - w_T_c[:, :3, 3])
    uv = c_p[:, :2] / c_p[:, 2:] * [truth.intrinsics.fx, truth.intrinsics.fy] + [truth.intrinsics.cx, truth.intrinsics.cy]
    uv[:, 0] += truth.intrinsics.skew * c_p[:, 1] / c_p[:, 2]
    with pytest.raises(DegenerateMotionError, match="one axis"):
        closed_form(np.concatenate([w_T_m, extra]), np.concatenate([ds.uv_px(), uv]))


def test_classify_picks_the_largest_group():
    ds, _ = make_problem(4, shuffle=True, hints=False)
    m = classify_motions(ds.base_T_flange()[:, :3, :3])
    assert m.is_translation.sum() == 9 and m.is_rotation.sum() == 8


def test_cost_is_linear_in_memory():
    """The closed form's peak memory grows linearly with the stations (a dense 3n x (n + 6) system
    would grow 100x from 2,000 to 20,000 stations; linear: 10x)."""
    import tracemalloc

    peaks = []
    for n in (1000, 10000):
        ds, _ = simulate(seed=5, n_translations=n, n_rotations=n, sigma_px=0.3)
        w_T_m = moving_frame(ds.setup, ds.base_T_flange())
        uv, hints = ds.uv_px(), [s.motion for s in ds.stations]
        tracemalloc.start()
        cf = closed_form(w_T_m, uv, hints=hints)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert len(cf.depths_m) == 2 * n + 1
    growth = peaks[1] / peaks[0]
    assert 5 < growth < 15, (growth, peaks)
    assert peaks[1] < 200e6, peaks   # 20,001 stations in well under 200 MB
