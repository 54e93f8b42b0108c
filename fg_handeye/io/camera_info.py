"""ROS camera_info YAML files (the ``camera_calibration_parsers`` layout), read and written.

This is the one place where ROS's camera conventions are translated.  The layout is what
``camera_calibration`` (``ost.yaml``) and ``camera_calibration_parsers`` write, the same in
ROS 1 and ROS 2::

    image_width: 640
    image_height: 480
    camera_name: narrow_stereo
    camera_matrix: {rows: 3, cols: 3, data: [fx, skew, cx, 0, fy, cy, 0, 0, 1]}   # row-major K
    distortion_model: plumb_bob        # plumb_bob | rational_polynomial | equidistant
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [...]}
    projection_matrix: {rows: 3, cols: 4, data: [...]}

- ``camera_matrix`` is ``K`` of the raw (distorted) image, row-major; its ``[0, 1]`` entry is
  the skew.  ``distortion_coefficients`` are OpenCV's, in OpenCV's order (``camera.py``).
- A file without ``distortion_model`` is ``plumb_bob`` (as ``camera_calibration_parsers``
  assumes); ``plumb_bob`` with 4 coefficients has ``k3 = 0``; an empty distortion is an ideal
  pinhole (no lens).
- ``rectification_matrix`` and ``projection_matrix`` describe the rectified image; they are
  checked for shape when present and not used (the calibration works on raw pixels).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import files
from ..core.camera import MODELS, Intrinsics, Lens, make_lens
from ..errors import InvalidInputError

#: what camera_calibration_parsers assumes where a file has no distortion_model
DEFAULT_MODEL = "plumb_bob"


@dataclass(frozen=True, kw_only=True)
class CameraInfo:
    """A camera_info file: intrinsics, lens (None = ideal pinhole) and image size."""

    intrinsics: Intrinsics
    lens: Lens | None
    image_size: tuple[int, int]          # (width, height) [px]
    camera_name: str | None = None


def _fail(path: str, msg: str) -> InvalidInputError:
    return InvalidInputError(f"{path}: {msg}")


def _matrix(path: str, doc: dict, key: str, rows: int | None, cols: int | None,
            required: bool = True) -> NDArray[np.float64] | None:
    """The ``{rows, cols, data}`` mapping ``doc[key]`` as a (rows, cols) array (None if absent and
    not required); ``rows``/``cols`` None accept any count."""
    if doc.get(key) is None:
        if required:
            raise _fail(path, f"field {key}: missing")
        return None
    m = doc[key]
    if not isinstance(m, dict):
        raise _fail(path, f"field {key}: expected a mapping {{rows, cols, data}}, got {_show(m)}")
    shape = []
    for dim, want in (("rows", rows), ("cols", cols)):
        v = m.get(dim)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise _fail(path, f"field {key}.{dim}: expected a non-negative integer, got {_show(v)}")
        if want is not None and v != want:
            raise _fail(path, f"field {key}.{dim}: expected {want}, got {v}")
        shape.append(v)
    data = m.get("data")
    if data is None and shape[0] * shape[1] == 0:
        data = []
    if not isinstance(data, list):
        raise _fail(path, f"field {key}.data: expected a list of numbers, got {_show(data)}")
    if len(data) != shape[0] * shape[1]:
        raise _fail(path, f"field {key}.data: expected {shape[0]} x {shape[1]} = {shape[0] * shape[1]} "
                          f"numbers, got {len(data)}")
    for k, v in enumerate(data):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise _fail(path, f"field {key}.data[{k}]: expected a finite number, got {_show(v)}")
    return np.array(data, dtype=np.float64).reshape(shape)


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def parse_camera_info(doc: Any, path: str | os.PathLike = "<camera_info>") -> CameraInfo:
    """Validate a parsed camera_info document.

    Raises
    ------
    InvalidInputError
        One line naming the file and the field.
    """
    path = str(path)
    if not isinstance(doc, dict):
        raise _fail(path, f"expected a camera_info mapping (image_width, camera_matrix, ...), got {_show(doc)}")
    size = []
    for key in ("image_width", "image_height"):
        v = doc.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise _fail(path, f"field {key}: expected a positive integer, got {_show(v)}")
        size.append(v)
    K = _matrix(path, doc, "camera_matrix", 3, 3)
    if K[1, 0] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        raise _fail(path, "field camera_matrix.data: expected [fx, skew, cx, 0, fy, cy, 0, 0, 1]")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise _fail(path, f"field camera_matrix.data: expected positive focal lengths, got fx {K[0, 0]:g}, "
                          f"fy {K[1, 1]:g}")
    model = doc.get("distortion_model", DEFAULT_MODEL)
    if model is None:
        model = DEFAULT_MODEL
    if not isinstance(model, str) or model not in MODELS:
        raise _fail(path, f"field distortion_model: expected one of {', '.join(MODELS)}, got {_show(model)}")
    D = _matrix(path, doc, "distortion_coefficients", None, None, required=False)
    lens = None
    if D is not None and D.size:
        if min(D.shape) != 1:
            raise _fail(path, f"field distortion_coefficients: expected one row or column, got "
                              f"{D.shape[0]} x {D.shape[1]}")
        try:
            lens = make_lens(model, D.ravel())
        except ValueError as e:
            raise _fail(path, f"field distortion_{e}") from None  # "coefficients: ..." from camera.py
    _matrix(path, doc, "rectification_matrix", 3, 3, required=False)
    _matrix(path, doc, "projection_matrix", 3, 4, required=False)
    name = doc.get("camera_name")
    return CameraInfo(intrinsics=Intrinsics.from_K(K), lens=lens, image_size=(size[0], size[1]),
                      camera_name=None if name is None else str(name))


def read_camera_info(path: str | os.PathLike) -> CameraInfo:
    """Read a ROS camera_info YAML (or JSON) file.

    Raises
    ------
    InvalidInputError
        The file is missing, unreadable or malformed (one line naming the file and the field).
    """
    return parse_camera_info(files.read_document(path, "camera_info file"), path)


def camera_info_document(intrinsics: Intrinsics, lens: Lens | None, image_size: tuple[int, int],
                         camera_name: str = "camera") -> dict[str, Any]:
    """The camera_info document, in the key order ``camera_calibration_parsers`` writes.

    The rectification is the identity and the projection ``[K | 0]`` (a monocular camera; the
    file describes the raw image)."""
    K = intrinsics.K()
    c = [] if lens is None else [float(v) for v in lens.coefficients]
    return {
        "image_width": int(image_size[0]), "image_height": int(image_size[1]),
        "camera_name": str(camera_name),
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in K.ravel()]},
        "distortion_model": DEFAULT_MODEL if lens is None else lens.name,
        "distortion_coefficients": {"rows": 1, "cols": len(c), "data": c},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in np.eye(3).ravel()]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": [float(v) for v in np.c_[K, np.zeros(3)].ravel()]},
    }


def write_camera_info(path: str | os.PathLike, intrinsics: Intrinsics, lens: Lens | None,
                      image_size: tuple[int, int], camera_name: str = "camera") -> Path:
    """Write a camera_info YAML atomically; returns its path."""
    files.write_document(camera_info_document(intrinsics, lens, image_size, camera_name), path)
    return Path(path)


__all__ = ["CameraInfo", "parse_camera_info", "read_camera_info", "camera_info_document", "write_camera_info"]
