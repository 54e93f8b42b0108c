"""Targets (target.py) and their place in datasets: geometry per the spec, validation, round trips."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from fg_handeye import cli
from fg_handeye.io.dataset import dataset_to_document, load_dataset, parse_dataset, save_dataset
from fg_handeye.errors import InvalidInputError
from fg_handeye.sim.board import simulate_board
from fg_handeye.core.target import (Charuco, Checkerboard, FixedPoint, PointsTarget, board_stations, parse_target)


def test_grid_points_follow_the_spec():
    b = Checkerboard(11, 9, 0.0424)
    assert b.n_points == 99
    k = np.array([0, 1, 10, 11, 98])
    want = np.column_stack([(k % 11) * 0.0424, (k // 11) * 0.0424, np.zeros(5)])
    np.testing.assert_allclose(b.points_target(k), want, atol=1e-15)
    assert FixedPoint().n_points == 1 and np.all(FixedPoint().points_target([0]) == 0)
    p = PointsTarget(points=np.array([[0, 0, 0], [0.1, 0, 0.02]]))
    np.testing.assert_array_equal(p.points_target([1]), [[0.1, 0, 0.02]])
    with pytest.raises(InvalidInputError, match="out of range"):
        b.points_target([99])


def test_charuco_ids_are_opencvs():
    cv2 = pytest.importorskip("cv2")
    t = Charuco(6, 4, 0.03, marker=0.022, dictionary="DICT_6X6_250")
    board = cv2.aruco.CharucoBoard((7, 5), 0.03, 0.022, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250))
    # spec: the target frame is OpenCV's board frame moved by (square, square, 0) to corner 0
    np.testing.assert_allclose(t.all_points() + [0.03, 0.03, 0], board.getChessboardCorners(), atol=1e-7)


@pytest.mark.parametrize("board", [Checkerboard(9, 7, 0.02), Checkerboard(8, 6, 0.02), Checkerboard(7, 7, 0.02),
                                   Checkerboard(8, 5, 0.02)])
def test_symmetries_are_rigid_motions_of_the_grid(board):
    pts = board.all_points()
    perms = board.symmetries()
    assert len(perms) == (4 if board.cols == board.rows else 2)
    np.testing.assert_array_equal(perms[0], np.arange(board.n_points))
    for p in perms:
        a, b = pts - pts.mean(0), pts[p] - pts.mean(0)
        # same pairwise distances, same centre: a rigid motion of the grid onto itself
        np.testing.assert_allclose(np.linalg.norm(a[:, None] - a[None], axis=2),
                                   np.linalg.norm(b[:, None] - b[None], axis=2), atol=1e-12)
    assert board.ambiguous == ((board.cols + board.rows) % 2 == 0)


@pytest.mark.parametrize("section, match", [
    ({"type": "hexagon", "cols": 3, "rows": 2, "square": 0.02}, "target.type: expected one of"),
    ({"type": "checkerboard", "cols": 3, "rows": 2, "square": 0}, "target.square: expected a positive size, got 0"),
    ({"type": "checkerboard", "cols": 3, "rows": 2, "square": -0.02}, "target.square: expected a positive size"),
    ({"type": "checkerboard", "cols": 3, "rows": 2}, "target.square: missing"),
    ({"type": "checkerboard", "rows": 2, "square": 0.02}, "target.cols: missing"),
    ({"type": "checkerboard", "cols": 0, "rows": 2, "square": 0.02}, "target.cols: expected at least 2, got 0"),
    ({"type": "checkerboard", "cols": 2.5, "rows": 2, "square": 0.02}, "target.cols: expected an integer"),
    ({"type": "charuco", "cols": 3, "rows": 2, "square": 0.02, "dictionary": "DICT_4X4_50"}, "target.marker: missing"),
    ({"type": "charuco", "cols": 3, "rows": 2, "square": 0.02, "marker": 0.03, "dictionary": "DICT_4X4_50"},
     "target.marker: the marker"),
    ({"type": "charuco", "cols": 3, "rows": 2, "square": 0.02, "marker": -1, "dictionary": "DICT_4X4_50"},
     "target.marker: expected a positive size"),
    ({"type": "charuco", "cols": 3, "rows": 2, "square": 0.02, "marker": 0.01}, "target.dictionary"),
    ({"type": "points", "points": [[0, 0]]}, r"target.points\[0\]"),
    ({"type": "points"}, "target.points: expected a non-empty list"),
])
def test_bad_target_sections_name_the_field(section, match):
    with pytest.raises(InvalidInputError, match=match):
        parse_target(section)


def _board_doc(tmp_path, **kw):
    ds, _ = simulate_board(seed=3, board="checkerboard", n_stations=6, **kw)
    return dataset_to_document(ds)


def test_board_dataset_round_trip(tmp_path):
    for board, unit in (("checkerboard", "m"), ("charuco", "mm")):
        ds, _ = simulate_board(seed=5, board=board, n_stations=8)
        from dataclasses import replace

        ds = replace(ds, length_unit=unit)
        p = tmp_path / f"{board}.yaml"
        save_dataset(ds, p)
        back = load_dataset(p)
        assert back.target == ds.target
        assert back.target.square == pytest.approx(ds.target.square, rel=1e-12)
        for a, b in zip(ds.stations, back.stations):
            np.testing.assert_allclose(a.corners, b.corners, atol=1e-9)
        assert dataset_to_document(back)["target"] == dataset_to_document(ds)["target"]
        np.testing.assert_allclose(back.base_T_flange(), ds.base_T_flange(), atol=1e-12)


@pytest.mark.parametrize("edit, match", [
    (lambda st: st["corners"].__setitem__(0, [99, 10.0, 10.0]), "station s000: field corners\\[0\\]: unknown corner id 99"),
    (lambda st: st["corners"].__setitem__(0, [-1, 10.0, 10.0]), "unknown corner id -1"),
    (lambda st: st["corners"].__setitem__(0, [1.5, 10.0, 10.0]), "corner id 1.5 is not an integer"),
    (lambda st: st["corners"].__setitem__(1, list(st["corners"][0])), "corner id .* given twice"),
    (lambda st: st["corners"].__setitem__(0, [1, 10.0]), r"corners\[0\]: expected a list of 3 numbers"),
    (lambda st: st["corners"].__setitem__(2, [st["corners"][2][0], -3.0, 10.0]), r"corners\[2\]: \[-3, 10\] lies outside"),
])
def test_bad_corners_are_input_errors(tmp_path, edit, match):
    doc = _board_doc(tmp_path)
    edit(doc["stations"][0])
    with pytest.raises(InvalidInputError, match=match):
        parse_dataset(doc, "x.yaml")


def test_corners_without_a_target_section(tmp_path):
    doc = _board_doc(tmp_path)
    del doc["target"]
    with pytest.raises(InvalidInputError, match="station s000: field corners: given, but the dataset has no target"):
        parse_dataset(doc, "x.yaml")


def test_bad_target_size_from_the_cli_exits_2(tmp_path, capsys):
    doc = _board_doc(tmp_path)
    doc["target"]["square"] = 0
    from fg_handeye.io import files

    files.write_document(doc, tmp_path / "d.yaml")
    code = cli.main(["opencv", str(tmp_path / "d.yaml")])
    err = capsys.readouterr().err
    assert code == 2 and "d.yaml: field target.square: expected a positive size, got 0" in err


def test_station_with_three_corners_is_skipped_and_named(tmp_path, capsys):
    doc = _board_doc(tmp_path)
    doc["stations"][2]["corners"] = doc["stations"][2]["corners"][:3]
    ds = parse_dataset(copy.deepcopy(doc), "x.yaml")
    used, reasons = board_stations(ds.stations, ds.target)
    assert 2 not in used and len(used) == 5
    assert reasons == {"s002": "3 corners, fewer than the 4 a board pose needs"}
    from fg_handeye.io import files

    files.write_document(doc, tmp_path / "d.yaml")
    code = cli.main(["opencv", str(tmp_path / "d.yaml")])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "skipped s002: 3 corners, fewer than the 4 a board pose needs" in out
    assert "calibrateCamera on 5 stations" in out
