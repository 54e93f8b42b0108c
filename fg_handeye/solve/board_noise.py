"""A board capture's noise: the pixel sigma and the robot's pose noise as variance components (white,
or smooth over poses: robot_error.py), the constant hand-eye under a smooth robot error with its
two-stage (sandwich) covariance, and each station's own pixel sigma.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from ..core import robot_error
from ..core.camera import project
from ..io.dataset import Setup
from ..core.geometry import adjoint, exp_se3, inv_T, log_se3
from .graph import BoardEstimate, BoardRefinement, Params, refine_board
from ..core.noise import bartlett, chi2_quantile
from ..core.projection import board_jacobians
from ..core.unknowns import joint_layout
from .board_capture import BoardCapture, ROBOT_FLOOR, flange_map, robot_covariance_white

Array = NDArray[np.float64]


#: the variance components stop when each changes by less than this (relative)
VCE_TOL = 1e-3
MAX_VCE_ROUNDS = 12
#: the robot's error is modelled as smooth over poses plus independent (``robot_error.py``) where
#: that explains the stations' pose errors better than independent noise alone at this level
#: (restricted likelihood ratio, 4 more hyperparameters, chi-square)
SMOOTH_TEST_ALPHA = 1e-3


def robot_cov_smooth(b: BoardCapture, model: robot_error.RobotErrorModel) -> Array:
    """(6n, 6n) joint covariance of the ``w_T_m[i]`` tangents under the smooth model."""
    S = model.covariance(b.ds.base_T_flange()[b.idx])
    Minv = np.linalg.inv(flange_map(b))
    return Minv @ S @ Minv.T


def pixel_poses(b: BoardCapture, est: BoardEstimate, sigma: float, iterations: int = 6
                ) -> tuple[Array, Array, Array]:
    """(n, 4, 4) each station's ``w_T_m`` as its corners alone give it (hand-eye, camera and board
    at ``est``): Gauss-Newton on the pose only, from the refined (or reported) pose; (n, 6, 6)
    its covariance from the corners' pixel noise ``sigma`` (tangent of ``w_T_m``); and (n, 6, p)
    how it moves with the free unknowns (hand-eye, camera, board): ``-(B^T B)^-1 B^T J``."""
    warm = est.w_T_m is not None and len(est.w_T_m) == len(b.idx)
    poses = np.array(est.w_T_m if warm else b.w_T_m, dtype=np.float64)
    cov = np.empty((len(poses), 6, 6))
    free = b.free()
    moves = np.empty((len(poses), 6, int(free.sum())))
    lens = b.model.lens(est.K)
    for i in range(len(poses)):
        for _ in range(iterations):
            Jb, Bp = board_jacobians(poses[i], est.m_T_c, est.K, est.w_T_t, b.pts[i], b.model)
            w_p = b.pts[i] @ est.w_T_t[:3, :3].T + est.w_T_t[:3, 3]
            c_T_w = inv_T(poses[i] @ est.m_T_c)
            uv = project(w_p @ c_T_w[:3, :3].T + c_T_w[:3, 3], est.K[:5], lens)
            step = np.linalg.lstsq(Bp.reshape(-1, 6), (b.uv[i] - uv).ravel(), rcond=None)[0]
            poses[i] = poses[i] @ exp_se3(step)
            if np.abs(step).max() < 1e-12:
                break
        Bf = Bp.reshape(-1, 6)
        info_inv = np.linalg.inv(Bf.T @ Bf)
        cov[i] = (sigma * (b.rel[i] if b.rel is not None else 1.0)) ** 2 * info_inv
        moves[i] = -info_inv @ Bf.T @ Jb[:, :, free].reshape(-1, int(free.sum()))
    return poses, cov, moves


def pose_errors(b: BoardCapture, est: BoardEstimate, sigma: float) -> tuple[Array, Array, Array]:
    """The stations' pose errors as their corners give them, ``d (n, 6)`` (flange tangent:
    reached = reported ``Exp(d)``), their design ``A (6n, p)`` by the free unknowns (hand-eye,
    camera, board: how each station's pose from its corners moves with them), and the covariance
    (n, 6, 6) with which the corners measure each ``d_i``.  (For the hand-eye and board alone the
    design is ``-Ad(X)`` and ``Ad(w_T_m^-1 B)``: ``w_T_m = w_T_target target_T_camera camera_T_m``;
    the camera's columns matter where it is far from the board: a focal length moves every
    station's pose alike, which would otherwise pass for smooth robot error.)"""
    G, P, moves = pixel_poses(b, est, sigma)
    n = len(G)
    d = np.stack([log_se3(inv_T(b.w_T_m[i]) @ G[i]) for i in range(n)]).ravel()
    A = moves.reshape(6 * n, -1)
    M = flange_map(b)
    Pf = np.stack([M[6 * i:6 * i + 6, 6 * i:6 * i + 6] @ P[i] @ M[6 * i:6 * i + 6, 6 * i:6 * i + 6].T
                   for i in range(n)])
    return (M @ d).reshape(n, 6), M @ A, Pf


def smooth_robot(b: BoardCapture, est: BoardEstimate, sigma: float, estimate_sigma: bool, params: Params,
                 timings: dict[str, float]) -> tuple[robot_error.RobotErrorModel, float, float, float, BoardEstimate] | None:
    """Where the stations' pose errors are better explained as smooth over poses plus independent
    (restricted likelihood ratio at :data:`SMOOTH_TEST_ALPHA`): that model's hyperparameters and
    the pixel sigma, iterated with the graph; else None.  Returns (model, sigma, the likelihood
    ratio, the pixel redundancy, the estimate)."""
    bTf = b.ds.base_T_flange()[b.idx]
    d, A, P = pose_errors(b, est, sigma)
    _, nll_w = robot_error.fit(bTf, d, A, smooth=False, noise=P)
    model, nll_s = robot_error.fit(bTf, d, A, smooth=True, noise=P)
    lr = 2.0 * (nll_w - nll_s)
    if not model.smooth or lr <= chi2_quantile(SMOOTH_TEST_ALPHA, 4):
        return None
    r_pix = float(b.n_obs)
    # the joint prior's first fit from the reported poses (LM took 12 iterations from the
    # independent fit's poses, 4 from these), its later rounds from the previous round's
    est = replace(est, w_T_m=None)
    for _ in range(MAX_VCE_ROUNDS):
        S = robot_cov_smooth(b, model)
        ref = refine_board(b.problem(sigma, S), est, params, covariance=False)
        for k, v in ref.timings_s.items():
            timings[k] = timings.get(k, 0.0) + v
        est = ref.estimate
        s_new, _, _, r_pix = _components(b, ref, sigma, 0.0, 0.0, S)
        s_new = s_new if estimate_sigma else sigma
        d, A, P = pose_errors(b, ref.estimate, s_new)
        new, _ = robot_error.fit(bTf, d, A, smooth=True, start=model, noise=P)
        old_h = np.log([model.white_rot, model.white_tra, model.smooth_rot, model.smooth_tra, model.length_m,
                        model.length_rad])
        new_h = np.log([new.white_rot, new.white_tra, new.smooth_rot, new.smooth_tra, new.length_m, new.length_rad])
        done = abs(s_new - sigma) < VCE_TOL * sigma and np.abs(new_h - old_h).max() < 1e-2
        sigma, model = s_new, new
        if done:
            break
    return model, sigma, lr, r_pix, est


#: the metric of the best constant transform (:func:`constant_transform`): "pixels" (the poses
#: held as reported, every corner at its pixel sigma: the transform that reprojects best at the
#: reported poses) or "robot" (each station's pose a variable under the model's per-station
#: covariance, its correlation dropped: the pose errors in the robot error's metric)
CONSTANT_METRIC = "pixels"
#: its camera: "gls" (held at the generalised least squares' value) or "free" (fitted with it:
#: a diagnostic; the error model's predictions pair with the first)
CONSTANT_CAMERA = "gls"
#: in the pixels' metric, every corner alike (the held-out RMS's own weights) rather than each
#: station's pixel sigma (``b.rel``): at the reported poses the robot's error, not the pixel
#: noise, makes the residuals, so a station's pixel sigma says nothing about its weight there
CONSTANT_EQUAL_WEIGHTS = True


def constant_transform(b: BoardCapture, ref_gls: BoardRefinement, sigma: float, model: robot_error.RobotErrorModel,
                       params: Params) -> tuple[BoardRefinement, Array]:
    """The hand-eye, board and camera as the best constant transform at the reported poses, and
    their joint covariance under the smooth robot error (tangents of the board layout, zero where
    an entry is held).

    The generalised least squares under the smooth model (``ref_gls``) is the efficient estimate
    of the true hand-eye, but used at the robot's bare reported poses, without the error model,
    it is off by the capture's mean pose error (the smooth error's near-constant component where
    the correlation length exceeds the workspace), which belongs to the static transform a user
    applies there.  Here the graph is fitted again with the poses held as reported and every
    corner alike (:data:`CONSTANT_METRIC` "pixels", :data:`CONSTANT_EQUAL_WEIGHTS`), the camera
    held at the generalised least squares' (:data:`CONSTANT_CAMERA`: the error model's
    predictions, ``reached_pose``, pair with it; fitted at the reported poses instead, the camera
    absorbs the capture's mean pose error, its principal point correlated 0.95-0.99 with the
    hand-eye's rotation, 2.9 deg RMS from the truth in simulation against the joint estimate's
    0.36): the least squares of the very figure a user judges a static transform by, the corners'
    pixel error at the reported poses.  There the residuals are the robot's error seen through
    each station's corners, not pixel noise, so neither the robot error's metric (each pose a
    variable under the model's per-station covariance: the estimate before issue 19, 1.3-1.5x the
    plain joint fit's held-out error on the real captures) nor each station's pixel sigma (1.09x
    on one KUKA fold, the camera free) weighs them as the held-out error does (benchmarks/RESULTS.md, issue 19,
    helper real19).  Its covariance is that two-stage estimator's sandwich under the full error
    covariance (:func:`two_stage_covariance`):
    it counts the smooth error's mean over the capture as error against the true hand-eye."""
    W = robot_covariance_white(b, *model.total) if CONSTANT_METRIC == "robot" else None
    K = np.asarray(ref_gls.estimate.K, float)
    hold = CONSTANT_CAMERA == "gls"
    b2 = replace(b, rel=None) if W is None and CONSTANT_EQUAL_WEIGHTS else b
    prob = replace(b2.problem(sigma, W), camera_prior=K, camera_prior_sigma=np.zeros(len(K))) if hold else \
        b2.problem(sigma, W)
    ref = refine_board(prob, replace(ref_gls.estimate, w_T_m=None), params, covariance=False)   # 3 iterations, 9 warm
    return ref, two_stage_covariance(b, ref_gls.estimate, ref.estimate, sigma, robot_cov_smooth(b, model), W,
                                     camera_held=hold)


def _station_jacobians(b: BoardCapture, est: BoardEstimate) -> tuple[list[Array], list[Array]]:
    """Per station, its corners' Jacobian at ``est`` (its station poses, or the reported ones) by
    its own pose's tangent ``(2 k_i, 6)`` and by the free unknowns of the board layout
    ``(2 k_i, q)``, rows in units of the capture's pixel sigma (``b.rel``): the blocks of
    the corners' sparse Jacobian."""
    free = b.free()
    poses = est.w_T_m if est.w_T_m is not None else b.w_T_m
    B_st, X_st = [], []
    for i in range(len(b.idx)):
        Jb, Bp = board_jacobians(poses[i], est.m_T_c, est.K, est.w_T_t, b.pts[i], b.model)
        w = 1.0 / b.rel[i] if b.rel is not None else 1.0     # per-station sigma: rows in units of the capture's
        X_st.append(w * Jb[:, :, free].reshape(-1, int(free.sum())))
        B_st.append(w * Bp.reshape(-1, 6))
    return B_st, X_st


def block_normal(blocks: list[Array]) -> Array:
    """``sum_i c_i^T c_i`` over [the n station poses' tangents, the free unknowns], where station
    i's rows ``c_i`` (k_i, 6 + r) touch its own pose (their first 6 columns) and the free unknowns
    only: the normal matrix of the corners' sparse Jacobian, built by blocks."""
    n, r = len(blocks), blocks[0].shape[1] - 6
    N = np.zeros((6 * n + r, 6 * n + r))
    for i, c in enumerate(blocks):
        cols = np.r_[6 * i:6 * i + 6, 6 * n:6 * n + r]
        N[np.ix_(cols, cols)] += c.T @ c
    return N


def two_stage_covariance(b: BoardCapture, est_gls: BoardEstimate, est_c: BoardEstimate, sigma: float, S: Array,
                          W: Array | None, camera_held: bool = True) -> Array:
    """The covariance of the reported unknowns when the camera comes from the generalised least
    squares (pose priors ``S (6n, 6n)``, the true covariance of the pose errors) and the hand-eye
    and board from a second fit with that camera held and independent pose priors ``W (n, 6, 6)``
    (None: the poses held as reported).

    Each estimate is linear in the noise (pixels ``e ~ sigma^2 I``, the robot's pose errors
    ``r ~ S``, the camera prior's ``z ~ Pi`` in information units): the first is
    ``N_g^-1 (J^T e / sigma^2 + [S^-1 r; z])``, the second ``N_w^-1 (H^T (e - J_c e_c) / sigma^2 +
    [W^-1 r; 0])`` with ``e_c`` the first's camera error; the covariance is the sum of each
    source's gain times its covariance times the gain transposed (the sandwich).  With ``S = W``
    and the camera free it is the graph's own ``N^-1``."""
    n = len(b.idx)
    lay = joint_layout(b.model.lens_names, board=True)
    free = b.free()
    q = int(free.sum())
    cam_full = np.zeros(lay.size, dtype=bool)
    cam_full[np.r_[lay.indices("intrinsics"), lay.indices("lens")]] = True
    cam = cam_full[free]                                       # over the free unknowns
    if not camera_held:      # the second fit estimates the camera too: the first one's plays no part
        cam = np.zeros_like(cam)
    pi = b.prior_info()
    pi = np.zeros((q, q)) if pi is None else pi
    S_inv = np.linalg.inv(S)

    def normal(Bs: list[Array], Xs: list[Array]) -> Array:
        """``J^T J / sigma^2`` over [the poses, the columns of ``Xs``], by blocks."""
        return block_normal([np.hstack([Bs[i], Xs[i]]) / sigma for i in range(n)])

    def times_rows(G: Array, Bs: list[Array], Xs: list[Array]) -> Array:
        """``G J^T`` (G's columns over [the poses, the columns of ``Xs``]), by blocks."""
        r = Xs[0].shape[1]
        return np.hstack([G[:, np.r_[6 * i:6 * i + 6, 6 * n:6 * n + r]] @ np.hstack([Bs[i], Xs[i]]).T
                          for i in range(n)])

    # stage 1: everything free, the smooth pose priors
    B1, X1 = _station_jacobians(b, est_gls)
    N_g = normal(B1, X1)
    N_g[:6 * n, :6 * n] += S_inv
    N_g[6 * n:, 6 * n:] += pi
    G = np.linalg.inv(N_g)
    c_rows = 6 * n + np.flatnonzero(cam)
    g_pix = times_rows(G[c_rows], B1, X1) / sigma ** 2       # camera error by source
    g_pose = G[c_rows, :6 * n] @ S_inv
    g_pr = G[c_rows, 6 * n:]
    # stage 2: the camera held, independent pose priors
    equal = W is None and CONSTANT_EQUAL_WEIGHTS and b.rel is not None
    B2, X2 = _station_jacobians(replace(b, rel=None) if equal else b, est_c)
    H2 = [x[:, ~cam] for x in X2]
    pi2 = pi[np.ix_(~cam, ~cam)]       # the camera prior, where the second fit estimates the camera
    if W is None:      # the poses held as reported: a pose error moves the corners by B_i r_i
        Hs = np.vstack(H2)
        Gw = np.linalg.inv(Hs.T @ Hs / sigma ** 2 + pi2)
        GwHt = Gw @ Hs.T / sigma ** 2
        pose_gain = -np.hstack([GwHt[:, s:s + len(B2[i])] @ B2[i]
                                for i, s in enumerate(np.r_[0, np.cumsum([len(x) for x in B2])[:-1]])])
        if equal:      # rows unweighted: a corner of station i has the pixel noise sigma rel_i
            GwHt = GwHt * np.repeat(b.rel, [len(x) for x in B2])[None]
    else:
        W_inv = np.zeros((6 * n, 6 * n))
        for i in range(n):
            W_inv[6 * i:6 * i + 6, 6 * i:6 * i + 6] = np.linalg.inv(W[i])
        N_w = normal(B2, H2)
        N_w[:6 * n, :6 * n] += W_inv
        N_w[6 * n:, 6 * n:] += pi2
        Gw = np.linalg.inv(N_w)[6 * n:]                            # the hand-eye and board rows
        GwHt = times_rows(Gw, B2, H2) / sigma ** 2
        pose_gain = Gw[:, :6 * n] @ W_inv
        Gw = Gw[:, 6 * n:]
    D = GwHt @ np.vstack([x[:, cam] for x in X2])              # how the held camera's error moves them
    t_pix = np.zeros((q, g_pix.shape[1]))
    t_pose = np.zeros((q, 6 * n))
    t_pr = np.zeros((q, q))
    t_pix[cam], t_pose[cam], t_pr[cam] = g_pix, g_pose, g_pr
    t_pix[~cam] = GwHt - D @ g_pix
    t_pose[~cam] = pose_gain - D @ g_pose
    t_pr[~cam] = -D @ g_pr
    t_pr[np.ix_(~cam, ~cam)] += Gw       # the prior's own information units, where the second fit has it
    cov_free = sigma ** 2 * t_pix @ t_pix.T + t_pose @ S @ t_pose.T + t_pr @ pi @ t_pr.T
    cov = np.zeros((lay.size, lay.size))
    cov[np.ix_(free, free)] = 0.5 * (cov_free + cov_free.T)
    return cov


def _components(b: BoardCapture, ref: BoardRefinement, sigma: float, rot: float, tra: float,
                S_joint: Array | None = None, stations: list[tuple[float, float]] | None = None
                ) -> tuple[float, ...]:
    """Foerstner's variance components (pixel, robot rotation, robot translation) at a fit: each
    residual sum of squares over its redundancy, from the dense linearised system (poses, hand-eye,
    camera, board).  ``S_joint`` (6n, 6n): the poses' joint covariance (smooth robot error) instead
    of ``rot``, ``tra`` (then only the pixel component and its redundancy mean anything).  With
    per-station sigmas (``b.rel``) the pixel component is the capture's ``sigma`` they scale.
    ``stations``, where given, gets each station's pixel residual sum of squares [px^2] and its
    redundancy."""
    est = ref.estimate
    n = len(b.idx)
    poses = est.w_T_m if est.w_T_m is not None else b.w_T_m
    # the system is sparse: station i's corner rows touch its own pose's 6 columns and the p free
    # unknowns only, the pose rows the poses only; N and each row's leverage are built by blocks
    B_st, X_st = _station_jacobians(b, est)
    p = X_st[0].shape[1]
    N_obs = sum(len(x) for x in X_st)
    q = 6 * n + p
    if S_joint is not None:
        W = np.linalg.solve(np.linalg.cholesky(S_joint), np.eye(6 * n))     # pose rows whitened: L^-1
    else:
        S = robot_covariance_white(b, rot, tra)
        W = np.zeros((6 * n, 6 * n))
        for i in range(n):
            W[6 * i:6 * i + 6, 6 * i:6 * i + 6] = np.linalg.inv(np.linalg.cholesky(S[i]))
    N = np.zeros((q, q))
    N[:6 * n, :6 * n] = W.T @ W
    for i in range(n):
        Bw, Xw = B_st[i] / sigma, X_st[i] / sigma
        N[6 * i:6 * i + 6, 6 * i:6 * i + 6] += Bw.T @ Bw
        N[6 * i:6 * i + 6, 6 * n:] += Bw.T @ Xw
        N[6 * n:, 6 * n:] += Xw.T @ Xw
    N[6 * n:, :6 * n] = N[:6 * n, 6 * n:].T
    pi = b.prior_info()
    if pi is not None:
        N[6 * n:, 6 * n:] += pi
    Ninv = np.linalg.inv(N)
    # diag(Aw Ninv Aw^T): a corner row [B_i | X_i] / sigma against Ninv's (pose i, free) sub-block
    h_pix = []
    for i in range(n):
        cols = np.r_[6 * i:6 * i + 6, 6 * n:q]
        c = np.hstack([B_st[i], X_st[i]]) / sigma
        h_pix.append(np.sum((c @ Ninv[np.ix_(cols, cols)]) * c, axis=1))
    h = np.concatenate(h_pix + [np.sum((W @ Ninv[:6 * n, :6 * n]) * W, axis=1)])
    r_pix = N_obs - h[:N_obs].sum()
    rel = b.rel if b.rel is not None else np.ones(n)
    v_pix = np.concatenate([r.ravel() / rel[i] for i, r in enumerate(ref.residuals_px)])
    if stations is not None:
        ends = np.cumsum([2 * len(u) for u in b.uv])
        for i, r in enumerate(ref.residuals_px):
            stations.append((float(np.sum(np.square(r))), float(ends[i] - (ends[i - 1] if i else 0)
                                                                  - h[(ends[i - 1] if i else 0):ends[i]].sum())))
    # pose residuals: the refined pose off the commanded one, in its tangent
    d = np.stack([log_se3(inv_T(b.w_T_m[i]) @ poses[i]) for i in range(n)])
    # for eye-to-hand the covariance is Ad S Ad^T: measure the residual in the flange tangent
    if b.ds.setup is Setup.EYE_TO_HAND:
        bTf = b.ds.base_T_flange()[b.idx]
        d = np.stack([-np.linalg.solve(adjoint(bTf[i]), d[i]) for i in range(n)])
    hp = h[N_obs:].reshape(n, 6)
    r_rot, r_tra = 3 * n - hp[:, :3].sum(), 3 * n - hp[:, 3:].sum()
    sigma2 = float(v_pix @ v_pix / max(r_pix, 1e-9))
    rot2 = float(np.sum(d[:, :3] ** 2) / max(r_rot, 1e-9))
    tra2 = float(np.sum(d[:, 3:] ** 2) / max(r_tra, 1e-9))
    return math.sqrt(sigma2), math.sqrt(max(rot2, ROBOT_FLOOR[0] ** 2)), math.sqrt(max(tra2, ROBOT_FLOOR[1] ** 2)), r_pix


def vce_fit(b: BoardCapture, est: BoardEstimate, sigma: float, rot: float, tra: float, estimate_sigma: bool,
            estimate_robot: bool, params: Params, timings: dict[str, float], tol: float = VCE_TOL,
            stations: list[tuple[float, float]] | None = None
            ) -> tuple[BoardRefinement, float, float, float, float]:
    """Least squares with the noise levels as variance components (:func:`_components`), iterated
    to ``tol`` (relative); returns the last fit (no covariance), the levels and the pixel redundancy.
    ``stations``, where given, gets the last fit's per-station pixel sums of squares and
    redundancies (as :func:`_components` gives them)."""
    ref, r_pix = None, float(b.n_obs)
    for _ in range(MAX_VCE_ROUNDS):
        ref = refine_board(b.problem(sigma, robot_covariance_white(b, rot, tra)), est, params, covariance=False)
        for k, v in ref.timings_s.items():
            timings[k] = timings.get(k, 0.0) + v
        est = ref.estimate
        if stations is not None:
            stations.clear()
        s_new, rot_new, tra_new, r_pix = _components(b, ref, sigma, rot, tra, stations=stations)
        if not estimate_sigma:
            s_new = sigma
        if not estimate_robot:
            rot_new, tra_new = rot, tra
        done = (abs(s_new - sigma) < tol * sigma and abs(rot_new - rot) < tol * rot
                and abs(tra_new - tra) < tol * tra)
        sigma, rot, tra = s_new, rot_new, tra_new
        if done or not (estimate_sigma or estimate_robot):
            break
    return ref, sigma, rot, tra, r_pix


#: Bartlett's test of one pixel sigma for every image, false-alarm probability
STATION_SIGMA_ALPHA = 1e-3
#: a station's own pixel sigma is shrunk toward the capture's as if that were this many more
#: degrees of freedom of its own (a partial ChArUco view of a few corners keeps near the capture's)
STATION_SIGMA_PRIOR_DOF = 10.0
MAX_STATION_SIGMA_ROUNDS = 4


def shrunk_rel(var: Array, dof: Array, pooled: float) -> Array:
    """Each station's pixel sigma relative to the capture's: its variance estimate ``var`` (with
    ``dof``) shrunk toward ``pooled`` as if that were :data:`STATION_SIGMA_PRIOR_DOF` more."""
    return np.sqrt((dof * var + STATION_SIGMA_PRIOR_DOF * pooled) / (dof + STATION_SIGMA_PRIOR_DOF) / pooled)


def station_sigmas(b: BoardCapture, ref: BoardRefinement, fit_stations: list[tuple[float, float]], sigma: float,
                   rot: float, tra: float, estimate_robot: bool, params: Params, timings: dict[str, float]
                   ) -> tuple[BoardCapture, tuple[BoardRefinement, float, float, float, float], str] | None:
    """Where the pixel sigma is estimated and the images' noise differs (blur, focus, distance):
    one pixel sigma per station.  Bartlett's test (each station's residual sum of squares over its
    redundancy, against one pooled sigma; chi-square with n - 1 dof at
    :data:`STATION_SIGMA_ALPHA`) decides; then each station's sigma (shrunk toward the pooled one
    by :data:`STATION_SIGMA_PRIOR_DOF`) and the capture's and the robot's levels are iterated with
    the fit.  ``fit_stations``: ``ref``'s per-station figures (:func:`vce_fit`'s ``stations``).
    One sigma for every image where they agree: None.  Else the board with its per-station
    ``rel``, the last fit as :func:`vce_fit` gives it, and the note."""
    def per_station(st: list[tuple[float, float]]) -> tuple[Array, Array]:
        return np.array([x[0] for x in st]), np.array([max(x[1], 1e-9) for x in st])

    ss, r = per_station(fit_stations)
    ok = r > 1.0
    k = int(ok.sum())
    if k < 3:
        return None
    stat, p = bartlett(ss[ok] / r[ok], r[ok])
    if p > STATION_SIGMA_ALPHA:
        if b.rel is None:
            return None
        bb = replace(b, rel=None)      # the robust rounds' scales differed; the fit's do not
        return bb, vce_fit(bb, ref.estimate, sigma, rot, tra, True, estimate_robot, params,
                            timings), ""
    bb, fit = b, (ref, sigma, rot, tra, 0.0)
    est = ref.estimate
    st: list[tuple[float, float]] = []
    for _ in range(MAX_STATION_SIGMA_ROUNDS):
        rel = shrunk_rel(ss / r, r, float(ss.sum() / r.sum()))
        done = bb.rel is not None and np.max(np.abs(rel / bb.rel - 1.0)) < 1e-2
        bb = replace(b, rel=rel)
        fit = vce_fit(bb, est, fit[1], fit[2], fit[3], True, estimate_robot, params, timings, stations=st)
        est = fit[0].estimate
        if done:
            break
        ss, r = per_station(st)
    lo, hi = bb.station_sigma(fit[1]).min(), bb.station_sigma(fit[1]).max()
    note = (f"the pixel noise differs between the images (Bartlett's test {stat:.1f} on {k - 1} degrees of "
            f"freedom, p = {p:.2g}): one pixel sigma per station, {lo:.3g} to {hi:.3g} px "
            f"(the capture's {fit[1]:.3g} px)")
    return bb, fit, note
