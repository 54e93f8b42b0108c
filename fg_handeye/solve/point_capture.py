"""The fixed point's capture: the used stations of a dataset in the moving-frame formulation, and
what every stage asks of them (the problem, residuals, whitening, tests, degrees of freedom).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..io.dataset import Dataset, moving_frame
from ..errors import DegenerateMotionError
from ..core.projection import PINHOLE, CameraModel, camera_prior, jacobians, project
from ..core.camera import undistort_pixels
from .graph import Estimate, Problem
from ..core.noise import (prior_information, mixture_log_likelihood, pose_covariance, pixel_redundancy,
                          pose_noise_in_pixels, rejection_sigma, robust_scale, station_covariance, whiten)
from .robust import deleted_residual_inliers, deleted_residual_statistics

Array = NDArray[np.float64]


def robot_covariance(ds: Dataset, base_T_flange: Array) -> Array | None:
    """(n, 6, 6) covariance of each ``w_T_m[i]`` in its tangent space, from ``robot_sigma``
    (:func:`noise.pose_covariance`), or None where the dataset gives none."""
    if ds.robot_sigma is None:
        return None
    return pose_covariance(ds.setup, base_T_flange, ds.robot_sigma.rotation_rad, ds.robot_sigma.translation_m)


class Capture:
    """The used stations of a dataset, in the moving-frame formulation."""

    def __init__(self, ds: Dataset, used: NDArray[np.bool_], reasons: dict[str, str],
                 model: CameraModel = PINHOLE, estimate_lens: tuple[str, ...] = (),
                 lens_prior: dict[str, float] | None = None) -> None:
        self.ds = ds
        self.model = model                                 # the camera model being fitted
        self.layout = model.layout
        #: lens coefficients estimated without a prior (``--distortion``); the others held at their
        #: prior, or at 0
        self.estimate_lens = estimate_lens
        #: zero-mean prior std-devs of lens coefficients the dataset does not give (a nuisance lens)
        self.lens_prior = lens_prior
        #: nuisance lens coefficients held at these values (a stage of ``lens_choice.auto_lens``)
        self.lens_hold: dict[str, float] = {}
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

    def with_model(self, model: CameraModel, estimate_lens: tuple[str, ...],
                   lens_prior: dict[str, float] | None = None, lens_hold: dict[str, float] | None = None
                   ) -> "Capture":
        """The same stations, fitted with another camera model (and a nuisance lens prior, and
        nuisance coefficients held at given values)."""
        out = object.__new__(Capture)
        out.__dict__.update(self.__dict__)
        out.model, out.layout, out.estimate_lens, out.lens_prior = model, model.layout, estimate_lens, lens_prior
        out.lens_hold = dict(lens_hold or {})
        return out

    def camera_prior(self) -> tuple[Array | None, Array | None]:
        """The camera vector's prior mean and std-devs for the graph (``graph.Problem``): the
        dataset's camera (and lens); ``inf`` where an entry is estimated without a prior, ``0``
        where it is held (a coefficient the model carries but does not estimate: at 0); the
        nuisance lens prior's std-devs where the capture carries one."""
        return camera_prior(self.model, self.ds.camera, self.estimate_lens, self.lens_prior, self.lens_hold)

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
