import json
import math
from dataclasses import replace

import numpy as np
import pytest
import yaml

from fg_handeye.io.dataset import Setup, load_dataset, save_dataset
from fg_handeye.errors import InvalidInputError

from conftest import make_problem


def _doc(**over):
    doc = {"fg_handeye": 1, "setup": "eye_in_hand", "image_size": [640, 480],
           "stations": [{"id": "s000", "motion": "translation",
                         "base_T_flange": {"translation": [0.5, 0.0, 0.7], "quaternion_xyzw": [1.0, 0, 0, 0]},
                         "pixel": [321.4, 242.9]}]}
    doc.update(over)
    return doc


def _write(tmp_path, doc, name="d.yaml"):
    p = tmp_path / name
    p.write_text(json.dumps(doc) if name.endswith(".json") else yaml.safe_dump(doc))
    return p


@pytest.mark.parametrize("ext", [".yaml", ".json"])
@pytest.mark.parametrize("unit", ["m", "mm"])
def test_save_load_is_the_identity(tmp_path, ext, unit, setup):
    ds, _ = make_problem(3, setup=setup, length_unit=unit, sigma_px=0.3)
    p = tmp_path / f"d{ext}"
    save_dataset(ds, p)
    back = load_dataset(p)
    assert back.setup is setup and back.length_unit == unit and back.pixel_sigma == ds.pixel_sigma
    np.testing.assert_allclose(back.base_T_flange(), ds.base_T_flange(), atol=1e-12)
    np.testing.assert_allclose(back.uv_px(), ds.uv_px(), atol=0)
    assert [s.id for s in back.stations] == [s.id for s in ds.stations]
    assert [s.motion for s in back.stations] == [s.motion for s in ds.stations]


def test_millimetres_are_converted(tmp_path):
    doc = _doc(length_unit="mm")
    doc["stations"][0]["base_T_flange"]["translation"] = [500.0, 0.0, 700.0]
    ds = load_dataset(_write(tmp_path, doc))
    np.testing.assert_allclose(ds.stations[0].base_T_flange[:3, 3], [0.5, 0, 0.7])


def test_the_spec_example_parses(tmp_path):
    doc = _doc(pixel_sigma=0.5, robot_sigma={"rotation_deg": 0.01, "translation_mm": 0.05},
               camera={"fx": 800.0, "fy": 780.0, "skew": 0.0, "cx": 320.0, "cy": 240.0,
                       "sigma": [5.0, 5.0, 0.1, 3.0, 3.0]},
               marker={"type": "aruco", "dictionary": "DICT_4X4_50", "id": 0})
    doc["stations"][0]["image"] = "images/s000.png"
    ds = load_dataset(_write(tmp_path, doc))
    assert math.isclose(ds.robot_sigma.rotation_rad, math.radians(0.01))
    assert math.isclose(ds.robot_sigma.translation_m, 5e-5)
    assert ds.camera.intrinsics.fy == 780.0 and ds.camera.sigma[2] == 0.1
    assert ds.marker.dictionary == "DICT_4X4_50" and ds.stations[0].image == "images/s000.png"
    np.testing.assert_allclose(ds.stations[0].base_T_flange[:3, :3], np.diag([1.0, -1, -1]), atol=1e-12)


def _station(**over):
    st = {"id": "s000", "base_T_flange": {"translation": [0.5, 0.0, 0.7], "quaternion_xyzw": [1.0, 0, 0, 0]},
          "pixel": [321.4, 242.9]}
    st.update(over)
    return st


BAD = {
    "wrong format version": (_doc(fg_handeye=2), "fg_handeye: unsupported format version 2"),
    "missing version": ({k: v for k, v in _doc().items() if k != "fg_handeye"}, "fg_handeye: missing"),
    "unknown setup": (_doc(setup="eye_on_hand"), "setup: expected one of eye_in_hand, eye_to_hand"),
    "unknown unit": (_doc(length_unit="cm"), "length_unit"),
    "bad image size": (_doc(image_size=[640]), "image_size"),
    "negative pixel_sigma": (_doc(pixel_sigma=-1), "pixel_sigma: expected a positive number"),
    "missing base_T_flange": (_doc(stations=[{"id": "s000", "pixel": [1, 2]}]),
                              "station s000: field base_T_flange: missing"),
    "quaternion norm 0.5": (_doc(stations=[_station(base_T_flange={"translation": [0, 0, 0],
                                                                   "quaternion_xyzw": [0.5, 0, 0, 0]})]),
                            "station s000: field base_T_flange.quaternion_xyzw: norm 0.5"),
    "quaternion of 3": (_doc(stations=[_station(base_T_flange={"translation": [0, 0, 0],
                                                               "quaternion_xyzw": [0, 0, 1]})]),
                        "quaternion_xyzw: expected a list of 4 numbers"),
    "NaN translation": (_doc(stations=[_station(base_T_flange={"translation": [float("nan"), 0, 0],
                                                               "quaternion_xyzw": [0, 0, 0, 1]})]),
                        "station s000: field base_T_flange.translation[0]: nan is not a finite number"),
    "infinite pixel": (_doc(stations=[_station(pixel=[float("inf"), 2.0])]),
                       "station s000: field pixel[0]: inf is not a finite number"),
    "string pixel": (_doc(stations=[_station(pixel=["a", 2.0])]), "field pixel[0]: expected a number"),
    "pixel outside the image": (_doc(stations=[_station(pixel=[700.0, 20.0])]),
                                "station s000: field pixel: [700, 20] lies outside the 640x480 image"),
    "duplicate ids": (_doc(stations=[_station(), _station()]), "station s000 (#1): field id: duplicate"),
    "no stations": (_doc(stations=[]), "stations: expected a non-empty list"),
    "unknown motion": (_doc(stations=[_station(motion="spin")]), "station s000: field motion"),
    "image without marker": (_doc(stations=[_station(pixel=None, image="a.png")]), "no marker section"),
    "camera without fx": (_doc(camera={"fy": 1, "cx": 1, "cy": 1}), "camera.fx: missing"),
    "not a mapping": ([1, 2, 3], "expected a mapping"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_fields_are_named(tmp_path, name):
    doc, message = BAD[name]
    p = _write(tmp_path, doc, "d.json")
    with pytest.raises(InvalidInputError) as e:
        load_dataset(p)
    assert message in str(e.value) and str(p) in str(e.value)
    assert "\n" not in str(e.value)


def test_missing_file(tmp_path):
    with pytest.raises(InvalidInputError, match="no such dataset file"):
        load_dataset(tmp_path / "nope.yaml")


def test_invalid_yaml(tmp_path):
    p = tmp_path / "d.yaml"
    p.write_text("fg_handeye: 1\nsetup: [eye_in_hand\n")
    with pytest.raises(InvalidInputError, match=r"invalid YAML: line \d+"):
        load_dataset(p)


def test_invalid_json(tmp_path):
    p = tmp_path / "d.json"
    p.write_text('{"fg_handeye": 1,')
    with pytest.raises(InvalidInputError, match="invalid JSON: line 1"):
        load_dataset(p)


def test_yaml_nan_is_rejected(tmp_path):
    p = tmp_path / "d.yaml"
    p.write_text(yaml.safe_dump(_doc()).replace("321.4", ".nan"))
    with pytest.raises(InvalidInputError, match="pixel.0.: nan is not a finite number"):
        load_dataset(p)


def test_null_pixel_is_kept_as_missing(tmp_path):
    ds = load_dataset(_write(tmp_path, _doc(stations=[_station(pixel=None)])))
    assert ds.stations[0].uv_px is None and np.isnan(ds.uv_px()).all()


def _alias_bomb(levels: int = 9) -> str:
    """Nine anchors, each a list of nine aliases of the previous one, as ``stations`` (9^10 items)."""
    lines = ["fg_handeye: 1", "setup: eye_in_hand", "image_size: [640, 480]",
             "l0: &l0 [" + ", ".join(['"lol"'] * 9) + "]"]
    for k in range(1, levels):
        lines.append(f"l{k}: &l{k} [" + ", ".join([f"*l{k - 1}"] * 9) + "]")
    lines.append("stations: [" + ", ".join([f"*l{levels - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


def test_an_alias_bomb_is_refused_in_bounded_time_and_memory(tmp_path):
    import resource
    import subprocess
    import sys

    p = tmp_path / "bomb.yaml"
    p.write_text(_alias_bomb())
    # in a child process under a 1 GB address-space limit: the 14-line file must not expand
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30)); "
            "from fg_handeye.cli import main; sys.exit(main(['calibrate', sys.argv[1]]))")
    run = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "anchors and aliases" in lines[0] and str(p) in lines[0], run.stderr
    assert "Traceback" not in run.stderr
    del resource


def test_a_single_anchor_is_refused_with_its_line(tmp_path):
    ds, _ = make_problem(3)
    p = tmp_path / "d.yaml"
    save_dataset(ds, p)
    text = p.read_text().replace("setup: eye_in_hand", "setup: &s eye_in_hand", 1)
    p.write_text(text)
    with pytest.raises(InvalidInputError, match=r"line 2 column 8: anchors and aliases"):
        load_dataset(p)
    # and what the project writes never holds one
    save_dataset(ds, p)
    assert "&" not in p.read_text() and "*id" not in p.read_text()
