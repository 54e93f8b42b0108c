r"""Does a pose keep the point in view, robustly to a rough guess?

A planned station must keep the point in front of the camera, inside the image by the margin
and (through a lens) within the lens' monotonic radius, not only at the guess but at every
truth the guess may be off from: the hand-eye rotation by :data:`ROUGH_ROTATION_RAD`, its
translation by :data:`ROUGH_TRANSLATION_M`, the focal length by :data:`ROUGH_FOCAL` and the
start distance by :data:`ROUGH_DISTANCE` (issue 12), each perturbed scene kept consistent with
the start observation (the point still seen at the start pixel).  :func:`check_view` widens the
margin by the first-order worst case over that set (times :data:`SAFETY`) and checks the 16
extreme single perturbations exactly as well.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..camera import Intrinsics
from ..dataset import Setup
from ..geometry import exp_se3
from .model import Guess, guess_point, pixels, radius_limit

Array = NDArray[np.float64]

#: how rough the guess may be (issue 12): the plan keeps the point in view with the hand-eye
#: rotation off by 10 deg, its translation by 2 cm, the focal length by 10 % and the start
#: distance by 10 %
ROUGH_ROTATION_RAD = math.radians(10.0)
ROUGH_TRANSLATION_M = 0.02
ROUGH_FOCAL = 0.10
ROUGH_DISTANCE = 0.10
#: the first-order worst-case pixel shift is inflated by this for the higher-order terms: with
#: 1.25, 3 of 24,000 (planned station, truth) pairs with all four roughnesses at full size lost
#: the margin by up to 9 px; with 1.4, none (benchmarks/plan.py measures it)
SAFETY = 1.4
#: the point must stay at least this fraction of the start distance in front of every camera
MIN_DEPTH_FRACTION = 0.25


@dataclass(frozen=True, kw_only=True)
class Roughness:
    """How far the truth may be from the guess (1 worst case, not a sigma)."""

    rotation_rad: float = ROUGH_ROTATION_RAD
    translation_m: float = ROUGH_TRANSLATION_M
    focal: float = ROUGH_FOCAL           # relative
    distance: float = ROUGH_DISTANCE     # relative, of the start distance


def _perturbed(setup: Setup, T0: Array, guess: Guess, uv0: Array, d0: float, theta: Array) -> tuple[Array, Array, Array]:
    """(m_T_c, K5, w_p) of a scene perturbed by ``theta = [dr (3), dt (3), dfocal, ddistance]``
    (hand-eye right perturbation, relative focal and distance changes), still consistent with the
    start observation (the point at ``uv0`` at distance ``d0 (1 + ddistance)``); the lens is the
    guess'."""
    m_T_c = guess.m_T_camera @ exp_se3(theta[:6])
    K = guess.intrinsics.vector().copy()
    K[0:2] *= 1.0 + theta[6]
    w_p = guess_point(setup, T0, m_T_c, Intrinsics.from_vector(K), uv0, d0 * (1.0 + theta[7]), guess.lens)
    return m_T_c, K, w_p


class _Check(NamedTuple):
    ok: NDArray[np.bool_]
    uv: Array            # (n, 2) at the guess
    depth: Array         # (n,)
    bound_px: Array      # (n, 2) first-order worst-case shift of u and v, inflated by SAFETY


_STEPS = np.r_[[1e-5] * 3, [1e-6] * 3, 1e-6, 1e-6]   # finite-difference steps of theta


def perturbed_scenes(setup: Setup, T0: Array, guess: Guess, uv0: Array, d0: float,
           rough: Roughness) -> list[tuple[Array, Array, Array]]:
    """The perturbed scenes :func:`check_view` needs (they do not depend on the poses): 16 for the
    central differences (+-step of each theta), then the 16 extreme single perturbations."""
    sizes = np.r_[[rough.rotation_rad] * 3, [rough.translation_m] * 3, rough.focal, rough.distance]
    out = []
    for amount in (_STEPS, sizes):
        for j in range(8):
            for sgn in (1.0, -1.0):
                e = np.zeros(8)
                e[j] = sgn * amount[j]
                out.append(_perturbed(setup, T0, guess, uv0, d0, e))
    return out


def check_view(setup: Setup, w_T_m: Array, guess: Guess, image_size: tuple[int, int], margin_px: float,
               T0: Array, uv0: Array, d0: float, rough: Roughness = Roughness(), *,
               scenes: list[tuple[Array, Array, Array]] | None = None) -> _Check:
    """Which poses keep the point in front, inside the image by ``margin_px`` and within the
    lens' monotonic radius, robustly.

    The pixel (and the depth, and the normalised radius) at a pose is a function of the
    perturbation ``theta`` of :func:`_perturbed`; its first-order worst case over the rough set
    (rotation ball of ``rough.rotation_rad``, translation ball of ``rough.translation_m``, focal
    and distance intervals) is, per coordinate, ``sum_g rho_g |J_g row|``; it widens the margin
    (times :data:`SAFETY`).  The 16 extreme single perturbations are then checked exactly as well.
    """
    n = len(w_T_m)
    w, h = image_size
    lens = guess.lens
    r_max = radius_limit(lens)
    uv, z, r = pixels(w_T_m, guess.m_T_camera, guess.intrinsics.vector(), guess.w_p_point, lens)
    sc = scenes if scenes is not None else perturbed_scenes(setup, T0, guess, uv0, d0, rough)
    J = np.empty((n, 4, 8))   # d(u, v, z, r) / d theta
    for j in range(8):
        out = []
        for m_T_c, K, w_p in sc[2 * j:2 * j + 2]:
            uv_j, z_j, r_j = pixels(w_T_m, m_T_c, K, w_p, lens)
            out.append(np.column_stack([uv_j, z_j, r_j]))
        J[:, :, j] = (out[0] - out[1]) / (2 * _STEPS[j])
    bound = (rough.rotation_rad * np.linalg.norm(J[:, :, 0:3], axis=2)
             + rough.translation_m * np.linalg.norm(J[:, :, 3:6], axis=2)
             + rough.focal * np.abs(J[:, :, 6]) + rough.distance * np.abs(J[:, :, 7])) * SAFETY
    ok = _inside(uv, z, r, bound[:, :2], bound[:, 2], bound[:, 3], w, h, margin_px, d0, r_max)
    for m_T_c, K, w_p in sc[16:]:
        uv_j, z_j, r_j = pixels(w_T_m, m_T_c, K, w_p, lens)
        ok &= _inside(uv_j, z_j, r_j, 0.0, 0.0, 0.0, w, h, margin_px, d0, r_max)
    return _Check(ok=ok, uv=uv, depth=z, bound_px=bound[:, :2])


def _inside(uv: Array, z: Array, r: Array, b_uv: Array | float, b_z: Array | float, b_r: Array | float, w: int,
            h: int, margin: float, d0: float, r_max: float) -> NDArray[np.bool_]:
    b_uv = np.broadcast_to(b_uv, uv.shape)
    with np.errstate(invalid="ignore"):
        ok = ((z - b_z > MIN_DEPTH_FRACTION * d0) & (uv[:, 0] - b_uv[:, 0] >= margin)
              & (uv[:, 0] + b_uv[:, 0] <= w - 1 - margin) & (uv[:, 1] - b_uv[:, 1] >= margin)
              & (uv[:, 1] + b_uv[:, 1] <= h - 1 - margin))
        if np.isfinite(r_max):      # through a lens: within its monotonic radius
            ok &= r + b_r < r_max
    return ok


__all__ = ["MIN_DEPTH_FRACTION", "ROUGH_DISTANCE", "ROUGH_FOCAL", "ROUGH_ROTATION_RAD", "ROUGH_TRANSLATION_M",
           "Roughness", "SAFETY", "check_view", "perturbed_scenes"]
