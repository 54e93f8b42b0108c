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
joint prior on all poses in the graph, and predictions at other poses (:func:`reached_pose`,
``validate``) follow the stations' errors.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from . import robot_error
from .camera import Intrinsics, make_lens, project
from .dataset import Dataset, Setup, moving_frame
from .errors import DegenerateMotionError
from .geometry import adjoint, exp_se3, inv_T, log_se3
from .graph import BoardEstimate, BoardProblem, BoardRefinement, Params, refine_board
from .noise import chi2_quantile, fit_test, pose_covariance, prior_information
from .projection import CameraModel, board_jacobians, camera_model
from .result import Calibration, InitialEstimate, StationResult
from .target import board_stations
from .unknowns import joint_layout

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
class _Board:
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

    @property
    def n_obs(self) -> int:
        return 2 * sum(len(u) for u in self.uv)

    def free(self) -> NDArray[np.bool_]:
        """Over the board layout: which parameters are estimated."""
        return prior_information(joint_layout(self.model.lens_names, board=True), self.prior_sigma)[0]

    def prior_info(self) -> Array | None:
        """Information of the camera's prior on the :meth:`free` parameters, or None."""
        return prior_information(joint_layout(self.model.lens_names, board=True), self.prior_sigma)[1]

    def problem(self, sigma: float, cov_w_T_m: Array | None) -> BoardProblem:
        return BoardProblem(w_T_m=self.w_T_m, corners_uv=self.uv, corners_target=self.pts, corner_ids=self.ids,
                            pixel_sigma=sigma,
                            cov_w_T_m=cov_w_T_m, camera_prior=self.prior_mean, camera_prior_sigma=self.prior_sigma,
                            camera_model=self.model)


def _board(ds: Dataset) -> _Board:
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
    return _Board(ds=ds, idx=idx, reasons=reasons, w_T_m=w_T_m, uv=uv, pts=pts, ids=ids, model=model,
                  prior_mean=mean, prior_sigma=sig)


def _start(b: _Board) -> BoardEstimate:
    """Camera from calibrateCamera (or the dataset), PnP per station, Park's AX = XB."""
    from .vision import opencv_handeye as ocv   # OpenCV lives there

    cam = b.ds.camera
    if cam is None:
        camera = ocv.calibrate_camera(b.ds, b.idx)
    else:
        d = np.zeros(5)
        if cam.lens is not None and cam.lens.name == "plumb_bob":
            d = np.asarray(cam.lens.coefficients, float)
        camera = ocv.CameraModel(intrinsics=cam.intrinsics, distortion=d)
    inputs = ocv.opencv_inputs(b.ds, camera, idx=b.idx)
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


def _robot_cov(b: _Board, rot: float, tra: float) -> Array:
    return pose_covariance(b.ds.setup, b.ds.base_T_flange()[b.idx], rot, tra)


def _flange_map(b: _Board) -> Array:
    """(6n, 6n) block-diagonal map from the ``w_T_m[i]`` tangents to the flange tangents (right
    perturbation of ``base_T_flange[i]``): the identity for eye-in-hand, ``-Ad(base_T_flange)^-1``
    for eye-to-hand (``inv(T Exp(xi)) = inv(T) Exp(-Ad_T xi)``)."""
    n = len(b.idx)
    M = np.eye(6 * n)
    if b.ds.setup is Setup.EYE_TO_HAND:
        for i, T in enumerate(b.ds.base_T_flange()[b.idx]):
            M[6 * i:6 * i + 6, 6 * i:6 * i + 6] = -np.linalg.inv(adjoint(T))
    return M


def _robot_cov_smooth(b: _Board, model: robot_error.RobotErrorModel) -> Array:
    """(6n, 6n) joint covariance of the ``w_T_m[i]`` tangents under the smooth model."""
    S = model.covariance(b.ds.base_T_flange()[b.idx])
    Minv = np.linalg.inv(_flange_map(b))
    return Minv @ S @ Minv.T


def _pixel_poses(b: _Board, est: BoardEstimate, sigma: float, iterations: int = 6) -> tuple[Array, Array]:
    """(n, 4, 4) each station's ``w_T_m`` as its corners alone give it (hand-eye, camera and board
    at ``est``): Gauss-Newton on the pose only, from the refined (or reported) pose; and (n, 6, 6)
    its covariance from the corners' pixel noise ``sigma`` (tangent of ``w_T_m``)."""
    poses = np.array(est.w_T_m if est.w_T_m is not None else b.w_T_m, dtype=np.float64)
    cov = np.empty((len(poses), 6, 6))
    lens = b.model.lens(est.K)
    for i in range(len(poses)):
        for _ in range(iterations):
            _, Bp = board_jacobians(poses[i], est.m_T_c, est.K, est.w_T_t, b.pts[i], b.model)
            w_p = b.pts[i] @ est.w_T_t[:3, :3].T + est.w_T_t[:3, 3]
            c_T_w = inv_T(poses[i] @ est.m_T_c)
            uv = project(w_p @ c_T_w[:3, :3].T + c_T_w[:3, 3], est.K[:5], lens)
            step = np.linalg.lstsq(Bp.reshape(-1, 6), (b.uv[i] - uv).ravel(), rcond=None)[0]
            poses[i] = poses[i] @ exp_se3(step)
            if np.abs(step).max() < 1e-12:
                break
        Bf = Bp.reshape(-1, 6)
        cov[i] = sigma ** 2 * np.linalg.inv(Bf.T @ Bf)
    return poses, cov


def _pose_errors(b: _Board, est: BoardEstimate, sigma: float) -> tuple[Array, Array, Array]:
    """The stations' pose errors as their corners give them, ``d (n, 6)`` (flange tangent:
    reached = reported ``Exp(d)``), their design ``A (6n, 12)`` by the hand-eye and the board
    (right tangents): ``w_T_m = w_T_target target_T_camera camera_T_m``, so ``X Exp(xi)`` moves it
    by ``-Ad(X) xi`` and ``B Exp(beta)`` by ``Ad(w_T_m^-1 B) beta``; and the covariance (n, 6, 6)
    with which the corners measure each ``d_i``."""
    G, P = _pixel_poses(b, est, sigma)
    n = len(G)
    d = np.stack([log_se3(inv_T(b.w_T_m[i]) @ G[i]) for i in range(n)]).ravel()
    A = np.zeros((6 * n, 12))
    for i in range(n):
        A[6 * i:6 * i + 6, :6] = -adjoint(est.m_T_c)
        A[6 * i:6 * i + 6, 6:] = adjoint(inv_T(G[i]) @ est.w_T_t)
    M = _flange_map(b)
    Pf = np.stack([M[6 * i:6 * i + 6, 6 * i:6 * i + 6] @ P[i] @ M[6 * i:6 * i + 6, 6 * i:6 * i + 6].T
                   for i in range(n)])
    return (M @ d).reshape(n, 6), M @ A, Pf


def _smooth_robot(b: _Board, est: BoardEstimate, sigma: float, estimate_sigma: bool, params: Params,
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
    for _ in range(MAX_VCE_ROUNDS):
        S = _robot_cov_smooth(b, model)
        ref = refine_board(b.problem(sigma, S), est, params, covariance=False)
        for k, v in ref.timings_s.items():
            timings[k] = timings.get(k, 0.0) + v
        est = replace(ref.estimate, w_T_m=None)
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


def _components(b: _Board, ref: BoardRefinement, sigma: float, rot: float, tra: float,
                S_joint: Array | None = None) -> tuple[float, ...]:
    """Foerstner's variance components (pixel, robot rotation, robot translation) at a fit: each
    residual sum of squares over its redundancy, from the dense linearised system (poses, hand-eye,
    camera, board).  ``S_joint`` (6n, 6n): the poses' joint covariance (smooth robot error) instead
    of ``rot``, ``tra`` (then only the pixel component and its redundancy mean anything)."""
    est = ref.estimate
    n = len(b.idx)
    lay_free = b.free()
    rows_pix = []
    poses = est.w_T_m if est.w_T_m is not None else b.w_T_m
    for i in range(n):
        Jb, Bp = board_jacobians(poses[i], est.m_T_c, est.K, est.w_T_t, b.pts[i], b.model)
        rows_pix.append((i, Jb[:, :, lay_free].reshape(-1, int(lay_free.sum())), Bp.reshape(-1, 6)))
    p = int(lay_free.sum())
    N_obs = sum(r[1].shape[0] for r in rows_pix)
    A = np.zeros((N_obs + 6 * n, 6 * n + p))
    row = 0
    for i, Jg, Bp in rows_pix:
        A[row:row + len(Jg), 6 * i:6 * i + 6] = Bp
        A[row:row + len(Jg), 6 * n:] = Jg
        row += len(Jg)
    A[N_obs:, :6 * n] = np.eye(6 * n)
    # whiten: pixels by 1/sigma, pose rows by S^-1/2 (per station, or jointly)
    Aw = A.copy()
    Aw[:N_obs] *= 1.0 / sigma
    if S_joint is not None:
        Aw[N_obs:] = np.linalg.solve(np.linalg.cholesky(S_joint), A[N_obs:])
    else:
        S = _robot_cov(b, rot, tra)
        for i in range(n):
            Linv = np.linalg.inv(np.linalg.cholesky(S[i]))
            Aw[N_obs + 6 * i:N_obs + 6 * i + 6] = Linv @ A[N_obs + 6 * i:N_obs + 6 * i + 6]
    N = Aw.T @ Aw
    pi = b.prior_info()
    if pi is not None:
        N[6 * n:, 6 * n:] += pi
    Ninv = np.linalg.inv(N)
    h = np.einsum("ij,jk,ik->i", Aw, Ninv, Aw)
    r_pix = N_obs - h[:N_obs].sum()
    v_pix = np.concatenate([r.ravel() for r in ref.residuals_px])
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


def calibrate_board(ds: Dataset, params: Params = Params()) -> Calibration:
    """Calibrate from a board dataset (stations with ``corners``).

    Raises
    ------
    DegenerateMotionError
        Fewer than 3 stations with a usable board, or a capture that does not determine the answer.
    """
    b = _board(ds)
    if len(b.idx) < 3:
        raise DegenerateMotionError(f"{ds.name}: {len(b.idx)} stations with 4 or more board corners; a board "
                                    f"calibration needs at least 3 (with rotations about two axes)")
    start = _start(b)
    notes: list[str] = []
    timings = {"lm": 0.0, "covariance": 0.0}
    rs = ds.robot_sigma
    estimate_robot = rs is None
    rot, tra = (rs.rotation_rad, rs.translation_m) if rs is not None else (math.radians(0.05), 0.5e-3)
    sigma = ds.pixel_sigma if ds.pixel_sigma is not None else 1.0
    estimate_sigma = ds.pixel_sigma is None
    est = start
    ref = None
    for _ in range(MAX_VCE_ROUNDS):
        ref = refine_board(b.problem(sigma, _robot_cov(b, rot, tra)), est, params)
        for k, v in ref.timings_s.items():
            timings[k] = timings.get(k, 0.0) + v
        est = replace(ref.estimate, w_T_m=None)
        s_new, rot_new, tra_new, r_pix = _components(b, ref, sigma, rot, tra)
        if not estimate_sigma:
            s_new = sigma
        if not estimate_robot:
            rot_new, tra_new = rot, tra
        done = (abs(s_new - sigma) < VCE_TOL * sigma and abs(rot_new - rot) < VCE_TOL * rot
                and abs(tra_new - tra) < VCE_TOL * tra)
        sigma, rot, tra = s_new, rot_new, tra_new
        if done or not (estimate_sigma or estimate_robot):
            break
    smooth = None
    if estimate_robot and len(b.idx) >= MIN_SMOOTH_STATIONS:
        try:
            smooth = _smooth_robot(b, est, sigma, estimate_sigma, params, timings)
        except (np.linalg.LinAlgError, DegenerateMotionError) as e:
            log.warning("the smooth robot error model failed (%s): independent robot noise only", e)
            notes.append("the smooth robot error model could not be fitted (a singular covariance): the robot's "
                         "noise is modelled as independent per station")
    robot_fit = None
    if smooth is None:
        ref = refine_board(b.problem(sigma, _robot_cov(b, rot, tra)), est, params)
    else:
        model, sigma, lr, r_pix, est = smooth
        ref = refine_board(b.problem(sigma, _robot_cov_smooth(b, model)), est, params, with_poses=True)
        rot, tra = model.total
    nu = max(r_pix, 2.5)
    cov = ref.covariance * (nu / (nu - 2)) if estimate_sigma else ref.covariance
    if smooth is not None:
        p = cov.shape[0]
        M = np.eye(ref.covariance_with_poses.shape[0])
        M[p:, p:] = _flange_map(b)
        joint = M @ ref.covariance_with_poses @ M.T * ((nu / (nu - 2)) if estimate_sigma else 1.0)
        poses = ref.estimate.w_T_m
        delta = (_flange_map(b) @ np.concatenate([log_se3(inv_T(b.w_T_m[i]) @ poses[i])
                                                   for i in range(len(poses))])).reshape(-1, 6)
        robot_fit = robot_error.RobotErrorFit(model=model, base_T_flange=b.ds.base_T_flange()[b.idx], delta=delta,
                                              joint_covariance=joint)
        notes.append(f"robot_sigma not given: the stations' pose errors are smooth over poses (likelihood ratio "
                     f"{lr:.1f} against independent noise; the robot errs alike at nearby poses, as a kinematic "
                     f"model's errors do): {model.describe()}; predictions at other poses follow the stations' errors")
    if ds.pixel_sigma is not None:
        verdict = fit_test(2.0 * ref.error, b.n_obs - int(b.free().sum()) + (0 if estimate_robot else 0))
        if verdict != "ok":
            notes.append(f"the board fit's chi-square {2 * ref.error:.4g} is outside its range for pixel_sigma "
                         f"{ds.pixel_sigma:.3g} px ({verdict.replace('_', ' ')}): the pixel noise or the robot's may be "
                         f"misstated")
    if estimate_robot and smooth is None:
        notes.append(f"robot_sigma not given: estimated from the data (variance components: the corners of one image "
                     f"share their station's pose error): rotation {math.degrees(rot):.3g} deg, translation "
                     f"{tra * 1e3:.3g} mm per axis")
    if estimate_sigma:
        notes.append(f"pixel_sigma not given: estimated {sigma:.3f} px from the residuals ({nu:.1f} degrees of "
                     f"freedom) beside the robot's noise")
    if not ref.converged:
        notes.append(f"the refinement stopped at its cap of {params.max_iterations} Levenberg-Marquardt iterations")
    return _assemble(b, start, ref, cov, sigma, estimate_sigma, notes, timings, (rot, tra), estimate_robot,
                     robot_fit)


def _assemble(b: _Board, start: BoardEstimate, ref: BoardRefinement, cov: Array, sigma: float, estimated: bool,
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


def reached_pose(cal: Calibration, base_T_flange: Array) -> Array:
    """Where the robot is expected to be when it reports ``base_T_flange`` (4, 4): the reported pose
    corrected by the smooth robot error the calibration found at its stations (``cal.robot_error``),
    or the reported pose where it found none."""
    if cal.robot_error is None:
        return np.asarray(base_T_flange, dtype=np.float64)
    delta, _, _ = cal.robot_error.predict(np.asarray(base_T_flange, dtype=np.float64)[None])
    return base_T_flange @ exp_se3(delta[0])


def bound_at(ds: Dataset, m_T_camera: Array, K5: Array, lens_coefficients: Array, w_T_target: Array,
             pixel_sigma: float, params: Params = Params()) -> Array:
    """The Cramer-Rao bound of a board capture at given (true) values: the graph's covariance,
    linearised there, of the model the calibration estimates (board layout: hand-eye 6, camera,
    target 6), with the pixel sigma given and the robot's poses exact."""
    b = _board(ds)
    K = b.model.vector(np.asarray(K5, float), make_lens("plumb_bob", lens_coefficients))
    est = BoardEstimate(m_T_c=m_T_camera, K=K, w_T_t=w_T_target)
    from .graph import board_covariance_at

    return board_covariance_at(b.problem(pixel_sigma, None), est)
