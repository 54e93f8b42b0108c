"""The robot's poses from a bag's messages: each tf link's samples interpolated at a stamp (linear
translation, slerp rotation, never extrapolated), the chain from base to flange through the tf tree
composed, and the runs where the flange stands still."""

from __future__ import annotations

from typing import TYPE_CHECKING


import math
from array import array

import numpy as np
from numpy.typing import NDArray

from ..errors import InvalidInputError
from ..core.geometry import inv_T

if TYPE_CHECKING:  # pragma: no cover
    from .bag import BagReader, FirstPass

Array = NDArray[np.float64]


class Track:
    """The samples of one moving link ``parent_T_child`` (stamps sorted, rotations as quaternions)."""

    def __init__(self) -> None:
        self._t = array("q")
        self._v = array("d")  # x y z qx qy qz qw per sample

    def add(self, t_ns: int, xyz: tuple[float, float, float], quat_xyzw: tuple[float, float, float, float]) -> None:
        self._t.append(t_ns)
        self._v.extend(xyz)
        self._v.extend(quat_xyzw)

    def __len__(self) -> int:
        return len(self._t)

    def freeze(self) -> None:
        t = np.frombuffer(self._t, dtype=np.int64)
        v = np.frombuffer(self._v, dtype=np.float64).reshape(-1, 7)
        order = np.argsort(t, kind="stable")
        self.t, v = t[order], v[order]
        self.xyz = v[:, :3]
        q = v[:, 3:] / np.linalg.norm(v[:, 3:], axis=1, keepdims=True)
        # one hemisphere along the track so that neighbours interpolate the short way
        flip = np.r_[1.0, np.sign(np.einsum("ij,ij->i", q[1:], q[:-1]) + 1e-300)]
        self.q = q * np.cumprod(flip)[:, None]

    def at(self, t_ns: NDArray[np.int64]) -> tuple[Array, NDArray[np.bool_]]:
        """(n, 4, 4) interpolated poses and which of them lie within the samples."""
        t_ns = np.asarray(t_ns, dtype=np.int64)
        inside = (t_ns >= self.t[0]) & (t_ns <= self.t[-1])
        j = np.clip(np.searchsorted(self.t, t_ns, side="right"), 1, max(len(self.t) - 1, 1))
        i = j - 1
        if len(self.t) == 1:
            i = j = np.zeros_like(t_ns)
        span = (self.t[j] - self.t[i]).astype(np.float64)
        a = np.where(span > 0, (t_ns - self.t[i]) / np.where(span > 0, span, 1.0), 0.0)
        a = np.clip(a, 0.0, 1.0)[:, None]
        xyz = (1 - a) * self.xyz[i] + a * self.xyz[j]
        return poses_from_xyz_quat(xyz, _slerp(self.q[i], self.q[j], a)), inside

    def gap_ms(self, t_ns: NDArray[np.int64]) -> Array:
        """Time from each stamp to this link's nearest sample [ms]."""
        j = np.clip(np.searchsorted(self.t, t_ns), 0, len(self.t) - 1)
        i = np.clip(j - 1, 0, len(self.t) - 1)
        return np.minimum(np.abs(self.t[j] - t_ns), np.abs(self.t[i] - t_ns)) * 1e-6


def _slerp(q0: Array, q1: Array, a: Array) -> Array:
    dot = np.clip(np.einsum("ij,ij->i", q0, q1), -1.0, 1.0)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    theta = np.arccos(np.abs(dot))[:, None]
    s = np.sin(theta)
    small = s < 1e-9
    w0 = np.where(small, 1 - a, np.sin((1 - a) * theta) / np.where(small, 1.0, s))
    w1 = np.where(small, a, np.sin(a * theta) / np.where(small, 1.0, s))
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def poses_from_xyz_quat(xyz: Array, quat_xyzw: Array) -> Array:
    from ..core.geometry import quat_xyzw_to_matrix

    T = np.zeros((len(xyz), 4, 4))
    T[:, :3, :3] = quat_xyzw_to_matrix(quat_xyzw)
    T[:, :3, 3] = xyz
    T[:, 3, 3] = 1.0
    return T


def tf_chain(bag: BagReader, p: FirstPass, base: str, flange: str) -> list[tuple[tuple[str, str], bool]]:
    """The edges from base to flange: ((parent, child), inverted) in order of composition."""
    parent_of: dict[str, str] = {}
    for parent, child in list(p.static) + list(p.tracks):
        if parent_of.get(child, parent) != parent:
            raise InvalidInputError(f"{bag.path}: frame {child} has two parents on /tf and /tf_static: "
                                    f"{parent_of[child]} and {parent}")
        parent_of[child] = parent
    frames = set(parent_of) | set(parent_of.values())
    for name, option in ((base, "--base-frame"), (flange, "--flange-frame")):
        if name not in frames:
            raise InvalidInputError(f"{bag.path}: frame {name} ({option}) never appears on /tf or /tf_static "
                                    f"(frames: {', '.join(sorted(frames)[:12]) or 'none'})")

    def up(frame: str) -> list[str]:
        out = [frame]
        while out[-1] in parent_of and len(out) <= len(parent_of):
            out.append(parent_of[out[-1]])
        return out

    ub, uf = up(base), up(flange)
    common = next((f for f in uf if f in ub), None)
    if common is None:
        raise InvalidInputError(f"{bag.path}: frames {base} and {flange} never connect on /tf and /tf_static "
                                f"({base} -> {' -> '.join(ub[1:]) or 'no parent'}; "
                                f"{flange} -> {' -> '.join(uf[1:]) or 'no parent'})")
    edges = [((ub[k + 1], ub[k]), True) for k in range(ub.index(common))]       # base up to the ancestor
    down = [((uf[k + 1], uf[k]), False) for k in range(uf.index(common))]       # ancestor down to flange
    return edges + down[::-1]


def compose_chain(p: FirstPass, chain: list[tuple[tuple[str, str], bool]],
             t_ns: NDArray[np.int64]) -> tuple[Array, NDArray[np.bool_]]:
    """``base_T_flange`` at the stamps, and where every moving link has samples around them."""
    T = np.broadcast_to(np.eye(4), (len(t_ns), 4, 4)).copy()
    ok = np.ones(len(t_ns), dtype=bool)
    for edge, inverted in chain:
        if edge in p.tracks:
            E, inside = p.tracks[edge].at(t_ns)
            ok &= inside
        else:
            E = np.broadcast_to(p.static[edge], (len(t_ns), 4, 4))
        T = T @ (inv_T(E) if inverted else E)
    return T, ok


def still_runs(base_T_flange: Array, still_m: float, still_rad: float) -> list[tuple[int, int]]:
    """Maximal runs ``[k, j)`` of poses within ``still_m`` and ``still_rad`` of the run's first pose.

    Each run starts where the previous one broke.  ``|R_k - R_j|_F = 2 sqrt(2) sin(theta / 2)``
    gives the angle without an arccos (accurate for the small angles compared here).
    """
    n = len(base_T_flange)
    runs = []
    k = 0
    lim_F = 2.0 * math.sqrt(2.0) * math.sin(min(still_rad, math.pi) / 2.0)
    while k < n:
        j, width = k + 1, 8
        while j < n:
            hi = min(n, j + width)
            dt = np.linalg.norm(base_T_flange[j:hi, :3, 3] - base_T_flange[k, :3, 3], axis=1)
            dR = np.linalg.norm(base_T_flange[j:hi, :3, :3] - base_T_flange[k, :3, :3], axis=(1, 2))
            bad = np.flatnonzero((dt > still_m) | (dR > lim_F))
            if bad.size:
                j += int(bad[0])
                break
            j, width = hi, width * 2
        runs.append((k, j))
        k = j
    return runs
