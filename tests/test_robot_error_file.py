"""The result file's robot_error section (io/robot_error_file.py), Calibration.reached_pose from a
file, and ``fg-handeye predict-pose``: the round trip, the prediction against the simulator's
truth, and every error path of the section's reader and of the command."""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import numpy as np
import pytest

from fg_handeye import cli
from fg_handeye.core.geometry import exp_se3, inv_T, log_se3, make_T, quat_xyzw_to_matrix
from fg_handeye.core.robot_error import RobotErrorModel
from fg_handeye.errors import InvalidInputError
from fg_handeye.io.dataset import save_dataset
from fg_handeye.io.files import read_document, write_document
from fg_handeye.io.result import load_result, parse_result
from fg_handeye.sim.board import random_smooth_robot_error, simulate_board
from fg_handeye.solve.pipeline import calibrate
from fg_handeye.vision.opencv_handeye import CameraModel, predict_corners

from conftest import assert_same_document

#: a smooth error correlated over the whole workspace (test_board_calibrate's _LONG)
LONG = RobotErrorModel(white_rot=math.radians(0.01), white_tra=0.05e-3, smooth_rot=math.radians(0.3),
                       smooth_tra=1.5e-3, length_m=0.7, length_rad=math.radians(65))


@pytest.fixture(scope="module")
def smooth(tmp_path_factory):
    """A board calibration with a smooth robot-error model, in memory and written to a file."""
    ds, truth = simulate_board(seed=5, n_stations=20, sigma_px=0.3, robot_error=LONG)
    cal = calibrate(replace(ds, pixel_sigma=None))
    assert cal.robot_error is not None
    path = tmp_path_factory.mktemp("robot") / "result.yaml"
    cal.save(path)
    return ds, cal, path


def test_the_section_round_trips(smooth, tmp_path):
    ds, cal, path = smooth
    back = load_result(path)
    a, b = cal.robot_error, back.robot_error
    assert b is not None and b.model == a.model                    # floats written exactly (repr)
    assert b.station_ids == tuple(s.id for s in ds.stations if s.id in b.station_ids) and len(b.station_ids) == 20
    np.testing.assert_allclose(b.base_T_flange, a.base_T_flange, atol=1e-15)
    np.testing.assert_array_equal(b.delta, a.delta)
    np.testing.assert_array_equal(b.joint_covariance, a.joint_covariance)
    np.testing.assert_allclose(b.m_T_camera, a.m_T_camera, atol=1e-15)
    np.testing.assert_allclose(b.w_T_target, a.w_T_target, atol=1e-15)
    np.testing.assert_array_equal(b.camera, a.camera)
    doc = read_document(path)
    sec = doc["robot_error"]
    assert sec["model"] == "smooth" and sec["perturbation"] == "base_T_flange_reached = base_T_flange_reported * Exp(xi)"
    assert sec["joint_estimate"]["hand_eye"]["frame"] == "flange_T_camera"
    assert sec["covariance"]["order"][:6] == ["rx", "ry", "rz", "tx", "ty", "tz"]
    assert sec["covariance"]["order"][-1] == f"{b.station_ids[-1]}/tz"
    # written again from what was read: the same section
    again = tmp_path / "again.yaml"
    back.save(again)
    assert_same_document(sec, read_document(again)["robot_error"])   # floats to 1e-12 (quaternions)


def test_reached_pose_from_the_file_is_the_in_memory_prediction(smooth):
    """The kriged pose and its covariance, and the corners at it through for_reached_poses, are the
    in-memory calibration's (to rounding), and the model's hand-eye differs from the reported one."""
    ds, cal, path = smooth
    back = load_result(path)
    cam = CameraModel(intrinsics=cal.intrinsics, distortion=np.asarray(cal.lens.coefficients, float))
    fit = cal.robot_error
    for st in ds.stations[:6]:
        T = st.base_T_flange @ exp_se3(np.r_[0.05, -0.03, 0.02, 0.02, 0.01, -0.03])   # near, not at, a station
        R0, C0 = cal.reached_pose(T)
        R1, C1 = back.reached_pose(T)
        assert np.abs(R1 - R0).max() < 1e-12
        assert np.abs(C1 - C0).max() < 1e-9 * np.abs(C0).max()
        mean, _ = fit.error_at(T[None])
        np.testing.assert_allclose(log_se3(inv_T(T) @ R0), mean[0], atol=1e-12)
        assert np.all(np.linalg.eigvalsh(C0) > 0)
        at = back.for_reached_poses()
        mine = predict_corners(replace(st, base_T_flange=R1), ds.target, ds.setup, at.m_T_camera, at.w_T_target, cam)
        joint = predict_corners(replace(st, base_T_flange=R0), ds.target, ds.setup, fit.m_T_camera, fit.w_T_target, cam)
        assert np.abs(mine - joint).max() < 1e-8
    assert np.abs(log_se3(inv_T(cal.m_T_camera) @ back.for_reached_poses().m_T_camera)).max() > 1e-4


def test_the_independent_model_round_trips(tmp_path):
    ds, _ = simulate_board(seed=3, n_stations=10, sigma_px=0.5)
    cal = calibrate(replace(ds, pixel_sigma=None))
    assert cal.robot_error is None and cal.robot_sigma_estimated is not None
    path = tmp_path / "r.yaml"
    cal.save(path)
    doc = read_document(path)
    assert doc["robot_error"]["model"] == "independent"
    del doc["robot_sigma_estimated"]            # the section alone carries the noise
    back = parse_result(doc, path)
    np.testing.assert_allclose(back.robot_sigma_estimated, cal.robot_sigma_estimated, rtol=1e-12)
    T = ds.stations[0].base_T_flange
    R, C = back.reached_pose(T)
    np.testing.assert_array_equal(R, T)
    rot, tra = cal.robot_sigma_estimated
    np.testing.assert_allclose(np.diag(C), [rot ** 2] * 3 + [tra ** 2] * 3, rtol=1e-12)


def test_predict_pose_gets_closer_to_the_reached_pose_than_the_reported_one(tmp_path, capsys):
    """Smooth robot errors drawn by random_smooth_robot_error (0.1-0.4 deg / 0.5-2 mm, correlated
    over 0.1-0.4 m and 30-90 deg), 3 scenes of 20 stations, 4 held out each: predict-pose with the
    held-out stations' dataset puts them nearer the truth's reached poses than their reported
    poses are (squared pose error in units of 0.1 deg and 1 mm, summed over the 12: measured
    0.58x here; 0.21-0.67x per scene on eye-in-hand seeds 0-3, 0.36-1.23x on eye-to-hand, where
    seed 0 is worse; 16 stations, seeds 0, 2, 3, held 2, 6, 10, 14, give 1.01x: the simulator's stations differ
    by up to 180 deg in orientation, so their errors are only partly shared), and the reached
    pose's covariance holds: the mean Mahalanobis^2 of the truth about it is a chi2(6) mean (6;
    measured 4.6 here, 4.5 over 32 poses in 8 scenes: the model slightly conservative)."""
    w = np.r_[[1 / math.radians(0.1)] * 3, [1e3] * 3]
    reported, kriged, nees = 0.0, 0.0, []
    for seed in (0, 1, 2):
        model = random_smooth_robot_error(np.random.default_rng(100 + seed))
        ds, truth = simulate_board(seed=seed, n_stations=20, sigma_px=0.3, robot_error=model)
        held = [2, 7, 12, 17]
        cal = calibrate(replace(ds, stations=tuple(s for i, s in enumerate(ds.stations) if i not in held),
                                pixel_sigma=None))
        assert cal.robot_error is not None
        res, data, out = tmp_path / f"r{seed}.yaml", tmp_path / f"d{seed}.yaml", tmp_path / f"p{seed}.yaml"
        cal.save(res)
        save_dataset(replace(ds, stations=tuple(ds.stations[i] for i in held)), data)
        assert cli.main(["predict-pose", str(res), "--dataset", str(data), "-o", str(out)]) == 0
        assert "station s002: reported translation" in capsys.readouterr().out
        rows = read_document(out)["poses"]
        assert [r["name"] for r in rows] == [f"station {ds.stations[i].id}" for i in held]
        for i, r in zip(held, rows):
            T = ds.stations[i].base_T_flange
            true = T @ exp_se3(truth.robot_delta[i])
            got = make_T(quat_xyzw_to_matrix(np.array(r["reached"]["quaternion_xyzw"])), r["reached"]["translation"])
            reported += float(np.sum((w * log_se3(inv_T(true) @ T)) ** 2))
            kriged += float(np.sum((w * log_se3(inv_T(true) @ got)) ** 2))
            e = log_se3(inv_T(got) @ true)
            nees.append(float(e @ np.linalg.solve(np.array(r["covariance"]), e)))
    assert kriged < 0.8 * reported, (kriged, reported)
    assert 2.5 < np.mean(nees) < 9.0, nees


def test_predict_pose_from_the_command_line(smooth, tmp_path, capsys):
    ds, cal, path = smooth
    T = ds.stations[4].base_T_flange
    from fg_handeye.core.geometry import matrix_to_quat_xyzw

    nums = [*T[:3, 3], *matrix_to_quat_xyzw(T[:3, :3])]
    out = tmp_path / "p.json"
    mm = [*(T[:3, 3] * 1e3), *matrix_to_quat_xyzw(T[:3, :3])]
    out_mm = tmp_path / "p_mm.yaml"
    assert cli.main(["predict-pose", str(path), "--pose", *(repr(float(v)) for v in nums), "--pose",
                     *(repr(float(v)) for v in nums), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "use the reached poses with the model's flange_T_camera" in text and "pose 2: reported" in text
    assert cli.main(["predict-pose", str(path), "--pose", *(repr(float(v)) for v in mm), "--pose-unit", "mm",
                     "-o", str(out_mm)]) == 0
    R, C = load_result(path).reached_pose(T)
    rows = read_document(out)["poses"]
    np.testing.assert_allclose(rows[0]["reached"]["translation"], R[:3, 3], atol=1e-12)
    np.testing.assert_allclose(np.array(rows[0]["covariance"]), C, rtol=1e-9, atol=1e-20)
    np.testing.assert_allclose(read_document(out_mm)["poses"][0]["reached"]["translation"], R[:3, 3], atol=1e-9)


def _cli_error(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert code == 2, (code, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fg-handeye: error: "), err
    return lines[0]


def test_predict_pose_errors(smooth, tmp_path, capsys):
    ds, cal, path = smooth
    pose = ["0.4", "0.1", "0.5", "0", "0", "0", "1"]
    assert "give --pose (one or more) or --dataset" in _cli_error(capsys, "predict-pose", path)
    d = tmp_path / "d.yaml"
    save_dataset(ds, d)
    assert "give --pose (one or more) or --dataset" in _cli_error(capsys, "predict-pose", path, "--pose", *pose,
                                                                  "--dataset", d)
    assert "--pose 1: pose: expected 7 finite numbers (xyz_qxyzw), got 6" in _cli_error(
        capsys, "predict-pose", path, "--pose", *pose[:6])
    assert "--pose 2: 'x' is not a number" in _cli_error(capsys, "predict-pose", path, "--pose", *pose,
                                                          "--pose", *pose[:6], "x")
    assert "--pose 1: pose: quaternion" in _cli_error(capsys, "predict-pose", path, "--pose", *pose[:6], "2")
    assert "--pose-layout: expected one of" in _cli_error(capsys, "predict-pose", path, "--pose", *pose,
                                                          "--pose-layout", "euler")
    assert "--pose-unit: expected m or mm" in _cli_error(capsys, "predict-pose", path, "--pose", *pose,
                                                         "--pose-unit", "km")
    assert "no such result file" in _cli_error(capsys, "predict-pose", tmp_path / "none.yaml", "--pose", *pose)
    assert "cannot write: folder" in _cli_error(capsys, "predict-pose", path, "--pose", *pose, "-o",
                                                tmp_path / "no" / "p.yaml")
    e2h = tmp_path / "e2h.yaml"
    save_dataset(replace(ds, setup=type(ds.setup)("eye_to_hand")), e2h)
    assert f"{e2h}: field setup: the dataset is eye_to_hand but the result is eye_in_hand" in _cli_error(
        capsys, "predict-pose", path, "--dataset", e2h)
    doc = read_document(path)
    for key in ("robot_error", "robot_sigma_estimated"):
        doc.pop(key)
    bare = tmp_path / "bare.yaml"
    write_document(doc, bare)
    assert f"{bare}: field robot_error: missing" in _cli_error(capsys, "predict-pose", bare, "--pose", *pose)


def _broken(path, tmp_path, edit):
    doc = read_document(path)
    edit(doc["robot_error"])
    out = tmp_path / "broken.yaml"
    write_document(doc, out)
    return out


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.update(model="kinematic"), "field robot_error.model: expected one of smooth, independent"),
    (lambda s: s.update(perturbation="reached = Exp(xi) * reported"), "field robot_error.perturbation: expected"),
    (lambda s: s.pop("perturbation"), "field robot_error.perturbation: expected"),
    (lambda s: s.update(xi=["tx", "ty", "tz", "rx", "ry", "rz"]), "field robot_error.xi: expected [rx, ry, rz"),
    (lambda s: s.update(units={"rotation": "deg", "translation": "mm"}), "field robot_error.units: expected rotation rad"),
    (lambda s: s.update(kernel="matern"), "field robot_error.kernel: expected squared_exponential_chordal"),
    (lambda s: s["smooth_sigma"].pop("rotation_rad"), "field robot_error.smooth_sigma.rotation_rad: expected a number"),
    (lambda s: s["smooth_sigma"].update(translation_m=-1e-3), "field robot_error.smooth_sigma.translation_m: expected a non-negative"),
    (lambda s: s["length"].update(rotation_rad=0.0), "field robot_error.length.rotation_rad: expected a positive number"),
    (lambda s: s["length"].update(translation_m=1e-200), "field robot_error.length: 1e-200 m"),
    (lambda s: s["independent_sigma"].update(rotation_rad=0.0), "field robot_error.independent_sigma: expected positive"),
    (lambda s: s.pop("independent_sigma"), "field robot_error.independent_sigma: expected a mapping"),
    (lambda s: s.update(fitted_on=[]), "field robot_error.fitted_on: expected a non-empty list"),
    (lambda s: s["fitted_on"][3].pop("id"), "field robot_error.fitted_on[3].id: expected a station id"),
    (lambda s: s["fitted_on"][3].update(id=s["fitted_on"][2]["id"]), "field robot_error.fitted_on[3].id: station s002 is listed twice"),
    (lambda s: s["fitted_on"][3].update(xi=[0.0] * 5), "field robot_error.fitted_on[3].xi: expected a list of 6 numbers"),
    (lambda s: s["fitted_on"][3].update(xi=[4.0, 0, 0, 0, 0, 0]), "field robot_error.fitted_on[3].xi: [4, 0, 0, 0, 0, 0] is not a pose error"),
    (lambda s: s["fitted_on"][3]["base_T_flange"].update(quaternion_xyzw=[0, 0, 0, 2]),
     "field robot_error.fitted_on[3].base_T_flange.quaternion_xyzw: norm 2"),
    (lambda s: s["fitted_on"][3].pop("base_T_flange"), "field robot_error.fitted_on[3].base_T_flange: expected a mapping"),
    (lambda s: s.pop("joint_estimate"), "field robot_error.joint_estimate: missing"),
    (lambda s: s["joint_estimate"]["hand_eye"].update(frame="base_T_camera"),
     "field robot_error.joint_estimate.hand_eye.frame: expected flange_T_camera"),
    (lambda s: s["joint_estimate"]["target"].pop("translation"), "field robot_error.joint_estimate.target.translation: missing"),
    (lambda s: s["joint_estimate"]["camera"].update(names=["fx"]), "field robot_error.joint_estimate.camera.names: expected [fx, fy"),
    (lambda s: s["joint_estimate"]["camera"]["values"].pop(), "field robot_error.joint_estimate.camera.values: expected a list of 9"),
    (lambda s: s.pop("covariance"), "field robot_error.covariance: missing"),
    (lambda s: s["covariance"]["order"].reverse(), "field robot_error.covariance.order: expected the joint order then"),
    (lambda s: s["covariance"]["matrix"][0].__setitem__(1, 1.0), "field robot_error.covariance.matrix: not symmetric"),
    (lambda s: s["covariance"]["matrix"][0].__setitem__(0, -1.0), "field robot_error.covariance.matrix: a negative variance"),
    (lambda s: s["covariance"]["matrix"].pop(), "field robot_error.covariance.matrix: expected a 141x141 nested list"),
    (lambda s: [f.update(base_T_flange=s["fitted_on"][0]["base_T_flange"]) for f in s["fitted_on"]]
     and s["independent_sigma"].update(rotation_rad=1e-300, translation_m=1e-300),
     "field robot_error: the model's covariance at the 20 fitted poses is not positive definite"),
])
def test_the_sections_reader_names_the_file_and_the_field(smooth, tmp_path, edit, message):
    _, _, path = smooth
    bad = _broken(path, tmp_path, edit)
    with pytest.raises(InvalidInputError) as e:
        load_result(bad)
    text = str(e.value)
    assert text.startswith(f"{bad}: ") and message in text and "\n" not in text, text


def test_a_section_that_is_not_a_mapping(smooth, tmp_path):
    _, _, path = smooth
    doc = read_document(path)
    doc["robot_error"] = "smooth"
    with pytest.raises(InvalidInputError, match="field robot_error: expected a mapping"):
        parse_result(copy.deepcopy(doc), tmp_path / "x.yaml")
    doc = read_document(path)
    doc.pop("joint_covariance")
    with pytest.raises(InvalidInputError, match="field joint_covariance: missing"):
        parse_result(doc, tmp_path / "x.yaml")


def test_the_docs_formula_applied_by_hand_is_reached_pose(smooth):
    """docs/robot_error.md's numpy-only block, run on the result file: the same pose and covariance."""
    import re
    from pathlib import Path

    import yaml

    ds, _, path = smooth
    text = (Path(__file__).resolve().parents[1] / "docs" / "robot_error.md").read_text()
    code = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "def reached_pose" in b)
    env: dict = {}
    exec(code, env)
    section = yaml.safe_load(Path(path).read_text())["robot_error"]
    back = load_result(path)
    for st in ds.stations[:4]:
        T = st.base_T_flange @ exp_se3(np.r_[0.1, 0.0, -0.05, 0.03, -0.02, 0.01])
        R, P = env["reached_pose"](section, T)
        R0, P0 = back.reached_pose(T)
        assert np.abs(R - R0).max() < 1e-10
        assert np.abs(P - P0).max() < 1e-8 * np.abs(P0).max()


def test_the_report_shows_the_prediction_with_and_without_the_model(smooth):
    """In sample (the stations the model was fitted on) the kriged poses fit the corners at the
    pixel noise (0.3 px), the reported ones do not (the robot's 0.3 deg / 1.5 mm error)."""
    import re

    from fg_handeye.inspect.report import render_robot_error

    ds, _, path = smooth
    html = render_robot_error(load_result(path), ds)
    m = re.search(r"without the model \(the result's hand-eye and board at the reported pose\): RMS ([\d.]+) px; "
                  r"with it \(at the kriged reached pose\): RMS ([\d.]+) px", html)
    assert m is not None, html[:2000]
    assert 0.25 < float(m.group(2)) < 0.4 and float(m.group(1)) > 3 * float(m.group(2)), m.groups()
    assert html.count("<td>yes</td>") == 20


def test_eye_to_hand_predicts_the_same_from_the_file(tmp_path):
    """Eye-to-hand (base_T_camera, flange_T_target): validate's prediction of a held-out station
    (its corners at the kriged pose and their covariance) from the file is the in-memory one."""
    from fg_handeye.solve.validate import predict_station

    ds, _ = simulate_board(setup="eye_to_hand", seed=2, n_stations=20, sigma_px=0.3, robot_error=LONG)
    cal = calibrate(replace(ds, stations=ds.stations[:18], pixel_sigma=None))
    assert cal.robot_error is not None
    path = tmp_path / "r.yaml"
    cal.save(path)
    back = load_result(path)
    assert read_document(path)["robot_error"]["joint_estimate"]["target"]["frame"] == "flange_T_target"
    for i in (18, 19):
        obs, hat, C = predict_station(ds, cal, i)
        obs1, hat1, C1 = predict_station(ds, back, i)
        assert np.abs(hat1 - hat).max() < 1e-9
        assert np.abs(C1 - C).max() < 1e-9 * np.abs(C).max()
