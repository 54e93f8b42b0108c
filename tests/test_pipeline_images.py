"""From images to calibration: rendered captures with ground truth, and bad images."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from fg_handeye import cli
from fg_handeye.solve.pipeline import Options, calibrate, detect_dataset
from fg_handeye.io.dataset import load_dataset
from fg_handeye.core.geometry import pose_error
from fg_handeye.sim.point import ImageOptions, simulate, write_simulation

ROOT = Path(__file__).resolve().parents[1]


def _capture(tmp_path, seed, setup="eye_in_hand", **kw):
    ds, truth = simulate(setup=setup, seed=seed, n_translations=10, n_rotations=10, sigma_px=0.0,
                         image_size=(640, 480))
    write_simulation(tmp_path, ds, truth, images=ImageOptions(**kw))
    return load_dataset(tmp_path / "dataset.yaml"), truth


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_rendered_capture_calibrates_within_its_covariance(tmp_path, setup):
    nees = []
    for seed in range(4):
        ds, truth = _capture(tmp_path / str(seed), seed, setup)
        cal = calibrate(ds, Options(workers=1))
        assert cal.n_used == len(ds.stations)
        det = np.array([s.uv_px for s in detect_dataset(ds, workers=1)[0].stations])
        assert np.sqrt(np.mean((det - truth.uv_true_px) ** 2)) < 0.1      # detection error [px]
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        nees.append(xi @ np.linalg.solve(cal.cov_m_T_camera, xi))
    assert np.mean(nees) < 15    # 8 draws of chi2(6) average 6 (std 1.2); the benchmark has the band


def test_bad_images_are_named_and_the_rest_calibrates(tmp_path, capsys):
    ds, _ = _capture(tmp_path, 5)
    img = tmp_path / "images"
    (img / "s001.png").write_text("not an image")                       # not an image
    (img / "s002.png").write_bytes(b"")                                 # empty
    (img / "s012.png").unlink()                                         # missing
    import cv2
    cv2.imwrite(str(img / "s013.png"), np.full((100, 120), 128, np.uint8))  # wrong size
    cv2.imwrite(str(img / "s014.png"), np.full((480, 640), 128, np.uint8))  # no marker
    code = cli.main(["calibrate", str(tmp_path / "dataset.yaml"), "-o", str(tmp_path / "r.yaml"), "--workers", "2"])
    out, err = capsys.readouterr()
    assert code == 0, err
    doc = yaml.safe_load((tmp_path / "r.yaml").read_text())
    notes = {s["id"]: s.get("note", "") for s in doc["residuals"]["stations"] if not s["used"] and not s["outlier"]}
    broken = {"s001", "s002", "s012", "s013", "s014"}
    assert set(notes) >= broken
    for sid in set(notes) - broken:  # a rendered marker that runs off the image is skipped too
        assert "no marker" in notes[sid] or "cut" in notes[sid]
    assert sum(s["used"] for s in doc["residuals"]["stations"]) >= 14
    assert "unreadable image" in notes["s001"] and "s001.png" in notes["s001"]
    assert "s002.png" in notes["s002"] and "s012.png" in notes["s012"]
    assert "wrong image size 120x100, expected 640x480" in notes["s013"]
    assert "no marker" in notes["s014"]
    for sid in notes:
        assert f"skipped {sid}" in out and sid in err


def test_marker_id_that_never_appears(tmp_path, capsys):
    _capture(tmp_path, 6)
    p = tmp_path / "dataset.yaml"
    doc = yaml.safe_load(p.read_text())
    doc["marker"]["id"] = 7
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    code = cli.main(["calibrate", str(p)])
    err = capsys.readouterr().err
    assert code == 3, err
    assert "marker not found" in err and "no marker with id 7" in err
    assert err.strip().splitlines()[-1].startswith("fg-handeye: error:")


def test_detect_command_writes_pixels_and_status(tmp_path, capsys):
    _capture(tmp_path / "cap", 7)
    out = tmp_path / "out" / "detected.yaml"
    out.parent.mkdir()
    assert cli.main(["detect", str(tmp_path / "cap/dataset.yaml"), "-o", str(out)]) == 0
    ds = load_dataset(out)
    assert all(s.uv_px is not None for s in ds.stations)
    doc = yaml.safe_load(out.read_text())
    assert all(st["detection"]["status"] == "ok" for st in doc["stations"])
    assert (out.parent / doc["stations"][0]["image"]).is_file()      # paths rewritten
    assert cli.main(["calibrate", str(out)]) == 0
    capsys.readouterr()


def test_dot_marker_end_to_end(tmp_path):
    from fg_handeye.io.dataset import Marker
    ds, truth = _capture(tmp_path, 8, marker=Marker(type="dot", polarity="dark"), marker_px=30)
    cal = calibrate(ds, Options(workers=1))
    rot, _ = np.linalg.norm(pose_error(cal.m_T_camera, truth.m_T_camera)[:3]), 0
    assert cal.n_used == len(ds.stations) and rot < np.radians(2)
