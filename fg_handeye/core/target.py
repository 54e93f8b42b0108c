"""Calibration targets: each declares its geometry once (numpy only, no cv2).

A target is what the camera sees at every station: one fixed point (the seed's marker
centre), a checkerboard, a ChArUco board, or any set of points of known geometry.  Each
class gives

- ``n_points``: how many points the target has (its ids are ``0 .. n_points - 1``);
- ``points_target(ids)``: their coordinates in the target frame, shape (k, 3) [m];
- ``to_document(scale)``: the spec's ``target`` section (``scale`` converts metres to the
  file's ``length_unit``);
- ``symmetries()`` (boards): the corner-id permutations under which the board's points map
  onto themselves (a 180 deg turn; also 90 deg for a square grid), i.e. the orders a detector
  may return them in (see ``vision/board.py``).

The spec (``dataset-v1.md``, "a calibration target instead of one point"): corner k of a
checkerboard or ChArUco board sits at ``(k % cols, k // cols) * square``, z = 0 in the target
frame; ChArUco's cols x rows are its inner corners (OpenCV's ``squaresX - 1, squaresY - 1``),
k is OpenCV's ChArUco corner id, and the target frame is OpenCV's board frame moved by
``(square, square, 0)`` to corner 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from ..errors import InvalidInputError

Array = NDArray[np.float64]
#: a station needs this many corners for its own board pose (PnP of a plane); fewer: skipped
MIN_CORNERS = 4
TARGET_TYPES = ("checkerboard", "charuco", "points")

#: ``fail(message, station=None) -> InvalidInputError``: names the file (and station) in front
Fail = Callable[..., InvalidInputError]


def _default_fail(msg: str, station: str | None = None) -> InvalidInputError:
    return InvalidInputError(("" if station is None else f"station {station}: ") + msg)


class _Target:
    """What every target has: ``n_points`` and ``points_target(ids)``."""

    n_points: int
    type: str

    def all_points(self) -> Array:
        raise NotImplementedError

    def points_target(self, ids: Any) -> Array:
        """Target-frame coordinates (k, 3) [m] of the points ``ids`` (ints in [0, n_points))."""
        ids = np.asarray(ids)
        if ids.size and (ids.min() < 0 or ids.max() >= self.n_points):
            bad = int(ids[(ids < 0) | (ids >= self.n_points)][0])
            raise InvalidInputError(f"target: point id {bad} out of range 0..{self.n_points - 1}")
        return self.all_points()[ids.astype(np.intp)]

    def symmetries(self) -> list[NDArray[np.intp]]:
        """Id permutations ``perm`` with ``points[perm]`` a rigid motion of ``points``; the identity first."""
        return [np.arange(self.n_points)]


@dataclass(frozen=True)
class FixedPoint(_Target):
    """The seed's single fixed point (a marker centre): one point at the target frame's origin."""

    type: str = field(default="point", init=False)

    @property
    def n_points(self) -> int:  # type: ignore[override]
        return 1

    def all_points(self) -> Array:
        return np.zeros((1, 3))

    def to_document(self, scale: float = 1.0) -> dict[str, Any] | None:
        return None  # a fixed-point dataset has no target section


@dataclass(frozen=True)
class _Grid(_Target):
    cols: int
    rows: int
    square: float  # [m]

    @property
    def n_points(self) -> int:  # type: ignore[override]
        return self.cols * self.rows

    def all_points(self) -> Array:
        k = np.arange(self.n_points)
        return np.column_stack([(k % self.cols) * self.square, (k // self.cols) * self.square,
                                np.zeros(self.n_points)])

    def symmetries(self) -> list[NDArray[np.intp]]:
        k = np.arange(self.n_points)
        x, y = k % self.cols, k // self.cols
        perms = [k, (self.cols - 1 - x) + self.cols * (self.rows - 1 - y)]  # identity, 180 deg
        if self.cols == self.rows:  # a square grid also maps onto itself turned by 90 deg
            n = self.cols
            perms += [(n - 1 - y) + n * x, y + n * (n - 1 - x)]
        return [np.asarray(p, dtype=np.intp) for p in perms]

    def extent(self) -> tuple[float, float]:
        """Width and height (m) of the span of the inner corners."""
        return (self.cols - 1) * self.square, (self.rows - 1) * self.square


@dataclass(frozen=True)
class Checkerboard(_Grid):
    """A chessboard of ``(cols + 1) x (rows + 1)`` squares, ``cols x rows`` inner corners.

    ``ambiguous``: it looks the same turned 180 deg (both counts odd or both even), so a
    detector can return its corners in either order.
    """

    type: str = field(default="checkerboard", init=False)

    @property
    def ambiguous(self) -> bool:
        return (self.cols + self.rows) % 2 == 0

    def to_document(self, scale: float = 1.0) -> dict[str, Any]:
        return {"type": "checkerboard", "cols": self.cols, "rows": self.rows, "square": self.square * scale}


@dataclass(frozen=True)
class Charuco(_Grid):
    """A ChArUco board: OpenCV's ``CharucoBoard((cols + 1, rows + 1), square, marker, dictionary)``."""

    marker: float = 0.0       # marker side [m]
    dictionary: str = "DICT_6X6_250"
    type: str = field(default="charuco", init=False)

    def symmetries(self) -> list[NDArray[np.intp]]:
        return [np.arange(self.n_points)]  # the markers' ids fix the order

    def to_document(self, scale: float = 1.0) -> dict[str, Any]:
        return {"type": "charuco", "cols": self.cols, "rows": self.rows, "square": self.square * scale,
                "marker": self.marker * scale, "dictionary": self.dictionary}


@dataclass(frozen=True, eq=False)
class PointsTarget(_Target):
    """Any rigid set of points, given in the target frame (k, 3) [m]."""

    points: Array = field(default_factory=lambda: np.zeros((0, 3)))
    type: str = field(default="points", init=False)

    @property
    def n_points(self) -> int:  # type: ignore[override]
        return len(self.points)

    def all_points(self) -> Array:
        return np.asarray(self.points, dtype=np.float64)

    def to_document(self, scale: float = 1.0) -> dict[str, Any]:
        return {"type": "points", "points": [[float(v) * scale for v in p] for p in self.points]}


Target = FixedPoint | Checkerboard | Charuco | PointsTarget


# --------------------------------------------------------------------------- parsing


def _count(fail: Fail, sec: dict, key: str, least: int) -> int:
    if key not in sec:
        raise fail(f"field target.{key}: missing")
    v = sec[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)) or float(v) != int(v):
        raise fail(f"field target.{key}: expected an integer, got {v!r}")
    if int(v) < least:
        raise fail(f"field target.{key}: expected at least {least}, got {int(v)}")
    return int(v)


def _length(fail: Fail, sec: dict, key: str, scale: float) -> float:
    if key not in sec:
        raise fail(f"field target.{key}: missing")
    v = sec[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise fail(f"field target.{key}: expected a number, got {v!r}")
    if v <= 0:
        raise fail(f"field target.{key}: expected a positive size, got {float(v):g}")
    return float(v) * scale


def parse_target(section: Any, scale: float = 1.0, fail: Fail = _default_fail) -> Target:
    """Validate the spec's ``target`` section and build its target.

    Parameters
    ----------
    section : dict
        The parsed ``target`` mapping.
    scale : float
        Metres per ``length_unit`` of the file (1 or 1e-3).
    fail : callable
        ``fail(message, station=None) -> InvalidInputError`` (``dataset._Ctx.fail``): the
        message gets the file's name in front.

    Raises
    ------
    InvalidInputError
        Unknown type, a missing key, a count below 2, a size that is 0, negative or not a
        number, a marker not smaller than its square, points that are not (k, 3) numbers.
    """
    if not isinstance(section, dict):
        raise fail(f"field target: expected a mapping, got {section!r}"[:120])
    kind = section.get("type")
    if kind not in TARGET_TYPES:
        raise fail(f"field target.type: expected one of {', '.join(TARGET_TYPES)}, got {kind!r}")
    if kind == "points":
        pts = section.get("points")
        if not isinstance(pts, list) or not pts:
            raise fail("field target.points: expected a non-empty list of [x, y, z]")
        out = np.empty((len(pts), 3))
        for j, p in enumerate(pts):
            if (not isinstance(p, (list, tuple)) or len(p) != 3
                    or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v))
                           for v in p)):
                raise fail(f"field target.points[{j}]: expected [x, y, z], three numbers, got {p!r}"[:160])
            out[j] = p
        return PointsTarget(points=out * scale)
    cols = _count(fail, section, "cols", 2)
    rows = _count(fail, section, "rows", 2)
    square = _length(fail, section, "square", scale)
    if kind == "checkerboard":
        return Checkerboard(cols, rows, square)
    marker = _length(fail, section, "marker", scale)
    if marker >= square:
        raise fail(f"field target.marker: the marker ({marker / scale:g}) must be smaller than "
                   f"the square ({square / scale:g})")
    dictionary = section.get("dictionary")
    if not isinstance(dictionary, str) or not dictionary.startswith("DICT_"):
        raise fail(f"field target.dictionary: expected an OpenCV dictionary name such as DICT_6X6_250, "
                   f"got {dictionary!r}")
    return Charuco(cols, rows, square, marker=marker, dictionary=dictionary)


def check_corners(target: Target, corners: Array, station: str, fail: Fail = _default_fail,
                  image_size: tuple[int, int] | None = None) -> Array:
    """Validate a station's ``corners`` (k, 3) rows ``[id, u, v]`` against the target.

    Returns the rows (a fresh float64 array).  Raises an :class:`InvalidInputError` naming the
    station for an id that is not an integer, not one of the target's, or given twice, and (with
    ``image_size``) for a corner outside the image (the half-pixel border allowed, as for ``pixel``).
    """
    corners = np.array(corners, dtype=np.float64, copy=True)
    if image_size is not None:
        w, h = image_size
        out = ((corners[:, 1] < -0.5) | (corners[:, 1] > w - 0.5) | (corners[:, 2] < -0.5)
               | (corners[:, 2] > h - 0.5))
        if out.any():
            j = int(np.argmax(out))
            raise fail(f"field corners[{j}]: [{corners[j, 1]:g}, {corners[j, 2]:g}] lies outside the "
                       f"{w}x{h} image", station)
    ids = corners[:, 0]
    bad = ids != np.round(ids)
    if bad.any():
        j = int(np.argmax(bad))
        raise fail(f"field corners[{j}]: corner id {ids[j]:g} is not an integer", station)
    unknown = (ids < 0) | (ids >= target.n_points)
    if unknown.any():
        j = int(np.argmax(unknown))
        raise fail(f"field corners[{j}]: unknown corner id {int(ids[j])} (the {target.type} has ids "
                   f"0..{target.n_points - 1})", station)
    _, first, counts = np.unique(ids, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = int(ids[first[np.argmax(counts > 1)]])
        raise fail(f"field corners: corner id {dup} given twice", station)
    return corners


def board_stations(stations: Any, target: Target | None) -> tuple[list[int], dict[str, str]]:
    """Indices of the stations whose corners can be used, and why the others cannot (by id).

    A station is used with at least :data:`MIN_CORNERS` corners; one with fewer, or none, is
    skipped and named (never silently).
    """
    used: list[int] = []
    reasons: dict[str, str] = {}
    for i, s in enumerate(stations):
        c = s.corners
        if c is None or len(c) == 0:
            reasons[s.id] = "no corners" + (f" (image {s.image})" if s.image else "")
        elif len(c) < MIN_CORNERS:
            reasons[s.id] = f"{len(c)} corners, fewer than the {MIN_CORNERS} a board pose needs"
        else:
            used.append(i)
    return used, reasons


__all__ = ["FixedPoint", "Checkerboard", "Charuco", "PointsTarget", "Target", "parse_target",
           "check_corners", "board_stations", "MIN_CORNERS", "TARGET_TYPES"]
