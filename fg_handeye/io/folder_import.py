"""The common capture folder, one image and one pose file per station, to a dataset v1 (no cv2).

A folder such as the UR5 sample (``0.jpg`` + ``0_robot_pose.txt``, ``1.jpg`` + ...): every
image matching ``image_glob`` is a station named by its file stem, its robot pose read from
``<stem><pose_suffix>`` beside it.  Stations are sorted numerically by name (``2`` before
``10``).  The pose file holds numbers separated by commas, spaces or new lines (``#`` starts a
comment), in one of the layouts (all ``base_T_flange``: the flange's pose in the robot base):

- ``xyz_qxyzw``: x y z qx qy qz qw (ROS / scipy order);
- ``xyz_qwxyz``: x y z qw qx qy qz (Eigen / gtsam / ABB order);
- ``xyz_rpy``: x y z roll pitch yaw [rad], ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (ROS fixed axes);
- ``xyz_rotvec``: x y z rx ry rz, a rotation vector [rad] (a Universal Robots TCP pose);
- ``matrix16``: the 4 x 4 matrix, row by row (last row 0 0 0 1).

Translations are in ``pose_unit`` (m or mm); the dataset is written in metres, with the
``target`` section and an ``image`` per station (relative to the dataset file).  An image
without a pose file is skipped and named; the board's corners are found afterwards
(``fg-handeye detect``, or ``import-folder --detect``).
"""

from __future__ import annotations

import math
import os
import re
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .dataset import Dataset, Setup, Station
from ..errors import InvalidInputError
from .files import read_bytes
from ..core.geometry import QUAT_NORM_TOL, exp_so3, make_T, project_to_so3, quat_xyzw_to_matrix

Array = NDArray[np.float64]

POSE_LAYOUTS = {"xyz_qxyzw": 7, "xyz_qwxyz": 7, "xyz_rpy": 6, "xyz_rotvec": 6, "matrix16": 16}
POSE_UNITS = {"m": 1.0, "mm": 1e-3}
#: a matrix16 rotation block this far from orthonormal (max |R^T R - I|) is an input error
ROTATION_TOL = 1e-3


@dataclass(frozen=True, kw_only=True)
class ImportResult:
    """The dataset built from a folder, and the images that gave no station (with why)."""

    dataset: Dataset
    skipped: dict[str, str]


def natural_key(name: str) -> tuple:
    """Sort key: digit runs compare as numbers (``s2`` before ``s10``)."""
    return tuple((0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", name) if t)


def read_pose(path: str | os.PathLike, layout: str, unit: str = "m") -> Array:
    """``base_T_flange`` (4, 4) [m] from one pose file (see the module docstring).

    Raises
    ------
    InvalidInputError
        Unknown layout or unit, a missing file, not the layout's count of numbers, a
        quaternion whose norm is off by more than 1e-3, a matrix that is not a pose.
    """
    if layout not in POSE_LAYOUTS:
        raise InvalidInputError(f"--pose-layout: expected one of {', '.join(POSE_LAYOUTS)}, got {layout!r}")
    if unit not in POSE_UNITS:
        raise InvalidInputError(f"--pose-unit: expected m or mm, got {unit!r}")
    try:
        text = read_bytes(path, "pose file").decode("utf-8")
    except UnicodeDecodeError:
        raise InvalidInputError(f"{path}: not a text file") from None
    text = "\n".join(line.split("#", 1)[0] for line in text.splitlines())
    tokens = [t for t in re.split(r"[\s,;\[\]()]+", text) if t]
    try:
        v = np.array([float(t) for t in tokens])
    except ValueError:
        bad = next(t for t in tokens if not _is_number(t))
        raise InvalidInputError(f"{path}: pose: {bad!r} is not a number") from None
    n = POSE_LAYOUTS[layout]
    if len(v) != n or not np.isfinite(v).all():
        raise InvalidInputError(f"{path}: pose: expected {n} finite numbers ({layout}), got {len(v)}")
    scale = POSE_UNITS[unit]
    if layout == "matrix16":
        T = v.reshape(4, 4)
        R = T[:3, :3]
        if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9 or np.abs(R.T @ R - np.eye(3)).max() > ROTATION_TOL \
                or np.linalg.det(R) < 0:
            raise InvalidInputError(f"{path}: pose: the 4x4 matrix is not a rigid transform (rotation block "
                                    f"not orthonormal within {ROTATION_TOL:g}, or last row not 0 0 0 1)")
        return make_T(project_to_so3(R), T[:3, 3] * scale)
    t = v[:3] * scale
    if layout in ("xyz_qxyzw", "xyz_qwxyz"):
        quat_xyzw = v[3:7] if layout == "xyz_qxyzw" else v[[4, 5, 6, 3]]  # wxyz -> xyzw
        norm = float(np.linalg.norm(quat_xyzw))
        if abs(norm - 1.0) > QUAT_NORM_TOL:
            raise InvalidInputError(f"{path}: pose: quaternion norm {norm:.6g}, expected 1 (is the layout "
                                    f"{layout} right?)")
        return make_T(quat_xyzw_to_matrix(quat_xyzw), t)
    if layout == "xyz_rpy":
        roll, pitch, yaw = v[3:6]
        return make_T(exp_so3([0, 0, yaw]) @ exp_so3([0, pitch, 0]) @ exp_so3([roll, 0, 0]), t)
    return make_T(exp_so3(v[3:6]), t)


def _is_number(t: str) -> bool:
    try:
        float(t)
        return True
    except ValueError:
        return False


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


def import_folder(folder: str | os.PathLike, *, setup: Setup | str, target, output: str | os.PathLike,
                  image_glob: str = "*.jpg", pose_suffix: str = "_robot_pose.txt",
                  pose_layout: str = "xyz_qxyzw", pose_unit: str = "m") -> ImportResult:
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

    Raises
    ------
    InvalidInputError
        Not a folder, no image matches, no image has a pose file, a bad pose file, images
        of different sizes.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InvalidInputError(f"{folder}: not a folder")
    if pose_layout not in POSE_LAYOUTS:
        raise InvalidInputError(f"--pose-layout: expected one of {', '.join(POSE_LAYOUTS)}, got {pose_layout!r}")
    images = sorted((p for p in folder.glob(image_glob) if p.is_file()), key=lambda p: natural_key(p.stem))
    if not images:
        raise InvalidInputError(f"{folder}: no image matches {image_glob!r}")
    out_dir = Path(output).resolve().parent
    stations, skipped = [], {}
    size = None
    for img in images:
        pose_path = img.with_name(img.stem + pose_suffix)
        if not pose_path.is_file():
            skipped[img.stem] = f"no pose file {pose_path.name} beside {img.name}"
            continue
        base_T_flange = read_pose(pose_path, pose_layout, pose_unit)
        wh = image_size(img)
        if size is None:
            size = wh
        elif wh != size:
            raise InvalidInputError(f"{img}: image size {wh[0]}x{wh[1]}, but {stations[0].image} is "
                                    f"{size[0]}x{size[1]}; one camera, one size")
        stations.append(Station(id=img.stem, base_T_flange=base_T_flange, motion="free",
                                image=os.path.relpath(img.resolve(), out_dir)))
    if not stations:
        raise InvalidInputError(f"{folder}: none of the {len(images)} images has a pose file "
                                f"(<name>{pose_suffix}); check --pose-suffix")
    reach = max(float(np.linalg.norm(s.base_T_flange[:3, 3])) for s in stations)
    if pose_unit == "m" and reach > 20.0:
        raise InvalidInputError(f"{folder}: the poses reach {reach:.4g} m from the base, which looks like "
                                f"millimetres: use --pose-unit mm")
    if not math.isfinite(reach):
        raise InvalidInputError(f"{folder}: pose translations are not finite")
    ds = Dataset(setup=Setup(setup), image_size=size, stations=tuple(stations), target=target,
                 path=Path(output))
    return ImportResult(dataset=ds, skipped=skipped)


__all__ = ["ImportResult", "import_folder", "read_pose", "image_size", "natural_key", "POSE_LAYOUTS"]
