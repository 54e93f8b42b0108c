"""Issue 22: the request's ``guess_sigma`` (parsing and every error path), the robust view it
gives (a station keeps the point in view at the stated probability under sampled true cameras),
and the two-phase capture through the CLI (the smallest plan, its calibration, ``plan --add``)."""

from __future__ import annotations

import copy
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binom, norm

from fg_handeye import cli
from fg_handeye import plan as P
from fg_handeye.io.dataset import load_dataset, moving_frame, save_dataset
from fg_handeye.errors import InvalidInputError
from fg_handeye.io.files import write_document


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def hidden(seed: int, stations: int = 12, **kw) -> P.PlanRequest:
    return P.hidden_like_request(np.random.default_rng([seed, 22]), stations, **kw)


def write_request(tmp_path: Path, doc: dict, name: str = "req.yaml") -> Path:
    path = tmp_path / name
    write_document(doc, path)
    return path


# --------------------------------------------------------------------------- guess_sigma, parsed


def test_guess_sigma_is_read_in_si_and_written_back():
    doc = P.request_to_document(hidden(0))
    doc["length_unit"] = "m"
    doc["guess_sigma"] = {"rotation_deg": 4.0, "translation_mm": 15.0, "focal_percent": 3.0}
    r = P.parse_request(doc, "a.yaml")
    assert r.guess_sigma == P.GuessSigma(rotation_rad=math.radians(4.0), translation_m=0.015, focal=0.03)
    # translation_mm is millimetres whatever length_unit says
    mm = copy.deepcopy(doc)
    mm["length_unit"] = "mm"
    for key in ("translation",):
        mm["hand_eye_guess"][key] = [v * 1e3 for v in mm["hand_eye_guess"][key]]
        mm["start"]["base_T_flange"][key] = [v * 1e3 for v in mm["start"]["base_T_flange"][key]]
    mm["start"]["point_distance"] *= 1e3
    mm["workspace"]["box_min"] = [v * 1e3 for v in mm["workspace"]["box_min"]]
    mm["workspace"]["box_max"] = [v * 1e3 for v in mm["workspace"]["box_max"]]
    assert P.parse_request(mm, "b.yaml").guess_sigma == r.guess_sigma
    again = P.parse_request(P.request_to_document(r), "c.yaml")
    assert again.guess_sigma.rotation_rad == pytest.approx(r.guess_sigma.rotation_rad)
    assert again.guess_sigma.translation_m == pytest.approx(0.015)
    assert again.guess_sigma.focal == pytest.approx(0.03)


def test_guess_sigma_defaults_and_absence():
    doc = P.request_to_document(hidden(1))
    doc.pop("guess_sigma", None)
    r = P.parse_request(doc, "a.yaml")
    assert r.guess_sigma is None                                  # as before: the worst case
    assert not P.request_roughness(r).ellipsoid
    doc["guess_sigma"] = None
    assert P.parse_request(doc, "a.yaml").guess_sigma is None
    doc["guess_sigma"] = {"rotation_deg": 2.0}
    g = P.parse_request(doc, "a.yaml").guess_sigma
    assert g.rotation_rad == pytest.approx(math.radians(2.0))
    assert g.translation_m == pytest.approx(P.DEFAULT_GUESS_SIGMA_TRANSLATION_MM * 1e-3)
    assert g.focal == pytest.approx(P.DEFAULT_GUESS_SIGMA_FOCAL_PERCENT * 1e-2)
    rough = P.request_roughness(replace(r, guess_sigma=g))
    assert rough.ellipsoid and rough.z == P.VIEW_Z
    assert np.allclose(np.diag(rough.covariance)[:3], math.radians(2.0) ** 2)


@pytest.mark.parametrize("value,field", [
    ([5.0, 10.0], "field guess_sigma: expected a mapping"),
    ("5 deg", "field guess_sigma: expected a mapping"),
    ({"rotation": 5.0}, "field guess_sigma.rotation: unknown key"),
    ({"rotation_deg": "five"}, "field guess_sigma.rotation_deg: expected a number"),
    ({"rotation_deg": True}, "field guess_sigma.rotation_deg: expected a number"),
    ({"rotation_deg": 0.0}, "field guess_sigma.rotation_deg: expected a positive number"),
    ({"translation_mm": -3.0}, "field guess_sigma.translation_mm: expected a positive number"),
    ({"focal_percent": float("inf")}, "field guess_sigma.focal_percent: inf is not a finite number"),
    ({"focal_percent": float("nan")}, "field guess_sigma.focal_percent: nan is not a finite number"),
    ({"rotation_deg": 45.0}, "field guess_sigma.rotation_deg: 45 is beyond"),
    ({"translation_mm": 500.0}, "field guess_sigma.translation_mm: 500 is beyond"),
    ({"focal_percent": 80.0}, "field guess_sigma.focal_percent: 80 is beyond"),
])
def test_bad_guess_sigma_exits_2_with_one_line_naming_file_and_field(tmp_path, capsys, value, field):
    doc = P.request_to_document(hidden(2))
    doc["guess_sigma"] = value
    src = write_request(tmp_path, doc)
    code, out, err = run(capsys, "plan", src, "-o", tmp_path / "plan.yaml")
    assert code == 2, (code, err)
    assert err.strip().startswith(f"error: {src}: {field}") or f"{src}: {field}" in err, err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "plan.yaml").exists()


# --------------------------------------------------------------------------- the robust view


def test_the_ellipsoid_first_order_is_z_standard_deviations():
    rng = np.random.default_rng(3)
    L = rng.normal(size=(8, 8))
    C = L @ L.T
    rough = P.Roughness.gaussian(C, 2.0)
    J = rng.normal(size=(5, 4, 8))
    expect = 2.0 * np.sqrt(np.einsum("nck,kl,ncl->nc", J, C, J))
    assert np.allclose(P.first_order(J, rough), expect)
    # the single extreme perturbations lie on the ellipsoid
    s = rough.sizes()
    Ci = np.linalg.inv(C)
    for j in range(8):
        e = np.zeros(8)
        e[j] = s[j]
        assert e @ Ci @ e == pytest.approx(4.0)
    with pytest.raises(ValueError):
        P.Roughness.gaussian(-C, 2.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_plan_under_guess_sigma_keeps_the_point_in_view_at_the_stated_probability(seed):
    """Each station keeps the point inside the margin with probability >= 1 - 2 Q(z) (first
    order: at most two sides of the image bind at once), over true cameras drawn as guess_sigma
    states (a one-sided binomial test at 1e-3); the same plan made for a view of z = 0.5 must
    lose more than that (the test can fail)."""
    req = hidden(seed, stations=12)
    z = P.VIEW_Z
    stated = 2 * norm.sf(z)
    plans = {zz: P.plan(req, seed=seed, view_z=zz, refine=False) for zz in (z, 0.5)}
    rng = np.random.default_rng([seed, 5])
    truths = [P.drawn_truth(req, rng) for _ in range(400)]
    w, h = req.image_size
    lost = {}
    for zz, pl in plans.items():
        w_T_m = moving_frame(req.setup, pl.dataset.base_T_flange())
        k = 0
        for t in truths:
            uv, depth, _ = P.pixels(w_T_m, t.m_T_camera, t.intrinsics.vector(), t.w_p_point, None)
            inside = ((depth > 0) & (uv[:, 0] >= req.margin_px) & (uv[:, 0] <= w - 1 - req.margin_px)
                      & (uv[:, 1] >= req.margin_px) & (uv[:, 1] <= h - 1 - req.margin_px))
            k += int((~inside[1:]).sum())            # the start is the observation itself
        lost[zz] = k
    pairs = len(truths) * (len(plans[z].dataset.stations) - 1)
    assert binom.sf(lost[z] - 1, pairs, stated) > 1e-3, (lost, pairs, stated)
    assert lost[0.5] > pairs * stated * 3, (lost, pairs, stated)
    # the plan's own first-order estimate of the stations out of the margin (Plan.risk) is the rate
    expected = plans[0.5].risk[0] * len(truths)
    assert 0.5 * expected < lost[0.5] < 2.0 * expected, (lost[0.5], expected)


def test_the_view_after_a_calibration_is_its_error_bars():
    """plan --add's view: the ellipsoid of the calibration's own covariance (correlations kept)."""
    from fg_handeye.solve.pipeline import calibrate

    req = hidden(4, stations=10)
    truth = P.drawn_truth(req, np.random.default_rng(4))
    first = P.plan(req, seed=0, refine=False)
    ds = P.observe_plan(first.dataset, truth, np.random.default_rng(5), pixel_sigma=req.pixel_sigma)
    cal = calibrate(ds)
    ray = np.array([0.0, 0.0, 1.0])
    rough = P.result_roughness(cal, 0.5, ray)
    assert np.allclose(rough.covariance[:6, :6], 0.5 * (cal.cov_m_T_camera + cal.cov_m_T_camera.T))
    assert rough.covariance[7, 7] == pytest.approx(cal.cov_w_p_point[2, 2] / 0.25)
    # far smaller than the rough guess': the margin shrinks
    assert np.sqrt(rough.covariance[0, 0]) < 0.2 * P.HIDDEN_GUESS_SIGMA.rotation_rad


# --------------------------------------------------------------------------- two phases, through the CLI


def test_the_two_phase_capture_through_the_cli(tmp_path, capsys):
    req = hidden(6, stations=P.MIN_PLAN_STATIONS)
    truth = P.drawn_truth(req, np.random.default_rng(6))
    src = write_request(tmp_path, P.request_to_document(req))
    # phase 1: the smallest plan
    code, out, err = run(capsys, "plan", src, "-o", tmp_path / "p1.yaml")
    assert code == 0, err
    first = load_dataset(tmp_path / "p1.yaml")
    assert len(first.stations) == P.MIN_PLAN_STATIONS
    cap = P.observe_plan(first, truth, np.random.default_rng(7), pixel_sigma=req.pixel_sigma)
    assert all(s.uv_px is not None for s in cap.stations)      # no station lost under the truth
    save_dataset(cap, tmp_path / "c1.yaml")
    assert run(capsys, "calibrate", tmp_path / "c1.yaml", "-o", tmp_path / "r1.yaml")[0] == 0
    # phase 2: plan --add from the result, in the request's workspace
    code, out, err = run(capsys, "plan", "--add", "8", "--from", tmp_path / "c1.yaml", "--result",
                         tmp_path / "r1.yaml", src, "-o", tmp_path / "p2.yaml")
    assert code == 0, err
    assert "phase gain" in out
    pred1 = P.predict_capture(cap, truth)
    add = load_dataset(tmp_path / "p2.yaml")
    assert len(add.stations) == 8 and {s.id for s in add.stations}.isdisjoint({s.id for s in cap.stations})
    cap2 = P.observe_plan(add, truth, np.random.default_rng(8), pixel_sigma=req.pixel_sigma)
    assert all(s.uv_px is not None for s in cap2.stations)
    both = replace(cap, stations=cap.stations + cap2.stations)
    pred2 = P.predict_capture(both, truth)
    # the second phase at least halves both 1-sigma (at the truth; measured 0.2-0.3)
    assert pred2.sigma_rotation_deg() < 0.5 * pred1.sigma_rotation_deg()
    assert pred2.sigma_translation_mm() < 0.5 * pred1.sigma_translation_mm()
    # phase 3: plan --add again, after the second calibration: fresh ids again
    save_dataset(both, tmp_path / "c2.yaml")
    assert run(capsys, "calibrate", tmp_path / "c2.yaml", "-o", tmp_path / "r2.yaml")[0] == 0
    code, out, err = run(capsys, "plan", "--add", "4", "--from", tmp_path / "c2.yaml", "--result",
                         tmp_path / "r2.yaml", src, "-o", tmp_path / "p3.yaml")
    assert code == 0, err
    third = load_dataset(tmp_path / "p3.yaml")
    assert {s.id for s in third.stations}.isdisjoint({s.id for s in both.stations})
    assert "phase gain" in out and len(third.stations) == 4


def test_plan_cli_with_guess_sigma_prints_the_expected_losses(tmp_path, capsys):
    req = hidden(7, stations=P.MIN_PLAN_STATIONS)
    src = write_request(tmp_path, P.request_to_document(req))
    code, out, err = run(capsys, "plan", src, "-o", tmp_path / "p.yaml")
    assert code == 0, err
    line = next(ln for ln in out.splitlines() if "expected stations out of the margin" in ln)
    got = [float(w) for w in line.replace(",", " ").split() if w.replace(".", "", 1).isdigit()]
    p = P.plan(req, seed=0)
    assert got == pytest.approx([round(p.risk[0], 3), round(p.risk[1], 4)], abs=1e-9)
    # without guess_sigma: the worst case, nothing to expect
    doc = P.request_to_document(replace(req, guess_sigma=None))
    code, out, err = run(capsys, "plan", write_request(tmp_path, doc, "r2.yaml"), "-o", tmp_path / "p2.yaml")
    assert code == 0 and "expected stations" not in out


def test_typical_and_view_z_errors():
    req = hidden(8, stations=P.MIN_PLAN_STATIONS)
    with pytest.raises(InvalidInputError, match="typical: expected one of pool, scattered"):
        P.plan(req, typical="operator")
    with pytest.raises(ValueError, match="positive z"):
        P.plan(req, view_z=-1.0)
