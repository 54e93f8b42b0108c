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
    assert "found the checkerboard in 8 of 8 images" in out and "corner order:" in out
    found = load_dataset(tmp_path / "found.yaml")
    run = opencv_methods(found)
    xi = pose_error(run.results["TSAI"].m_T_camera, truth.m_T_camera)
    # 8 stations, ~0.05 px corners: the hand-eye within 0.2 deg and 2 mm (a wrong order: tens of deg)
    assert np.degrees(np.linalg.norm(xi[:3])) < 0.2 and 1e3 * np.linalg.norm(xi[3:]) < 2.0
    # the same detections in this process
    dets = detect_boards([tmp_path / s.image for s in found.stations[:2]], truth.target, SIZE, workers=1)
    assert all(d.ok for d in dets)


def test_board_never_found_exits_3_and_one_missing_is_named(tmp_path, capsys):
    ds, truth = simulate_board(seed=22, board=Checkerboard(8, 6, 0.03), n_stations=5, image_size=SIZE)
    write_board_simulation(tmp_path, ds, truth, images=True)
    blank = np.full((SIZE[1], SIZE[0]), 128, np.uint8)
    cv2.imwrite(str(tmp_path / "images" / "s003.png"), blank)
    assert cli.main(["detect", str(tmp_path / "dataset.yaml"), "-o", str(tmp_path / "f.yaml"), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "found the checkerboard in 4 of 5 images" in out
    assert "skipped s003: board not found in images/s003.png: board not found" in out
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
