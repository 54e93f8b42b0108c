"""The lens in datasets: camera.distortion, camera_info files (ROS 1 / ROS 2 layout), errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from fg_handeye import cli
from fg_handeye.core.camera import Intrinsics, make_lens
from fg_handeye.io.camera_info import read_camera_info, write_camera_info
from fg_handeye.io.dataset import CameraPrior, load_dataset, save_dataset
from fg_handeye.errors import InvalidInputError

from conftest import make_problem

# what ROS 1 camera_calibration writes (ost.yaml); the numbers are a made-up 640x480 camera
OST_ROS1 = """\
image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [ 430.15,    0.  ,  306.09,
           0.  ,  430.62,  231.52,
           0.  ,    0.  ,    1.  ]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.337, 0.092, 0.0011, -0.0006, 0.]
rectification_matrix:
  rows: 3
  cols: 3
  data: [ 1.,  0.,  0.,
          0.,  1.,  0.,
          0.,  0.,  1.]
projection_matrix:
  rows: 3
  cols: 4
  data: [ 326.2,    0.  ,  303.2,    0.  ,
           0.  ,  380.9,  229.3,    0.  ,
           0.  ,    0.  ,    1.  ,    0.  ]
"""

# what ROS 2 camera_calibration_parsers writes (yaml-cpp emitter: flow sequences, no decimals)
OST_ROS2 = """\
image_width: 1280
image_height: 720
camera_name: cam
camera_matrix:
  rows: 3
  cols: 3
  data: [910.5, 0, 640.2, 0, 909.8, 361.7, 0, 0, 1]
distortion_model: rational_polynomial
distortion_coefficients:
  rows: 1
  cols: 8
  data: [-0.06, 0.07, 0.0002, -0.0001, 0.01, 0.02, -0.01, 0.003]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [910.5, 0, 640.2, 0, 0, 909.8, 361.7, 0, 0, 0, 1, 0]
"""


def _doc(**over):
    doc = {"fg_handeye": 1, "setup": "eye_in_hand", "image_size": [640, 480],
           "camera": {"fx": 800.0, "fy": 780.0, "skew": 0.0, "cx": 320.0, "cy": 240.0},
           "stations": [{"id": "s000", "base_T_flange": {"translation": [0.5, 0.0, 0.7],
                                                         "quaternion_xyzw": [1.0, 0, 0, 0]},
                         "pixel": [321.4, 242.9]}]}
    doc.update(over)
    return doc


def _with_distortion(dist, **over):
    doc = _doc(**over)
    doc["camera"]["distortion"] = dist
    return doc


def _write(tmp_path, doc, name="d.yaml"):
    p = tmp_path / name
    p.write_text(json.dumps(doc) if name.endswith(".json") else yaml.safe_dump(doc))
    return p


def test_the_spec_example_distortion_parses(tmp_path):
    dist = {"model": "plumb_bob", "coefficients": [-0.28, 0.19, 0.0, 0.0, 0.0],
            "sigma": [0.01, 0.02, 1.0e-4, 1.0e-4, 0.0]}
    ds = load_dataset(_write(tmp_path, _with_distortion(dist)))
    lens = ds.camera.lens
    assert lens.name == "plumb_bob" and lens.coefficients.tolist() == dist["coefficients"]
    assert lens.sigma.tolist() == dist["sigma"] and lens.estimated.tolist() == [True] * 4 + [False]
    assert ds.camera.intrinsics.fx == 800.0 and ds.camera.sigma is None


@pytest.mark.parametrize("model,coefficients,expected", [
    ("plumb_bob", [-0.1, 0.02, 1e-4, -2e-4], [-0.1, 0.02, 1e-4, -2e-4, 0.0]),   # 4: k3 = 0
    ("rational_polynomial", [0.1] * 8, [0.1] * 8),
    ("equidistant", [0.02, -0.01, 0.003, -0.001], [0.02, -0.01, 0.003, -0.001]),
])
def test_every_model_is_read_and_held_fixed_without_sigma(tmp_path, model, coefficients, expected):
    ds = load_dataset(_write(tmp_path, _with_distortion({"model": model, "coefficients": coefficients})))
    assert ds.camera.lens.name == model and ds.camera.lens.sigma is None
    assert ds.camera.lens.coefficients.tolist() == expected


@pytest.mark.parametrize("ext", [".yaml", ".json"])
def test_save_load_keeps_the_lens(tmp_path, ext):
    ds, _ = make_problem(3, sigma_px=0.3)
    lens = make_lens("rational_polynomial", [-0.2, 0.05, 1e-4, -1e-4, 0.01, 0.02, 0.0, 0.001],
                     [0.01, 0.01, 1e-4, 1e-4, 0.001, 0.0, 0.0, 0.0])
    ds = ds.__class__(**{**ds.__dict__, "camera": CameraPrior(
        intrinsics=Intrinsics(fx=900.0, fy=905.0, skew=0.0, cx=640.0, cy=360.0), lens=lens)})
    p = tmp_path / f"d{ext}"
    save_dataset(ds, p)
    back = load_dataset(p)
    assert back.camera.lens == lens and back.camera.intrinsics == ds.camera.intrinsics
    assert yaml.safe_load(p.read_text())["camera"]["distortion"]["model"] == "rational_polynomial"


def test_camera_info_ros1_file_is_read_relative_to_the_dataset(tmp_path):
    (tmp_path / "calib").mkdir()
    (tmp_path / "calib" / "ost.yaml").write_text(OST_ROS1)
    doc = _doc(camera_info="calib/ost.yaml")
    del doc["camera"]
    ds = load_dataset(_write(tmp_path, doc))
    assert ds.camera.intrinsics == Intrinsics(fx=430.15, fy=430.62, skew=0.0, cx=306.09, cy=231.52)
    assert ds.camera.sigma is None and ds.camera.lens.sigma is None          # held fixed
    assert ds.camera.lens.name == "plumb_bob"
    assert ds.camera.lens.coefficients.tolist() == [-0.337, 0.092, 0.0011, -0.0006, 0.0]
    # written back inline as a fixed camera with its distortion, read back the same
    save_dataset(ds, tmp_path / "again.yaml")
    again = load_dataset(tmp_path / "again.yaml")
    assert again.camera == ds.camera


def test_camera_info_ros2_rational_and_the_variants(tmp_path):
    p = tmp_path / "cam.yaml"
    p.write_text(OST_ROS2)
    info = read_camera_info(p)
    assert info.image_size == (1280, 720) and info.camera_name == "cam"
    assert info.lens.name == "rational_polynomial" and info.lens.coefficients[7] == 0.003
    assert info.intrinsics.fx == 910.5 and info.intrinsics.cy == 361.7
    doc = yaml.safe_load(OST_ROS2)
    # no distortion_model: plumb_bob, as camera_calibration_parsers assumes
    doc.pop("distortion_model")
    doc["distortion_coefficients"] = {"rows": 1, "cols": 4, "data": [-0.1, 0.01, 0.0, 0.0]}
    p.write_text(yaml.safe_dump(doc))
    assert read_camera_info(p).lens.coefficients.tolist() == [-0.1, 0.01, 0, 0, 0]
    # an empty distortion: an ideal pinhole; in a dataset, held fixed as an explicit zero lens
    doc["distortion_coefficients"] = {"rows": 1, "cols": 0, "data": []}
    p.write_text(yaml.safe_dump(doc))
    assert read_camera_info(p).lens is None
    ds_doc = _doc(camera_info="cam.yaml", image_size=[1280, 720])
    del ds_doc["camera"]
    ds = load_dataset(_write(tmp_path, ds_doc))
    assert ds.camera.lens == make_lens("plumb_bob", [0, 0, 0, 0, 0]) and ds.camera.lens.sigma is None
    # fisheye, skew in K[0, 1]
    doc.update(distortion_model="equidistant",
               distortion_coefficients={"rows": 4, "cols": 1, "data": [0.01, -0.002, 0.0003, 0.0]})
    doc["camera_matrix"]["data"][1] = 1.5
    p.write_text(yaml.safe_dump(doc))
    info = read_camera_info(p)
    assert info.lens.name == "equidistant" and info.intrinsics.skew == 1.5


def test_camera_info_write_read_round_trip(tmp_path):
    intr = Intrinsics(fx=700.0, fy=710.0, skew=0.5, cx=330.0, cy=250.0)
    for lens in (None, make_lens("equidistant", [0.01, 0.0, -0.001, 0.0]),
                 make_lens("plumb_bob", [-0.2, 0.1, 0.001, 0.0, 0.01])):
        path = write_camera_info(tmp_path / "ci.yaml", intr, lens, (640, 480), "arm_camera")
        info = read_camera_info(path)
        assert info.intrinsics == intr and info.lens == lens and info.image_size == (640, 480)
        assert info.camera_name == "arm_camera"
        doc = yaml.safe_load(path.read_text())
        assert list(doc) == ["image_width", "image_height", "camera_name", "camera_matrix", "distortion_model",
                             "distortion_coefficients", "rectification_matrix", "projection_matrix"]


def _ci(tmp_path, text):
    (tmp_path / "ci.yaml").write_text(text)
    doc = _doc(camera_info="ci.yaml")
    del doc["camera"]
    return doc


BAD = {
    "unknown model": (lambda t: _with_distortion({"model": "fov", "coefficients": [0.1]}),
                      "field camera.distortion.model: expected one of plumb_bob, rational_polynomial, equidistant"),
    "missing model": (lambda t: _with_distortion({"coefficients": [0.1] * 5}), "field camera.distortion.model: missing"),
    "missing coefficients": (lambda t: _with_distortion({"model": "plumb_bob"}),
                             "field camera.distortion.coefficients: missing"),
    "not a mapping": (lambda t: _with_distortion([0.1, 0.2]), "field camera.distortion: expected a mapping"),
    "too few coefficients": (lambda t: _with_distortion({"model": "plumb_bob", "coefficients": [0.1, 0.2, 0.0]}),
                             "field camera.distortion.coefficients: plumb_bob takes 4 or 5 numbers "
                             r"\(k1 k2 p1 p2 k3\), got 3"),
    "too many fisheye coefficients": (
        lambda t: _with_distortion({"model": "equidistant", "coefficients": [0.1] * 5}),
        "field camera.distortion.coefficients: equidistant takes 4 numbers"),
    "wrong sigma count": (lambda t: _with_distortion({"model": "rational_polynomial", "coefficients": [0.1] * 8,
                                                      "sigma": [0.1] * 5}),
                          "field camera.distortion.sigma: rational_polynomial takes 8 numbers"),
    "non-finite coefficient": (lambda t: _with_distortion({"model": "plumb_bob",
                                                           "coefficients": [0.1, float("inf"), 0, 0, 0]}),
                               r"field camera.distortion.coefficients: inf is not a finite number \(k2\)"),
    "a string coefficient": (lambda t: _with_distortion({"model": "plumb_bob", "coefficients": [0.1, "x", 0, 0, 0]}),
                             r"field camera.distortion.coefficients: expected a list of numbers, got 'x' at \[1\]"),
    "negative sigma": (lambda t: _with_distortion({"model": "plumb_bob", "coefficients": [0.1] * 5,
                                                   "sigma": [0.1, -0.1, 0, 0, 0]}),
                       "field camera.distortion.sigma: std-devs must be non-negative, got -0.1 for k2"),
    "camera and camera_info": (lambda t: _doc(camera_info="ci.yaml"),
                               "field camera_info: given together with camera"),
    "camera_info missing": (lambda t: _ci(t, OST_ROS1) | {"camera_info": "nope.yaml"},
                            "field camera_info: .*nope.yaml: no such camera_info file"),
    "camera_info not a path": (lambda t: _ci(t, OST_ROS1) | {"camera_info": 3},
                               "field camera_info: expected a file path"),
    "camera_info size": (lambda t: _ci(t, OST_ROS2),
                         "field camera_info: ci.yaml is for 1280x720 images, the dataset's image_size is 640x480"),
    "camera_info invalid yaml": (lambda t: _ci(t, "image_width: [640\n"), "field camera_info: .*ci.yaml: invalid YAML"),
    "camera_info no camera_matrix": (
        lambda t: _ci(t, "\n".join(line for line in OST_ROS1.splitlines()[:3])),
        "field camera_info: .*ci.yaml: field camera_matrix: missing"),
    "camera_info bad K": (lambda t: _ci(t, OST_ROS1.replace("0.  ,    0.  ,    1.  ]", "0.  ,    0.  ,    2.  ]")),
                          r"ci.yaml: field camera_matrix.data: expected \[fx, skew, cx, 0, fy, cy, 0, 0, 1\]"),
    "camera_info short K": (lambda t: _ci(t, OST_ROS1.replace("  data: [ 430.15,    0.  ,", "  data: [")),
                            r"ci.yaml: field camera_matrix.data: expected 3 x 3 = 9 numbers, got 7"),
    "camera_info unknown model": (lambda t: _ci(t, OST_ROS1.replace("plumb_bob", "fisheye")),
                                  "ci.yaml: field distortion_model: expected one of plumb_bob"),
    "camera_info coefficient count": (
        lambda t: _ci(t, OST_ROS1.replace("cols: 5\n  data: [-0.337, 0.092, 0.0011, -0.0006, 0.]",
                                          "cols: 3\n  data: [-0.337, 0.092, 0.0011]")),
        r"ci.yaml: field distortion_coefficients: plumb_bob takes 4 or 5 numbers \(k1 k2 p1 p2 k3\), got 3"),
    "camera_info non-finite": (lambda t: _ci(t, OST_ROS1.replace("-0.337", ".nan")),
                               r"ci.yaml: field distortion_coefficients.data\[0\]: expected a finite number"),
    "camera_info width": (lambda t: _ci(t, OST_ROS1.replace("image_width: 640", "image_width: -640")),
                          "ci.yaml: field image_width: expected a positive integer"),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_lens_input_is_one_line_naming_the_field(tmp_path, case, capsys):
    make, pattern = BAD[case]
    p = _write(tmp_path, make(tmp_path))
    with pytest.raises(InvalidInputError, match=pattern) as err:
        load_dataset(p)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(str(p) + ": ")
    # the CLI: exit 2, the one line on stderr, no traceback
    assert cli.main(["calibrate", str(p)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [f"fg-handeye: error: {msg}"]


def test_with_camera_info_is_the_command_line_variant(tmp_path):
    from fg_handeye.io.dataset import with_camera_info

    ds, _ = make_problem(1)
    (tmp_path / "ci.yaml").write_text(OST_ROS2)
    out = with_camera_info(ds, tmp_path / "ci.yaml")            # 1280 x 720, like the simulation
    assert out.camera.lens.name == "rational_polynomial" and out.camera.sigma is None
    with pytest.raises(InvalidInputError, match="already gives the camera"):
        with_camera_info(out, tmp_path / "ci.yaml")
    with pytest.raises(InvalidInputError, match=r"--camera-info .*nope.yaml: .*no such camera_info file"):
        with_camera_info(ds, tmp_path / "nope.yaml")
    (tmp_path / "small.yaml").write_text(OST_ROS1)
    with pytest.raises(InvalidInputError, match="small.yaml is for 640x480 images, the dataset's image_size is 1280x720"):
        with_camera_info(ds, tmp_path / "small.yaml")


@pytest.mark.parametrize("seed", range(300))
def test_mutated_lens_sections_fail_only_with_one_line(tmp_path, seed):
    # hostile variants of the camera / distortion / camera_info sections: a dataset or a one-line
    # InvalidInputError, never another exception
    import random

    from fuzzing import mutate_document

    rng = random.Random(seed)
    (tmp_path / "ci.yaml").write_text(OST_ROS1)
    if seed % 2:
        doc = _with_distortion({"model": "rational_polynomial", "coefficients": [0.1] * 8, "sigma": [0.01] * 8})
        sub = doc["camera"]
    else:
        doc = _doc(camera_info="ci.yaml")
        del doc["camera"]
        sub = yaml.safe_load(OST_ROS1)
    mutated = mutate_document(sub, rng, n_mutations=rng.randint(1, 4))
    if seed % 2:
        doc["camera"] = mutated
        p = _write(tmp_path, doc)
    else:
        (tmp_path / "ci.yaml").write_text(yaml.safe_dump(mutated))
        p = _write(tmp_path, doc)
    try:
        load_dataset(p)
    except InvalidInputError as e:
        assert "\n" not in str(e) and str(e).startswith(str(p))
