"""The fixed point's robust rounds: each consensus hypothesis refined under a Cauchy loss, outliers
rejected by deleted-residual tests until the inliers are stable, outliers that mask each other,
and a stated pixel sigma too small for the residuals.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from .closed_form import ClosedForm, name_list
from ..io.dataset import Intrinsics
from ..errors import DegenerateMotionError, HandEyeError
from ..core.projection import project
from .graph import Estimate, refine
from ..core.noise import f_sf, fit_test
from .observability import information, least_determined, weak_blocks
from .robust import CAUCHY_K, CHI2_2DOF_BOUND, REJECT_PROBABILITY
from .options import Options
from .point_capture import Capture
from .point_fit import Final, assemble, least_squares, timed


MAX_REJECTION_ROUNDS = 5
#: where the rejection removes more than this share of the stations, look too
SUSPICIOUS_REJECTED = 0.2
#: captures larger than this refine only the best consensus hypothesis
LARGE_CAPTURE = 200
#: outliers are only judged where the residuals have at least this many degrees of freedom
#: (with pixel_sigma given; to estimate it robustly as well, twice as many)
MIN_DOF_FOR_REJECTION = 5
#: the search for outliers that hide each other drops at most this many stations
MAX_MASKED_OUTLIERS = 8


def polisher(cap: Capture, options: Options):  # noqa: ANN202
    """Least squares on a hypothesis' own stations (the consensus start's polish step)."""
    sigma = cap.ds.pixel_sigma or 1.0

    def polish(idx: NDArray[np.intp], cf: ClosedForm) -> ClosedForm | None:
        mask = np.zeros(len(cap.uv), dtype=bool)
        mask[idx] = True
        K = cap.start_camera(cf.intrinsics.vector())
        if not cap.intrinsics_fixed:
            K[:5] = cf.intrinsics.vector()
        est = Estimate(m_T_c=cf.m_T_camera, K=K, w_p=cf.w_p_point)
        try:
            ref = refine(cap.problem(mask, sigma), est, options.lm, covariance=False)
        except HandEyeError:
            return None
        e = ref.estimate
        return replace(cf, m_T_camera=e.m_T_c, intrinsics=Intrinsics.from_vector(e.K[:5]), w_p_point=e.w_p)

    return polish


def robust_candidate(cap: Capture, cand: ClosedForm, threshold_px: float, options: Options,
                     timings: dict[str, float]) -> tuple[NDArray[np.bool_], Final, ClosedForm]:
    """One consensus hypothesis through the robust refinement; returns (inliers, final, start)."""
    ds = cap.ds
    n = len(cap.uv)
    front = cand.depths_m > 0
    est = Estimate(m_T_c=cand.m_T_camera, K=cap.start_camera(cand.intrinsics.vector()), w_p=cand.w_p_point)
    own = cap.start_camera(cand.intrinsics.vector())
    own[:5] = cand.intrinsics.vector()     # the hypothesis with its own intrinsics
    r0 = cap.residuals(replace(est, K=own), front)
    mask = front & (np.linalg.norm(r0, axis=1) < threshold_px)
    if cap.residual_dof(mask) < 1 and cap.model.lens_names and (cap.estimate_lens or cap.lens_prior):
        # a strong lens that the pinhole start does not know puts most stations beyond the
        # threshold, too few to fit the lens on: every station in front starts it instead (the
        # robust loss and the rounds below then judge them)
        mask = front.copy()
    check_enough(cap, mask)
    if n <= LARGE_CAPTURE:
        # least squares on the consensus set: a start close enough for the robust loss (a large
        # capture's closed form already is)
        ls = timed(timings, refine(cap.problem(mask, ds.pixel_sigma or 1.0), est, options.lm, covariance=False))
        est = replace(ls.estimate, w_T_m=None)  # the poses of a fit on another mask do not carry over
    # the Cauchy loss at the stated sigma (where the dataset gives none, a robust scale): a stated
    # sigma too small only flattens the weights of the good stations alike, while a robust scale
    # of a small capture with an outlier among the consensus can be inflated by it
    sigma = ds.pixel_sigma if ds.pixel_sigma is not None else cap.scale(est, mask)
    _, z = project(cap.w_T_m, est.m_T_c, est.K, est.w_p, cap.model)
    front = z > 0
    rob = timed(timings, refine(cap.problem(front, sigma, CAUCHY_K), est, options.lm, covariance=False))
    est = replace(rob.estimate, w_T_m=None)
    # the rejection's sigma: the stated one unless the residuals are significantly larger (a too
    # small stated sigma must not turn good stations into outliers)
    mask = (cap.whitened_sq(est, cap.rejection_sigma(est, front)) <= CHI2_2DOF_BOUND) & front
    mask, fin = rounds(cap, mask, est, front, options, timings)
    if fin.estimated and n <= LARGE_CAPTURE:
        dropped = masked_outliers(cap, mask, fin, options, timings)
        if dropped is not None:
            mask, fin = rounds(cap, dropped, replace(fin.ref.estimate, w_T_m=None), front, options, timings)
    cal = assemble(cap, cand, fin, mask, [], timings)
    undetermined = [d for d in weak_blocks(cal, ds.image_size) if d.undetermined]
    if undetermined:
        d = undetermined[0]
        raise DegenerateMotionError(f"{ds.name}: the inliers of this start do not determine {d.description} "
                                    f"(1 sigma {d.sigma:.3g} {d.unit}). {d.advice}")
    return mask, fin, cand


def rounds(cap: Capture, mask: NDArray[np.bool_], est: Estimate, front: NDArray[np.bool_], options: Options,
           timings: dict[str, float]) -> tuple[NDArray[np.bool_], Final]:
    """Least squares on ``mask`` and the deleted-residual test of every station, until the inliers
    are stable (or cycle: the last fit is kept)."""
    ds = cap.ds
    seen: set[bytes] = set()
    for _ in range(MAX_REJECTION_ROUNDS):
        check_enough(cap, mask)
        seen.add(mask.tobytes())
        fin = explained(cap, mask, est, lambda: least_squares(cap, mask, est, options, timings))
        est = replace(fin.ref.estimate, w_T_m=None)
        if ds.pixel_sigma is None:
            new_mask = cap.inlier_test(fin.ref.estimate, mask, fin.sigma, True) & front
        else:
            new_mask = cap.inlier_test(fin.ref.estimate, mask, cap.rejection_sigma(fin.ref.estimate, mask), False) & front
        if new_mask.tobytes() in seen:
            break
        mask = new_mask
    return mask, fin


def masked_outliers(cap: Capture, mask: NDArray[np.bool_], fin: Final, options: Options,
                    timings: dict[str, float]) -> NDArray[np.bool_] | None:
    r"""Outliers that hide each other where the pixel sigma is estimated (masking): each inflates
    the sigma, and the deleted residual, that the test of the others uses, so one at a time none
    is rejected.

    A backward search: drop the inlier with the largest deleted residual, refit, repeat (up to
    :data:`SUSPICIOUS_REJECTED` of the stations and :data:`MAX_MASKED_OUTLIERS`, while
    :data:`MIN_DOF_FOR_REJECTION` degrees of freedom remain).  The ``k`` stations dropped after
    step ``k`` are tested together as a mean shift (the outlier model with ``2 k`` extra
    parameters): ``F = ((RSS_0 - RSS_k) / 2k) / (RSS_k / nu_k) ~ F(2k, nu_k)`` for good stations,
    ``RSS`` the pixel residuals' sum of squares and ``nu_k`` their redundancy.  Its p-value is
    Bonferroni-corrected for the ``C(n, k)`` sets of ``k`` stations the search could have
    dropped (at ``k = 1`` the per-station test's :data:`REJECT_PROBABILITY`), and the most
    significant ``k`` below that level is returned (``None``: no set of stations is an outlier).
    The caller's rounds then test every station again, so a good station dropped on the way
    comes back.
    """
    n = int(mask.sum())
    steps = min(MAX_MASKED_OUTLIERS, int(SUSPICIOUS_REJECTED * n))
    rss0 = float(np.sum(fin.ref.residuals_px**2))
    cur, cur_fin = mask.copy(), fin
    best, best_p = None, REJECT_PROBABILITY
    for k in range(1, steps + 1):
        stat = cap.deleted_statistics(cur_fin.ref.estimate, cur, cur_fin.sigma)
        nxt = cur.copy()
        nxt[int(np.argmax(np.where(cur, stat, -np.inf)))] = False
        if cap.residual_dof(nxt) < MIN_DOF_FOR_REJECTION:
            break
        try:
            f = least_squares(cap, nxt, replace(cur_fin.ref.estimate, w_T_m=None), options, timings)
        except HandEyeError:
            break
        rss = float(np.sum(f.ref.residuals_px**2))
        nu = cap.pixel_redundancy(f.ref.estimate, nxt, f.sigma)
        F = ((rss0 - rss) / (2 * k)) / max(rss / nu, 1e-300)
        p = f_sf(F, 2 * k, nu) * math.comb(n, k) / n
        if p < best_p:
            best, best_p = nxt, p
        cur, cur_fin = nxt, f
    return best


def understated(cap: Capture, mask: NDArray[np.bool_], fin: Final, options: Options,
                timings: dict[str, float]) -> tuple[NDArray[np.bool_], Final]:
    """Stations rejected at a stated pixel_sigma that may be too small: the stated sigma can fit the
    stations it kept (their chi-square passes) only because it rejected the others.  The
    rejections are taken for the too-small sigma's doing, every station kept and the residuals'
    sigma used (the result says so), only where all of these hold:

    - all stations together fail the stated sigma's test of fit (first at the inliers' fit, so
      a large capture's few false alarms cost no refit; then at a fit on all of them, whose
      estimated sigma must exceed the stated one);
    - the kept stations' chi-square at that sigma is not too small (gross outliers raise it far
      beyond what the kept stations show);
    - no station is an outlier at that sigma: the deleted-residual test, the rejected stations
      at the robust (median) scale, and the search for masked outliers."""
    est = replace(fin.ref.estimate, w_T_m=None)
    _, z = project(cap.w_T_m, est.m_T_c, est.K, est.w_p, cap.model)
    front = z > 0
    if not front.all():
        return mask, fin
    # cheap first: at the inliers' fit, do all stations together pass the stated sigma's test of
    # fit? (a large capture's few false alarms do: no refit of all of it)
    chi2_all = float(np.sum(cap.whitened_sq(est, cap.ds.pixel_sigma)))
    if fit_test(chi2_all, cap.fit_dof(front)) != "too_small":
        return mask, fin
    try:
        alt = least_squares(cap, front, est, options, timings)
    except HandEyeError:
        return mask, fin
    if not alt.estimated or alt.sigma <= cap.ds.pixel_sigma:
        return mask, fin
    # and the kept stations must be as noisy as that sigma says: at the residuals' sigma their own
    # chi-square (at the stated sigma it passed) must not be too small.  Gross outliers raise the
    # residuals' sigma far beyond what the kept stations show; a too small stated sigma does not
    kept_chi2 = 2.0 * fin.ref.error * (cap.ds.pixel_sigma / alt.sigma) ** 2
    if fit_test(kept_chi2, cap.fit_dof(mask)) == "too_large":
        return mask, fin
    if not cap.inlier_test(alt.ref.estimate, front, alt.sigma, True).all():
        return mask, fin
    # gross outliers inflate the residuals' sigma enough to hide among the rest (and each other):
    # the rejected stations must also pass at the robust (median) scale, which they do not move
    robust = cap.scale(alt.ref.estimate, front)
    if np.any(cap.whitened_sq(alt.ref.estimate, robust)[~mask] > CHI2_2DOF_BOUND):
        return mask, fin
    if masked_outliers(cap, front, alt, options, timings) is not None:
        return mask, fin
    kept = [cap.ids[i] for i in np.flatnonzero(~mask)]
    note = (f"{alt.note}; at the stated pixel_sigma {name_list(kept)} would be outlier(s), at "
            f"{alt.sigma:.3g} px none is: kept")
    return front, replace(alt, note=note)


def explained(cap: Capture, mask: NDArray[np.bool_], est: Estimate, solve_it):  # noqa: ANN001, ANN202
    """Run ``solve_it``; where the information matrix is singular, name the missing direction."""
    try:
        return solve_it()
    except DegenerateMotionError as e:
        H = information(cap.w_T_m[mask], est.m_T_c, est.K, est.w_p, 1.0, cap.model)
        raise DegenerateMotionError(
            f"{cap.ds.name}: the capture does not determine every unknown: the least-determined "
            f"direction is {least_determined(H, cap.layout)} (the information matrix is singular or too poorly "
            f"conditioned); add motions that change it") from e


def check_enough(cap: Capture, mask: NDArray[np.bool_]) -> None:
    """After rejection the inliers must still over-determine the 14 unknowns."""
    if cap.residual_dof(mask) < 1:
        out = [cap.ids[i] for i in np.flatnonzero(~mask)]
        raise DegenerateMotionError(
            f"after rejecting {len(out)} outlier(s) ({name_list(out)}) only {int(mask.sum())} stations "
            f"remain, too few to determine the calibration")
