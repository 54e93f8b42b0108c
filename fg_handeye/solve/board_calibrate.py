"""Calibration from a board: every corner a fixed point of known geometry, free motions.

The start needs no pure translations: the camera and lens from ``cv2.calibrateCamera`` on the
corners (unless the dataset gives them), per-station PnP and OpenCV's Park AX = XB
(``vision/opencv_handeye.py``); then the factor graph (``graph.refine_board``): one factor per
corner, the station poses, the hand-eye, the camera (intrinsics and lens, the lens estimated by
default: k1 k2 p1 p2) and the board's pose ``w_T_target`` as unknowns.

The noise: the pixel sigma as in the fixed-point pipeline (given and tested, or estimated); the
robot's pose error, where the dataset gives no ``robot_sigma``, estimated from the data with the
poses as variables: the corners of one image share their station's pose error, pixel noise does
not, so the two are separable (variance components, Foerstner: each component's residual sum of
squares over its redundancy, iterated).  Both noise levels are reported.  Where the stations'
pose errors are smooth over poses (a real arm's kinematic errors: nearby stations err alike;
a restricted likelihood ratio against independent noise, :data:`SMOOTH_TEST_ALPHA`), the robot's
error is a Gaussian process over flange poses plus an independent part (``robot_error.py``): one
joint prior on all poses in the graph, and predictions at other poses (``Calibration.reached_pose``,
``validate``) follow the stations' errors.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from ..core import robot_error
from ..core.camera import Intrinsics, make_lens, project
from ..io.dataset import Dataset, Setup, moving_frame
from ..errors import DegenerateMotionError
from ..core.geometry import adjoint, exp_se3, inv_T, log_se3
from .graph import BoardEstimate, BoardProblem, BoardRefinement, Params, board_reproject, refine_board
from ..core.noise import FIT_TEST_ALPHA, bartlett, chi2_quantile, chi2_sf, f_quantile, fit_test, pose_covariance, prior_information, rejection_sigma
from ..core.projection import CameraModel, board_jacobians, camera_model
from ..io.result import Calibration, InitialEstimate, StationResult
from .robust import CAUCHY_K
from ..core.target import board_stations
from ..core.unknowns import joint_layout

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: the variance components stop when each changes by less than this (relative)
VCE_TOL = 1e-3
MAX_VCE_ROUNDS = 12
#: the smallest robot noise the estimate reports (below it: none seen) [rad, m]
ROBOT_FLOOR = (math.radians(1e-4), 1e-7)
#: the robot's error is modelled as smooth over poses plus independent (``robot_error.py``) where
#: that explains the stations' pose errors better than independent noise alone at this level
#: (restricted likelihood ratio, 4 more hyperparameters, chi-square)
SMOOTH_TEST_ALPHA = 1e-3
#: fewer stations than this: the independent noise only (six hyperparameters need the data)
MIN_SMOOTH_STATIONS = 8


@dataclass(frozen=True)
class BoardCapture:
    ds: Dataset
    idx: list[int]
    reasons: dict[str, str]
    w_T_m: Array
    uv: tuple[Array, ...]
    pts: tuple[Array, ...]
    ids: tuple[NDArray[np.intp], ...]
    model: CameraModel
    prior_mean: Array | None
    prior_sigma: Array | None
    #: per station, its pixel sigma relative to the capture's (``sigma * rel[i]``): the images'
    #: noise differs (blur, focus, distance; :func:`_station_sigmas`); None = one sigma for all
    rel: Array | None = None

    @property
    def n_obs(self) -> int:
        return 2 * sum(len(u) for u in self.uv)

    def free(self) -> NDArray[np.bool_]:
        """Over the board layout: which parameters are estimated."""
        return prior_information(joint_layout(self.model.lens_names, board=True), self.prior_sigma)[0]

    def prior_info(self) -> Array | None:
        """Information of the camera's prior on the :meth:`free` parameters, or None."""
        return prior_information(joint_layout(self.model.lens_names, board=True), self.prior_sigma)[1]

    def station_sigma(self, sigma: float) -> Array:
        """(n,) each station's pixel sigma [px] at the capture's ``sigma``."""
        return sigma * (self.rel if self.rel is not None else np.ones(len(self.idx)))

    def problem(self, sigma: float, cov_w_T_m: Array | None) -> BoardProblem:
        return BoardProblem(w_T_m=self.w_T_m, corners_uv=self.uv, corners_target=self.pts, corner_ids=self.ids,
                            pixel_sigma=sigma if self.rel is None else self.station_sigma(sigma),
                            cov_w_T_m=cov_w_T_m, camera_prior=self.prior_mean, camera_prior_sigma=self.prior_sigma,
                            camera_model=self.model)


def board_capture(ds: Dataset) -> BoardCapture:
    target = ds.target
    idx, reasons = board_stations(ds.stations, target)
    for sid, why in reasons.items():
        log.warning("skipped station %s: %s", sid, why)
    cam = ds.camera
    lens = cam.lens if cam is not None else None
    if lens is None:
        model = camera_model("plumb_bob")                  # Cal3DS2: k1 k2 p1 p2, C++ factors
    else:
        k3 = lens.name == "plumb_bob" and (lens.coefficients[4] != 0 or lens.estimated[4])
        model = camera_model(lens.model, k3=k3)
    mean = np.zeros(model.size)
    sig = np.zeros(model.size)
    if cam is None:
        sig[:5] = np.inf
        sig[2] = 0.0                      # no skew on a board calibration: OpenCV's model
    else:
        mean[:5] = cam.intrinsics.vector()
        sig[:5] = 0.0 if cam.sigma is None else cam.sigma
    if lens is None:
        sig[5:] = np.inf
    else:
        for k, name in enumerate(model.lens_names):
            c = lens.model.COEFFICIENTS.index(name)
            mean[5 + k] = lens.coefficients[c]
            sig[5 + k] = 0.0 if lens.sigma is None else lens.sigma[c]
    w_T_m = moving_frame(ds.setup, ds.base_T_flange()[idx])
    uv = tuple(np.asarray(ds.stations[i].corners[:, 1:3], float) for i in idx)
    pts = tuple(target.points_target(ds.stations[i].corners[:, 0].astype(int)) for i in idx)
    ids = tuple(np.asarray(ds.stations[i].corners[:, 0], dtype=np.intp) for i in idx)
    return BoardCapture(ds=ds, idx=idx, reasons=reasons, w_T_m=w_T_m, uv=uv, pts=pts, ids=ids, model=model,
                  prior_mean=mean, prior_sigma=sig)


#: the start's cv2.calibrateCamera uses the stations with at least this many corners (where 3 or
#: more have them): a partial view of 4-7 corners gives its homography no redundancy, and three
#: such views among 12 sent calibrateCamera's closed-form start to fx = 28 px against 488 (rms
#: 8.7 px); a rendered ChArUco capture of 25 stations with two 4-corner views (vs_opencv.py
#: --images, seed 1, scene 51) to fx = 102 px against 1778, which the graph then called singular.
#: Every station still enters the graph.
START_CAMERA_MIN_CORNERS = 8
START_CAMERA_MIN_STATIONS = 3
#: the start's cv2.calibrateCamera uses at most this many stations, spread evenly over the capture
#: (it is a start: the graph then fits every corner).  On 30 views of 476 corners it took 2.2 s of
#: a 26.6 s calibration; 12 such views give a start well inside LM's basin
START_CAMERA_MAX_STATIONS = 12


def _camera_stations(b: BoardCapture) -> list[int]:
    """The stations the start's camera calibration uses (:data:`START_CAMERA_MIN_CORNERS`, at
    most :data:`START_CAMERA_MAX_STATIONS` of them, evenly spread)."""
    many = [i for i in b.idx if len(b.ds.stations[i].corners) >= START_CAMERA_MIN_CORNERS]
    if len(many) < START_CAMERA_MIN_STATIONS:
        return list(b.idx)
    if len(many) > START_CAMERA_MAX_STATIONS:
        pick = np.unique(np.round(np.linspace(0, len(many) - 1, START_CAMERA_MAX_STATIONS)).astype(int))
        many = [many[k] for k in pick]
    return many


def board_start(b: BoardCapture) -> BoardEstimate:
    """Camera from calibrateCamera (or the dataset), PnP per station, Park's AX = XB."""
    from ..vision import opencv_handeye as ocv   # OpenCV lives there

    cam = b.ds.camera
    if cam is None:
        camera = ocv.calibrate_camera(b.ds, _camera_stations(b))
    else:
        d = np.zeros(5)
        if cam.lens is not None and cam.lens.name == "plumb_bob":
            d = np.asarray(cam.lens.coefficients, float)
        camera = ocv.CameraModel(intrinsics=cam.intrinsics, distortion=d)
    inputs = ocv.opencv_inputs(b.ds, camera, idx=_pnp_stations(b, camera))
    res = ocv.run_method(inputs, "PARK")
    K = np.zeros(b.model.size)
    K[:5] = camera.intrinsics.vector()
    if cam is not None:
        K[:5] = cam.intrinsics.vector()
    if cam is not None and cam.lens is not None:
        K = b.model.vector(K[:5], cam.lens)
    elif b.model.lens_model is not None and b.model.lens_model.name == "plumb_bob":
        K = b.model.vector(K[:5], make_lens("plumb_bob", camera.distortion))
    return BoardEstimate(m_T_c=res.m_T_camera, K=K, w_T_t=res.w_T_target)


def _pnp_stations(b: BoardCapture, camera) -> list[int]:  # noqa: ANN001
    """The stations the start can use: those whose board pose PnP finds (a partial view of a few
    nearly collinear corners may have none; the station still enters the graph, whose pose for it
    is the robot's)."""
    from ..vision import opencv_handeye as ocv

    good = []
    for i in b.idx:
        st = b.ds.stations[i]
        try:
            ocv.solve_pnp(st.corners, b.ds.target, camera, st.id)
        except DegenerateMotionError as e:
            log.warning("station %s left out of the start (in the graph still): %s", st.id, e)
            continue
        good.append(i)
    return good


def robot_covariance_white(b: BoardCapture, rot: float, tra: float) -> Array:
    return pose_covariance(b.ds.setup, b.ds.base_T_flange()[b.idx], rot, tra)


def _flange_map(b: BoardCapture) -> Array:
    """(6n, 6n) block-diagonal map from the ``w_T_m[i]`` tangents to the flange tangents (right
    perturbation of ``base_T_flange[i]``): the identity for eye-in-hand, ``-Ad(base_T_flange)^-1``
    for eye-to-hand (``inv(T Exp(xi)) = inv(T) Exp(-Ad_T xi)``)."""
    n = len(b.idx)
    M = np.eye(6 * n)
    if b.ds.setup is Setup.EYE_TO_HAND:
        for i, T in enumerate(b.ds.base_T_flange()[b.idx]):
            M[6 * i:6 * i + 6, 6 * i:6 * i + 6] = -np.linalg.inv(adjoint(T))
    return M


def _robot_cov_smooth(b: BoardCapture, model: robot_error.RobotErrorModel) -> Array:
    """(6n, 6n) joint covariance of the ``w_T_m[i]`` tangents under the smooth model."""
    S = model.covariance(b.ds.base_T_flange()[b.idx])
    Minv = np.linalg.inv(_flange_map(b))
    return Minv @ S @ Minv.T


def _pixel_poses(b: BoardCapture, est: BoardEstimate, sigma: float, iterations: int = 6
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


def _pose_errors(b: BoardCapture, est: BoardEstimate, sigma: float) -> tuple[Array, Array, Array]:
    """The stations' pose errors as their corners give them, ``d (n, 6)`` (flange tangent:
    reached = reported ``Exp(d)``), their design ``A (6n, p)`` by the free unknowns (hand-eye,
    camera, board: how each station's pose from its corners moves with them), and the covariance
    (n, 6, 6) with which the corners measure each ``d_i``.  (For the hand-eye and board alone the
    design is ``-Ad(X)`` and ``Ad(w_T_m^-1 B)``: ``w_T_m = w_T_target target_T_camera camera_T_m``;
    the camera's columns matter where it is far from the board: a focal length moves every
    station's pose alike, which would otherwise pass for smooth robot error.)"""
    G, P, moves = _pixel_poses(b, est, sigma)
    n = len(G)
    d = np.stack([log_se3(inv_T(b.w_T_m[i]) @ G[i]) for i in range(n)]).ravel()
    A = moves.reshape(6 * n, -1)
    M = _flange_map(b)
    Pf = np.stack([M[6 * i:6 * i + 6, 6 * i:6 * i + 6] @ P[i] @ M[6 * i:6 * i + 6, 6 * i:6 * i + 6].T
                   for i in range(n)])
    return (M @ d).reshape(n, 6), M @ A, Pf


def _smooth_robot(b: BoardCapture, est: BoardEstimate, sigma: float, estimate_sigma: bool, params: Params,
                  timings: dict[str, float]) -> tuple[robot_error.RobotErrorModel, float, float, float, BoardEstimate] | None:
    """Where the stations' pose errors are better explained as smooth over poses plus independent
    (restricted likelihood ratio at :data:`SMOOTH_TEST_ALPHA`): that model's hyperparameters and
    the pixel sigma, iterated with the graph; else None.  Returns (model, sigma, the likelihood
    ratio, the pixel redundancy, the estimate)."""
    bTf = b.ds.base_T_flange()[b.idx]
    d, A, P = _pose_errors(b, est, sigma)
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
        S = _robot_cov_smooth(b, model)
        ref = refine_board(b.problem(sigma, S), est, params, covariance=False)
        for k, v in ref.timings_s.items():
            timings[k] = timings.get(k, 0.0) + v
        est = ref.estimate
        s_new, _, _, r_pix = _components(b, ref, sigma, 0.0, 0.0, S)
        s_new = s_new if estimate_sigma else sigma
        d, A, P = _pose_errors(b, ref.estimate, s_new)
        new, _ = robot_error.fit(bTf, d, A, smooth=True, start=model, noise=P)
        old_h = np.log([model.white_rot, model.white_tra, model.smooth_rot, model.smooth_tra, model.length_m,
                        model.length_rad])
        new_h = np.log([new.white_rot, new.white_tra, new.smooth_rot, new.smooth_tra, new.length_m, new.length_rad])
        done = abs(s_new - sigma) < VCE_TOL * sigma and np.abs(new_h - old_h).max() < 1e-2
        sigma, model = s_new, new
        if done:
            break
    return model, sigma, lr, r_pix, est


def _constant_transform(b: BoardCapture, ref_gls: BoardRefinement, sigma: float, model: robot_error.RobotErrorModel,
                        params: Params) -> tuple[BoardRefinement, Array]:
    """The hand-eye and board as the best constant transform at the reported poses, the camera of
    the generalised least squares (``ref_gls``), and their joint covariance under the smooth
    robot error (tangents of the board layout, zero where an entry is held).

    The generalised least squares under the smooth model is the efficient estimate of the true
    hand-eye, but its weights trade the capture's mean pose error (the smooth error's
    near-constant component where the correlation length exceeds the workspace) against the
    hand-eye: used at the robot's bare reported poses, without the error model, it is off by that
    mean.  Here the graph is fitted again with each station's pose prior the model's own
    per-station covariance, its correlation between stations dropped (working independence), and
    the camera held at its generalised least squares value (a lens and focal length are the
    images' own, and the error model's predictions pair with them): the hand-eye and board that
    leave the smallest robot error at the reported poses, in the robot error's metric.  (Projecting
    the hand-eye and board columns out of the smooth covariance instead gives the same answer to
    0.01 px on the UR5 capture; weights nearer the pixels' own, the independent part alone or the
    poses held, predict 0.4 px better there but leave the hand-eye 3.5-6.6x farther from the truth in
    simulation: benchmarks/RESULTS.md, issue 10, helper ur5c.)  Its covariance is that two-stage
    estimator's sandwich under the full error covariance (:func:`two_stage_covariance`): it counts
    the smooth error's mean over the capture as error against the true hand-eye, which it is."""
    W = robot_covariance_white(b, *model.total)
    K = np.asarray(ref_gls.estimate.K, float)
    prob = replace(b.problem(sigma, W), camera_prior=K, camera_prior_sigma=np.zeros(len(K)))
    ref = refine_board(prob, replace(ref_gls.estimate, w_T_m=None), params, covariance=False)   # 3 iterations, 9 warm
    return ref, two_stage_covariance(b, ref_gls.estimate, ref.estimate, sigma, _robot_cov_smooth(b, model), W)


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


def _block_normal(blocks: list[Array]) -> Array:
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
                          W: Array) -> Array:
    """The covariance of the reported unknowns when the camera comes from the generalised least
    squares (pose priors ``S (6n, 6n)``, the true covariance of the pose errors) and the hand-eye
    and board from a second fit with that camera held and independent pose priors ``W (n, 6, 6)``.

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
    pi = b.prior_info()
    pi = np.zeros((q, q)) if pi is None else pi
    S_inv = np.linalg.inv(S)

    def normal(Bs: list[Array], Xs: list[Array]) -> Array:
        """``J^T J / sigma^2`` over [the poses, the columns of ``Xs``], by blocks."""
        return _block_normal([np.hstack([Bs[i], Xs[i]]) / sigma for i in range(n)])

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
    B2, X2 = _station_jacobians(b, est_c)
    H2 = [x[:, ~cam] for x in X2]
    W_inv = np.zeros((6 * n, 6 * n))
    for i in range(n):
        W_inv[6 * i:6 * i + 6, 6 * i:6 * i + 6] = np.linalg.inv(W[i])
    N_w = normal(B2, H2)
    N_w[:6 * n, :6 * n] += W_inv
    Gw = np.linalg.inv(N_w)[6 * n:]                            # the hand-eye and board rows
    GwHt = times_rows(Gw, B2, H2) / sigma ** 2
    D = GwHt @ np.vstack([x[:, cam] for x in X2])              # how the held camera's error moves them
    t_pix = np.zeros((q, g_pix.shape[1]))
    t_pose = np.zeros((q, 6 * n))
    t_pr = np.zeros((q, q))
    t_pix[cam], t_pose[cam], t_pr[cam] = g_pix, g_pose, g_pr
    t_pix[~cam] = GwHt - D @ g_pix
    t_pose[~cam] = Gw[:, :6 * n] @ W_inv - D @ g_pose
    t_pr[~cam] = -D @ g_pr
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


def calibrate_board(ds: Dataset, params: Params = Params(), *, robust: bool = True) -> Calibration:
    """Calibrate from a board dataset (stations with ``corners``).

    With ``robust`` (the default), corners and stations that disagree with the rest are set aside
    by the robust rounds (:func:`reject_outliers`) and named in the result and its notes.

    Raises
    ------
    DegenerateMotionError
        Fewer than 3 stations with a usable board, or a capture that does not determine the answer.
    """
    b = board_capture(ds)
    if len(b.idx) < 3:
        raise DegenerateMotionError(f"{ds.name}: {len(b.idx)} stations with 4 or more board corners; a board "
                                    f"calibration needs at least 3 (with rotations about two axes)")
    check_board_motions(b)
    try:
        start = board_start(b)
    except np.linalg.LinAlgError as e:   # Park's AX = XB on motions that do not determine it
        raise DegenerateMotionError(f"{ds.name}: the start (calibrateCamera, PnP, Park's AX = XB) failed: {e}; "
                                    f"add stations rotated by 20-40 deg about two non-parallel axes") from e
    notes: list[str] = []
    timings = {"lm": 0.0, "covariance": 0.0}
    rs = ds.robot_sigma
    estimate_robot = rs is None
    rot, tra = (rs.rotation_rad, rs.translation_m) if rs is not None else (math.radians(0.05), 0.5e-3)
    sigma = ds.pixel_sigma if ds.pixel_sigma is not None else 1.0
    estimate_sigma = ds.pixel_sigma is None
    _check_information(b, start, sigma)
    rejection = None
    b_fit, est = b, start
    try:
        if robust:
            b_fit, est, sigma, rot, tra, rejection = reject_outliers(b, start, sigma, rot, tra, params, timings)
        fit_stations: list[tuple[float, float]] = []
        ref, sigma, rot, tra, r_pix = _vce_fit(b_fit, est, sigma, rot, tra, estimate_sigma, estimate_robot, params,
                                               timings, stations=fit_stations)
        robot_raised = False
        if not estimate_robot:
            fitted_est = ref.estimate
            low = _understated_robot(b_fit, fitted_est, sigma, rot, tra, estimate_sigma, params, timings)
            if low is not None:     # the stated robot noise is too small: the error bars use the data's
                notes.append(low[0])
                rot, tra = low[1]
                robot_raised = True
                ref, sigma, rot, tra, r_pix = _vce_fit(b_fit, fitted_est, sigma, rot, tra, estimate_sigma, False,
                                                       params, timings, stations=fit_stations)
        understated = None
        if estimate_sigma:
            het = _station_sigmas(b_fit, ref, fit_stations, sigma, rot, tra, estimate_robot, params, timings)
            if het is not None:
                b_fit, (ref, sigma, rot, tra, r_pix), het_note = het
                if het_note:
                    notes.append(het_note)
        else:
            understated, fit = _understated_sigma(b_fit, ref, rot, tra, estimate_robot, params, timings)
            if understated is not None:   # the error bars and the rest use the residuals' sigma
                ref, sigma, rot, tra, r_pix = fit
                estimate_sigma = True
                notes.append(understated)
        est = ref.estimate
        unseen = _robot_unseen(b_fit, est, sigma) if estimate_robot else None
        if unseen is not None:        # the poses agree with their corners: no robot noise to estimate
            ref, sigma, rot, tra, r_pix = _vce_fit(b_fit, est, sigma, *ROBOT_FLOOR, estimate_sigma, False, params,
                                                   timings)
            est = ref.estimate
        smooth = None
        if estimate_robot and unseen is None and len(b_fit.idx) >= MIN_SMOOTH_STATIONS:
            try:
                smooth = _smooth_robot(b_fit, est, sigma, estimate_sigma, params, timings)
                if smooth is not None:   # the joint estimate under the model, with the poses' covariance
                    ref_gls = refine_board(b_fit.problem(smooth[1], _robot_cov_smooth(b_fit, smooth[0])), smooth[4],
                                           params, with_poses=True)
                    ref_c, cov_c = _constant_transform(b_fit, ref_gls, smooth[1], smooth[0], params)
                    for r in (ref_gls, ref_c):
                        for k, v in r.timings_s.items():
                            timings[k] = timings.get(k, 0.0) + v
            except (np.linalg.LinAlgError, DegenerateMotionError) as e:
                # a near-singular joint covariance (a correlation length beyond the stations' spread)
                # can fail the REML's Cholesky or the graph's marginals with the poses (robot_error.py's
                # scene 13 at OPENBLAS_NUM_THREADS=1, not at 2: the REML's arithmetic moves the model)
                smooth = None
                log.warning("the smooth robot error model failed (%s): independent robot noise only", e)
                notes.append("the smooth robot error model could not be fitted (a singular covariance): the robot's "
                             "noise is modelled as independent per station")
        if smooth is None:
            ref = refine_board(b_fit.problem(sigma, robot_covariance_white(b_fit, rot, tra)), est, params)
        else:
            model, sigma, lr, r_pix, est = smooth
            ref = ref_c
            rot, tra = model.total
    except (np.linalg.LinAlgError, DegenerateMotionError) as e:
        if isinstance(e, DegenerateMotionError) and "singular" not in str(e) and "positive definite" not in str(e):
            raise
        raise _named_degeneracy(b_fit, est, sigma, rot, tra) from e
    robot_fit = None
    nu = max(r_pix, 2.5)
    scale = nu / (nu - 2) if estimate_sigma else 1.0
    cov = ref.covariance * scale
    fitted = ref
    if smooth is not None:
        fitted = ref_gls
        cov = cov_c * scale
        p = cov.shape[0]
        M = np.eye(ref_gls.covariance_with_poses.shape[0])
        M[p:, p:] = _flange_map(b_fit)
        joint = M @ ref_gls.covariance_with_poses @ M.T * scale
        poses = ref_gls.estimate.w_T_m
        delta = (_flange_map(b_fit) @ np.concatenate([log_se3(inv_T(b_fit.w_T_m[i]) @ poses[i])
                                                       for i in range(len(poses))])).reshape(-1, 6)
        g = ref_gls.estimate
        robot_fit = robot_error.RobotErrorFit(model=model, base_T_flange=b_fit.ds.base_T_flange()[b_fit.idx],
                                              delta=delta, joint_covariance=joint, m_T_camera=g.m_T_c,
                                              w_T_target=g.w_T_t, camera=np.asarray(g.K, float),
                                              station_ids=tuple(b_fit.ds.stations[i].id for i in b_fit.idx))
        notes.append(f"robot_sigma not given: the stations' pose errors are smooth over poses (likelihood ratio "
                     f"{lr:.1f} against independent noise; the robot errs alike at nearby poses, as a kinematic "
                     f"model's errors do): {model.describe()}; predictions at other poses follow the stations' errors")
        notes.append("the hand-eye and board given are the best constant transform at the reported poses (fitted "
                     "with each station's robot noise as independent, so the smooth error's mean over the capture "
                     "goes into them: use them at the robot's reported poses); their error bars include that "
                     "mean's spread (a sandwich covariance under the smooth model)")
    if ds.pixel_sigma is not None and understated is None:
        verdict = fit_test(2.0 * fitted.error, b_fit.n_obs - int(b_fit.free().sum()))
        if verdict != "ok":
            notes.append(f"the board fit's chi-square {2 * fitted.error:.4g} is outside its range for pixel_sigma "
                         f"{ds.pixel_sigma:.3g} px ({verdict.replace('_', ' ')}): the pixel noise or the robot's may be "
                         f"misstated")
    if unseen is not None:
        notes.append(unseen)
    elif estimate_robot and smooth is None:
        notes.append(f"robot_sigma not given: estimated from the data (variance components: the corners of one image "
                     f"share their station's pose error): rotation {math.degrees(rot):.3g} deg, translation "
                     f"{tra * 1e3:.3g} mm per axis")
    if estimate_sigma and understated is None:
        notes.append(f"pixel_sigma not given: estimated {sigma:.3f} px from the residuals ({nu:.1f} degrees of "
                     f"freedom) beside the robot's noise")
    if not ref.converged:
        notes.append(f"the refinement stopped at its cap of {params.max_iterations} Levenberg-Marquardt iterations")
    if rejection is not None:
        notes.extend(_rejection_notes(rejection, b, poses_agree=unseen is not None))
    cal = _assemble(b_fit, start, ref, cov, sigma, estimate_sigma, notes, timings, (rot, tra),
                    estimate_robot or robot_raised, robot_fit)
    cal = _flag(cal, rejection) if rejection is not None else cal
    return _judge_board(cal, b_fit)


def _assemble(b: BoardCapture, start: BoardEstimate, ref: BoardRefinement, cov: Array, sigma: float, estimated: bool,
              notes: list[str], timings: dict[str, float], robot: tuple[float, float], robot_estimated: bool,
              robot_fit: robot_error.RobotErrorFit | None = None) -> Calibration:
    ds, est = b.ds, ref.estimate
    lay = joint_layout(b.model.lens_names, board=True)
    he, ki, tg = lay.slice("hand_eye"), lay.slice("intrinsics"), lay.slice("target")
    lens = b.model.lens(est.K)
    free = b.free()
    lens_est = np.array([name in b.model.lens_names and bool(free[lay.index(name)])
                         for name in lens.model.COEFFICIENTS])
    li = [lay.index(name) for name, e in zip(lens.model.COEFFICIENTS, lens_est) if e]
    pos = {i: k for k, i in enumerate(b.idx)}
    stations = []
    for i, s in enumerate(ds.stations):
        k = pos.get(i)
        if k is None:
            stations.append(StationResult(id=s.id, used=False, residual_px=None,
                                          note=b.reasons.get(s.id, "no board corners")))
        else:
            r = ref.residuals_px[k]
            stations.append(StationResult(id=s.id, used=True, residual_px=np.sqrt(np.mean(r**2, axis=0))))
    R_B = est.w_T_t[:3, :3]
    cov_origin = R_B @ cov[tg, tg][3:, 3:] @ R_B.T
    initial = InitialEstimate(m_T_camera=start.m_T_c, intrinsics=Intrinsics.from_vector(start.K[:5]),
                              w_p_point=start.w_T_t[:3, 3])
    return Calibration(
        setup=ds.setup, m_T_camera=est.m_T_c, cov_m_T_camera=cov[he, he],
        intrinsics=Intrinsics.from_vector(est.K[:5]), cov_intrinsics=cov[ki, ki],
        w_p_point=est.w_T_t[:3, 3].copy(), cov_w_p_point=cov_origin,
        lens=make_lens(lens.model, lens.coefficients), lens_estimated=lens_est, cov_lens=cov[np.ix_(li, li)],
        joint_order=lay.names, initial=initial, stations=tuple(stations), pixel_sigma=float(sigma),
        pixel_sigma_estimated=estimated, covariance=cov, notes=tuple(notes), iterations=ref.iterations,
        errors=ref.errors, converged=ref.converged, dataset=ds.name if ds.path is not None else None,
        timings_s=timings, w_T_target=est.w_T_t, cov_w_T_target=cov[tg, tg],
        robot_sigma_estimated=robot if robot_estimated else None, robot_error=robot_fit,
        lens_choice=f"lens model: {lens.name} ({' '.join(b.model.lens_names)}) estimated from the board"
        if b.ds.camera is None or b.ds.camera.lens is None else "lens model: from the dataset")


def bound_at(ds: Dataset, m_T_camera: Array, K5: Array, lens_coefficients: Array, w_T_target: Array,
             pixel_sigma: float, params: Params = Params(), robot: tuple[float, float] | None = None) -> Array:
    """The Cramer-Rao bound of a board capture at given (true) values: the graph's covariance,
    linearised there, of the model the calibration estimates (board layout: hand-eye 6, camera,
    target 6), with the pixel sigma given and the robot's poses exact (or, with ``robot`` =
    (rotation rad, translation m) per axis, off by that noise, as variables)."""
    b = board_capture(ds)
    K = b.model.vector(np.asarray(K5, float), make_lens("plumb_bob", lens_coefficients))
    est = BoardEstimate(m_T_c=m_T_camera, K=K, w_T_t=w_T_target)
    from .graph import board_covariance_at

    return board_covariance_at(b.problem(pixel_sigma, None if robot is None else robot_covariance_white(b, *robot)), est)


# --------------------------------------------------------------------------- robust rejection
#
# A corner that disagrees (a false or badly localised detection) or a station whose pose
# disagrees (a wrong robot pose, or a board found in the wrong place) must not move the answer,
# and must be named.  As the fixed-point pipeline (calibrate.py, robust.py) does:
#
# 1. a robust fit: a Cauchy loss on every corner and on every station's pose prior, the noise
#    levels from medians (robust to a few outliers), iterated;
# 2. the corners whose residual fails the test there are set aside; a station that loses more
#    than half its corners is an outlier station (its corners disagree together);
# 3. least squares on the rest, the noise levels as variance components, and the deleted-residual
#    (leave-one-out) tests, exact for a linear model: each corner given every other observation,
#    each station's pose given its own corners and the rest, a set-aside corner tested against
#    the fit without it (re-admitted where it agrees); repeated until the sets are stable.
#
# The tests' noise levels are the medians' (as robust.py's ``rejection_sigma``: a stated level
# unless the residuals show significantly more), so an outlier cannot hide by inflating them.

#: per-corner false-alarm probability (chi-square, 2 dof: bound 18.4, 4.3 sigma).  A board capture
#: has thousands of corners: at the fixed point's 1e-3 per station a clean capture of 2000 corners
#: would lose two good ones every time; at 1e-4 one in five such captures loses one
CORNER_REJECT_PROBABILITY = 1e-4
#: per-station false-alarm probability of the pose test (chi-square, 6 dof: bound 22.5)
STATION_REJECT_PROBABILITY = 1e-3
#: the medians' robot noise counts as an estimate with this share of the pose residuals' degrees of
#: freedom (a median's efficiency is 2 / pi = 0.64 of the mean's; rounded down)
ROBOT_MEDIAN_DOF_SHARE = 0.5
#: a station that keeps fewer than this share of its corners is an outlier station
MIN_CORNER_SHARE = 0.5
MAX_REJECTION_ROUNDS = 8
#: the robust fit's rounds (the levels from medians), and the relative change of the noise levels
#: at which the rounds stop (the final fit's variance components then go to VCE_TOL)
MAX_ROBUST_ROUNDS = 5
ROUND_TOL = 0.05
#: the smallest pixel sigma a robust fit uses [px] (exact data would make the medians 0)
MIN_SIGMA_PX = 1e-6
#: the pose test needs the robot's noise from the others: at least this many stations
MIN_STATIONS_FOR_POSE_TEST = 6
#: beyond these shares of rejected stations / corners the capture itself is suspicious
SUSPICIOUS_STATIONS = 0.25
SUSPICIOUS_CORNERS = 0.05
#: medians of chi-square with 2 and 3 degrees of freedom (2 ln 2; 3 (1 - 2/27)^3 is 2.3639, the
#: exact value 2.36597 from noise.chi2_quantile(0.5, 3))
_MEDIAN_CHI2 = {2: 2.0 * math.log(2.0), 3: 2.365974}


@dataclass(frozen=True)
class BoardRejection:
    """What the robust rounds set aside: station ids (pose test or most corners) with why, and per
    kept station the ids of its rejected corners."""

    stations: dict[str, str]
    corners: dict[str, tuple[int, ...]]
    sigma_px: float                  # the tests' pixel sigma
    robot: tuple[float, float]       # the tests' robot sigma (rad, m)
    rounds: int
    #: stations whose pose failed the test in the last round but were kept: more than
    #: SUSPICIOUS_STATIONS of them disagree, so the noise model, not the stations, is off
    pose_spread: int = 0


def _subset(b: BoardCapture, keep_st: NDArray[np.bool_], keep_c: tuple[NDArray[np.bool_], ...]) -> BoardCapture:
    """The board data of the kept stations (positions in ``b.idx``) and their kept corners."""
    pos = [k for k in np.flatnonzero(keep_st)]
    return replace(b, idx=[b.idx[k] for k in pos], w_T_m=b.w_T_m[pos],
                   uv=tuple(b.uv[k][keep_c[k]] for k in pos), pts=tuple(b.pts[k][keep_c[k]] for k in pos),
                   ids=tuple(b.ids[k][keep_c[k]] for k in pos), rel=None if b.rel is None else b.rel[pos])


@dataclass(frozen=True)
class _Tests:
    corner: tuple[Array, ...]        # per station of the fit, per corner (all corners of b_all): statistic
    inside: tuple[NDArray[np.bool_], ...]
    pose: Array                      # (n,) pose statistic (chi-square 6)
    z2_pix: Array                    # standardised squared corner residuals (in-fit corners)
    z2_rot: Array                    # (n,) standardised squared pose residuals, rotation / translation
    z2_tra: Array


def _deleted_tests(b_all: BoardCapture, keep_st: NDArray[np.bool_], keep_c: tuple[NDArray[np.bool_], ...],
                   est: BoardEstimate, sigma: float, rot: float, tra: float) -> _Tests:
    r"""The deleted-residual statistics at a fit on the kept data, from the linearised, whitened
    system of the fit (unknowns: every kept station's pose tangent, then the free camera,
    hand-eye and board parameters; rows: the corners ``[B_i | J_i] / sigma`` and the pose priors
    ``L_i^-1``, ``S_i = L_i L_i^T``), ``H = A N^{-1} A^T``:

    - a corner in the fit: :math:`r^T (I - H_{cc})^{-1} r` (chi-square 2), its residual predicted
      without it; a corner set aside: :math:`r^T (I + H_{cc})^{-1} r`;
    - a station's pose (chi-square 6): the pose its corners and the rest imply against the
      commanded one, with both covariances (:func:`_pose_errors`).
    """
    pos = np.flatnonzero(keep_st)
    n = len(pos)
    free = b_all.free()
    p = int(free.sum())
    q = 6 * n + p
    poses = est.w_T_m if est.w_T_m is not None else b_all.w_T_m[pos]
    b_in = _subset(b_all, keep_st, keep_c)
    S = robot_covariance_white(b_in, rot, tra)
    L = np.linalg.cholesky(S)
    Linv = np.linalg.inv(L)
    rows, res = [], []
    s_k = b_all.station_sigma(sigma)          # per station where the images' noise differs
    # the system is sparse: a corner's row touches its station's pose (6 columns) and the p free
    # unknowns only: each station's rows (k, 2, 6 + p) on those columns, N built by blocks
    for j, k in enumerate(pos):
        Jb, Bp = board_jacobians(poses[j], est.m_T_c, est.K, est.w_T_t, b_all.pts[k], b_all.model)
        rows.append(np.concatenate([Bp, Jb[:, :, free]], axis=2) / s_k[k])
    every = _subset(b_all, keep_st, tuple(np.ones(len(u), dtype=bool) for u in b_all.uv))
    uv_hat = board_reproject(every.problem(sigma, None), replace(est, w_T_m=poses))
    for j, k in enumerate(pos):
        res.append((b_all.uv[k] - uv_hat[j]) / s_k[k])
    N = _block_normal([rows[j][keep_c[k]].reshape(-1, 6 + p) for j, k in enumerate(pos)])
    for j in range(n):
        N[6 * j:6 * j + 6, 6 * j:6 * j + 6] += Linv[j].T @ Linv[j]     # the pose prior's rows
    pi = b_all.prior_info()
    if pi is not None:
        N[6 * n:, 6 * n:] += pi
    Ninv = np.linalg.inv(N)
    eye2 = np.eye(2)
    corner, inside, z2_pix = [], [], []
    for j, k in enumerate(pos):
        cols = np.r_[6 * j:6 * j + 6, 6 * n:q]
        H = np.einsum("kaq,kbq->kab", rows[j] @ Ninv[np.ix_(cols, cols)], rows[j])
        inn = keep_c[k]
        G = eye2[None] + np.where(inn, -1.0, 1.0)[:, None, None] * H
        r = res[j]
        corner.append(np.einsum("ka,kab,kb->k", r, np.linalg.inv(G), r))
        inside.append(inn)
        z2_pix.append(corner[-1][inn])
    # the poses: each station's pose as its corners give it (:func:`_pose_errors`), d_i, against
    # the commanded one: at the fit, d_i = A_i beta + e_i with Var(e_i) = V_i = P_i + S_i (the
    # corners' noise and the robot's, flange tangent), so d_i has the covariance V_i - A_i C A_i^T
    # (C: the fit's covariance of the free unknowns) and d_i^T that^-1 d_i is the deleted-residual
    # statistic of station i's pose prior.  (The prior rows' own (I - H)^-1, from N, lose every
    # digit where the robot's sigma is far below what the corners resolve: H -> I.)
    d, A, Pc = _pose_errors(b_in, est, sigma)
    Ai = A.reshape(n, 6, -1)
    S_f = np.diag(np.r_[[rot**2] * 3, [tra**2] * 3])      # the robot's noise, per axis of the flange tangent
    V = Pc + S_f[None]
    Vr = V - np.einsum("nai,ij,nbj->nab", Ai, Ninv[6 * n:, 6 * n:], Ai)
    pose = np.einsum("na,nab,nb->n", d, np.linalg.pinv(Vr, rcond=1e-10, hermitian=True), d)
    # per axis, the robot's error each station shows (its best linear prediction S V^-1 d: what
    # the fit moves the pose by) standardised by its variance S V^-1 Vr V^-1 S
    Gs = S_f[None] @ np.linalg.inv(V)
    u = np.einsum("nab,nb->na", Gs, d)
    z2 = u**2 / np.maximum(np.einsum("nab,nbc,nac->na", Gs, Vr, Gs), 1e-300)
    return _Tests(corner=tuple(corner), inside=tuple(inside), pose=pose, z2_pix=np.concatenate(z2_pix),
                  z2_rot=z2[:, :3].sum(axis=1), z2_tra=z2[:, 3:].sum(axis=1))


def _robust_levels(t: _Tests, sigma: float, rot: float, tra: float) -> tuple[float, float, float]:
    """The noise levels from the medians of the standardised squared residuals (chi-square 2 per
    corner, 3 per station and part at the true levels)."""
    s = sigma * math.sqrt(float(np.median(t.z2_pix)) / _MEDIAN_CHI2[2])
    r = rot * math.sqrt(float(np.median(t.z2_rot)) / _MEDIAN_CHI2[3])
    u = tra * math.sqrt(float(np.median(t.z2_tra)) / _MEDIAN_CHI2[3])
    return s, max(r, ROBOT_FLOOR[0]), max(u, ROBOT_FLOOR[1])


def _test_levels(b: BoardCapture, robust: tuple[float, float, float], n_corners: int, n_stations: int
                 ) -> tuple[float, float, float]:
    """The levels the tests use: a stated one unless the medians show significantly more
    (:func:`noise.rejection_sigma`), else the medians'."""
    ds = b.ds
    s, r, u = robust
    if ds.pixel_sigma is not None:
        s = rejection_sigma(ds.pixel_sigma, s, n_corners)
    if ds.robot_sigma is not None:
        r = rejection_sigma(ds.robot_sigma.rotation_rad, r, n_stations)
        u = rejection_sigma(ds.robot_sigma.translation_m, u, n_stations)
    return s, r, u


def _pose_bound(b: BoardCapture, n_kept: int) -> tuple[float, str]:
    """The pose test's bound and its name: chi-square (6 dof) where the dataset states the robot's
    noise; where it is estimated (from the medians of the other stations), ``6 F(6, m)`` with
    ``m`` = :data:`ROBOT_MEDIAN_DOF_SHARE` of the others' 6 (n - 1) pose residuals."""
    if b.ds.robot_sigma is not None:
        return chi2_quantile(STATION_REJECT_PROBABILITY, 6), "chi-square, 6 dof"
    m = max(ROBOT_MEDIAN_DOF_SHARE * 6 * (n_kept - 1), 1.0)
    return 6.0 * f_quantile(STATION_REJECT_PROBABILITY, 6, m), f"6 F(6, {m:.0f}), the robot's noise estimated"


def _masks(b_all: BoardCapture, keep_st: NDArray[np.bool_], t: _Tests, pose_test: bool, max_pose: int = 0
           ) -> tuple[NDArray[np.bool_], tuple[NDArray[np.bool_], ...], dict[str, str], int]:
    """New station and corner masks from the tests; the stations newly set aside and why, and how
    many stations failed the pose test without being set aside.

    At most ``max_pose`` stations are set aside by the pose test: where more fail it, the
    stations' poses disagree with their corners more than the noise model says, all of them (a
    robot noise that the medians do not see, or errors shared by the corners of one image), and
    none is an outlier: the variance components then carry it."""
    bound_c = chi2_quantile(CORNER_REJECT_PROBABILITY, 2)
    bound_p, bound_name = _pose_bound(b_all, int(keep_st.sum()))
    pos = np.flatnonzero(keep_st)
    new_st = keep_st.copy()
    new_c = [np.ones(len(u), dtype=bool) for u in b_all.uv]
    why: dict[str, str] = {}
    pose_fail = []
    for j, k in enumerate(pos):
        ok = t.corner[j] <= bound_c
        new_c[k] = ok
        sid = b_all.ds.stations[b_all.idx[k]].id
        if ok.mean() < MIN_CORNER_SHARE or ok.sum() < 4:
            new_st[k] = False
            why[sid] = (f"{int((~ok).sum())} of its {len(ok)} corners disagree with the rest (a wrong pose or a "
                        f"wrong detection)")
        elif pose_test and t.pose[j] > bound_p:
            pose_fail.append((j, k, sid))
    if len(pose_fail) <= max_pose:
        for j, k, sid in pose_fail:
            new_st[k] = False
            why[sid] = (f"its pose disagrees with the one its corners and the other stations imply (statistic "
                        f"{t.pose[j]:.1f} > {bound_p:.1f}, {bound_name})")
        return new_st, tuple(new_c), why, 0
    return new_st, tuple(new_c), why, len(pose_fail)


def _vce_fit(b: BoardCapture, est: BoardEstimate, sigma: float, rot: float, tra: float, estimate_sigma: bool,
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


def _shrunk_rel(var: Array, dof: Array, pooled: float) -> Array:
    """Each station's pixel sigma relative to the capture's: its variance estimate ``var`` (with
    ``dof``) shrunk toward ``pooled`` as if that were :data:`STATION_SIGMA_PRIOR_DOF` more."""
    return np.sqrt((dof * var + STATION_SIGMA_PRIOR_DOF * pooled) / (dof + STATION_SIGMA_PRIOR_DOF) / pooled)


def _station_sigmas(b: BoardCapture, ref: BoardRefinement, fit_stations: list[tuple[float, float]], sigma: float,
                    rot: float, tra: float, estimate_robot: bool, params: Params, timings: dict[str, float]
                    ) -> tuple[BoardCapture, tuple[BoardRefinement, float, float, float, float], str] | None:
    """Where the pixel sigma is estimated and the images' noise differs (blur, focus, distance):
    one pixel sigma per station.  Bartlett's test (each station's residual sum of squares over its
    redundancy, against one pooled sigma; chi-square with n - 1 dof at
    :data:`STATION_SIGMA_ALPHA`) decides; then each station's sigma (shrunk toward the pooled one
    by :data:`STATION_SIGMA_PRIOR_DOF`) and the capture's and the robot's levels are iterated with
    the fit.  ``fit_stations``: ``ref``'s per-station figures (:func:`_vce_fit`'s ``stations``).
    One sigma for every image where they agree: None.  Else the board with its per-station
    ``rel``, the last fit as :func:`_vce_fit` gives it, and the note."""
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
        return bb, _vce_fit(bb, ref.estimate, sigma, rot, tra, True, estimate_robot, params,
                            timings), ""
    bb, fit = b, (ref, sigma, rot, tra, 0.0)
    est = ref.estimate
    st: list[tuple[float, float]] = []
    for _ in range(MAX_STATION_SIGMA_ROUNDS):
        rel = _shrunk_rel(ss / r, r, float(ss.sum() / r.sum()))
        done = bb.rel is not None and np.max(np.abs(rel / bb.rel - 1.0)) < 1e-2
        bb = replace(b, rel=rel)
        fit = _vce_fit(bb, est, fit[1], fit[2], fit[3], True, estimate_robot, params, timings, stations=st)
        est = fit[0].estimate
        if done:
            break
        ss, r = per_station(st)
    lo, hi = bb.station_sigma(fit[1]).min(), bb.station_sigma(fit[1]).max()
    note = (f"the pixel noise differs between the images (Bartlett's test {stat:.1f} on {k - 1} degrees of "
            f"freedom, p = {p:.2g}): one pixel sigma per station, {lo:.3g} to {hi:.3g} px "
            f"(the capture's {fit[1]:.3g} px)")
    return bb, fit, note


#: the test that the stations' poses show robot noise at all, false-alarm probability
ROBOT_SEEN_ALPHA = 1e-3
#: :func:`robust_residual_scales`: a station's own pose is fitted again without its corners beyond this many
#: of its robust scales (5 sigma: a good corner beyond it once in ~3e6)
OWN_FIT_TRIM = 5.0


def robust_residual_scales(b: BoardCapture, est: BoardEstimate) -> Array | None:
    """Each station's pixel scale relative to the capture's, robustly, for the robust rounds: the
    corners' residuals with the station's pose fitted to its own corners (so a wrong robot pose
    does not pass for a noisy image, and fitted again without the corners beyond
    :data:`OWN_FIT_TRIM` robust scales), their median absolute value (so an outlier corner does
    not either), shrunk as :func:`_station_sigmas` does; None where Bartlett's test on them (with a
    median's efficiency, 0.37 of the degrees of freedom) finds one scale for every image."""
    def own_fit(b_: BoardCapture, start: BoardEstimate) -> tuple[Array, list[Array]]:
        """Each station's pose fitted to its own corners, and their absolute residuals (k, 2)."""
        poses, _, _ = _pixel_poses(b_, start, 1.0)
        uv_hat = board_reproject(b_.problem(1.0, None), replace(est, w_T_m=poses))
        return poses, [np.abs(b_.uv[i] - uv_hat[i]) for i in range(len(b_.idx))]

    def mad(r: Array) -> float:
        return 1.4826 * float(np.median(r))

    b = replace(b, rel=None)
    poses, res = own_fit(b, est)
    # an outlier corner pulls its station's least-squares pose, and with it every residual there:
    # the pose again without the corners beyond OWN_FIT_TRIM of the station's robust scale
    keep = tuple(np.all(r <= OWN_FIT_TRIM * max(mad(r), 1e-12), axis=1) for r in res)
    if not all(k.all() for k in keep):
        _, res = own_fit(_subset(b, np.ones(len(b.idx), dtype=bool), keep), replace(est, w_T_m=poses))
    res = [r.ravel() for r in res]
    scale2 = np.array([mad(r) ** 2 for r in res])
    dof = np.array([max(0.37 * (len(r) - 6), 1.0) for r in res])
    pooled2 = mad(np.concatenate(res)) ** 2
    k = len(res)
    if k < 3 or pooled2 <= 0:
        return None
    if bartlett(scale2, dof)[1] > STATION_SIGMA_ALPHA:
        return None
    return _shrunk_rel(scale2, dof, pooled2)


def _gls_chi2(d: Array, A: Array, V: Array) -> tuple[float, int]:
    """The generalised least-squares residual's chi-square of the pose errors ``d (n, 6)`` with
    design ``A (6n, p)`` and per-station covariances ``V (n, 6, 6)``, and its degrees of freedom
    ``6 n - rank``."""
    n = len(d)
    W = np.zeros((6 * n, 6 * n))
    for i in range(n):
        W[6 * i:6 * i + 6, 6 * i:6 * i + 6] = np.linalg.inv(V[i])
    y = d.ravel()
    N = A.T @ W @ A
    beta = np.linalg.lstsq(N, A.T @ W @ y, rcond=None)[0]
    e = y - A @ beta
    return float(e @ W @ e), 6 * n - int(np.linalg.matrix_rank(N))


def _robot_unseen(b: BoardCapture, est: BoardEstimate, sigma: float) -> str | None:
    """Where ``robot_sigma`` is not given: do the stations' poses, as their corners give them,
    disagree with the reported ones beyond the corners' own noise?  Under "no robot noise" the
    pose errors ``d`` (:func:`_pose_errors`) are ``A beta + e`` with ``e_i ~ N(0, P_i)`` (``beta``
    the free unknowns' correction), so the generalised least-squares residual's chi-square has
    ``6 n - rank A`` degrees of freedom.  Where it is within its range (upper tail
    :data:`ROBOT_SEEN_ALPHA`) the robot's noise is below what the capture can see: the poses are
    taken as reported (the estimate's floor, :data:`ROBOT_FLOOR`) and the note says so; else None
    (the variance components estimate it).  A variance component left free where there is none
    comes out positive by chance and loosens every pose, which costs the hand-eye accuracy."""
    d, A, P = _pose_errors(b, est, sigma)
    chi2, dof = _gls_chi2(d, A, P)
    if dof <= 0 or chi2_sf(chi2, dof) <= ROBOT_SEEN_ALPHA:
        return None
    return (f"robot_sigma not given: the stations' poses agree with their corners within the pixel noise "
            f"(chi-square {chi2:.1f} on {dof} degrees of freedom, p = {chi2_sf(chi2, dof):.2g}): no robot noise is "
            f"seen, the poses are taken as reported")


def _understated_robot(b: BoardCapture, est: BoardEstimate, sigma: float, rot: float, tra: float, estimate_sigma: bool,
                       params: Params, timings: dict[str, float]) -> tuple[str, tuple[float, float]] | None:
    """Where ``robot_sigma`` is given: do the stations' poses, as their corners give them, disagree
    with the reported ones beyond the corners' noise and the stated robot noise (the chi-square of
    :func:`_robot_unseen` with ``P_i + diag(rot^2, tra^2)``, upper tail :data:`ROBOT_SEEN_ALPHA`)?
    Then the robot's noise is estimated (variance components, beside the pixel sigma where that
    is estimated) and, per block, the larger of it and the stated one is used for the error bars;
    returns the note and those levels, or None where the stated noise stands."""
    d, A, P = _pose_errors(b, est, sigma)
    S = np.diag([rot ** 2] * 3 + [tra ** 2] * 3)
    chi2, dof = _gls_chi2(d, A, P + S)
    if dof <= 0 or chi2_sf(chi2, dof) > ROBOT_SEEN_ALPHA:
        return None
    _, _, r_est, t_est, _ = _vce_fit(b, est, sigma, rot, tra, estimate_sigma, True, params, timings)
    if r_est <= rot and t_est <= tra:
        return None
    r_use, t_use = max(r_est, rot), max(t_est, tra)
    return (f"robot_sigma {math.degrees(rot):.3g} deg / {tra * 1e3:.3g} mm is smaller than the stations' poses show "
            f"(their chi-square against their corners {chi2:.1f} on {dof} degrees of freedom, p = "
            f"{chi2_sf(chi2, dof):.2g}; variance components give {math.degrees(r_est):.3g} deg / {t_est * 1e3:.3g} mm): "
            f"the error bars use {math.degrees(r_use):.3g} deg / {t_use * 1e3:.3g} mm per axis"), (r_use, t_use)


def _understated_sigma(b: BoardCapture, ref: BoardRefinement, rot: float, tra: float, estimate_robot: bool,
                       params: Params, timings: dict[str, float]
                       ) -> tuple[str | None, tuple[BoardRefinement, float, float, float, float] | None]:
    """A stated pixel sigma the residuals show too small (as calibrate.py's ``_least_squares``):
    where the fit's chi-square at the stated sigma (and the robot's noise, stated or estimated) is
    above its range, the sigma is estimated jointly with the robot's (variance components) and,
    where that is larger than the stated one, used for the error bars; returns the note saying so
    and that fit, or (None, None) where the stated sigma stands."""
    stated = b.ds.pixel_sigma
    dof = b.n_obs - int(b.free().sum())
    chi2 = 2.0 * ref.error
    if fit_test(chi2, dof) != "too_small":
        return None, None
    est = ref.estimate
    fit = _vce_fit(b, est, stated, rot, tra, True, estimate_robot, params, timings)
    if fit[1] <= stated:           # the pixels agree with it: the robot's (stated) noise is what is off
        return None, None
    how = (f"chi-square {chi2:.4g} with {dof} degrees of freedom, outside its "
           f"{100 * (1 - 2 * FIT_TEST_ALPHA):.1f} % range")
    return (f"pixel_sigma {stated:.3g} px is smaller than the residuals show ({fit[1]:.3g} px; {how}): the error "
            f"bars use {fit[1]:.3g} px"), fit


def reject_outliers(b: BoardCapture, start: BoardEstimate, sigma: float, rot: float, tra: float, params: Params,
            timings: dict[str, float]) -> tuple[BoardCapture, BoardEstimate, float, float, float, BoardRejection]:
    """The robust rounds (see the section's comment).  Returns the inlier board, an estimate to
    start the final fit from, the noise levels to start its variance components from, and what
    was set aside.

    Raises
    ------
    DegenerateMotionError
        Fewer than 3 stations remain.
    """
    ds = b.ds
    n = len(b.idx)
    keep_st = np.ones(n, dtype=bool)
    keep_c = tuple(np.ones(len(u), dtype=bool) for u in b.uv)
    pose_test = n >= MIN_STATIONS_FOR_POSE_TEST
    # 1. the robust fit, the levels from medians; from a least-squares fit (as calibrate.py: the
    # Cauchy loss is flat far out, and the start of a capture with a wrong pose can be pixels off
    # everywhere: LM would stop at once)
    ls = refine_board(b.problem(sigma, robot_covariance_white(b, rot, tra)), start, params, covariance=False)
    for k, v in ls.timings_s.items():
        timings[k] = timings.get(k, 0.0) + v
    est = replace(ls.estimate, w_T_m=None)
    if ds.pixel_sigma is None:
        b = replace(b, rel=robust_residual_scales(b, est))
    levels = robust = (sigma, rot, tra)
    t = None
    for _ in range(MAX_ROBUST_ROUNDS):
        s, r, u = levels
        prob = replace(b.problem(s, robot_covariance_white(b, r, u)), robust_k=CAUCHY_K, robust_pose_k=CAUCHY_K)
        ref = refine_board(prob, est, params, covariance=False)
        for k, v in ref.timings_s.items():
            timings[k] = timings.get(k, 0.0) + v
        t = _deleted_tests(b, keep_st, keep_c, ref.estimate, s, r, u)
        new = _robust_levels(t, s, r, u)
        est = replace(ref.estimate, w_T_m=None)
        done = all(abs(a - c) < ROUND_TOL * c for a, c in zip(new, robust))
        robust = new
        # the fits' levels: the stated ones where the dataset gives them (as calibrate.py's Cauchy
        # loss: a stated sigma too small only flattens the good corners' weights alike), else the
        # medians'
        levels = (sigma if ds.pixel_sigma is not None else max(new[0], MIN_SIGMA_PX),
                  rot if ds.robot_sigma is not None else new[1], tra if ds.robot_sigma is not None else new[2])
        if done:
            break
    tl = _test_levels(b, robust, sum(len(x) for x in b.uv), n)
    # 2. set aside what fails at the robust fit (corners first; a station losing most of them);
    # the pose test waits for the least-squares fit (the Cauchy loss has let the pose move)
    t = _deleted_tests(b, keep_st, keep_c, ref.estimate, *tl)
    keep_st, keep_c, flagged, _ = _masks(b, keep_st, t, pose_test=False)
    max_pose = int(SUSPICIOUS_STATIONS * n)
    spread = 0
    # 3. least squares on the rest, deleted-residual tests, until stable
    seen: set[bytes] = set()
    rounds = 0
    s_ls, r_ls, u_ls = levels          # where stated, the dataset's; else the medians' (a start)
    for rounds in range(1, MAX_REJECTION_ROUNDS + 1):
        if keep_st.sum() < 3:
            raise DegenerateMotionError(
                f"{ds.name}: after setting aside {len(flagged)} station(s) whose board data disagree "
                f"({', '.join(list(flagged)[:10])}) only {int(keep_st.sum())} remain; a board calibration needs "
                f"at least 3")
        key = keep_st.tobytes() + b"".join(c.tobytes() for c in keep_c)
        if key in seen:
            break
        seen.add(key)
        b_in = _subset(b, keep_st, keep_c)
        ref, s_ls, r_ls, u_ls, _ = _vce_fit(b_in, est, s_ls, r_ls, u_ls, ds.pixel_sigma is None,
                                            ds.robot_sigma is None, params, timings, tol=ROUND_TOL)
        est = ref.estimate
        t = _deleted_tests(b, keep_st, keep_c, ref.estimate, s_ls, r_ls, u_ls)
        robust = _robust_levels(t, s_ls, r_ls, u_ls)
        tl = _test_levels(b, robust, int(sum(c.sum() for c in keep_c)), int(keep_st.sum()))
        if any(abs(a - c) > 0.01 * c for a, c in zip(tl, (s_ls, r_ls, u_ls))):
            # the deleted residuals are those of a fit weighted as the test: refit at its levels
            # (an outlier station inflates the variance components, not the medians)
            ref_t = refine_board(b_in.problem(tl[0], robot_covariance_white(b_in, tl[1], tl[2])), est, params, covariance=False)
            t = _deleted_tests(b, keep_st, keep_c, ref_t.estimate, *tl)
        by_pose = sum(1 for w in flagged.values() if w.startswith("its pose"))
        keep_st, keep_c, why, spread = _masks(b, keep_st, t, pose_test and keep_st.sum() >= MIN_STATIONS_FOR_POSE_TEST,
                                              max_pose - by_pose)
        flagged.update(why)
    pos_out = {k for k in range(n) if not keep_st[k]}
    corners = {ds.stations[b.idx[k]].id: tuple(int(i) for i in b.ids[k][~keep_c[k]])
               for k in range(n) if k not in pos_out and (~keep_c[k]).any()}
    stations = {ds.stations[b.idx[k]].id: flagged.get(ds.stations[b.idx[k]].id, "its data disagree with the rest")
                for k in sorted(pos_out)}
    rej = BoardRejection(stations=stations, corners=corners, sigma_px=tl[0], robot=(tl[1], tl[2]), rounds=rounds,
                         pose_spread=spread)
    return _subset(b, keep_st, keep_c), est, s_ls, r_ls, u_ls, rej


def _short(items: list[str], k: int = 10) -> str:
    return ", ".join(items[:k]) + (f" and {len(items) - k} more" if len(items) > k else "")


def _rejection_notes(rej: BoardRejection, b: BoardCapture, poses_agree: bool = False) -> list[str]:
    """The summary's lines on what the robust rounds set aside.  ``poses_agree``: the final fit's
    test found the stations' poses in agreement with their corners (:func:`_robot_unseen`), so
    the rounds' many failed pose tests (at the medians' levels) are not reported as a
    disagreement the final fit does not see."""
    notes = []
    n = len(b.idx)
    n_corners = sum(len(u) for u in b.uv)
    if rej.stations:
        notes.append(f"rejected {len(rej.stations)} outlier station(s) (their board data disagree with the rest; "
                     f"pose test at {STATION_REJECT_PROBABILITY:g} false alarms per station): "
                     + "; ".join(f"{sid}: {why}" for sid, why in list(rej.stations.items())[:10]))
    if rej.corners:
        total = sum(len(c) for c in rej.corners.values())
        notes.append(f"rejected {total} outlier corner(s) in {len(rej.corners)} station(s) by the leave-one-out "
                     f"chi-square test ({CORNER_REJECT_PROBABILITY:g} false alarms per corner; pixel sigma "
                     f"{rej.sigma_px:.3g} px): "
                     + _short([f"{sid} ({', '.join(str(i) for i in ids[:8])}{' ...' if len(ids) > 8 else ''})"
                               for sid, ids in rej.corners.items()]))
        if total > SUSPICIOUS_CORNERS * n_corners:
            notes.append(f"{total} of {n_corners} corners ({100 * total / n_corners:.1f} %) disagree with the rest: "
                         f"check the detections (board size, square size, lens) before trusting the result")
    if rej.pose_spread and not poses_agree:
        notes.append(f"{rej.pose_spread} of {n} stations' poses disagree with their corners beyond the pixel noise "
                     f"and the robot noise the medians show (more than {100 * SUSPICIOUS_STATIONS:.0f} % of the "
                     f"stations, so none is rejected): the robot's pose error, or errors the corners of one image "
                     f"share, are larger than most stations show; the variance components carry them")
    if len(rej.stations) > SUSPICIOUS_STATIONS * n:
        notes.append(f"{len(rej.stations)} of {n} stations ({100 * len(rej.stations) / n:.0f} %) disagree with the "
                     f"rest: check the capture (poses, units, setup, the board's pose file layout)")
    return notes


def _flag(cal: Calibration, rej: BoardRejection) -> Calibration:
    """The result's stations with the rejected ones flagged ``outlier`` and the rejected corners
    named."""
    out = []
    for s in cal.stations:
        if s.id in rej.stations:
            out.append(StationResult(id=s.id, used=False, residual_px=None, outlier=True,
                                     note=f"rejected as an outlier station: {rej.stations[s.id]}"))
        elif s.id in rej.corners:
            ids = rej.corners[s.id]
            out.append(replace(s, rejected_corners=ids,
                               note=f"{len(ids)} corner(s) rejected as outliers: {', '.join(str(i) for i in ids)}"))
        else:
            out.append(s)
    return replace(cal, stations=tuple(out))


# --------------------------------------------------------------------------- observability
#
# As observability.py does for the fixed point: a capture that cannot determine the answer exits
# with code 3 naming what is missing and what to add; a weakly determined direction is a warning.
# Before solving, from the poses: the flange must rotate, about two non-parallel axes (else the
# hand-eye translation along the common axis is undetermined: Tsai & Lenz 1989).  A graph that is
# singular (Marginals fails) is named by its least-determined direction with the robot noise
# eliminated (:func:`_named_degeneracy`: the hand-eye first, then the camera, the lens and the
# board).  After solving, from the covariance: observability.weak_blocks' verdicts (undetermined:
# exit 3; weak: a warning), the lens included.  A lens extrapolated to the image corners is weak,
# not undetermined: the benchmark's checkerboards never reach the corners (the lens' 1 sigma there
# is 7-130 px, jointly over its coefficients, in 11 scenes of vs_opencv.py's first 22), yet every
# figure that depends on where the board was seen is determined.
def check_board_motions(b: BoardCapture) -> None:
    """From the poses alone: the stations must rotate, about two non-parallel axes.

    Raises
    ------
    DegenerateMotionError
        Naming the missing motion (and the common axis where there is one).
    """
    from .closed_form import MIN_AXIS_SPREAD, MIN_ROTATION_RAD, axis_spread
    from ..core.geometry import log_so3

    R = b.w_T_m[:, :3, :3]
    frame = "flange" if b.ds.setup is Setup.EYE_IN_HAND else "base"
    # every pair's relative rotation: the largest angle, and the axes' spread about the station
    # that sees the most rotation about it
    ang = np.array([[np.linalg.norm(log_so3(R[i].T @ R[j])) for j in range(len(R))] for i in range(len(R))])
    if ang.max() < MIN_ROTATION_RAD:
        raise DegenerateMotionError(
            f"{b.ds.name}: the {len(R)} stations' {frame} orientations differ by at most {np.degrees(ang.max()):.2g} deg: "
            f"a board calibration needs rotations (the hand-eye is not determined by translations alone); add "
            f"stations rotated by 20-40 deg about two non-parallel axes")
    ref = int(np.argmax(ang.sum(axis=1)))
    rot = ang[ref] >= MIN_ROTATION_RAD
    spread = axis_spread(R, ref, rot)
    if spread < MIN_AXIS_SPREAD:
        Q = np.einsum("ji,njk->nik", R[ref], R[rot])
        D = np.eye(3) - Q
        w, V = np.linalg.eigh(np.einsum("nji,njk->ik", D, D))
        a = V[:, 0] * np.sign(V[np.argmax(np.abs(V[:, 0])), 0])
        raise DegenerateMotionError(
            f"{b.ds.name}: the {int(rot.sum()) + 1} stations rotate about one axis only ({frame} axis "
            f"[{a[0]:+.3f}, {a[1]:+.3f}, {a[2]:+.3f}]): the hand-eye translation along it is not determined; add "
            f"stations rotated by 20-40 deg about an axis perpendicular to it (tilt the camera the other way)")


def _information(b: BoardCapture, est: BoardEstimate, sigma: float, rot: float | None = None, tra: float | None = None
                 ) -> tuple[tuple[str, ...], Array]:
    """The free parameters' names and information matrix (absolute units), the station poses as
    commanded (``rot`` None) or eliminated at the robot noise ``rot``, ``tra`` per axis."""
    free = b.free()
    names = tuple(n for n, f in zip(joint_layout(b.model.lens_names, board=True).names, free) if f)
    H = np.zeros((len(names), len(names)))
    S = robot_covariance_white(b, rot, tra) if rot is not None else None
    for i in range(len(b.idx)):
        Jb, Bp = board_jacobians(b.w_T_m[i], est.m_T_c, est.K, est.w_T_t, b.pts[i], b.model)
        A = Jb[:, :, free].reshape(-1, len(names))
        if S is None:
            H += A.T @ A / sigma**2
        else:
            Bf = Bp.reshape(-1, 6)
            H += A.T @ np.linalg.solve(sigma**2 * np.eye(len(A)) + Bf @ S[i] @ Bf.T, A)
    pi = b.prior_info()
    if pi is not None:
        H += pi
    return names, H


#: the information matrix (user units: deg, mm, px, 1e-3 of a coefficient) is singular below this
#: ratio of its smallest to its largest eigenvalue: rotations about one axis give 1e-19; the 20
#: rendered-image scenes of vs_opencv.py (0.02 px, the sharpest data here) at least 2.5e-12
SINGULAR_RATIO = 1e-15


def _check_information(b: BoardCapture, est: BoardEstimate, sigma: float) -> None:
    """At the start, before any fit: a singular information matrix (the poses as commanded) is
    named at once (LM on a singular graph runs to its cap, in every round)."""
    from ..core.unknowns import user_units

    names, H = _information(b, est, sigma)
    D = np.diag(user_units(names))
    w = np.linalg.eigvalsh(D @ H @ D)
    if not np.all(np.isfinite(w)) or w[0] <= SINGULAR_RATIO * w[-1]:
        raise _named_degeneracy(b, est, sigma, ROBOT_FLOOR[0], ROBOT_FLOOR[1])


def _named_degeneracy(b: BoardCapture, est: BoardEstimate, sigma: float, rot: float, tra: float) -> DegenerateMotionError:
    """A singular board graph: name what it does not determine and what to add.  The information of
    the free parameters with the station poses eliminated (each station's corners covariance
    ``sigma^2 I + B S B^T``, the robot noise ``S`` as fitted); the hand-eye first (its marginal's
    weakest direction, where beyond observability.UNDETERMINED), else the least-determined
    direction in user units (deg, mm, px)."""
    from types import SimpleNamespace

    from .observability import UNDETERMINED, pretty_name, explain, least_determined
    from ..core.unknowns import user_units

    names, H = _information(b, est, sigma, rot, tra)
    cov = np.linalg.pinv(H, rcond=1e-15)
    dom: list[tuple[str, float]] = []
    what = ""
    for blk, sl, scale, unit, limit in (("translation", slice(3, 6), 1e3, "mm", UNDETERMINED["translation_mm"]),
                                         ("rotation", slice(0, 3), np.degrees(1.0), "deg", UNDETERMINED["rotation_deg"])):
        w, V = np.linalg.eigh(cov[sl, sl])
        if np.sqrt(max(w[-1], 0.0)) * scale > limit or w[-1] <= 0:
            v = V[:, -1]
            dom = [(names[sl][k], float(v[k])) for k in np.argsort(-np.abs(v)) if abs(v[k]) > 0.45]
            what = " + ".join(pretty_name(nm) for nm, _ in dom)
            break
    if not what:
        what = least_determined(H, SimpleNamespace(names=names))  # type: ignore[arg-type]
        D = np.diag(user_units(names))
        v = np.linalg.eigh(D @ H @ D)[1][:, 0]
        dom = [(names[j], float(v[j])) for j in np.argsort(-np.abs(v))[:3] if abs(v[j]) > 0.3 and names[j] in _EXPLAINED]
    advice = explain(dom, b.ds.setup)[1][0] if dom else "add stations rotated by 20-40 deg about two non-parallel axes"
    return DegenerateMotionError(f"{b.ds.name}: the capture does not determine every unknown: the least-determined "
                                 f"direction is {what} (the information matrix is singular); "
                                 f"{advice.replace('the point', 'the board')}")


#: the parameters observability.explain has words for (the board pose's are not among them)
_EXPLAINED = ("rx", "ry", "rz", "tx", "ty", "tz", "fx", "fy", "skew", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def _judge_board(cal: Calibration, b: BoardCapture) -> Calibration:
    """Weak directions become warnings; an undetermined one (observability.weak_blocks) an error."""
    from .observability import weak_blocks

    notes = list(cal.notes)
    for d in weak_blocks(cal, b.ds.image_size):
        if d.undetermined:
            raise DegenerateMotionError(f"{b.ds.name}: the capture does not determine {d.description} "
                                        f"(1 sigma {d.sigma:.3g} {d.unit}). {d.advice.replace('the point', 'the board')}")
        if d.weak:
            msg = d.message().replace("the point", "the board")    # observability's words are the fixed point's
            log.warning("%s", msg)
            notes.append(msg)
    return replace(cal, notes=tuple(notes))

