"""The pipeline, a pure function under the CLI: stations -> closed form -> graph -> Calibration."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .closed_form import ClosedForm, closed_form
from .dataset import Dataset, Intrinsics, Setup
from .errors import DegenerateMotionError
from .geometry import adjoint, inv_T
from .graph import Estimate, Params, Problem, Refinement, refine
from .result import Calibration, InitialEstimate, StationResult

log = logging.getLogger(__name__)

Array = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class Options:
    """How to calibrate."""

    lm: Params = field(default_factory=Params)


def moving_frame(setup: Setup, base_T_flange: Array) -> Array:
    """``w_T_m[i]`` of METHOD.md: ``base_T_flange`` (eye-in-hand) or ``flange_T_base`` (eye-to-hand)."""
    return base_T_flange if setup is Setup.EYE_IN_HAND else inv_T(base_T_flange)


def robot_covariance(ds: Dataset, base_T_flange: Array) -> Array | None:
    """(n, 6, 6) covariance of each ``w_T_m[i]`` in its tangent space, from ``robot_sigma``.

    ``robot_sigma`` is per axis in the tangent of ``base_T_flange`` (right perturbation); for
    eye-to-hand, ``inv(T Exp(xi)) = inv(T) Exp(-Ad_T xi)`` gives ``Ad_T Sigma Ad_T^T``.
    """
    if ds.robot_sigma is None:
        return None
    rs = ds.robot_sigma
    sig = np.diag(np.r_[[max(rs.rotation_rad, 1e-12) ** 2] * 3, [max(rs.translation_m, 1e-12) ** 2] * 3])
    if ds.setup is Setup.EYE_IN_HAND:
        return np.broadcast_to(sig, (len(base_T_flange), 6, 6)).copy()
    out = np.empty((len(base_T_flange), 6, 6))
    for i, T in enumerate(base_T_flange):
        Ad = adjoint(T)
        out[i] = Ad @ sig @ Ad.T
    return out


def _problem(ds: Dataset, w_T_m: Array, uv: Array, base_T_flange: Array, sigma: float) -> Problem:
    cam = ds.camera
    return Problem(w_T_m=w_T_m, uv_px=uv, pixel_sigma=sigma, cov_w_T_m=robot_covariance(ds, base_T_flange),
                   camera_prior=None if cam is None else cam.intrinsics.vector(),
                   camera_prior_sigma=None if cam is None else cam.sigma)


def calibrate(dataset: Dataset, options: Options = Options()) -> Calibration:
    """Calibrate: closed form, then the factor graph, then covariances.

    Stations without a pixel are skipped and named in the result.  Where the dataset gives no
    ``pixel_sigma``, it is estimated from the residuals, ``s^2 = sum r^2 / nu`` with
    ``nu = 2 n - p`` degrees of freedom (p = 9 unknowns, + 5 when the intrinsics are free), and
    the covariance is that of the Student-t predictive of the estimate: scaled by
    ``s^2 nu / (nu - 2)``, so that its NEES averages the number of dof however few stations.

    Raises
    ------
    DegenerateMotionError
        The data cannot determine the answer.
    """
    ds = dataset
    ids = [s.id for s in ds.stations]
    uv_all = ds.uv_px()
    used = np.all(np.isfinite(uv_all), axis=1)
    notes: list[str] = []
    skipped = [ids[i] for i in np.flatnonzero(~used)]
    if skipped:
        log.warning("skipped %d station(s) without a pixel: %s", len(skipped), ", ".join(skipped[:10]))
    base_T_flange = ds.base_T_flange()[used]
    uv = uv_all[used]
    w_T_m = moving_frame(ds.setup, base_T_flange)
    used_ids = [ids[i] for i in np.flatnonzero(used)]
    t0 = time.perf_counter()
    cf = closed_form(w_T_m, uv, ids=used_ids, hints=[ds.stations[i].motion for i in np.flatnonzero(used)])
    timings = {"closed_form": time.perf_counter() - t0, "lm": 0.0, "covariance": 0.0}
    for note in cf.notes:
        log.warning("%s", note)
        notes.append(note)

    K0 = cf.intrinsics.vector()
    if ds.camera is not None:
        K0 = ds.camera.intrinsics.vector()
    start = Estimate(m_T_c=cf.m_T_camera, K=K0, w_p=cf.w_p_point)

    if ds.pixel_sigma is not None:
        ref = refine(_problem(ds, w_T_m, uv, base_T_flange, ds.pixel_sigma), start, options.lm)
        _add(timings, ref)
        sigma, estimated, cov = ds.pixel_sigma, False, ref.covariance
    else:
        p = 9 + (0 if (ds.camera is not None and ds.camera.sigma is None) else 5)
        nu = 2 * len(uv) - p
        if nu <= 2:
            raise DegenerateMotionError(
                f"{ds.name}: {len(uv)} stations leave {nu} degrees of freedom, too few to estimate the "
                f"pixel noise; give pixel_sigma in the dataset or add stations")
        sigma = 1.0
        est = start
        for _ in range(3):  # re-weigh: with a robot prior the optimum depends on sigma
            ref = refine(_problem(ds, w_T_m, uv, base_T_flange, sigma), est, options.lm)
            _add(timings, ref)
            est = ref.estimate
            new_sigma = float(np.sqrt(np.sum(ref.residuals_px**2) / nu))
            if new_sigma <= 0 or abs(new_sigma - sigma) < 1e-3 * sigma or ds.robot_sigma is None:
                # without a robot prior the optimum does not depend on sigma: scale and stop
                cov = ref.covariance * (new_sigma / sigma) ** 2
                sigma = new_sigma
                break
            sigma = new_sigma
        else:
            cov = ref.covariance
        sigma = max(sigma, 1e-12)
        cov = cov * (nu / (nu - 2))
        estimated = True
        notes.append(f"pixel_sigma not given: estimated {sigma:.3f} px from the residuals "
                     f"({nu} degrees of freedom); the covariance is scaled to it")
    return _assemble(ds, cf, ref, cov, used, sigma, estimated, notes, timings)


def _add(timings: dict[str, float], ref: Refinement) -> None:
    for k, v in ref.timings_s.items():
        timings[k] = timings.get(k, 0.0) + v


def _assemble(ds: Dataset, cf: ClosedForm, ref: Refinement, cov: Array, used: NDArray[np.bool_],
              sigma: float, estimated: bool, notes: list[str], timings: dict[str, float]) -> Calibration:
    est = ref.estimate
    stations = []
    k = 0
    for i, s in enumerate(ds.stations):
        if used[i]:
            stations.append(StationResult(id=s.id, used=True, residual_px=ref.residuals_px[k]))
            k += 1
        else:
            stations.append(StationResult(id=s.id, used=False, residual_px=None, note="no pixel"))
    return Calibration(
        setup=ds.setup, m_T_camera=est.m_T_c, cov_m_T_camera=cov[:6, :6],
        intrinsics=Intrinsics.from_vector(est.K), cov_intrinsics=cov[6:11, 6:11],
        w_p_point=est.w_p, cov_w_p_point=cov[11:14, 11:14],
        initial=InitialEstimate(m_T_camera=cf.m_T_camera, intrinsics=cf.intrinsics, w_p_point=cf.w_p_point),
        stations=tuple(stations), pixel_sigma=float(sigma), pixel_sigma_estimated=estimated,
        covariance=cov, notes=tuple(notes), iterations=ref.iterations, errors=ref.errors,
        dataset=ds.name if ds.path is not None else None, timings_s=timings)
