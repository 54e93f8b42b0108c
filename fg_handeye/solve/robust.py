"""Outliers: a consensus start over subsets of the closed form, and the rejection tests.

A false detection (a reflection, a wrong blob) must not move the answer.  The pipeline
(``calibrate.py``) is:

1. :func:`consensus_start`: MSAC over random subsets of the closed form (a reference
   translation station, 6 more translations, 3 rotations; on small captures each hypothesis
   polished by least squares on its subset), scored on the reprojection of every station, the
   best re-fitted on its inliers (LO-RANSAC); the best few distinct consensus sets are kept;
2. for each: least squares on its consensus set, then a Cauchy-loss refinement over every station;
3. :func:`chi2_inliers` on that robust fit (``|r|^2 / sigma^2`` against the chi-square bound with
   2 dof at :data:`REJECT_PROBABILITY`), then plain least squares on the inliers (so the
   covariance stays honest) and :func:`deleted_residual_inliers` (the same test on leave-one-out
   residuals), repeated until the set of inliers is stable.

Sampling uses a generator seeded from a constant: the same input gives the same output.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from .closed_form import ClosedForm, Motions, solve
from ..errors import DegenerateMotionError, HandEyeError
from ..core.geometry import project_point

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: probability that a good observation is rejected (chi-square, 2 dof): bound 13.82 (3.72 sigma)
REJECT_PROBABILITY = 1e-3
CHI2_2DOF_BOUND = -2.0 * math.log(REJECT_PROBABILITY)  # chi2 with 2 dof: P(X > x) = exp(-x / 2)
#: Cauchy loss width, in whitened units (sigmas), for the robust refinement
CAUCHY_K = 3.0
SEED = 20260101  # fixed: same input, same output
SUBSET_TRANSLATIONS = 6
SUBSET_ROTATIONS = 3


@dataclass(frozen=True, kw_only=True)
class Consensus:
    start: ClosedForm
    inliers: NDArray[np.bool_]   # (n,) of the stations given
    threshold_px: float
    hypotheses: int
    #: the best hypotheses with distinct consensus sets, best first (``start`` is the first): on
    #: small noisy captures the closed form of the right subset can score below a wrong one, so
    #: the caller refines a few and keeps the one with the lowest robust cost
    starts: tuple[ClosedForm, ...] = ()


def chi2_inliers(residuals_px: Array, sigma_px: float) -> NDArray[np.bool_]:
    """Stations whose squared residual is within the chi-square bound (2 dof)."""
    d2 = np.sum(residuals_px**2, axis=1) / sigma_px**2
    return d2 <= CHI2_2DOF_BOUND


def f2_bound(m: float, alpha: float = REJECT_PROBABILITY) -> float:
    """Upper ``alpha`` quantile of F(2, m), in closed form: P(F > x) = (1 + 2 x / m)^(-m / 2)."""
    return 0.5 * m * (alpha ** (-2.0 / m) - 1.0)


def deleted_residual_statistics(J: Array, r: Array, mask: NDArray[np.bool_],
                                prior_info: Array | None = None) -> Array:
    r"""(n,) each station's squared deleted residual (in the units of ``r``, squared): for a station
    in the fit on ``mask`` :math:`r_i^T (I - H_{ii})^{-1} r_i`, outside it
    :math:`r_i^T (I + H_{ii})^{-1} r_i`, with ``H_ii = J_i (J^T J + prior)^{-1} J_i^T``
    (see :func:`deleted_residual_inliers`)."""
    A = J[mask].reshape(-1, J.shape[2])
    N = A.T @ A
    if prior_info is not None:
        N = N + prior_info
    P = np.linalg.pinv(N)
    H = np.einsum("nap,pq,nbq->nab", J, P, J)
    sign = np.where(mask, -1.0, 1.0)[:, None, None]
    G = np.eye(2)[None] + sign * H
    return np.einsum("na,nab,nb->n", r, np.linalg.inv(G), r)


def deleted_residual_inliers(J: Array, r: Array, mask: NDArray[np.bool_], n_params: int,
                             sigma_px: float | None, prior_info: Array | None = None) -> NDArray[np.bool_]:
    r"""Outlier test on deleted (leave-one-out) residuals, exact for a linear model.

    For a station in the fit, with ``H_ii = J_i (J^T J)^{-1} J_i^T`` (2 x 2), its residual
    predicted without it has the statistic :math:`r_i^T (I - H_{ii})^{-1} r_i / \sigma^2`;
    for a station outside the fit, :math:`r_i^T (I + H_{ii})^{-1} r_i / \sigma^2`.  With
    ``sigma_px`` known this is chi-square with 2 dof; estimated, the leave-one-out variance makes
    it ``2 F(2, m)``.  Unlike the plain residual, it sees an outlier that a weak capture's fit
    has absorbed (high leverage).

    Parameters
    ----------
    J : array (n, 2, p)
        Jacobian of each station's pixel by the free parameters.
    r : array (n, 2)
        Observed minus reprojected at the fit on ``mask``.
    prior_info : array (p, p), optional
        Information of priors on the parameters, in the same units as ``J^T J / sigma^2``... scaled
        by sigma^2 (i.e. ``sigma^2 * prior information``).
    """
    stat = deleted_residual_statistics(J, r, mask, prior_info)
    if sigma_px is not None:
        return stat / sigma_px**2 <= CHI2_2DOF_BOUND
    nu = 2 * int(mask.sum()) - n_params
    rss = float(np.sum(r[mask] ** 2))
    out = np.empty(len(r), dtype=bool)
    if nu > 2:
        s2_del = np.maximum(rss - stat[mask], 1e-300) / (nu - 2)      # leave-one-out variance
        out[mask] = stat[mask] / (2 * s2_del) <= f2_bound(nu - 2)
    else:
        out[mask] = True
    if nu > 0:
        out[~mask] = stat[~mask] / (2 * rss / nu) <= f2_bound(nu)
    else:
        out[~mask] = False
    return out


def robust_sigma(residuals_px: Array) -> float:
    """Scale of 2-D residuals from their median: for isotropic Gaussian residuals
    ``|r|^2 / sigma^2`` is chi-square with 2 dof, whose median is ``2 ln 2``."""
    return float(np.sqrt(np.median(np.sum(residuals_px**2, axis=1)) / (2.0 * math.log(2.0))))


def _residuals(cf: ClosedForm, w_T_m: Array, uv: Array) -> Array:
    uv_hat, z = project_point(w_T_m, cf.m_T_camera, cf.intrinsics.vector(), cf.w_p_point)
    r = np.linalg.norm(uv - uv_hat, axis=1)
    r[~np.isfinite(r) | (z <= 0)] = np.inf
    return r


def _subset_motions(motions: Motions, idx: NDArray[np.intp], ref_pos: int) -> Motions:
    return Motions(reference=ref_pos, is_translation=motions.is_translation[idx],
                   is_rotation=motions.is_rotation[idx], angle_rad=motions.angle_rad[idx])


def fit_subset(w_T_m: Array, uv: Array, motions: Motions, idx: NDArray[np.intp], ref: int) -> ClosedForm | None:
    """Closed form on the stations ``idx`` (``ref`` among them) with the reference ``ref``."""
    idx = np.asarray(idx)
    pos = int(np.flatnonzero(idx == ref)[0])
    try:
        return solve(w_T_m[idx], uv[idx], _subset_motions(motions, idx, pos))
    except (HandEyeError, np.linalg.LinAlgError, FloatingPointError):
        return None


def consensus_start(w_T_m: Array, uv: Array, motions: Motions, *, threshold_px: float,
                    confidence: float = 0.9999, max_hypotheses: int = 500, keep: int = 3,
                    polish: Callable[[NDArray[np.intp], ClosedForm], ClosedForm | None] | None = None) -> Consensus:
    """MSAC over subsets of the closed form, then a re-fit on the best consensus set.

    Parameters
    ----------
    w_T_m, uv : arrays (n, 4, 4), (n, 2)
        The used stations.
    motions : Motions
        Their classification (from :func:`closed_form.classify_motions`).
    threshold_px : float
        Inlier bound on a station's reprojection error for the start (generous: the closed form
        of a small subset is noisy; the refinement's chi-square test makes the final decision).
    polish : callable, optional
        ``polish(indices, hypothesis)`` refines a hypothesis on the stations it was fitted on
        (least squares); on small noisy captures the closed form alone misses good stations by
        many sigmas and the consensus then prefers a wrong subset.

    Raises
    ------
    DegenerateMotionError
        No subset gives a consistent start.
    """
    rng = np.random.default_rng(SEED)
    n = len(w_T_m)
    trans = np.flatnonzero(motions.is_translation)
    rots = np.flatnonzero(motions.is_rotation)
    # subsets must be able to leave stations out: at most all but one of the translations
    # besides the reference (and the closed form's minimum of 5), all but one rotation (min 2)
    k_t = max(min(SUBSET_TRANSLATIONS, len(trans) - 2), min(5, len(trans) - 1))
    k_r = max(min(SUBSET_ROTATIONS, len(rots) - 1), min(2, len(rots)))
    sample_size = 1 + k_t + k_r
    thr2 = threshold_px**2
    best_cost, best = np.inf, None
    needed, tried = max_hypotheses, 0
    pool: dict[bytes, tuple[float, ClosedForm, Array]] = {}   # consensus set -> best hypothesis

    def score(cf: ClosedForm) -> tuple[float, Array]:
        r = _residuals(cf, w_T_m, uv)
        return float(np.sum(np.minimum(r**2, thr2))), r

    # hypothesis 0: every station (the plain closed form); it wins where there are no outliers
    ref0 = motions.reference
    candidates = []
    full = fit_subset(w_T_m, uv, motions, np.arange(n), ref0)
    if full is not None:
        candidates.append(full)
    while tried < needed:
        tried += 1
        if candidates:
            cf = candidates.pop()
        else:
            ref = int(rng.choice(trans))
            pick_t = rng.choice(trans[trans != ref], size=k_t, replace=False)
            pick_r = rng.choice(rots, size=k_r, replace=False)
            idx = np.concatenate([[ref], pick_t, pick_r])
            cf = fit_subset(w_T_m, uv, motions, idx, ref)
            if cf is not None and polish is not None:
                cf = polish(idx, cf)
            if cf is None:
                continue
        cost, r = score(cf)
        key = np.packbits(r < threshold_px).tobytes()
        if key not in pool or cost < pool[key][0]:
            pool[key] = (cost, cf, r)
        if cost < best_cost:
            # local optimisation: re-fit on the consensus set, keep it if it scores better
            inl = r < threshold_px
            ref_in = [i for i in trans if inl[i]]
            if ref_in and inl[trans].sum() > k_t and inl[rots].sum() >= 2:
                ref = ref0 if inl[ref0] else ref_in[0]
                lo = fit_subset(w_T_m, uv, motions, np.flatnonzero(inl), ref)
                if lo is not None and polish is not None:
                    lo = polish(np.flatnonzero(inl), lo)
                if lo is not None:
                    lo_cost, lo_r = score(lo)
                    if lo_cost < cost:
                        cf, cost, r = lo, lo_cost, lo_r
                        key = np.packbits(r < threshold_px).tobytes()
                        if key not in pool or cost < pool[key][0]:
                            pool[key] = (cost, cf, r)
            best_cost, best = cost, (cf, r)
            w = max(np.mean(r < threshold_px), 1e-3)
            p_clean = w**sample_size
            if p_clean >= 1.0:
                needed = tried
            elif p_clean > 1e-12:
                needed = min(max_hypotheses, int(math.ceil(math.log(1 - confidence) / math.log1p(-p_clean))))
    if best is None:
        raise DegenerateMotionError("no subset of the stations gives a consistent closed form: "
                                    "the data are inconsistent with the setup")
    ranked = sorted(pool.values(), key=lambda e: e[0])[:keep]

    def finish(cf: ClosedForm) -> ClosedForm:
        # the start's depths were those of the stations it was fitted on: report them for all
        _, z = project_point(w_T_m, cf.m_T_camera, cf.intrinsics.vector(), cf.w_p_point)
        return replace(cf, depths_m=z, motions=motions, notes=motions.notes)

    starts = tuple(finish(cf) for _, cf, _ in ranked)
    return Consensus(start=starts[0], inliers=ranked[0][2] < threshold_px, threshold_px=threshold_px,
                     hypotheses=tried, starts=starts)
