"""A board capture: the used stations and their corners, the start (the camera from calibrateCamera
where none is given, PnP per station, Park's AX = XB), the robot's white pose covariance, and the
checks that the motions determine the calibration.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..core.camera import make_lens
from ..io.dataset import Dataset, Setup, moving_frame
from ..errors import DegenerateMotionError
from ..core.geometry import adjoint
from .graph import BoardEstimate, BoardProblem
from ..core.noise import pose_covariance, prior_information
from ..core.projection import CameraModel, board_jacobians, camera_model, lens_camera_model
from ..core.target import board_stations
from ..core.unknowns import joint_layout

log = logging.getLogger(__name__)

Array = NDArray[np.float64]


#: the smallest robot noise the estimate reports (below it: none seen) [rad, m]
ROBOT_FLOOR = (math.radians(1e-4), 1e-7)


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
    #: noise differs (blur, focus, distance; :func:`station_sigmas`); None = one sigma for all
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
        return BoardProblem(w_T_m=self.w_T_m, corners_uv=self.uv, corners_target=self.pts,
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
        model = lens_camera_model(lens)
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


def flange_map(b: BoardCapture) -> Array:
    """(6n, 6n) block-diagonal map from the ``w_T_m[i]`` tangents to the flange tangents (right
    perturbation of ``base_T_flange[i]``): the identity for eye-in-hand, ``-Ad(base_T_flange)^-1``
    for eye-to-hand (``inv(T Exp(xi)) = inv(T) Exp(-Ad_T xi)``)."""
    n = len(b.idx)
    M = np.eye(6 * n)
    if b.ds.setup is Setup.EYE_TO_HAND:
        for i, T in enumerate(b.ds.base_T_flange()[b.idx]):
            M[6 * i:6 * i + 6, 6 * i:6 * i + 6] = -np.linalg.inv(adjoint(T))
    return M


# --------------------------------------------------------------------------- observability
#
# As observability.py does for the fixed point: a capture that cannot determine the answer exits
# with code 3 naming what is missing and what to add; a weakly determined direction is a warning.
# Before solving, from the poses: the flange must rotate, about two non-parallel axes (else the
# hand-eye translation along the common axis is undetermined: Tsai & Lenz 1989).  A graph that is
# singular (Marginals fails) is named by its least-determined direction with the robot noise
# eliminated (:func:`named_degeneracy`: the hand-eye first, then the camera, the lens and the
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


def check_information(b: BoardCapture, est: BoardEstimate, sigma: float) -> None:
    """At the start, before any fit: a singular information matrix (the poses as commanded) is
    named at once (LM on a singular graph runs to its cap, in every round)."""
    from ..core.unknowns import user_units

    names, H = _information(b, est, sigma)
    D = np.diag(user_units(names))
    w = np.linalg.eigvalsh(D @ H @ D)
    if not np.all(np.isfinite(w)) or w[0] <= SINGULAR_RATIO * w[-1]:
        raise named_degeneracy(b, est, sigma, ROBOT_FLOOR[0], ROBOT_FLOOR[1])


#: the parameters observability.explain has words for (the board pose's are not among them)
_EXPLAINED = ("rx", "ry", "rz", "tx", "ty", "tz", "fx", "fy", "skew", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def named_degeneracy(b: BoardCapture, est: BoardEstimate, sigma: float, rot: float, tra: float) -> DegenerateMotionError:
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
    advice = explain(dom, b.ds.setup, "the board")[1][0] if dom else "add stations rotated by 20-40 deg about two non-parallel axes"
    return DegenerateMotionError(f"{b.ds.name}: the capture does not determine every unknown: the least-determined "
                                 f"direction is {what} (the information matrix is singular); "
                                 f"{advice}")
