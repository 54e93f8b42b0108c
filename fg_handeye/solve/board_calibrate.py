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

The stages live beside it: ``board_capture`` (the stations, the start, the motion checks),
``board_noise`` (the variance components, the smooth robot model, the sandwich covariance) and
``board_robust`` (the robust rounds and their notes); this module runs them and assembles the
result.
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from ..core import robot_error
from ..core.camera import Intrinsics, make_lens
from ..io.dataset import Dataset
from ..errors import DegenerateMotionError
from ..core.geometry import inv_T, log_se3
from .graph import BoardEstimate, BoardRefinement, Params, refine_board
from ..core.noise import fit_test
from ..io.result import Calibration, InitialEstimate, StationResult
from ..core.unknowns import joint_layout
from .board_capture import (BoardCapture, ROBOT_FLOOR, check_information, flange_map, named_degeneracy,
                            board_capture, board_start, check_board_motions, robot_covariance_white)
from .board_noise import (constant_transform, robot_cov_smooth, smooth_robot,
                          station_sigmas, vce_fit)
from .board_robust import (flag, rejection_notes, robot_unseen, understated_robot, understated_sigma,
                           reject_outliers)

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: fewer stations than this: the independent noise only (six hyperparameters need the data)
MIN_SMOOTH_STATIONS = 8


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
    check_information(b, start, sigma)
    rejection = None
    b_fit, est = b, start
    try:
        if robust:
            b_fit, est, sigma, rot, tra, rejection = reject_outliers(b, start, sigma, rot, tra, params, timings)
        fit_stations: list[tuple[float, float]] = []
        ref, sigma, rot, tra, r_pix = vce_fit(b_fit, est, sigma, rot, tra, estimate_sigma, estimate_robot, params,
                                               timings, stations=fit_stations)
        robot_raised = False
        if not estimate_robot:
            fitted_est = ref.estimate
            low = understated_robot(b_fit, fitted_est, sigma, rot, tra, estimate_sigma, params, timings)
            if low is not None:     # the stated robot noise is too small: the error bars use the data's
                notes.append(low[0])
                rot, tra = low[1]
                robot_raised = True
                ref, sigma, rot, tra, r_pix = vce_fit(b_fit, fitted_est, sigma, rot, tra, estimate_sigma, False,
                                                       params, timings, stations=fit_stations)
        understated = None
        if estimate_sigma:
            het = station_sigmas(b_fit, ref, fit_stations, sigma, rot, tra, estimate_robot, params, timings)
            if het is not None:
                b_fit, (ref, sigma, rot, tra, r_pix), het_note = het
                if het_note:
                    notes.append(het_note)
        else:
            understated, fit = understated_sigma(b_fit, ref, rot, tra, estimate_robot, params, timings)
            if understated is not None:   # the error bars and the rest use the residuals' sigma
                ref, sigma, rot, tra, r_pix = fit
                estimate_sigma = True
                notes.append(understated)
        est = ref.estimate
        unseen = robot_unseen(b_fit, est, sigma) if estimate_robot else None
        if unseen is not None:        # the poses agree with their corners: no robot noise to estimate
            ref, sigma, rot, tra, r_pix = vce_fit(b_fit, est, sigma, *ROBOT_FLOOR, estimate_sigma, False, params,
                                                   timings)
            est = ref.estimate
        smooth = None
        if estimate_robot and unseen is None and len(b_fit.idx) >= MIN_SMOOTH_STATIONS:
            try:
                smooth = smooth_robot(b_fit, est, sigma, estimate_sigma, params, timings)
                if smooth is not None:   # the joint estimate under the model, with the poses' covariance
                    ref_gls = refine_board(b_fit.problem(smooth[1], robot_cov_smooth(b_fit, smooth[0])), smooth[4],
                                           params, with_poses=True)
                    ref_c, cov_c = constant_transform(b_fit, ref_gls, smooth[1], smooth[0], params)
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
            # the corners' residuals as the joint fit leaves them (the robot's error accounted for):
            # at the reported poses they hold the robot's error too (KUKA capture 0.79 px, not 0.10)
            ref = replace(ref_c, residuals_px=ref_gls.residuals_px)
            rot, tra = model.total
    except (np.linalg.LinAlgError, DegenerateMotionError) as e:
        if isinstance(e, DegenerateMotionError) and "singular" not in str(e) and "positive definite" not in str(e):
            raise
        raise named_degeneracy(b_fit, est, sigma, rot, tra) from e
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
        M[p:, p:] = flange_map(b_fit)
        joint = M @ ref_gls.covariance_with_poses @ M.T * scale
        poses = ref_gls.estimate.w_T_m
        delta = (flange_map(b_fit) @ np.concatenate([log_se3(inv_T(b_fit.w_T_m[i]) @ poses[i])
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
                     "to every corner at the reported poses, the camera the error model's, so the smooth error's "
                     "mean over the capture goes into them: use them at the robot's reported poses); their error "
                     "bars include that mean's spread (a sandwich covariance under the smooth model)")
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
        notes.extend(rejection_notes(rejection, b, poses_agree=unseen is not None))
    cal = _assemble(b_fit, start, ref, cov, sigma, estimate_sigma, notes, timings, (rot, tra),
                    estimate_robot or robot_raised, robot_fit)
    cal = flag(cal, rejection) if rejection is not None else cal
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


def _judge_board(cal: Calibration, b: BoardCapture) -> Calibration:
    """Weak directions become warnings; an undetermined one (observability.weak_blocks) an error."""
    from .observability import weak_blocks

    notes = list(cal.notes)
    for d in weak_blocks(cal, b.ds.image_size):
        if d.undetermined:
            raise DegenerateMotionError(f"{b.ds.name}: the capture does not determine {d.description} "
                                        f"(1 sigma {d.sigma:.3g} {d.unit}). {d.advice}")
        if d.weak:    # a note: the caller (pipeline.calibrate) logs every note once
            notes.append(d.message())
    return replace(cal, notes=tuple(notes))

