"""Boards through the CLI: a capture that cannot determine the answer exits 3 naming what is
missing and what to add; bad board input exits 2 (or 3), or the station is skipped and named."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fg_handeye import cli
from fg_handeye.io import files
from fg_handeye.io.dataset import dataset_to_document, save_dataset
from fg_handeye.core.geometry import exp_so3, make_T
from fg_handeye.sim.board import simulate_board
from fg_handeye.core.target import Checkerboard


def _single_axis(n=12, jitter_deg=0.0, setup="eye_in_hand"):
    """Cameras 0.5 m (+-20 %) from a 9 x 7 checkerboard, 30 deg off its normal, turned about the
    board's normal through its centre over 120 deg: every relative rotation about one axis."""
    board = Checkerboard(9, 7, 0.03)
    c = board.all_points().mean(axis=0)
    rng = np.random.default_rng(0)
    tilt = exp_so3([np.radians(30.0), 0, 0])
    poses = []
    for k, th in enumerate(np.linspace(-60, 60, n)):
        T = make_T(tilt, c - tilt @ np.array([0, 0, 1.0]) * 0.5 * (1 + 0.2 * np.sin(k)))
        R = exp_so3([0, 0, np.radians(th)]) @ exp_so3(rng.normal(0, np.radians(jitter_deg), 3))
        poses.append(make_T(np.eye(3), c) @ make_T(R, np.zeros(3)) @ make_T(np.eye(3), -c) @ T)
    return simulate_board(seed=0, board=board, setup=setup, sigma_px=0.3, target_T_cameras=np.stack(poses),
                          image_size=(1280, 960))


def _run(tmp_path, capsys, ds, *extra):
    p, out = tmp_path / "d.yaml", tmp_path / "r.yaml"
    save_dataset(ds, p)
    code = cli.main(["calibrate", str(p), "-o", str(out), *extra])
    o, e = capsys.readouterr()
    return code, o, e, out


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_rotations_about_one_axis_exit_3_naming_the_axis(tmp_path, capsys, setup):
    ds, truth = _single_axis(setup=setup)
    code, _, err, out = _run(tmp_path, capsys, ds)
    assert code == 3 and not out.exists()
    assert "rotate about one axis only" in err and "the hand-eye translation along it is not determined" in err
    assert "add stations rotated by 20-40 deg about an axis perpendicular to it" in err
    assert "Traceback" not in err
    # the axis named is the board's normal, in the flange (eye-in-hand) or base (eye-to-hand) frame
    frame = "flange" if setup == "eye_in_hand" else "base"
    a = np.array([float(v) for v in err.split(f"({frame} axis [")[1].split("]")[0].split(",")])
    m_R_t = (truth.m_T_camera @ truth.camera_T_target[0])[:3, :3] if setup == "eye_in_hand" else None
    if m_R_t is not None:
        assert abs(abs(a @ m_R_t[:, 2]) - 1) < 2e-3      # printed to 3 decimals


def test_a_singular_graph_names_what_is_missing(monkeypatch):
    """Past the check on the poses (here switched off) and a start (here the truth), the graph of
    rotations about one axis is singular: the message names the hand-eye translation and what to
    add, not GTSAM's 'Indeterminate linear system'."""
    from fg_handeye.solve import board_calibrate as bc
    from fg_handeye.core.camera import make_lens
    from fg_handeye.errors import DegenerateMotionError
    from fg_handeye.solve.graph import BoardEstimate

    ds, truth = _single_axis()
    monkeypatch.setattr(bc, "check_board_motions", lambda b: None)
    monkeypatch.setattr(bc, "board_start", lambda b: BoardEstimate(
        m_T_c=truth.m_T_camera, w_T_t=truth.w_T_target,
        K=b.model.vector(truth.intrinsics.vector(), make_lens("plumb_bob", truth.distortion))))
    with pytest.raises(DegenerateMotionError) as e:
        bc.calibrate_board(ds)
    msg = str(e.value)
    assert "does not determine every unknown" in msg and "hand-eye translation" in msg
    assert "add rotation stations about the camera" in msg and "Indeterminate" not in msg


def test_no_rotation_exits_3(tmp_path, capsys):
    ds, _ = simulate_board(seed=2, n_stations=8, sigma_px=0.5)
    R0 = ds.stations[0].base_T_flange[:3, :3]
    st = tuple(replace(s, base_T_flange=make_T(R0, s.base_T_flange[:3, 3])) for s in ds.stations)
    code, _, err, _ = _run(tmp_path, capsys, replace(ds, stations=st))
    assert code == 3 and "orientations differ by at most" in err and "add stations rotated by 20-40 deg" in err


def _doc(**kw):
    ds, _ = simulate_board(seed=3, board="checkerboard", n_stations=8, sigma_px=0.5, **kw)
    return dataset_to_document(ds)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["stations"][1]["corners"].__setitem__(0, [999, 10.0, 10.0]),
     "station s001: field corners[0]: unknown corner id 999"),
    (lambda d: d["target"].__setitem__("square", 0), "field target.square: expected a positive size, got 0"),
    (lambda d: d["target"].__setitem__("square", -0.02), "field target.square: expected a positive size, got -0.02"),
    (lambda d: d["target"].__setitem__("cols", 0), "field target.cols"),
])
def test_bad_board_input_exits_2(tmp_path, capsys, edit, message):
    doc = _doc()
    edit(doc)
    files.write_document(doc, tmp_path / "d.yaml")
    code = cli.main(["calibrate", str(tmp_path / "d.yaml"), "-o", str(tmp_path / "r.yaml")])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "r.yaml").exists()


def test_a_station_with_three_corners_is_skipped_and_named(tmp_path, capsys):
    doc = _doc()
    doc["stations"][2]["corners"] = doc["stations"][2]["corners"][:3]
    files.write_document(doc, tmp_path / "d.yaml")
    assert cli.main(["calibrate", str(tmp_path / "d.yaml"), "-o", str(tmp_path / "r.yaml")]) == 0
    out, err = capsys.readouterr()
    assert "stations: 7 used, 1 skipped" in out
    assert "skipped s002: 3 corners, fewer than the 4 a board pose needs" in out


def test_a_board_never_found_exits_3(tmp_path, capsys):
    import cv2

    ds, _ = simulate_board(seed=4, board=Checkerboard(8, 6, 0.03), n_stations=5, image_size=(320, 240))
    (tmp_path / "images").mkdir()
    st = []
    for s in ds.stations:
        cv2.imwrite(str(tmp_path / "images" / f"{s.id}.png"), np.full((240, 320), 128, np.uint8))
        st.append(replace(s, corners=None, image=f"images/{s.id}.png"))
    save_dataset(replace(ds, stations=tuple(st)), tmp_path / "d.yaml")
    code = cli.main(["calibrate", str(tmp_path / "d.yaml"), "-o", str(tmp_path / "r.yaml"), "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 3 and "was found in none of the 5 images" in err and not (tmp_path / "r.yaml").exists()
