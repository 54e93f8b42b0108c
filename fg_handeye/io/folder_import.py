"""A capture folder to a dataset v1 (no cv2): the layouts real captures come in.

Four layouts (``layout``; all poses ``base_T_flange``, the flange's pose in the robot base):

- ``per-image`` (the UR5 sample: ``0.jpg`` + ``0_robot_pose.txt``, ...): every image matching
  ``image_glob`` is a station named by its file stem, its pose read from
  ``<stem><pose_suffix>`` beside it; an image without one is skipped and named.
- ``pose-list`` (the KUKA capture's ``RobotPosesVec.txt``): one file, one pose a line, line k
  the k-th image matching ``image_glob`` in ``order``; as many lines as images, else an error.
- ``csv``: a table with a header row; the ``image_column`` names each row's image (relative
  to the folder), the pose is the ``pose_columns`` (default: every other column, in the
  header's order).
- ``station-folders``: one sub-folder per station (named by it) holding one image matching
  ``image_glob`` and one JSON file matching ``pose_file`` whose ``pose_key`` (dotted for a
  nested key: ``robot.base_T_flange``) gives the pose as a list (a 4 x 4 may be nested); a
  sub-folder without an image or a JSON file is skipped and named.

A pose is numbers (comma-, space- or tab-separated in a text file; ``#`` starts a comment) in
one of the pose layouts:

- ``xyz_qxyzw``: x y z qx qy qz qw (ROS / scipy order);
- ``xyz_qwxyz``: x y z qw qx qy qz (Eigen / gtsam / ABB order);
- ``xyz_rpy``: x y z roll pitch yaw [rad], ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (ROS fixed axes);
- ``xyz_rotvec``: x y z rx ry rz, a rotation vector [rad] (a Universal Robots TCP pose);
- ``matrix16``: the 4 x 4 matrix, row by row (row-major; last row 0 0 0 1);
- ``matrix16_colmajor``: the 4 x 4 matrix, column by column (Eigen's and MATLAB's memory order).

``order`` sorts the stations (and, for ``pose-list``, pairs lines with images): ``natural``
(digit runs as numbers, ``im_2`` before ``im_10``), ``lexical`` (plain string order, MATLAB's
``dir``), or ``file`` (``csv`` only: the rows' order).  Translations are in ``pose_unit`` (m or
mm); the dataset is written in metres, with the ``target`` section and an ``image`` per station
(relative to the dataset file).  Every input that does not fit is an :class:`InvalidInputError`
whose one line names the file and the line, column or key.  The board's corners are found
afterwards (``fg-handeye detect``, or ``import-folder --detect``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .dataset import Dataset, Setup, Station
from ..errors import InvalidInputError
from .files import read_bytes
from ..core.geometry import QUAT_NORM_TOL, exp_so3, make_T, project_to_so3, quat_xyzw_to_matrix

Array = NDArray[np.float64]

POSE_LAYOUTS = {"xyz_qxyzw": 7, "xyz_qwxyz": 7, "xyz_rpy": 6, "xyz_rotvec": 6, "matrix16": 16,
                "matrix16_colmajor": 16}
POSE_UNITS = {"m": 1.0, "mm": 1e-3}
LAYOUTS = ("per-image", "pose-list", "csv", "station-folders")
ORDERS = ("natural", "lexical", "file")
#: a matrix rotation block this far from orthonormal (max |R^T R - I|) is an input error
ROTATION_TOL = 1e-3
#: a translation this far from the base [m] looks like millimetres labelled as metres
MAX_REACH_M = 20.0


@dataclass(frozen=True, kw_only=True)
class ImportResult:
    """The dataset built from a folder, and the images (or station folders) that gave no station, with why."""

    dataset: Dataset
    skipped: dict[str, str]


def natural_key(name: str) -> tuple:
    """Sort key: digit runs compare as numbers (``s2`` before ``s10``)."""
    return tuple((0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", name) if t)


def _sort_key(order: str):  # noqa: ANN202
    return natural_key if order == "natural" else (lambda name: name)


def _check_options(layout: str, unit: str) -> None:
    if layout not in POSE_LAYOUTS:
        raise InvalidInputError(f"--pose-layout: expected one of {', '.join(POSE_LAYOUTS)}, got {layout!r}")
    if unit not in POSE_UNITS:
        raise InvalidInputError(f"--pose-unit: expected m or mm, got {unit!r}")


def pose_from_numbers(v: Any, layout: str, unit: str, where: str) -> Array:
    """``base_T_flange`` (4, 4) [m] from a pose's numbers in ``layout`` (module docstring).

    ``where`` starts every error message: the file and the line, column or key, e.g.
    ``"RobotPosesVec.txt: line 3"``.

    Raises
    ------
    InvalidInputError
        Not the layout's count of finite numbers, a quaternion whose norm is off by more than
        1e-3, a matrix that is not a rigid transform.
    """
    _check_options(layout, unit)
    v = np.asarray(v, dtype=np.float64).reshape(-1)
    n = POSE_LAYOUTS[layout]
    if len(v) != n or not np.isfinite(v).all():
        raise InvalidInputError(f"{where}: pose: expected {n} finite numbers ({layout}), got {len(v)}"
                                + ("" if np.isfinite(v).all() else " with a non-finite one"))
    scale = POSE_UNITS[unit]
    if layout in ("matrix16", "matrix16_colmajor"):
        T = v.reshape(4, 4) if layout == "matrix16" else v.reshape(4, 4).T
        R = T[:3, :3]
        if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
            other = "matrix16_colmajor" if layout == "matrix16" else "matrix16"
            raise InvalidInputError(f"{where}: pose: the 4x4 matrix's last row is "
                                    f"[{', '.join(f'{x:.6g}' for x in T[3])}], expected 0 0 0 1 (is it "
                                    f"{'column' if other == 'matrix16_colmajor' else 'row'}-major? "
                                    f"--pose-layout {other})")
        if np.abs(R.T @ R - np.eye(3)).max() > ROTATION_TOL or np.linalg.det(R) < 0:
            raise InvalidInputError(f"{where}: pose: the 4x4 matrix is not a rigid transform (rotation block "
                                    f"not orthonormal within {ROTATION_TOL:g}, or a reflection)")
        return make_T(project_to_so3(R), T[:3, 3] * scale)
    t = v[:3] * scale
    if layout in ("xyz_qxyzw", "xyz_qwxyz"):
        quat_xyzw = v[3:7] if layout == "xyz_qxyzw" else v[[4, 5, 6, 3]]  # wxyz -> xyzw
        norm = float(np.linalg.norm(quat_xyzw))
        if abs(norm - 1.0) > QUAT_NORM_TOL:
            raise InvalidInputError(f"{where}: pose: quaternion norm {norm:.6g}, expected 1 (is the layout "
                                    f"{layout} right?)")
        return make_T(quat_xyzw_to_matrix(quat_xyzw), t)
    if layout == "xyz_rpy":
        roll, pitch, yaw = v[3:6]
        return make_T(exp_so3([0, 0, yaw]) @ exp_so3([0, pitch, 0]) @ exp_so3([roll, 0, 0]), t)
    return make_T(exp_so3(v[3:6]), t)


def _text(path: str | os.PathLike, what: str) -> str:
    try:
        return read_bytes(path, what).decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InvalidInputError(f"{path}: not a text file") from None


def _numbers(text: str, where: str) -> Array:
    tokens = [t for t in re.split(r"[\s,;\[\]()]+", text) if t]
    out = []
    for t in tokens:
        try:
            out.append(float(t))
        except ValueError:
            raise InvalidInputError(f"{where}: pose: {t!r} is not a number") from None
    return np.array(out, dtype=np.float64)


def read_pose(path: str | os.PathLike, layout: str, unit: str = "m") -> Array:
    """``base_T_flange`` (4, 4) [m] from one pose file (``per-image``; module docstring).

    Raises
    ------
    InvalidInputError
        Unknown layout or unit, a missing file, and the errors of :func:`pose_from_numbers`.
    """
    _check_options(layout, unit)
    text = "\n".join(line.split("#", 1)[0] for line in _text(path, "pose file").splitlines())
    return pose_from_numbers(_numbers(text, str(path)), layout, unit, str(path))


def read_pose_list(path: str | os.PathLike, layout: str, unit: str = "m") -> list[tuple[int, Array]]:
    """Every pose of a one-pose-a-line file (``pose-list``), as ``(line number, base_T_flange)``;
    blank and comment (``#``) lines are skipped, the numbers are 1-based file lines."""
    _check_options(layout, unit)
    out = []
    for k, line in enumerate(_text(path, "pose list").splitlines(), start=1):
        line = line.split("#", 1)[0]
        if not line.strip():
            continue
        where = f"{path}: line {k}"
        out.append((k, pose_from_numbers(_numbers(line, where), layout, unit, where)))
    if not out:
        raise InvalidInputError(f"{path}: no pose lines (one pose a line, {POSE_LAYOUTS[layout]} numbers, {layout})")
    return out


def read_pose_csv(path: str | os.PathLike, layout: str, unit: str = "m", *, image_column: str = "image",
                  pose_columns: list[str] | None = None) -> list[tuple[int, str, Array]]:
    """Every row of a table with a header (``csv``) as ``(line number, image, base_T_flange)``.

    The delimiter is the header's: comma, semicolon or tab.  ``pose_columns`` name the pose's
    numbers in ``layout``'s order (default: every column but ``image_column``, in the header's
    order).  Blank lines and lines starting with ``#`` are skipped.
    """
    _check_options(layout, unit)
    text = _text(path, "CSV file")
    lines = [(k, line) for k, line in enumerate(text.splitlines(), start=1)
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise InvalidInputError(f"{path}: empty (expected a header row naming the columns, then one row per image)")
    k0, header_line = lines[0]
    delim = max((",", ";", "\t"), key=header_line.count)
    rows = list(csv.reader(io.StringIO("\n".join(line for _, line in lines)), delimiter=delim))
    header = [h.strip() for h in rows[0]]
    if image_column not in header:
        raise InvalidInputError(f"{path}: line {k0}: no column {image_column!r} in the header "
                                f"({', '.join(header)}); --image-column names the image column")
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise InvalidInputError(f"{path}: line {k0}: column {dup!r} named twice in the header")
    if pose_columns is None:
        pose_columns = [h for h in header if h != image_column]
    missing = [c for c in pose_columns if c not in header]
    if missing:
        raise InvalidInputError(f"{path}: line {k0}: no column {missing[0]!r} in the header ({', '.join(header)})")
    n = POSE_LAYOUTS[layout]
    if len(pose_columns) != n:
        raise InvalidInputError(f"{path}: line {k0}: {len(pose_columns)} pose columns ({', '.join(pose_columns)}), "
                                f"but {layout} has {n} numbers; --pose-columns names them")
    ci = header.index(image_column)
    cols = [header.index(c) for c in pose_columns]
    out = []
    for (k, _), row in zip(lines[1:], rows[1:]):
        if len(row) != len(header):
            raise InvalidInputError(f"{path}: line {k}: {len(row)} fields, the header has {len(header)}")
        image = row[ci].strip()
        if not image:
            raise InvalidInputError(f"{path}: line {k}: column {image_column}: empty (expected an image file name)")
        v = []
        for c in cols:
            try:
                v.append(float(row[c]))
            except ValueError:
                raise InvalidInputError(f"{path}: line {k}: column {header[c]}: {row[c].strip()!r} is not a "
                                        f"number") from None
        out.append((k, image, pose_from_numbers(v, layout, unit, f"{path}: line {k}")))
    if not out:
        raise InvalidInputError(f"{path}: a header but no rows (one row per image)")
    return out


def read_pose_json(path: str | os.PathLike, key: str, layout: str, unit: str = "m") -> Array:
    """``base_T_flange`` from the value at ``key`` (dotted: nested keys) of a JSON file
    (``station-folders``): a list of the layout's numbers, a 4 x 4 possibly nested."""
    _check_options(layout, unit)
    try:
        doc = json.loads(_text(path, "JSON file"))
    except json.JSONDecodeError as e:
        raise InvalidInputError(f"{path}: invalid JSON: line {e.lineno} column {e.colno}: {e.msg}") from None
    value: Any = doc
    for k, part in enumerate(key.split(".")):
        if not isinstance(value, dict) or part not in value:
            have = ", ".join(map(str, value)) if isinstance(value, dict) else type(value).__name__
            raise InvalidInputError(f"{path}: key {'.'.join(key.split('.')[:k + 1])!r}: missing (has: {have}); "
                                    f"--pose-key names the pose")
        value = value[part]
    where = f"{path}: key {key!r}"
    flat: list[Any] = []

    def walk(x: Any) -> None:
        if isinstance(x, list):
            for y in x:
                walk(y)
        elif isinstance(x, bool) or not isinstance(x, (int, float)):
            raise InvalidInputError(f"{where}: expected a list of numbers ({layout}), found {str(x)[:40]!r}")
        else:
            flat.append(float(x))

    if not isinstance(value, list):
        raise InvalidInputError(f"{where}: expected a list of {POSE_LAYOUTS[layout]} numbers ({layout}), "
                                f"got {str(value)[:40]!r}")
    walk(value)
    if layout.startswith("matrix16") and len(value) == 4 and not all(isinstance(r, list) and len(r) == 4
                                                                    for r in value):
        raise InvalidInputError(f"{where}: a nested 4 x 4 needs 4 lists of 4 numbers")
    return pose_from_numbers(flat, layout, unit, where)


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) of a PNG or JPEG file from its header (no decoding, no cv2)."""
    data = read_bytes(path, "image file")
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        w, h = struct.unpack(">II", data[16:24])
        return int(w), int(h)
    if data[:2] == b"\xff\xd8":
        k = 2
        while k + 9 < len(data):
            if data[k] != 0xFF:
                k += 1
                continue
            marker = data[k + 1]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7 or marker == 0xFF:
                k += 1 if marker == 0xFF else 2
                continue
            length = struct.unpack(">H", data[k + 2:k + 4])[0]
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # start of frame
                h, w = struct.unpack(">HH", data[k + 5:k + 9])
                return int(w), int(h)
            k += 2 + length
    raise InvalidInputError(f"{path}: not a PNG or JPEG image (cannot read its size)")


def _images(folder: Path, glob: str, order: str) -> list[Path]:
    key = _sort_key(order)
    return sorted((p for p in folder.glob(glob) if p.is_file()), key=lambda p: key(p.stem))


def _resolve(folder: Path, name: str | os.PathLike | None, what: str) -> Path:
    if name is None:
        raise InvalidInputError(f"--poses: missing: the {what} layout reads the poses from one file")
    p = Path(name)
    return p if p.is_absolute() or p.exists() or not (folder / p).exists() else folder / p


def import_folder(folder: str | os.PathLike, *, setup: Setup | str, target, output: str | os.PathLike,
                  layout: str = "per-image", image_glob: str = "*.jpg", pose_suffix: str = "_robot_pose.txt",
                  pose_layout: str = "xyz_qxyzw", pose_unit: str = "m", order: str = "natural",
                  poses: str | os.PathLike | None = None, image_column: str = "image",
                  pose_columns: list[str] | None = None, pose_file: str = "*.json",
                  pose_key: str | None = None) -> ImportResult:
    """Build a dataset v1 from a capture folder (see the module docstring).

    Parameters
    ----------
    folder : path
        The capture folder.
    setup : eye_in_hand or eye_to_hand
    target : fg_handeye.core.target.Checkerboard or Charuco
        The board in the images.
    output : path
        Where the dataset will be written: the images are referenced relative to its folder.
    layout : per-image, pose-list, csv or station-folders
    poses : path
        ``pose-list`` and ``csv``: the pose file (relative to ``folder`` unless it exists as given).
    pose_key : str
        ``station-folders``: the JSON key that gives the pose.

    Raises
    ------
    InvalidInputError
        Not a folder, an unknown option, no image matches, no image has a pose, a bad pose
        file (naming it and the line, column or key), as many poses as images not given,
        images of different sizes, translations that look like millimetres given as metres.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InvalidInputError(f"{folder}: not a folder")
    _check_options(pose_layout, pose_unit)
    if layout not in LAYOUTS:
        raise InvalidInputError(f"--layout: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
    if order not in ORDERS:
        raise InvalidInputError(f"--order: expected one of {', '.join(ORDERS)}, got {order!r}")
    if order == "file" and layout != "csv":
        raise InvalidInputError(f"--order file: only the csv layout has an order of its own (its rows); "
                                f"use natural or lexical for {layout}")
    skipped: dict[str, str] = {}
    found: list[tuple[str, Path, Array]] = []   # (station id, image, base_T_flange)
    if layout == "per-image":
        images = _images(folder, image_glob, order)
        if not images:
            raise InvalidInputError(f"{folder}: no image matches {image_glob!r}")
        for img in images:
            pose_path = img.with_name(img.stem + pose_suffix)
            if not pose_path.is_file():
                skipped[img.stem] = f"no pose file {pose_path.name} beside {img.name}"
                continue
            found.append((img.stem, img, read_pose(pose_path, pose_layout, pose_unit)))
        if not found:
            raise InvalidInputError(f"{folder}: none of the {len(images)} images has a pose file "
                                    f"(<name>{pose_suffix}); check --pose-suffix")
    elif layout == "pose-list":
        path = _resolve(folder, poses, layout)
        images = _images(folder, image_glob, order)
        if not images:
            raise InvalidInputError(f"{folder}: no image matches {image_glob!r}")
        rows = read_pose_list(path, pose_layout, pose_unit)
        if len(rows) != len(images):
            raise InvalidInputError(f"{path}: {len(rows)} pose lines for {len(images)} images matching "
                                    f"{image_glob!r} ({images[0].name} ... {images[-1].name}); one line per image, "
                                    f"in the images' {order} name order")
        found = [(img.stem, img, T) for img, (_, T) in zip(images, rows)]
    elif layout == "csv":
        path = _resolve(folder, poses, layout)
        rows = read_pose_csv(path, pose_layout, pose_unit, image_column=image_column, pose_columns=pose_columns)
        seen: dict[str, int] = {}
        for k, name, T in rows:
            img = folder / name
            if not img.is_file():
                raise InvalidInputError(f"{path}: line {k}: column {image_column}: no image {name!r} in {folder}")
            sid = Path(name).with_suffix("").as_posix()
            if sid in seen:
                raise InvalidInputError(f"{path}: line {k}: column {image_column}: image {name!r} is also on line "
                                        f"{seen[sid]} (one row per image)")
            seen[sid] = k
            found.append((sid, img, T))
        if order != "file":
            key = _sort_key(order)
            found.sort(key=lambda f: key(f[0]))
    else:
        if not pose_key:
            raise InvalidInputError("--pose-key: missing: the station-folders layout reads the pose from this key "
                                    "of each station's JSON file")
        key = _sort_key(order)
        subs = sorted((p for p in folder.iterdir() if p.is_dir()), key=lambda p: key(p.name))
        if not subs:
            raise InvalidInputError(f"{folder}: no sub-folders (the station-folders layout: one per station)")
        for sub in subs:
            imgs = sorted(p for p in sub.glob(image_glob) if p.is_file())
            jsons = sorted(p for p in sub.glob(pose_file) if p.is_file())
            if len(imgs) > 1 or len(jsons) > 1:
                many = imgs if len(imgs) > 1 else jsons
                raise InvalidInputError(f"{sub}: {len(many)} files match "
                                        f"{image_glob if many is imgs else pose_file!r} ({many[0].name}, "
                                        f"{many[1].name}, ...); one image and one pose file per station folder")
            if not imgs:
                skipped[sub.name] = f"no image matching {image_glob!r} in {sub.name}/"
                continue
            if not jsons:
                skipped[sub.name] = f"no pose file matching {pose_file!r} in {sub.name}/"
                continue
            found.append((sub.name, imgs[0], read_pose_json(jsons[0], pose_key, pose_layout, pose_unit)))
        if not found:
            raise InvalidInputError(f"{folder}: none of the {len(subs)} sub-folders holds both an image matching "
                                    f"{image_glob!r} and a pose file matching {pose_file!r}")
    return _dataset(folder, found, skipped, setup=setup, target=target, output=output, pose_unit=pose_unit)


def _dataset(folder: Path, found: list[tuple[str, Path, Array]], skipped: dict[str, str], *, setup, target,  # noqa: ANN001
             output: str | os.PathLike, pose_unit: str) -> ImportResult:
    out_dir = Path(output).resolve().parent
    stations, size, first = [], None, None
    for sid, img, base_T_flange in found:
        wh = image_size(img)
        if size is None:
            size, first = wh, img
        elif wh != size:
            raise InvalidInputError(f"{img}: image size {wh[0]}x{wh[1]}, but {first} is "
                                    f"{size[0]}x{size[1]}; one camera, one size")
        stations.append(Station(id=sid, base_T_flange=base_T_flange, motion="free",
                                image=os.path.relpath(img.resolve(), out_dir)))
    reach = max(float(np.linalg.norm(s.base_T_flange[:3, 3])) for s in stations)
    if not math.isfinite(reach):
        raise InvalidInputError(f"{folder}: pose translations are not finite")
    if pose_unit == "m" and reach > MAX_REACH_M:
        raise InvalidInputError(f"{folder}: the poses reach {reach:.4g} m from the base, which looks like "
                                f"millimetres: use --pose-unit mm")
    ds = Dataset(setup=Setup(setup), image_size=size, stations=tuple(stations), target=target,
                 path=Path(output))
    return ImportResult(dataset=ds, skipped=skipped)


__all__ = ["ImportResult", "import_folder", "read_pose", "read_pose_list", "read_pose_csv", "read_pose_json",
           "pose_from_numbers", "image_size", "natural_key", "POSE_LAYOUTS", "LAYOUTS", "ORDERS"]
