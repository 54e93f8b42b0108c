"""One fixed point in free motions with a known camera (free_start.py): the start, the pipeline
through it, and every exit-3 path through the CLI."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import yaml

from fg_handeye import calibrate, cli
from fg_handeye.solve.pipeline import Options
from fg_handeye.core.camera import undistort_pixels
from fg_handeye.solve.closed_form import classify_motions
from fg_handeye.io.dataset import CameraPrior, Setup, load_dataset, moving_frame, save_dataset
from fg_handeye.errors import DegenerateMotionError
from fg_handeye.solve.free_start import bearing_rays, free_motion_start, linear_point_translation, so3_samples
from fg_handeye.core.geometry import exp_so3, inv_T, pose_error
from fg_handeye.io.result import load_result
from fg_handeye.sim.point import random_lens, simulate

#: chi-square quantiles: 6 dof at 1 - 1e-4 (one scene), and the 3-sigma band of the mean of 6 dof
#: over 16 scenes (std sqrt(12 / 16) = 0.87)
CHI2_6_1E4 = 27.86


def free_scene(seed: int, setup: Setup | str = Setup.EYE_IN_HAND, *, n: int = 16, sigma_px: float = 0.5,
               lens: bool = False, camera: str = "fixed", **kw):
    rng = np.random.default_rng([seed, 10])
    if lens:
        return simulate(setup=setup, rng=rng, seed=None, n_translations=0, n_rotations=n - 1, sigma_px=sigma_px,
                        motion="free", lens=random_lens(rng), lens_in_file=camera, view_spread=0.9, **kw)
    return simulate(setup=setup, rng=rng, seed=None, n_translations=0, n_rotations=n - 1, sigma_px=sigma_px,
                    motion="free", camera_in_file=camera, **kw)


def start_inputs(ds):
    w_T_m = moving_frame(ds.setup, ds.base_T_flange())
    K5 = ds.camera.intrinsics.vector()
    uv, _ = undistort_pixels(ds.uv_px(), K5, ds.camera.lens)
    return w_T_m, uv, K5, classify_motions(w_T_m[:, :3, :3])


def test_simulated_free_motions_have_no_two_stations_alike():
    ds, truth = free_scene(0, n=20)
    R = ds.base_T_flange()[:, :3, :3]
    tr = np.einsum("aji,bji->ab", R, R)
    np.fill_diagonal(tr, -1.0)
    assert np.degrees(np.arccos(np.clip((tr.max() - 1) / 2, -1, 1))) > 1.0   # every pair > 1 deg apart
    assert all(s.motion == "free" for s in ds.stations) and len(ds.stations) == 20
    assert ds.camera is not None and ds.camera.sigma is None and ds.camera.lens is None
    np.testing.assert_allclose(ds.camera.intrinsics.vector(), truth.intrinsics.vector())


def test_so3_samples_cover_the_rotations():
    S = so3_samples(4096)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", S, S), np.broadcast_to(np.eye(3), S.shape), atol=1e-12)
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(200):
        R = exp_so3(rng.normal(size=3) * 2)
        tr = np.einsum("ij,nij->n", R, S).max()
        worst = max(worst, np.degrees(np.arccos(np.clip((tr - 1) / 2, -1, 1))))
    assert worst < 13.5          # the covering radius the module documents (13.4 deg measured)


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_linear_step_is_exact_at_the_true_rotation(setup):
    ds, truth = free_scene(2, setup, sigma_px=0.0)
    w_T_m, uv, K5, _ = start_inputs(ds)
    w_p, m_t_c, z = linear_point_translation(w_T_m, bearing_rays(uv, K5), truth.m_T_camera[None, :3, :3])
    np.testing.assert_allclose(w_p[0], truth.w_p_point, atol=1e-9)
    np.testing.assert_allclose(m_t_c[0], truth.m_T_camera[:3, 3], atol=1e-9)
    c_T_w = inv_T(w_T_m @ truth.m_T_camera)
    c_p = np.einsum("nij,j->ni", c_T_w[:, :3, :3], truth.w_p_point) + c_T_w[:, :3, 3]
    np.testing.assert_allclose(z[0], np.linalg.norm(c_p, axis=1), rtol=1e-9)   # the range along each ray


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
@pytest.mark.parametrize("lens", [False, True])
def test_start_recovers_exact_data_without_a_guess(setup, lens):
    ds, truth = free_scene(3, setup, sigma_px=0.0, lens=lens)
    w_T_m, uv, K5, motions = start_inputs(ds)
    fs = free_motion_start(w_T_m, uv, K5, motions, threshold_px=8.0)
    xi = pose_error(fs.consensus.start.m_T_camera, truth.m_T_camera)
    assert np.linalg.norm(xi[:3]) < 1e-7 and np.linalg.norm(xi[3:]) < 1e-7
    np.testing.assert_allclose(fs.consensus.start.w_p_point, truth.w_p_point, atol=1e-7)
    assert fs.share == 1.0 and np.all(fs.consensus.start.depths_m > 0)


def test_a_large_capture_searches_a_subset_and_fits_every_station():
    ds, truth = free_scene(13, Setup.EYE_TO_HAND, n=260, sigma_px=0.0, outlier_fraction=0.1)
    w_T_m, uv, K5, motions = start_inputs(ds)
    fs = free_motion_start(w_T_m, uv, K5, motions, threshold_px=8.0)
    np.testing.assert_array_equal(fs.consensus.inliers, ~truth.outliers)      # every station judged
    xi = pose_error(fs.consensus.start.m_T_camera, truth.m_T_camera)
    assert np.linalg.norm(xi) < 1e-7


def test_a_hint_is_one_more_candidate_never_needed():
    ds, truth = free_scene(4, sigma_px=0.5)
    w_T_m, uv, K5, motions = start_inputs(ds)
    plain = free_motion_start(w_T_m, uv, K5, motions, threshold_px=8.0)
    # a wrong hint (90 deg off) does not move the answer; the samples find it
    wrong = truth.m_T_camera[:3, :3] @ exp_so3([np.pi / 2, 0, 0])
    hinted = free_motion_start(w_T_m, uv, K5, motions, threshold_px=8.0, m_R_c_hint=wrong)
    assert hinted.samples == plain.samples + 1 and "hint" in hinted.note
    np.testing.assert_allclose(hinted.consensus.start.m_T_camera, plain.consensus.start.m_T_camera, atol=1e-9)


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
@pytest.mark.parametrize("how", ["fixed", "prior", "lens_fixed"])
def test_calibrates_random_free_scenes_within_the_reported_covariance(setup, how):
    """Random free-motion scenes (8-30 stations, 0.2-1 px): the refined hand-eye is within the
    reported covariance of the truth (NEES of each scene below the 1e-4 quantile, the mean of
    the scenes within 3 sigma of 6); the intrinsics prior is honoured (a fixed camera stays put)."""
    nees = []
    for seed in range(4):
        rng = np.random.default_rng([seed, 11])
        n, sigma = int(rng.integers(8, 31)), float(rng.uniform(0.2, 1.0))
        ds, truth = free_scene(seed, setup, n=n, sigma_px=sigma, lens=how == "lens_fixed",
                               camera="prior" if how == "prior" else "fixed")
        cal = calibrate(ds)
        assert any(note.startswith("start: free motions") for note in cal.notes)
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        nees.append(xi @ np.linalg.solve(cal.cov_m_T_camera, xi))
        assert nees[-1] < CHI2_6_1E4, (seed, nees[-1])
        if how != "prior":
            np.testing.assert_allclose(cal.intrinsics.vector(), ds.camera.intrinsics.vector())
        else:   # within the prior's 4 sigma of the truth
            assert np.all(np.abs(cal.intrinsics.vector() - truth.intrinsics.vector()) < 4 * ds.camera.sigma)
        if how == "lens_fixed":
            np.testing.assert_allclose(cal.lens.coefficients, truth.lens.coefficients)
    assert np.mean(nees) < 6 + 3 * np.sqrt(12 / len(nees)), nees


def test_free_motion_outliers_are_rejected():
    ds, truth = free_scene(5, n=24, sigma_px=0.5, outlier_fraction=0.1)
    cal = calibrate(ds)
    flagged = np.array([s.outlier for s in cal.stations])
    np.testing.assert_array_equal(flagged, truth.outliers)
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    assert xi @ np.linalg.solve(cal.cov_m_T_camera, xi) < CHI2_6_1E4


def test_without_robust_the_start_is_refined_as_is():
    ds, truth = free_scene(6, Setup.EYE_TO_HAND, n=12)
    cal = calibrate(ds, Options(robust=False))
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    assert xi @ np.linalg.solve(cal.cov_m_T_camera, xi) < CHI2_6_1E4
    xi0 = pose_error(cal.initial.m_T_camera, truth.m_T_camera)
    assert np.degrees(np.linalg.norm(xi0[:3])) < 5.0        # the start that refinement began from


def test_a_seed_protocol_capture_keeps_the_closed_form(tmp_path):
    ds, _ = simulate(seed=7, n_translations=8, n_rotations=8, lens=random_lens(np.random.default_rng(7)),
                     lens_in_file="fixed", view_spread=0.9)
    cal = calibrate(ds)
    assert not any(note.startswith("start: free motions") for note in cal.notes)


# ------------------------------------------------------------------ the CLI, exit 0 and exit 3


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_cli_simulates_and_calibrates_free_motions(tmp_path, capsys, setup):
    code, _, err = run(capsys, "simulate", "-o", tmp_path, "--setup", setup, "--motion", "free", "--translations", "0",
                       "--rotations", "14", "--seed", "2", "--distortion", "plumb_bob:-0.2,0.05,0,0,0",
                       "--distortion-in-file", "fixed")
    assert code == 0, err
    doc = yaml.safe_load((tmp_path / "dataset.yaml").read_text())
    assert {s["motion"] for s in doc["stations"]} == {"free"} and len(doc["stations"]) == 15
    code, out, err = run(capsys, "calibrate", tmp_path / "dataset.yaml", "-o", tmp_path / "r.yaml")
    assert code == 0, err
    assert "note: start: free motions with the known camera" in out
    res = yaml.safe_load((tmp_path / "r.yaml").read_text())
    assert any(n.startswith("start: free motions") for n in res["notes"])
    truth = yaml.safe_load((tmp_path / "truth.yaml").read_text())
    d = np.array(res["hand_eye"]["translation"]) - truth["hand_eye"]["translation"]
    assert np.all(np.abs(d) < 5e-3 * np.array(res["hand_eye"]["std"]["translation_mm"]))   # 5 sigma
    if setup == "eye_in_hand":   # the report names the start
        code, _, err = run(capsys, "report", tmp_path / "r.yaml", "--dataset", tmp_path / "dataset.yaml",
                           "-o", tmp_path / "report")
        assert code == 0, err
        assert "the free-motion start" in (tmp_path / "report" / "index.html").read_text()


def test_cli_simulate_refuses_a_camera_twice(tmp_path, capsys):
    code, _, err = run(capsys, "simulate", "-o", tmp_path, "--distortion", "plumb_bob:-0.2,0,0,0,0",
                       "--camera-in-file", "fixed")
    assert code == 2 and "--camera-in-file fixed" in err and err.count("\n") == 1


def _write(tmp_path, ds, name="d.yaml"):
    p = tmp_path / name
    save_dataset(replace(ds, path=p), p)
    return p


def _one_axis(ds, truth):
    """Every station turned about one axis (the reference camera's y) through the point."""
    return simulate(setup=ds.setup, seed=8, n_translations=0, n_rotations=11, motion="free", camera_in_file="fixed",
                    rotation_axis=np.array([0.0, 1.0, 0.0]))[0]


def _no_rotation(ds, truth):
    """Five pure translations of the reference and nothing else: no rotation for the closed form's
    step 2, nor for free motions."""
    seed_ds, _ = simulate(seed=8, n_translations=5, n_rotations=0, camera_in_file="fixed")
    return seed_ds


EXIT3 = {
    "no camera": (lambda ds, truth: replace(ds, camera=None),
                  ["only 0 translation stations", "free motions need a known camera instead: give camera (fixed, "
                   "or with sigma) or camera_info"]),
    "too few stations": (lambda ds, truth: replace(ds, stations=ds.stations[:5]),
                         ["free motions with a known camera: 5 stations, at least 6 are needed", "add stations"]),
    "too few for a camera prior": (
        lambda ds, truth: replace(ds, stations=ds.stations[:7],
                                  camera=CameraPrior(intrinsics=ds.camera.intrinsics, sigma=np.full(5, 2.0))),
        ["7 stations, at least 8 are needed (14 unknowns"]),
    "rotations about one axis": (_one_axis, ["the 11 rotations are all about one axis",
                                             "rotate about at least two non-parallel axes"]),
    "no rotation": (_no_rotation, ["only 0 station(s) rotate", "two non-parallel axes"]),
    "pixels that no rotation explains": (
        lambda ds, truth: ds.with_pixels(list(ds.uv_px()[np.random.default_rng(0).permutation(len(ds.stations))])),
        ["no hand-eye rotation puts the point in front of the cameras", "check the camera"]),
}


@pytest.mark.parametrize("name", list(EXIT3))
def test_cli_exit_3_says_what_free_motions_need(tmp_path, capsys, name):
    ds, truth = free_scene(9, n=13)
    mutate, messages = EXIT3[name]
    p = _write(tmp_path, mutate(ds, truth))
    code, _, err = run(capsys, "calibrate", p, "-o", tmp_path / "r.yaml")
    assert code == 3, err
    line = [x for x in err.splitlines() if x.startswith("fg-handeye: error:")]
    assert len(line) == 1 and "Traceback" not in err
    for m in messages:
        assert m in line[0], line[0]
    assert not (tmp_path / "r.yaml").exists()


def test_no_camera_and_one_axis_gives_the_closed_forms_reason_alone():
    """Where a camera would not help either (one rotation axis), the message does not ask for one."""
    ds = simulate(seed=8, n_translations=2, n_rotations=8, rotation_axis=np.array([0.0, 1.0, 0.0]))[0]
    with pytest.raises(DegenerateMotionError) as e:
        calibrate(ds)
    assert "only 2 translation stations" in str(e.value) and "camera" not in str(e.value)


def test_a_free_dataset_round_trips_through_the_file(tmp_path):
    ds, truth = free_scene(10, Setup.EYE_TO_HAND, lens=True, camera="prior")
    p = _write(tmp_path, ds)
    cal = calibrate(load_dataset(p))
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    assert xi @ np.linalg.solve(cal.cov_m_T_camera, xi) < CHI2_6_1E4


@pytest.mark.parametrize("where", ["dataset", "--camera-info"])
def test_a_camera_info_file_is_a_known_camera(tmp_path, capsys, where):
    """The camera and lens from a ROS camera_info YAML (held fixed), named in the dataset or on the
    command line: the free-motion start runs and the refined hand-eye covers the truth."""
    from fg_handeye.io.camera_info import write_camera_info

    ds, truth = free_scene(12, Setup.EYE_TO_HAND, n=14, lens=True, camera="none")
    assert ds.camera is None
    write_camera_info(tmp_path / "camera_info.yaml", truth.intrinsics, truth.lens, ds.image_size)
    p = _write(tmp_path, ds)
    extra = ["--camera-info", tmp_path / "camera_info.yaml"]
    if where == "dataset":
        doc = yaml.safe_load(p.read_text())
        doc["camera_info"] = "camera_info.yaml"
        p.write_text(yaml.safe_dump(doc, sort_keys=False))
        extra = []
    code, out, err = run(capsys, "calibrate", p, "-o", tmp_path / "r.yaml", *extra)
    assert code == 0, err
    assert "note: start: free motions with the known camera" in out
    cal = load_result(tmp_path / "r.yaml")
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    assert xi @ np.linalg.solve(cal.cov_m_T_camera, xi) < CHI2_6_1E4
    np.testing.assert_allclose(cal.lens.coefficients, truth.lens.coefficients)   # held fixed
