r"""A start for one fixed point in free motions, where the camera is known (issue 10).

The seed's closed form (``closed_form.py``) needs pure translations of the flange; a capture in
free motions has none.  Where the dataset gives the camera (``camera``, with or without
``sigma``, or ``camera_info``), each station's pixel is a bearing ray instead: undistorted
through the known lens and normalised, :math:`r_i = K^{-1} [u_i, v_i, 1]^T / |.|` in the camera
frame.  With the moving frame ``w_T_m[i] = (R_i, t_i)`` (METHOD.md: ``base_T_flange`` eye-in-hand,
``flange_T_base`` eye-to-hand), the hand-eye ``m_T_c = (R, t)`` and the point ``w_p``:

.. math:: w_p = R_i (t + d_i R r_i) + t_i, \qquad d_i > 0 .

For a given ``R`` the unknowns ``(w_p, t)`` enter linearly: the point must lie on the station's
world ray :math:`a_i = R_i R r_i`, so :math:`(I - a_i a_i^T)(w_p - R_i t - t_i) = 0` (3 rows of
rank 2 each; METHOD.md's step 2 for any rotation).  The start is a global search over the
rotation that needs no guess:

1. a deterministic, near-uniform set of rotations (:data:`N_SAMPLES` super-Fibonacci samples of
   SO(3), Alexa 2022, doi:10.1109/CVPR52688.2022.00811; every rotation is within 13.4 deg of one of
   them, measured over 3000 random rotations),
   plus a hint where the caller has one (never required);
2. for each, ``(w_p, t)`` by linear least squares (a 6 x 6 system, all samples at once), scored
   by the reprojection cost of every station truncated at :data:`SEARCH_TRUNCATION_FX` x fx (a
   point behind a camera counts fully), on at most :data:`MAX_SEARCH_STATIONS` stations;
3. the best few distinct rotations (:data:`KEEP_SEEDS`, at least :data:`SEED_SEPARATION_RAD`
   apart) are polished: linear solves reweighted by the ranges, Levenberg-Marquardt on the
   reprojection over the 9 unknowns (hand-eye and point, the camera held at the dataset's
   values) with Cauchy weights whose scale shrinks to ``threshold_px``, then plain least squares
   on the stations within ``threshold_px`` (MSAC-scored);
4. the polished starts with distinct consensus sets, best first, are the consensus the robust
   refinement starts from (``robust.Consensus``), exactly as the closed form's would be.

The camera is held at the dataset's values here; the factor graph then refines everything with
the dataset's priors (a camera with ``sigma`` moves within it).

Identifiability: 9 unknowns (more where the camera has a prior or a lens is estimated), 2 per
station, and rotations about at least two non-parallel axes (about one axis the hand-eye
translation along it is undetermined, as for the closed form).  :func:`check_free_motions`
says what is missing.

Numpy only; usable alone through :func:`free_motion_start`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..core.camera import Intrinsics
from .closed_form import MIN_AXIS_SPREAD, MIN_ROTATION_RAD, ClosedForm, Motions, axis_spread
from ..errors import DegenerateMotionError
from ..core.geometry import exp_se3, make_T, quat_xyzw_to_matrix
from ..core.projection import PINHOLE, camera_points, jacobians, project
from .robust import Consensus

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: rotations tried by the global search (super-Fibonacci samples of SO(3)): their covering
#: radius is 13.4 deg (measured); the polish converges from farther than that on the scenes of
#: benchmarks/free_start.py
N_SAMPLES = 4096
#: the best distinct sampled rotations that are polished
KEEP_SEEDS = 6
#: two polished seeds are at least this far apart (about the samples' covering radius)
SEED_SEPARATION_RAD = math.radians(20.0)
#: the global search and the polish of its seeds use at most this many stations (evenly spread
#: over the capture); the best starts are then fitted to all
MAX_SEARCH_STATIONS = 200
#: starts with distinct consensus sets handed to the robust refinement
KEEP_STARTS = 3
#: reweighted linear solves per seed
IRLS_ROUNDS = 3
#: Levenberg-Marquardt runs with Cauchy weights (their scale shrinking to the threshold), and
#: the iterations of each run
CAUCHY_ROUNDS = 6
GN_ITERATIONS = 30
#: the global search scores a rotation by its reprojection cost truncated at this fraction of fx
#: (about 14 deg): far from the truth every station is many pixels off, and a truncation at the
#: inlier threshold would flatten the cost to a plateau between the samples
SEARCH_TRUNCATION_FX = 0.25
#: at least this many stations, whatever the unknowns (9 unknowns: 12 equations, 3 to spare)
MIN_FREE_STATIONS = 6
#: samples per block of the vectorised search (memory: block x stations x 3 floats)
_BLOCK_ELEMENTS = 200_000


@dataclass(frozen=True, kw_only=True)
class FreeStart:
    """What the free-motion start found."""

    consensus: Consensus      # the starts for the robust refinement, best first
    share: float              # share of the stations within the threshold of the best start
    samples: int              # rotations tried by the global search
    note: str                 # what the result says about the start


def so3_samples(n: int) -> Array:
    """``n`` near-uniform rotations (n, 3, 3): super-Fibonacci spirals (Alexa 2022), deterministic."""
    phi, psi = math.sqrt(2.0), 1.533751168755204288118041
    s = np.arange(n) + 0.5
    r, R = np.sqrt(s / n), np.sqrt(1.0 - s / n)
    alpha, beta = 2.0 * np.pi * s / phi, 2.0 * np.pi * s / psi
    quat_xyzw = np.column_stack([r * np.sin(alpha), r * np.cos(alpha), R * np.sin(beta), R * np.cos(beta)])
    return quat_xyzw_to_matrix(quat_xyzw)


def bearing_rays(uv_ideal_px: Array, K5: Array) -> Array:
    """Unit rays (n, 3) in the camera frame of ideal (undistorted) pixels through ``K5``."""
    fx, fy, s, cx, cy = np.asarray(K5, dtype=np.float64)
    y = (uv_ideal_px[:, 1] - cy) / fy
    x = (uv_ideal_px[:, 0] - cx - s * y) / fx
    r = np.column_stack([x, y, np.ones(len(x))])
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def linear_point_translation(w_T_m: Array, rays: Array, m_R_c: Array,
                             weights: Array | None = None) -> tuple[Array, Array, Array]:
    r"""For each hand-eye rotation, the least-squares ``(w_p, m_t_c)`` and the ranges.

    Minimises :math:`\sum_i w_i |(I - a_i a_i^T)(w_p - R_i t - t_i)|^2` with :math:`a_i = R_i R
    r_i` (the distance of the point from each station's ray, weighted).  With :math:`G_i = [I,
    -R_i]` and :math:`b_i = G_i^T a_i = [a_i; -R r_i]` the normal matrix is :math:`\sum w_i (G_i^T
    G_i - b_i b_i^T)`, so every sample costs O(n) and all are solved at once.

    Parameters
    ----------
    w_T_m : array, shape (n, 4, 4)
        Moving-frame poses [m].
    rays : array, shape (n, 3)
        Unit bearing rays in the camera frame.
    m_R_c : array, shape (S, 3, 3)
        Hand-eye rotations to try.
    weights : array, shape (S, n), optional
        Per-station weights (0 leaves a station out); default 1.

    Returns
    -------
    w_p : array (S, 3), m_t_c : array (S, 3), range : array (S, n)
        The point, the hand-eye translation [m] and the signed distance of the point's foot
        along each station's unit ray [m] (negative: behind the camera); NaN where a sample's
        system is singular.
    """
    R_i, t_i = w_T_m[:, :3, :3], w_T_m[:, :3, 3]
    S, n = len(m_R_c), len(w_T_m)
    W = np.ones((S, n)) if weights is None else weights
    c = np.swapaxes(m_R_c @ rays.T, 1, 2)                         # R r_i, moving frame (S, n, 3)
    a = np.einsum("nij,snj->sni", R_i, c, optimize=True)          # world rays (S, n, 3)
    b = np.concatenate([a, -c], axis=2)                          # (S, n, 6)
    H = np.zeros((S, 6, 6))
    sw = W.sum(axis=1)
    H[:, :3, :3] = H[:, 3:, 3:] = sw[:, None, None] * np.eye(3)
    WR = np.einsum("sn,nij->sij", W, R_i, optimize=True)
    H[:, :3, 3:] = -WR
    H[:, 3:, :3] = -np.swapaxes(WR, 1, 2)
    Wb = W[:, :, None] * b
    H -= np.swapaxes(Wb, 1, 2) @ b
    Gt = np.concatenate([t_i, -np.einsum("nji,nj->ni", R_i, t_i, optimize=True)], axis=1)   # G_i^T t_i (n, 6)
    g = W @ Gt - np.einsum("sni,sn->si", Wb, np.einsum("sni,ni->sn", a, t_i), optimize=True)
    x = np.full((S, 6), np.nan)
    ev = np.linalg.eigvalsh(H)                                   # H is symmetric positive semi-definite
    ok = ev[:, 0] > 1e-12 * np.maximum(ev[:, -1], 1e-300)
    if ok.any():
        x[ok] = np.linalg.solve(H[ok], g[ok][:, :, None])[:, :, 0]
    w_p, m_t_c = x[:, :3], x[:, 3:]
    r = w_p[:, None, :] - np.einsum("nij,sj->sni", R_i, m_t_c, optimize=True) - t_i[None]
    return w_p, m_t_c, np.einsum("sni,sni->sn", a, r, optimize=True)


def reprojection_px(w_T_m: Array, m_R_c: Array, m_t_c: Array, w_p: Array, K5: Array,
                    uv_ideal_px: Array) -> Array:
    """(S, n) distance [px] of each station's ideal pixel from the reprojection of each sample
    (pinhole ``K5``); ``inf`` behind the camera or where a sample has no solution."""
    R_i, t_i = w_T_m[:, :3, :3], w_T_m[:, :3, 3]
    m_p = np.einsum("nji,snj->sni", R_i, w_p[:, None, :] - t_i[None], optimize=True)   # in the moving frame
    c_p = np.einsum("sji,snj->sni", m_R_c, m_p - m_t_c[:, None, :], optimize=True)     # in the camera frame
    fx, fy, s, cx, cy = K5
    with np.errstate(all="ignore"):
        x, y = c_p[..., 0] / c_p[..., 2], c_p[..., 1] / c_p[..., 2]
        d = np.hypot(fx * x + s * y + cx - uv_ideal_px[None, :, 0], fy * y + cy - uv_ideal_px[None, :, 1])
    return np.where((c_p[..., 2] > 0) & np.isfinite(d), d, np.inf)


def check_free_motions(w_T_m: Array, motions: Motions, n_unknowns: int) -> float:
    """Check, from the poses alone, that free motions with a known camera can determine the
    calibration; returns the rotation axes' spread (:func:`closed_form.axis_spread`).

    Raises
    ------
    DegenerateMotionError
        Too few stations for the unknowns, fewer than two rotated stations, or rotations all about
        one axis; the message says what to add.
    """
    n = len(w_T_m)
    need = max(MIN_FREE_STATIONS, n_unknowns // 2 + 1)
    if n < need:
        raise DegenerateMotionError(
            f"free motions with a known camera: {n} stations, at least {need} are needed ({n_unknowns} unknowns, "
            f"2 pixel coordinates per station): add stations")
    n_rot = int(motions.is_rotation.sum())
    if n_rot < 2:
        raise DegenerateMotionError(
            f"free motions with a known camera: only {n_rot} station(s) rotate by {np.degrees(MIN_ROTATION_RAD):g} deg "
            f"or more from the reference orientation: rotate the flange about two non-parallel axes (20-40 deg)")
    spread = axis_spread(w_T_m[:, :3, :3], motions.reference, motions.is_rotation)
    if spread < MIN_AXIS_SPREAD:
        raise DegenerateMotionError(
            f"free motions with a known camera: the {n_rot} rotations are all about one axis: rotate about at "
            f"least two non-parallel axes (the hand-eye translation along a single axis is undetermined)")
    return spread


def _search(w_T_m: Array, rays: Array, uv: Array, K5: Array, R_try: Array, thr: float) -> Array:
    """(S,) truncated reprojection cost of every rotation in ``R_try`` (linear solve each)."""
    block = max(1, _BLOCK_ELEMENTS // len(w_T_m))
    cost = np.empty(len(R_try))
    for k in range(0, len(R_try), block):
        R = R_try[k:k + block]
        w_p, m_t_c, _ = linear_point_translation(w_T_m, rays, R)
        d = reprojection_px(w_T_m, R, m_t_c, w_p, K5, uv)
        cost[k:k + block] = np.sum(np.minimum(d, thr) ** 2, axis=1)
    return cost


def _distinct(R_try: Array, order: Array, k: int) -> list[int]:
    """The first ``k`` indices of ``order`` at least :data:`SEED_SEPARATION_RAD` from each other."""
    picked: list[int] = []
    cos_min = 1.0 + 2.0 * math.cos(SEED_SEPARATION_RAD)           # trace of a rotation by the separation
    for i in order:
        if all(np.einsum("ij,ij->", R_try[i], R_try[j]) < cos_min for j in picked):
            picked.append(int(i))
            if len(picked) == k:
                break
    return picked


def _distances(w_T_m: Array, uv: Array, K5: Array, m_T_c: Array, w_p: Array) -> Array:
    """(n,) reprojection distance [px] of one start (``inf`` behind a camera)."""
    return reprojection_px(w_T_m, m_T_c[None, :3, :3], m_T_c[None, :3, 3], w_p[None], K5, uv)[0]


def _lm(w_T_m: Array, uv: Array, K5: Array, m_T_c: Array, w_p: Array,
        weight: Array) -> tuple[Array, Array, Array]:
    """Weighted Levenberg-Marquardt on the reprojection over the 9 unknowns (hand-eye right
    tangent ``[rot; trans]``, point), the camera held; stations of weight 0 (or behind a camera
    at the start) do not count.  Returns ``(m_T_c, w_p, distances (n,))``."""
    K = PINHOLE.vector(K5, None)
    lay = PINHOLE.layout
    cols = np.r_[lay.indices("hand_eye"), lay.indices("point")]
    d = _distances(w_T_m, uv, K5, m_T_c, w_p)
    use = (weight > 0) & np.isfinite(d)
    cost, lam = float(np.sum(weight[use] * d[use] ** 2)), 1e-3
    sw = np.sqrt(weight[use])[:, None]
    for _ in range(GN_ITERATIONS):
        J, _ = jacobians(w_T_m[use], m_T_c, K, w_p, PINHOLE)
        e = (uv[use] - project(w_T_m[use], m_T_c, K, w_p, PINHOLE)[0]) * sw
        A = (J[:, :, cols] * sw[:, :, None]).reshape(-1, 9)
        N, g = A.T @ A, A.T @ e.ravel()
        try:
            step = np.linalg.solve(N + lam * np.diag(np.diag(N) + 1e-12), g)
        except np.linalg.LinAlgError:
            break
        T_new, p_new = m_T_c @ exp_se3(step[:6]), w_p + step[6:]
        d_new = _distances(w_T_m, uv, K5, T_new, p_new)
        c_new = float(np.sum(weight[use] * d_new[use] ** 2))
        if np.isfinite(c_new) and c_new <= cost:
            done = cost - c_new <= 1e-10 * max(cost, 1e-30)
            m_T_c, w_p, d, cost, lam = T_new, p_new, d_new, c_new, max(lam / 10, 1e-9)
            if done:
                break
        else:
            lam *= 10
            if lam > 1e8:
                break
    return m_T_c, w_p, d


def _inlier_fit(w_T_m: Array, uv: Array, K5: Array, m_T_c: Array, w_p: Array,
                thr: float) -> tuple[Array, Array, Array] | None:
    """Least squares on the stations within ``thr``, re-selected once; None where fewer than
    :data:`MIN_FREE_STATIONS` are."""
    d = _distances(w_T_m, uv, K5, m_T_c, w_p)
    for _ in range(2):
        inl = d < thr
        if inl.sum() < MIN_FREE_STATIONS:
            return None
        m_T_c, w_p, d = _lm(w_T_m, uv, K5, m_T_c, w_p, inl.astype(float))
    return m_T_c, w_p, d


def _polish(w_T_m: Array, rays: Array, uv: Array, K5: Array, m_R_c: Array,
            thr: float) -> tuple[Array, Array, Array] | None:
    """One seed rotation (up to the samples' covering radius off) to a start.

    Linear solves reweighted by the ranges (pixels are ``f`` x angle, the point-to-ray distance
    is range x angle: weight ``1 / range^2``), then Levenberg-Marquardt on the reprojection over
    the 9 unknowns with Cauchy weights whose scale shrinks from the residuals' median to the
    threshold (far from the optimum most stations are many pixels off), then plain least
    squares on the stations within ``thr`` (:func:`_inlier_fit`).

    Returns ``(m_T_c, w_p, residuals_px (n,))`` or None where the seed leads nowhere."""
    R = m_R_c[None]
    W = None
    for _ in range(IRLS_ROUNDS):
        w_p, m_t_c, z = linear_point_translation(w_T_m, rays, R, W)
        if not np.all(np.isfinite(w_p)):
            return None
        front = z[0] > 0
        if front.sum() < MIN_FREE_STATIONS:
            return None
        W = (front / np.maximum(np.abs(z[0]), 1e-6) ** 2)[None]
    m_T_c, w_p = make_T(m_R_c, m_t_c[0]), w_p[0]
    d = _distances(w_T_m, uv, K5, m_T_c, w_p)
    for _ in range(CAUCHY_ROUNDS):
        ok = np.isfinite(d)
        if ok.sum() < MIN_FREE_STATIONS:
            return None
        c = max(thr, float(np.median(d[ok])))
        m_T_c, w_p, d = _lm(w_T_m, uv, K5, m_T_c, w_p, np.where(ok, 1.0 / (1.0 + (np.where(ok, d, 0.0) / c) ** 2), 0.0))
        if c == thr:
            break
    return _inlier_fit(w_T_m, uv, K5, m_T_c, w_p, thr)


def free_motion_start(w_T_m: Array, uv_ideal_px: Array, K5: Array, motions: Motions, *, threshold_px: float,
                      m_R_c_hint: Array | None = None, n_samples: int = N_SAMPLES) -> FreeStart:
    """The free-motion start (module docstring) from the used stations.

    Parameters
    ----------
    w_T_m : array, shape (n, 4, 4)
        Moving-frame poses [m] (:func:`dataset.moving_frame`).
    uv_ideal_px : array, shape (n, 2)
        The point's pixel at each station, undistorted through the known lens (ideal pinhole
        pixels of ``K5``).
    K5 : array, shape (5,)
        The known intrinsics ``[fx, fy, skew, cx, cy]`` [px].
    motions : Motions
        The stations' classification (its reference and rotations, for the checks and the result).
    threshold_px : float
        A station within this reprojection distance of a start is one of its inliers.
    m_R_c_hint : array, shape (3, 3), optional
        A hand-eye rotation to try as well (e.g. a guess the user has); never needed.

    Raises
    ------
    DegenerateMotionError
        No rotation explains the pixels (a wrong camera, setup or poses).
    """
    w_T_m = np.asarray(w_T_m, dtype=np.float64)
    uv = np.asarray(uv_ideal_px, dtype=np.float64)
    K5 = np.asarray(K5, dtype=np.float64)
    n = len(w_T_m)
    rays = bearing_rays(uv, K5)
    R_try = so3_samples(n_samples)
    if m_R_c_hint is not None:
        R_try = np.concatenate([np.asarray(m_R_c_hint, dtype=np.float64)[None], R_try])
    sub = np.unique(np.linspace(0, n - 1, min(n, MAX_SEARCH_STATIONS)).round().astype(int))
    cost = _search(w_T_m[sub], rays[sub], uv[sub], K5, R_try, max(threshold_px, SEARCH_TRUNCATION_FX * K5[0]))
    order = np.argsort(cost, kind="stable")
    order = order[np.isfinite(cost[order])]
    seeds = _distinct(R_try, order, KEEP_SEEDS)
    if m_R_c_hint is not None and 0 not in seeds and np.isfinite(cost[0]):
        seeds.append(0)
    def consensus_pool(fits) -> dict[bytes, tuple[float, Array, Array, Array]]:
        """The fits with distinct consensus sets, each set's best (MSAC cost)."""
        pool: dict[bytes, tuple[float, Array, Array, Array]] = {}
        for got in fits:
            if got is None:
                continue
            m_T_c, w_p, d = got
            c = float(np.sum(np.minimum(d, threshold_px) ** 2))
            key = np.packbits(d < threshold_px).tobytes()
            if key not in pool or c < pool[key][0]:
                pool[key] = (c, m_T_c, w_p, d)
        return pool

    pool = consensus_pool(_polish(w_T_m[sub], rays[sub], uv[sub], K5, R_try[i], threshold_px) for i in seeds)
    if len(sub) < n:      # a large capture: polished on its subset, then the best fitted to all
        best = sorted(pool.values(), key=lambda e: e[0])[:KEEP_STARTS]
        pool = consensus_pool(_inlier_fit(w_T_m, uv, K5, m_T_c, w_p, threshold_px) for _, m_T_c, w_p, _ in best)
    if not pool:
        raise DegenerateMotionError(
            f"free motions with a known camera: no hand-eye rotation puts the point in front of the cameras at "
            f"{MIN_FREE_STATIONS} or more of the {n} stations within {threshold_px:.3g} px: check the camera "
            f"(intrinsics, lens), the setup and the poses")
    ranked = sorted(pool.values(), key=lambda e: e[0])[:KEEP_STARTS]
    intr = Intrinsics.from_vector(K5)
    starts = []
    for _, m_T_c, w_p, _ in ranked:
        z = camera_points(w_T_m, m_T_c, w_p)[:, 2]
        starts.append(ClosedForm(m_T_camera=m_T_c, intrinsics=intr, w_p_point=w_p, depths_m=z, motions=motions,
                                 axis_spread=axis_spread(w_T_m[:, :3, :3], motions.reference, motions.is_rotation),
                                 notes=motions.notes))
    inliers = ranked[0][3] < threshold_px
    share = float(np.mean(inliers))
    cons = Consensus(start=starts[0], inliers=inliers, threshold_px=threshold_px, hypotheses=len(R_try),
                     starts=tuple(starts))
    hint = " (the hint among them)" if m_R_c_hint is not None else ""
    note = (f"start: free motions with the known camera (the seed's closed form cannot start this capture): a "
            f"global search over {len(R_try)} hand-eye rotations{hint}, "
            f"the point and translation linear for each, {len(seeds)} polished; {int(inliers.sum())} of {n} stations "
            f"within {threshold_px:.3g} px of the best")
    log.info("%s", note)
    return FreeStart(consensus=cons, share=share, samples=len(R_try), note=note)


def start_without_translations(ds, w_T_m: Array, uv_start: Array, motions: Motions, n_unknowns: int,
                               threshold_px: float, why: Exception) -> FreeStart:
    """``calibrate._start``'s hook where the seed's closed form cannot start (``why``): the
    free-motion start with the dataset's camera, or the one line saying what is missing.

    Raises
    ------
    DegenerateMotionError
        No camera known (the closed form's reason and what free motions need), or the free
        motions cannot determine the calibration (:func:`check_free_motions`).
    """
    if ds.camera is None:
        try:      # would a known camera make this capture calibrate? (9 unknowns: hand-eye and point)
            check_free_motions(w_T_m, motions, 9)
        except DegenerateMotionError:
            raise why from None
        raise DegenerateMotionError(
            f"{ds.name}: {why}; free motions need a known camera instead: give camera (fixed, or with sigma) or "
            f"camera_info") from why
    try:
        check_free_motions(w_T_m, motions, n_unknowns)
        return free_motion_start(w_T_m, uv_start, ds.camera.intrinsics.vector(), motions, threshold_px=threshold_px)
    except DegenerateMotionError as e:
        raise DegenerateMotionError(f"{ds.name}: {e} (the seed's closed form cannot start either: {why})") from why
