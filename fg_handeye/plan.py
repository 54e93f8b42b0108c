r"""Planning the capture: which flange poses to command, and the accuracy they will give.

From what a user knows before calibrating (the request of ``shared/spec/plan-v1.md``: rough
intrinsics, a rough hand-eye guess, a start pose with the point's pixel and distance there, the
workspace, a margin, the noise), :func:`plan` chooses the stations and predicts their accuracy:

1. the guessed point: the start pixel back-projected to the start distance through the guess;
2. a candidate pool (:func:`candidate_pool`): pure translations at the start orientation (the
   closed form's reference) and rotations within the tilt, each placing the point at a random
   pixel and distance; a candidate is kept where the flange is in the box and the point is in
   front and inside the image by the margin *robustly*: the margin is widened by the worst-case
   pixel shift, to first order, of a hand-eye guess off by :data:`ROUGH_ROTATION_RAD` /
   :data:`ROUGH_TRANSLATION_M`, a focal length off by :data:`ROUGH_FOCAL` and a start distance
   off by :data:`ROUGH_DISTANCE` (times :data:`SAFETY`), and the extreme single perturbations are
   checked exactly as well;
3. selection (:func:`select`): the per-station information ``A_i^T A_i`` of the factor graph
   ``calibrate`` builds (pixel noise, robot noise marginalised into it, intrinsics prior),
   linearised at the guess; greedy, then a Fedorov-style exchange, minimising
   :math:`\mathrm{tr}(C_{tt}) + d_0^2\,\mathrm{tr}(C_{rr})` of the marginal hand-eye covariance
   (A-optimal: the RMS displacement, at the working distance ``d_0``, that the hand-eye error
   causes), while keeping what the closed form needs (:data:`MIN_PLAN_TRANSLATIONS` translations,
   :data:`MIN_PLAN_ROTATIONS` rotations; checked with ``closed_form.check_motions``);
4. the order (:func:`order_path`): nearest neighbour from the start, then 2-opt, on the pose
   distance ``|dt| + PATH_M_PER_RAD * angle``;
5. the prediction (:func:`predict_capture`): ``graph.covariance_at`` of the planned capture at
   the guess: the Cramer-Rao bound if the guess were the truth.

Lens: a request may give ``camera.distortion``; it is validated and written to the plan, but the
prediction is that of the pinhole model (the factor graph has no lens yet).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from . import files
from .calibrate import robot_covariance
from .closed_form import MIN_ROTATION_RAD, MIN_ROTATIONS, MIN_TRANSLATIONS, check_motions, classify_motions
from .dataset import (MAX_REACH_M, CameraPrior, Dataset, Intrinsics, RobotSigma, Setup, Station, _choice, _Ctx, _mapping,
                      _number, _vector, dataset_to_document, moving_frame, parse_dataset)
from .errors import DegenerateMotionError, InvalidInputError
from .geometry import QUAT_NORM_TOL, exp_se3, exp_so3, exp_so3_many, inv_T, log_so3, make_T, matrix_to_quat_xyzw, project_point, quat_xyzw_to_matrix
from .observability import jacobian
from .result import JOINT_ORDER, Calibration

Array = NDArray[np.float64]

REQUEST_VERSION = 1
PREDICTION_VERSION = 1

#: how rough the guess may be (issue 12): the plan keeps the point in view with the hand-eye
#: rotation off by 10 deg, its translation by 2 cm, the focal length by 10 % and the start
#: distance by 10 %
ROUGH_ROTATION_RAD = math.radians(10.0)
ROUGH_TRANSLATION_M = 0.02
ROUGH_FOCAL = 0.10
ROUGH_DISTANCE = 0.10
#: the first-order worst-case pixel shift is inflated by this for the higher-order terms: with
#: 1.25, 3 of 24,000 (planned station, truth) pairs with all four roughnesses at full size lost
#: the margin by up to 9 px; with 1.4, none (benchmarks/plan.py measures it)
SAFETY = 1.4
#: the point must stay at least this fraction of the start distance in front of every camera
MIN_DEPTH_FRACTION = 0.25
#: candidates place the point at these multiples of the start distance
DISTANCE_RANGE = (0.6, 1.4)
#: rotation candidates turn the flange by at least this (the closed form counts >= 0.5 deg)
MIN_TILT_RAD = math.radians(5.0)
#: candidate pool: translations and rotations kept (drawn until found, or MAX_DRAWS_FACTOR x)
POOL_TRANSLATIONS = 1000
POOL_ROTATIONS = 3000
MAX_DRAWS_FACTOR = 12
#: a plan keeps one more of each motion than the closed form's minimum, so that one lost
#: station does not leave the capture undetermined
MIN_PLAN_TRANSLATIONS = MIN_TRANSLATIONS + 1   # besides the reference (the start)
MIN_PLAN_ROTATIONS = MIN_ROTATIONS + 1
MIN_PLAN_STATIONS = 1 + MIN_PLAN_TRANSLATIONS + MIN_PLAN_ROTATIONS
#: pose distance for the path: metres per radian of flange rotation (about a forearm's length)
PATH_M_PER_RAD = 0.3
#: exchange passes over the selected stations at most
MAX_EXCHANGE_PASSES = 8
#: continuous refinement of the selected stations: passes, perturbations per station and pass,
#: first steps (rotation rad, pixel px, relative distance) and their shrink factor per pass
REFINE_PASSES = 6
REFINE_TRIES = 64
REFINE_STEPS = (math.radians(5.0), 50.0, 0.10)
REFINE_SHRINK = 0.65
#: intrinsics held fixed count, in the selection's numpy model, as known to this (px)
FIXED_SELECTION_SIGMA = 1e-6


class Layout(NamedTuple):
    """Index ranges of the joint covariance/information (the order of ``graph.covariance_at``)."""

    size: int
    rotation: slice
    translation: slice
    hand_eye: slice
    intrinsics: slice
    point: slice


def layout() -> Layout:
    """The joint layout: every slice of the joint covariance used in this module comes from here."""
    return Layout(size=14, rotation=slice(0, 3), translation=slice(3, 6), hand_eye=slice(0, 6),
                  intrinsics=slice(6, 11), point=slice(11, 14))


# --------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True, kw_only=True)
class Guess:
    """The values the plan is linearised at (and checked around)."""

    m_T_camera: Array          # (4, 4) flange_T_camera or base_T_camera [m]
    intrinsics: Intrinsics
    w_p_point: Array           # (3,) base_p_point or flange_p_point [m]


@dataclass(frozen=True, kw_only=True)
class Roughness:
    """How far the truth may be from the guess (1 worst case, not a sigma)."""

    rotation_rad: float = ROUGH_ROTATION_RAD
    translation_m: float = ROUGH_TRANSLATION_M
    focal: float = ROUGH_FOCAL           # relative
    distance: float = ROUGH_DISTANCE     # relative, of the start distance


@dataclass(frozen=True, kw_only=True)
class Workspace:
    box_min: Array             # (3,) flange position limits in base [m]
    box_max: Array
    max_tilt_rad: float        # largest flange rotation away from the start orientation


@dataclass(frozen=True, kw_only=True)
class PlanRequest:
    """A validated plan request (SI inside)."""

    setup: Setup
    image_size: tuple[int, int]
    intrinsics: Intrinsics                  # rough guess
    camera_sigma: Array | None              # (5,) a prior's std-devs; None = intrinsics estimated
    distortion: dict[str, Any] | None       # as read (validated); not modelled by the prediction
    m_T_camera_guess: Array                 # (4, 4)
    base_T_flange_start: Array              # (4, 4)
    point_pixel: Array                      # (2,)
    point_distance_m: float
    workspace: Workspace
    margin_px: float
    pixel_sigma: float
    robot_sigma: RobotSigma | None
    stations: int
    length_unit: str = "m"
    path: Path | None = None

    @property
    def name(self) -> str:
        return str(self.path) if self.path is not None else "<request>"


@dataclass(frozen=True, kw_only=True)
class Prediction:
    """The predicted covariance of a capture: ``graph.covariance_at`` at the guess."""

    setup: Setup
    stations: int
    m_T_camera: Array                       # the guess the tangent is at
    covariance: Array                       # (14, 14) joint, see :func:`layout`
    pixel_sigma: float
    notes: tuple[str, ...] = ()

    def block(self, name: str) -> Array:
        s = getattr(layout(), name)
        return self.covariance[s, s]

    def std_rotation_deg(self) -> Array:
        """1-sigma about the camera axes [deg]."""
        return np.degrees(np.sqrt(np.diag(self.block("rotation"))))

    def std_translation_mm(self) -> Array:
        """1-sigma of the translation as written, in the parent frame (results v1) [mm]."""
        R = self.m_T_camera[:3, :3]
        return 1e3 * np.sqrt(np.diag(R @ self.block("translation") @ R.T))

    def sigma_rotation_deg(self) -> float:
        """Total rotation 1-sigma, ``sqrt(tr C_rr)`` [deg]."""
        return float(np.degrees(np.sqrt(np.trace(self.block("rotation")))))

    def sigma_translation_mm(self) -> float:
        """Total translation 1-sigma, ``sqrt(tr C_tt)`` [mm]."""
        return float(1e3 * np.sqrt(np.trace(self.block("translation"))))

    def std_intrinsics_px(self) -> Array:
        return np.sqrt(np.diag(self.block("intrinsics")))

    def std_point_mm(self) -> Array:
        return 1e3 * np.sqrt(np.diag(self.block("point")))

    def to_document(self) -> dict[str, Any]:
        """The prediction v1 document (plus the spec-allowed extra keys std and joint_covariance)."""
        doc: dict[str, Any] = {
            "fg_handeye_prediction": PREDICTION_VERSION,
            "setup": self.setup.value,
            "stations": int(self.stations),
            "hand_eye": {"frame": self.setup.hand_eye_frame, "covariance": self.block("hand_eye").tolist(),
                         "std": {"rotation_deg": self.std_rotation_deg().tolist(),
                                 "translation_mm": self.std_translation_mm().tolist()}},
            "intrinsics": {"covariance": self.block("intrinsics").tolist(),
                           "std_px": self.std_intrinsics_px().tolist()},
            "point": {"frame": self.setup.point_frame, "covariance": self.block("point").tolist(),
                      "std_mm": self.std_point_mm().tolist()},
            "pixel_sigma": float(self.pixel_sigma),
            "joint_covariance": {"order": _joint_names(), "matrix": self.covariance.tolist()},
        }
        if self.notes:
            doc["notes"] = list(self.notes)
        return doc

    def summary(self) -> str:
        def vec(v: Array, fmt: str) -> str:
            return "[" + ", ".join(fmt.format(x) for x in v) + "]"

        cam = self.setup.hand_eye_frame.split("_T_")[1]
        lines = [f"predicted 1 sigma ({self.stations} stations, pixel_sigma {self.pixel_sigma:g} px):",
                 f"  hand-eye {self.setup.hand_eye_frame}: rotation {vec(self.std_rotation_deg(), '{:.3f}')} deg "
                 f"(about the {cam} axes), translation {vec(self.std_translation_mm(), '{:.2f}')} mm",
                 "  intrinsics: " + "  ".join(f"{n} {s:.2f}" for n, s in zip(Intrinsics.NAMES, self.std_intrinsics_px()))
                 + " px",
                 f"  point in {self.setup.point_frame}: {vec(self.std_point_mm(), '{:.2f}')} mm"]
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


def _joint_names() -> list[str]:
    return list(JOINT_ORDER)


@dataclass(frozen=True, kw_only=True)
class Plan:
    """A planned capture: the stations to command, where the point should appear, the prediction."""

    dataset: Dataset                       # stations with base_T_flange, no pixel
    guess: Guess
    expected_uv_px: Array                  # (n, 2) the point's pixel at each station, at the guess
    prediction: Prediction
    pool: dict[str, int] = field(default_factory=dict)     # candidates kept / drawn
    timings_s: dict[str, float] = field(default_factory=dict)
    request: str | None = None
    before: Prediction | None = None       # plan --add: the capture's prediction without the new stations

    def to_document(self) -> dict[str, Any]:
        """The plan: a dataset v1 without pixels, plus the spec-allowed extras ``plan`` (the guess)
        and ``expected_pixel`` per station."""
        doc = dataset_to_document(self.dataset)
        scale = 1.0 if self.dataset.length_unit == "m" else 1e3
        for st, uv in zip(doc["stations"], self.expected_uv_px):
            st.pop("pixel", None)
            st["expected_pixel"] = [float(v) for v in uv]
        setup = self.dataset.setup
        doc["plan"] = {
            "hand_eye_guess": {"frame": setup.hand_eye_frame,
                               "translation": [float(v) * scale for v in self.guess.m_T_camera[:3, 3]],
                               "quaternion_xyzw": [float(v) for v in matrix_to_quat_xyzw(self.guess.m_T_camera[:3, :3])]},
            "intrinsics_guess": self.guess.intrinsics.as_dict(),
            "point_guess": {"frame": setup.point_frame,
                            "position": [float(v) * scale for v in self.guess.w_p_point]},
            **({"request": self.request} if self.request else {}),
        }
        return doc


# --------------------------------------------------------------------------- the request


def _pose(ctx: _Ctx, value: Any, name: str, scale: float) -> Array:
    d = _mapping(ctx, value, name)
    for key in ("translation", "quaternion_xyzw"):
        if key not in d:
            raise ctx.fail(f"field {name}.{key}: missing")
    t = _vector(ctx, d["translation"], 3, f"{name}.translation")
    _reach(ctx, t * scale, f"{name}.translation")
    q = _vector(ctx, d["quaternion_xyzw"], 4, f"{name}.quaternion_xyzw")
    norm = float(np.hypot.reduce(q))  # no overflow for huge entries
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise ctx.fail(f"field {name}.quaternion_xyzw: norm {norm:.6g}, expected 1 (within {QUAT_NORM_TOL:g})")
    return make_T(quat_xyzw_to_matrix(q), t * scale)


def _reach(ctx: _Ctx, t_m: Array, name: str) -> None:
    """A translation (m) no robot reaches is an error (millimetres labelled metres, as in dataset.py)."""
    if np.any(np.abs(t_m) > MAX_REACH_M):
        raise ctx.fail(f"field {name}: {np.max(np.abs(t_m)):.4g} m is beyond any robot's reach ({MAX_REACH_M:g} m); "
                       f"is length_unit right?")


#: lens models of the spec and their coefficient counts
_LENS_COUNTS = {"plumb_bob": (4, 5), "rational_polynomial": (8,), "equidistant": (4,)}


def _distortion(ctx: _Ctx, value: Any, name: str) -> dict[str, Any]:
    d = _mapping(ctx, value, name)
    model = _choice(ctx, d.get("model"), f"{name}.model", tuple(_LENS_COUNTS))
    c = d.get("coefficients")
    if not isinstance(c, list) or len(c) not in _LENS_COUNTS[model]:
        want = " or ".join(str(k) for k in _LENS_COUNTS[model])
        raise ctx.fail(f"field {name}.coefficients: expected a list of {want} numbers for {model}")
    coeffs = _vector(ctx, c, len(c), f"{name}.coefficients")
    return {"model": model, "coefficients": [float(v) for v in coeffs]}


def _camera_info(ctx: _Ctx, value: Any, base: Path | None) -> tuple[Intrinsics, dict[str, Any] | None, tuple[int, int]]:
    """The intrinsics, lens and image size of a ROS camera_info YAML (camera_calibration_parsers
    layout).  ROS's ``K`` is row-major ``[fx, s, cx, 0, fy, cy, 0, 0, 1]``, our K exactly."""
    if not isinstance(value, str) or not value:
        raise ctx.fail(f"field camera_info: expected a file path, got {value!r}")
    path = Path(value) if base is None or Path(value).is_absolute() else base / value
    doc = files.read_document(path, "camera_info file")
    sub = _Ctx(str(path))
    doc = _mapping(sub, doc, "camera_info")
    cm = _mapping(sub, doc.get("camera_matrix"), "camera_matrix")
    K = _vector(sub, cm.get("data"), 9, "camera_matrix.data")
    if K[0] <= 0 or K[4] <= 0:
        raise sub.fail("field camera_matrix.data: expected positive focal lengths")
    size = (int(_number(sub, doc.get("image_width"), "image_width", positive=True)),
            int(_number(sub, doc.get("image_height"), "image_height", positive=True)))
    lens = None
    dc = doc.get("distortion_coefficients")
    if isinstance(dc, dict) and isinstance(dc.get("data"), list) and any(v != 0 for v in dc["data"]):
        lens = _distortion(sub, {"model": doc.get("distortion_model"), "coefficients": dc["data"]},
                           "distortion")
    return Intrinsics(fx=K[0], fy=K[4], skew=K[1], cx=K[2], cy=K[5]), lens, size


def parse_request(doc: Any, path: str | os.PathLike | None = None) -> PlanRequest:
    """Validate a plan request document (``shared/spec/plan-v1.md``).

    Raises
    ------
    InvalidInputError
        A field that does not follow the spec, a start outside the box, a point pixel outside the
        image (or within the margin of its border), an impossible margin; the message names the field.
    """
    ctx = _Ctx(str(path) if path is not None else "<request>")
    if not isinstance(doc, dict) or "fg_handeye_plan_request" not in doc:
        raise ctx.fail("field fg_handeye_plan_request: missing (the format version, 1); is this a plan request?")
    v = doc["fg_handeye_plan_request"]
    if isinstance(v, bool) or v != REQUEST_VERSION:
        raise ctx.fail(f"field fg_handeye_plan_request: unsupported version {v!r}, expected 1")
    for key in ("setup", "image_size", "hand_eye_guess", "start", "workspace", "margin_px", "pixel_sigma", "stations"):
        if key not in doc:
            raise ctx.fail(f"field {key}: missing")
    unit = _choice(ctx, doc.get("length_unit") or "m", "length_unit", ("m", "mm"))
    scale = 1.0 if unit == "m" else 1e-3
    if doc.get("camera") is not None and doc.get("camera_info") is not None:
        raise ctx.fail("field camera_info: give either camera or camera_info, not both")
    # the keys shared with dataset v1 (setup, image_size, pixel_sigma, robot_sigma, camera) are
    # validated by the dataset reader, on a one-station document holding them
    shared = {k: doc[k] for k in ("setup", "image_size", "pixel_sigma", "robot_sigma", "camera") if k in doc}
    common = parse_dataset({"fg_handeye": 1, **shared, "stations": [
        {"id": "_", "base_T_flange": {"translation": [0.5, 0.0, 0.5], "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0]}}]},
        ctx.path)
    setup, image_size = common.setup, common.image_size
    base = Path(path).parent if path is not None else None
    sigma, lens = None, None
    if common.camera is not None:
        intr, sigma = common.camera.intrinsics, common.camera.sigma
        if isinstance(doc["camera"], dict) and doc["camera"].get("distortion") is not None:
            lens = _distortion(ctx, doc["camera"]["distortion"], "camera.distortion")
    elif doc.get("camera_info") is not None:
        intr, lens, size = _camera_info(ctx, doc["camera_info"], base)
        if size != image_size:
            raise ctx.fail(f"field camera_info: its image is {size[0]}x{size[1]}, image_size says "
                           f"{image_size[0]}x{image_size[1]}")
    else:
        raise ctx.fail("field camera: missing (rough intrinsics fx, fy, cx, cy, or camera_info: FILE)")

    m_T_c = _pose(ctx, doc["hand_eye_guess"], "hand_eye_guess", scale)
    start = _mapping(ctx, doc["start"], "start")
    for key in ("base_T_flange", "point_pixel", "point_distance"):
        if key not in start:
            raise ctx.fail(f"field start.{key}: missing")
    T0 = _pose(ctx, start["base_T_flange"], "start.base_T_flange", scale)
    uv0 = _vector(ctx, start["point_pixel"], 2, "start.point_pixel")
    dist = _number(ctx, start["point_distance"], "start.point_distance", positive=True) * scale
    if dist > MAX_REACH_M:
        raise ctx.fail(f"field start.point_distance: {dist:.4g} m is beyond any robot's reach; is length_unit right?")

    ws = _mapping(ctx, doc["workspace"], "workspace")
    for key in ("box_min", "box_max", "max_tilt_deg"):
        if key not in ws:
            raise ctx.fail(f"field workspace.{key}: missing")
    lo = _vector(ctx, ws["box_min"], 3, "workspace.box_min") * scale
    hi = _vector(ctx, ws["box_max"], 3, "workspace.box_max") * scale
    _reach(ctx, lo, "workspace.box_min")
    _reach(ctx, hi, "workspace.box_max")
    if np.any(hi <= lo):
        k = int(np.argmax(hi <= lo))
        raise ctx.fail(f"field workspace.box_max: its {'xyz'[k]} ({hi[k] / scale:g}) is not above box_min's "
                       f"({lo[k] / scale:g})")
    t0 = T0[:3, 3]
    if np.any(t0 < lo) or np.any(t0 > hi):
        k = int(np.argmax((t0 < lo) | (t0 > hi)))
        raise ctx.fail(f"field workspace.box_min/box_max: the box cannot hold the start: its flange "
                       f"{'xyz'[k]} = {t0[k] / scale:g} {unit} lies outside [{lo[k] / scale:g}, {hi[k] / scale:g}]")
    tilt = _number(ctx, ws["max_tilt_deg"], "workspace.max_tilt_deg", positive=True)
    if tilt > 180:
        raise ctx.fail(f"field workspace.max_tilt_deg: expected at most 180, got {tilt:g}")

    margin = _number(ctx, doc["margin_px"], "margin_px", nonneg=True)
    w, h = image_size
    if 2 * margin >= min(w, h) - 1:
        raise ctx.fail(f"field margin_px: {margin:g} px leaves no image: it must be below half the image's "
                       f"smaller side ({(min(w, h) - 1) / 2:g} px)")
    if not (margin <= uv0[0] <= w - 1 - margin and margin <= uv0[1] <= h - 1 - margin):
        raise ctx.fail(f"field start.point_pixel: [{uv0[0]:g}, {uv0[1]:g}] lies outside the {w}x{h} image "
                       f"shrunk by margin_px = {margin:g}")
    pixel_sigma, robot_sigma = common.pixel_sigma, common.robot_sigma
    n = doc["stations"]
    if isinstance(n, bool) or not isinstance(n, int) or n < MIN_PLAN_STATIONS:
        raise ctx.fail(f"field stations: expected an integer of at least {MIN_PLAN_STATIONS} (the start, "
                       f"{MIN_PLAN_TRANSLATIONS} translations and {MIN_PLAN_ROTATIONS} rotations), got {n!r}")
    return PlanRequest(setup=setup, image_size=image_size, intrinsics=intr, camera_sigma=sigma, distortion=lens,
                       m_T_camera_guess=m_T_c, base_T_flange_start=T0, point_pixel=uv0, point_distance_m=dist,
                       workspace=Workspace(box_min=lo, box_max=hi, max_tilt_rad=math.radians(tilt)),
                       margin_px=margin, pixel_sigma=pixel_sigma, robot_sigma=robot_sigma, stations=int(n),
                       length_unit=unit, path=Path(path) if path is not None else None)


def load_request(path: str | os.PathLike) -> PlanRequest:
    """Read and validate a plan request (YAML or JSON)."""
    return parse_request(files.read_document(path, "plan request"), path)


# --------------------------------------------------------------------------- geometry


def guess_point(setup: Setup, base_T_flange_start: Array, m_T_camera: Array, intrinsics: Intrinsics,
                point_pixel: Array, distance_m: float) -> Array:
    """The point (base or flange frame) seen at ``point_pixel`` at ``distance_m`` from the camera at
    the start pose, through the guessed hand-eye and intrinsics."""
    ray = np.linalg.solve(intrinsics.K(), np.array([point_pixel[0], point_pixel[1], 1.0]))
    c_p = distance_m * ray / np.linalg.norm(ray)
    w_T_c = moving_frame(setup, base_T_flange_start[None])[0] @ m_T_camera
    return w_T_c[:3, :3] @ c_p + w_T_c[:3, 3]


def _perturbed(setup: Setup, T0: Array, guess: Guess, uv0: Array, d0: float, theta: Array) -> tuple[Array, Array, Array]:
    """(m_T_c, K5, w_p) of a scene perturbed by ``theta = [dr (3), dt (3), dfocal, ddistance]``
    (hand-eye right perturbation, relative focal and distance changes), still consistent with the
    start observation (the point at ``uv0`` at distance ``d0 (1 + ddistance)``)."""
    m_T_c = guess.m_T_camera @ exp_se3(theta[:6])
    K = guess.intrinsics.vector().copy()
    K[0:2] *= 1.0 + theta[6]
    w_p = guess_point(setup, T0, m_T_c, Intrinsics.from_vector(K), uv0, d0 * (1.0 + theta[7]))
    return m_T_c, K, w_p


class _Check(NamedTuple):
    ok: NDArray[np.bool_]
    uv: Array            # (n, 2) at the guess
    depth: Array         # (n,)
    bound_px: Array      # (n, 2) first-order worst-case shift of u and v, inflated by SAFETY


_STEPS = np.r_[[1e-5] * 3, [1e-6] * 3, 1e-6, 1e-6]   # finite-difference steps of theta


def _scenes(setup: Setup, T0: Array, guess: Guess, uv0: Array, d0: float, rough: Roughness) -> list[tuple[Array, Array, Array]]:
    """The perturbed scenes :func:`check_view` needs (they do not depend on the poses): 16 for the
    central differences (+-step of each theta), then the 16 extreme single perturbations."""
    sizes = np.r_[[rough.rotation_rad] * 3, [rough.translation_m] * 3, rough.focal, rough.distance]
    out = []
    for amount in (_STEPS, sizes):
        for j in range(8):
            for sgn in (1.0, -1.0):
                e = np.zeros(8)
                e[j] = sgn * amount[j]
                out.append(_perturbed(setup, T0, guess, uv0, d0, e))
    return out


def check_view(setup: Setup, w_T_m: Array, guess: Guess, image_size: tuple[int, int], margin_px: float,
               T0: Array, uv0: Array, d0: float, rough: Roughness = Roughness(), *,
               scenes: list[tuple[Array, Array, Array]] | None = None) -> _Check:
    """Which poses keep the point in front and inside the image by ``margin_px``, robustly.

    The pixel at a pose is a function of the perturbation ``theta`` of :func:`_perturbed`; its
    first-order worst case over the rough set (rotation ball of ``rough.rotation_rad``,
    translation ball of ``rough.translation_m``, focal and distance intervals) is, per image
    coordinate, ``sum_g rho_g |J_g row|``; it widens the margin (times :data:`SAFETY`).  The 16
    extreme single perturbations are then checked exactly as well.
    """
    n = len(w_T_m)
    w, h = image_size
    uv, z = project_point(w_T_m, guess.m_T_camera, guess.intrinsics.vector(), guess.w_p_point)
    scenes = scenes if scenes is not None else _scenes(setup, T0, guess, uv0, d0, rough)
    J = np.empty((n, 3, 8))   # d(u, v, z) / d theta
    for j in range(8):
        out = []
        for m_T_c, K, w_p in scenes[2 * j:2 * j + 2]:
            uv_j, z_j = project_point(w_T_m, m_T_c, K, w_p)
            out.append(np.column_stack([uv_j, z_j]))
        J[:, :, j] = (out[0] - out[1]) / (2 * _STEPS[j])
    bound = (rough.rotation_rad * np.linalg.norm(J[:, :, 0:3], axis=2)
             + rough.translation_m * np.linalg.norm(J[:, :, 3:6], axis=2)
             + rough.focal * np.abs(J[:, :, 6]) + rough.distance * np.abs(J[:, :, 7])) * SAFETY
    ok = _inside(uv, z, bound[:, :2], bound[:, 2], w, h, margin_px, d0)
    for m_T_c, K, w_p in scenes[16:]:
        uv_j, z_j = project_point(w_T_m, m_T_c, K, w_p)
        ok &= _inside(uv_j, z_j, 0.0, 0.0, w, h, margin_px, d0)
    return _Check(ok=ok, uv=uv, depth=z, bound_px=bound[:, :2])


def _inside(uv: Array, z: Array, b_uv: Array | float, b_z: Array | float, w: int, h: int, margin: float,
            d0: float) -> NDArray[np.bool_]:
    b_uv = np.broadcast_to(b_uv, uv.shape)
    with np.errstate(invalid="ignore"):
        return ((z - b_z > MIN_DEPTH_FRACTION * d0) & (uv[:, 0] - b_uv[:, 0] >= margin)
                & (uv[:, 0] + b_uv[:, 0] <= w - 1 - margin) & (uv[:, 1] - b_uv[:, 1] >= margin)
                & (uv[:, 1] + b_uv[:, 1] <= h - 1 - margin))


def tilt_rad(base_T_flange: Array, R0: Array) -> Array:
    """Rotation angle of each flange orientation from ``R0`` [rad]."""
    tr = np.einsum("ij,nij->n", R0, base_T_flange[:, :3, :3])
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


# --------------------------------------------------------------------------- candidates


@dataclass(frozen=True, kw_only=True)
class Pool:
    """Candidate stations (the start first)."""

    base_T_flange: Array             # (c, 4, 4)
    is_translation: NDArray[np.bool_]   # (c,) at the start orientation (the start included)
    uv_px: Array                     # (c, 2) at the guess
    drawn: int                       # candidates drawn to find them
    rejected: dict[str, int]         # why the others were dropped: box, view


def _look(setup: Setup, w_R_m: Array, guess: Guess, uv_t: Array, dist: Array) -> Array:
    """``base_T_flange`` (n, 4, 4) whose camera, with moving-frame orientations ``w_R_m``, sees the
    guessed point at pixels ``uv_t`` at distances ``dist``."""
    n = len(w_R_m)
    m_R_c, m_t_c = guess.m_T_camera[:3, :3], guess.m_T_camera[:3, 3]
    rays = np.linalg.solve(guess.intrinsics.K(), np.column_stack([uv_t, np.ones(n)]).T).T
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    w_R_c = w_R_m @ m_R_c
    C = guess.w_p_point - np.einsum("nij,nj->ni", w_R_c, rays) * dist[:, None]
    w_T_m = np.zeros((n, 4, 4))
    w_T_m[:, :3, :3] = w_R_m
    w_T_m[:, :3, 3] = C - w_R_m @ m_t_c
    w_T_m[:, 3, 3] = 1.0
    return moving_frame(setup, w_T_m)


def candidate_pool(setup: Setup, guess: Guess, image_size: tuple[int, int], workspace: Workspace, margin_px: float,
                   T0: Array, uv0: Array, d0: float, rng: np.random.Generator, *, rough: Roughness = Roughness(),
                   n_translations: int | None = None, n_rotations: int | None = None) -> Pool:
    """Feasible candidates: translations at the start orientation and rotations within the tilt.

    Each draw picks a pixel inside the margin, a distance in :data:`DISTANCE_RANGE` times ``d0``
    and (rotations) a flange rotation of :data:`MIN_TILT_RAD` to ``max_tilt`` about a random axis,
    and places the flange so that the guessed point appears there; it is kept where the flange is
    in the box, within the tilt, and :func:`check_view` holds.
    """
    w, h = image_size
    n_translations = POOL_TRANSLATIONS if n_translations is None else n_translations
    n_rotations = POOL_ROTATIONS if n_rotations is None else n_rotations
    w_R_m0 = moving_frame(setup, T0[None])[0][:3, :3]
    kept_T, kept_t, kept_uv = [T0[None]], [np.array([True])], [uv0[None]]
    drawn, rejected = 0, {"box": 0, "view": 0}
    # rotations count for the closed form from MIN_ROTATION_RAD on: keep twice that at least
    tilt_lo = max(min(MIN_TILT_RAD, 0.5 * workspace.max_tilt_rad), 2 * MIN_ROTATION_RAD)
    scenes = _scenes(setup, T0, guess, uv0, d0, rough)
    for is_t, want in ((True, n_translations), (False, n_rotations if tilt_lo <= workspace.max_tilt_rad else 0)):
        found, batch = 0, max(want, 200)
        for _ in range(MAX_DRAWS_FACTOR * max(want, 1) // batch + 1):
            if found >= want:
                break
            uv_t = np.column_stack([rng.uniform(margin_px, w - 1 - margin_px, batch),
                                    rng.uniform(margin_px, h - 1 - margin_px, batch)])
            dist = d0 * rng.uniform(*DISTANCE_RANGE, batch)
            if is_t:
                w_R_m = np.broadcast_to(w_R_m0, (batch, 3, 3))
            else:
                axis = rng.normal(size=(batch, 3))
                axis /= np.linalg.norm(axis, axis=1, keepdims=True)
                ang = rng.uniform(tilt_lo, workspace.max_tilt_rad, batch)
                w_R_m = np.einsum("ij,njk->nik", w_R_m0, exp_so3_many(axis * ang[:, None]))
            T = _look(setup, w_R_m, guess, uv_t, dist)
            drawn += batch
            pos = T[:, :3, 3]
            in_box = np.all((pos >= workspace.box_min) & (pos <= workspace.box_max), axis=1)
            in_box &= tilt_rad(T, T0[:3, :3]) <= workspace.max_tilt_rad + 1e-9
            rejected["box"] += int((~in_box).sum())
            T = T[in_box]
            if not len(T):
                continue
            chk = check_view(setup, moving_frame(setup, T), guess, image_size, margin_px, T0, uv0, d0, rough,
                             scenes=scenes)
            rejected["view"] += int((~chk.ok).sum())
            take = np.flatnonzero(chk.ok)[:want - found]
            kept_T.append(T[take])
            kept_t.append(np.full(len(take), is_t))
            kept_uv.append(chk.uv[take])
            found += len(take)
    return Pool(base_T_flange=np.concatenate(kept_T), is_translation=np.concatenate(kept_t),
                uv_px=np.concatenate(kept_uv), drawn=drawn, rejected=rejected)


# --------------------------------------------------------------------------- information


def station_information(setup: Setup, base_T_flange: Array, guess: Guess, pixel_sigma: float,
                        cov_w_T_m: Array | None) -> Array:
    r"""Whitened Jacobians ``A_i`` (n, 2, 14): station i adds ``A_i^T A_i`` to the information of
    [hand-eye, intrinsics, point] (the order of :func:`layout`).

    ``A_i = L_i^{-1} J_i`` with :math:`L_i L_i^T = \sigma^2 I + J_{x,i} \Sigma_i J_{x,i}^T`: the
    station's pose (a variable with the robot's prior :math:`\Sigma_i` in ``calibrate``'s graph,
    seen only by its own projection) is marginalised into the pixel noise, exactly.
    """
    w_T_m = moving_frame(setup, base_T_flange)
    K = guess.intrinsics.vector()
    J = jacobian(w_T_m, guess.m_T_camera, K, guess.w_p_point)        # (n, 2, 14)
    n = len(w_T_m)
    S = np.broadcast_to(pixel_sigma**2 * np.eye(2), (n, 2, 2)).copy()
    if cov_w_T_m is not None:
        Jx = np.empty((n, 2, 6))
        for j in range(6):
            h = 1e-6
            e = np.zeros(6)
            e[j] = h
            up, _ = project_point(w_T_m @ exp_se3(e), guess.m_T_camera, K, guess.w_p_point)
            dn, _ = project_point(w_T_m @ exp_se3(-e), guess.m_T_camera, K, guess.w_p_point)
            Jx[:, :, j] = (up - dn) / (2 * h)
        S += Jx @ cov_w_T_m @ np.swapaxes(Jx, 1, 2)
    L = np.linalg.cholesky(S)
    return np.linalg.solve(L, J)


def prior_information(camera_sigma: Array | None, intrinsics_fixed: bool) -> Array:
    """Information (14, 14) of the intrinsics prior (zero where they are estimated freely)."""
    L = layout()
    H = np.zeros((L.size, L.size))
    if intrinsics_fixed:
        H[L.intrinsics, L.intrinsics] = np.eye(5) / FIXED_SELECTION_SIGMA**2
    elif camera_sigma is not None:
        H[L.intrinsics, L.intrinsics] = np.diag(1.0 / np.maximum(camera_sigma, FIXED_SELECTION_SIGMA) ** 2)
    return H


def criterion_weights(d0: float) -> Array:
    """Diagonal weights (14,) of the A-optimal criterion ``tr(W C)``: translation (m^2) plus
    rotation times the working distance squared (the displacement at the point it causes)."""
    L = layout()
    w = np.zeros(L.size)
    w[L.translation] = 1.0
    w[L.rotation] = d0**2
    return w


def _regulariser(guess: Guess, image_size: tuple[int, int], d0: float) -> Array:
    """A weak prior (14, 14) that keeps the greedy start invertible before the capture determines
    everything: 1 rad, 1 m (and the working distance for the point), half the focal length, half
    the image: far weaker than one station's information, removed before the exchange."""
    L = layout()
    f = float(np.mean(guess.intrinsics.vector()[:2]))
    sd = np.zeros(L.size)
    sd[L.rotation] = 1.0
    sd[L.translation] = 1.0
    sd[L.intrinsics] = [0.5 * f, 0.5 * f, 0.5 * f, 0.5 * image_size[0], 0.5 * image_size[1]]
    sd[L.point] = max(d0, 0.1)
    return np.diag(1.0 / sd**2)


def _gains(A: Array, P: Array, w: Array) -> Array:
    """Decrease of ``tr(W P)`` when each candidate's ``A_c^T A_c`` is added (Woodbury, rank 2)."""
    B = A @ P                                             # (c, 2, 14)
    M = np.eye(2) + B @ np.swapaxes(A, 1, 2)              # (c, 2, 2)
    G = (B * w) @ np.swapaxes(B, 1, 2)                    # B W B^T
    return np.einsum("nij,nji->n", np.linalg.inv(M), G)


def _add(P: Array, a: Array, sign: float = 1.0) -> Array:
    """``(P^-1 + sign a^T a)^-1`` by Woodbury (a: (2, 14))."""
    B = a @ P
    M = np.eye(2) + sign * B @ a.T
    return P - sign * B.T @ np.linalg.solve(M, B)


def select(A: Array, is_translation: NDArray[np.bool_], n: int, *, prior: Array, weights: Array,
           regulariser: Array, fixed: tuple[int, ...] = (0,), min_translations: int = MIN_PLAN_TRANSLATIONS,
           min_rotations: int = MIN_PLAN_ROTATIONS, existing: Array | None = None) -> NDArray[np.intp]:
    """Choose ``n`` candidates (``fixed`` ones included) minimising ``tr(W C)``, greedy then exchange.

    ``min_translations`` candidates flagged ``is_translation`` besides ``fixed`` and
    ``min_rotations`` others are kept at every step.  ``existing`` (14, 14) is the information of
    stations already captured (``plan --add``).
    """
    c = len(A)
    base = prior + (existing if existing is not None else 0.0)
    chosen = list(fixed)
    H = base + regulariser + sum((A[i].T @ A[i] for i in chosen), np.zeros_like(prior))
    P = np.linalg.inv(H)
    free = np.ones(c, dtype=bool)
    free[list(fixed)] = False

    def needs(sel: list[int]) -> tuple[int, int]:
        t = int(is_translation[[i for i in sel if i not in fixed]].sum()) if sel else 0
        r = len([i for i in sel if i not in fixed]) - t
        return max(0, min_translations - t), max(0, min_rotations - r)

    while len(chosen) < n:
        nt, nr = needs(chosen)
        allowed = free.copy()
        if n - len(chosen) <= nt + nr:
            allowed &= is_translation if nt > 0 else ~is_translation
        if not allowed.any():
            break
        idx = np.flatnonzero(allowed)
        g = _gains(A[idx], P, weights)
        k = int(idx[np.argmax(g)])
        chosen.append(k)
        free[k] = False
        P = _add(P, A[k])
    # exchange (Fedorov, one station at a time) on the exact information, without the regulariser
    H = base + sum((A[i].T @ A[i] for i in chosen), np.zeros_like(prior))
    try:
        P = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return np.array(chosen, dtype=np.intp)
    if not np.all(np.isfinite(P)) or np.any(np.linalg.eigvalsh(0.5 * (P + P.T)) <= 0):
        return np.array(chosen, dtype=np.intp)
    for _ in range(MAX_EXCHANGE_PASSES):
        swapped = False
        for pos in range(len(fixed), len(chosen)):
            out = chosen[pos]
            P_out = _add(P, A[out], -1.0)
            rest = chosen[:pos] + chosen[pos + 1:]
            nt, nr = needs(rest)
            allowed = free.copy()
            allowed[out] = True
            if nt > 0:
                allowed &= is_translation
            elif nr > 0:
                allowed &= ~is_translation
            idx = np.flatnonzero(allowed)
            g = _gains(A[idx], P_out, weights)
            k = int(idx[np.argmax(g)])
            before = float(np.dot(weights, np.diag(P)))
            after = float(np.dot(weights, np.diag(P_out))) - float(g.max())
            if k != out and after < before * (1 - 1e-9):
                chosen[pos] = k
                free[out], free[k] = True, False
                P = _add(P_out, A[k])
                swapped = True
        H = base + sum((A[i].T @ A[i] for i in chosen), np.zeros_like(prior))
        P = np.linalg.inv(H)          # re-anchor: no drift from the rank-2 updates
        if not swapped:
            break
    return np.array(chosen, dtype=np.intp)


def refine_stations(setup: Setup, base_T_flange: Array, is_translation: NDArray[np.bool_], guess: Guess,
                    image_size: tuple[int, int], workspace: Workspace, margin_px: float, T0: Array, uv0: Array,
                    d0: float, rng: np.random.Generator, *, pixel_sigma: float, model: Dataset, prior: Array,
                    weights: Array, fixed: int = 1, existing: Array | None = None, rough: Roughness = Roughness(),
                    passes: int | None = None, tries: int | None = None) -> tuple[Array, Array]:
    """Move each selected station (but the first ``fixed``) in the continuous workspace, one at a
    time, to where it lowers ``tr(W C)`` most: ``tries`` feasible perturbations of its flange
    rotation (translations keep the start orientation), pixel and distance, steps shrinking each
    pass.  Every candidate passes the same checks as the pool's (box, tilt, :func:`check_view`).

    Returns the stations (n, 4, 4) and their pixels at the guess (n, 2).
    """
    passes = REFINE_PASSES if passes is None else passes
    tries = REFINE_TRIES if tries is None else tries
    T = base_T_flange.copy()
    w_T_m = moving_frame(setup, T)
    uv, _ = project_point(w_T_m, guess.m_T_camera, guess.intrinsics.vector(), guess.w_p_point)
    cams = (w_T_m @ guess.m_T_camera)[:, :3, 3]
    dist = np.linalg.norm(guess.w_p_point - cams, axis=1)
    w_R_m0 = moving_frame(setup, T0[None])[0][:3, :3]
    w, h = image_size

    def info(Ts: Array) -> Array:
        return station_information(setup, Ts, guess, pixel_sigma, robot_covariance(model, Ts))

    A = info(T)
    H = prior + (existing if existing is not None else 0.0) + np.einsum("nji,njk->ik", A, A)
    P = np.linalg.inv(H)
    step_rot, step_px, step_d = REFINE_STEPS
    scenes = _scenes(setup, T0, guess, uv0, d0, rough)
    for _ in range(passes):
        for i in range(fixed, len(T)):
            P_out = _add(P, A[i], -1.0)
            if is_translation[i]:
                R = np.broadcast_to(w_R_m0, (tries, 3, 3))
            else:
                dR = exp_so3_many(rng.normal(scale=step_rot, size=(tries, 3)))
                R = w_T_m[i, :3, :3] @ dR
                rel = np.einsum("ji,njk->nik", w_R_m0, R)   # keep within the tilt: project back if beyond
                ang = np.arccos(np.clip((np.einsum("nii->n", rel) - 1) / 2, -1, 1))
                over = ang > workspace.max_tilt_rad
                if over.any():
                    vecs = np.stack([log_so3(r) for r in rel[over]])
                    vecs *= (workspace.max_tilt_rad * 0.999 / np.linalg.norm(vecs, axis=1))[:, None]
                    R = R.copy()
                    R[over] = np.einsum("ij,njk->nik", w_R_m0, exp_so3_many(vecs))
            uv_t = np.clip(uv[i] + rng.normal(scale=step_px, size=(tries, 2)), [margin_px, margin_px],
                           [w - 1 - margin_px, h - 1 - margin_px])
            d_t = dist[i] * np.exp(rng.normal(scale=step_d, size=tries))
            Tc = _look(setup, np.asarray(R), guess, uv_t, d_t)
            pos = Tc[:, :3, 3]
            ok = np.all((pos >= workspace.box_min) & (pos <= workspace.box_max), axis=1)
            ok &= tilt_rad(Tc, T0[:3, :3]) <= workspace.max_tilt_rad + 1e-9
            if not ok.any():
                continue
            Tc = Tc[ok]
            ok = check_view(setup, moving_frame(setup, Tc), guess, image_size, margin_px, T0, uv0, d0, rough,
                            scenes=scenes).ok
            if not ok.any():
                continue
            Tc = Tc[ok]
            Ac = info(Tc)
            g = _gains(Ac, P_out, weights)
            g_now = float(_gains(A[i:i + 1], P_out, weights)[0])
            k = int(np.argmax(g))
            if g[k] <= g_now * (1 + 1e-9):
                continue
            T[i], A[i] = Tc[k], Ac[k]
            w_T_m[i] = moving_frame(setup, Tc[k:k + 1])[0]
            u, _ = project_point(w_T_m[i:i + 1], guess.m_T_camera, guess.intrinsics.vector(), guess.w_p_point)
            uv[i] = u[0]
            dist[i] = float(np.linalg.norm(guess.w_p_point - (w_T_m[i] @ guess.m_T_camera)[:3, 3]))
            P = _add(P_out, A[i])
        H = prior + (existing if existing is not None else 0.0) + np.einsum("nji,njk->ik", A, A)
        P = np.linalg.inv(H)
        step_rot, step_px, step_d = step_rot * REFINE_SHRINK, step_px * REFINE_SHRINK, step_d * REFINE_SHRINK
    return T, uv


# --------------------------------------------------------------------------- ordering


def pose_distance(a: Array, b: Array) -> Array:
    """``|t_a - t_b| + PATH_M_PER_RAD * angle(R_a, R_b)`` between stacks of poses (broadcast)."""
    dt = np.linalg.norm(a[..., :3, 3] - b[..., :3, 3], axis=-1)
    tr = np.einsum("...ji,...ji->...", a[..., :3, :3], b[..., :3, :3])
    return dt + PATH_M_PER_RAD * np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def order_path(base_T_flange: Array) -> NDArray[np.intp]:
    """An order of the stations for a short robot path from station 0 (kept first): nearest
    neighbour, then 2-opt on the open path."""
    n = len(base_T_flange)
    D = pose_distance(base_T_flange[:, None], base_T_flange[None, :])
    order = [0]
    left = set(range(1, n))
    while left:
        last = order[-1]
        nxt = min(left, key=lambda j: D[last, j])
        order.append(nxt)
        left.remove(nxt)
    route = np.array(order)
    improved = True
    while improved:
        improved = False
        for i in range(1, n - 1):
            a, b = route[i - 1], route[i]
            for j in range(i + 1, n):
                c = route[j]
                d_next = D[c, route[j + 1]] if j + 1 < n else 0.0
                e_next = D[b, route[j + 1]] if j + 1 < n else 0.0
                if D[a, c] + e_next < D[a, b] + d_next - 1e-12:
                    route[i:j + 1] = route[i:j + 1][::-1].copy()
                    a, b = route[i - 1], route[i]
                    improved = True
    return route


def path_length(base_T_flange: Array) -> float:
    """Sum of :func:`pose_distance` along the stations in order."""
    return float(np.sum(pose_distance(base_T_flange[1:], base_T_flange[:-1]))) if len(base_T_flange) > 1 else 0.0


# --------------------------------------------------------------------------- prediction


def predict_capture(dataset: Dataset, guess: Guess, *, notes: tuple[str, ...] = ()) -> Prediction:
    """The covariance of ``calibrate``'s factor graph for every station of ``dataset`` (pixels or
    not), linearised at ``guess``: ``graph.covariance_at`` with the dataset's ``pixel_sigma``,
    ``robot_sigma`` and ``camera`` (a prior, or held fixed, as in calibrate).

    Raises
    ------
    InvalidInputError
        The dataset gives no ``pixel_sigma``.
    DegenerateMotionError
        The capture does not determine every unknown.
    """
    from .graph import Estimate, Problem, covariance_at

    if dataset.pixel_sigma is None:
        raise InvalidInputError(f"{dataset.name}: field pixel_sigma: missing; the prediction needs the expected "
                                f"detection noise")
    b_T_f = dataset.base_T_flange()
    w_T_m = moving_frame(dataset.setup, b_T_f)
    K = guess.intrinsics.vector()
    uv, _ = project_point(w_T_m, guess.m_T_camera, K, guess.w_p_point)
    cam = dataset.camera
    problem = Problem(w_T_m=w_T_m, uv_px=uv, pixel_sigma=dataset.pixel_sigma,
                      cov_w_T_m=robot_covariance(dataset, b_T_f),
                      camera_prior=None if cam is None else cam.intrinsics.vector(),
                      camera_prior_sigma=None if cam is None else cam.sigma)
    cov = covariance_at(problem, Estimate(m_T_c=guess.m_T_camera, K=K, w_p=guess.w_p_point))
    return Prediction(setup=dataset.setup, stations=len(w_T_m), m_T_camera=guess.m_T_camera, covariance=cov,
                      pixel_sigma=float(dataset.pixel_sigma), notes=notes)


def triangulate_point(dataset: Dataset, m_T_camera: Array, intrinsics: Intrinsics) -> Array:
    """The point closest (least squares) to the rays of the stations that have a pixel."""
    uv = dataset.uv_px()
    have = np.all(np.isfinite(uv), axis=1)
    if have.sum() < 2:
        raise InvalidInputError(f"{dataset.name}: the prediction needs a guess of the point: fewer than 2 stations "
                                f"have a pixel to triangulate it from; give --result")
    w_T_c = moving_frame(dataset.setup, dataset.base_T_flange()[have]) @ m_T_camera
    rays = np.linalg.solve(intrinsics.K(), np.column_stack([uv[have], np.ones(int(have.sum()))]).T).T
    d = np.einsum("nij,nj->ni", w_T_c[:, :3, :3], rays)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    Pj = np.eye(3) - d[:, :, None] * d[:, None, :]
    return np.linalg.solve(Pj.sum(axis=0), np.einsum("nij,nj->i", Pj, w_T_c[:, :3, 3]))


# --------------------------------------------------------------------------- planning


def _too_small(what: str, request_name: str, pool: Pool, need: str) -> DegenerateMotionError:
    return DegenerateMotionError(
        f"{request_name}: the workspace is too small for a determinable capture: {what} "
        f"({len(pool.base_T_flange) - 1} feasible poses of {pool.drawn} drawn; {pool.rejected['box']} left the box "
        f"or the tilt, {pool.rejected['view']} lost the point, with the margin widened for a rough guess): {need}")


def _plan_dataset(setup: Setup, image_size: tuple[int, int], base_T_flange: Array, motions: list[str],
                  pixel_sigma: float, robot_sigma: RobotSigma | None, camera: CameraPrior | None,
                  length_unit: str, prefix: str = "p") -> Dataset:
    stations = tuple(Station(id=f"{prefix}{k:03d}", base_T_flange=T, motion=m)
                     for k, (T, m) in enumerate(zip(base_T_flange, motions)))
    return Dataset(setup=setup, image_size=image_size, stations=stations, pixel_sigma=pixel_sigma,
                   robot_sigma=robot_sigma, camera=camera, length_unit=length_unit)


def _choose(setup: Setup, pool: Pool, guess: Guess, image_size: tuple[int, int], n: int, d0: float,
            ds_model: Dataset, name: str, *, existing: Array | None = None, fixed: tuple[int, ...] = (0,),
            min_t: int = MIN_PLAN_TRANSLATIONS, min_r: int = MIN_PLAN_ROTATIONS) -> NDArray[np.intp]:
    """Select ``n`` pool entries for the model of ``ds_model`` (noise, robot, camera)."""
    n_t = int(pool.is_translation.sum()) - len(fixed)
    n_r = int((~pool.is_translation).sum())
    if n_t < min_t:
        raise _too_small(f"only {max(n_t, 0)} pure translations at the start orientation keep the point in view "
                         f"and the flange in the box, {min_t} are needed", name, pool,
                         "enlarge the box around the start (along the viewing direction too) or reduce margin_px")
    if n_r < min_r:
        raise _too_small(f"only {n_r} rotations fit, {min_r} are needed", name, pool,
                         "enlarge max_tilt_deg and the box, or reduce margin_px")
    if len(pool.base_T_flange) - len(fixed) < n - len(fixed):
        raise _too_small(f"only {len(pool.base_T_flange) - len(fixed)} feasible poses for {n - len(fixed)} stations",
                         name, pool, "enlarge the box and max_tilt_deg, reduce margin_px, or plan fewer stations")
    cov = robot_covariance(ds_model, pool.base_T_flange)
    A = station_information(setup, pool.base_T_flange, guess, ds_model.pixel_sigma, cov)
    cam = ds_model.camera
    prior = prior_information(None if cam is None else cam.sigma, cam is not None and cam.sigma is None)
    return select(A, pool.is_translation, n, prior=prior, weights=criterion_weights(d0),
                  regulariser=_regulariser(guess, image_size, d0), fixed=fixed, min_translations=min_t,
                  min_rotations=min_r, existing=existing)


def request_pool(request: PlanRequest, seed: int = 0) -> tuple[Guess, Pool]:
    """The guess (the point back-projected from the start) and the candidate pool of a request."""
    r = request
    T0 = r.base_T_flange_start
    w_p = guess_point(r.setup, T0, r.m_T_camera_guess, r.intrinsics, r.point_pixel, r.point_distance_m)
    guess = Guess(m_T_camera=r.m_T_camera_guess, intrinsics=r.intrinsics, w_p_point=w_p)
    pool = candidate_pool(r.setup, guess, r.image_size, r.workspace, r.margin_px, T0, r.point_pixel,
                          r.point_distance_m, np.random.default_rng(seed))
    return guess, pool


def plan_model(request: PlanRequest, base_T_flange: Array | None = None) -> Dataset:
    """A plan dataset with the request's noise, robot and camera model (the start alone by default)."""
    r = request
    T = r.base_T_flange_start[None] if base_T_flange is None else base_T_flange
    is_t = tilt_rad(T, r.base_T_flange_start[:3, :3]) < 1e-9
    camera = None if r.camera_sigma is None else CameraPrior(intrinsics=r.intrinsics, sigma=r.camera_sigma)
    return _plan_dataset(r.setup, r.image_size, T, ["translation" if t else "rotation" for t in is_t],
                         r.pixel_sigma, r.robot_sigma, camera, r.length_unit)


def plan(request: PlanRequest, *, seed: int = 0, refine: bool = True) -> Plan:
    """Plan ``request.stations`` stations (the start first) and predict their covariance.

    The stations are chosen from the candidate pool (:func:`select`), then, with ``refine``,
    moved in the continuous workspace (:func:`refine_stations`).

    Raises
    ------
    DegenerateMotionError
        The workspace (box, tilt, margin) is too small for a capture that determines the
        calibration; the message says what to enlarge.
    """
    t_start = time.perf_counter()
    r = request
    guess, pool = request_pool(r, seed)
    t_pool = time.perf_counter()
    model = plan_model(r)
    chosen = _choose(r.setup, pool, guess, r.image_size, r.stations, r.point_distance_m, model, r.name)
    T, is_t, uv = pool.base_T_flange[chosen], pool.is_translation[chosen], pool.uv_px[chosen]
    t_sel = time.perf_counter()
    if refine:
        cam = model.camera
        T, uv = refine_stations(r.setup, T, is_t, guess, r.image_size, r.workspace, r.margin_px, T0=r.base_T_flange_start,
                                uv0=r.point_pixel, d0=r.point_distance_m, rng=np.random.default_rng([seed, 1]),
                                pixel_sigma=r.pixel_sigma, model=model,
                                prior=prior_information(None if cam is None else cam.sigma, False),
                                weights=criterion_weights(r.point_distance_m))
    t_ref = time.perf_counter()
    return _finish(r.setup, r.image_size, pool, T, is_t, uv, guess, model, r.name, r.distortion,
                   timings={"pool": t_pool - t_start, "select": t_sel - t_pool, "refine": t_ref - t_sel},
                   t_start=t_start)


def _finish(setup: Setup, image_size: tuple[int, int], pool: Pool, T: Array, is_t: NDArray[np.bool_], uv: Array,
            guess: Guess, model: Dataset, name: str, distortion: dict[str, Any] | None, *, timings: dict[str, float],
            t_start: float, existing: Dataset | None = None, prefix: str = "p") -> Plan:
    if existing is None:
        order = order_path(T)
    else:   # start from the existing capture's last station
        order = order_path(np.concatenate([existing.base_T_flange()[-1:], T]))[1:] - 1
    T, is_t, uv = T[order], is_t[order], uv[order]
    motions = ["translation" if t else "rotation" for t in is_t]
    ds = _plan_dataset(setup, image_size, T, motions, model.pixel_sigma, model.robot_sigma, model.camera,
                       model.length_unit, prefix)
    whole = ds if existing is None else replace(existing, stations=existing.stations + ds.stations)
    w_T_m = moving_frame(setup, whole.base_T_flange())
    hints = [s.motion for s in whole.stations]
    try:
        check_motions(w_T_m, classify_motions(w_T_m[:, :3, :3], hints, [s.id for s in whole.stations]))
    except DegenerateMotionError as e:
        raise DegenerateMotionError(f"{name}: the workspace is too small for a determinable capture: {e}; "
                                    f"enlarge the box and max_tilt_deg") from e
    notes = []
    if distortion is not None:
        notes.append(f"the request gives a {distortion['model']} lens: the prediction is that of the pinhole "
                     f"model (the factor graph has no lens yet)")
    t0 = time.perf_counter()
    pred = predict_capture(whole, guess, notes=tuple(notes))
    timings = {**timings, "predict": time.perf_counter() - t0, "total": time.perf_counter() - t_start}
    return Plan(dataset=ds, guess=guess, expected_uv_px=uv, prediction=pred,
                pool={"candidates": len(pool.base_T_flange), "drawn": pool.drawn, **pool.rejected},
                timings_s=timings, request=name)


def plan_additions(dataset: Dataset, calibration: Calibration, n: int, *, request: PlanRequest | None = None,
                   seed: int = 0, refine: bool = True) -> Plan:
    """The ``n`` stations that most reduce the predicted hand-eye covariance of an existing capture.

    The guess is the calibration; the robustness margin uses its 3-sigma (capped at the rough
    guess' sizes).  The capture counts with the stations the calibration used (skipped and
    rejected ones left out).  The workspace comes from ``request`` if given, else from the capture: the box
    of its flange positions, its largest tilt from the reference orientation, its smallest
    observed margin (at least 10 px).  The plan holds only the new stations (ids ``a000``...,
    motion hints relative to the capture's reference); its prediction is of the whole capture.
    """
    t_start = time.perf_counter()
    name = dataset.name
    if n < 1:
        raise InvalidInputError(f"--add: expected a positive number of stations, got {n}")
    if dataset.setup is not calibration.setup:
        raise InvalidInputError(f"{name}: field setup: {dataset.setup.value}, but the result is for "
                                f"{calibration.setup.value}")
    if dataset.pixel_sigma is None:
        dataset = replace(dataset, pixel_sigma=float(calibration.pixel_sigma))
    used = {s.id for s in calibration.stations if s.used}
    if used and any(s.id in used for s in dataset.stations):
        # the information already captured is that of the stations the calibration used
        dataset = replace(dataset, stations=tuple(s for s in dataset.stations if s.id in used))
    guess = Guess(m_T_camera=calibration.m_T_camera, intrinsics=calibration.intrinsics,
                  w_p_point=calibration.w_p_point)
    b_T_f = dataset.base_T_flange()
    w_T_m = moving_frame(dataset.setup, b_T_f)
    motions = classify_motions(w_T_m[:, :3, :3], [s.motion for s in dataset.stations], [s.id for s in dataset.stations])
    ref = motions.reference
    T0 = b_T_f[ref]
    uv0_all, z_all = project_point(w_T_m, guess.m_T_camera, guess.intrinsics.vector(), guess.w_p_point)
    uv0, d0 = uv0_all[ref], float(np.linalg.norm(guess.w_p_point - (w_T_m[ref] @ guess.m_T_camera)[:3, 3]))
    if request is not None:
        workspace, margin = request.workspace, request.margin_px
    else:
        pos = b_T_f[:, :3, 3]
        workspace = Workspace(box_min=pos.min(axis=0), box_max=pos.max(axis=0),
                              max_tilt_rad=float(max(tilt_rad(b_T_f, T0[:3, :3]).max(), MIN_TILT_RAD * 2)))
        w, h = dataset.image_size
        obs = dataset.uv_px()
        obs = obs[np.all(np.isfinite(obs), axis=1)]
        obs = obs if len(obs) else uv0_all
        margin = float(max(10.0, np.min(np.minimum.reduce([obs[:, 0], obs[:, 1], w - 1 - obs[:, 0], h - 1 - obs[:, 1]]))))
    sd = np.sqrt(np.clip(np.diag(calibration.cov_m_T_camera), 0, None))
    f_rel = float(np.sqrt(np.max(np.diag(calibration.cov_intrinsics)[:2])) / np.mean(guess.intrinsics.vector()[:2]))
    rough = Roughness(rotation_rad=min(ROUGH_ROTATION_RAD, 3 * float(np.linalg.norm(sd[:3]))),
                      translation_m=min(ROUGH_TRANSLATION_M, 3 * float(np.linalg.norm(sd[3:]))),
                      focal=min(ROUGH_FOCAL, 3 * f_rel), distance=0.0)
    before = predict_capture(dataset, guess)
    rng = np.random.default_rng(seed)
    pool = candidate_pool(dataset.setup, guess, dataset.image_size, workspace, margin, T0, uv0, d0, rng, rough=rough)
    t_pool = time.perf_counter()
    # the existing capture's information (its stations at the guess), then choose n new ones
    cov = robot_covariance(dataset, b_T_f)
    A_old = station_information(dataset.setup, b_T_f, guess, dataset.pixel_sigma, cov)
    existing = np.einsum("nji,njk->ik", A_old, A_old)
    sub = Pool(base_T_flange=pool.base_T_flange[1:], is_translation=pool.is_translation[1:], uv_px=pool.uv_px[1:],
               drawn=pool.drawn, rejected=pool.rejected)   # the reference is already captured
    if len(sub.base_T_flange) < n:
        raise _too_small(f"only {len(sub.base_T_flange)} feasible poses for {n} stations", name, pool,
                         "enlarge the box and max_tilt_deg (give a plan request), or add fewer stations")
    chosen = _choose(dataset.setup, sub, guess, dataset.image_size, n, d0, dataset, name, existing=existing,
                     fixed=(), min_t=0, min_r=0)
    T, is_t, uv = sub.base_T_flange[chosen], sub.is_translation[chosen], sub.uv_px[chosen]
    t_sel = time.perf_counter()
    if refine:
        cam = dataset.camera
        T, uv = refine_stations(dataset.setup, T, is_t, guess, dataset.image_size, workspace, margin, T0=T0, uv0=uv0,
                                d0=d0, rng=np.random.default_rng([seed, 1]), pixel_sigma=dataset.pixel_sigma,
                                model=dataset, prior=prior_information(None if cam is None else cam.sigma,
                                                                       cam is not None and cam.sigma is None),
                                weights=criterion_weights(d0), fixed=0, existing=existing, rough=rough)
    t_ref = time.perf_counter()
    p = _finish(dataset.setup, dataset.image_size, sub, T, is_t, uv, guess, dataset, name, None,
                timings={"pool": t_pool - t_start, "select": t_sel - t_pool, "refine": t_ref - t_sel},
                t_start=t_start,
                existing=replace(dataset, stations=tuple(replace(s, uv_px=None) for s in dataset.stations)),
                prefix="a")
    return replace(p, before=before)


# --------------------------------------------------------------------------- simulated requests


def random_request(rng: np.random.Generator, *, setup: Setup | str | None = None, stations: int = 30,
                   image_size: tuple[int, int] | None = None, pixel_sigma: float | None = None,
                   robot_sigma: RobotSigma | None = None) -> PlanRequest:
    """A plausible request (the tests' and the benchmark's scene distribution): random intrinsics
    (simulate.random_intrinsics), hand-eye guess and point; the start camera 0.4-1.0 m from the point,
    seeing it within 10 % of the image centre; a box 0.25-0.5 times that distance around the start
    flange, 25-40 deg of tilt, a 20-50 px margin, 0.3-1 px noise."""
    from .simulate import IMAGE_SIZES, random_intrinsics, random_rotation

    setup = Setup(setup) if setup is not None else (Setup.EYE_IN_HAND if rng.random() < 0.5 else Setup.EYE_TO_HAND)
    image_size = image_size or IMAGE_SIZES[int(rng.integers(len(IMAGE_SIZES)))]
    intr = random_intrinsics(rng, image_size)
    t = rng.normal(size=3)
    if setup is Setup.EYE_IN_HAND:
        m_T_c = make_T(random_rotation(rng), t / np.linalg.norm(t) * rng.uniform(0.04, 0.15))
        w_p = np.array([0.6, 0.0, 0.0]) + rng.uniform(-0.2, 0.2, size=3)
    else:
        m_T_c = make_T(random_rotation(rng), t / np.linalg.norm(t) * rng.uniform(0.6, 1.5))
        u = rng.normal(size=3)
        w_p = u / np.linalg.norm(u) * rng.uniform(0.03, 0.15)
    d0 = float(rng.uniform(0.4, 1.0))
    w, h = image_size
    uv0 = np.array([w / 2, h / 2]) + rng.uniform(-0.1, 0.1, 2) * [w, h]
    # the start camera: its z axis through the pixel uv0 towards the point, a random roll
    ray = np.linalg.solve(intr.K(), np.r_[uv0, 1.0])
    ray /= np.linalg.norm(ray)
    w_R_c = random_rotation(rng)
    C = w_p - w_R_c @ ray * d0
    w_T_m0 = make_T(w_R_c, C) @ inv_T(m_T_c)
    T0 = moving_frame(setup, w_T_m0[None])[0]
    half = d0 * rng.uniform(0.25, 0.5, 3)
    ws = Workspace(box_min=T0[:3, 3] - half, box_max=T0[:3, 3] + half,
                   max_tilt_rad=math.radians(float(rng.uniform(25, 40))))
    return PlanRequest(setup=setup, image_size=image_size, intrinsics=intr, camera_sigma=None, distortion=None,
                       m_T_camera_guess=m_T_c, base_T_flange_start=T0, point_pixel=uv0, point_distance_m=d0,
                       workspace=ws, margin_px=float(rng.uniform(20, 50)),
                       pixel_sigma=float(pixel_sigma if pixel_sigma is not None else rng.uniform(0.3, 1.0)),
                       robot_sigma=robot_sigma, stations=stations)


def perturbed_truth(request: PlanRequest, rng: np.random.Generator, rough: Roughness = Roughness()) -> Guess:
    """A truth as far from the request's guess as ``rough`` allows (the distance excepted): the
    hand-eye turned by ``rough.rotation_rad`` about a random axis and moved by
    ``rough.translation_m`` in a random direction, both focal lengths scaled by ``1 +- rough.focal``,
    and the point where the start observation then puts it."""
    a, t = rng.normal(size=3), rng.normal(size=3)
    dT = make_T(exp_so3(a / np.linalg.norm(a) * rough.rotation_rad), t / np.linalg.norm(t) * rough.translation_m)
    m_T_c = request.m_T_camera_guess @ dT
    K = request.intrinsics.vector()
    K[:2] *= 1.0 + rough.focal * rng.choice([-1.0, 1.0])
    intr = Intrinsics.from_vector(K)
    w_p = guess_point(request.setup, request.base_T_flange_start, m_T_c, intr, request.point_pixel,
                      request.point_distance_m)
    return Guess(m_T_camera=m_T_c, intrinsics=intr, w_p_point=w_p)


def request_to_document(r: PlanRequest) -> dict[str, Any]:
    """The plan request v1 document of ``r`` (metres)."""
    def pose(T: Array) -> dict[str, Any]:
        return {"translation": [float(v) for v in T[:3, 3]],
                "quaternion_xyzw": [float(v) for v in matrix_to_quat_xyzw(T[:3, :3])]}

    cam: dict[str, Any] = r.intrinsics.as_dict()
    if r.camera_sigma is not None:
        cam["sigma"] = [float(v) for v in r.camera_sigma]
    if r.distortion is not None:
        cam["distortion"] = dict(r.distortion)
    doc: dict[str, Any] = {
        "fg_handeye_plan_request": REQUEST_VERSION, "setup": r.setup.value, "length_unit": "m",
        "image_size": list(r.image_size), "camera": cam, "hand_eye_guess": pose(r.m_T_camera_guess),
        "start": {"base_T_flange": pose(r.base_T_flange_start), "point_pixel": [float(v) for v in r.point_pixel],
                  "point_distance": float(r.point_distance_m)},
        "workspace": {"box_min": [float(v) for v in r.workspace.box_min],
                      "box_max": [float(v) for v in r.workspace.box_max],
                      "max_tilt_deg": math.degrees(r.workspace.max_tilt_rad)},
        "margin_px": float(r.margin_px), "pixel_sigma": float(r.pixel_sigma), "stations": int(r.stations)}
    if r.robot_sigma is not None:
        doc["robot_sigma"] = {"rotation_deg": math.degrees(r.robot_sigma.rotation_rad),
                              "translation_mm": r.robot_sigma.translation_m * 1e3}
    return doc


# --------------------------------------------------------------------------- files


def prediction_path(plan_path: str | os.PathLike) -> Path:
    """``plan.yaml`` -> ``plan.prediction.yaml`` (``.json`` likewise)."""
    p = Path(plan_path)
    return p.with_name(f"{p.stem}.prediction{p.suffix or '.yaml'}")


def csv_text(base_T_flange: Array) -> str:
    """``x,y,z,qx,qy,qz,qw`` per station (a header line first): base_T_flange in metres, ROS
    quaternion order."""
    lines = ["x,y,z,qx,qy,qz,qw"]
    for T in base_T_flange:
        vals = list(T[:3, 3]) + list(matrix_to_quat_xyzw(T[:3, :3]))
        lines.append(",".join(repr(float(v)) for v in vals))
    return "\n".join(lines) + "\n"


def write_plan(p: Plan, path: str | os.PathLike, csv: str | os.PathLike | None = None) -> list[Path]:
    """Write the plan, its prediction beside it (and the CSV), each atomically; returns the paths."""
    path = Path(path)
    out = [path, prediction_path(path)]
    texts = [files.dump_document(p.to_document(), path), files.dump_document(p.prediction.to_document(), out[1])]
    if csv is not None:
        out.append(Path(csv))
        texts.append(csv_text(p.dataset.base_T_flange()))
    for target, text in zip(out, texts):
        files.write_text_atomic(target, text)
    return out


def read_hand_eye_guess(path: str | os.PathLike) -> Array:
    """A hand-eye guess file: ``{translation, quaternion_xyzw}`` (optionally ``length_unit``), or a
    document holding it under ``hand_eye_guess`` (a plan request) or ``hand_eye`` (a result)."""
    ctx = _Ctx(str(path))
    doc = _mapping(ctx, files.read_document(path, "hand-eye guess file"), "hand-eye guess")
    unit = "m" if "fg_handeye_result" in doc else _choice(ctx, doc.get("length_unit") or "m", "length_unit", ("m", "mm"))
    scale = 1.0 if unit == "m" else 1e-3
    for key in ("hand_eye_guess", "hand_eye"):
        if key in doc:
            return _pose(ctx, doc[key], key, scale)
    return _pose(ctx, doc, "hand-eye guess", scale)


def guess_for(dataset: Dataset, doc: dict[str, Any], *, m_T_camera: Array | None = None,
              calibration: Calibration | None = None) -> Guess:
    """The guess ``predict`` linearises at: a result's values; else the hand-eye given (or the
    plan's ``plan.hand_eye_guess``), the dataset's ``camera`` (or ``plan.intrinsics_guess``) and
    the plan's ``plan.point_guess`` (or the point triangulated from the pixels)."""
    if calibration is not None:
        if calibration.setup is not dataset.setup:
            raise InvalidInputError(f"{dataset.name}: field setup: {dataset.setup.value}, but the result is for "
                                    f"{calibration.setup.value}")
        return Guess(m_T_camera=calibration.m_T_camera, intrinsics=calibration.intrinsics,
                     w_p_point=calibration.w_p_point)
    ctx = _Ctx(dataset.name)
    extra = doc.get("plan") if isinstance(doc.get("plan"), dict) else {}
    scale = 1.0 if dataset.length_unit == "m" else 1e-3
    if m_T_camera is None:
        if "hand_eye_guess" not in extra:
            raise ctx.fail("field plan.hand_eye_guess: missing; give --hand-eye-guess FILE or --result RESULT")
        m_T_camera = _pose(ctx, extra["hand_eye_guess"], "plan.hand_eye_guess", scale)
    if dataset.camera is not None:
        intr = dataset.camera.intrinsics
    elif "intrinsics_guess" in extra:
        d = _mapping(ctx, extra["intrinsics_guess"], "plan.intrinsics_guess")
        intr = Intrinsics.from_vector([_number(ctx, d.get(k, 0.0 if k == "skew" else None), f"plan.intrinsics_guess.{k}")
                                       for k in Intrinsics.NAMES])
    else:
        raise ctx.fail("field camera: missing; the prediction needs the intrinsics: give camera in the dataset or "
                       "--result RESULT")
    if "point_guess" in extra:
        pg = _mapping(ctx, extra["point_guess"], "plan.point_guess")
        w_p = _vector(ctx, pg.get("position"), 3, "plan.point_guess.position") * scale
    else:
        w_p = triangulate_point(dataset, m_T_camera, intr)
    return Guess(m_T_camera=m_T_camera, intrinsics=intr, w_p_point=w_p)


def predict_file(path: str | os.PathLike, *, hand_eye_guess: str | os.PathLike | None = None,
                 result: str | os.PathLike | None = None) -> Prediction:
    """``fg-handeye predict``: the prediction for the capture or plan in ``path``."""
    from .result import load_result

    doc = files.read_document(path, "dataset file")
    ds = parse_dataset(doc, path)
    cal = load_result(result) if result is not None else None
    he = read_hand_eye_guess(hand_eye_guess) if hand_eye_guess is not None else None
    return predict_capture(ds, guess_for(ds, doc, m_T_camera=he, calibration=cal))


__all__ = ["Guess", "Plan", "PlanRequest", "Prediction", "Roughness", "Workspace", "candidate_pool", "check_view",
           "csv_text", "guess_point", "layout", "load_request", "order_path", "parse_request", "plan",
           "plan_additions", "predict_capture", "predict_file", "prediction_path", "select", "station_information",
           "write_plan"]
