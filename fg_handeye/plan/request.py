"""The plan request (``shared/spec/plan-v1.md``): read, validated once, SI inside, and written.

The keys a request shares with dataset v1 (``setup``, ``image_size``, ``pixel_sigma``,
``robot_sigma``, ``camera`` with its lens, ``camera_info``) are validated by the dataset reader
itself, on a one-station document holding them, so that both formats accept and refuse the same
values with the same messages.  What a request says of the camera:

- ``camera`` without ``sigma`` (or ``camera_info``): rough intrinsics, estimated by the
  calibration; with ``sigma``: a prior, as in dataset v1;
- a lens (``camera.distortion``, or the lens of a ``camera_info`` file; a camera_info without
  distortion is an explicit zero lens, as in dataset v1): held fixed, or estimated from its
  prior where it gives ``sigma`` (a zero entry holds that coefficient).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..io import files
from ..core.camera import Intrinsics, Lens
from ..solve.closed_form import MIN_ROTATIONS, MIN_TRANSLATIONS
from ..io.dataset import MAX_REACH_M, RobotSigma, Setup, parse_dataset
from ..io.fields import Ctx, choice, format_version, mapping, number, vector
from ..core.geometry import QUAT_NORM_TOL, make_T, matrix_to_quat_xyzw, quat_xyzw_to_matrix
from .model import ray_directions

Array = NDArray[np.float64]

REQUEST_VERSION = 1
#: a plan keeps one more of each motion than the closed form's minimum, so that one lost
#: station does not leave the capture undetermined
MIN_PLAN_TRANSLATIONS = MIN_TRANSLATIONS + 1   # besides the reference (the start)
MIN_PLAN_ROTATIONS = MIN_ROTATIONS + 1
MIN_PLAN_STATIONS = 1 + MIN_PLAN_TRANSLATIONS + MIN_PLAN_ROTATIONS
#: ``guess_sigma``'s defaults (1 sigma, per axis for the hand-eye's rotation and translation):
#: those of the spec's example
DEFAULT_GUESS_SIGMA_ROTATION_DEG = 5.0
DEFAULT_GUESS_SIGMA_TRANSLATION_MM = 10.0
DEFAULT_GUESS_SIGMA_FOCAL_PERCENT = 5.0
#: the largest ``guess_sigma`` the request accepts: beyond, the first-order view of a plan
#: (and a hand-eye guess at all) means nothing
MAX_GUESS_SIGMA = {"rotation_deg": 30.0, "translation_mm": 200.0, "focal_percent": 30.0}


@dataclass(frozen=True, kw_only=True)
class GuessSigma:
    """How far the request's guesses may be off, 1 sigma (``guess_sigma``; SI): the hand-eye
    rotation [rad] and translation [m] per axis (isotropic Gaussian tangents, right perturbation
    of the hand-eye guess), the focal length relative (fx and fy together)."""

    rotation_rad: float = math.radians(DEFAULT_GUESS_SIGMA_ROTATION_DEG)
    translation_m: float = DEFAULT_GUESS_SIGMA_TRANSLATION_MM * 1e-3
    focal: float = DEFAULT_GUESS_SIGMA_FOCAL_PERCENT * 1e-2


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
    lens: Lens | None                       # the lens (held fixed, or estimated from its sigma); None = pinhole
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
    guess_sigma: GuessSigma | None = None    # None: the view kept in the worst case of the rough set (view.Roughness)

    @property
    def name(self) -> str:
        return str(self.path) if self.path is not None else "<request>"


def read_pose(ctx: Ctx, value: Any, name: str, scale: float) -> Array:
    """``{translation, quaternion_xyzw}`` (translation times ``scale`` to metres) as a (4, 4) pose."""
    d = mapping(ctx, value, name)
    for key in ("translation", "quaternion_xyzw"):
        if key not in d:
            raise ctx.fail(f"field {name}.{key}: missing")
    t = vector(ctx, d["translation"], 3, f"{name}.translation")
    _reach(ctx, t * scale, f"{name}.translation")
    q = vector(ctx, d["quaternion_xyzw"], 4, f"{name}.quaternion_xyzw")
    norm = float(np.hypot.reduce(q))  # no overflow for huge entries
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise ctx.fail(f"field {name}.quaternion_xyzw: norm {norm:.6g}, expected 1 (within {QUAT_NORM_TOL:g})")
    return make_T(quat_xyzw_to_matrix(q), t * scale)


def _reach(ctx: Ctx, t_m: Array, name: str) -> None:
    """A translation (m) no robot reaches is an error (millimetres labelled metres, as in dataset.py)."""
    if np.any(np.abs(t_m) > MAX_REACH_M):
        raise ctx.fail(f"field {name}: {np.max(np.abs(t_m)):.4g} m is beyond any robot's reach ({MAX_REACH_M:g} m); "
                       f"is length_unit right?")


def parse_request(doc: Any, path: str | os.PathLike | None = None) -> PlanRequest:
    """Validate a plan request document (``shared/spec/plan-v1.md``).

    Raises
    ------
    InvalidInputError
        A field that does not follow the spec, a start outside the box, a point pixel outside the
        image (or within the margin of its border, or no image of the lens), an impossible margin;
        the message names the field.
    """
    ctx = Ctx(str(path) if path is not None else "<request>")
    format_version(ctx, doc, "fg_handeye_plan_request", REQUEST_VERSION, "a plan request")
    for key in ("setup", "image_size", "hand_eye_guess", "start", "workspace", "margin_px", "pixel_sigma", "stations"):
        if key not in doc:
            raise ctx.fail(f"field {key}: missing")
    unit = choice(ctx, doc.get("length_unit") or "m", "length_unit", ("m", "mm"))
    scale = 1.0 if unit == "m" else 1e-3
    if doc.get("camera") is not None and doc.get("camera_info") is not None:
        raise ctx.fail("field camera_info: give either camera or camera_info, not both")
    if doc.get("camera") is None and doc.get("camera_info") is None:
        raise ctx.fail("field camera: missing (rough intrinsics fx, fy, cx, cy, or camera_info: FILE)")
    # the keys shared with dataset v1 are validated by the dataset reader, on a one-station
    # document holding them (camera_info relative to the request's folder)
    shared = {k: doc[k] for k in ("setup", "image_size", "pixel_sigma", "robot_sigma", "camera", "camera_info")
              if k in doc}
    common = parse_dataset({"fg_handeye": 1, **shared, "stations": [
        {"id": "_", "base_T_flange": {"translation": [0.5, 0.0, 0.5], "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0]}}]},
        path if path is not None else ctx.path)
    setup, image_size, cam = common.setup, common.image_size, common.camera
    assert cam is not None   # camera or camera_info, checked above
    intr, lens = cam.intrinsics, cam.lens
    # camera_info counts as a rough guess of the intrinsics (its lens is held fixed)
    sigma = cam.sigma if doc.get("camera") is not None else None

    m_T_c = read_pose(ctx, doc["hand_eye_guess"], "hand_eye_guess", scale)
    start = mapping(ctx, doc["start"], "start")
    for key in ("base_T_flange", "point_pixel", "point_distance"):
        if key not in start:
            raise ctx.fail(f"field start.{key}: missing")
    T0 = read_pose(ctx, start["base_T_flange"], "start.base_T_flange", scale)
    uv0 = vector(ctx, start["point_pixel"], 2, "start.point_pixel")
    dist = number(ctx, start["point_distance"], "start.point_distance", positive=True) * scale
    if dist > MAX_REACH_M:
        raise ctx.fail(f"field start.point_distance: {dist:.4g} m is beyond any robot's reach; is length_unit right?")

    ws = mapping(ctx, doc["workspace"], "workspace")
    for key in ("box_min", "box_max", "max_tilt_deg"):
        if key not in ws:
            raise ctx.fail(f"field workspace.{key}: missing")
    lo = vector(ctx, ws["box_min"], 3, "workspace.box_min") * scale
    hi = vector(ctx, ws["box_max"], 3, "workspace.box_max") * scale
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
    tilt = number(ctx, ws["max_tilt_deg"], "workspace.max_tilt_deg", positive=True)
    if tilt > 180:
        raise ctx.fail(f"field workspace.max_tilt_deg: expected at most 180, got {tilt:g}")

    margin = number(ctx, doc["margin_px"], "margin_px", nonneg=True)
    w, h = image_size
    if 2 * margin >= min(w, h) - 1:
        raise ctx.fail(f"field margin_px: {margin:g} px leaves no image: it must be below half the image's "
                       f"smaller side ({(min(w, h) - 1) / 2:g} px)")
    if not (margin <= uv0[0] <= w - 1 - margin and margin <= uv0[1] <= h - 1 - margin):
        raise ctx.fail(f"field start.point_pixel: [{uv0[0]:g}, {uv0[1]:g}] lies outside the {w}x{h} image "
                       f"shrunk by margin_px = {margin:g}")
    if lens is not None and not np.all(np.isfinite(ray_directions(intr.vector(), uv0[None], lens))):
        raise ctx.fail(f"field start.point_pixel: [{uv0[0]:g}, {uv0[1]:g}] is no image of the {lens.name} lens "
                       f"(beyond its monotonic radius): no point is seen there")
    n = doc["stations"]
    if isinstance(n, bool) or not isinstance(n, int) or n < MIN_PLAN_STATIONS:
        raise ctx.fail(f"field stations: expected an integer of at least {MIN_PLAN_STATIONS} (the start, "
                       f"{MIN_PLAN_TRANSLATIONS} translations and {MIN_PLAN_ROTATIONS} rotations), got {n!r}")
    gs = _guess_sigma(ctx, doc["guess_sigma"]) if doc.get("guess_sigma") is not None else None
    return PlanRequest(setup=setup, image_size=image_size, intrinsics=intr, camera_sigma=sigma, lens=lens,
                       m_T_camera_guess=m_T_c, base_T_flange_start=T0, point_pixel=uv0, point_distance_m=dist,
                       workspace=Workspace(box_min=lo, box_max=hi, max_tilt_rad=math.radians(tilt)),
                       margin_px=margin, pixel_sigma=common.pixel_sigma, robot_sigma=common.robot_sigma,
                       stations=int(n), length_unit=unit, path=Path(path) if path is not None else None,
                       guess_sigma=gs)


def _guess_sigma(ctx: Ctx, value: Any) -> GuessSigma:
    """``guess_sigma``: a mapping of ``rotation_deg``, ``translation_mm`` (millimetres whatever
    ``length_unit`` says: the key names its unit) and ``focal_percent``, each optional (the
    defaults above), positive and at most :data:`MAX_GUESS_SIGMA`."""
    d = mapping(ctx, value, "guess_sigma")
    unknown = sorted(set(d) - set(MAX_GUESS_SIGMA))
    if unknown:
        raise ctx.fail(f"field guess_sigma.{unknown[0]}: unknown key (expected {', '.join(MAX_GUESS_SIGMA)})")
    got = {"rotation_deg": DEFAULT_GUESS_SIGMA_ROTATION_DEG, "translation_mm": DEFAULT_GUESS_SIGMA_TRANSLATION_MM,
           "focal_percent": DEFAULT_GUESS_SIGMA_FOCAL_PERCENT}
    for key, top in MAX_GUESS_SIGMA.items():
        if key in d:
            got[key] = number(ctx, d[key], f"guess_sigma.{key}", positive=True)
            if got[key] > top:
                raise ctx.fail(f"field guess_sigma.{key}: {got[key]:g} is beyond the {top:g} a plan can keep the "
                               f"point in view for; measure the guess better")
    return GuessSigma(rotation_rad=math.radians(got["rotation_deg"]), translation_m=got["translation_mm"] * 1e-3,
                      focal=got["focal_percent"] * 1e-2)


def load_request(path: str | os.PathLike) -> PlanRequest:
    """Read and validate a plan request (YAML or JSON)."""
    return parse_request(files.read_document(path, "plan request"), path)


def request_to_document(r: PlanRequest) -> dict[str, Any]:
    """The plan request v1 document of ``r`` (metres)."""
    def pose(T: Array) -> dict[str, Any]:
        return {"translation": [float(v) for v in T[:3, 3]],
                "quaternion_xyzw": [float(v) for v in matrix_to_quat_xyzw(T[:3, :3])]}

    cam: dict[str, Any] = r.intrinsics.as_dict()
    if r.camera_sigma is not None:
        cam["sigma"] = [float(v) for v in r.camera_sigma]
    if r.lens is not None:
        cam["distortion"] = r.lens.as_dict()
    doc: dict[str, Any] = {
        "fg_handeye_plan_request": REQUEST_VERSION, "setup": r.setup.value, "length_unit": "m",
        "image_size": list(r.image_size), "camera": cam, "hand_eye_guess": pose(r.m_T_camera_guess),
        "start": {"base_T_flange": pose(r.base_T_flange_start), "point_pixel": [float(v) for v in r.point_pixel],
                  "point_distance": float(r.point_distance_m)},
        "workspace": {"box_min": [float(v) for v in r.workspace.box_min],
                      "box_max": [float(v) for v in r.workspace.box_max],
                      "max_tilt_deg": math.degrees(r.workspace.max_tilt_rad)},
        "margin_px": float(r.margin_px), "pixel_sigma": float(r.pixel_sigma), "stations": int(r.stations)}
    if r.guess_sigma is not None:
        doc["guess_sigma"] = {"rotation_deg": math.degrees(r.guess_sigma.rotation_rad),
                              "translation_mm": r.guess_sigma.translation_m * 1e3,
                              "focal_percent": r.guess_sigma.focal * 1e2}
    if r.robot_sigma is not None:
        doc["robot_sigma"] = {"rotation_deg": math.degrees(r.robot_sigma.rotation_rad),
                              "translation_mm": r.robot_sigma.translation_m * 1e3}
    return doc


__all__ = ["DEFAULT_GUESS_SIGMA_FOCAL_PERCENT", "DEFAULT_GUESS_SIGMA_ROTATION_DEG",
           "DEFAULT_GUESS_SIGMA_TRANSLATION_MM", "GuessSigma", "MAX_GUESS_SIGMA", "MIN_PLAN_ROTATIONS", "MIN_PLAN_STATIONS", "MIN_PLAN_TRANSLATIONS", "PlanRequest", "REQUEST_VERSION",
           "Workspace", "load_request", "parse_request", "read_pose", "request_to_document"]
