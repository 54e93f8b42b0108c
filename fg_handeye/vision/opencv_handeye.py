"""Datasets <-> OpenCV's hand-eye call conventions, and OpenCV's seven methods as baselines.

OpenCV's names, translated here and nowhere else (STYLE.md section 1):

- ``R_gripper2base, t_gripper2base`` = ``base_T_flange`` (the gripper's pose in the base);
- ``R_target2cam, t_target2cam`` = ``camera_T_target`` (what ``solvePnP`` returns);
- ``R_cam2gripper, t_cam2gripper`` = ``flange_T_camera`` (``calibrateHandEye``'s answer);
- ``calibrateRobotWorldHandEye(R_world2cam, t_world2cam, R_base2gripper, t_base2gripper)``
  solves ``camera_T_world @ world_T_base = camera_T_gripper @ gripper_T_base`` and returns
  ``(R_base2world, t_base2world, R_gripper2cam, t_gripper2cam)``: with the board as OpenCV's
  "world", ``world2cam`` = ``camera_T_target``, ``base2gripper`` = ``flange_T_base``, and the
  answers are ``target_T_base`` and ``camera_T_flange``.

Eye-to-hand (camera fixed in the base, board on the flange): OpenCV's documented trick is to
pass the inverted robot poses (``flange_T_base`` as "gripper2base"); ``calibrateHandEye`` then
returns ``base_T_camera``.  Both are the moving frame of METHOD.md: ``w_T_m[i]`` is
``base_T_flange[i]`` (eye-in-hand) or ``flange_T_base[i]`` (eye-to-hand), the hand-eye
``m_T_camera`` is ``flange_T_camera`` or ``base_T_camera``, the board ``w_T_target`` is
``base_T_target`` or ``flange_T_target``; with ``camera_T_target[i]`` from PnP,

.. math:: w\\_T\\_target = w\\_T\\_m_i \\; m\\_T\\_camera \\; camera\\_T\\_target_i \\quad \\forall i.

:func:`opencv_methods` runs the whole baseline a user runs today: intrinsics and lens from
``cv2.calibrateCamera`` on the corners (unless a camera is given), per-station ``cv2.solvePnP``,
then ``calibrateHandEye`` (TSAI, PARK, HORAUD, ANDREFF, DANIILIDIS; the board pose is then the
mean over stations of the equation above) and ``calibrateRobotWorldHandEye`` (SHAH, LI; which
return the board pose themselves).

References: Tsai & Lenz 1989 doi:10.1109/70.34770; Park & Martin 1994 doi:10.1109/70.326576;
Horaud & Dornaika 1995 doi:10.1177/027836499501400301; Andreff et al. 1999
doi:10.1109/IM.1999.805374; Daniilidis 1999 doi:10.1177/02783649922066213; Shah 2013
doi:10.1115/1.4024473; Li et al. 2010 doi:10.5772/9706.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..io.dataset import Dataset, Intrinsics, Setup, Station, moving_frame
from ..errors import DegenerateMotionError, InvalidInputError
from ..core.geometry import inv_T, log_so3, make_T, project_to_so3
from ..core.target import Target, board_stations

Array = NDArray[np.float64]
log = logging.getLogger(__name__)

HAND_EYE_METHODS = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")
ROBOT_WORLD_METHODS = ("SHAH", "LI")
METHODS = HAND_EYE_METHODS + ROBOT_WORLD_METHODS
#: fewest stations for the baselines: calibrateHandEye needs 2 relative motions (3 stations)
MIN_STATIONS = 3


@dataclass(frozen=True, kw_only=True)
class CameraModel:
    """Intrinsics (no skew: OpenCV's model) and a plumb_bob lens ``[k1, k2, p1, p2, k3]``."""

    intrinsics: Intrinsics
    distortion: Array = field(default_factory=lambda: np.zeros(5))
    rms_px: float | None = None   # calibrateCamera's reprojection RMS, where it came from there

    def K(self) -> Array:
        return self.intrinsics.K()


@dataclass(frozen=True, kw_only=True)
class OpenCVInputs:
    """What the OpenCV methods are called with, for the stations that have a board pose."""

    setup: Setup
    station_ids: tuple[str, ...]
    base_T_flange: Array          # (n, 4, 4)
    camera_T_target: Array        # (n, 4, 4) from solvePnP
    camera: CameraModel
    skipped: dict[str, str]       # station id -> why it is not used

    @property
    def w_T_m(self) -> Array:
        """The moving frame: ``base_T_flange`` (eye-in-hand) or ``flange_T_base`` (eye-to-hand)."""
        return moving_frame(self.setup, self.base_T_flange)

    def hand_eye_args(self) -> dict[str, list[Array]]:
        """Keyword arguments of ``cv2.calibrateHandEye`` (eye-to-hand: robot poses inverted)."""
        R_g2b, t_g2b = poses_to_opencv(self.w_T_m)
        R_t2c, t_t2c = poses_to_opencv(self.camera_T_target)
        return {"R_gripper2base": R_g2b, "t_gripper2base": t_g2b, "R_target2cam": R_t2c, "t_target2cam": t_t2c}

    def robot_world_args(self) -> dict[str, list[Array]]:
        """Keyword arguments of ``cv2.calibrateRobotWorldHandEye`` (the board is OpenCV's "world")."""
        R_w2c, t_w2c = poses_to_opencv(self.camera_T_target)
        R_b2g, t_b2g = poses_to_opencv(inv_T(self.w_T_m))
        return {"R_world2cam": R_w2c, "t_world2cam": t_w2c, "R_base2gripper": R_b2g, "t_base2gripper": t_b2g}


@dataclass(frozen=True, kw_only=True)
class OpenCVResult:
    """One OpenCV method's answer, in the project's frames."""

    method: str
    setup: Setup
    m_T_camera: Array             # flange_T_camera (eye-in-hand) | base_T_camera (eye-to-hand)
    w_T_target: Array             # base_T_target (eye-in-hand) | flange_T_target (eye-to-hand)


@dataclass(frozen=True, kw_only=True)
class OpenCVRun:
    """The baseline on one dataset: its inputs and every method's result, by method name."""

    inputs: OpenCVInputs
    results: dict[str, OpenCVResult]


# --------------------------------------------------------------------------- conventions


def poses_to_opencv(a_T_b: Array) -> tuple[list[Array], list[Array]]:
    """Lists of ``R`` (3, 3) and ``t`` (3, 1) of poses (n, 4, 4): OpenCV's ``R_b2a, t_b2a``."""
    a_T_b = np.asarray(a_T_b, dtype=np.float64)
    return [T[:3, :3].copy() for T in a_T_b], [T[:3, 3].reshape(3, 1).copy() for T in a_T_b]


def poses_from_opencv(R: list[Any], t: list[Any]) -> Array:
    """Poses (n, 4, 4) from OpenCV's lists ``R_b2a`` (3x3 matrices or Rodrigues vectors) and ``t_b2a``."""
    import cv2

    if len(R) != len(t):
        raise InvalidInputError(f"OpenCV poses: {len(R)} rotations but {len(t)} translations")
    out = []
    for k, (r, v) in enumerate(zip(R, t)):
        r = np.asarray(r, dtype=np.float64)
        if r.size == 3:
            r = cv2.Rodrigues(r.reshape(3, 1))[0]
        if r.shape != (3, 3) or np.asarray(v).size != 3:
            raise InvalidInputError(f"OpenCV poses: item {k}: expected a 3x3 rotation (or a Rodrigues vector) "
                                    f"and a 3-vector, got shapes {r.shape} and {np.asarray(v).shape}")
        out.append(make_T(r, np.asarray(v, dtype=np.float64).reshape(3)))
    return np.stack(out) if out else np.zeros((0, 4, 4))


def robot_to_opencv(base_T_flange: Array, setup: Setup | str) -> tuple[list[Array], list[Array]]:
    """``R_gripper2base, t_gripper2base`` for ``calibrateHandEye``: ``base_T_flange`` as it is
    (eye-in-hand) or inverted (eye-to-hand, OpenCV's documented trick)."""
    return poses_to_opencv(moving_frame(Setup(setup), np.asarray(base_T_flange, float)))


def robot_from_opencv(R_gripper2base: list[Any], t_gripper2base: list[Any], setup: Setup | str) -> Array:
    """``base_T_flange`` (n, 4, 4) from what :func:`robot_to_opencv` gives (the inverse of it)."""
    return moving_frame(Setup(setup), poses_from_opencv(R_gripper2base, t_gripper2base))


def dataset_from_opencv(R_gripper2base: list[Any], t_gripper2base: list[Any], *, setup: Setup | str,
                        image_size: tuple[int, int], target: Target, image_points: list[Any],
                        ids: list[Any] | None = None, station_ids: list[str] | None = None,
                        inverted: bool = False, pixel_sigma: float | None = None) -> Dataset:
    """A board dataset from OpenCV-style lists (what a user of ``calibrateHandEye`` has at hand).

    Parameters
    ----------
    R_gripper2base, t_gripper2base : lists
        The robot poses, ``base_T_flange``; with ``inverted`` they are the eye-to-hand trick's
        inverted poses (as given to ``calibrateHandEye``) and are inverted back here.
    image_points : list of arrays, shape (k, 2) or (k, 1, 2)
        Per station, the board's corners in pixels (as ``findChessboardCorners`` gives them).
    ids : list of arrays, shape (k,), optional
        Per station, the corner ids (ChArUco); default ``0 .. k-1`` (a whole checkerboard).
    """
    setup = Setup(setup)
    base_T_flange = poses_from_opencv(R_gripper2base, t_gripper2base)
    if inverted:
        base_T_flange = inv_T(base_T_flange)
    n = len(base_T_flange)
    if len(image_points) != n or (ids is not None and len(ids) != n):
        raise InvalidInputError(f"OpenCV inputs: {n} robot poses but {len(image_points)} image point sets"
                                + ("" if ids is None else f" and {len(ids)} id sets"))
    names = station_ids or [f"s{i:03d}" for i in range(n)]
    from ..core.target import check_corners

    stations = []
    for i in range(n):
        uv = np.asarray(image_points[i], dtype=np.float64).reshape(-1, 2)
        k = np.arange(len(uv)) if ids is None else np.asarray(ids[i], dtype=np.float64).reshape(-1)
        corners = check_corners(target, np.column_stack([k, uv]), names[i]) if len(uv) else None
        stations.append(Station(id=str(names[i]), base_T_flange=base_T_flange[i], corners=corners))
    return Dataset(setup=setup, image_size=(int(image_size[0]), int(image_size[1])), stations=tuple(stations),
                   target=target, pixel_sigma=pixel_sigma)


# --------------------------------------------------------------------------- baseline


def _object_image(ds: Dataset, idx: list[int]) -> tuple[list[Array], list[Array]]:
    obj, img = [], []
    for i in idx:
        c = ds.stations[i].corners
        obj.append(ds.target.points_target(c[:, 0].astype(int)).astype(np.float32))
        img.append(c[:, 1:3].astype(np.float32).reshape(-1, 1, 2))
    return obj, img


def calibrate_camera(ds: Dataset, idx: list[int] | None = None, *, fix_k3: bool = True,
                     zero_tangent: bool = False) -> CameraModel:
    """Intrinsics and plumb_bob lens from ``cv2.calibrateCamera`` on the stations' corners.

    ``fix_k3`` (default) holds k3 at 0, as most users do for ordinary lenses (it is poorly
    determined and the simulator's lenses have none); ``zero_tangent`` holds p1 = p2 = 0
    (MATLAB's default model).  Raises DegenerateMotionError with
    fewer than 3 usable stations.
    """
    import cv2

    if idx is None:
        idx, _ = board_stations(ds.stations, ds.target)
    if len(idx) < MIN_STATIONS:
        raise DegenerateMotionError(f"{ds.name}: {len(idx)} stations with board corners; the camera "
                                    f"calibration needs at least {MIN_STATIONS}")
    obj, img = _object_image(ds, idx)
    flags = (cv2.CALIB_FIX_K3 if fix_k3 else 0) | (cv2.CALIB_ZERO_TANGENT_DIST if zero_tangent else 0)
    try:
        rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, tuple(ds.image_size), None, None, flags=flags)
    except cv2.error as e:
        raise DegenerateMotionError(f"{ds.name}: cv2.calibrateCamera failed on the corners of {len(idx)} "
                                    f"stations: {str(e).strip().splitlines()[-1]}") from None
    d = np.zeros(5)
    d[:min(5, dist.size)] = dist.reshape(-1)[:5]
    return CameraModel(intrinsics=Intrinsics.from_K(K), distortion=d, rms_px=float(rms))


def solve_pnp(corners: Array, target: Target, camera: CameraModel, station: str | None = None) -> Array:
    """``camera_T_target`` of one station (``cv2.solvePnP``: IPPE for a planar board, else
    iterative, then Levenberg-Marquardt refinement)."""
    import cv2

    obj = np.ascontiguousarray(target.points_target(corners[:, 0].astype(int)))
    img = np.ascontiguousarray(corners[:, 1:3]).reshape(-1, 1, 2)
    planar = np.ptp(obj[:, 2]) == 0
    method = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_ITERATIVE
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K(), camera.distortion, flags=method)
        if ok:
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.K(), camera.distortion, rvec, tvec)
    except cv2.error as e:
        raise DegenerateMotionError(f"{'' if station is None else f'station {station}: '}cv2.solvePnP failed on "
                                    f"{len(obj)} corners: "
                                    f"{str(e).strip().splitlines()[-1]}") from None
    if not ok:
        raise DegenerateMotionError(f"{'' if station is None else f'station {station}: '}cv2.solvePnP found no "
                                    f"board pose from {len(obj)} corners")
    return make_T(cv2.Rodrigues(rvec)[0], tvec.reshape(3))


def opencv_inputs(ds: Dataset, camera: CameraModel | None = None, *, idx: list[int] | None = None) -> OpenCVInputs:
    """Camera (given, or from :func:`calibrate_camera`) and per-station PnP of a board dataset.

    ``idx`` restricts to those stations (leave-one-out); default all usable ones.  Stations
    with fewer than 4 corners are skipped and named in ``skipped`` (and logged).
    """
    if ds.target is None or ds.target.type not in ("checkerboard", "charuco", "points"):
        raise InvalidInputError(f"{ds.name}: field target: missing; the OpenCV methods need a board")
    usable, skipped = board_stations(ds.stations, ds.target)
    if idx is not None:
        usable = [i for i in usable if i in set(idx)]
    for sid, why in skipped.items():
        log.warning("skipped station %s: %s", sid, why)
    if len(usable) < MIN_STATIONS:
        raise DegenerateMotionError(f"{ds.name}: {len(usable)} stations with a board pose (the board was "
                                    f"found in too few images); hand-eye calibration needs at least "
                                    f"{MIN_STATIONS} (and rotations about two axes)")
    camera = camera if camera is not None else calibrate_camera(ds, usable)
    T = np.stack([solve_pnp(ds.stations[i].corners, ds.target, camera, ds.stations[i].id) for i in usable])
    return OpenCVInputs(setup=ds.setup, station_ids=tuple(ds.stations[i].id for i in usable),
                        base_T_flange=np.stack([ds.stations[i].base_T_flange for i in usable]),
                        camera_T_target=T, camera=camera, skipped=skipped)


def mean_pose(a_T_b: Array) -> Array:
    """Chordal mean of poses (n, 4, 4): the rotation nearest the mean matrix, the mean translation."""
    a_T_b = np.asarray(a_T_b, dtype=np.float64)
    return make_T(project_to_so3(a_T_b[:, :3, :3].mean(axis=0)), a_T_b[:, :3, 3].mean(axis=0))


def pose_spread(a_T_b: Array) -> tuple[float, float]:
    """RMS rotation (deg) and translation (mm) of poses (n, 4, 4) about their :func:`mean_pose`."""
    mean = mean_pose(a_T_b)
    rot = [np.linalg.norm(log_so3(mean[:3, :3].T @ T[:3, :3])) for T in a_T_b]
    tra = np.linalg.norm(a_T_b[:, :3, 3] - mean[:3, 3], axis=1)
    return float(np.degrees(np.sqrt(np.mean(np.square(rot))))), float(1e3 * np.sqrt(np.mean(tra ** 2)))


def target_in_world(inputs: OpenCVInputs, m_T_camera: Array) -> Array:
    """Per station ``w_T_target[i] = w_T_m[i] @ m_T_camera @ camera_T_target[i]`` (n, 4, 4)."""
    return inputs.w_T_m @ m_T_camera @ inputs.camera_T_target


def run_method(inputs: OpenCVInputs, method: str) -> OpenCVResult:
    """One OpenCV method on prepared inputs."""
    import cv2

    method = method.upper()
    if method in HAND_EYE_METHODS:
        R, t = cv2.calibrateHandEye(**inputs.hand_eye_args(), method=getattr(cv2, f"CALIB_HAND_EYE_{method}"))
        m_T_camera = make_T(project_to_so3(R), np.asarray(t).reshape(3))  # cam2gripper
        w_T_target = mean_pose(target_in_world(inputs, m_T_camera))
    elif method in ROBOT_WORLD_METHODS:
        R_b2w, t_b2w, R_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(
            **inputs.robot_world_args(), method=getattr(cv2, f"CALIB_ROBOT_WORLD_HAND_EYE_{method}"))
        target_T_w = make_T(project_to_so3(R_b2w), np.asarray(t_b2w).reshape(3))      # base2world
        camera_T_m = make_T(project_to_so3(R_g2c), np.asarray(t_g2c).reshape(3))      # gripper2cam
        m_T_camera, w_T_target = inv_T(camera_T_m), inv_T(target_T_w)
    else:
        raise InvalidInputError(f"OpenCV method: expected one of {', '.join(METHODS)}, got {method!r}")
    if not (np.isfinite(m_T_camera).all() and np.isfinite(w_T_target).all()):
        raise DegenerateMotionError(f"OpenCV {method}: no finite solution (degenerate motions?)")
    return OpenCVResult(method=method, setup=inputs.setup, m_T_camera=m_T_camera, w_T_target=w_T_target)


def opencv_methods(ds: Dataset, camera: CameraModel | None = None, *, methods: tuple[str, ...] = METHODS,
                   idx: list[int] | None = None) -> OpenCVRun:
    """All (or the given) OpenCV methods on a board dataset: see the module docstring."""
    inputs = opencv_inputs(ds, camera, idx=idx)
    return OpenCVRun(inputs=inputs, results={m.upper(): run_method(inputs, m) for m in methods})


def predict_corners(station: Station, target: Target, setup: Setup, m_T_camera: Array, w_T_target: Array,
                    camera: CameraModel) -> Array:
    """Where the station's camera sees its corners (k, 2) [px], given the hand-eye and board pose:
    ``camera_T_target = inv(w_T_m @ m_T_camera) @ w_T_target`` through ``cv2.projectPoints``."""
    import cv2

    w_T_m = moving_frame(setup, station.base_T_flange)
    c_T_t = inv_T(w_T_m @ m_T_camera) @ w_T_target
    obj = target.points_target(station.corners[:, 0].astype(int))
    uv, _ = cv2.projectPoints(obj, cv2.Rodrigues(c_T_t[:3, :3])[0], c_T_t[:3, 3], camera.K(), camera.distortion)
    return uv.reshape(-1, 2)


__all__ = ["CameraModel", "OpenCVInputs", "OpenCVResult", "OpenCVRun", "METHODS", "HAND_EYE_METHODS",
           "ROBOT_WORLD_METHODS", "poses_to_opencv", "poses_from_opencv", "robot_to_opencv", "robot_from_opencv",
           "dataset_from_opencv", "calibrate_camera", "solve_pnp", "opencv_inputs", "opencv_methods", "run_method",
           "mean_pose", "pose_spread", "target_in_world", "predict_corners"]
