"""Board detection in rendered images (through a lens, blur, noise) and one corner order across stations."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fg_handeye import cli
from fg_handeye.io.dataset import Setup, load_dataset
from fg_handeye.errors import DegenerateMotionError
from fg_handeye.core.geometry import pose_error
from fg_handeye.sim.board import simulate_board, write_board_simulation
from fg_handeye.core.target import Checkerboard
from fg_handeye.vision.board import consistent_order, detect_board, detect_boards, detect_dataset_boards
from fg_handeye.vision.opencv_handeye import opencv_methods
from fg_handeye.vision.render_board import render_board

cv2 = pytest.importorskip("cv2")
SIZE = (640, 480)


def _rms_to_truth(corners, truth_rows, target):
    """RMS distance [px] of detected rows [id, u, v] to the true projections, under the best symmetry."""
    true = {int(k): uv for k, *uv in truth_rows}
    best = np.inf
    for p in target.symmetries():
        inv = np.argsort(p)  # the detector's id k is the true id inv[k] under this relabelling
        e = [c[1:] - true[int(inv[int(c[0])])] for c in corners if int(inv[int(c[0])]) in true]
        if len(e) == len(corners):
            best = min(best, float(np.sqrt(np.mean(np.sum(np.square(e), axis=1)))))
    return best


@pytest.mark.parametrize("board", ["checkerboard", "charuco"])
def test_corners_within_a_tenth_of_a_pixel(board):
    errors = []
    for seed in range(4):
        ds, truth = simulate_board(seed=100 + seed, board=board, n_stations=2, image_size=SIZE)
        rng = np.random.default_rng(seed)
        for i in range(2):
            img = render_board(truth.target, camera_T_target=truth.camera_T_target[i], intrinsics=truth.intrinsics,
                               distortion=truth.distortion, image_size=SIZE, blur_sigma_px=0.7, noise_sigma=2.0,
                               rng=rng)
            det = detect_board(img, truth.target)
            assert det.ok, (seed, i, det.status)
            if board == "checkerboard":
                assert len(det.corners) == truth.target.n_points
            else:  # a partial view: only corners that are visible (those beside found markers)
                assert len(det.corners) >= 4
                assert set(det.corners[:, 0].astype(int)) <= set(truth.corners_true[i][:, 0].astype(int))
            errors.append(_rms_to_truth(det.corners, truth.corners_true[i], truth.target))
    # measured 0.03-0.07 px per image (0.045 px pooled): the brief's bound is 0.1 px per image
    assert max(errors) < 0.1, errors
    assert np.sqrt(np.mean(np.square(errors))) < 0.06, errors


@pytest.mark.parametrize("seed", range(8))
def test_consistent_order_undoes_random_relabellings(seed):
    board = Checkerboard(7, 7, 0.03) if seed % 3 == 0 else Checkerboard(9, 7, 0.025)
    setup = Setup.EYE_IN_HAND if seed % 2 else Setup.EYE_TO_HAND
    ds, truth = simulate_board(seed=seed, setup=setup, board=board, n_stations=8 + seed)
    rng = np.random.default_rng(seed)
    perms = board.symmetries()
    stations = []
    for s in ds.stations:
        c = s.corners.copy()
        c[:, 0] = perms[rng.integers(len(perms))][c[:, 0].astype(int)]
        stations.append(replace(s, corners=c))
    out, report = consistent_order(replace(ds, stations=tuple(stations)))
    labellings = set()
    for s, t in zip(out.stations, truth.corners_true):
        j = np.linalg.norm(s.corners[:, None, 1:] - t[None, :, 1:], axis=2).argmin(axis=1)
        true_ids, new_ids = t[j, 0].astype(int), s.corners[:, 0].astype(int)
        labellings |= {k for k, p in enumerate(perms) if np.array_equal(p[true_ids], new_ids)}
    assert len(labellings) == 1, report.summary()  # one board frame for every station
    assert report.n_stations == len(ds.stations) and report.mismatch_deg < 1.0
    assert f"{len(report.changed)} of {len(ds.stations)} stations relabelled" in report.summary()


def test_unambiguous_order_is_left_alone():
    ds, _ = simulate_board(seed=1, board="charuco", n_stations=8)
    out, report = consistent_order(ds)
    assert out is ds and report.reference is None and "nothing to decide" in report.summary()


def test_rendered_capture_end_to_end(tmp_path, capsys):
    """Render a capture, detect through the CLI (2 workers), fix the order, run OpenCV's methods."""
    ds, truth = simulate_board(seed=21, setup="eye_in_hand", board=Checkerboard(8, 6, 0.03), n_stations=8,
                               image_size=SIZE, sigma_px=0.5)
    write_board_simulation(tmp_path, ds, truth, images=True)
    assert cli.main(["detect", str(tmp_path / "dataset.yaml"), "-o", str(tmp_path / "found.yaml")]) == 0
    out = capsys.readouterr().out
    assert "found the checkerboard in 8 of 8 images (by findChessboardCornersSB 8)" in out and "corner order:" in out
    found = load_dataset(tmp_path / "found.yaml")
    run = opencv_methods(found)
    xi = pose_error(run.results["TSAI"].m_T_camera, truth.m_T_camera)
    # 8 stations, ~0.05 px corners: the hand-eye within 0.2 deg and 2 mm (a wrong order: tens of deg)
    assert np.degrees(np.linalg.norm(xi[:3])) < 0.2 and 1e3 * np.linalg.norm(xi[3:]) < 2.0
    # the same detections in this process
    dets = detect_boards([tmp_path / s.image for s in found.stations[:2]], truth.target, SIZE, workers=1)
    assert all(d.ok for d in dets)


@pytest.mark.parametrize("board", [Checkerboard(8, 5, 0.03), Checkerboard(9, 7, 0.025)])
def test_capture_with_inverted_images_calibrates(tmp_path, capsys, board):
    """Half the images inverted (a black-bordered board's negatives): every one found, in one corner
    order with the normal ones (OpenCV's colour order alone would turn the one-order 8 x 5 board's)."""
    ds, truth = simulate_board(seed=23, setup="eye_to_hand", board=board, n_stations=8, image_size=SIZE, sigma_px=0.5)
    write_board_simulation(tmp_path, ds, truth, images=True)
    for s in ds.stations[1::2]:
        path = tmp_path / "images" / f"{s.id}.png"
        cv2.imwrite(str(path), 255 - cv2.imread(str(path), cv2.IMREAD_GRAYSCALE))
    assert cli.main(["detect", str(tmp_path / "dataset.yaml"), "-o", str(tmp_path / "found.yaml"), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "found the checkerboard in 8 of 8 images (by " in out, out
    found = load_dataset(tmp_path / "found.yaml")
    from fg_handeye.io.files import read_document

    doc = read_document(tmp_path / "found.yaml")
    assert all(st["detection"]["status"].startswith("ok: findChessboardCorners") for st in doc["stations"])
    run = opencv_methods(found)
    xi = pose_error(run.results["TSAI"].m_T_camera, truth.m_T_camera)
    # as the normal capture above: within 0.2 deg and 2 mm (one station turned: tens of deg)
    assert np.degrees(np.linalg.norm(xi[:3])) < 0.2 and 1e3 * np.linalg.norm(xi[3:]) < 2.0


def test_board_never_found_exits_3_and_one_missing_is_named(tmp_path, capsys):
    ds, truth = simulate_board(seed=22, board=Checkerboard(8, 6, 0.03), n_stations=5, image_size=SIZE)
    write_board_simulation(tmp_path, ds, truth, images=True)
    blank = np.full((SIZE[1], SIZE[0]), 128, np.uint8)
    cv2.imwrite(str(tmp_path / "images" / "s003.png"), blank)
    assert cli.main(["detect", str(tmp_path / "dataset.yaml"), "-o", str(tmp_path / "f.yaml"), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "found the checkerboard in 4 of 5 images" in out
    assert "skipped s003: board not found in images/s003.png: board not found (by any of: " in out
    for s in ds.stations:
        cv2.imwrite(str(tmp_path / "images" / f"{s.id}.png"), blank)
    code = cli.main(["detect", str(tmp_path / "dataset.yaml"), "-o", str(tmp_path / "g.yaml"), "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 3 and "was found in none of the 5 images" in err and not (tmp_path / "g.yaml").exists()
    with pytest.raises(DegenerateMotionError, match="check target.cols/rows"):
        detect_dataset_boards(load_dataset(tmp_path / "dataset.yaml"), workers=1)


def test_order_with_too_few_stations_is_not_checked_and_says_so():
    ds, _ = simulate_board(seed=3, board=Checkerboard(9, 7, 0.025), n_stations=8)
    out, report = consistent_order(replace(ds, stations=ds.stations[:2]))
    assert report.reference is None and "NOT checked: 2 stations with corners" in report.summary()
    assert out.stations == ds.stations[:2]


def _render_pair(cols, rows, seed):
    """A rendered board and its negative: the negative is a board printed with a black border
    (and its squares' colours swapped), what a capture whose authors invert the images shows."""
    target = Checkerboard(cols, rows, 0.03)
    for s in range(seed, seed + 50):
        ds, truth = simulate_board(seed=s, board=target, n_stations=2, image_size=SIZE)
        if len(truth.corners_true[0]) == target.n_points:
            break
    img = render_board(truth.target, camera_T_target=truth.camera_T_target[0], intrinsics=truth.intrinsics,
                       distortion=truth.distortion, image_size=SIZE, blur_sigma_px=0.7, noise_sigma=2.0,
                       rng=np.random.default_rng(seed))
    return target, truth, img, (255 - img).astype(np.uint8)


@pytest.mark.parametrize("cols, rows, seed", [(8, 5, 200), (8, 5, 201), (9, 7, 202), (9, 7, 203)])
def test_inverted_board_is_found_in_the_same_corner_order(cols, rows, seed, monkeypatch):
    target, truth, img, neg = _render_pair(cols, rows, seed)
    normal = detect_board(img, target)
    assert normal.ok and normal.status == "ok: findChessboardCornersSB", normal.status
    # OpenCV orders a one-order board (8 x 5) by its colours, which the negative swaps: the raw orders differ
    raw = [cv2.findChessboardCornersSB(im, (cols, rows), flags=cv2.CALIB_CB_NORMALIZE_IMAGE)[1].reshape(-1, 2)
           for im in (img, neg)]
    if cols % 2 != rows % 2:
        assert np.abs(raw[0] - raw[1][::-1]).max() < 1.0
    sb = cv2.findChessboardCornersSB
    black_border = lambda im: np.array_equal(im, neg)  # noqa: E731
    # the SB detector refusing the black-bordered image: found on its negative
    monkeypatch.setattr(cv2, "findChessboardCornersSB", lambda im, *a, **k: (False, None) if black_border(im)
                        else sb(im, *a, **k))
    on_neg = detect_board(neg, target)
    # no SB detector at all, and the classic one failing on the black-bordered image (as it does on
    # 3 of these 4 renders): found by the classic one on its negative
    classic_fn = cv2.findChessboardCorners
    monkeypatch.setattr(cv2, "findChessboardCornersSB", lambda im, *a, **k: (False, None))
    monkeypatch.setattr(cv2, "findChessboardCorners", lambda im, *a, **k: (False, None) if black_border(im)
                        else classic_fn(im, *a, **k))
    classic = detect_board(neg, target)
    monkeypatch.undo()
    direct = detect_board(neg, target)
    assert on_neg.status == "ok: findChessboardCornersSB on the negative" and on_neg.quality["detector"] == 2
    assert classic.status == "ok: findChessboardCorners on the negative" and classic.quality["detector"] == 4
    assert direct.ok
    for d in (on_neg, classic, direct):
        # one order and the same corners (cornerSubPix converges alike on either polarity): measured
        # 3e-5 px apart; a turned order would put them a board's width apart
        np.testing.assert_array_equal(d.corners[:, 0], normal.corners[:, 0])
        assert np.abs(d.corners[:, 1:] - normal.corners[:, 1:]).max() < 1e-3, d.status
        assert _rms_to_truth(d.corners, truth.corners_true[0], target) < 0.1


def test_board_not_found_names_every_detector_tried():
    det = detect_board(np.full((120, 160), 128, np.uint8), Checkerboard(8, 5, 0.03))
    assert not det.ok and det.status == ("board not found (by any of: findChessboardCornersSB, findChessboardCornersSB "
                                         "on the negative, findChessboardCorners, findChessboardCorners on the negative)")
