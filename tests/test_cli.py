"""The command line as a user runs it: exit codes, one-line errors, atomic outputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from fg_handeye import cli
from fg_handeye.io.dataset import load_dataset, save_dataset
from fg_handeye.core.geometry import quat_xyzw_to_matrix
from fg_handeye.io.result import load_result
from fg_handeye.vision.marker import read_image

from conftest import assert_same_document, make_problem

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_ARGS = ["--seed", "1", "--translations", "10", "--rotations", "12", "--sigma", "0.5"]


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _simulate_sample(capsys, out, name):
    setup = name.replace("_images", "")
    extra = ["--sigma", "0", "--images", "--image-size", "640x480", "--image-format", "jpg"] if "images" in name else []
    code, _, err = run(capsys, "simulate", "-o", out, "--setup", setup, *SAMPLE_ARGS, *extra)
    assert code == 0, err
    return sorted(p.relative_to(out) for p in Path(out).rglob("*") if p.is_file())


@pytest.mark.parametrize("name", ["eye_in_hand", "eye_to_hand", "eye_in_hand_images"])
def test_bundled_samples_regenerate(tmp_path, capsys, name):
    """On any processor: the same files, every key, string and integer exactly, every float to
    1e-12 (the last digits depend on the processor's SIMD kernels), the images' pixels to 2 grey
    levels at most with a mean under 1e-3 (one rounding flipped before JPEG moves one 8x8 block)."""
    sample = ROOT / "data" / name
    got = _simulate_sample(capsys, tmp_path, name)
    assert got == sorted(p.relative_to(sample) for p in sample.rglob("*") if p.is_file())
    for f in got:
        if f.suffix == ".yaml":
            assert_same_document(yaml.safe_load((sample / f).read_text()), yaml.safe_load((tmp_path / f).read_text()),
                                 str(f))
        else:
            a = read_image(sample / f).astype(float)
            b = read_image(tmp_path / f).astype(float)
            assert a.shape == b.shape, f
            d = np.abs(a - b)
            assert d.max() <= 2 and d.mean() <= 1e-3, (f, d.max(), d.mean())


def test_the_samples_are_the_same_bytes_twice_on_one_machine(tmp_path, capsys):
    """Determinism: one machine, twice, byte for byte (images and floats included)."""
    for name in ("eye_to_hand", "eye_in_hand_images"):
        a, b = tmp_path / f"{name}_a", tmp_path / f"{name}_b"
        files = _simulate_sample(capsys, a, name)
        assert _simulate_sample(capsys, b, name) == files
        for f in files:
            assert (a / f).read_bytes() == (b / f).read_bytes(), f


def test_calibrate_the_bundled_sample(tmp_path, capsys):
    out_path = tmp_path / "r.yaml"
    code, out, err = run(capsys, "calibrate", "-o", out_path)
    assert code == 0, err
    for text in ("flange_T_camera", "translation", "quaternion_xyzw", "axis-angle", "rotation 1 sigma",
                 "fx", "residual RMS", "23 used, 0 skipped"):
        assert text in out
    cal = load_result(out_path)
    truth = yaml.safe_load((ROOT / "data/eye_in_hand_images/truth.yaml").read_text())
    # within 4 sigma of the truth, per translation axis (parent frame, as printed)
    d = cal.m_T_camera[:3, 3] - np.array(truth["hand_eye"]["translation"])
    assert np.all(np.abs(d) < 4e-3 * cal.std_translation_mm())


@pytest.mark.parametrize("ext", [".yaml", ".json"])
def test_result_has_every_field_of_the_spec(tmp_path, capsys, ext):
    out_path = tmp_path / f"r{ext}"
    code, _, err = run(capsys, "calibrate", ROOT / "data/eye_to_hand/dataset.yaml", "-o", out_path)
    assert code == 0, err
    text = out_path.read_text()
    doc = json.loads(text) if ext == ".json" else yaml.safe_load(text)
    assert doc["fg_handeye_result"] == 1 and doc["setup"] == "eye_to_hand"
    he = doc["hand_eye"]
    assert he["frame"] == "base_T_camera" and len(he["translation"]) == 3 and len(he["quaternion_xyzw"]) == 4
    assert np.array(he["covariance"]).shape == (6, 6)
    assert len(he["std"]["rotation_deg"]) == 3 and len(he["std"]["translation_mm"]) == 3
    assert all(k in doc["intrinsics"] for k in ("fx", "fy", "skew", "cx", "cy"))
    assert np.array(doc["intrinsics"]["covariance"]).shape == (5, 5)
    assert doc["point"]["frame"] == "flange" and np.array(doc["point"]["covariance"]).shape == (3, 3)
    assert set(doc["initial"]) == {"hand_eye", "intrinsics", "point"}
    assert doc["residuals"]["rms_px"] > 0 and len(doc["residuals"]["stations"]) == 23
    st = doc["residuals"]["stations"][0]
    assert set(st) >= {"id", "used", "residual_px", "outlier"}
    # the std agrees with the covariance
    np.testing.assert_allclose(he["std"]["rotation_deg"], np.degrees(np.sqrt(np.diag(he["covariance"])[:3])))
    R = quat_xyzw_to_matrix(he["quaternion_xyzw"])
    C = np.array(he["covariance"])[3:, 3:]
    np.testing.assert_allclose(he["std"]["translation_mm"], 1e3 * np.sqrt(np.diag(R @ C @ R.T)))
    # save -> load -> save is the identity (to the last digits of the quaternion round trip)
    again = tmp_path / f"again{ext}"
    load_result(out_path).save(again)
    doc2 = json.loads(again.read_text()) if ext == ".json" else yaml.safe_load(again.read_text())
    a, b = _flat(doc), _flat(doc2)
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], str):
            assert a[k] == b[k], k
        else:
            assert b[k] == pytest.approx(a[k], rel=1e-9, abs=1e-15), k


def _flat(obj, prefix=""):
    """A document as {path: value}, numbers only compared approximately."""
    if isinstance(obj, dict):
        return {k2: v2 for k, v in obj.items() for k2, v2 in _flat(v, f"{prefix}/{k}").items()}
    if isinstance(obj, list):
        return {k2: v2 for i, v in enumerate(obj) for k2, v2 in _flat(v, f"{prefix}/{i}").items()}
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return {prefix: str(obj)}
    return {prefix: obj}


def _bad(tmp_path, ds, name="bad.yaml"):
    p = tmp_path / name
    save_dataset(ds, p)
    return p


def _edit(tmp_path, mutate, name="bad.yaml"):
    ds, _ = make_problem(1, sigma_px=0.5)
    p = tmp_path / name
    save_dataset(ds, p)
    doc = yaml.safe_load(p.read_text())
    mutate(doc)
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def _set_station(k, key, value):
    def f(doc):
        doc["stations"][k][key] = value
    return f


def _make_planar(doc):
    ref = doc["stations"][0]["base_T_flange"]["translation"]
    for st in doc["stations"][1:9]:
        st["base_T_flange"]["translation"][2] = ref[2]


def _one_axis(doc):
    # every rotation station turned into a rotation about the reference's z axis
    from fg_handeye.core.geometry import exp_so3, matrix_to_quat_xyzw, quat_xyzw_to_matrix
    R0 = quat_xyzw_to_matrix(doc["stations"][0]["base_T_flange"]["quaternion_xyzw"])
    for k, st in enumerate(doc["stations"][9:]):
        R = R0 @ exp_so3([0, 0, np.radians(10 + 3 * k)])
        st["base_T_flange"]["quaternion_xyzw"] = matrix_to_quat_xyzw(R).tolist()


CASES = {
    "wrong format version": (lambda d: d.update(fg_handeye=3), 2, "fg_handeye: unsupported format version 3"),
    "unknown setup": (lambda d: d.update(setup="hand_in_eye"), 2, "field setup"),
    "missing base_T_flange": (lambda d: d["stations"][2].pop("base_T_flange"), 2,
                              "station s002: field base_T_flange: missing"),
    "quaternion norm 0.5": (lambda d: d["stations"][1]["base_T_flange"].update(quaternion_xyzw=[0.5, 0, 0, 0]), 2,
                            "station s001: field base_T_flange.quaternion_xyzw: norm 0.5"),
    "NaN": (lambda d: d["stations"][3]["pixel"].__setitem__(0, float("nan")), 2,
            "station s003: field pixel[0]: nan is not a finite number"),
    "infinite": (lambda d: d["stations"][3]["base_T_flange"]["translation"].__setitem__(1, float("inf")), 2,
                 "station s003: field base_T_flange.translation[1]: inf is not a finite number"),
    "pixel outside the image": (_set_station(5, "pixel", [2000.0, 10.0]), 2,
                                "station s005: field pixel: [2000, 10] lies outside the 1280x720 image"),
    "duplicate ids": (_set_station(6, "id", "s001"), 2, "station s001 (#6): field id: duplicate"),
    "fewer than 5 translations": (lambda d: d.update(stations=d["stations"][:5] + d["stations"][9:]), 3,
                                  "only 4 translation stations"),
    "translations in one plane": (_make_planar, 3, "lie in one plane"),
    "rotations about one axis": (_one_axis, 3, "all about one axis"),
    "fewer than 2 rotations": (lambda d: d.update(stations=d["stations"][:10]), 3, "only 1 rotation station"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_exit_codes(tmp_path, capsys, name):
    mutate, code_expected, message = CASES[name]
    p = _edit(tmp_path, mutate)
    out_path = tmp_path / "result.yaml"
    out_path.write_text("previous result\n")
    code, out, err = run(capsys, "calibrate", p, "-o", out_path)
    assert code == code_expected, err
    assert message in err, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert out_path.read_text() == "previous result\n"      # untouched
    assert sorted(f.name for f in tmp_path.iterdir()) == ["bad.yaml", "result.yaml"]  # no temp file left


def test_missing_file(tmp_path, capsys):
    code, _, err = run(capsys, "calibrate", tmp_path / "none.yaml", "-o", tmp_path / "r.yaml")
    assert code == 2 and "none.yaml: no such dataset file" in err
    assert not (tmp_path / "r.yaml").exists()


def test_invalid_yaml(tmp_path, capsys):
    p = tmp_path / "d.yaml"
    p.write_text("fg_handeye: 1\nstations: {a: [1, 2\n")
    code, _, err = run(capsys, "calibrate", p)
    assert code == 2 and "invalid YAML: line" in err and err.count("\n") == 1


def test_output_folder_missing(tmp_path, capsys):
    code, _, err = run(capsys, "calibrate", "-o", tmp_path / "no" / "r.yaml")
    assert code == 2 and "does not exist" in err


def test_usage_error_is_exit_2(capsys):
    code, _, _ = run(capsys, "calibrate", "--no-such-flag")
    assert code == 2


def test_skipped_station_is_named(tmp_path, capsys):
    p = _edit(tmp_path, _set_station(12, "pixel", None))
    code, out, err = run(capsys, "calibrate", p, "-o", tmp_path / "r.json")
    assert code == 0
    assert "skipped s012: no pixel" in out and "s012" in err
    doc = json.loads((tmp_path / "r.json").read_text())
    st = doc["residuals"]["stations"][12]
    assert st["id"] == "s012" and st["used"] is False and st["residual_px"] is None


def test_wrong_hint_is_reported(tmp_path, capsys):
    p = _edit(tmp_path, _set_station(15, "motion", "translation"))
    code, out, err = run(capsys, "calibrate", p)
    assert code == 0 and "motion hint 'translation' disagrees" in err and "s015" in err


def test_simulate_options(tmp_path, capsys):
    code, out, _ = run(capsys, "simulate", "-o", tmp_path, "--setup", "eye_to_hand", "--unit", "mm",
                       "--shuffle", "--no-hints", "--no-pixel-sigma", "--json", "--translations", "7",
                       "--rotations", "6", "--image-size", "640x480")
    assert code == 0
    ds = load_dataset(tmp_path / "dataset.json")
    assert ds.length_unit == "mm" and ds.pixel_sigma is None and ds.image_size == (640, 480)
    assert len(ds.stations) == 14 and all(s.motion is None for s in ds.stations)
    code, out, err = run(capsys, "calibrate", tmp_path / "dataset.json")
    assert code == 0, err
    assert "estimated from the residuals" in out


def test_simulate_bad_arguments(tmp_path, capsys):
    code, _, err = run(capsys, "simulate", "-o", tmp_path, "--image-size", "big")
    assert code == 2 and "--image-size" in err


def test_rerun_and_report_from_the_cli(tmp_path, capsys):
    rrd, rep, res = tmp_path / "cal.rrd", tmp_path / "report", tmp_path / "r.yaml"
    code, out, err = run(capsys, "calibrate", ROOT / "data/eye_to_hand/dataset.yaml", "-o", res,
                         "--rerun", rrd, "--report", rep)
    assert code == 0, err
    assert f"recording written to {rrd}" in out and "report written to" in out
    import rerun as rr  # noqa: F401
    from rerun.chunk import RrdReader
    paths = {str(p) for p in RrdReader(str(rrd)).store().schema().entity_paths()}
    assert "/world/base/camera" in paths and "/world/base/flange/point" in paths
    assert (rep / "index.html").is_file()
    code, out, err = run(capsys, "report", res, "--dataset", ROOT / "data/eye_to_hand/dataset.yaml",
                         "-o", tmp_path / "report2")
    assert code == 0, err
    html = (tmp_path / "report2" / "index.html").read_text()
    assert "fx" in html and ".png" in html


def test_report_of_a_missing_result(tmp_path, capsys):
    code, _, err = run(capsys, "report", tmp_path / "none.yaml", "-o", tmp_path / "rep")
    assert code == 2 and "no such result file" in err


def test_rerun_into_a_missing_folder_fails_before_calibrating(tmp_path, capsys):
    code, _, err = run(capsys, "calibrate", ROOT / "data/eye_in_hand/dataset.yaml", "--rerun",
                       tmp_path / "nope" / "x.rrd")
    assert code == 2 and "does not exist" in err


def test_corners_only_stations_are_named(tmp_path, capsys):
    def corners(doc):
        doc["target"] = {"type": "checkerboard", "cols": 3, "rows": 2, "square": 0.02}
        for st in doc["stations"][:2]:
            st["pixel"] = None
            st["corners"] = [[0, 100.0, 100.0], [1, 120.0, 100.0]]
    p = _edit(tmp_path, corners)
    code, out, err = run(capsys, "calibrate", p)
    assert code == 0, err
    assert "skipped s000: board corners only, in a capture of the fixed point: a calibration uses the point" in out
    assert "s001" in err
