"""The "one image and one pose file per station" folder: layouts, units, order, errors, the real UR5 capture."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fg_handeye import cli
from fg_handeye.io.dataset import load_dataset
from fg_handeye.errors import InvalidInputError
from fg_handeye.io.folder_import import image_size, import_folder, natural_key, read_pose
from fg_handeye.core.geometry import exp_so3, make_T, matrix_to_quat_xyzw
from fg_handeye.core.target import Checkerboard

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
    from fg_handeye.core.geometry import pose_error
    from fg_handeye.core.geometry import quat_xyzw_to_matrix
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


# --------------------------------------------------------------------------- the other layouts (issue 19)

KUKA = ROOT / ".." / "shared" / "datasets" / "kuka_checkerboard_rwhe"
BOARD = Checkerboard(11, 9, 0.0424)


def _poses(n=5, seed=1):
    rng = np.random.default_rng(seed)
    return [make_T(exp_so3(rng.normal(size=3)), [0.5 + 0.01 * i, -0.1, 0.7]) for i in range(n)]


def _images(folder, names, size=(64, 48)):
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        cv2.imwrite(str(folder / name), np.zeros((size[1], size[0]), np.uint8))


def _row16(T, colmajor=False):
    return "\t".join(f"{x:.12g}" for x in (T.T if colmajor else T).reshape(-1))


@pytest.mark.parametrize("colmajor", [False, True])
def test_pose_list_pairs_lines_with_images_in_name_order(tmp_path, colmajor):
    Ts = _poses(12)
    names = [f"im_{i + 1}.png" for i in range(12)]          # im_2 before im_10 in natural order
    _images(tmp_path, names[::-1])
    (tmp_path / "poses.txt").write_text("# one pose a line\n\n" + "\n".join(_row16(T, colmajor) for T in Ts) + "\n")
    layout = "matrix16_colmajor" if colmajor else "matrix16"
    res = import_folder(tmp_path, setup="eye_in_hand", target=BOARD, output=tmp_path / "d.yaml", layout="pose-list",
                        poses="poses.txt", image_glob="*.png", pose_layout=layout)
    assert [s.id for s in res.dataset.stations] == [f"im_{i + 1}" for i in range(12)]
    for s, T in zip(res.dataset.stations, Ts):
        np.testing.assert_allclose(s.base_T_flange, T, atol=1e-9)
    # lexical order pairs line 2 with im_10: a different, and wrong here, pairing (the option is honoured)
    lex = import_folder(tmp_path, setup="eye_in_hand", target=BOARD, output=tmp_path / "d.yaml", layout="pose-list",
                        poses=tmp_path / "poses.txt", image_glob="*.png", pose_layout=layout, order="lexical")
    assert [s.id for s in lex.dataset.stations][:3] == ["im_1", "im_10", "im_11"]
    np.testing.assert_allclose(lex.dataset.stations[1].base_T_flange, Ts[1], atol=1e-9)


def test_csv_and_station_folders_read_the_same_poses(tmp_path):
    Ts = _poses(5)
    names = [f"s{i}.png" for i in range(5)]
    _images(tmp_path / "csv", names)
    rows = ["image;x;y;z;qx;qy;qz;qw"] + [";".join([n, *(f"{v:.12g}" for v in T[:3, 3] * 1e3),
                                                  *(f"{v:.12g}" for v in matrix_to_quat_xyzw(T[:3, :3]))])
                                         for n, T in zip(names[::-1], Ts[::-1])]
    (tmp_path / "csv" / "poses.csv").write_text("\n".join(rows) + "\n")
    res = import_folder(tmp_path / "csv", setup="eye_in_hand", target=BOARD, output=tmp_path / "c.yaml",
                        layout="csv", poses="poses.csv", pose_unit="mm", image_glob="*.png")
    assert [s.id for s in res.dataset.stations] == [f"s{i}" for i in range(5)]
    by_file = import_folder(tmp_path / "csv", setup="eye_in_hand", target=BOARD, output=tmp_path / "c.yaml",
                            layout="csv", poses="poses.csv", pose_unit="mm", order="file")
    assert [s.id for s in by_file.dataset.stations] == [f"s{i}" for i in range(5)][::-1]
    # named pose columns in another order than the header's: wxyz read from a qxyzw header
    cols = import_folder(tmp_path / "csv", setup="eye_in_hand", target=BOARD, output=tmp_path / "c.yaml",
                         layout="csv", poses="poses.csv", pose_unit="mm", pose_layout="xyz_qwxyz",
                         pose_columns=["x", "y", "z", "qw", "qx", "qy", "qz"])
    for a, b, T in zip(res.dataset.stations, cols.dataset.stations, Ts):
        np.testing.assert_allclose(a.base_T_flange, T, atol=1e-9)
        np.testing.assert_allclose(b.base_T_flange, T, atol=1e-9)
    for i, T in enumerate(Ts):
        d = tmp_path / "st" / f"station_{i}"
        _images(d, ["view.png"])
        value = T.T.tolist() if i % 2 else T.T.reshape(-1).tolist()          # nested and flat, column-major
        (d / "meta.json").write_text(json.dumps({"robot": {"base_T_flange": value}, "note": "x"}))
    (tmp_path / "st" / "empty").mkdir()
    _images(tmp_path / "st" / "no_pose", ["view.png"])
    res = import_folder(tmp_path / "st", setup="eye_to_hand", target=BOARD, output=tmp_path / "s.yaml",
                        layout="station-folders", image_glob="*.png", pose_key="robot.base_T_flange",
                        pose_layout="matrix16_colmajor")
    assert [s.id for s in res.dataset.stations] == [f"station_{i}" for i in range(5)]
    assert res.skipped == {"empty": "no image matching '*.png' in empty/",
                           "no_pose": "no pose file matching '*.json' in no_pose/"}
    for s, T in zip(res.dataset.stations, Ts):
        np.testing.assert_allclose(s.base_T_flange, T, atol=1e-9)


def _err(fn, match):
    with pytest.raises(InvalidInputError, match=match) as e:
        fn()
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("text, match", [
    ("1 2 3 4 5 6 7 8 9 10 11 12 13 14 15\n", "poses.txt: line 1: pose: expected 16 finite numbers \\(matrix16\\), got 15"),
    ("\n# c\n1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n1 0 0 0 0 1 0 0 0 0 1 oops 0 0 0 1\n",
     "poses.txt: line 4: pose: 'oops' is not a number"),
    ("1 0 0 0 0 1 0 0 0 0 1 0 0.5 0.1 0.2 1\n", "poses.txt: line 1: pose: the 4x4 matrix's last row is .*matrix16_colmajor"),
    ("# nothing\n\n", "poses.txt: no pose lines"),
    ("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n" * 2, "poses.txt: 2 pose lines for 3 images matching '\\*.png' \\(a.png ... c.png\\)"),
])
def test_pose_list_errors_name_the_file_and_line(tmp_path, text, match):
    _images(tmp_path, ["a.png", "b.png", "c.png"])
    (tmp_path / "poses.txt").write_text(text)
    _err(lambda: import_folder(tmp_path, setup="eye_in_hand", target=BOARD, output=tmp_path / "d.yaml",
                               layout="pose-list", poses="poses.txt", image_glob="*.png", pose_layout="matrix16"),
         match)


def test_layout_and_order_errors(tmp_path):
    _images(tmp_path, ["a.png"])
    kw = dict(setup="eye_in_hand", target=BOARD, output=tmp_path / "d.yaml", image_glob="*.png")
    _err(lambda: import_folder(tmp_path, layout="pose-list", **kw), "--poses: missing: the pose-list layout")
    _err(lambda: import_folder(tmp_path, layout="csv", **kw), "--poses: missing: the csv layout")
    _err(lambda: import_folder(tmp_path, layout="pose-list", poses="p.txt", order="file", **kw),
         "--order file: only the csv layout")
    _err(lambda: import_folder(tmp_path, layout="pose-list", poses="p.txt", **kw), "p.txt: no such pose list")
    _err(lambda: import_folder(tmp_path, layout="mixed", **kw), "--layout: expected one of per-image, pose-list")
    _err(lambda: import_folder(tmp_path, order="random", **kw), "--order: expected one of natural, lexical, file")
    _err(lambda: import_folder(tmp_path, layout="station-folders", **kw), "--pose-key: missing")
    _err(lambda: import_folder(tmp_path, layout="station-folders", pose_key="pose", **kw), "no sub-folders")
    _err(lambda: import_folder(tmp_path, layout="pose-list", poses="p.txt", pose_layout="matrix12", **kw),
         "--pose-layout: expected one of")


HEADER = "image,x,y,z,qx,qy,qz,qw"
ROW = "a.png,0.5,0.1,0.7,0,0,0,1"


@pytest.mark.parametrize("lines, kw, match", [
    ([], {}, "poses.csv: empty"),
    ([HEADER], {}, "poses.csv: a header but no rows"),
    (["file,x,y,z,qx,qy,qz,qw", ROW], {}, "poses.csv: line 1: no column 'image' in the header .*--image-column"),
    (["image,x,x,z,qx,qy,qz,qw", ROW], {}, "poses.csv: line 1: column 'x' named twice"),
    ([HEADER, ROW], {"pose_columns": ["x", "y", "z", "q1", "qy", "qz", "qw"]}, "line 1: no column 'q1'"),
    (["image,x,y,z,qx,qy,qz,qw,extra", ROW + ",1"], {}, "line 1: 8 pose columns .* but xyz_qxyzw has 7"),
    ([HEADER, ROW, "b.png,0.5,0.1,0.7,0,0,1"], {}, "poses.csv: line 3: 7 fields, the header has 8"),
    ([HEADER, ",0.5,0.1,0.7,0,0,0,1"], {}, "line 2: column image: empty"),
    ([HEADER, "a.png,0.5,0.1,zero,0,0,0,1"], {}, "poses.csv: line 2: column z: 'zero' is not a number"),
    ([HEADER, "a.png,0.5,0.1,0.7,0,0,0,2"], {}, "poses.csv: line 2: pose: quaternion norm 2"),
    ([HEADER, "# a comment", "c.png,0.5,0.1,0.7,0,0,0,1"], {}, "poses.csv: line 3: column image: no image 'c.png'"),
    ([HEADER, ROW, "b.png,0.5,0.1,0.7,0,0,0,1", ROW], {}, "poses.csv: line 4: .*'a.png' is also on line 2"),
])
def test_csv_errors_name_the_file_line_and_column(tmp_path, lines, kw, match):
    _images(tmp_path, ["a.png", "b.png"])
    (tmp_path / "poses.csv").write_text("\n".join(lines) + ("\n" if lines else ""))
    _err(lambda: import_folder(tmp_path, setup="eye_in_hand", target=BOARD, output=tmp_path / "d.yaml",
                               layout="csv", poses="poses.csv", **kw), match)


EYE = np.eye(4).tolist()
GOOD = {"matrix16": EYE, "xyz_qxyzw": [0.5, 0.1, 0.7, 0, 0, 0, 1], "xyz_qwxyz": [0.5, 0.1, 0.7, 1, 0, 0, 0]}


@pytest.mark.parametrize("doc, layout, match", [
    ("{not json", "matrix16", "invalid JSON: line 1"),
    ({"robot": {"tcp": EYE}}, "matrix16", "key 'robot.pose': missing \\(has: tcp\\); --pose-key"),
    ({"pose": EYE}, "matrix16", "key 'robot': missing \\(has: pose\\)"),
    ({"robot": EYE}, "matrix16", "key 'robot.pose': missing \\(has: list\\)"),
    ({"robot": {"pose": "identity"}}, "matrix16", "key 'robot.pose': expected a list of 16 numbers"),
    ({"robot": {"pose": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, None], [0, 0, 0, 1]]}}, "matrix16",
     "key 'robot.pose': expected a list of numbers \\(matrix16\\), found 'None'"),
    ({"robot": {"pose": [[1, 0, 0, 0, 0, 1, 0, 0], [0, 0, 1, 0, 0, 0, 0, 1], [], []]}}, "matrix16",
     "key 'robot.pose': a nested 4 x 4 needs 4 lists of 4 numbers"),
    ({"robot": {"pose": [0.5, 0.1, 0.7, 0, 0, 0, 1]}}, "matrix16",
     "key 'robot.pose': pose: expected 16 finite numbers \\(matrix16\\), got 7"),
    ({"robot": {"pose": EYE}}, "xyz_qxyzw", "key 'robot.pose': pose: expected 7 finite numbers \\(xyz_qxyzw\\), got 16"),
    ({"robot": {"pose": [0.5, 0.1, 0.7, 0, 0, 0, 0]}}, "xyz_qwxyz", "key 'robot.pose': pose: quaternion norm 0"),
])
def test_station_folder_errors_name_the_file_and_key(tmp_path, doc, layout, match):
    for name in ("st1", "st2"):
        _images(tmp_path / name, ["img.png"])
        (tmp_path / name / "pose.json").write_text(json.dumps({"robot": {"pose": GOOD[layout]}}))
    kw = dict(setup="eye_in_hand", target=BOARD, output=tmp_path / "d.yaml", layout="station-folders",
              image_glob="*.png", pose_key="robot.pose", pose_layout=layout)
    assert len(import_folder(tmp_path, **kw).dataset.stations) == 2
    (tmp_path / "st2" / "pose.json").write_text(doc if isinstance(doc, str) else json.dumps(doc))
    _err(lambda: import_folder(tmp_path, **kw), "st2/pose.json: " + match)


def test_station_folder_with_two_images_or_no_station(tmp_path):
    _images(tmp_path / "a", ["1.png", "2.png"])
    (tmp_path / "a" / "p.json").write_text(json.dumps({"pose": EYE}))
    kw = dict(setup="eye_in_hand", target=BOARD, output=tmp_path / "d.yaml", layout="station-folders",
              image_glob="*.png", pose_key="pose", pose_layout="matrix16")
    _err(lambda: import_folder(tmp_path, **kw), "a: 2 files match '\\*.png' \\(1.png, 2.png, ...\\); one image")
    (tmp_path / "a" / "2.png").unlink()
    (tmp_path / "a" / "p.json").unlink()
    _err(lambda: import_folder(tmp_path, **kw), "none of the 1 sub-folders holds both")


def test_cli_layouts_exit_2_with_one_line(tmp_path, capsys):
    _images(tmp_path, ["a.png", "b.png"])
    (tmp_path / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n1 0 0 0 0 1 0 0 0 0 1 0 0 0 0\n")
    base = ["import-folder", str(tmp_path), "-o", str(tmp_path / "d.yaml"), "--setup", "eye_in_hand",
            "--target", "checkerboard", "--cols", "11", "--rows", "9", "--square", "0.0424", "--image-glob", "*.png"]
    code = cli.main(base + ["--layout", "pose-list", "--poses", "poses.txt", "--pose-layout", "matrix16"])
    err = capsys.readouterr().err
    assert code == 2 and "poses.txt: line 2: pose: expected 16 finite numbers (matrix16), got 15" in err
    assert "Traceback" not in err and not (tmp_path / "d.yaml").exists()
    (tmp_path / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n1 0 0 0.1 0 1 0 0 0 0 1 0 0 0 0 1\n")
    assert cli.main(base + ["--layout", "pose-list", "--poses", "poses.txt", "--pose-layout", "matrix16"]) == 0
    text = (tmp_path / "d.yaml").read_text()
    assert "pixel" not in text          # a board dataset: no null pixel (which would skip the station)
    ds = load_dataset(tmp_path / "d.yaml")
    assert [s.id for s in ds.stations] == ["a", "b"] and ds.stations[1].base_T_flange[0, 3] == pytest.approx(0.1)


@pytest.mark.skipif(not (KUKA / "RobotPosesVec.txt").is_file(), reason=f"the real KUKA capture is not at {KUKA}")
def test_real_kuka_pose_list(tmp_path):
    res = import_folder(KUKA / "images", setup="eye_in_hand", target=Checkerboard(24, 17, 0.015),
                        output=tmp_path / "k.yaml", layout="pose-list", poses=KUKA / "RobotPosesVec.txt",
                        image_glob="*.png", pose_layout="matrix16")
    assert [s.id for s in res.dataset.stations] == [f"im_{i:02d}" for i in range(1, 29)]
    assert res.dataset.image_size == (1920, 1200)
    first = np.array([float(v) for v in (KUKA / "RobotPosesVec.txt").read_text().splitlines()[0].split()])
    np.testing.assert_allclose(res.dataset.stations[0].base_T_flange, first.reshape(4, 4), atol=1e-6)
    # the same file read column-major: its last row holds the translation, named with line 1
    with pytest.raises(InvalidInputError, match="RobotPosesVec.txt: line 1: pose: the 4x4 matrix's last row"):
        import_folder(KUKA / "images", setup="eye_in_hand", target=Checkerboard(24, 17, 0.015),
                      output=tmp_path / "k.yaml", layout="pose-list", poses=KUKA / "RobotPosesVec.txt",
                      image_glob="*.png", pose_layout="matrix16_colmajor")
