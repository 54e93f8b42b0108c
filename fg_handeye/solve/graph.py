"""The factor graph (GTSAM): the only module that imports gtsam.

Variables: the moving-frame pose of every station ``X(i) = w_T_m[i]`` (commanded poses: a
prior of the robot's repeatability where the dataset gives ``robot_sigma``, else held fixed by
a prior of :data:`FIXED_SIGMA`), the hand-eye pose ``T = m_T_c``, the point ``P = w_p`` and the
camera ``K``: intrinsics and lens coefficients in one calibration variable (a prior where the
dataset gives ``camera`` with ``sigma``; held fixed the same way where it gives ``camera``
without; a coefficient the model does not estimate is held at 0).  One projection factor per
observation, ``Camera(X(i) * T, K).project(P) - uv_i``, isotropic noise ``pixel_sigma``; the
factor and calibration class come from one table, :data:`_CALIBRATIONS`, keyed by the camera
model's ``graph_class`` (``projection.CameraModel``): GTSAM's PPPC factors for ``Cal3_S2``,
``Cal3DS2`` and ``Cal3Fisheye``, and a ``CustomFactor`` with the exact numpy projection of
``camera.py`` for the models GTSAM has no class for (plumb_bob with k3, rational_polynomial).
A capture of more than :data:`BATCH_STATIONS` stations whose poses are held has no pose
variables: one ``CustomFactor`` for every station (:func:`_point_batch`).  A board has one factor
per station for all its corners, on the station's pose, the hand-eye, the board's pose ``B =
w_T_target`` and the camera (:func:`_station_corners`): the board is exactly rigid.  In the
batched factors a Cauchy loss is applied per observation as GTSAM's robust noise model does it
(:func:`cauchy_rows`).

Covariances come from ``gtsam.Marginals`` at the estimate, in GTSAM's local coordinates:
hand-eye ``[rx, ry, rz, tx, ty, tz]`` (rad, m) with right perturbation ``T_true = T_hat Exp(xi)``,
point ``[x, y, z]`` (m), intrinsics ``[fx, fy, s, cx, cy]`` (px).  ``gtsam.Pose3`` never leaves
this module: everything in and out is numpy.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import gtsam
import gtsam_unstable
import numpy as np
from numpy.typing import NDArray

from ..errors import DegenerateMotionError, OptimizationError
from ..core import camera as camera_models
from ..core.projection import PINHOLE, CameraModel, board_jacobians, camera_points, jacobians, project

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: prior std-dev that holds a variable fixed (rad, m or px): 1e-8 m at 1 m and f = 2000 px
#: moves a pixel by 2e-5 px, far below any real noise, while keeping the system well-conditioned
FIXED_SIGMA = 1e-8

KEY_T = gtsam.symbol("T", 0)
KEY_P = gtsam.symbol("P", 0)
KEY_K = gtsam.symbol("K", 0)


def _key_x(i: int) -> int:
    return gtsam.symbol("x", i)


@dataclass(frozen=True, kw_only=True)
class Params:
    """Levenberg-Marquardt settings."""

    max_iterations: int = 300        # an estimated lens can take 100+ iterations on weak directions
    relative_error_tol: float = 1e-10
    absolute_error_tol: float = 1e-12


@dataclass(frozen=True, kw_only=True)
class Problem:
    """A calibration problem in numpy: what the graph is built from."""

    w_T_m: Array                      # (n, 4, 4) commanded moving-frame poses
    uv_px: Array                      # (n, 2) observations (all finite)
    pixel_sigma: float                # [px]
    cov_w_T_m: Array | None = None    # (n, 6, 6) tangent of w_T_m[i]; None = held fixed
    camera_prior: Array | None = None         # (camera_model.size,) known intrinsics [+ lens]
    #: their std-devs (None = held fixed; np.inf = no prior on that entry; 0 = held fixed)
    camera_prior_sigma: Array | None = None
    robust_k: float | None = None     # Cauchy loss of this width (in sigmas); None = least squares
    camera_model: CameraModel = PINHOLE


@dataclass(frozen=True, kw_only=True)
class Estimate:
    """Values of the unknowns."""

    m_T_c: Array                      # (4, 4)
    K: Array                          # (camera_model.size,) fx, fy, s, cx, cy [, lens coefficients]
    w_p: Array                        # (3,)
    w_T_m: Array | None = None        # (n, 4, 4) station poses (None = as commanded)


@dataclass(frozen=True, kw_only=True)
class Refinement:
    """The refined estimate, its covariance and how the optimiser got there."""

    estimate: Estimate
    covariance: Array                 # joint, in the model's layout: [hand-eye 6, camera, point 3]
    residuals_px: Array               # (n, 2) observed minus reprojected
    errors: tuple[float, ...]         # graph error at the start and after each iteration
    error: float                      # graph error at the estimate: half its whitened chi-square
    iterations: int
    converged: bool
    timings_s: dict[str, float] = field(default_factory=dict)   # "lm", "covariance" [s]


#: a prior std-dev that means "no prior" (px, or unitless for lens coefficients): its information
#: 1e-16 is nothing next to any observation's
NO_PRIOR_SIGMA = 1e8


def _cal3(graph_class: str, K: Array):  # noqa: ANN202
    if graph_class == "Cal3_S2":
        return gtsam.Cal3_S2(K)
    if graph_class == "Cal3DS2":
        return gtsam.Cal3DS2(*[float(v) for v in K])
    if graph_class == "Cal3Fisheye":
        return gtsam.Cal3Fisheye(*[float(v) for v in K])
    return np.asarray(K, dtype=np.float64)


def _fisheye_vector(c) -> Array:  # noqa: ANN001
    return np.array([c.fx(), c.fy(), c.skew(), c.px(), c.py(), c.k1(), c.k2(), c.k3(), c.k4()])


#: graph class -> (projection factor, prior factor, read a value back as the camera vector)
_CALIBRATIONS = {
    "Cal3_S2": (gtsam_unstable.ProjectionFactorPPPCCal3_S2, gtsam.PriorFactorCal3_S2,
                lambda v, k: v.atCal3_S2(k).vector()),
    "Cal3DS2": (gtsam_unstable.ProjectionFactorPPPCCal3DS2, gtsam.PriorFactorCal3DS2,
                lambda v, k: v.atCal3DS2(k).vector()),
    "Cal3Fisheye": (gtsam_unstable.ProjectionFactorPPPCCal3Fisheye, gtsam.PriorFactorCal3Fisheye,
                    lambda v, k: _fisheye_vector(v.atCal3Fisheye(k))),
    "custom": (None, gtsam.PriorFactorVector, lambda v, k: np.asarray(v.atVector(k), dtype=np.float64)),
}


def _pixel(X: Array, T: Array, C: Array, w_p: Array, model: CameraModel, jac: bool):  # noqa: ANN202
    """One pixel of the world point ``w_p`` through ``Camera(X * T)`` with camera vector ``C``, and
    (if ``jac``) its Jacobians by X, T (right perturbations, ``[rot; trans]``), ``w_p`` and C:
    :func:`projection.jacobians`, analytic, checked against finite differences."""
    uv_hat, _ = project(X[None], T, C, w_p, model)
    if not jac:
        return uv_hat[0], None
    J, B = jacobians(X[None], T, C, w_p, model)
    lay = model.layout
    cam = slice(lay.slice("intrinsics").start, lay.slice("point").start)
    return uv_hat[0], (B[0], J[0][:, lay.slice("hand_eye")], J[0][:, lay.slice("point")], J[0][:, cam])


def _custom_projection(uv: Array, noise, kx: int, model: CameraModel):  # noqa: ANN001, ANN202
    """``project(P in Camera(X * T)) - uv`` for any lens of ``camera.py`` (:func:`_pixel`)."""
    uv = np.asarray(uv, dtype=np.float64)

    def error(this, values, H):  # noqa: ANN001, ANN202
        P = np.asarray(values.atPoint3(KEY_P), dtype=np.float64)
        uv_hat, jac = _pixel(values.atPose3(kx).matrix(), values.atPose3(KEY_T).matrix(),
                             np.asarray(values.atVector(KEY_K), dtype=np.float64), P, model, H is not None)
        if H is not None:
            H[0], H[1], H[2], H[3] = jac
        return uv_hat - uv

    return gtsam.CustomFactor(noise, gtsam.KeyVector([kx, KEY_T, KEY_P, KEY_K]), error)


def cauchy_rows(e: Array, J: list[Array] | None, k: float | None) -> tuple[Array, list[Array] | None]:
    """Whitened residuals ``e (m, d)`` (one row per observation) under a Cauchy loss of width ``k``
    on each row's norm ``r``, as GTSAM's robust noise model (``mEstimator.Cauchy``) treats one factor
    per row: for the graph's error (``J`` None) rows ``e'_i = s(r_i) e_i`` with ``|e'_i|^2 / 2 =
    rho(r_i) = k^2 / 2 log(1 + r_i^2 / k^2)``; for its linearisation (``J[j] (m, d, p_j)`` the
    rows' Jacobians) the rows and Jacobians reweighted by ``sqrt(w(r_i)) = 1 / sqrt(1 + r_i^2 /
    k^2)`` (iteratively reweighted least squares).  ``k`` None: the rows as given (least squares)."""
    if k is None:
        return e, J
    u = np.sum(e**2, axis=1) / k**2
    if J is None:
        small = u < 1e-8
        s = np.where(small, 1.0 - u / 4.0, np.sqrt(np.log1p(u) / np.where(small, 1.0, u)))   # sqrt(2 rho) / r
        return s[:, None] * e, None
    sw = 1.0 / np.sqrt(1.0 + u)
    return sw[:, None] * e, [sw[:, None, None] * j for j in J]


#: captures of more stations than this, their poses held, are one factor (:func:`_point_batch`):
#: its numpy costs a few milliseconds per linearisation whatever the size, the C++ factors and the
#: pose variables they need about 0.3 ms per station (measured: at 20 stations through a lens the
#: C++ factors are 3x faster, at 100 even, at 1,000 the batch is 7-10x faster)
BATCH_STATIONS = 100


def _point_batch(problem: Problem):  # noqa: ANN202
    """Every station's projection in one factor where the station poses are held (no robot noise):
    ``project(P in Camera(w_T_m[i] * T)) - uv_i`` whitened by ``pixel_sigma`` (each station under
    the Cauchy loss where ``robust_k`` is given: :func:`cauchy_rows`), on the hand-eye, the point and
    the camera only; numpy's projection and analytic Jacobians (:func:`projection.jacobians`) for
    every camera model.  One factor instead of a pose variable per station: the elimination is
    that of three variables however many stations there are."""
    model = problem.camera_model
    w_T_m, uv, sigma, k = problem.w_T_m, problem.uv_px, float(problem.pixel_sigma), problem.robust_k
    read_K = _CALIBRATIONS[model.graph_class][2]
    lay = model.layout
    he, pt = lay.slice("hand_eye"), lay.slice("point")
    cam = slice(lay.slice("intrinsics").start, pt.start)

    def error(this, values, H):  # noqa: ANN001, ANN202
        T, K = values.atPose3(KEY_T).matrix(), read_K(values, KEY_K)
        P = np.asarray(values.atPoint3(KEY_P), dtype=np.float64)
        uv_hat, _ = project(w_T_m, T, K, P, model)
        e = (uv_hat - uv) / sigma
        if H is None:
            return cauchy_rows(e, None, k)[0].ravel()
        J, _ = jacobians(w_T_m, T, K, P, model)
        e, Js = cauchy_rows(e, [J[:, :, he] / sigma, J[:, :, pt] / sigma, J[:, :, cam] / sigma], k)
        H[0], H[1], H[2] = (j.reshape(-1, j.shape[2]) for j in Js)
        return e.ravel()

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2 * len(uv)), gtsam.KeyVector([KEY_T, KEY_P, KEY_K]),
                              error)


def _pixel_noise(sigma_px: float, robust_k: float | None):  # noqa: ANN202
    """Each pixel's noise model: isotropic ``sigma_px``, under a Cauchy loss of width ``robust_k``
    (whitened units) where given."""
    pix = gtsam.noiseModel.Isotropic.Sigma(2, sigma_px)
    if robust_k is not None:
        pix = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(robust_k), pix)
    return pix


def _build(problem: Problem, est: Estimate) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    n = len(problem.w_T_m)
    model = problem.camera_model
    factor, prior_factor, _ = _CALIBRATIONS[model.graph_class]
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    if problem.cov_w_T_m is None and n > BATCH_STATIONS:   # the poses held: one factor for every station
        graph.add(_point_batch(problem))
    else:
        pix = _pixel_noise(problem.pixel_sigma, problem.robust_k)
        fixed6 = gtsam.noiseModel.Isotropic.Sigma(6, FIXED_SIGMA)
        start_poses = est.w_T_m if est.w_T_m is not None else problem.w_T_m
        for i in range(n):
            kx = _key_x(i)
            if factor is None:
                graph.add(_custom_projection(problem.uv_px[i], pix, kx, model))
            else:
                graph.add(factor(problem.uv_px[i], pix, kx, KEY_T, KEY_P, KEY_K))
            noise = fixed6 if problem.cov_w_T_m is None else gtsam.noiseModel.Gaussian.Covariance(problem.cov_w_T_m[i])
            graph.add(gtsam.PriorFactorPose3(kx, gtsam.Pose3(problem.w_T_m[i]), noise))
            values.insert(kx, gtsam.Pose3(start_poses[i]))
    sig = camera_sigmas(problem)
    if sig is not None:
        prior = problem.camera_prior if problem.camera_prior is not None else np.zeros(model.size)
        graph.add(prior_factor(KEY_K, _cal3(model.graph_class, prior), gtsam.noiseModel.Diagonal.Sigmas(sig)))
    values.insert(KEY_T, gtsam.Pose3(est.m_T_c))
    values.insert(KEY_P, np.asarray(est.w_p, dtype=np.float64))
    values.insert(KEY_K, _cal3(model.graph_class, np.asarray(est.K, dtype=np.float64)))
    return graph, values


def camera_sigmas(problem: Problem) -> Array | None:
    """The std-devs of the camera's prior factor (None: no prior factor at all): a given prior's,
    :data:`FIXED_SIGMA` where held, :data:`NO_PRIOR_SIGMA` where an entry has no prior."""
    if problem.camera_prior is None and problem.camera_prior_sigma is None:
        return None
    size = problem.camera_model.size
    sig = problem.camera_prior_sigma
    if sig is None:
        return np.full(size, FIXED_SIGMA)
    sig = np.asarray(sig, dtype=np.float64)
    return np.where(np.isinf(sig), NO_PRIOR_SIGMA, np.maximum(sig, FIXED_SIGMA))


def _read(values: gtsam.Values, n: int, robot_free: bool, model: CameraModel) -> Estimate:
    poses = np.stack([values.atPose3(_key_x(i)).matrix() for i in range(n)]) if robot_free else None
    return Estimate(m_T_c=values.atPose3(KEY_T).matrix(), K=_CALIBRATIONS[model.graph_class][2](values, KEY_K),
                    w_p=np.asarray(values.atPoint3(KEY_P), dtype=np.float64), w_T_m=poses)


def reproject(w_T_m: Array, est: Estimate, model: CameraModel = PINHOLE) -> tuple[Array, Array]:
    """Pixels (n, 2) of the point at the estimate, and its depth (n,) in each camera [m]."""
    poses = est.w_T_m if est.w_T_m is not None else w_T_m
    return project(poses, est.m_T_c, est.K, est.w_p, model)


def covariance_at(problem: Problem, est: Estimate) -> Array:
    """Joint covariance (in the model's layout) of [hand-eye, camera, point] of ``problem`` linearised at
    ``est``; at the true values this is the Cramer-Rao bound of the capture (METHOD.md).

    Raises
    ------
    DegenerateMotionError
        The information matrix is singular (the capture does not determine every unknown).
    """
    graph, values = _build(problem, est)
    return _point_covariance(graph, values, problem.camera_model)


#: a joint covariance is not positive definite where its correlation matrix has an eigenvalue at
#: or below this (about 1000 x the rounding of an eigenvalue of 1)
CORRELATION_EIG_MIN = 1e-13


def _marginals(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, keys: list[int], dims: list[int],
               transform: Array | None = None) -> Array:
    """The joint marginal covariance of ``keys`` (of sizes ``dims``, stacked in that order),
    optionally mapped to other tangents (``M C M^T``), checked positive definite.

    Raises
    ------
    DegenerateMotionError
        The information matrix is singular, or the covariance not positive definite.
    """
    try:
        jm = gtsam.Marginals(graph, values).jointMarginalCovariance(gtsam.KeyVector(keys))
        size = int(sum(dims))
        out = np.zeros((size, size))
        off = np.cumsum([0] + list(dims))
        for a, ka in enumerate(keys):
            for b, kb in enumerate(keys):
                out[off[a]:off[a + 1], off[b]:off[b + 1]] = jm.at(ka, kb)
    except (RuntimeError, IndexError) as e:  # "Indeterminate linear system" on a singular graph
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise DegenerateMotionError(
            f"the capture does not determine every unknown (singular information matrix: {first})") from e
    if transform is not None:
        out = transform @ out @ transform.T
    out = 0.5 * (out + out.T)
    if not positive_definite(out):
        raise DegenerateMotionError("the capture does not determine every unknown "
                                    "(the covariance is not positive definite)")
    return out


def positive_definite(cov: Array) -> bool:
    """A symmetric covariance is positive definite, judged on its correlations: a joint covariance
    mixes variances from 1e-16 (skew held by a tight prior) to 10 px^2, and the rounding of its
    raw eigenvalues (1e-15 of the largest) made a positive one -3e-18 (at 2 BLAS threads, not
    at 1: a smooth robot error model dropped for it)."""
    d = np.sqrt(np.diag(cov)) if np.all(np.isfinite(cov)) else np.zeros(len(cov))
    return bool(np.all(d > 0) and np.linalg.eigvalsh(cov / np.outer(d, d))[0] > CORRELATION_EIG_MIN)


def _point_covariance(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, model: CameraModel) -> Array:
    """The joint covariance in the model's layout: hand-eye, camera (intrinsics + lens), point."""
    lay = model.layout
    return _marginals(graph, values, [KEY_T, KEY_K, KEY_P],
                      [lay.block("hand_eye").size, model.size, lay.block("point").size])


def _optimize(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
              params: Params) -> tuple[gtsam.Values, list[float], int, float]:
    """Levenberg-Marquardt: the result, the graph error at the start and after each iteration,
    the iterations and the final error.

    Raises
    ------
    OptimizationError
        LM ended with a larger error than it started with (or a non-finite one).
    """
    lm_params = gtsam.LevenbergMarquardtParams()
    lm_params.setMaxIterations(params.max_iterations)
    lm_params.setRelativeErrorTol(params.relative_error_tol)
    lm_params.setAbsoluteErrorTol(params.absolute_error_tol)
    errors: list[float] = [float(graph.error(values))]
    lm_params.iterationHook = lambda it, e_before, e_after: errors.append(float(e_after))
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, lm_params)
    result = optimizer.optimize()
    iterations = int(optimizer.iterations())
    final = float(graph.error(result))
    if not math.isfinite(final) or final > errors[0] * (1 + 1e-9) + 1e-12:
        raise OptimizationError(f"the refinement diverged: graph error {errors[0]:.6g} at the start, "
                                f"{final:.6g} at the end")
    return result, errors, iterations, final


def refine(problem: Problem, start: Estimate, params: Params = Params(), *,
           covariance: bool = True) -> Refinement:
    """Levenberg-Marquardt from ``start``, then (if ``covariance``) ``gtsam.Marginals`` at the
    optimum; without it ``Refinement.covariance`` is NaN.

    Raises
    ------
    DegenerateMotionError
        The start puts the point behind a camera (PPPC would silently return a constant error),
        or the information matrix is singular.
    OptimizationError
        LM ended with a larger error than it started with, or with a point behind a camera.
    """
    n = len(problem.w_T_m)
    _, z0 = reproject(problem.w_T_m, start, problem.camera_model)
    if np.any(z0 <= 0):
        raise DegenerateMotionError(f"the starting estimate puts the point behind the camera at "
                                    f"{int(np.sum(z0 <= 0))} station(s)")
    t0 = time.perf_counter()
    graph, values = _build(problem, start)
    result, errors, iterations, final = _optimize(graph, values, params)
    est = _read(result, n, problem.cov_w_T_m is not None, problem.camera_model)
    uv_hat, z = reproject(problem.w_T_m, est, problem.camera_model)
    if np.any(z <= 0):
        raise OptimizationError(f"the refinement moved the point behind the camera at "
                                f"{int(np.sum(z <= 0))} station(s)")
    t1 = time.perf_counter()
    size = problem.camera_model.layout.size
    cov = _point_covariance(graph, result, problem.camera_model) if covariance else np.full((size, size), np.nan)
    t2 = time.perf_counter()
    converged = iterations < params.max_iterations
    return Refinement(estimate=est, covariance=cov, residuals_px=problem.uv_px - uv_hat,
                      errors=tuple(errors), error=final, iterations=iterations, converged=converged,
                      timings_s={"lm": t1 - t0, "covariance": t2 - t1})


# --------------------------------------------------------------------------- boards

KEY_B = gtsam.symbol("B", 0)


@dataclass(frozen=True, kw_only=True)
class BoardProblem:
    """A board calibration in numpy: every corner a fixed point of known geometry."""

    w_T_m: Array                      # (n, 4, 4) commanded moving-frame poses
    corners_uv: tuple[Array, ...]     # per station (k_i, 2) observed corners [px]
    corners_target: tuple[Array, ...]  # per station (k_i, 3) the same corners in the target frame [m]
    pixel_sigma: float | Array        # [px]: one for every corner, or (n,) one per station
    #: (n, 6, 6) per station, or (6n, 6n) jointly (correlated errors); None = held fixed
    cov_w_T_m: Array | None = None
    camera_prior: Array | None = None
    camera_prior_sigma: Array | None = None
    camera_model: CameraModel = PINHOLE
    robust_k: float | None = None
    #: Cauchy loss of this width (in sigmas of the 6-D whitened residual) on each station's pose
    #: prior: a station whose commanded pose is grossly wrong then moves to its corners without
    #: pulling the others (the robust rounds of a board calibration); None = least squares
    robust_pose_k: float | None = None


@dataclass(frozen=True, kw_only=True)
class BoardEstimate:
    m_T_c: Array
    K: Array
    w_T_t: Array                      # (4, 4) the board's pose in the world frame
    w_T_m: Array | None = None


@dataclass(frozen=True, kw_only=True)
class BoardRefinement:
    estimate: BoardEstimate
    covariance: Array                 # joint: hand-eye 6, camera, target 6
    residuals_px: tuple[Array, ...]   # per station (k_i, 2) observed minus reprojected
    errors: tuple[float, ...]
    error: float
    iterations: int
    converged: bool
    timings_s: dict[str, float] = field(default_factory=dict)
    #: with ``poses=True``: the joint covariance of the unknowns (as ``covariance``) and the
    #: station poses' tangents (6 each, in station order)
    covariance_with_poses: Array | None = None


def _station_corners(uv: Array, p_t: Array, sigma: float, robust_k: float | None, kx: int,
                     model: CameraModel):  # noqa: ANN202
    """One station's corners in one factor: ``project(Camera(X * T), B * p_t) - uv`` whitened by
    ``sigma`` (each corner under the Cauchy loss where ``robust_k`` is given: :func:`cauchy_rows`),
    on the station's pose ``X``, the hand-eye ``T``, the board ``B = w_T_target`` (right
    perturbation) and the camera; numpy's projection and analytic Jacobians
    (:func:`projection.board_jacobians`) for every camera model.  The board is exactly rigid, and
    the elimination is that of the station poses and four shared variables."""
    uv = np.asarray(uv, dtype=np.float64)
    p_t = np.asarray(p_t, dtype=np.float64)
    read_K = _CALIBRATIONS[model.graph_class][2]
    n_he = model.layout.block("hand_eye").size
    n_cam = model.size

    def error(this, values, H):  # noqa: ANN001, ANN202
        X, T, B = values.atPose3(kx).matrix(), values.atPose3(KEY_T).matrix(), values.atPose3(KEY_B).matrix()
        K = read_K(values, KEY_K)
        w_p = p_t @ B[:3, :3].T + B[:3, 3]
        c_p = camera_points(np.broadcast_to(X, (len(p_t), 4, 4)), T, w_p)
        e = (camera_models.project(c_p, K[:5], model.lens(K)) - uv) / sigma
        if H is None:
            return cauchy_rows(e, None, robust_k)[0].ravel()
        Jb, Jx = board_jacobians(X, T, K, B, p_t, model)
        Jb = Jb / sigma
        e, Js = cauchy_rows(e, [Jx / sigma, Jb[:, :, :n_he], Jb[:, :, n_he + n_cam:], Jb[:, :, n_he:n_he + n_cam]],
                            robust_k)
        H[0], H[1], H[2], H[3] = (j.reshape(-1, j.shape[2]) for j in Js)
        return e.ravel()

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2 * len(uv)), gtsam.KeyVector([kx, KEY_T, KEY_B, KEY_K]),
                              error)


def _correlated_pose_prior(w_T_m: Array, cov: Array):  # noqa: ANN202
    """One prior on all station poses with a joint covariance ``cov (6n, 6n)`` (their errors
    correlated, ``robot_error.py``): the error ``[Logmap(w_T_m[i]^-1 X(i))]_i`` stacked."""
    n = len(w_T_m)
    inv = [gtsam.Pose3(np.asarray(T, dtype=np.float64)).inverse() for T in w_T_m]
    keys = [_key_x(i) for i in range(n)]

    def error(this, values, H):  # noqa: ANN001, ANN202
        out = np.zeros(6 * n)
        for i, k in enumerate(keys):
            Hi = np.zeros((6, 6), order="F")
            out[6 * i:6 * i + 6] = gtsam.Pose3.Logmap(inv[i].compose(values.atPose3(k)), Hi)
            if H is not None:
                Hk = np.zeros((6 * n, 6))
                Hk[6 * i:6 * i + 6] = Hi
                H[i] = Hk
        return out

    return gtsam.CustomFactor(gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, dtype=np.float64)),
                              gtsam.KeyVector(keys), error)


def _build_board(problem: BoardProblem, est: BoardEstimate) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The board graph: one factor per station for all its corners (:func:`_station_corners`), a
    pose variable per station (held by a prior of :data:`FIXED_SIGMA` where the robot's noise is
    not modelled, else its pose prior), the hand-eye, the board ``B = w_T_target`` and the camera."""
    model = problem.camera_model
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    n_st = len(problem.corners_uv)
    sig_st = np.broadcast_to(np.asarray(problem.pixel_sigma, dtype=np.float64), (n_st,))
    fixed6 = gtsam.noiseModel.Isotropic.Sigma(6, FIXED_SIGMA)
    # the start's station poses: a previous fit's (a warm start) where it has one per station, else
    # the commanded ones
    warm = est.w_T_m is not None and len(est.w_T_m) == len(problem.w_T_m)
    start_poses = est.w_T_m if warm else problem.w_T_m
    _, prior_factor, _ = _CALIBRATIONS[model.graph_class]
    for i, (uv, pt) in enumerate(zip(problem.corners_uv, problem.corners_target)):
        kx = _key_x(i)
        graph.add(_station_corners(uv, pt, float(sig_st[i]), problem.robust_k, kx, model))
        if problem.cov_w_T_m is None or problem.cov_w_T_m.ndim == 3:
            noise = fixed6 if problem.cov_w_T_m is None else gtsam.noiseModel.Gaussian.Covariance(problem.cov_w_T_m[i])
            if problem.cov_w_T_m is not None and problem.robust_pose_k is not None:
                noise = gtsam.noiseModel.Robust.Create(
                    gtsam.noiseModel.mEstimator.Cauchy.Create(problem.robust_pose_k), noise)
            graph.add(gtsam.PriorFactorPose3(kx, gtsam.Pose3(problem.w_T_m[i]), noise))
        values.insert(kx, gtsam.Pose3(start_poses[i]))
    if problem.cov_w_T_m is not None and problem.cov_w_T_m.ndim == 2:
        graph.add(_correlated_pose_prior(problem.w_T_m, problem.cov_w_T_m))
    sig = camera_sigmas(problem)  # type: ignore[arg-type]
    if sig is not None:
        prior = problem.camera_prior if problem.camera_prior is not None else np.zeros(model.size)
        graph.add(prior_factor(KEY_K, _cal3(model.graph_class, prior), gtsam.noiseModel.Diagonal.Sigmas(sig)))
    values.insert(KEY_T, gtsam.Pose3(est.m_T_c))
    values.insert(KEY_B, gtsam.Pose3(est.w_T_t))
    values.insert(KEY_K, _cal3(model.graph_class, np.asarray(est.K, dtype=np.float64)))
    return graph, values


def _board_covariance(graph, values, model: CameraModel, n_poses: int = 0) -> Array:  # noqa: ANN001
    """The joint covariance of hand-eye, camera and the board's ``w_T_target`` (then, with
    ``n_poses``, the station poses' tangents)."""
    dims = [6, model.size, 6] + [6] * n_poses
    return _marginals(graph, values, [KEY_T, KEY_K, KEY_B] + [_key_x(i) for i in range(n_poses)], dims)


def board_reproject(problem: BoardProblem, est: BoardEstimate) -> tuple[Array, ...]:
    """Per station (k_i, 2) the corners reprojected at the estimate."""
    model = problem.camera_model
    poses = est.w_T_m if est.w_T_m is not None else problem.w_T_m
    out = []
    for i, pt in enumerate(problem.corners_target):
        w_p = pt @ est.w_T_t[:3, :3].T + est.w_T_t[:3, 3]
        c_p = camera_points(np.repeat(poses[i][None], len(pt), axis=0), est.m_T_c, w_p)
        out.append(camera_models.project(c_p, est.K[:5], model.lens(est.K)))
    return tuple(out)


def refine_board(problem: BoardProblem, start: BoardEstimate, params: Params = Params(), *,
                 covariance: bool = True, with_poses: bool = False) -> BoardRefinement:
    """Levenberg-Marquardt on a board graph, then (if ``covariance``) the joint marginal (with
    ``with_poses``, also the one with the station poses: ``covariance_with_poses``)."""
    t0 = time.perf_counter()
    graph, values = _build_board(problem, start)
    result, errors, iterations, final = _optimize(graph, values, params)
    n = len(problem.w_T_m)
    poses = (np.stack([result.atPose3(_key_x(i)).matrix() for i in range(n)])
             if problem.cov_w_T_m is not None else None)
    est = BoardEstimate(m_T_c=result.atPose3(KEY_T).matrix(),
                        K=_CALIBRATIONS[problem.camera_model.graph_class][2](result, KEY_K),
                        w_T_t=result.atPose3(KEY_B).matrix(), w_T_m=poses)
    t1 = time.perf_counter()
    lay_size = problem.camera_model.layout.size + 3
    cov = (_board_covariance(graph, result, problem.camera_model) if covariance
           else np.full((lay_size, lay_size), np.nan))
    cov_poses = _board_covariance(graph, result, problem.camera_model, n) if with_poses else None
    t2 = time.perf_counter()
    uv_hat = board_reproject(problem, est)
    return BoardRefinement(estimate=est, covariance=cov,
                           residuals_px=tuple(uv - h for uv, h in zip(problem.corners_uv, uv_hat)),
                           errors=tuple(errors), error=final, iterations=iterations,
                           converged=iterations < params.max_iterations,
                           timings_s={"lm": t1 - t0, "covariance": t2 - t1}, covariance_with_poses=cov_poses)


def board_covariance_at(problem: BoardProblem, est: BoardEstimate) -> Array:
    """The board graph's joint covariance linearised at ``est`` (at the truth: the Cramer-Rao bound)."""
    graph, values = _build_board(problem, est)
    return _board_covariance(graph, values, problem.camera_model)
