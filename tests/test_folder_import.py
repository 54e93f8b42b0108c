"""The "one image and one pose file per station" folder: layouts, units, order, errors, the real UR5 capture."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fg_handeye import cli
from fg_handeye.dataset import load_dataset
from fg_handeye.errors import InvalidInputError
from fg_handeye.folder_import import image_size, import_folder, natural_key, read_pose
from fg_handeye.geometry import exp_so3, make_T, matrix_to_quat_xyzw
from fg_handeye.target import Checkerboard

ROOT = Path(__file__).resolve().parents[1]
UR5 = ROOT / ".." / "shared" / "datasets" / "ur5_checkerboard_chjohnkim"
# the author's result (SOURCE.txt, hand2eye_transform.yaml, ViSP): effector_camera = flange_T_camera
AUTHOR_T = np.array([0.336266, -0.464124, 0.025891])
AUTHOR_Q_XYZW = np.array([-0.513082, 0.495940, 0.497788, 0.492948])

cv2 = pytest.importorskip("cv2")


def _pose_text(T, layout, unit="m"):
    t = T[:3, 3] * (1e3 if unit == "mm" else 1.0)
    q = matrix_to_quat_xyzw(T[:3, :3])
    if layout == "xyz_qxyzw":
        v = [*t, *q]
    elif layout == "xyz_qwxyz":
        v = [*t, q[3], *q[:3]]
    elif layout == "xyz_rpy":
        R = T[:3, :3]
        yaw, pitch, roll = math.atan2(R[1, 0], R[0, 0]), -math.asin(R[2, 0]), math.atan2(R[2, 1], R[2, 2])
        v = [*t, roll, pitch, yaw]
    elif layout == "xyz_rotvec":
        v = [*t, *cv2.Rodrigues(T[:3, :3])[0].ravel()]
    else:
        M = T.copy()
        M[:3, 3] = t
        return "\n".join(" ".join(f"{x:.12g}" for x in row) for row in M) + "\n"
    return ", ".join(f"{x:.12g}" for x in v) + "\n"


@pytest.mark.parametrize("layout", ["xyz_qxyzw", "xyz_qwxyz", "xyz_rpy", "xyz_rotvec", "matrix16"])
@pytest.mark.parametrize("unit", ["m", "mm"])
def test_every_layout_reads_the_same_pose(tmp_path, layout, unit):
    T = make_T(exp_so3([0.4, -1.1, 0.7]), [0.61, -0.12, 0.43])
    p = tmp_path / "p.txt"
    p.write_text("# robot pose\n" + _pose_text(T, layout, unit))
    np.testing.assert_allclose(read_pose(p, layout, unit), T, atol=1e-9)


@pytest.mark.parametrize("text, layout, match", [
    ("1, 2, 3, 0, 0, 0", "xyz_qxyzw", "expected 7 finite numbers"),
    ("1, 2, 3, 0, 0, 0, 2", "xyz_qxyzw", "quaternion norm 2"),
    ("1, 2, x, 0, 0, 0, 1", "xyz_qxyzw", "'x' is not a number"),
    (" ".join(["1"] * 16), "matrix16", "last row is \\[1, 1, 1, 1\\], expected 0 0 0 1 \\(is it column-major"),
    (" ".join(["2", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1"]), "matrix16",
     "not a rigid transform"),
    ("1 2 3 0 0 0 1", "xyz_euler", "--pose-layout: expected one of"),
])
def test_bad_pose_files_name_the_file(tmp_path, text, layout, match):
    p = tmp_path / "bad_robot_pose.txt"
    p.write_text(text)
    with pytest.raises(InvalidInputError, match=match):
        read_pose(p, layout)


def test_natural_order_and_image_sizes(tmp_path):
    assert sorted(["10", "2", "1", "s10", "s9"], key=natural_key) == ["1", "2", "10", "s9", "s10"]
    img = np.zeros((37, 53), np.uint8)
    for ext in ("png", "jpg"):
        cv2.imwrite(str(tmp_path / f"a.{ext}"), img)
        assert image_size(tmp_path / f"a.{ext}") == (53, 37)
    (tmp_path / "x.jpg").write_bytes(b"not an image")
    with pytest.raises(InvalidInputError, match="not a PNG or JPEG"):
        image_size(tmp_path / "x.jpg")


def _folder(tmp_path, n=12, size=(64, 48)):
    rng = np.random.default_rng(0)
    for i in range(n):
        cv2.imwrite(str(tmp_path / f"{i}.jpg"), np.zeros((size[1], size[0]), np.uint8))
        T = make_T(exp_so3(rng.normal(size=3)), [0.5 + 0.01 * i, 0.1, 0.8])
        (tmp_path / f"{i}_robot_pose.txt").write_text(_pose_text(T, "xyz_qxyzw", "mm"))


def test_import_folder_orders_skips_and_names(tmp_path, capsys):
    _folder(tmp_path)
    (tmp_path / "5_robot_pose.txt").unlink()
    out = tmp_path / "sub"
    out.mkdir()
    res = import_folder(tmp_path, setup="eye_in_hand", target=Checkerboard(11, 9, 0.0424), output=out / "d.yaml",
                        pose_unit="mm")
    ids = [s.id for s in res.dataset.stations]
    assert ids == [str(i) for i in range(12) if i != 5]
    assert res.skipped == {"5": "no pose file 5_robot_pose.txt beside 5.jpg"}
    assert res.dataset.image_size == (64, 48) and res.dataset.stations[0].image == "../0.jpg"
    np.testing.assert_allclose(res.dataset.stations[1].base_T_flange[:3, 3], [0.51, 0.1, 0.8], atol=1e-12)
    # through the CLI: metres labelled as such would reach 800 m: refused with advice
    code = cli.main(["import-folder", str(tmp_path), "-o", str(out / "d.yaml"), "--setup", "eye_in_hand",
                     "--target", "checkerboard", "--cols", "11", "--rows", "9", "--square", "0.0424"])
    err = capsys.readouterr().err
    assert code == 2 and "looks like millimetres: use --pose-unit mm" in err
    assert cli.main(["import-folder", str(tmp_path), "-o", str(out / "d.yaml"), "--setup", "eye_in_hand",
                     "--target", "checkerboard", "--cols", "11", "--rows", "9", "--square", "0.0424",
                     "--pose-unit", "mm"]) == 0
    assert "skipped 5: no pose file 5_robot_pose.txt beside 5.jpg" in capsys.readouterr().out
    ds = load_dataset(out / "d.yaml")
    assert ds.target == Checkerboard(11, 9, 0.0424) and len(ds.stations) == 11
    # calibrate finds the board in the images (these blank 64 x 48 ones have none): one line, exit 3
    code = cli.main(["calibrate", str(out / "d.yaml"), "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 3 and "was found in none of the 11 images" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("args, match", [
    (["--square", "0"], "import-folder: field target.square: expected a positive size, got 0"),
    (["--square", "-0.02"], "field target.square: expected a positive size"),
    (["--square", "0.02", "--image-glob", "*.png"], "no image matches '\\*.png'"),
    (["--square", "0.02", "--pose-suffix", "_pose.txt"], "none of the 12 images has a pose file"),
])
def test_import_folder_bad_arguments_exit_2(tmp_path, capsys, args, match):
    _folder(tmp_path)
    code = cli.main(["import-folder", str(tmp_path), "-o", str(tmp_path / "d.yaml"), "--setup", "eye_in_hand",
                     "--target", "checkerboard", "--cols", "11", "--rows", "9", "--pose-unit", "mm", *args])
    err = capsys.readouterr().err
    assert code == 2 and __import__("re").search(match, err), err
    assert not (tmp_path / "d.yaml").exists()


@pytest.mark.skipif(not (UR5 / "sample_data").is_dir(), reason=f"the real UR5 capture is not at {UR5}")
def test_real_ur5_capture_converts_and_detects(tmp_path, capsys):
    out = tmp_path / "ur5.yaml"
    code = cli.main(["import-folder", str(UR5 / "sample_data"), "-o", str(out), "--setup", "eye_in_hand",
                     "--target", "checkerboard", "--cols", "11", "--rows", "9", "--square", "0.0424",
                     "--pose-layout", "xyz_qxyzw", "--pose-unit", "m", "--detect"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "found the checkerboard in 20 of 20 images" in text and "skipped" not in text
    ds = load_dataset(out)
    assert [s.id for s in ds.stations] == [str(i) for i in range(20)]
    assert all(len(s.corners) == 99 for s in ds.stations) and ds.image_size == (1440, 1080)
    from fg_handeye.geometry import pose_error
    from fg_handeye.geometry import quat_xyzw_to_matrix
    from fg_handeye.vision.opencv_handeye import opencv_methods, pose_spread, target_in_world

    run = opencv_methods(ds)
    assert run.inputs.camera.rms_px < 0.3  # measured 0.17 px
    author = make_T(quat_xyzw_to_matrix(AUTHOR_Q_XYZW), AUTHOR_T)
    for name in ("TSAI", "PARK", "HORAUD", "DANIILIDIS"):
        rot_deg, tra_mm = pose_spread(target_in_world(run.inputs, run.results[name].m_T_camera))
        # consistent corners: the board stays put in the base to a quarter degree and a few mm
        # (measured 0.24 deg, 3.3-3.4 mm); one station in the wrong order would give degrees
        assert rot_deg < 0.35 and tra_mm < 5.0, (name, rot_deg, tra_mm)
        # the author's ViSP result: measured 0.14-0.30 deg and 2.7-3.2 mm away
        xi = pose_error(run.results[name].m_T_camera, author)
        assert np.degrees(np.linalg.norm(xi[:3])) < 0.4 and np.linalg.norm(run.results[name].m_T_camera[:3, 3]
                                                                              - AUTHOR_T) < 0.005, name
