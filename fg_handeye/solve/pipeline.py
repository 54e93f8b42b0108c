"""The pipeline, a pure function under the CLI: stations -> closed form -> graph -> Calibration.

With ``Options.robust`` (the default): a consensus start, a Cauchy-loss refinement over every
station, rejection by a chi-square test (on leave-one-out residuals once refined), and a final
plain least-squares refinement on the inliers, repeated until the inliers are stable
(``robust.py``).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .closed_form import (MIN_ROTATION_RAD, ClosedForm, Motions, name_list, check_motions, classify_motions, solve,
                          translation_tolerance)
from ..io.dataset import Dataset, Intrinsics, moving_frame
from .consistency import explain_misfit
from .free_start import start_without_translations
from ..errors import DegenerateMotionError, HandEyeError, InvalidInputError, OptimizationError
from ..core.projection import PINHOLE, CameraModel, camera_model, camera_prior, jacobians, project
from ..core.camera import undistort_pixels
from .graph import Estimate, Params, Problem, Refinement, refine
from ..core.noise import (FIT_TEST_ALPHA, chi2_quantile, f_quantile, f_sf, prior_information, fit_test, mixture_log_likelihood, pose_covariance, pixel_redundancy, pose_noise_in_pixels, rejection_sigma, robust_scale,
                    station_covariance, whiten)
from .observability import information, least_determined, weak_blocks
from ..io.result import Calibration, InitialEstimate, StationResult
from .robust import (CAUCHY_K, CHI2_2DOF_BOUND, REJECT_PROBABILITY, fit_subset, consensus_start,
                     deleted_residual_inliers, deleted_residual_statistics)

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: the consensus start's inlier bound: max(START_THRESHOLD_PX, START_THRESHOLD_SIGMAS * sigma)
START_THRESHOLD_PX = 8.0
START_THRESHOLD_SIGMAS = 8.0
MAX_REJECTION_ROUNDS = 5
#: where the consensus explains fewer stations than this, look for a better reading of the file
SUSPICIOUS_SHARE = 0.6
#: where the rejection removes more than this share of the stations, look too
SUSPICIOUS_REJECTED = 0.2
#: where the residuals show a pixel noise this many times the stated one, look too
SUSPICIOUS_SIGMA_RATIO = 2.0
#: captures larger than this refine only the best consensus hypothesis
LARGE_CAPTURE = 200
#: hypotheses of the consensus start where each is polished by least squares (small captures);
#: enough for 99.99 % confidence of one clean subset of 10 at 30 % outliers... up to 25 %
MAX_POLISHED_HYPOTHESES = 150
#: rotations all below this angle are reported as weak
SMALL_ROTATION_RAD = np.radians(5.0)
#: outliers are only judged where the residuals have at least this many degrees of freedom
#: (with pixel_sigma given; to estimate it robustly as well, twice as many)
MIN_DOF_FOR_REJECTION = 5


@dataclass(frozen=True, kw_only=True)
class Options:
    """How to calibrate."""

    lm: Params = field(default_factory=Params)
    robust: bool = True           # consensus start + robust refinement + outlier rejection
    workers: int = 2              # processes for marker detection
    progress: bool = False        # a progress bar for marker detection
    #: orientations closer than this count as the same (translation stations); None: from the
    #: robot's noise (closed_form.translation_tolerance)
    translation_tol_deg: float | None = None
    #: the lens where the dataset gives none: auto (test whether a radial lens explains the
    #: residuals), none (pinhole), or estimate k1, k1k2 or plumb_bob (k1 k2 p1 p2)
    distortion: str = "auto"


def detect_dataset(ds: Dataset, *, workers: int = 2, progress: bool = False) -> tuple[Dataset, dict[str, str]]:
    """Find the marker in the images of the stations that give an image but no pixel.

    Images are read relative to the dataset file's folder.  Returns the dataset with those
    pixels filled in (and each station's ``detection`` status and quality), and, for the
    stations where the marker was not found, the reason, by station id.
    """
    need = [i for i, s in enumerate(ds.stations) if s.uv_px is None and s.image is not None]
    if not need or ds.marker is None:   # no marker: board images, which calibrate() names
        return ds, {}
    from ..vision.marker import detect_images  # OpenCV lives there

    folder = ds.path.parent if ds.path is not None else Path(".")
    # through a known lens the marker is found on an undistorted window (vision/marker.py): its straight
    # edges are straight there
    cam = ds.camera
    lens_kw = ({"lens": cam.lens, "K5": cam.intrinsics.vector()} if cam is not None and cam.lens is not None
               and np.any(cam.lens.coefficients != 0) else {})
    dets = detect_images([folder / ds.stations[i].image for i in need], ds.marker, ds.image_size,
                         workers=workers, progress=progress, **lens_kw)
    stations = list(ds.stations)
    reasons: dict[str, str] = {}
    for i, d in zip(need, dets):
        info = {"status": d.status, "quality": {k: float(v) for k, v in d.quality.items() if np.isfinite(v)}}
        stations[i] = replace(stations[i], uv_px=None if d.uv_px is None else np.asarray(d.uv_px, float),
                              detection=info)
        if d.uv_px is None:
            reasons[stations[i].id] = f"marker not found in {stations[i].image}: {d.status}"
    found = len(need) - len(reasons)
    log.info("detected the marker in %d of %d images", found, len(need))
    for sid, why in reasons.items():
        log.warning("skipped station %s: %s", sid, why)
    return replace(ds, stations=tuple(stations)), reasons


def robot_covariance(ds: Dataset, base_T_flange: Array) -> Array | None:
    """(n, 6, 6) covariance of each ``w_T_m[i]`` in its tangent space, from ``robot_sigma``
    (:func:`noise.pose_covariance`), or None where the dataset gives none."""
    if ds.robot_sigma is None:
        return None
    return pose_covariance(ds.setup, base_T_flange, ds.robot_sigma.rotation_rad, ds.robot_sigma.translation_m)


class Capture:
    """The used stations of a dataset, in the moving-frame formulation."""

    def __init__(self, ds: Dataset, used: NDArray[np.bool_], reasons: dict[str, str],
                 model: CameraModel = PINHOLE, estimate_lens: tuple[str, ...] = ()) -> None:
        self.ds = ds
        self.model = model                                 # the camera model being fitted
        self.layout = model.layout
        #: lens coefficients estimated without a prior (``--distortion``); the others held at their
        #: prior, or at 0
        self.estimate_lens = estimate_lens
        self.reasons = reasons                            # why a station has no pixel, by id
        self.index = np.flatnonzero(used)                 # dataset index of each used station
        self.ids = [ds.stations[i].id for i in self.index]
        self.base_T_flange = ds.base_T_flange()[used]
        self.uv = ds.uv_px()[used]
        self.w_T_m = moving_frame(ds.setup, self.base_T_flange)
        self.cov_w_T_m = robot_covariance(ds, self.base_T_flange)
        cam = ds.camera
        # the pixels the closed form and the consensus see: undistorted through a known lens
        self.uv_start = self.uv
        if cam is not None and cam.lens is not None:
            ideal, _ = undistort_pixels(self.uv, cam.intrinsics.vector(), cam.lens)
            self.uv_start = np.where(np.isfinite(ideal), ideal, self.uv)

    def with_model(self, model: CameraModel, estimate_lens: tuple[str, ...]) -> "Capture":
        """The same stations, fitted with another camera model."""
        out = object.__new__(Capture)
        out.__dict__.update(self.__dict__)
        out.model, out.layout, out.estimate_lens = model, model.layout, estimate_lens
        return out

    def camera_prior(self) -> tuple[Array | None, Array | None]:
        """The camera vector's prior mean and std-devs for the graph (``graph.Problem``): the
        dataset's camera (and lens); ``inf`` where an entry is estimated without a prior, ``0``
        where it is held (a coefficient the model carries but does not estimate: at 0)."""
        return camera_prior(self.model, self.ds.camera, self.estimate_lens)

    def start_camera(self, K5: Array) -> Array:
        """The camera vector to start from: the dataset's camera where it gives one (else ``K5``,
        the closed form's), its lens where it gives one (else no distortion)."""
        cam = self.ds.camera
        K5 = cam.intrinsics.vector() if cam is not None else np.asarray(K5, dtype=np.float64)
        return self.model.vector(K5, None if cam is None else cam.lens)

    def problem(self, mask: NDArray[np.bool_], sigma: float, robust_k: float | None = None) -> Problem:
        mean, sig = self.camera_prior()
        return Problem(w_T_m=self.w_T_m[mask], uv_px=self.uv[mask], pixel_sigma=sigma,
                       cov_w_T_m=None if self.cov_w_T_m is None else self.cov_w_T_m[mask],
                       camera_prior=mean, camera_prior_sigma=sig, robust_k=robust_k,
                       camera_model=self.model)

    def poses(self, est: Estimate, mask: NDArray[np.bool_]) -> Array:
        """Every used station's ``w_T_m``: the refined one where ``est`` (a fit on ``mask``) has it."""
        if est.w_T_m is None:
            return self.w_T_m
        poses = self.w_T_m.copy()
        poses[mask] = est.w_T_m
        return poses

    def residuals(self, est: Estimate, mask: NDArray[np.bool_]) -> Array:
        """Observed minus reprojected at every used station (refined poses where estimated)."""
        uv_hat, _ = project(self.poses(est, mask), est.m_T_c, est.K, est.w_p, self.model)
        return self.uv - uv_hat

    @property
    def intrinsics_fixed(self) -> bool:
        return self.ds.camera is not None and self.ds.camera.sigma is None

    @property
    def free(self) -> NDArray[np.intp]:
        """Indices (in the model's layout) of the parameters the data estimate: not the camera
        entries held fixed (a camera without ``sigma``, a zero ``sigma``, a coefficient not
        estimated)."""
        return np.flatnonzero(prior_information(self.layout, self.camera_prior()[1])[0])

    def prior_info(self) -> Array | None:
        """Information (absolute units) of the priors on the :attr:`free` parameters, or None."""
        return prior_information(self.layout, self.camera_prior()[1])[1]

    @property
    def has_priors(self) -> bool:
        """Priors that weigh against the pixels (the robot's noise, a camera prior with sigma):
        then the optimum depends on the pixel sigma."""
        return self.cov_w_T_m is not None or self.prior_info() is not None

    def linearise(self, est: Estimate) -> tuple[Array, Array | None]:
        """At the commanded poses: ``(n, 2, p)`` pixel Jacobians by the free parameters, and
        ``(n, 2, 2)`` the robot's pose noise carried into each pixel [px^2] (None without it);
        one call of :func:`projection.jacobians` gives both."""
        J, B = jacobians(self.w_T_m, est.m_T_c, est.K, est.w_p, self.model)
        R = None if self.cov_w_T_m is None else pose_noise_in_pixels(B, self.cov_w_T_m)
        return J[:, :, self.free], R

    def pose_noise(self, est: Estimate) -> Array | None:
        """(n, 2, 2) the robot's pose noise carried into each pixel [px^2], or None."""
        return self.linearise(est)[1] if self.cov_w_T_m is not None else None

    def commanded_residuals(self, est: Estimate) -> Array:
        """Observed minus reprojected at the commanded poses (the reduced model's residuals)."""
        uv_hat, _ = project(self.w_T_m, est.m_T_c, est.K, est.w_p, self.model)
        return self.uv - uv_hat

    def _whitened(self, est: Estimate, sigma: float) -> tuple[Array, Array]:
        J, R = self.linearise(est)
        return whiten(J, self.commanded_residuals(est), station_covariance(sigma, R, len(self.uv)))

    def inlier_test(self, est: Estimate, mask: NDArray[np.bool_], sigma: float,
                    estimated: bool) -> NDArray[np.bool_]:
        """Deleted-residual outlier test of every used station at a fit on ``mask``, whitened by
        each station's covariance (pixel noise ``sigma`` plus the robot's pose noise)."""
        Jw, rw = self._whitened(est, sigma)
        return deleted_residual_inliers(Jw, rw, mask, len(self.free), None if estimated else 1.0,
                                        self.prior_info())

    def deleted_statistics(self, est: Estimate, mask: NDArray[np.bool_], sigma: float) -> Array:
        """(n,) the whitened squared deleted residual of every used station at a fit on ``mask``."""
        Jw, rw = self._whitened(est, sigma)
        return deleted_residual_statistics(Jw, rw, mask, self.prior_info())

    def whitened_sq(self, est: Estimate, sigma: float) -> Array:
        """(n,) ``e_i^T C_i^{-1} e_i`` of the commanded residuals (chi-square, 2 dof, for an inlier)."""
        e = self.commanded_residuals(est)
        C = station_covariance(sigma, self.pose_noise(est), len(e))
        return np.einsum("na,nab,nb->n", e, np.linalg.inv(C), e)

    def log_likelihood(self, est: Estimate, mask: NDArray[np.bool_], sigma: float) -> float:
        """How well a fit on ``mask`` explains every used station, its outliers included
        (:func:`noise.mixture_log_likelihood` at the commanded poses, pixel noise ``sigma`` plus
        the robot's): the robust rounds' choice between consensus hypotheses."""
        e = self.commanded_residuals(est)
        return mixture_log_likelihood(e, station_covariance(sigma, self.pose_noise(est), len(e)), mask,
                                      self.ds.image_size)

    def scale(self, est: Estimate, mask: NDArray[np.bool_]) -> float:
        """A robust pixel sigma from the commanded residuals of ``mask`` at a fit on (about) it."""
        shrink = max(self.residual_dof(mask), 1) / (2 * int(mask.sum()))  # residuals at an optimum
        R = self.pose_noise(est)
        return max(robust_scale(self.commanded_residuals(est)[mask], None if R is None else R[mask], shrink), 1e-3)

    def rejection_sigma(self, est: Estimate, mask: NDArray[np.bool_]) -> float:
        """The outlier tests' pixel sigma at a fit on (about) ``mask``: the robust scale where no
        sigma is stated; else the stated one unless the robust scale is significantly larger."""
        robust = self.scale(est, mask)
        if self.ds.pixel_sigma is None:
            return robust
        return rejection_sigma(self.ds.pixel_sigma, robust, int(mask.sum()))

    def pixel_redundancy(self, est: Estimate, mask: NDArray[np.bool_], sigma: float) -> float:
        """The share of the residual degrees of freedom that the pixels of ``mask`` keep (after
        the free poses and the priors took theirs): ``noise.pixel_redundancy``."""
        J, R = self.linearise(est)
        return pixel_redundancy(J, station_covariance(sigma, R, len(self.uv)), sigma, mask, self.prior_info())

    def residual_dof(self, mask: NDArray[np.bool_]) -> int:
        """``2 n - p``: measurements of the stations ``mask`` minus the free parameters."""
        return 2 * int(mask.sum()) - len(self.free)

    def fit_dof(self, mask: NDArray[np.bool_]) -> int:
        """Degrees of freedom of the graph's chi-square at its optimum: pixels and prior rows
        minus the free parameters (each pose prior row pays for its pose)."""
        pi = self.prior_info()
        return self.residual_dof(mask) + (0 if pi is None else int(np.count_nonzero(np.diag(pi))))

    def dof(self, mask: NDArray[np.bool_]) -> int:
        """:meth:`fit_dof`, checked where the pixel noise must be estimated from it."""
        n = int(mask.sum())
        nu = self.fit_dof(mask)     # a camera prior's rows count: they free pixel redundancy
        if nu <= 2 and self.ds.pixel_sigma is None:
            raise DegenerateMotionError(
                f"{self.ds.name}: {n} stations leave {nu} degrees of freedom, too few to estimate the "
                f"pixel noise; give pixel_sigma in the dataset or add stations")
        return nu


@dataclass(frozen=True)
class _Final:
    ref: Refinement
    cov: Array
    sigma: float
    estimated: bool
    note: str | None
    dof: float | None = None      # the pixels' redundancy, where sigma was estimated


def _timed(timings: dict[str, float], ref: Refinement) -> Refinement:
    for k, v in ref.timings_s.items():
        timings[k] = timings.get(k, 0.0) + v
    return ref


def _least_squares(cap: Capture, mask: NDArray[np.bool_], start: Estimate, options: Options,
                   timings: dict[str, float]) -> _Final:
    """Plain least squares on the stations ``mask``, with an honest covariance.

    With ``pixel_sigma`` given, the fit's chi-square (``2 x`` the graph error: pixels, pose priors
    and the camera prior, whitened) is tested against its degrees of freedom
    (:func:`noise.fit_test`, two-sided at :data:`noise.FIT_TEST_ALPHA`).  Where it passes, the
    stated sigma is used.  Where the residuals are larger than it (or where no sigma is given),
    the pixel sigma is estimated jointly with everything else (:func:`_estimate_sigma`) and the
    covariance is that of the Student-t predictive with the pixels' redundancy ``nu``: scaled by
    ``nu / (nu - 2)``, so its NEES averages the number of dof however few stations there are.
    Where the residuals are smaller than the stated sigma, the stated (larger) one is kept and
    the result says so.
    """
    ds = cap.ds
    if ds.pixel_sigma is not None:
        ref = _timed(timings, refine(cap.problem(mask, ds.pixel_sigma), start, options.lm))
        nu_fit = cap.fit_dof(mask)
        verdict = fit_test(2.0 * ref.error, nu_fit)
        if verdict == "ok":
            return _Final(ref=ref, cov=ref.covariance, sigma=ds.pixel_sigma, estimated=False, note=None)
        # the value the residuals give: one variance-component step at the stated fit
        sigma_res = float(np.sqrt(np.sum(ref.residuals_px**2)
                                  / max(cap.pixel_redundancy(ref.estimate, mask, ds.pixel_sigma), 1e-9)))
        fin = (_estimate_sigma(cap, mask, ref.estimate, sigma_res, options, timings) if verdict == "too_small"
               else replace(_Final(ref=ref, cov=ref.covariance, sigma=sigma_res, estimated=True, note=None)))
        chi2 = 2.0 * ref.error
        how = (f"chi-square {chi2:.4g} with {nu_fit} degrees of freedom, outside its "
               f"{100 * (1 - 2 * FIT_TEST_ALPHA):.1f} % range")
        if verdict == "too_small" and fin.sigma <= ds.pixel_sigma:
            note = (f"the fit's {how} for pixel_sigma {ds.pixel_sigma:.3g} px, but the pixel residuals agree with "
                    f"it ({fin.sigma:.3g} px): a prior (camera or robot_sigma) disagrees with the data")
            return _Final(ref=ref, cov=ref.covariance, sigma=ds.pixel_sigma, estimated=False, note=note)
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
        return _Final(ref=ref, cov=ref.covariance, sigma=ds.pixel_sigma, estimated=False, note=note)
    cap.dof(mask)
    fin = _estimate_sigma(cap, mask, start, 1.0, options, timings)
    return replace(fin, note=f"pixel_sigma not given: estimated {fin.sigma:.3f} px from the residuals "
                             f"({fin.dof:.1f} degrees of freedom); the covariance is scaled to it")


#: the joint estimate of the pixel sigma stops when it changes by less than this (relative)
SIGMA_TOL = 1e-3
MAX_SIGMA_ROUNDS = 8


def _estimate_sigma(cap: Capture, mask: NDArray[np.bool_], start: Estimate, sigma0: float, options: Options,
                    timings: dict[str, float]) -> _Final:
    r"""The pixel sigma estimated jointly with the calibration (a variance component).

    Fit at ``sigma``, then ``sigma^2 = sum |v_i|^2 / r_pix`` with the pixel residuals ``v_i`` the
    graph leaves (at its refined poses) and their redundancy ``r_pix`` (:func:`noise.pixel_redundancy`:
    what the free poses and the priors absorb is not counted), repeated to the fixed point.  Without
    priors the optimum does not depend on sigma, ``r_pix = 2 n - p`` and one fit suffices.
    """
    sigma, est = sigma0, start
    for _ in range(MAX_SIGMA_ROUNDS):
        ref = _timed(timings, refine(cap.problem(mask, sigma), est, options.lm))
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
    return _Final(ref=ref, cov=cov * (nu / (nu - 2)), sigma=sigma, estimated=True, note=None, dof=nu)


def _polisher(cap: Capture, options: Options):  # noqa: ANN202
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


def _robust_candidate(cap: Capture, cand: ClosedForm, threshold_px: float, options: Options,
                      timings: dict[str, float]) -> tuple[NDArray[np.bool_], _Final, ClosedForm]:
    """One consensus hypothesis through the robust refinement; returns (inliers, final, start)."""
    ds = cap.ds
    n = len(cap.uv)
    front = cand.depths_m > 0
    est = Estimate(m_T_c=cand.m_T_camera, K=cap.start_camera(cand.intrinsics.vector()), w_p=cand.w_p_point)
    own = cap.start_camera(cand.intrinsics.vector())
    own[:5] = cand.intrinsics.vector()     # the hypothesis with its own intrinsics
    r0 = cap.residuals(replace(est, K=own), front)
    mask = front & (np.linalg.norm(r0, axis=1) < threshold_px)
    if cap.residual_dof(mask) < 1 and cap.estimate_lens:
        # a strong lens that the pinhole start does not know puts most stations beyond the
        # threshold, too few to fit the lens on: every station in front starts it instead (the
        # robust loss and the rounds below then judge them)
        mask = front.copy()
    _check_enough(cap, mask)
    if n <= LARGE_CAPTURE:
        # least squares on the consensus set: a start close enough for the robust loss (a large
        # capture's closed form already is)
        ls = _timed(timings, refine(cap.problem(mask, ds.pixel_sigma or 1.0), est, options.lm, covariance=False))
        est = replace(ls.estimate, w_T_m=None)  # the poses of a fit on another mask do not carry over
    # the Cauchy loss at the stated sigma (where the dataset gives none, a robust scale): a stated
    # sigma too small only flattens the weights of the good stations alike, while a robust scale
    # of a small capture with an outlier among the consensus can be inflated by it
    sigma = ds.pixel_sigma if ds.pixel_sigma is not None else cap.scale(est, mask)
    _, z = project(cap.w_T_m, est.m_T_c, est.K, est.w_p, cap.model)
    front = z > 0
    rob = _timed(timings, refine(cap.problem(front, sigma, CAUCHY_K), est, options.lm, covariance=False))
    est = replace(rob.estimate, w_T_m=None)
    # the rejection's sigma: the stated one unless the residuals are significantly larger (a too
    # small stated sigma must not turn good stations into outliers)
    mask = (cap.whitened_sq(est, cap.rejection_sigma(est, front)) <= CHI2_2DOF_BOUND) & front
    mask, fin = _rounds(cap, mask, est, front, options, timings)
    if fin.estimated and n <= LARGE_CAPTURE:
        dropped = _masked_outliers(cap, mask, fin, options, timings)
        if dropped is not None:
            mask, fin = _rounds(cap, dropped, replace(fin.ref.estimate, w_T_m=None), front, options, timings)
    cal = _assemble(cap, cand, fin, mask, [], timings)
    undetermined = [d for d in weak_blocks(cal, ds.image_size) if d.undetermined]
    if undetermined:
        d = undetermined[0]
        raise DegenerateMotionError(f"{ds.name}: the inliers of this start do not determine {d.description} "
                                    f"(1 sigma {d.sigma:.3g} {d.unit}). {d.advice}")
    return mask, fin, cand


def _rounds(cap: Capture, mask: NDArray[np.bool_], est: Estimate, front: NDArray[np.bool_], options: Options,
            timings: dict[str, float]) -> tuple[NDArray[np.bool_], _Final]:
    """Least squares on ``mask`` and the deleted-residual test of every station, until the inliers
    are stable (or cycle: the last fit is kept)."""
    ds = cap.ds
    seen: set[bytes] = set()
    for _ in range(MAX_REJECTION_ROUNDS):
        _check_enough(cap, mask)
        seen.add(mask.tobytes())
        fin = _explained(cap, mask, est, lambda: _least_squares(cap, mask, est, options, timings))
        est = replace(fin.ref.estimate, w_T_m=None)
        if ds.pixel_sigma is None:
            new_mask = cap.inlier_test(fin.ref.estimate, mask, fin.sigma, True) & front
        else:
            new_mask = cap.inlier_test(fin.ref.estimate, mask, cap.rejection_sigma(fin.ref.estimate, mask), False) & front
        if new_mask.tobytes() in seen:
            break
        mask = new_mask
    return mask, fin


#: the search for outliers that hide each other drops at most this many stations
MAX_MASKED_OUTLIERS = 8


def _masked_outliers(cap: Capture, mask: NDArray[np.bool_], fin: _Final, options: Options,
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
            f = _least_squares(cap, nxt, replace(cur_fin.ref.estimate, w_T_m=None), options, timings)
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


def _understated(cap: Capture, mask: NDArray[np.bool_], fin: _Final, options: Options,
                 timings: dict[str, float]) -> tuple[NDArray[np.bool_], _Final]:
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
        alt = _least_squares(cap, front, est, options, timings)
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
    if _masked_outliers(cap, front, alt, options, timings) is not None:
        return mask, fin
    kept = [cap.ids[i] for i in np.flatnonzero(~mask)]
    note = (f"{alt.note}; at the stated pixel_sigma {name_list(kept)} would be outlier(s), at "
            f"{alt.sigma:.3g} px none is: kept")
    return front, replace(alt, note=note)


def _explained(cap: Capture, mask: NDArray[np.bool_], est: Estimate, solve_it):  # noqa: ANN001, ANN202
    """Run ``solve_it``; where the information matrix is singular, name the missing direction."""
    try:
        return solve_it()
    except DegenerateMotionError as e:
        H = information(cap.w_T_m[mask], est.m_T_c, est.K, est.w_p, 1.0, cap.model)
        raise DegenerateMotionError(
            f"{cap.ds.name}: the capture does not determine every unknown: the least-determined "
            f"direction is {least_determined(H, cap.layout)} (the information matrix is singular or too poorly "
            f"conditioned); add motions that change it") from e


def _check_enough(cap: Capture, mask: NDArray[np.bool_]) -> None:
    """After rejection the inliers must still over-determine the 14 unknowns."""
    if cap.residual_dof(mask) < 1:
        out = [cap.ids[i] for i in np.flatnonzero(~mask)]
        raise DegenerateMotionError(
            f"after rejecting {len(out)} outlier(s) ({name_list(out)}) only {int(mask.sum())} stations "
            f"remain, too few to determine the calibration")


def calibrate(dataset: Dataset, options: Options = Options()) -> Calibration:
    """Calibrate: closed form (robust: consensus), the factor graph, covariances.

    Stations without a pixel are skipped and named in the result; with ``options.robust``,
    outliers are rejected and flagged.

    Raises
    ------
    DegenerateMotionError
        The data cannot determine the answer.
    """
    if _is_board(dataset):
        return _calibrate_board(dataset, options)
    ds, reasons = detect_dataset(dataset, workers=options.workers, progress=options.progress)
    for st in ds.stations:
        board = st.corners is not None or (st.image is not None and ds.marker is None)
        if st.uv_px is None and board and st.id not in reasons:
            reasons[st.id] = ("board corners only, in a capture of the fixed point: a calibration uses the point or "
                              "the board, not both (give the board stations a dataset of their own)")
            log.warning("skipped station %s: %s", st.id, reasons[st.id])
    uv_all = ds.uv_px()
    used = np.all(np.isfinite(uv_all), axis=1)
    skipped = [s.id for s, u in zip(ds.stations, used) if not u and s.id not in reasons]
    if skipped:
        log.warning("skipped %d station(s) without a pixel: %s", len(skipped), name_list(skipped, 10))
    if not used.any():
        why = next(iter(reasons.values()), "no station has a pixel")
        raise DegenerateMotionError(f"{ds.name}: no station has a pixel to calibrate from "
                                    f"({len(ds.stations)} skipped; e.g. {ds.stations[0].id}: {why})")
    model, estimate, how = requested_model(ds, options)
    cap = Capture(ds, used, reasons, model, estimate)
    st = _start(cap, options)
    if how != "auto":
        cal = _solve(cap, st, options)
        lens_note = how
    else:
        cal, lens_note = _auto_lens(cap, st, options)
    notes = list(st.notes) + list(cal.notes)
    if lens_note:
        notes.append(lens_note)
    for note in notes:
        log.warning("%s", note) if not note.startswith("lens model:") else log.info("%s", note)
    cal = replace(cal, notes=tuple(notes), lens_choice=lens_note)
    return _judge(cal, ds)


def _is_board(ds: Dataset) -> bool:
    """A board dataset: a target section (not the fixed point) whose stations give corners or
    images to find the board in, and no station a fixed point's pixel."""
    t = ds.target
    if t is None or getattr(t, "type", "point") in ("point", "fixed_point"):
        return False
    if any(s.uv_px is not None for s in ds.stations):
        return False   # a fixed-point capture; its corner-only stations are skipped and named
    return any(s.corners is not None or (s.image is not None and ds.marker is None) for s in ds.stations)


def _calibrate_board(ds: Dataset, options: Options) -> Calibration:
    """A board dataset: the board found in the images where needed, then the board calibration."""
    from .board_calibrate import calibrate_board

    if options.distortion not in ("auto", "plumb_bob"):
        raise InvalidInputError(f"{ds.name}: --distortion {options.distortion}: a board calibration estimates "
                                f"its lens (k1 k2 p1 p2) unless the dataset gives one")
    need = [s for s in ds.stations if s.corners is None and s.image is not None]
    notes: list[str] = []
    if need:
        from ..vision.board import detect_dataset_boards   # OpenCV lives there

        ds, reasons, report = detect_dataset_boards(ds, workers=options.workers, progress=options.progress)
        for sid, why in reasons.items():
            log.warning("skipped station %s: %s", sid, why)
        summary = getattr(report, "summary", None)
        if callable(summary):
            notes.append(str(summary()))
    cal = calibrate_board(ds, options.lm, robust=options.robust)
    notes += list(cal.notes)
    for n in notes:
        log.warning("%s", n)
    return replace(cal, notes=tuple(notes))


#: where a dataset gives no lens, ``--distortion`` estimates these coefficients (GTSAM's Cal3DS2)
DISTORTION_MODES = {"none": (), "k1": ("k1",), "k1k2": ("k1", "k2"), "plumb_bob": ("k1", "k2", "p1", "p2"),
                    "auto": ()}
#: the level of the tests that choose the lens under ``--distortion auto`` (at 1e-2 auto chose a
#: lens in 2-4 % of pinhole scenes and the pinhole benchmark's error / bound rose to 1.11)
LENS_TEST_ALPHA = 1e-3


def requested_model(ds: Dataset, options: Options) -> tuple[CameraModel, tuple[str, ...], str]:
    """The camera model to fit, the lens coefficients to estimate without a prior, and how it was
    chosen (``"auto"``: decided after a pinhole fit)."""
    mode = options.distortion
    if mode not in DISTORTION_MODES:
        raise InvalidInputError(f"--distortion: expected one of {', '.join(DISTORTION_MODES)}, got {mode!r}")
    lens = ds.camera.lens if ds.camera is not None else None
    if lens is not None:
        if mode != "auto":
            raise InvalidInputError(f"{ds.name}: --distortion {mode}: the dataset gives its lens (camera.distortion "
                                    f"or camera_info, {lens.name}); give its sigma to estimate it, or remove it")
        k3 = lens.name == "plumb_bob" and (lens.coefficients[4] != 0 or lens.estimated[4])
        model = camera_model(lens.model, k3=k3)
        held = "held fixed" if not lens.estimated.any() else "estimated from its prior"
        return model, (), f"lens model: {lens.name} from the dataset ({held})"
    if mode == "auto":
        return PINHOLE, (), "auto"
    if mode == "none":
        return PINHOLE, (), "lens model: pinhole (--distortion none)"
    est = DISTORTION_MODES[mode]
    return camera_model("plumb_bob"), est, f"lens model: plumb_bob, estimating {' '.join(est)} (--distortion {mode})"


@dataclass(frozen=True)
class _Start:
    """What every model's fit starts from: the motions, the closed form or consensus."""

    motions: Motions
    cf: ClosedForm
    cons: object | None       # robust.Consensus
    share: float
    threshold: float
    notes: tuple[str, ...]
    timings: dict[str, float]


def _start(cap: Capture, options: Options) -> _Start:
    ds = cap.ds
    notes: list[str] = []
    timings: dict[str, float] = {"closed_form": 0.0, "lm": 0.0, "covariance": 0.0}
    t0 = time.perf_counter()
    tol = translation_tolerance(None if ds.robot_sigma is None else ds.robot_sigma.rotation_rad,
                                None if options.translation_tol_deg is None else np.radians(options.translation_tol_deg))
    motions = classify_motions(cap.w_T_m[:, :3, :3], [ds.stations[i].motion for i in cap.index], cap.ids,
                               tol_rad=tol)
    notes.extend(motions.notes)
    sigma_hint = ds.pixel_sigma if ds.pixel_sigma is not None else 1.0
    threshold = max(START_THRESHOLD_PX, START_THRESHOLD_SIGMAS * sigma_hint)
    try:
        check_motions(cap.w_T_m, motions)
    except DegenerateMotionError as why:   # not the seed's protocol: free motions with a known camera
        free = start_without_translations(ds, cap.w_T_m, cap.uv_start, motions, len(cap.free), threshold, why)
        timings["closed_form"] = time.perf_counter() - t0
        return _Start(motions=motions, cf=free.consensus.start, cons=free.consensus if options.robust else None,
                      share=free.share, threshold=threshold, notes=(*notes, free.note), timings=timings)
    notes.extend(_motion_notes(motions, cap.ids))
    cons, share = None, 1.0
    used = np.zeros(len(ds.stations), dtype=bool)
    used[cap.index] = True
    if options.robust:
        small = len(cap.uv) <= LARGE_CAPTURE
        cons = consensus_start(cap.w_T_m, cap.uv_start, motions, threshold_px=threshold,
                               polish=_polisher(cap, options) if small else None,
                               max_hypotheses=MAX_POLISHED_HYPOTHESES if small else 500)
        share = float(np.mean(cons.inliers))
        if share < SUSPICIOUS_SHARE:
            why = explain_misfit(ds, used, share, threshold)
            if why:
                raise InvalidInputError(why)
        cf = cons.start
    else:
        cf = solve(cap.w_T_m, cap.uv_start, motions, cap.ids)
    timings["closed_form"] = time.perf_counter() - t0
    return _Start(motions=motions, cf=cf, cons=cons, share=share, threshold=threshold, notes=tuple(notes),
                  timings=timings)


def _solve(cap: Capture, st: _Start, options: Options) -> Calibration:
    """The refinement of one camera model from the start: least squares, or the robust rounds."""
    ds = cap.ds
    motions, cf, cons, share, threshold = st.motions, st.cf, st.cons, st.share, st.threshold
    timings = dict(st.timings)
    notes: list[str] = []
    n = len(cap.uv)
    everyone = np.ones(n, dtype=bool)
    used = np.zeros(len(ds.stations), dtype=bool)
    used[cap.index] = True
    start = Estimate(m_T_c=cf.m_T_camera, K=cap.start_camera(cf.intrinsics.vector()), w_p=cf.w_p_point)

    nu = cap.dof(everyone)
    robust = options.robust and nu >= MIN_DOF_FOR_REJECTION * (1 if ds.pixel_sigma is not None else 2)
    if options.robust and not robust:
        notes.append(f"only {n} stations: too little redundancy ({nu} degrees of freedom) to judge "
                     f"outliers; none rejected")
    if not robust:
        mask = everyone
        fin = _explained(cap, mask, start, lambda: _least_squares(cap, mask, start, options, timings))
    else:
        # from each of the best few consensus hypotheses (one on large captures, whose closed
        # form is accurate): least squares on its consensus set, a Cauchy-loss refinement over
        # every station, chi-square rejection and least squares until the inliers are stable;
        # keep the candidate that explains every station best (inliers Gaussian at the sigma of its
        # fit, outliers anywhere in the image): "most inliers" would prefer a hypothesis that keeps
        # its outliers by estimating a sigma large enough for them
        results = []
        failure: HandEyeError | None = None
        for cand in cons.starts[:None if n <= LARGE_CAPTURE else 1]:
            try:
                got = _robust_candidate(cap, cand, cons.threshold_px, options, timings)
            except HandEyeError as e:
                failure = failure or e
                continue
            results.append(got)
        # the hypotheses ranked at one pixel sigma (the smallest any of them found): a sigma of
        # each one's own would favour the one that keeps its outliers and inflates its sigma
        sigma_c = min((r[1].sigma for r in results), default=1.0)
        best = max(results, key=lambda r: cap.log_likelihood(r[1].ref.estimate, r[0], sigma_c), default=None)
        if best is None:
            raise DegenerateMotionError(
                f"{ds.name}: no subset of the {n} stations explains the others ({nu} degrees of freedom): "
                f"too little redundancy to tell outliers from good stations, or inconsistent data "
                f"(last problem: {failure}); add stations, or use --no-robust to use every station") from failure
        mask, fin, cf = best
        if ds.pixel_sigma is not None and not fin.estimated and not mask.all():
            mask, fin = _understated(cap, mask, fin, options, timings)
        # the result's "initial" is the plain closed form on the final inliers (the consensus
        # hypothesis may have been polished by least squares on its subset)
        refs = [i for i in np.flatnonzero(mask & motions.is_translation)]
        if refs:
            ref = motions.reference if mask[motions.reference] else refs[0]
            cf = fit_subset(cap.w_T_m, cap.uv_start, motions, np.flatnonzero(mask), ref) or cf
        rejected = [cap.ids[i] for i in np.flatnonzero(~mask)]
        noisier = ds.pixel_sigma is not None and fin.sigma > SUSPICIOUS_SIGMA_RATIO * ds.pixel_sigma
        if len(rejected) > SUSPICIOUS_REJECTED * n or noisier:
            # the consensus share: what the stated noise explains (the rejection may have used a
            # larger, robust scale)
            why = explain_misfit(ds, used, min(share, 1.0 - len(rejected) / n), threshold)
            if why:
                raise InvalidInputError(why)
        if len(rejected) > SUSPICIOUS_REJECTED * n:
            notes.append(f"{len(rejected)} of {n} stations ({100 * len(rejected) / n:.0f} %) are inconsistent with "
                         f"the rest: check the capture (poses, units, setup, detections)")
        if rejected:
            notes.append(f"rejected {len(rejected)} outlier station(s) by the leave-one-out chi-square test "
                         f"(false alarms {REJECT_PROBABILITY:g} per station; pixel sigma {fin.sigma:.3g} px): "
                         f"{name_list(rejected, 10)}")
    if fin.note:
        notes.append(fin.note)
    if not fin.ref.converged:
        notes.append(f"the refinement stopped at its cap of {options.lm.max_iterations} Levenberg-Marquardt "
                     f"iterations before converging (graph error {fin.ref.errors[-2]:.6g} -> "
                     f"{fin.ref.errors[-1]:.6g} in the last one): the estimate may not be the optimum")
    return _assemble(cap, cf, fin, mask, notes, timings)


#: the lens ``--distortion auto`` fits where the pinhole's residuals show one: OpenCV's default
#: terms without k3 (radial k1 k2, tangential p1 p2).  All four are estimated: a term left out
#: because it is not significant (a decentring of a few 1e-4, which the principal point and the
#: hand-eye rotation nearly absorb) still biases the hand-eye by more than its error bars.
AUTO_LENS = ("k1", "k2", "p1", "p2")
#: the score tests at the pinhole fit, each at half of :data:`LENS_TEST_ALPHA` (Bonferroni)
AUTO_LENS_TESTS = (("k1", "k2"), AUTO_LENS)


def _auto_lens(cap: Capture, st: _Start, options: Options) -> tuple[Calibration, str]:
    """``--distortion auto`` where the dataset gives no lens: fit the pinhole, and fit the lens
    :data:`AUTO_LENS` where its residuals show one: a score test at the pinhole fit of the radial
    terms (2 dof) or of all four (4 dof) is significant (each at half of
    :data:`LENS_TEST_ALPHA`).  Where the pinhole fit rejected more stations than its false alarms
    give (a strong lens makes the image's border look like outliers), a lens is fitted on the
    pinhole's inliers: where it predicts at least half of the rejected stations, and two or more,
    the lens is chosen (a gross outlier is not predicted by a lens that never saw it; on a small
    capture the lens' prediction is wide enough to take one in)."""
    lens_cap = cap.with_model(camera_model("plumb_bob"), AUTO_LENS)
    names = " ".join(AUTO_LENS)
    try:
        pinhole: Calibration | None = _solve(cap, st, options)
    except (DegenerateMotionError, OptimizationError) as e:  # a strongly distorted capture may not fit a pinhole
        pinhole, why = None, f"the pinhole fit failed ({e})"
    if pinhole is not None:
        significant, said = _lens_tests(cap, pinhole)
        rejected = [s.id for s in pinhole.stations if s.outlier]
        if not _more_than_false_alarms(len(rejected), int(sum(s.used or s.outlier for s in pinhole.stations))):
            rejected = []   # what the test's false alarms give: no sign of a lens
        if significant:
            why = f"a lens explains the residuals significantly better than a pinhole, at {LENS_TEST_ALPHA:g}: {said}"
        elif not rejected:
            return pinhole, (f"lens model: pinhole (--distortion auto: a lens does not explain the residuals "
                             f"significantly better, at {LENS_TEST_ALPHA:g}: {said})")
        else:
            back = _predicted_by_a_lens(lens_cap, pinhole, options)
            if len(back) >= max(2, (len(rejected) + 1) // 2):
                return _solve(lens_cap, st, options), (
                    f"lens model: plumb_bob, estimating {names} (--distortion auto: the pinhole fit rejected "
                    f"{len(rejected)} station(s), and a lens fitted on the others predicts {name_list(back)} within "
                    f"their error (a strong lens: the image's border looks like outliers to a pinhole); the "
                    f"pinhole's score tests at {LENS_TEST_ALPHA:g}: {said})")
            return pinhole, (f"lens model: pinhole (--distortion auto: a lens does not explain the residuals "
                             f"significantly better, at {LENS_TEST_ALPHA:g}: {said}; nor does a lens fitted on "
                             f"the other stations predict the {len(rejected)} the pinhole rejected)")
    return _solve(lens_cap, st, options), f"lens model: plumb_bob, estimating {names} (--distortion auto: {why})"


def _predicted_by_a_lens(lens_cap: Capture, pinhole: Calibration, options: Options) -> list[str]:
    """The stations the pinhole rejected that a lens fitted on the pinhole's inliers predicts
    (the deleted-residual test of a station outside the fit: its residual against the prediction's
    covariance).  A lens that never saw them cannot bend towards a gross outlier, so an outlier is
    not predicted; the border of a strongly distorted image is."""
    idx = lens_cap.index
    was = np.array([s.used for s in pinhole.stations])[idx]
    out = np.array([s.outlier for s in pinhole.stations])[idx]
    start = Estimate(m_T_c=pinhole.m_T_camera, K=lens_cap.model.vector(pinhole.intrinsics.vector(), None),
                     w_p=pinhole.w_p_point)
    try:
        fin = _least_squares(lens_cap, was, start, options, {})
    except HandEyeError:
        return []
    # at the pinhole's pixel sigma: a lens fit free to widen its own (a stated sigma too small for
    # the residuals) would predict anything
    ok = lens_cap.inlier_test(fin.ref.estimate, was, pinhole.pixel_sigma, False)
    return [lens_cap.ids[i] for i in np.flatnonzero(out & ok)]


def _more_than_false_alarms(r: int, n: int, alpha: float = LENS_TEST_ALPHA) -> bool:
    """Whether ``r`` rejections among ``n`` stations are more than the outlier test's false alarms
    (:data:`REJECT_PROBABILITY` each) give, at ``alpha``: a Poisson tail ``P(X >= r) < alpha``.
    Ten rejections of 10,000 good stations are the test's size, not a lens."""
    if r == 0:
        return False
    lam = n * REJECT_PROBABILITY
    term = math.exp(-lam)
    below = 0.0
    for k in range(r):          # P(X <= r - 1)
        below += term
        term *= lam / (k + 1)
    return 1.0 - below < alpha


def _lens_tests(cap: Capture, pinhole: Calibration) -> tuple[bool, str]:
    """The score tests of :data:`AUTO_LENS_TESTS` at a pinhole fit: (any significant, what they said)."""
    tests = []
    for group in AUTO_LENS_TESTS:
        score, bound = _lens_score(cap, pinhole, group, LENS_TEST_ALPHA / len(AUTO_LENS_TESTS))
        tests.append((group, score, bound))
    said = "; ".join(f"{' '.join(g)}: score statistic {sc:.3g} {'>' if sc > b else '<='} {b:.3g}" for g, sc, b in tests)
    return any(sc > b for _, sc, b in tests), said


def _lens_score(cap: Capture, fit: Calibration, group: tuple[str, ...], alpha: float = LENS_TEST_ALPHA
                ) -> tuple[float, float]:
    """Score (Lagrange multiplier) statistic of adding the lens terms ``group`` at ``fit`` (a
    pinhole fit of ``cap``), and its bound at ``alpha``.

    At the fit's optimum on its inliers, with the residuals and Jacobians whitened by each
    station's covariance (pixel sigma of the fit, robot noise): ``S = g_k^T [N^-1]_kk g_k`` with
    ``g = A^T r`` and ``N = A^T A`` (+ priors) over the fit's free parameters and ``group``;
    chi-square with ``len(group)`` dof where the terms are not there.  Where the pixel sigma was
    estimated from the fit's residuals (which hold the terms' misfit too), ``S`` is measured
    against the variance the residuals keep with them, ``(RSS0 - S) / (nu0 - k)`` (k F(k, nu0 - k),
    for which chi-square k is the large-sample bound)."""
    model = camera_model("plumb_bob")
    test_cap = cap.with_model(model, group)
    mask = np.array([s.used for s in fit.stations])[cap.index]
    K = model.vector(fit.intrinsics.vector(), fit.lens)
    est = Estimate(m_T_c=fit.m_T_camera, K=K, w_p=fit.w_p_point)
    J, R = test_cap.linearise(est)
    C = station_covariance(fit.pixel_sigma, R, len(cap.uv))
    Jw, rw = whiten(J[mask], test_cap.commanded_residuals(est)[mask], C[mask])
    A = Jw.reshape(-1, Jw.shape[2])
    N = A.T @ A
    pi = test_cap.prior_info()
    if pi is not None:
        N = N + pi
    g = A.T @ rw.ravel()
    free = list(test_cap.free)
    k = [free.index(test_cap.layout.index(name)) for name in group]
    Ninv = np.linalg.pinv(N)
    score = float(g[k] @ Ninv[np.ix_(k, k)] @ g[k])
    if fit.pixel_sigma_estimated:
        # the fit's sigma includes what the terms would explain: measure the score against the
        # residual variance left with them (to first order: RSS1 = RSS0 - S sigma0^2); the
        # statistic is then k F(k, nu0 - k), whose bound is F's, not chi-square's
        q = len(group)
        rss0, dof0 = max(float(np.sum(rw**2)), 1e-300), max(cap.residual_dof(mask), q + 1)
        rss1 = max(rss0 - score, 1e-12 * rss0)
        score = score / (rss1 / (dof0 - q))
        return score, q * f_quantile(alpha, q, dof0 - q)
    return score, chi2_quantile(alpha, len(group))


def _motion_notes(motions: Motions, ids: list[str]) -> list[str]:
    """Warnings about motions that count for little (before solving)."""
    notes = []
    tiny = np.flatnonzero(~motions.is_translation & ~motions.is_rotation)
    if len(tiny):
        notes.append(f"{len(tiny)} station(s) rotate less than {np.degrees(MIN_ROTATION_RAD):g} deg from the "
                     f"reference ({name_list([ids[i] for i in tiny])}): they count neither as translations nor as "
                     f"rotations for the closed form")
    rot = motions.angle_rad[motions.is_rotation]
    if len(rot) and np.max(rot) < SMALL_ROTATION_RAD:
        notes.append(f"the rotations are small (at most {np.degrees(np.max(rot)):.2f} deg): the hand-eye "
                     f"translation and the point are weakly determined; rotate by 20-40 deg")
    return notes


def _judge(cal: Calibration, ds: Dataset) -> Calibration:
    """Weak directions become warnings; an undetermined one an error (exit code 3)."""
    K = cal.intrinsics
    if K.fx <= 0 or K.fy <= 0:
        raise InvalidInputError(
            f"{ds.name}: the pixels look mirrored (one image axis flipped): the best fit has fx = {K.fx:.1f} px, "
            f"fy = {K.fy:.1f} px; pixels are [u right, v down] in the camera's optical frame "
            f"(x right, y down, z forward): check the image orientation")
    notes = list(cal.notes)
    for d in weak_blocks(cal, ds.image_size):
        if d.undetermined:
            raise DegenerateMotionError(f"{ds.name}: the capture does not determine {d.description} "
                                        f"(1 sigma {d.sigma:.3g} {d.unit}). {d.advice}")
        if d.weak:
            log.warning("%s", d.message())
            notes.append(d.message())
    return replace(cal, notes=tuple(notes))


def _assemble(cap: Capture, cf: ClosedForm, fin: _Final, mask: NDArray[np.bool_], notes: list[str],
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
