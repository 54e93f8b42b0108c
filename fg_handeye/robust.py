"""Outliers: a consensus start over subsets of the closed form, and the chi-square rejection rule.

A false detection (a reflection, a wrong blob) must not move the answer.  The pipeline
(``calibrate.py``) is:

1. :func:`consensus_start`: MSAC over random subsets of the closed form (a reference
   translation station, 6 more translations, 3 rotations), each hypothesis scored on the
   reprojection of every station, the best one re-fitted on its inliers (LO-RANSAC);
2. a refinement with a Cauchy loss from that start, over every station;
3. :func:`chi2_inliers`: rejection where ``|r|^2 / sigma^2`` exceeds the chi-square bound with 2
   dof at :data:`REJECT_PROBABILITY`, then a plain least-squares refinement on the inliers (so the
   covariance stays honest), repeated until the set of inliers is stable.

Sampling uses a generator seeded from a constant: the same input gives the same output.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from .closed_form import ClosedForm, Motions, solve
from .errors import DegenerateMotionError, HandEyeError
from .geometry import project_point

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


def chi2_inliers(residuals_px: Array, sigma_px: float) -> NDArray[np.bool_]:
    """Stations whose squared residual is within the chi-square bound (2 dof)."""
    d2 = np.sum(residuals_px**2, axis=1) / sigma_px**2
    return d2 <= CHI2_2DOF_BOUND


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


def _fit(w_T_m: Array, uv: Array, motions: Motions, idx: NDArray[np.intp], ref: int) -> ClosedForm | None:
    """Closed form on the stations ``idx`` (``ref`` among them) with the reference ``ref``."""
    idx = np.asarray(idx)
    pos = int(np.flatnonzero(idx == ref)[0])
    try:
        return solve(w_T_m[idx], uv[idx], _subset_motions(motions, idx, pos))
    except (HandEyeError, np.linalg.LinAlgError, FloatingPointError):
        return None


def consensus_start(w_T_m: Array, uv: Array, motions: Motions, *, threshold_px: float,
                    confidence: float = 0.9999, max_hypotheses: int = 500) -> Consensus:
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

    Raises
    ------
    DegenerateMotionError
        No subset gives a consistent start.
    """
    rng = np.random.default_rng(SEED)
    n = len(w_T_m)
    trans = np.flatnonzero(motions.is_translation)
    rots = np.flatnonzero(motions.is_rotation)
    k_t = min(SUBSET_TRANSLATIONS, len(trans) - 1)
    k_r = min(SUBSET_ROTATIONS, len(rots))
    sample_size = 1 + k_t + k_r
    thr2 = threshold_px**2
    best_cost, best = np.inf, None
    needed, tried = max_hypotheses, 0

    def score(cf: ClosedForm) -> tuple[float, Array]:
        r = _residuals(cf, w_T_m, uv)
        return float(np.sum(np.minimum(r**2, thr2))), r

    # hypothesis 0: every station (the plain closed form); it wins where there are no outliers
    ref0 = motions.reference
    candidates = []
    full = _fit(w_T_m, uv, motions, np.arange(n), ref0)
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
            cf = _fit(w_T_m, uv, motions, np.concatenate([[ref], pick_t, pick_r]), ref)
            if cf is None:
                continue
        cost, r = score(cf)
        if cost < best_cost:
            # local optimisation: re-fit on the consensus set, keep it if it scores better
            inl = r < threshold_px
            ref_in = [i for i in trans if inl[i]]
            if ref_in and inl[trans].sum() > k_t and inl[rots].sum() >= 2:
                ref = ref0 if inl[ref0] else ref_in[0]
                lo = _fit(w_T_m, uv, motions, np.flatnonzero(inl), ref)
                if lo is not None:
                    lo_cost, lo_r = score(lo)
                    if lo_cost < cost:
                        cf, cost, r = lo, lo_cost, lo_r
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
    cf, r = best
    inliers = r < threshold_px
    # the start's depths are those of the stations it was fitted on; report them for all stations
    uv_hat, z = project_point(w_T_m, cf.m_T_camera, cf.intrinsics.vector(), cf.w_p_point)
    cf = replace(cf, depths_m=z, motions=motions, notes=motions.notes)
    return Consensus(start=cf, inliers=inliers, threshold_px=threshold_px, hypotheses=tried)
