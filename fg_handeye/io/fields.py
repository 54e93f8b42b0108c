"""Validators of the fields of an input document: each returns a fresh value or raises an
:class:`InvalidInputError` whose one line names the file, the station (where there is one) and
the field, e.g. ``capture.yaml: station s007: field pixel: expected a list of 2 numbers``.

Shared by every reader of the project's formats (datasets, results, plan requests), so that a
message reads the same whichever file it is about.  No numpy beyond arrays, no gtsam.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InvalidInputError


class Ctx:
    """Builds error messages that name the file, the station and the field."""

    def __init__(self, path: str) -> None:
        self.path = path

    def fail(self, msg: str, station: str | None = None) -> InvalidInputError:
        where = f"{self.path}: " + (f"station {station}: " if station is not None else "")
        return InvalidInputError(where + msg)


def number(ctx: Ctx, value: Any, name: str, station: str | None = None,
           positive: bool = False, nonneg: bool = False) -> float:
    """A finite number (optionally positive, or non-negative)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ctx.fail(f"field {name}: expected a number, got {show(value)}", station)
    try:
        x = float(value)
    except OverflowError:
        raise ctx.fail(f"field {name}: number out of range", station) from None
    if not math.isfinite(x):
        raise ctx.fail(f"field {name}: {x} is not a finite number", station)
    if positive and x <= 0:
        raise ctx.fail(f"field {name}: expected a positive number, got {x:g}", station)
    if nonneg and x < 0:
        raise ctx.fail(f"field {name}: expected a non-negative number, got {x:g}", station)
    return x


def vector(ctx: Ctx, value: Any, n: int, name: str, station: str | None = None) -> NDArray[np.float64]:
    """A list of ``n`` finite numbers, as a fresh float64 array."""
    # fast path for the common case (plain finite numbers); the slow path names the bad item
    if type(value) is list and len(value) == n and all(type(v) is float or type(v) is int for v in value):
        a = np.array(value, dtype=np.float64)
        if np.isfinite(a).all():
            return a
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ctx.fail(f"field {name}: expected a list of {n} numbers, got {show(value)}", station)
    return np.array([number(ctx, v, f"{name}[{k}]", station) for k, v in enumerate(value)])


def show(value: Any) -> str:
    """A value for a message, cut at 40 characters."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def format_version(ctx: Ctx, doc: Any, key: str, expected: int, what: str) -> None:
    """A document's format version: ``doc[key] == expected``, else the field named and what the
    file should be (``what``: "a dataset", "a result file", ...)."""
    if not isinstance(doc, dict) or key not in doc:
        raise ctx.fail(f"field {key}: missing (the format version, {expected}); is this {what}?")
    v = doc[key]
    if isinstance(v, bool) or v != expected:
        raise ctx.fail(f"field {key}: unsupported format version {show(v)}, expected {expected}")


def mapping(ctx: Ctx, value: Any, name: str, station: str | None = None) -> dict:
    """A mapping (returned as is)."""
    if not isinstance(value, dict):
        raise ctx.fail(f"field {name}: expected a mapping, got {show(value)}", station)
    return value


def choice(ctx: Ctx, value: Any, name: str, options: tuple[str, ...], station: str | None = None) -> str:
    """One of ``options``."""
    if not isinstance(value, str) or value not in options:
        raise ctx.fail(f"field {name}: expected one of {', '.join(options)}, got {show(value)}", station)
    return value


def symmetric_matrix(ctx: Ctx, value: Any, n: int, name: str) -> NDArray[np.float64]:
    """An ``n x n`` nested list of finite numbers, symmetric (to 1e-6 relative)."""
    if not isinstance(value, list) or len(value) != n:
        raise ctx.fail(f"field {name}: expected a {n}x{n} nested list")
    M = np.stack([vector(ctx, row, n, f"{name}[{k}]") for k, row in enumerate(value)]) if n else np.zeros((0, 0))
    if not np.allclose(M, M.T, rtol=1e-6, atol=1e-15):
        raise ctx.fail(f"field {name}: not symmetric")
    return M


def pose(ctx: Ctx, value: Any, name: str, station: str | None = None) -> NDArray[np.float64]:
    """A pose ``{translation: [3], quaternion_xyzw: [4]}`` as a (4, 4) matrix (the quaternion's norm
    within ``QUAT_NORM_TOL`` of 1)."""
    from ..core.geometry import QUAT_NORM_TOL, make_T, quat_xyzw_to_matrix

    d = mapping(ctx, value, name, station)
    for key in ("translation", "quaternion_xyzw"):
        if key not in d:
            raise ctx.fail(f"field {name}.{key}: missing", station)
    t = vector(ctx, d["translation"], 3, f"{name}.translation", station)
    q = vector(ctx, d["quaternion_xyzw"], 4, f"{name}.quaternion_xyzw", station)
    if abs(np.linalg.norm(q) - 1) > QUAT_NORM_TOL:
        raise ctx.fail(f"field {name}.quaternion_xyzw: norm {np.linalg.norm(q):.6g}, expected 1", station)
    return make_T(quat_xyzw_to_matrix(q), t)


__all__ = ["Ctx", "choice", "mapping", "number", "pose", "show", "symmetric_matrix", "vector"]
