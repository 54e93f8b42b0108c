"""The factor graph (GTSAM): the only module that imports gtsam.

Variables: the moving-frame pose of every station ``X(i) = w_T_m[i]`` (commanded poses: a
prior of the robot's repeatability where the dataset gives ``robot_sigma``, else held fixed by
a prior of :data:`FIXED_SIGMA`), the hand-eye pose ``T = m_T_c``, the point ``P = w_p`` and the
intrinsics ``K`` (a prior where the dataset gives ``camera`` with ``sigma``; held fixed the same
way where it gives ``camera`` without).  One ``ProjectionFactorPPPCCal3_S2`` per observation:
``PinholeCamera(X(i) * T, K).project(P) - uv_i``, isotropic noise ``pixel_sigma``.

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

from .errors import DegenerateMotionError, OptimizationError
from .geometry import project_point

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

    max_iterations: int = 100
    relative_error_tol: float = 1e-10
    absolute_error_tol: float = 1e-12


@dataclass(frozen=True, kw_only=True)
class Problem:
    """A calibration problem in numpy: what the graph is built from."""

    w_T_m: Array                      # (n, 4, 4) commanded moving-frame poses
    uv_px: Array                      # (n, 2) observations (all finite)
    pixel_sigma: float                # [px]
    cov_w_T_m: Array | None = None    # (n, 6, 6) tangent of w_T_m[i]; None = held fixed
    camera_prior: Array | None = None         # (5,) known intrinsics
    camera_prior_sigma: Array | None = None   # (5,) their std-devs; None = held fixed
    robust_k: float | None = None     # Cauchy loss of this width (in sigmas); None = least squares


@dataclass(frozen=True, kw_only=True)
class Estimate:
    """Values of the unknowns."""

    m_T_c: Array                      # (4, 4)
    K: Array                          # (5,) fx, fy, s, cx, cy
    w_p: Array                        # (3,)
    w_T_m: Array | None = None        # (n, 4, 4) station poses (None = as commanded)


@dataclass(frozen=True, kw_only=True)
class Refinement:
    """The refined estimate, its covariance and how the optimiser got there."""

    estimate: Estimate
    covariance: Array                 # (14, 14) joint: [hand-eye (6), intrinsics (5), point (3)]
    residuals_px: Array               # (n, 2) observed minus reprojected
    errors: tuple[float, ...]         # graph error at the start and after each iteration
    error: float                      # graph error at the estimate: half its whitened chi-square
    iterations: int
    converged: bool
    timings_s: dict[str, float] = field(default_factory=dict)   # "lm", "covariance" [s]


def _build(problem: Problem, est: Estimate) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    n = len(problem.w_T_m)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    pix = gtsam.noiseModel.Isotropic.Sigma(2, problem.pixel_sigma)
    if problem.robust_k is not None:
        pix = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(problem.robust_k), pix)
    fixed6 = gtsam.noiseModel.Isotropic.Sigma(6, FIXED_SIGMA)
    start_poses = est.w_T_m if est.w_T_m is not None else problem.w_T_m
    for i in range(n):
        kx = _key_x(i)
        graph.add(gtsam_unstable.ProjectionFactorPPPCCal3_S2(problem.uv_px[i], pix, kx, KEY_T, KEY_P, KEY_K))
        noise = fixed6 if problem.cov_w_T_m is None else gtsam.noiseModel.Gaussian.Covariance(problem.cov_w_T_m[i])
        graph.add(gtsam.PriorFactorPose3(kx, gtsam.Pose3(problem.w_T_m[i]), noise))
        values.insert(kx, gtsam.Pose3(start_poses[i]))
    if problem.camera_prior is not None:
        sig = problem.camera_prior_sigma
        sig = np.full(5, FIXED_SIGMA) if sig is None else np.maximum(sig, FIXED_SIGMA)
        graph.add(gtsam.PriorFactorCal3_S2(KEY_K, gtsam.Cal3_S2(problem.camera_prior),
                                           gtsam.noiseModel.Diagonal.Sigmas(sig)))
    values.insert(KEY_T, gtsam.Pose3(est.m_T_c))
    values.insert(KEY_P, np.asarray(est.w_p, dtype=np.float64))
    values.insert(KEY_K, gtsam.Cal3_S2(np.asarray(est.K, dtype=np.float64)))
    return graph, values


def _read(values: gtsam.Values, n: int, robot_free: bool) -> Estimate:
    poses = np.stack([values.atPose3(_key_x(i)).matrix() for i in range(n)]) if robot_free else None
    return Estimate(m_T_c=values.atPose3(KEY_T).matrix(), K=values.atCal3_S2(KEY_K).vector(),
                    w_p=np.asarray(values.atPoint3(KEY_P), dtype=np.float64), w_T_m=poses)


def reproject(w_T_m: Array, est: Estimate) -> tuple[Array, Array]:
    """Pixels (n, 2) of the point at the estimate, and its depth (n,) in each camera [m]."""
    poses = est.w_T_m if est.w_T_m is not None else w_T_m
    return project_point(poses, est.m_T_c, est.K, est.w_p)


def _joint_covariance(marginals: gtsam.Marginals) -> Array:
    keys = [KEY_T, KEY_K, KEY_P]
    dims = [6, 5, 3]
    kv = gtsam.KeyVector(keys)
    jm = marginals.jointMarginalCovariance(kv)
    out = np.zeros((14, 14))
    off = np.cumsum([0] + dims)
    for a, ka in enumerate(keys):
        for b, kb in enumerate(keys):
            out[off[a]:off[a + 1], off[b]:off[b + 1]] = jm.at(ka, kb)
    return 0.5 * (out + out.T)


def covariance_at(problem: Problem, est: Estimate) -> Array:
    """Joint covariance (14, 14) of [hand-eye, intrinsics, point] of ``problem`` linearised at
    ``est``; at the true values this is the Cramer-Rao bound of the capture (METHOD.md).

    Raises
    ------
    DegenerateMotionError
        The information matrix is singular (the capture does not determine every unknown).
    """
    graph, values = _build(problem, est)
    return _marginals(graph, values)


def _marginals(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> Array:
    try:
        marginals = gtsam.Marginals(graph, values)
        cov = _joint_covariance(marginals)
    except (RuntimeError, IndexError) as e:  # "Indeterminate linear system" on a singular graph
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise DegenerateMotionError(
            f"the capture does not determine every unknown (singular information matrix: {first})") from e
    if not np.all(np.isfinite(cov)) or np.any(np.linalg.eigvalsh(cov) <= 0):
        raise DegenerateMotionError("the capture does not determine every unknown "
                                    "(the covariance is not positive definite)")
    return cov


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
    _, z0 = reproject(problem.w_T_m, start)
    if np.any(z0 <= 0):
        raise DegenerateMotionError(f"the starting estimate puts the point behind the camera at "
                                    f"{int(np.sum(z0 <= 0))} station(s)")
    t0 = time.perf_counter()
    graph, values = _build(problem, start)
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
    est = _read(result, n, problem.cov_w_T_m is not None)
    uv_hat, z = reproject(problem.w_T_m, est)
    if np.any(z <= 0):
        raise OptimizationError(f"the refinement moved the point behind the camera at "
                                f"{int(np.sum(z <= 0))} station(s)")
    t1 = time.perf_counter()
    cov = _marginals(graph, result) if covariance else np.full((14, 14), np.nan)
    t2 = time.perf_counter()
    converged = iterations < params.max_iterations
    return Refinement(estimate=est, covariance=cov, residuals_px=problem.uv_px - uv_hat,
                      errors=tuple(errors), error=final, iterations=iterations, converged=converged,
                      timings_s={"lm": t1 - t0, "covariance": t2 - t1})
