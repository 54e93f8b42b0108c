r"""Does a pose keep the point in view, robustly to a rough guess?

A planned station must keep the point in front of the camera, inside the image by the margin
and (through a lens) within the lens' monotonic radius, not only at the guess but at every
truth the guess may be off from: the hand-eye rotation by up to :data:`ROUGH_ROTATION_RAD`,
its translation by up to :data:`ROUGH_TRANSLATION_M`, the focal length by up to
:data:`ROUGH_FOCAL` and the start distance by up to :data:`ROUGH_DISTANCE` (issue 12), all at
once, each perturbed scene kept consistent with the start observation (the point still seen at
the start pixel).  The rough set is a product of two balls and two intervals.

:func:`check_view` finds, for each pose and each side of the view (left, right, top, bottom,
depth, lens radius), the truth in the rough set that moves the point furthest towards it, by
maximising the exact (nonlinear) projection (:func:`worst_case`: the first-order maximiser,
then :data:`WORST_CASE_ITERATIONS` - 1 conditional-gradient steps), and keeps the pose where
that worst excursion, padded by :data:`WORST_CASE_PAD` of the first-order one, stays inside.
Sides the point is far from (more than :data:`FAR_SIDE` first-order excursions away) cannot be
reached and are not searched.  The 16 extreme single perturbations are checked exactly as well.

On the benchmark's scenes (benchmarks/plan.py: candidate poses of 12 scenes, 18,000 (pose,
side) pairs, pinhole and through a k1 = -0.3 lens) the worst excursion is 0.68-1.66 times the
first-order one (median 1.02-1.04, 99 % below 1.27): the earlier rule, first order times 1.4,
was too wide for most poses and too narrow for a few (below 1 % of the pool's poses, by up to
21 %).

With a stated error (the request's ``guess_sigma``, issue 22; or after a calibration, its own
covariance: ``plan --add``) the set is instead the ellipsoid of :data:`VIEW_Z` sigmas of a
Gaussian error (:meth:`Roughness.gaussian`), searched the same way: a side the point keeps
over it, it keeps with probability ``1 - Q(z)`` at first order (:func:`loss_probability` gives
each station's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..core.camera import Intrinsics, Lens
from ..io.dataset import Setup, moving_frame
from ..core.geometry import exp_se3, exp_so3_many, skew
from .model import Guess, guess_point, pixels, radius_limit

Array = NDArray[np.float64]

#: how rough the guess may be (issue 12): the plan keeps the point in view with the hand-eye
#: rotation off by 10 deg, its translation by 2 cm, the focal length by 10 % and the start
#: distance by 10 %
ROUGH_ROTATION_RAD = math.radians(10.0)
ROUGH_TRANSLATION_M = 0.02
ROUGH_FOCAL = 0.10
ROUGH_DISTANCE = 0.10
#: the guess' start distance, 1 sigma (relative), where the request states ``guess_sigma`` (which
#: has no key for it)
GUESS_SIGMA_DISTANCE = 0.05
#: the robust view from ``guess_sigma``: the ellipsoid's radius in sigmas (each side of the view
#: kept with probability 1 - Q(z) at first order; benchmarks/plan.py measures the trade)
VIEW_Z = 2.25
#: the worst-case search: the first-order maximiser, then this many - 1 conditional-gradient
#: steps.  Measured against 8 steps on the 18,000 (pose, side) pairs above: after 3 the search
#: falls short of it by at most 5.5 % of the first-order excursion (pinhole; 12 % through the
#: lens; 99.9 % of the pairs: 2.5 % and 3.1 %); after 2, by up to 9 % and 25 %
WORST_CASE_ITERATIONS = 3
#: the worst excursion found is padded by this fraction of the first-order one (for what the
#: search may still miss, above)
WORST_CASE_PAD = 0.15
#: a side more than this many first-order excursions away is out of reach (the largest worst
#: excursion measured is 1.7 of them): not searched
FAR_SIDE = 2.5
#: the point must stay at least this fraction of the start distance in front of every camera
MIN_DEPTH_FRACTION = 0.25
#: the sides of the view: (coordinate of [u, v, z, r], the direction that loses the point)
SIDES = ((0, -1.0), (0, 1.0), (1, -1.0), (1, 1.0), (2, -1.0), (3, 1.0))

_STEPS = np.r_[[1e-5] * 3, [1e-6] * 3, 1e-6, 1e-6]   # finite-difference steps of theta


@dataclass(frozen=True, kw_only=True, eq=False)
class Roughness:
    """How far the truth may be from the guess: the set the view is kept over.

    By default (``covariance`` None) the worst case over a product of balls: the hand-eye
    rotation within ``rotation_rad``, its translation within ``translation_m``, the focal length
    within ``focal`` (relative) and the start distance within ``distance`` (relative), all at
    once.  With ``covariance`` (8, 8), the 1-sigma covariance of ``theta = [dr (3), dt (3),
    dfocal, ddistance]``: the ellipsoid ``theta^T covariance^-1 theta <= z^2`` (:meth:`gaussian`),
    whose worst excursion of a linear function is ``z`` of its standard deviations: a side of
    the view the point keeps over it, it keeps with probability ``1 - Q(z)`` (first order, one
    side; ``Q`` the normal tail) under a Gaussian guess error of that covariance.
    """

    rotation_rad: float = ROUGH_ROTATION_RAD
    translation_m: float = ROUGH_TRANSLATION_M
    focal: float = ROUGH_FOCAL           # relative
    distance: float = ROUGH_DISTANCE     # relative, of the start distance
    covariance: Array | None = None      # (8, 8) of theta, 1 sigma: the ellipsoid instead of the balls
    z: float = 1.0                       # the ellipsoid's radius in sigmas

    @classmethod
    def gaussian(cls, covariance: Array, z: float) -> Roughness:
        """The ellipsoid of ``z`` sigmas of ``covariance`` (8, 8; positive semi-definite)."""
        C = 0.5 * (np.asarray(covariance, dtype=np.float64) + np.asarray(covariance, dtype=np.float64).T)
        if C.shape != (8, 8) or not np.all(np.isfinite(C)) or np.linalg.eigvalsh(C).min() < -1e-12 * max(C.max(), 1e-300):
            raise ValueError("Roughness.gaussian: expected a finite positive semi-definite 8x8 covariance")
        if not (np.isfinite(z) and z > 0):
            raise ValueError(f"Roughness.gaussian: expected a positive z, got {z!r}")
        return cls(covariance=C, z=float(z))

    @property
    def ellipsoid(self) -> bool:
        return self.covariance is not None

    def sizes(self) -> Array:
        """(8,) the radius of each component of ``theta`` (the balls' for their three; the
        ellipsoid's extent along each axis)."""
        if self.covariance is not None:
            # theta = a e_j lies in the ellipsoid for |a| <= z / sqrt((C^+)_jj)
            d = np.diag(np.linalg.pinv(self.covariance, hermitian=True))
            return np.where(d > 0, self.z / np.sqrt(np.where(d > 0, d, 1.0)), 0.0)
        return np.r_[[self.rotation_rad] * 3, [self.translation_m] * 3, self.focal, self.distance]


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


def _exp_se3_many(xi: Array) -> Array:
    """:func:`geometry.exp_se3` of a stack of tangents (m, 6) -> (m, 4, 4)."""
    w, v = xi[:, :3], xi[:, 3:]
    theta = np.linalg.norm(w, axis=1)[:, None, None]
    K = skew(w)
    small = theta < 1e-8
    t = np.where(small, 1.0, theta)
    a = np.where(small, 0.5, (1 - np.cos(t)) / t**2)
    b = np.where(small, 1.0 / 6.0, (t - np.sin(t)) / t**3)
    V = np.eye(3) + a * K + b * (K @ K)
    out = np.zeros((len(xi), 4, 4))
    out[:, :3, :3] = exp_so3_many(w)
    out[:, :3, 3] = np.einsum("nij,nj->ni", V, v)
    out[:, 3, 3] = 1.0
    return out


def _perturbed_many(setup: Setup, T0: Array, guess: Guess, uv0: Array, d0: float,
                    theta: Array) -> tuple[Array, Array, Array]:
    """:func:`_perturbed` of a stack of perturbations ``theta`` (m, 8): ``m_T_c`` (m, 4, 4),
    ``K5`` (m, 5) and ``w_p`` (m, 3)."""
    m = len(theta)
    m_T_c = guess.m_T_camera @ _exp_se3_many(theta[:, :6])
    K = np.tile(guess.intrinsics.vector(), (m, 1))
    K[:, 0:2] *= 1.0 + theta[:, 6:7]
    # the start ray depends on the focal change alone: one (undistortion) per distinct value
    scales, which = np.unique(theta[:, 6], return_inverse=True)
    fx, fy, sk, cx, cy = guess.intrinsics.vector()
    y = (uv0[1] - cy) / (fy * (1.0 + scales))
    xy = np.column_stack([(uv0[0] - cx - sk * y) / (fx * (1.0 + scales)), y])
    if guess.lens is not None:
        xy = guess.lens.undistort(xy)
    ray = np.column_stack([xy, np.ones(len(scales))])[which.reshape(-1)]
    c_p = (d0 * (1.0 + theta[:, 7]) / np.linalg.norm(ray, axis=1))[:, None] * ray
    w_T_c0 = moving_frame(setup, T0[None])[0] @ m_T_c
    w_p = np.einsum("nij,nj->ni", w_T_c0[:, :3, :3], c_p) + w_T_c0[:, :3, 3]
    return m_T_c, K, w_p


def _coordinates(w_T_m: Array, m_T_c: Array, K: Array, w_p: Array, lens: Lens | None) -> Array:
    """(m, 4): ``[u, v, z, r]`` (pixel through ``lens``, depth, normalised radius) at each station
    ``w_T_m[i]`` in its own scene ``(m_T_c[i], K[i], w_p[i])``."""
    w_T_c = w_T_m @ m_T_c
    c_p = np.einsum("nji,nj->ni", w_T_c[:, :3, :3], w_p - w_T_c[:, :3, 3])
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = c_p[:, :2] / c_p[:, 2:3]
        r = np.hypot(xy[:, 0], xy[:, 1])
        xy_d = xy if lens is None else lens.distort(xy)
    u = K[:, 0] * xy_d[:, 0] + K[:, 2] * xy_d[:, 1] + K[:, 3]
    v = K[:, 1] * xy_d[:, 1] + K[:, 4]
    return np.column_stack([u, v, c_p[:, 2], r])


def _at_guess(w_T_m: Array, guess: Guess) -> Array:
    n = len(w_T_m)
    return _coordinates(w_T_m, np.broadcast_to(guess.m_T_camera, (n, 4, 4)), np.tile(guess.intrinsics.vector(), (n, 1)),
                        np.tile(guess.w_p_point, (n, 1)), guess.lens)


def perturbed_scenes(setup: Setup, T0: Array, guess: Guess, uv0: Array, d0: float,
                     rough: Roughness) -> list[tuple[Array, Array, Array]]:
    """The perturbed scenes :func:`check_view` shares between poses: 16 for the central
    differences at the guess (+-step of each theta), then the 16 extreme single perturbations."""
    out = []
    for amount in (_STEPS, rough.sizes()):
        for j in range(8):
            for sgn in (1.0, -1.0):
                e = np.zeros(8)
                e[j] = sgn * amount[j]
                out.append(_perturbed(setup, T0, guess, uv0, d0, e))
    return out


def jacobian(w_T_m: Array, guess: Guess, scenes: list[tuple[Array, Array, Array]]) -> Array:
    """(n, 4, 8) ``d [u, v, z, r] / d theta`` at the guess, by central differences over the first
    16 of :func:`perturbed_scenes`."""
    J = np.empty((len(w_T_m), 4, 8))
    for j in range(8):
        out = []
        for m_T_c, K, w_p in scenes[2 * j:2 * j + 2]:
            uv_j, z_j, r_j = pixels(w_T_m, m_T_c, K, w_p, guess.lens)
            out.append(np.column_stack([uv_j, z_j, r_j]))
        J[:, :, j] = (out[0] - out[1]) / (2 * _STEPS[j])
    return J


def first_order(J: Array, rough: Roughness) -> Array:
    """(n, 4) the first-order worst excursion of each of ``[u, v, z, r]`` over the rough set:
    ``sum_g rho_g |J_g|`` (a ball's radius times the gradient's norm; an interval's times its
    absolute value), or over the ellipsoid ``z sqrt(J C J^T)`` -- the same towards either side."""
    if rough.covariance is not None:
        return rough.z * np.sqrt(np.clip(np.einsum("nck,kl,ncl->nc", J, rough.covariance, J), 0.0, None))
    return (rough.rotation_rad * np.linalg.norm(J[:, :, 0:3], axis=2)
            + rough.translation_m * np.linalg.norm(J[:, :, 3:6], axis=2)
            + rough.focal * np.abs(J[:, :, 6]) + rough.distance * np.abs(J[:, :, 7]))


def _maximiser(G: Array, rough: Roughness) -> Array:
    """The perturbations (m, 8) of the rough set that maximise the linear functions ``G (m, 8)``:
    the balls' points along their gradients, the intervals' ends; on the ellipsoid,
    ``z C g / sqrt(g^T C g)``."""
    if rough.covariance is not None:
        CG = G @ rough.covariance                                  # C symmetric
        s = np.sqrt(np.clip(np.einsum("nk,nk->n", G, CG), 0.0, None))[:, None]
        return rough.z * np.divide(CG, s, out=np.zeros_like(CG), where=s > 0)
    out = np.zeros_like(G)
    for sl, rho in ((slice(0, 3), rough.rotation_rad), (slice(3, 6), rough.translation_m)):
        g = G[:, sl]
        norm = np.linalg.norm(g, axis=1, keepdims=True)
        out[:, sl] = rho * np.divide(g, norm, out=np.zeros_like(g), where=norm > 0)
    out[:, 6] = rough.focal * np.sign(G[:, 6])
    out[:, 7] = rough.distance * np.sign(G[:, 7])
    return out


def worst_case(setup: Setup, w_T_m: Array, guess: Guess, T0: Array, uv0: Array, d0: float, sides: Array,
               rough: Roughness = Roughness(), *, J: Array | None = None, iterations: int = WORST_CASE_ITERATIONS,
               theta0: Array | None = None) -> tuple[Array, Array]:
    """The largest excursion (m,) of the point at each pose ``w_T_m[k]`` (m, 4, 4) towards its
    side ``sides[k]`` (a coordinate of ``[u, v, z, r]`` and a direction, as in :data:`SIDES`;
    (m, 2)) over the rough set, and the truth (m, 8) that gives it.

    A conditional-gradient ascent on the exact coordinate: from the maximiser of its
    linearisation at the guess (``J``: (m, 4, 8), :func:`jacobian`), or at ``theta0`` (m, 8),
    each step moves to the maximiser of the linearisation at the current truth (forward
    differences); the best value seen is returned (in the coordinate's units: px, m, or
    normalised radius).  Vectorised over the poses, the sides and the finite differences."""
    sides = np.asarray(sides, dtype=np.float64).reshape(-1, 2)
    m = len(w_T_m)
    c, sgn = sides[:, 0].astype(int), sides[:, 1]
    lens = guess.lens
    f0 = _at_guess(w_T_m, guess)[np.arange(m), c]
    steps = np.diag(_STEPS)                                     # (8, 8)

    def value(theta: Array, rep: int = 1) -> Array:
        poses = np.repeat(w_T_m, rep, axis=0) if rep > 1 else w_T_m
        cc = np.repeat(c, rep)
        got = _coordinates(poses, *_perturbed_many(setup, T0, guess, uv0, d0, theta), lens)[np.arange(len(cc)), cc]
        return np.repeat(sgn, rep) * (got - np.repeat(f0, rep))

    def gradient(theta: Array, at: Array) -> Array:
        """Forward differences from ``at = value(theta)`` (the maximiser needs only the gradient's
        direction: their O(step) error is far below what moves it)."""
        v = value((theta[:, None, :] + steps[None]).reshape(-1, 8), 8).reshape(m, 8)
        return (v - at[:, None]) / _STEPS

    if theta0 is None:
        if J is None:
            J = jacobian(w_T_m, guess, perturbed_scenes(setup, T0, guess, uv0, d0, rough))
        theta = _maximiser(sgn[:, None] * J[np.arange(m), c, :], rough)
    else:
        theta0 = np.asarray(theta0, dtype=np.float64)
        theta = _maximiser(gradient(theta0, value(theta0)), rough)
    best, best_theta = np.full(m, -np.inf), np.zeros((m, 8))
    for it in range(iterations):
        raw = value(theta)
        val = np.nan_to_num(raw, nan=np.inf)                    # a NaN (no image of the lens) is the worst
        better = val > best
        best = np.where(better, val, best)
        best_theta[better] = theta[better]
        if it + 1 < iterations:
            theta = _maximiser(np.nan_to_num(gradient(theta, raw)), rough)
    return best, best_theta


class _Check(NamedTuple):
    ok: NDArray[np.bool_]
    uv: Array            # (n, 2) at the guess
    depth: Array         # (n,)
    bound_px: Array      # (n, 2) the padded worst excursion of u and v (the larger side's)


def check_view(setup: Setup, w_T_m: Array, guess: Guess, image_size: tuple[int, int], margin_px: float,
               T0: Array, uv0: Array, d0: float, rough: Roughness = Roughness(), *,
               scenes: list[tuple[Array, Array, Array]] | None = None) -> _Check:
    """Which poses keep the point in front (at least :data:`MIN_DEPTH_FRACTION` of ``d0``),
    inside the image by ``margin_px`` and within the lens' monotonic radius, for every truth of
    the rough set (module docstring).

    Each side's slack at the guess must exceed the first-order excursion (a cheap screen), and,
    where it is within :data:`FAR_SIDE` of them, the worst excursion :func:`worst_case` finds
    plus :data:`WORST_CASE_PAD` of the first-order one.  The 16 extreme single perturbations are
    then checked exactly as well.
    """
    w, h = image_size
    lens = guess.lens
    r_max = radius_limit(lens)
    uv, z, r = pixels(w_T_m, guess.m_T_camera, guess.intrinsics.vector(), guess.w_p_point, lens)
    sc = scenes if scenes is not None else perturbed_scenes(setup, T0, guess, uv0, d0, rough)
    J = jacobian(w_T_m, guess, sc)
    b = first_order(J, rough)
    f = np.column_stack([uv, z, r])
    limits = {(0, -1.0): margin_px, (0, 1.0): w - 1 - margin_px, (1, -1.0): margin_px, (1, 1.0): h - 1 - margin_px,
              (2, -1.0): MIN_DEPTH_FRACTION * d0, (3, 1.0): r_max}
    sides = [s for s in SIDES if np.isfinite(limits[s])]
    with np.errstate(invalid="ignore"):
        slack = {s: s[1] * (limits[s] - f[:, s[0]]) for s in sides}   # how far the point may move that way
        ok = np.all([slack[s] > b[:, s[0]] for s in sides], axis=0)
    excursion = b[:, :2].copy()
    pairs = [(i, s) for s in sides for i in np.flatnonzero(ok & (slack[s] < FAR_SIDE * b[:, s[0]]))]
    if pairs:   # the sides within reach, searched together
        idx = np.array([i for i, _ in pairs])
        sd = np.array([s for _, s in pairs])
        worst, _ = worst_case(setup, w_T_m[idx], guess, T0, uv0, d0, sd, rough, J=J[idx])
        col = sd[:, 0].astype(int)
        padded = np.maximum(worst, b[idx, col]) + WORST_CASE_PAD * b[idx, col]
        sl = np.array([slack[s][i] for i, s in pairs])
        bad = ~(sl > padded)
        ok[idx[bad]] = False
        uvs = col < 2
        np.maximum.at(excursion, (idx[uvs], col[uvs]), padded[uvs])
    for m_T_c, K, w_p in sc[16:]:
        uv_j, z_j, r_j = pixels(w_T_m, m_T_c, K, w_p, lens)
        ok &= _inside(uv_j, z_j, r_j, w, h, margin_px, d0, r_max)
    return _Check(ok=ok, uv=uv, depth=z, bound_px=excursion)


def loss_probability(setup: Setup, w_T_m: Array, guess: Guess, image_size: tuple[int, int], margin_px: float,
                     T0: Array, uv0: Array, d0: float, rough: Roughness) -> tuple[Array, Array]:
    """(n,) the first-order probability that each station's point leaves the margin, and (n,)
    that it leaves the image, under a Gaussian guess error of ``rough.covariance`` (the
    ellipsoid's; the sides' probabilities added: an upper bound).  Zeros for the worst case
    (``rough`` without a covariance: nothing in that set loses the margin)."""
    n = len(w_T_m)
    if rough.covariance is None:
        return np.zeros(n), np.zeros(n)
    w, h = image_size
    uv, _, _ = pixels(w_T_m, guess.m_T_camera, guess.intrinsics.vector(), guess.w_p_point, guess.lens)
    J = jacobian(w_T_m, guess, perturbed_scenes(setup, T0, guess, uv0, d0, rough))
    sd = np.sqrt(np.clip(np.einsum("nck,kl,ncl->nc", J[:, :2], rough.covariance, J[:, :2]), 0.0, None))
    tail = np.vectorize(lambda x: 0.5 * math.erfc(x / math.sqrt(2.0)))
    out = []
    for m in (margin_px, 0.0):
        slack = np.stack([uv[:, 0] - m, w - 1 - m - uv[:, 0], uv[:, 1] - m, h - 1 - m - uv[:, 1]], axis=1)
        s = np.repeat(sd, 2, axis=1)       # [u, u, v, v]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(s > 0, slack / s, np.inf)
        out.append(np.minimum(1.0, tail(x).sum(axis=1)))
    return out[0], out[1]


def _inside(uv: Array, z: Array, r: Array, w: int, h: int, margin: float, d0: float, r_max: float) -> NDArray[np.bool_]:
    with np.errstate(invalid="ignore"):
        ok = ((z > MIN_DEPTH_FRACTION * d0) & (uv[:, 0] >= margin) & (uv[:, 0] <= w - 1 - margin)
              & (uv[:, 1] >= margin) & (uv[:, 1] <= h - 1 - margin))
        if np.isfinite(r_max):      # through a lens: within its monotonic radius
            ok &= r < r_max
    return ok


__all__ = ["loss_probability", "GUESS_SIGMA_DISTANCE", "VIEW_Z", "FAR_SIDE", "MIN_DEPTH_FRACTION", "ROUGH_DISTANCE", "ROUGH_FOCAL", "ROUGH_ROTATION_RAD",
           "ROUGH_TRANSLATION_M", "Roughness", "SIDES", "WORST_CASE_ITERATIONS", "WORST_CASE_PAD", "check_view",
           "first_order", "jacobian", "perturbed_scenes", "worst_case"]
