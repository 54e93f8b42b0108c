"""The fixed point's least squares with its pixel noise (stated and tested, or estimated as a
variance component), and the Calibration a fit gives.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from .closed_form import ClosedForm
from ..io.dataset import Intrinsics
from .graph import Estimate, Refinement, refine
from ..core.noise import FIT_TEST_ALPHA, fit_test
from ..io.result import Calibration, InitialEstimate, StationResult
from .options import Options
from .point_capture import Capture

log = logging.getLogger(__name__)

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Final:
    ref: Refinement
    cov: Array
    sigma: float
    estimated: bool
    note: str | None
    dof: float | None = None      # the pixels' redundancy, where sigma was estimated


def timed(timings: dict[str, float], ref: Refinement) -> Refinement:
    for k, v in ref.timings_s.items():
        timings[k] = timings.get(k, 0.0) + v
    return ref


def least_squares(cap: Capture, mask: NDArray[np.bool_], start: Estimate, options: Options,
                  timings: dict[str, float]) -> Final:
    """Plain least squares on the stations ``mask``, with an honest covariance.

    With ``pixel_sigma`` given, the fit's chi-square (``2 x`` the graph error: pixels, pose priors
    and the camera prior, whitened) is tested against its degrees of freedom
    (:func:`noise.fit_test`, two-sided at :data:`noise.FIT_TEST_ALPHA`).  Where it passes, the
    stated sigma is used.  Where the residuals are larger than it (or where no sigma is given),
    the pixel sigma is estimated jointly with everything else (:func:`estimate_sigma`) and the
    covariance is that of the Student-t predictive with the pixels' redundancy ``nu``: scaled by
    ``nu / (nu - 2)``, so its NEES averages the number of dof however few stations there are.
    Where the residuals are smaller than the stated sigma, the stated (larger) one is kept and
    the result says so.
    """
    ds = cap.ds
    if ds.pixel_sigma is not None:
        ref = timed(timings, refine(cap.problem(mask, ds.pixel_sigma), start, options.lm))
        nu_fit = cap.fit_dof(mask)
        verdict = fit_test(2.0 * ref.error, nu_fit)
        if verdict == "ok":
            return Final(ref=ref, cov=ref.covariance, sigma=ds.pixel_sigma, estimated=False, note=None)
        # the value the residuals give: one variance-component step at the stated fit
        sigma_res = float(np.sqrt(np.sum(ref.residuals_px**2)
                                  / max(cap.pixel_redundancy(ref.estimate, mask, ds.pixel_sigma), 1e-9)))
        fin = (estimate_sigma(cap, mask, ref.estimate, sigma_res, options, timings) if verdict == "too_small"
               else replace(Final(ref=ref, cov=ref.covariance, sigma=sigma_res, estimated=True, note=None)))
        chi2 = 2.0 * ref.error
        how = (f"chi-square {chi2:.4g} with {nu_fit} degrees of freedom, outside its "
               f"{100 * (1 - 2 * FIT_TEST_ALPHA):.1f} % range")
        if verdict == "too_small" and fin.sigma <= ds.pixel_sigma:
            note = (f"the fit's {how} for pixel_sigma {ds.pixel_sigma:.3g} px, but the pixel residuals agree with "
                    f"it ({fin.sigma:.3g} px): a prior (camera or robot_sigma) disagrees with the data")
            return Final(ref=ref, cov=ref.covariance, sigma=ds.pixel_sigma, estimated=False, note=note)
        if verdict == "too_small":
            note = (f"pixel_sigma {ds.pixel_sigma:.3g} px is smaller than the residuals show ({fin.sigma:.3g} px; "
                    f"{how}): the error bars and the outlier test use {fin.sigma:.3g} px")
            if ds.robot_sigma is not None:
                # one point per station: a robot pose error is one pixel error per station, as pixel
                # noise is, so the two are not told apart (accuracy.py's robot_small_sigma)
                note += (f"; or robot_sigma ({math.degrees(ds.robot_sigma.rotation_rad):.3g} deg / "
                         f"{ds.robot_sigma.translation_m * 1e3:.3g} mm) is understated: with one point per station "
                         f"the two are not told apart, and the larger pixel sigma covers either")
            return replace(fin, note=note, estimated=True)
        note = (f"pixel_sigma {ds.pixel_sigma:.3g} px is larger than the residuals show ({fin.sigma:.3g} px; "
                f"{how}): the error bars use the stated {ds.pixel_sigma:.3g} px (the larger)")
        return Final(ref=ref, cov=ref.covariance, sigma=ds.pixel_sigma, estimated=False, note=note)
    cap.dof(mask)
    fin = estimate_sigma(cap, mask, start, 1.0, options, timings)
    return replace(fin, note=f"pixel_sigma not given: estimated {fin.sigma:.3f} px from the residuals "
                             f"({fin.dof:.1f} degrees of freedom); the covariance is scaled to it")


#: the joint estimate of the pixel sigma stops when it changes by less than this (relative)
SIGMA_TOL = 1e-3
MAX_SIGMA_ROUNDS = 8


def estimate_sigma(cap: Capture, mask: NDArray[np.bool_], start: Estimate, sigma0: float, options: Options,
                   timings: dict[str, float]) -> Final:
    r"""The pixel sigma estimated jointly with the calibration (a variance component).

    Fit at ``sigma``, then ``sigma^2 = sum |v_i|^2 / r_pix`` with the pixel residuals ``v_i`` the
    graph leaves (at its refined poses) and their redundancy ``r_pix`` (:func:`noise.pixel_redundancy`:
    what the free poses and the priors absorb is not counted), repeated to the fixed point.  Without
    priors the optimum does not depend on sigma, ``r_pix = 2 n - p`` and one fit suffices.
    """
    sigma, est = sigma0, start
    for _ in range(MAX_SIGMA_ROUNDS):
        ref = timed(timings, refine(cap.problem(mask, sigma), est, options.lm))
        est = ref.estimate
        nu = cap.pixel_redundancy(est, mask, sigma)
        new_sigma = max(float(np.sqrt(np.sum(ref.residuals_px**2) / max(nu, 1e-9))), 1e-9)
        done = not cap.has_priors or abs(new_sigma - sigma) < SIGMA_TOL * sigma
        cov = ref.covariance * (new_sigma / sigma) ** 2 if not cap.has_priors else ref.covariance
        sigma_fit, sigma = sigma, new_sigma
        if done:
            break
    if cap.has_priors and abs(sigma - sigma_fit) >= SIGMA_TOL * sigma_fit:
        log.warning("the pixel sigma estimate did not settle in %d rounds (%.4g -> %.4g px)",
                    MAX_SIGMA_ROUNDS, sigma_fit, sigma)
    nu = max(nu, 2.5)
    return Final(ref=ref, cov=cov * (nu / (nu - 2)), sigma=sigma, estimated=True, note=None, dof=nu)


def assemble(cap: Capture, cf: ClosedForm, fin: Final, mask: NDArray[np.bool_], notes: list[str],
             timings: dict[str, float]) -> Calibration:
    ds, est, cov = cap.ds, fin.ref.estimate, fin.cov
    r_all = cap.residuals(est, mask)
    pos = {int(i): k for k, i in enumerate(cap.index)}
    stations = []
    for i, s in enumerate(ds.stations):
        k = pos.get(i)
        if k is None:
            stations.append(StationResult(id=s.id, used=False, residual_px=None,
                                          note=cap.reasons.get(s.id, "no pixel")))
        elif mask[k]:
            stations.append(StationResult(id=s.id, used=True, residual_px=r_all[k]))
        else:
            stations.append(StationResult(
                id=s.id, used=False, residual_px=r_all[k], outlier=True,
                note=f"rejected as an outlier (leave-one-out chi-square test): residual "
                     f"{np.linalg.norm(r_all[k]):.2f} px, pixel sigma {fin.sigma:.3g} px"))
    lay = cap.layout
    he, ki, pt = lay.slice("hand_eye"), lay.slice("intrinsics"), lay.slice("point")
    lens = cap.model.lens(est.K)
    lens_est = cov_lens = None
    if lens is not None:
        free = set(cap.free.tolist())
        lens_est = np.array([name in cap.model.lens_names and lay.index(name) in free
                             for name in lens.model.COEFFICIENTS])
        idx = [lay.index(name) for name, e in zip(lens.model.COEFFICIENTS, lens_est) if e]
        cov_lens = cov[np.ix_(idx, idx)]
    return Calibration(
        setup=ds.setup, m_T_camera=est.m_T_c, cov_m_T_camera=cov[he, he],
        intrinsics=Intrinsics.from_vector(est.K[:5]), cov_intrinsics=cov[ki, ki],
        w_p_point=est.w_p, cov_w_p_point=cov[pt, pt],
        lens=lens, lens_estimated=lens_est, cov_lens=cov_lens, joint_order=lay.names,
        initial=InitialEstimate(m_T_camera=cf.m_T_camera, intrinsics=cf.intrinsics, w_p_point=cf.w_p_point),
        stations=tuple(stations), pixel_sigma=float(fin.sigma), pixel_sigma_estimated=fin.estimated,
        covariance=cov, notes=tuple(notes), iterations=fin.ref.iterations, errors=fin.ref.errors,
        converged=fin.ref.converged,
        dataset=ds.name if ds.path is not None else None, timings_s=timings)
