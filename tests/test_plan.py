"""Planning the capture (issue 12): constraints rechecked independently at perturbed truths, the
planned capture calibrates within its predicted sigma, the prediction equals the graph's, and
every error path of the request."""

from __future__ import annotations

import copy
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from fg_handeye import cli
from fg_handeye import plan as P
from fg_handeye.solve.pipeline import Options, calibrate
from fg_handeye.solve.point_capture import robot_covariance
from fg_handeye.core.camera import make_lens
from fg_handeye.core.camera import project as project_lens
from fg_handeye.solve.closed_form import check_motions, classify_motions
from fg_handeye.io.dataset import RobotSigma, Setup, load_dataset, moving_frame
from fg_handeye.io.files import read_document, write_document
from fg_handeye.core.geometry import inv_T, pose_error, project_point, quat_xyzw_to_matrix
from fg_handeye.solve.graph import Estimate, Problem, covariance_at
from fg_handeye.sim.point import observe, simulate

from conftest import make_problem

#: chi-square 6 dof at 99.73 % (the 3-sigma probability): a 6-D error "within 3 sigma"
CHI2_6_3SIGMA = 20.06


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def request(seed: int, setup: str, stations: int = 20, **kw) -> P.PlanRequest:
    return P.random_request(np.random.default_rng(seed), setup=setup, stations=stations, **kw)


# --------------------------------------------------------------------------- the constraints


def _independent_check(req: P.PlanRequest, b_T_f: np.ndarray, truth: P.Guess) -> None:
    """Every constraint of the plan, rechecked from the poses alone with geometry.project_point."""
    w, h = req.image_size
    m = req.margin_px
    w_T_m = b_T_f if req.setup is Setup.EYE_IN_HAND else inv_T(b_T_f)
    uv, z = project_point(w_T_m, truth.m_T_camera, truth.intrinsics.vector(), truth.w_p_point)
    assert np.all(z > 0), "point behind a camera"
    assert np.all((uv[:, 0] >= m) & (uv[:, 0] <= w - 1 - m) & (uv[:, 1] >= m) & (uv[:, 1] <= h - 1 - m)), \
        f"point outside the image by the margin: worst {np.min(np.minimum.reduce([uv[:, 0], uv[:, 1], w - 1 - uv[:, 0], h - 1 - uv[:, 1]])):.1f} px < {m:.1f}"


def _check_static(req: P.PlanRequest, plan: P.Plan) -> None:
    b_T_f = plan.dataset.base_T_flange()
    assert len(b_T_f) == req.stations
    np.testing.assert_allclose(b_T_f[0], req.base_T_flange_start, atol=1e-12)   # the start comes first
    pos = b_T_f[:, :3, 3]
    assert np.all(pos >= req.workspace.box_min - 1e-9) and np.all(pos <= req.workspace.box_max + 1e-9)
    # tilt from the quaternions: angle = 2 acos |q0 . qi|
    from fg_handeye.core.geometry import matrix_to_quat_xyzw

    q = np.stack([matrix_to_quat_xyzw(T[:3, :3]) for T in b_T_f])
    tilt = 2 * np.arccos(np.clip(np.abs(q @ q[0]), 0, 1))
    assert np.all(tilt <= req.workspace.max_tilt_rad + 1e-9)
    # what the closed form needs, and the hints say what the poses do
    w_T_m = moving_frame(req.setup, b_T_f)
    mot = classify_motions(w_T_m[:, :3, :3])
    check_motions(w_T_m, mot)
    hints = np.array([s.motion == "translation" for s in plan.dataset.stations])
    np.testing.assert_array_equal(hints, mot.is_translation)
    assert np.all(mot.is_translation | mot.is_rotation)
    assert mot.is_translation.sum() - 1 >= 5 and mot.is_rotation.sum() >= 2


@pytest.mark.parametrize("seed", range(4))
def test_planned_stations_satisfy_every_constraint_at_perturbed_truths(seed):
    req = request(seed, ["eye_in_hand", "eye_to_hand"][seed % 2])
    plan = P.plan(req, seed=seed)
    _check_static(req, plan)
    b_T_f = plan.dataset.base_T_flange()
    _independent_check(req, b_T_f, plan.guess)
    rng = np.random.default_rng(1000 + seed)
    for _ in range(25):   # truths 2 cm / 10 deg / 10 % away from the guess in random directions
        truth = P.perturbed_truth(req, rng)
        # the scene is consistent with the start observation
        uv0, _ = project_point(moving_frame(req.setup, b_T_f[:1]), truth.m_T_camera, truth.intrinsics.vector(),
                               truth.w_p_point)
        np.testing.assert_allclose(uv0[0], req.point_pixel, atol=1e-6)
        _independent_check(req, b_T_f, truth)


def test_refinement_lowers_the_criterion_and_beats_random_captures():
    req = request(2, "eye_in_hand")
    guess, pool = P.request_pool(req, seed=2)
    plain = P.plan(req, seed=2, refine=False, criterion="distance")
    refined = P.plan(req, seed=2, criterion="distance")
    w = P.criterion_weights(req.point_distance_m)
    crit = lambda p: float(w @ np.diag(p.prediction.covariance))  # noqa: E731
    assert crit(refined) < 0.85 * crit(plain)       # measured 0.74 on this scene
    # random captures of the same size from the same pool (with what the closed form needs)
    rng = np.random.default_rng(0)
    worse = []
    while len(worse) < 10:
        idx = np.r_[0, 1 + rng.choice(len(pool.base_T_flange) - 1, req.stations - 1, replace=False)]
        if pool.is_translation[idx].sum() < 7 or (~pool.is_translation[idx]).sum() < 3:
            continue
        q = P.predict_capture(P.plan_model(req, pool.base_T_flange[idx]), guess)
        worse.append(q.sigma_rotation_deg() / plain.prediction.sigma_rotation_deg())
    assert np.median(worse) > 2.7                   # measured 3.04 on this scene


@pytest.mark.parametrize("seed", range(2))
def test_no_truth_of_the_rough_set_loses_the_point(seed):
    """The worst truths (not random ones): for every planned station and side of the view, a
    stronger search than the plan's own (10 conditional-gradient steps from the first-order
    maximiser and 6 from each of 6 random starts) finds no truth within the roughness that moves
    the point out of the margin or too close."""
    from fg_handeye.plan import view as V

    req = request(50 + seed, ["eye_in_hand", "eye_to_hand"][seed], lens=STRONG_LENS if seed else None)
    plan = P.plan(req, seed=seed)
    w_T_m = moving_frame(req.setup, plan.dataset.base_T_flange())
    T0, uv0, d0 = req.base_T_flange_start, req.point_pixel, req.point_distance_m
    J = V.jacobian(w_T_m, plan.guess, V.perturbed_scenes(req.setup, T0, plan.guess, uv0, d0, P.Roughness()))
    uv, z, r = P.pixels(w_T_m, plan.guess.m_T_camera, plan.guess.intrinsics.vector(), plan.guess.w_p_point, req.lens)
    f = np.column_stack([uv, z, r])
    w, h = req.image_size
    m = req.margin_px
    limits = {(0, -1.0): m, (0, 1.0): w - 1 - m, (1, -1.0): m, (1, 1.0): h - 1 - m,
              (2, -1.0): V.MIN_DEPTH_FRACTION * d0, (3, 1.0): P.radius_limit(req.lens)}
    rng = np.random.default_rng(seed)
    for side, lim in limits.items():
        if not np.isfinite(lim):
            continue
        sd = np.tile(side, (len(w_T_m), 1))
        worst, theta = V.worst_case(req.setup, w_T_m, plan.guess, T0, uv0, d0, sd, J=J, iterations=10)
        assert np.all(np.abs(theta[:, :3]).max(axis=1) <= P.ROUGH_ROTATION_RAD + 1e-12)   # within the rough set
        for _ in range(6):
            th0 = rng.uniform(-1, 1, size=(len(w_T_m), 8)) * P.Roughness().sizes()
            worst = np.fmax(worst, V.worst_case(req.setup, w_T_m, plan.guess, T0, uv0, d0, sd, theta0=th0,
                                                iterations=6)[0])
        slack = side[1] * (lim - f[:, side[0]])
        assert np.all(worst < slack), (side, float(np.min(slack - worst)))
        # the search is at least the plan's own (3 steps from the first-order maximiser)
        own, _ = V.worst_case(req.setup, w_T_m, plan.guess, T0, uv0, d0, sd, J=J)
        assert np.all(worst >= own - 1e-9)


def test_a_looser_guess_is_not_covered():
    """The check must be able to fail: at 3x the roughness the margin is lost somewhere."""
    req = request(1, "eye_in_hand")
    plan = P.plan(req, seed=1)
    rng = np.random.default_rng(5)
    lost = 0
    for _ in range(25):
        truth = P.perturbed_truth(req, rng, P.Roughness(rotation_rad=math.radians(30), translation_m=0.06, focal=0.3))
        try:
            _independent_check(req, plan.dataset.base_T_flange(), truth)
        except AssertionError:
            lost += 1
    assert lost > 0


# --------------------------------------------------------------------------- the prediction is right


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_planned_capture_calibrates_within_3_sigma_of_the_truth(setup):
    rng = np.random.default_rng(7)
    nees_pred, nees_cal = [], []
    for seed in range(3):
        req = request(20 + seed, setup, pixel_sigma=0.5, robot_sigma=RobotSigma(rotation_rad=math.radians(0.01),
                                                                                 translation_m=5e-5))
        plan = P.plan(req, seed=seed)
        truth = P.perturbed_truth(req, rng)
        ds, _ = observe(setup=setup, base_T_flange=plan.dataset.base_T_flange(), m_T_camera=truth.m_T_camera,
                        intrinsics=truth.intrinsics, w_p_point=truth.w_p_point, image_size=req.image_size,
                        sigma_px=0.5, robot_sigma=req.robot_sigma, rng=rng,
                        motions=[s.motion for s in plan.dataset.stations], ids=[s.id for s in plan.dataset.stations])
        assert all(s.uv_px is not None for s in ds.stations)
        # every planned station kept and the pinhole: the prediction is for this capture and model
        # (the robust default may reject a good station with its nominal 1e-3 false-alarm rate, and a
        # planned station has high leverage: seed 2 loses one and its tx, ty 1-sigma grows 1.9x;
        # --distortion auto's score test has a false-alarm rate of its own, about 5e-4: on the
        # minimax plan of seed 2 this draw's k1 k2 statistic is 17 > 15.2, while over 100 other draws
        # its mean is 1.83, chi-square 2 dof, and none exceeds 15.2)
        cal = calibrate(ds, Options(robust=False, distortion="none"))
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        nees_pred.append(float(xi @ np.linalg.solve(plan.prediction.block("hand_eye"), xi)))
        nees_cal.append(float(xi @ np.linalg.solve(cal.cov_m_T_camera, xi)))
        # the prediction made at the guess is close to the calibration's own covariance (the truth's
        # focal length is 10 % off the guess: that alone moves every sigma by about 10 %)
        ratio = np.sqrt(np.diag(cal.cov_m_T_camera) / np.diag(plan.prediction.block("hand_eye")))
        assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio
    assert max(nees_pred) < CHI2_6_3SIGMA and max(nees_cal) < CHI2_6_3SIGMA, (nees_pred, nees_cal)


def test_selection_model_equals_the_graph_with_robot_noise(setup):
    """The numpy per-station information (robot noise marginalised) is the graph's covariance."""
    req = request(3, setup.value, robot_sigma=RobotSigma(rotation_rad=math.radians(0.05), translation_m=2e-4))
    plan = P.plan(req, seed=3, refine=False)
    b_T_f = plan.dataset.base_T_flange()
    A = P.station_information(req.setup, b_T_f, plan.guess, req.pixel_sigma, robot_covariance(plan.dataset, b_T_f))
    C = np.linalg.inv(np.einsum("nji,njk->ik", A, A))
    np.testing.assert_allclose(np.sqrt(np.diag(C)), np.sqrt(np.diag(plan.prediction.covariance)), rtol=1e-4)


def test_predict_on_a_simulated_dataset_is_covariance_at_the_truth(setup):
    ds, truth = make_problem(4, 10, 10, 0.5, setup=setup, robot_sigma=RobotSigma(rotation_rad=1e-4, translation_m=1e-4))
    guess = P.Guess(m_T_camera=truth.m_T_camera, intrinsics=truth.intrinsics, w_p_point=truth.w_p_point)
    pred = P.predict_capture(ds, guess)
    b_T_f = ds.base_T_flange()
    want = covariance_at(Problem(w_T_m=moving_frame(setup, b_T_f), uv_px=ds.uv_px(), pixel_sigma=0.5,
                                 cov_w_T_m=robot_covariance(ds, b_T_f)),
                         Estimate(m_T_c=truth.m_T_camera, K=truth.intrinsics.vector(), w_p=truth.w_p_point))
    np.testing.assert_allclose(pred.covariance, want, rtol=1e-9, atol=1e-18)


def test_predict_cli_with_a_result_and_with_a_hand_eye_guess(tmp_path, capsys):
    ds, truth = make_problem(2, 10, 10, 0.5)
    src = tmp_path / "d.yaml"
    from fg_handeye.io.dataset import save_dataset

    save_dataset(ds, src)
    # the plan predicts a pinhole where the dataset gives no lens; calibrate's default now carries
    # a nuisance lens (issue 20): the pinhole is asked for, as the prediction assumes
    assert run(capsys, "calibrate", src, "-o", tmp_path / "r.yaml", "--distortion", "none")[0] == 0
    code, out, err = run(capsys, "predict", src, "--result", tmp_path / "r.yaml", "-o", tmp_path / "p.yaml")
    assert code == 0, err
    doc = yaml.safe_load((tmp_path / "p.yaml").read_text())
    for key in ("fg_handeye_prediction", "setup", "stations", "hand_eye", "intrinsics", "point"):
        assert key in doc
    assert doc["hand_eye"]["frame"] == "flange_T_camera" and len(doc["hand_eye"]["std"]["rotation_deg"]) == 3
    from fg_handeye.io.result import load_result

    cal = load_result(tmp_path / "r.yaml")
    want = covariance_at(Problem(w_T_m=ds.base_T_flange(), uv_px=ds.uv_px(), pixel_sigma=0.5),
                         Estimate(m_T_c=cal.m_T_camera, K=cal.intrinsics.vector(), w_p=cal.w_p_point))
    np.testing.assert_allclose(np.array(doc["hand_eye"]["covariance"]), want[:6, :6], rtol=1e-6)
    # a hand-eye guess: the intrinsics from the dataset's camera (held fixed), the point triangulated
    ds_cam = replace(ds, camera=__import__("fg_handeye.io.dataset", fromlist=["CameraPrior"]).CameraPrior(
        intrinsics=truth.intrinsics))
    save_dataset(ds_cam, tmp_path / "dc.yaml")
    from fg_handeye.core.geometry import matrix_to_quat_xyzw

    write_document({"translation": truth.m_T_camera[:3, 3].tolist(),
                    "quaternion_xyzw": matrix_to_quat_xyzw(truth.m_T_camera[:3, :3]).tolist()}, tmp_path / "g.yaml")
    code, out, err = run(capsys, "predict", tmp_path / "dc.yaml", "--hand-eye-guess", tmp_path / "g.yaml")
    assert code == 0, err
    assert "predicted 1 sigma" in out
    code, _, err = run(capsys, "predict", src, "--hand-eye-guess", tmp_path / "g.yaml")
    assert code == 2 and "field camera" in err
    code, _, err = run(capsys, "predict", src, "--hand-eye-guess", tmp_path / "g.yaml", "--result", tmp_path / "r.yaml")
    assert code == 2 and "not both" in err


# --------------------------------------------------------------------------- the command line


def _write_request(tmp_path: Path, doc: dict, name: str = "req.yaml") -> Path:
    path = tmp_path / name
    write_document(doc, path)
    return path


def test_plan_cli_writes_plan_prediction_and_csv(tmp_path, capsys):
    req = request(11, "eye_in_hand", stations=16)
    src = _write_request(tmp_path, P.request_to_document(req))
    code, out, err = run(capsys, "plan", src, "-o", tmp_path / "plan.json", "--csv", tmp_path / "plan.csv")
    assert code == 0, err
    assert "predicted 1 sigma" in out and "hand-eye flange_T_camera" in out and "intrinsics" in out and "point" in out
    plan_ds = load_dataset(tmp_path / "plan.json")
    assert len(plan_ds.stations) == 16 and all(s.uv_px is None for s in plan_ds.stations)
    assert all(s.motion in ("translation", "rotation") for s in plan_ds.stations)
    raw = read_document(tmp_path / "plan.json")
    assert all("pixel" not in s for s in raw["stations"])
    # expected_pixel is where the guess puts the point; plan.point_guess is the start pixel back-projected
    g = raw["plan"]
    from fg_handeye.core.geometry import make_T

    m_T_c = make_T(quat_xyzw_to_matrix(np.array(g["hand_eye_guess"]["quaternion_xyzw"])), g["hand_eye_guess"]["translation"])
    K = [g["intrinsics_guess"][k] for k in ("fx", "fy", "skew", "cx", "cy")]
    uv, _ = project_point(plan_ds.base_T_flange(), m_T_c, K, np.array(g["point_guess"]["position"]))
    np.testing.assert_allclose(uv, [s["expected_pixel"] for s in raw["stations"]], atol=1e-6)
    np.testing.assert_allclose(uv[0], req.point_pixel, atol=1e-6)
    pred = read_document(tmp_path / "plan.prediction.json")
    assert pred["fg_handeye_prediction"] == 1 and pred["stations"] == 16
    assert np.array(pred["hand_eye"]["covariance"]).shape == (6, 6)
    assert np.array(pred["intrinsics"]["covariance"]).shape == (5, 5)
    assert np.array(pred["point"]["covariance"]).shape == (3, 3)
    # the CSV is the plan's base_T_flange, in metres
    rows = np.loadtxt(tmp_path / "plan.csv", delimiter=",", skiprows=1)
    assert (tmp_path / "plan.csv").read_text().splitlines()[0] == "x,y,z,qx,qy,qz,qw"
    b_T_f = plan_ds.base_T_flange()
    np.testing.assert_allclose(rows[:, :3], b_T_f[:, :3, 3], atol=1e-12)
    np.testing.assert_allclose(quat_xyzw_to_matrix(rows[:, 3:]), b_T_f[:, :3, :3], atol=1e-12)
    # predict on the plan gives the plan's prediction
    code, _, err = run(capsys, "predict", tmp_path / "plan.json", "-o", tmp_path / "again.json")
    assert code == 0, err
    np.testing.assert_allclose(read_document(tmp_path / "again.json")["hand_eye"]["covariance"],
                               pred["hand_eye"]["covariance"], rtol=1e-9)


def test_plan_in_millimetres_is_the_plan_in_metres(tmp_path, capsys):
    req = request(12, "eye_to_hand", stations=12)
    doc = P.request_to_document(req)
    mm = copy.deepcopy(doc)
    mm["length_unit"] = "mm"
    for keys in (("hand_eye_guess", "translation"), ("start", "base_T_flange", "translation"),
                 ("workspace", "box_min"), ("workspace", "box_max")):
        d = mm
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = [v * 1e3 for v in d[keys[-1]]]
    mm["start"]["point_distance"] *= 1e3
    a = P.plan(P.parse_request(doc, "a.yaml"), seed=0, refine=False)
    b = P.plan(P.parse_request(mm, "b.yaml"), seed=0, refine=False)
    np.testing.assert_allclose(a.dataset.base_T_flange(), b.dataset.base_T_flange(), atol=1e-9)
    assert b.dataset.length_unit == "mm"


def _valid_doc() -> dict:
    return P.request_to_document(request(13, "eye_in_hand", stations=12))


def _set(doc: dict, keys: str, value) -> dict:
    doc = copy.deepcopy(doc)
    d = doc
    parts = keys.split(".")
    for k in parts[:-1]:
        d = d[k]
    if value is _DELETE:
        del d[parts[-1]]
    else:
        d[parts[-1]] = value(d[parts[-1]]) if callable(value) else value
    return doc


_DELETE = object()


@pytest.mark.parametrize("keys,value,field", [
    ("fg_handeye_plan_request", 2, "fg_handeye_plan_request"),
    ("setup", "eye_on_hand", "setup"),
    ("image_size", [1280], "image_size"),
    ("camera", _DELETE, "field camera"),
    ("camera.fx", -5.0, "camera.fx"),
    ("hand_eye_guess.quaternion_xyzw", [0.0, 0.0, 0.5, 0.5], "hand_eye_guess.quaternion_xyzw"),
    ("start.point_distance", 0.0, "start.point_distance"),
    ("start.point_distance", 600.0, "start.point_distance"),
    ("workspace.box_max", lambda hi: [hi[0] * 1e3, hi[1], hi[2]], "workspace.box_max"),
    ("start.point_pixel", lambda uv: [uv[0], -30.0], "start.point_pixel"),          # outside the image
    ("start.point_pixel", lambda uv: [3.0, uv[1]], "start.point_pixel"),            # inside, but within the margin
    ("workspace.box_min", lambda lo: [lo[0] + 5.0, lo[1], lo[2]], "workspace.box_max"),   # min above max
    ("start.base_T_flange.translation", lambda t: [t[0] + 3.0, t[1], t[2]], "cannot hold the start"),
    ("workspace.max_tilt_deg", 270.0, "workspace.max_tilt_deg"),
    ("margin_px", 5000.0, "margin_px"),
    ("margin_px", -1.0, "margin_px"),
    ("pixel_sigma", 0.0, "pixel_sigma"),
    ("stations", 5, "field stations"),
    ("stations", 12.5, "field stations"),
    ("robot_sigma", {"rotation_deg": 0.01}, "robot_sigma.translation_mm"),
    ("camera.distortion", {"model": "fisheye9", "coefficients": [0.1]}, "camera.distortion.model"),
    ("camera.distortion", {"model": "plumb_bob", "coefficients": [0.1, 0.0]}, "camera.distortion.coefficients"),
])
def test_bad_requests_exit_2_naming_the_field(tmp_path, capsys, keys, value, field):
    doc = _valid_doc()
    if keys == "camera.distortion":
        doc["camera"]["distortion"] = value
    else:
        doc = _set(doc, keys, value)
    src = _write_request(tmp_path, doc)
    code, out, err = run(capsys, "plan", src, "-o", tmp_path / "plan.yaml")
    assert code == 2, (code, err)
    assert field in err and str(src) in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "plan.yaml").exists() and not (tmp_path / "plan.prediction.yaml").exists()


def test_camera_info_requests(tmp_path, capsys):
    doc = _valid_doc()
    cam = doc.pop("camera")
    w, h = doc["image_size"]
    info = {"image_width": w, "image_height": h, "camera_name": "cam",
            "camera_matrix": {"rows": 3, "cols": 3, "data": [cam["fx"], cam["skew"], cam["cx"], 0.0, cam["fy"], cam["cy"], 0, 0, 1]},
            "distortion_model": "plumb_bob", "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0, 0, 0, 0, 0]}}
    write_document(info, tmp_path / "ci.yaml")
    doc["camera_info"] = "ci.yaml"
    a = P.plan(P.parse_request(doc, tmp_path / "req.yaml"), seed=0, refine=False)
    doc2 = _valid_doc()
    b = P.plan(P.parse_request(doc2, tmp_path / "r2.yaml"), seed=0, refine=False)
    np.testing.assert_allclose(a.dataset.base_T_flange(), b.dataset.base_T_flange(), atol=1e-12)
    info["image_width"] = w + 2
    write_document(info, tmp_path / "ci.yaml")
    code, _, err = run(capsys, "plan", _write_request(tmp_path, doc), "-o", tmp_path / "plan.yaml")
    assert code == 2 and "field camera_info" in err
    doc["camera"] = cam
    code, _, err = run(capsys, "plan", _write_request(tmp_path, doc), "-o", tmp_path / "plan.yaml")
    assert code == 2 and "not both" in err
    del doc["camera"]
    doc["camera_info"] = "missing.yaml"
    code, _, err = run(capsys, "plan", _write_request(tmp_path, doc), "-o", tmp_path / "plan.yaml")
    assert code == 2 and "missing.yaml" in err


@pytest.mark.parametrize("change,advice", [
    ("box", "enlarge the box"),
    ("tilt", "enlarge max_tilt_deg"),
])
def test_too_small_workspace_exits_3_saying_what_to_enlarge(tmp_path, capsys, change, advice):
    doc = _valid_doc()
    if change == "box":   # 3 mm around the start
        t = np.array(doc["start"]["base_T_flange"]["translation"])
        doc["workspace"]["box_min"] = (t - 0.003).tolist()
        doc["workspace"]["box_max"] = (t + 0.003).tolist()
    else:
        doc["workspace"]["max_tilt_deg"] = 0.6
    code, out, err = run(capsys, "plan", _write_request(tmp_path, doc), "-o", tmp_path / "plan.yaml")
    assert code == 3, err
    assert "too small" in err and advice in err
    assert not (tmp_path / "plan.yaml").exists()


def test_plan_cli_usage_errors(tmp_path, capsys):
    assert run(capsys, "plan", "-o", tmp_path / "p.yaml")[0] == 2
    code, _, err = run(capsys, "plan", "--add", "3", "-o", tmp_path / "p.yaml")
    assert code == 2 and "--from" in err
    code, _, err = run(capsys, "plan", "--add", "0", "--from", "x.yaml", "--result", "r.yaml", "-o", tmp_path / "p.yaml")
    assert code == 2


# --------------------------------------------------------------------------- --add and the path


def test_add_stations_to_a_weak_capture(tmp_path, capsys):
    # a capture whose rotations are small: the hand-eye translation is weak
    ds, truth = simulate(seed=5, n_translations=8, n_rotations=6, sigma_px=0.5, rotation_deg=(4.0, 8.0),
                         distance_m=0.6, image_size=(1280, 720))
    from fg_handeye.io.dataset import save_dataset

    save_dataset(ds, tmp_path / "d.yaml")
    # a pinhole, as the prediction assumes (calibrate's default carries a nuisance lens: issue 20)
    assert run(capsys, "calibrate", tmp_path / "d.yaml", "-o", tmp_path / "r.yaml", "--distortion", "none")[0] == 0
    from fg_handeye.io.result import load_result

    cal = load_result(tmp_path / "r.yaml")
    before = P.predict_capture(ds, P.Guess(m_T_camera=cal.m_T_camera, intrinsics=cal.intrinsics, w_p_point=cal.w_p_point))
    code, out, err = run(capsys, "plan", "--add", "6", "--from", tmp_path / "d.yaml", "--result", tmp_path / "r.yaml",
                         "-o", tmp_path / "add.yaml")
    assert code == 0, err
    assert f"the capture now ({len(ds.stations)} stations)" in out
    add = load_dataset(tmp_path / "add.yaml")
    assert len(add.stations) == 6 and all(s.id.startswith("a") for s in add.stations)
    after = read_document(tmp_path / "add.prediction.yaml")
    assert after["stations"] == len(ds.stations) + 6
    C = np.array(after["hand_eye"]["covariance"])
    L = P.layout()
    crit = lambda c: np.trace(c[L.translation, L.translation]) + 0.6**2 * np.trace(c[L.rotation, L.rotation])  # noqa: E731
    assert crit(C) < 0.1 * crit(before.block("hand_eye"))      # measured 0.05: small rotations made it weak
    # the new stations keep the true point in view, inside the capture's box
    uv, z = project_point(add.base_T_flange(), truth.m_T_camera, truth.intrinsics.vector(), truth.w_p_point)
    assert np.all(z > 0) and np.all((uv >= 10) & (uv <= np.array([1279, 719]) - 10))
    pos, box = add.base_T_flange()[:, :3, 3], ds.base_T_flange()[:, :3, 3]
    assert np.all(pos >= box.min(axis=0) - 1e-9) and np.all(pos <= box.max(axis=0) + 1e-9)
    # the command is the pure function
    p = P.plan_additions(ds, cal, 6)
    assert np.allclose(p.dataset.base_T_flange(), add.base_T_flange())


def test_order_is_a_short_path_from_the_start():
    rng = np.random.default_rng(3)
    req = request(14, "eye_in_hand", stations=30)
    plan = P.plan(req, seed=0, refine=False)
    T = plan.dataset.base_T_flange()
    assert P.path_length(T) < 0.6 * np.median([P.path_length(T[np.r_[0, 1 + rng.permutation(len(T) - 1)]])
                                               for _ in range(20)])
    order = P.order_path(T)
    assert order[0] == 0 and sorted(order) == list(range(len(T)))
    # no 2-opt move shortens it further
    best = P.path_length(T[order])
    for i in range(1, len(T) - 1):
        for j in range(i + 1, len(T)):
            o = order.copy()
            o[i:j + 1] = o[i:j + 1][::-1]
            assert P.path_length(T[o]) >= best - 1e-9


def test_add_counts_only_used_stations_and_takes_the_workspace_from_a_request(tmp_path, capsys):
    from fg_handeye.io.dataset import save_dataset
    from fg_handeye.io.result import load_result

    ds, truth = simulate(seed=6, n_translations=8, n_rotations=8, sigma_px=0.5, distance_m=0.6)
    ds = replace(ds, stations=ds.stations[:-1] + (replace(ds.stations[-1], uv_px=None),))   # one skipped
    save_dataset(ds, tmp_path / "d.yaml")
    assert run(capsys, "calibrate", tmp_path / "d.yaml", "-o", tmp_path / "r.yaml")[0] == 0
    cal = load_result(tmp_path / "r.yaml")
    assert cal.n_used == len(ds.stations) - 1
    # a request whose box is the capture's box shrunk to its upper half in z
    pos = ds.base_T_flange()[:, :3, 3]
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    lo_z = lo.copy()
    lo_z[2] = 0.5 * (lo[2] + hi[2])
    ref = ds.base_T_flange()[0]
    doc = P.request_to_document(replace(request(1, "eye_in_hand"), base_T_flange_start=ref,
                                        workspace=P.Workspace(box_min=lo - 0.05, box_max=hi + 0.05,
                                                              max_tilt_rad=math.radians(30)),
                                        margin_px=30.0))
    doc["workspace"]["box_min"] = lo_z.tolist()
    doc["workspace"]["box_max"] = hi.tolist()
    doc["start"]["base_T_flange"]["translation"] = [float(v) for v in np.clip(ref[:3, 3], lo_z, hi)]
    src = _write_request(tmp_path, doc)
    code, out, err = run(capsys, "plan", src, "--add", "4", "--from", tmp_path / "d.yaml", "--result",
                         tmp_path / "r.yaml", "-o", tmp_path / "add.json")
    assert code == 0, err
    assert read_document(tmp_path / "add.prediction.json")["stations"] == cal.n_used + 4
    z = load_dataset(tmp_path / "add.json").base_T_flange()[:, 2, 3]
    assert np.all(z >= lo_z[2] - 1e-9) and np.all(z <= hi[2] + 1e-9)


@pytest.mark.filterwarnings("error::RuntimeWarning")
@pytest.mark.parametrize("seed", range(6))
def test_mutated_requests_raise_only_the_projects_errors(seed):
    """Hostile variants of a valid request: parse_request gives a request or an InvalidInputError
    (never another exception); a parsed one plans or stops with the project's own error."""
    import random

    from fuzzing import mutate_document

    from fg_handeye.errors import HandEyeError, InvalidInputError

    doc = _valid_doc()
    rng = random.Random(seed)
    planned = 0
    for k in range(60):
        bad = mutate_document(doc, rng, n_mutations=1 + k % 3)
        try:
            req = P.parse_request(bad, "req.yaml")
        except InvalidInputError as e:
            assert str(e).startswith("req.yaml: ") and "\n" not in str(e)
            continue
        if planned < 2:   # planning is slower: a few of the accepted ones
            planned += 1
            try:
                P.plan(replace(req, stations=min(req.stations, 12)), seed=0, refine=False)
            except HandEyeError:
                pass


# --------------------------------------------------------------------------- lenses


#: a strong barrel lens (issue 12's check): with k1 = -0.3 alone the image corners of a wide
#: camera lie beyond the lens' monotonic radius, so the plan must keep the point within it too
STRONG_LENS = make_lens("plumb_bob", [-0.3, 0.0, 0.0, 0.0, 0.0])


def _check_through_lens(req: P.PlanRequest, b_T_f: np.ndarray, truth: P.Guess) -> None:
    """The point in front, inside the image by the margin and within the lens' monotonic radius,
    recomputed with camera.project (OpenCV's model) from the poses alone."""
    w, h = req.image_size
    m = req.margin_px
    w_T_m = b_T_f if req.setup is Setup.EYE_IN_HAND else inv_T(b_T_f)
    c_T_w = inv_T(w_T_m @ truth.m_T_camera)
    c_p = np.einsum("nij,j->ni", c_T_w[:, :3, :3], truth.w_p_point) + c_T_w[:, :3, 3]
    assert np.all(c_p[:, 2] > 0), "point behind a camera"
    r = np.hypot(c_p[:, 0], c_p[:, 1]) / c_p[:, 2]
    assert np.all(r < truth.lens.monotonic_radius()), f"beyond the lens' monotonic radius: {r.max():.3f}"
    uv = project_lens(c_p, truth.intrinsics.vector(), truth.lens)
    inner = np.minimum.reduce([uv[:, 0], uv[:, 1], w - 1 - uv[:, 0], h - 1 - uv[:, 1]])
    assert np.all(inner >= m), f"point outside the image by the margin: worst {inner.min():.1f} px < {m:.1f}"


@pytest.mark.parametrize("seed", range(2))
def test_a_lens_plan_keeps_the_point_in_view_through_the_lens(seed):
    req = request(30 + seed, ["eye_in_hand", "eye_to_hand"][seed], lens=STRONG_LENS)
    plan = P.plan(req, seed=seed)
    _check_static(req, plan)
    b_T_f = plan.dataset.base_T_flange()
    _check_through_lens(req, b_T_f, plan.guess)
    np.testing.assert_allclose(plan.expected_uv_px[0], req.point_pixel, atol=1e-6)  # the start, through the lens
    rng = np.random.default_rng(2000 + seed)
    for _ in range(25):
        _check_through_lens(req, b_T_f, P.perturbed_truth(req, rng))
    # the pinhole's view of the same poses would lose the point: the lens matters here
    w, h = req.image_size
    uv_pin, _ = project_point(moving_frame(req.setup, b_T_f), plan.guess.m_T_camera, plan.guess.intrinsics.vector(),
                              plan.guess.w_p_point)
    assert np.max(np.abs(uv_pin - plan.expected_uv_px)) > 10.0


@pytest.mark.parametrize("case", ["held", "prior"])
def test_a_lens_plan_predicts_what_calibrate_gives(case):
    """Plans for a camera with a strong lens (held fixed, or estimated from a prior), simulated
    through the lens with noise at a truth 2 cm / 10 deg / 10 % off the guess and calibrated: the
    RMS hand-eye error is within 20 % of the predicted 1-sigma (issue 12), over 120 draws."""
    lens = STRONG_LENS if case == "held" else make_lens("plumb_bob", [-0.3, 0.0, 0.0, 0.0, 0.0],
                                                        [0.02, 0.02, 0.0, 0.0, 0.0])
    rng = np.random.default_rng(11)
    sq_rot, sq_tra, nees = [], [], []
    for k, setup in enumerate(["eye_in_hand", "eye_to_hand", "eye_in_hand"]):
        req = request(40 + k, setup, lens=lens, pixel_sigma=0.5)
        plan = P.plan(req, seed=k)
        pred = plan.prediction
        assert plan.dataset.camera is not None and plan.dataset.camera.lens == lens
        assert pred.camera.estimated_lens == (() if case == "held" else ("k1", "k2"))
        truth = P.perturbed_truth(req, rng)
        C = pred.block("hand_eye")
        for _ in range(40):
            ds = P.observe_plan(plan.dataset, truth, rng, pixel_sigma=0.5)
            assert all(s.uv_px is not None for s in ds.stations)
            # every station kept: the prediction is for this capture (the robust default may reject a
            # good station, and a planned station has high leverage)
            cal = calibrate(ds, Options(robust=False))
            assert cal.lens is not None and cal.lens.name == "plumb_bob"
            xi = pose_error(cal.m_T_camera, truth.m_T_camera)
            sq_rot.append(xi[:3] @ xi[:3] / np.trace(C[:3, :3]))
            sq_tra.append(xi[3:] @ xi[3:] / np.trace(C[3:, 3:]))
            nees.append(float(xi @ np.linalg.solve(C, xi)))
    rms = np.sqrt([np.mean(sq_rot), np.mean(sq_tra)])
    assert np.all((rms > 0.8) & (rms < 1.2)), rms       # measured 1.03 / 0.94 (held), 1.01 / 1.04 (prior)
    # and the whitened error: mean NEES of 6 (6 dof; 120 draws: +-0.32 at 1 sigma); measured 5.8, 6.5
    assert 6 * 0.8 < np.mean(nees) < 6 * 1.2, np.mean(nees)


def test_the_plan_carries_the_lens_and_predict_reads_it_back(tmp_path, capsys):
    req = request(15, "eye_in_hand", stations=14, lens=make_lens("plumb_bob", [-0.3, 0.05, 0.0, 0.0, 0.0],
                                                                  [0.02, 0.02, 0.0, 0.0, 0.0]))
    src = _write_request(tmp_path, P.request_to_document(req))
    code, out, err = run(capsys, "plan", src, "-o", tmp_path / "plan.yaml")
    assert code == 0, err
    assert "lens: plumb_bob lens, k1 k2 estimated from the prior" in out
    plan_ds = load_dataset(tmp_path / "plan.yaml")
    cam = plan_ds.camera
    assert cam is not None and cam.lens == req.lens       # the lens and its prior, as requested
    np.testing.assert_array_equal(cam.sigma, np.full(5, P.FREE_SIGMA_PX))   # the intrinsics: no prior
    pred = read_document(tmp_path / "plan.prediction.yaml")
    dist = pred["intrinsics"]["distortion"]
    assert dist["model"] == "plumb_bob" and dist["estimated"] == [True, True, False, False, False]
    assert np.array(dist["covariance"]).shape == (2, 2)
    assert pred["joint_covariance"]["order"][11:15] == ["k1", "k2", "p1", "p2"]
    code, _, err = run(capsys, "predict", tmp_path / "plan.yaml", "-o", tmp_path / "again.yaml")
    assert code == 0, err
    np.testing.assert_allclose(read_document(tmp_path / "again.yaml")["joint_covariance"]["matrix"],
                               pred["joint_covariance"]["matrix"], rtol=1e-9, atol=1e-30)
    # a plan captured and calibrated as planned holds the lens at its prior, as predicted
    truth = P.perturbed_truth(req, np.random.default_rng(0))
    ds = P.observe_plan(plan_ds, truth, np.random.default_rng(1), pixel_sigma=req.pixel_sigma)
    cal = calibrate(ds, Options(robust=False))
    assert "from the dataset (estimated from its prior)" in cal.lens_choice
    ratio = np.sqrt(np.diag(cal.cov_m_T_camera) / np.diag(np.array(pred["hand_eye"]["covariance"])))
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio


def _closed_form_sigma(req: P.PlanRequest, plan: P.Plan) -> tuple[float, float]:
    """The closed form's step 1 from the plan's translations alone (pinhole, at the guess): the
    predicted 1-sigma of the hand-eye rotation [deg] and of fx relative to it."""
    T = plan.dataset.base_T_flange()
    is_t = np.array([s.motion == "translation" for s in plan.dataset.stations])
    A = P.station_information(req.setup, T[is_t], plan.guess, req.pixel_sigma, None)
    keep = np.r_[0:3, 6:14]          # the hand-eye translation only shifts the point here
    C = np.linalg.inv(np.einsum("nji,njk->ik", A[:, :, keep], A[:, :, keep]))
    return float(np.degrees(np.sqrt(np.trace(C[:3, :3])))), float(np.sqrt(C[3, 3]) / req.intrinsics.fx)


def test_the_closed_form_start_works_on_a_lens_plan():
    """A plan's translations determine the closed form's start (a camera resection: spread in 3-D),
    not only the factor graph: on this lens scene (benchmarks/plan.py, N = 40, scene 3) the graph's
    criterion alone chose translations nearly coplanar (the closed form's hand-eye rotation 1-sigma
    180 deg) and every calibration of the noisy capture failed."""
    req = P.random_request(np.random.default_rng([0, 1003]), stations=40, lens=STRONG_LENS)
    plan = P.plan(req, seed=3)
    rot_deg, focal = _closed_form_sigma(req, plan)
    assert rot_deg < 1.0 and focal < 0.02, (rot_deg, focal)      # measured 0.28 deg, 0.6 %
    rng = np.random.default_rng(5)
    for _ in range(3):
        truth = P.perturbed_truth(req, rng)
        ds = P.observe_plan(plan.dataset, truth, rng, pixel_sigma=req.pixel_sigma)
        cal = calibrate(ds, Options(robust=False))
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        assert xi @ np.linalg.solve(plan.prediction.block("hand_eye"), xi) < CHI2_6_3SIGMA


@pytest.mark.parametrize("seed", range(4))
def test_the_plans_translations_determine_the_closed_form(seed):
    req = request(60 + seed, ["eye_in_hand", "eye_to_hand"][seed % 2], lens=STRONG_LENS if seed >= 2 else None)
    rot_deg, focal = _closed_form_sigma(req, P.plan(req, seed=seed, refine=False))
    assert rot_deg < 2.0 and focal < 0.05, (rot_deg, focal)      # measured at most 0.50 deg, 3.1 % here


def _calibrates_camera(ds, calibration=None):
    """calibrate's own camera model and prior for a dataset (its private helpers)."""
    from fg_handeye.solve.lens_choice import requested_model
    from fg_handeye.solve.point_capture import Capture

    if calibration is None:
        model, estimate, _ = requested_model(ds, Options())
    else:   # the lens a calibration chose (auto's k1 k2): as --distortion k1k2 does
        model, estimate, _ = requested_model(ds, Options(distortion="k1k2"))
    used = np.ones(len(ds.stations), dtype=bool)
    return model, Capture(ds, used, {}, model, estimate).camera_prior()


@pytest.mark.parametrize("case", ["none", "fixed", "prior", "lens_fixed", "lens_prior_k3", "zero_lens", "fisheye",
                                  "rational", "chosen"])
def test_camera_setup_is_calibrates_model(case):
    from types import SimpleNamespace

    from fg_handeye.io.dataset import CameraPrior

    ds, truth = make_problem(5, 8, 8, 0.5)
    intr = truth.intrinsics
    sig5 = np.array([5.0, 5.0, 0.1, 3.0, 3.0])
    cams = {"none": None, "fixed": CameraPrior(intrinsics=intr), "prior": CameraPrior(intrinsics=intr, sigma=sig5),
            "lens_fixed": CameraPrior(intrinsics=intr, lens=make_lens("plumb_bob", [-0.2, 0.1, 0.0, 0.0])),
            "lens_prior_k3": CameraPrior(intrinsics=intr, sigma=sig5, lens=make_lens(
                "plumb_bob", [-0.2, 0.1, 0.0, 0.0, 0.0], [0.02, 0.02, 0.0, 0.0, 0.01])),
            "zero_lens": CameraPrior(intrinsics=intr, lens=make_lens("plumb_bob", [0.0] * 5)),
            "fisheye": CameraPrior(intrinsics=intr, sigma=sig5, lens=make_lens("equidistant", [0.01, 0.0, 0.0, 0.0],
                                                                             [0.01, 0.01, 0.0, 0.0])),
            "rational": CameraPrior(intrinsics=intr, lens=make_lens("rational_polynomial", [-0.2, 0.1, 0, 0, 0, 0.1, 0, 0])),
            "chosen": None}
    ds = replace(ds, camera=cams[case])
    cal = None
    if case == "chosen":
        cal = SimpleNamespace(lens=make_lens("plumb_bob", [-0.1, 0.01, 0.0, 0.0, 0.0]),
                              lens_estimated=np.array([True, True, False, False, False]))
    cs = P.camera_setup(ds, cal)
    model, (mean, sig) = _calibrates_camera(ds, cal)
    assert cs.model == model
    if mean is None:
        assert cs.prior_mean is None and cs.prior_sigma is None
    else:
        np.testing.assert_array_equal(cs.prior_mean, mean)
        np.testing.assert_array_equal(cs.prior_sigma, sig)


@pytest.mark.parametrize("case", ["free", "prior", "lens_fixed", "lens_prior",
                                  pytest.param("free_default", marks=pytest.mark.xfail(strict=True, reason=(
                                      "issue 20: without a lens in the dataset the plan predicts a pinhole, "
                                      "calibrate's default carries a nuisance lens")))])
def test_the_prediction_at_the_estimate_is_calibrates_covariance(case):
    """Linearised at calibrate's estimate (exact pixels, stated sigma), the prediction is
    calibrate's covariance: the plan's model is calibrate's, lens and priors included."""
    from fg_handeye.io.dataset import CameraPrior
    from fg_handeye.sim.point import simulate

    lens = make_lens("plumb_bob", [-0.25, 0.08, 0.0, 0.0, 0.0])
    kw = {"free": {}, "prior": {}, "lens_fixed": {"lens": lens, "lens_in_file": "fixed"},
          "lens_prior": {"lens": lens, "lens_in_file": "prior"}, "free_default": {}}[case]
    ds, truth = simulate(seed=8, n_translations=8, n_rotations=10, sigma_px=0.0, **kw)
    ds = replace(ds, pixel_sigma=0.5)
    if case == "prior":
        ds = replace(ds, camera=CameraPrior(intrinsics=truth.intrinsics, sigma=np.array([8.0, 8.0, 0.5, 5.0, 5.0])))
    # the pinhole cases ask for the pinhole the plan predicts; free_default: the default's nuisance lens
    mode = "none" if case in ("free", "prior") else "auto"
    cal = calibrate(ds, Options(robust=False, distortion=mode))
    guess = P.Guess(m_T_camera=cal.m_T_camera, intrinsics=cal.intrinsics, w_p_point=cal.w_p_point, lens=cal.lens)
    pred = P.predict_capture(ds, guess)
    assert (pred.camera.model.lens_model is None) == (case in ("free", "prior", "free_default"))
    np.testing.assert_allclose(cal.cov_m_T_camera, pred.block("hand_eye"), rtol=1e-5, atol=1e-16)
    np.testing.assert_allclose(cal.cov_intrinsics, pred.block("intrinsics"), rtol=1e-5, atol=1e-16)
    if case == "lens_prior":
        names, C = pred._lens_estimated()
        assert names == ["k1", "k2", "p1", "p2", "k3"]      # the simulator's prior holds k3 too (custom factor)
        np.testing.assert_allclose(cal.cov_lens, C, rtol=1e-5, atol=1e-16)
