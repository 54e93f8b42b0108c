"""export: every format parsed back by its own format gives the result's transform to 1e-9."""

from __future__ import annotations

import ast
import json
import math
import shlex
import xml.etree.ElementTree as ET
from dataclasses import replace

import numpy as np
import pytest
import yaml

from conftest import make_problem
from fg_handeye import cli
from fg_handeye.solve.pipeline import calibrate
from fg_handeye.io.dataset import Setup
from fg_handeye.errors import InvalidInputError
from fg_handeye.io.export import FORMATS, export, urdf_rpy
from fg_handeye.core.geometry import exp_so3, make_T, quat_xyzw_to_matrix
from fg_handeye.sim.point import random_rotation


def _T(t, quat_xyzw) -> np.ndarray:
    q = np.asarray(quat_xyzw, float)
    assert abs(np.linalg.norm(q) - 1) < 1e-12
    return make_T(quat_xyzw_to_matrix(q), np.asarray(t, float))


def _rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF: R = Rz(yaw) Ry(pitch) Rx(roll), written out (not the exporter's code)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


_KEYS = ("x", "y", "z", "qx", "qy", "qz", "qw")


def _named(args: list[str]) -> dict[str, str]:
    out = {}
    for k in range(0, len(args), 2):
        assert args[k].startswith("--")
        out[args[k][2:]] = args[k + 1]
    return out


def parse_back(fmt: str, text: str, setup: Setup) -> tuple[np.ndarray, str, str]:
    """(parent_T_child, parent, child) read from an export by that format's own rules."""
    if fmt == "static-tf":
        line = next(l for l in text.splitlines() if not l.startswith("#"))
        words = shlex.split(line)
        assert words[:4] == ["ros2", "run", "tf2_ros", "static_transform_publisher"]
        a = _named(words[4:])
        return _T([float(a[k]) for k in "xyz"], [float(a[k]) for k in _KEYS[3:]]), a["frame-id"], a["child-frame-id"]
    if fmt == "ros2-launch":
        tree = ast.parse(text)
        calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "Node"]
        assert len(calls) == 1 and any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description"
                                       for n in tree.body)
        kw = {k.arg: ast.literal_eval(k.value) for k in calls[0].keywords}
        assert kw["package"] == "tf2_ros" and kw["executable"] == "static_transform_publisher"
        a = _named(kw["arguments"])
        return _T([float(a[k]) for k in "xyz"], [float(a[k]) for k in _KEYS[3:]]), a["frame-id"], a["child-frame-id"]
    if fmt == "ros1-launch":
        root = ET.fromstring(text)
        assert root.tag == "launch"
        node = root.find("node")
        assert node.get("pkg") == "tf2_ros" and node.get("type") == "static_transform_publisher"
        a = node.get("args").split()
        assert len(a) == 9   # x y z qx qy qz qw frame_id child_frame_id
        return _T([float(v) for v in a[:3]], [float(v) for v in a[3:7]]), a[7], a[8]
    if fmt == "easy-handeye":
        doc = yaml.safe_load(text)
        assert set(doc) == {"eye_on_hand", "robot_base_frame", "robot_effector_frame", "tracking_base_frame",
                            "transformation"}
        assert set(doc["transformation"]) == set(_KEYS)
        assert doc["eye_on_hand"] is (setup is Setup.EYE_IN_HAND)
        tr = doc["transformation"]
        parent = doc["robot_effector_frame"] if doc["eye_on_hand"] else doc["robot_base_frame"]
        return _T([tr[k] for k in "xyz"], [tr[k] for k in _KEYS[3:]]), parent, doc["tracking_base_frame"]
    if fmt == "urdf":
        root = ET.fromstring(text)
        joint = root.find("joint")
        assert joint.get("type") == "fixed"
        o = joint.find("origin")
        xyz = [float(v) for v in o.get("xyz").split()]
        rpy = [float(v) for v in o.get("rpy").split()]
        return (make_T(_rpy_matrix(*rpy), xyz), joint.find("parent").get("link"), joint.find("child").get("link"))
    if fmt == "tf-yaml":
        doc = yaml.safe_load(text)
        tr = doc["transform"]
        return (_T([tr["translation"][k] for k in "xyz"], [tr["rotation"][k] for k in "xyzw"]),
                doc["header"]["frame_id"], doc["child_frame_id"])
    assert fmt == "json"
    doc = json.loads(text)
    return _T(doc["translation"], doc["quaternion_xyzw"]), doc["parent_frame"], doc["child_frame"]


@pytest.fixture(scope="module")
def cals():
    out = {}
    for setup in Setup:
        ds, _ = make_problem(1, sigma_px=0.3, setup=setup)
        out[setup] = calibrate(ds)
    return out


def _rotations():
    rng = np.random.default_rng(7)
    Rs = [random_rotation(rng) for _ in range(8)]
    # the identity, half turns and URDF's gimbal lock (pitch +-90 deg, roll and yaw coupled)
    Rs += [np.eye(3), exp_so3([math.pi, 0, 0]), exp_so3([0, 0, math.pi]),
           _rpy_matrix(0.3, math.pi / 2, -1.1), _rpy_matrix(-2.0, -math.pi / 2, 0.4),
           _rpy_matrix(0.3, math.pi / 2 - 1e-7, -1.1)]
    return Rs


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_parses_back_to_the_transform(cals, fmt):
    rng = np.random.default_rng(3)
    for setup, cal in cals.items():
        for R in _rotations():
            T = make_T(R, rng.normal(scale=0.5, size=3))
            out = export(replace(cal, m_T_camera=T), fmt)
            T_back, parent, child = parse_back(fmt, out.text, setup)
            assert np.abs(T_back - T).max() < 1e-9, (fmt, T_back - T)
            assert (parent, child) == (("tool0" if setup is Setup.EYE_IN_HAND else "base_link"),
                                       "camera_optical_frame")
            assert (out.parent_frame, out.child_frame) == (parent, child)


@pytest.mark.parametrize("fmt", FORMATS)
def test_frames_given(cals, fmt):
    out = export(cals[Setup.EYE_TO_HAND], fmt, parent_frame="world", child_frame="cam/rgb_optical_frame")
    T, parent, child = parse_back(fmt, out.text, Setup.EYE_TO_HAND)
    assert (parent, child) == ("world", "cam/rgb_optical_frame")
    assert np.abs(T - cals[Setup.EYE_TO_HAND].m_T_camera).max() < 1e-9


def test_easy_handeye_frames(cals):
    on_hand = yaml.safe_load(export(cals[Setup.EYE_IN_HAND], "easy-handeye").text)
    assert (on_hand["robot_base_frame"], on_hand["robot_effector_frame"]) == ("base_link", "tool0")
    on_base = yaml.safe_load(export(cals[Setup.EYE_TO_HAND], "easy-handeye", parent_frame="base").text)
    assert on_base["eye_on_hand"] is False and on_base["robot_base_frame"] == "base"


def test_urdf_rpy_convention():
    rng = np.random.default_rng(0)
    for _ in range(200):
        R = random_rotation(rng)
        r, p, y = urdf_rpy(R)
        assert abs(p) <= math.pi / 2 and np.abs(_rpy_matrix(r, p, y) - R).max() < 1e-12


def test_json_carries_the_covariance(cals):
    cal = cals[Setup.EYE_IN_HAND]
    doc = json.loads(export(cal, "json").text)
    np.testing.assert_array_equal(np.array(doc["covariance"]), cal.cov_m_T_camera)
    assert doc["frame"] == "flange_T_camera"


def test_cli(cals, tmp_path, capsys):
    res = tmp_path / "result.yaml"
    cals[Setup.EYE_IN_HAND].save(res)
    for fmt in FORMATS:
        dst = tmp_path / f"out.{fmt}"
        assert cli.main(["export", str(res), "--as", fmt, "-o", str(dst)]) == 0
        T, _, _ = parse_back(fmt, dst.read_text(), Setup.EYE_IN_HAND)
        assert np.abs(T - cals[Setup.EYE_IN_HAND].m_T_camera).max() < 1e-9
    capsys.readouterr()
    assert cli.main(["export", str(res), "--as", "static-tf", "--child-frame", "cam_optical"]) == 0
    assert capsys.readouterr().out.rstrip().endswith("--frame-id tool0 --child-frame-id cam_optical")


@pytest.mark.parametrize("args,needle", [
    (["--as", "urdf", "--parent-frame", "tool 0"], "--parent-frame: 'tool 0' is not a tf frame name"),
    (["--as", "urdf", "--child-frame", "tool0"], "--child-frame: tool0 is also the parent frame"),
    (["--as", "urdf", "--child-frame", '"><x'], "--child-frame"),
    (["--as", "json", "-o", "/nonexistent/x.json"], "folder /nonexistent does not exist"),
])
def test_cli_errors(cals, tmp_path, capsys, args, needle):
    res = tmp_path / "result.yaml"
    cals[Setup.EYE_IN_HAND].save(res)
    assert cli.main(["export", str(res), *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_cli_bad_result_and_format(tmp_path, capsys):
    assert cli.main(["export", str(tmp_path / "none.yaml"), "--as", "urdf"]) == 2
    assert "none.yaml: no such result file" in capsys.readouterr().err
    (tmp_path / "r.yaml").write_text("fg_handeye: 1\n")
    assert cli.main(["export", str(tmp_path / "r.yaml"), "--as", "urdf"]) == 2
    assert "fg_handeye_result: missing" in capsys.readouterr().err
    assert cli.main(["export", str(tmp_path / "r.yaml"), "--as", "sdf"]) == 2
    with pytest.raises(InvalidInputError, match="unknown format 'sdf'"):
        export(None, "sdf")  # type: ignore[arg-type]


def test_cli_offers_every_format():
    sub = next(a for a in cli.build_parser()._actions if a.dest == "command")
    fmt = next(a for a in sub.choices["export"]._actions if a.dest == "fmt")
    assert tuple(fmt.choices) == FORMATS
