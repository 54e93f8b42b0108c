"""Datasets v1 (``shared/spec/dataset-v1.md``): dataclasses, reading, validation, writing.

This is the one place where the file conventions are translated into the code's:

- the file's ``base_T_flange`` is ROS tf ``base_link -> tool0`` (translation + quaternion
  ``[x, y, z, w]``), i.e. already ``a_T_b`` with a = base, b = flange; we store it as a
  (4, 4) matrix in metres (``length_unit: mm`` is converted here, nowhere else);
- ``pixel`` is ``[u, v]`` in OpenCV pixel coordinates (origin at the centre of the top-left
  pixel, u right, v down);
- ``robot_sigma`` is per axis, 1 sigma, in the tangent space of ``base_T_flange`` (right
  perturbation, flange frame); stored in rad and m.

No gtsam, no rerun, no cv2 here.
"""

from __future__ import annotations

import enum
import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import files
from ..core.camera import Intrinsics, Lens, make_lens  # Intrinsics lived here: old imports keep working
from ..errors import InvalidInputError
from .fields import Ctx, choice, format_version, mapping, number, show, vector
from ..core.geometry import QUAT_NORM_TOL, matrix_to_quat_xyzw, quat_xyzw_to_matrix

FORMAT_VERSION = 1
MOTIONS = ("translation", "rotation", "free")
MARKER_TYPES = ("aruco", "dot")
#: no robot arm reaches this far (m): translations beyond it are millimetres labelled metres
MAX_REACH_M = 20.0
#: every flange pose within this distance of the base (mm) means metres labelled millimetres
MIN_REACH_MM = 10.0


class Setup(str, enum.Enum):
    """Where the camera is: it picks the moving frame ``w_T_m[i]`` (METHOD.md)."""

    EYE_IN_HAND = "eye_in_hand"
    EYE_TO_HAND = "eye_to_hand"

    @property
    def hand_eye_frame(self) -> str:
        return "flange_T_camera" if self is Setup.EYE_IN_HAND else "base_T_camera"

    @property
    def point_frame(self) -> str:
        return "base" if self is Setup.EYE_IN_HAND else "flange"


@dataclass(frozen=True, kw_only=True)
class CameraPrior:
    """Known intrinsics; ``sigma`` (fx, fy, skew, cx, cy std-devs, px) None = hold them fixed.

    ``lens``: the known lens (``camera.distortion`` or a ``camera_info`` file); its own
    ``sigma`` None = held fixed.  None = the file gives no lens (an ideal pinhole unless the
    calibration is asked to estimate one)."""

    intrinsics: Intrinsics
    sigma: NDArray[np.float64] | None = None
    lens: Lens | None = None


@dataclass(frozen=True, kw_only=True)
class RobotSigma:
    """Repeatability of the reached pose about the commanded one (1 sigma per axis)."""

    rotation_rad: float
    translation_m: float


@dataclass(frozen=True, kw_only=True)
class Marker:
    """What to detect in a station's image (the spec's ``marker`` section)."""

    type: str                      # aruco | dot
    dictionary: str | None = None  # aruco: an OpenCV predefined dictionary name
    id: int | None = None          # aruco: the marker id
    polarity: str = "dark"         # dot: dark | bright


@dataclass(frozen=True, kw_only=True)
class Station:
    """One commanded robot pose and what the camera saw there."""

    id: str
    base_T_flange: NDArray[np.float64]        # (4, 4) commanded pose [m]
    uv_px: NDArray[np.float64] | None = None  # (2,) observed fixed point [px]; None if none
    image: str | None = None                  # image path, relative to the dataset file
    motion: str | None = None                 # the file's hint: translation | rotation | free
    corners: NDArray[np.float64] | None = None  # (k, 3) [index, u, v] for a target dataset
    detection: dict[str, Any] | None = None   # what the detector said: {status, quality}


@dataclass(frozen=True, kw_only=True)
class Dataset:
    """A validated dataset, SI units inside (metres, radians)."""

    setup: Setup
    image_size: tuple[int, int]                 # (width, height) [px]
    stations: tuple[Station, ...]
    pixel_sigma: float | None = None            # [px], None = estimate from the residuals
    robot_sigma: RobotSigma | None = None       # None = commanded poses are exact
    camera: CameraPrior | None = None
    marker: Marker | None = None
    length_unit: str = "m"                      # the file's unit (values here are in metres)
    path: Path | None = None                    # where it was read from
    target: Any = None                          # the parsed target section (fg_handeye.core.target), or None

    @property
    def name(self) -> str:
        return str(self.path) if self.path is not None else "<dataset>"

    def base_T_flange(self) -> NDArray[np.float64]:
        """(n, 4, 4) commanded poses [m]."""
        return np.stack([s.base_T_flange for s in self.stations])

    def uv_px(self) -> NDArray[np.float64]:
        """(n, 2) observed pixels, NaN where a station has none."""
        out = np.full((len(self.stations), 2), np.nan)
        for i, s in enumerate(self.stations):
            if s.uv_px is not None:
                out[i] = s.uv_px
        return out

    def with_pixels(self, uv_px: list[NDArray[np.float64] | None]) -> "Dataset":
        """A copy with the stations' pixels replaced (e.g. by detections)."""
        st = tuple(replace(s, uv_px=None if uv is None else np.asarray(uv, float))
                   for s, uv in zip(self.stations, uv_px))
        return replace(self, stations=st)


def moving_frame(setup: Setup, base_T_flange: NDArray[np.float64]) -> NDArray[np.float64]:
    """``w_T_m[i]`` of METHOD.md: ``base_T_flange`` (eye-in-hand) or ``flange_T_base`` (eye-to-hand)."""
    from ..core.geometry import inv_T

    return base_T_flange if Setup(setup) is Setup.EYE_IN_HAND else inv_T(base_T_flange)


# --------------------------------------------------------------------------- reading


# the field validators (file, station and field in every message) live in fields.py, shared
# with the result and plan request readers
_Ctx, _number, _vector, _show, _mapping, _choice = Ctx, number, vector, show, mapping, choice


def _lens(ctx: _Ctx, value: Any, name: str) -> Lens:
    """``camera.distortion``: ``{model, coefficients[, sigma]}`` (camera.py validates)."""
    d = _mapping(ctx, value, name)
    for key in ("model", "coefficients"):
        if d.get(key) is None:
            raise ctx.fail(f"field {name}.{key}: missing")
    try:
        return make_lens(d["model"], d["coefficients"], d.get("sigma"))
    except ValueError as e:  # the message starts with the sub-field: model / coefficients / sigma
        raise ctx.fail(f"field {name}.{e}") from None


def _camera_info(ctx: _Ctx, value: Any, path: str | os.PathLike | None,
                 image_size: tuple[int, int], field: str = "field camera_info") -> CameraPrior:
    """``camera_info: FILE``, relative to the dataset file; its values are held fixed."""
    from .camera_info import read_camera_info

    if not isinstance(value, (str, os.PathLike)) or not str(value):
        raise ctx.fail(f"{field}: expected a file path, got {_show(value)}")
    folder = Path(path).parent if path is not None else Path(".")
    try:
        info = read_camera_info(folder / value)
    except InvalidInputError as e:
        raise ctx.fail(f"{field}: {e}") from None
    if info.image_size != image_size:
        raise ctx.fail(f"{field}: {value} is for {info.image_size[0]}x{info.image_size[1]} "
                       f"images, the dataset's image_size is {image_size[0]}x{image_size[1]}")
    # held fixed, the lens too: a file without distortion says "no lens", so the dataset carries
    # an explicit zero plumb_bob rather than None (None leaves the lens to the calibration)
    lens = info.lens if info.lens is not None else make_lens("plumb_bob", [0.0] * 5)
    return CameraPrior(intrinsics=info.intrinsics, sigma=None, lens=lens)


def parse_dataset(doc: Any, path: str | os.PathLike | None = None) -> Dataset:
    """Validate a parsed dataset document and build a :class:`Dataset` (SI units).

    Raises
    ------
    InvalidInputError
        On any field that does not follow the spec; the message names the file, the
        station and the field.
    """
    ctx = _Ctx(str(path) if path is not None else "<dataset>")
    if not isinstance(doc, dict):
        raise ctx.fail(f"expected a mapping with the key fg_handeye, got {_show(doc)}")
    format_version(ctx, doc, "fg_handeye", FORMAT_VERSION, "a dataset")
    if "setup" not in doc:
        raise ctx.fail("field setup: missing (eye_in_hand or eye_to_hand)")
    setup = Setup(_choice(ctx, doc["setup"], "setup", tuple(s.value for s in Setup)))
    unit = doc.get("length_unit", "m")
    unit = _choice(ctx, "m" if unit is None else unit, "length_unit", ("m", "mm"))
    scale = 1.0 if unit == "m" else 1e-3

    if "image_size" not in doc:
        raise ctx.fail("field image_size: missing ([width, height] in pixels)")
    wh = doc["image_size"]
    if (not isinstance(wh, (list, tuple)) or len(wh) != 2
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v))
                   or float(v) != int(v) or v <= 0 for v in wh)):
        raise ctx.fail(f"field image_size: expected [width, height], two positive integers, got {_show(wh)}")
    image_size = (int(wh[0]), int(wh[1]))

    pixel_sigma = doc.get("pixel_sigma")
    if pixel_sigma is not None:
        pixel_sigma = _number(ctx, pixel_sigma, "pixel_sigma", positive=True)

    robot_sigma = None
    if doc.get("robot_sigma") is not None:
        rs = _mapping(ctx, doc["robot_sigma"], "robot_sigma")
        for key in ("rotation_deg", "translation_mm"):
            if key not in rs:
                raise ctx.fail(f"field robot_sigma.{key}: missing")
        rot = _number(ctx, rs["rotation_deg"], "robot_sigma.rotation_deg", nonneg=True)
        tra = _number(ctx, rs["translation_mm"], "robot_sigma.translation_mm", nonneg=True)
        if rot > 0 or tra > 0:
            robot_sigma = RobotSigma(rotation_rad=math.radians(rot), translation_m=tra * 1e-3)

    camera = None
    if doc.get("camera") is not None:
        cam = _mapping(ctx, doc["camera"], "camera")
        vals = {}
        for key in Intrinsics.NAMES:
            if key not in cam:
                if key == "skew":
                    vals[key] = 0.0
                    continue
                raise ctx.fail(f"field camera.{key}: missing")
            vals[key] = _number(ctx, cam[key], f"camera.{key}")
        for key in ("fx", "fy"):
            if vals[key] <= 0:
                raise ctx.fail(f"field camera.{key}: expected a positive focal length, got {vals[key]:g}")
        sigma = None
        if cam.get("sigma") is not None:
            sigma = _vector(ctx, cam["sigma"], 5, "camera.sigma")
            if np.any(sigma < 0):
                raise ctx.fail("field camera.sigma: std-devs must be non-negative")
        lens = None
        if cam.get("distortion") is not None:
            lens = _lens(ctx, cam["distortion"], "camera.distortion")
        camera = CameraPrior(intrinsics=Intrinsics(**vals), sigma=sigma, lens=lens)
    if doc.get("camera_info") is not None:
        if camera is not None:
            raise ctx.fail("field camera_info: given together with camera; give one of them (camera_info "
                           "holds its values fixed; for a prior with std-devs use camera)")
        camera = _camera_info(ctx, doc["camera_info"], path, image_size)

    marker = None
    if doc.get("marker") is not None:
        mk = _mapping(ctx, doc["marker"], "marker")
        mtype = _choice(ctx, mk.get("type"), "marker.type", MARKER_TYPES)
        if mtype == "aruco":
            dictionary = mk.get("dictionary")
            if not isinstance(dictionary, str) or not dictionary.startswith("DICT_"):
                raise ctx.fail(f"field marker.dictionary: expected an OpenCV dictionary name such as "
                               f"DICT_4X4_50, got {_show(dictionary)}")
            mid = mk.get("id")
            if isinstance(mid, bool) or not isinstance(mid, int) or mid < 0:
                raise ctx.fail(f"field marker.id: expected a non-negative integer, got {_show(mid)}")
            marker = Marker(type=mtype, dictionary=dictionary, id=mid)
        else:
            pol = _choice(ctx, mk.get("polarity", "dark"), "marker.polarity", ("dark", "bright"))
            marker = Marker(type=mtype, polarity=pol)

    target = doc.get("target")
    if target is not None:  # the parsed target object (fg_handeye.core.target)
        from ..core.target import parse_target

        target = parse_target(_mapping(ctx, target, "target"), scale, ctx.fail)

    raw = doc.get("stations")
    if not isinstance(raw, list) or not raw:
        raise ctx.fail(f"field stations: expected a non-empty list, got {_show(raw)}")
    seen: dict[str, int] = {}
    w, h = image_size
    n = len(raw)
    t_all = np.empty((n, 3))
    q_all = np.empty((n, 4))
    fields: list[tuple[str, str | None, NDArray[np.float64] | None, str | None, NDArray[np.float64] | None]] = []
    for k, st in enumerate(raw):
        label = f"#{k}"
        if not isinstance(st, dict):
            raise ctx.fail(f"expected a mapping, got {_show(st)}", label)
        sid = st.get("id")
        if isinstance(sid, bool) or not isinstance(sid, (str, int)) or str(sid) == "":
            raise ctx.fail(f"field id: expected a non-empty string, got {_show(sid)}", label)
        sid = str(sid)
        if sid in seen:
            raise ctx.fail(f"field id: duplicate station id (also station #{seen[sid]})", f"{sid} (#{k})")
        seen[sid] = k
        if "base_T_flange" not in st or st["base_T_flange"] is None:
            raise ctx.fail("field base_T_flange: missing", sid)
        pose = _mapping(ctx, st["base_T_flange"], "base_T_flange", sid)
        for key in ("translation", "quaternion_xyzw"):
            if key not in pose:
                raise ctx.fail(f"field base_T_flange.{key}: missing", sid)
        t_all[k] = _vector(ctx, pose["translation"], 3, "base_T_flange.translation", sid)
        q_all[k] = quat_xyzw = _vector(ctx, pose["quaternion_xyzw"], 4, "base_T_flange.quaternion_xyzw", sid)
        norm = float(np.hypot.reduce(quat_xyzw))  # no overflow for huge entries
        if abs(norm - 1.0) > QUAT_NORM_TOL:
            raise ctx.fail(f"field base_T_flange.quaternion_xyzw: norm {norm:.6g}, expected 1 "
                           f"(within {QUAT_NORM_TOL:g})", sid)

        motion = st.get("motion")
        if motion is not None:
            motion = _choice(ctx, motion, "motion", MOTIONS, sid)

        uv = None
        if st.get("pixel") is not None:
            uv = _vector(ctx, st["pixel"], 2, "pixel", sid)
            # a pixel centre lies in [0, w-1] x [0, h-1]; allow the half-pixel border
            if not (-0.5 <= uv[0] <= w - 0.5 and -0.5 <= uv[1] <= h - 0.5):
                raise ctx.fail(f"field pixel: [{uv[0]:g}, {uv[1]:g}] lies outside the "
                               f"{w}x{h} image", sid)
        image = st.get("image")
        if image is not None and (not isinstance(image, str) or not image):
            raise ctx.fail(f"field image: expected a file path, got {_show(image)}", sid)

        corners = None
        if st.get("corners") is not None:
            c = st["corners"]
            if not isinstance(c, list) or not c:
                raise ctx.fail(f"field corners: expected a list of [k, u, v], got {_show(c)}", sid)
            corners = np.stack([_vector(ctx, row, 3, f"corners[{j}]", sid) for j, row in enumerate(c)])
            if target is None:
                raise ctx.fail("field corners: given, but the dataset has no target section", sid)
            from ..core.target import check_corners

            corners = check_corners(target, corners, sid, ctx.fail, image_size)
        fields.append((sid, motion, uv, image, corners))

    # units that contradict length_unit: a flange pose metres away (or within a centimetre)
    with np.errstate(over="ignore"):
        reaches = np.linalg.norm(t_all, axis=1)
    reach = float(np.max(reaches))
    if unit == "m" and reach > MAX_REACH_M:
        far = fields[int(np.argmax(reaches))][0]
        raise ctx.fail(f"field length_unit: the translations reach {reach:.4g} m (station {far}), which "
                       f"looks like millimetres: set length_unit: mm")
    if unit == "mm" and reach < MIN_REACH_MM:
        raise ctx.fail(f"field length_unit: every translation is within {reach:.3g} mm of the base, "
                       f"which looks like metres: set length_unit: m")
    # one vectorised conversion for all poses (10,000 stations: 20 ms instead of 200)
    T_all = np.zeros((n, 4, 4))
    T_all[:, :3, :3] = quat_xyzw_to_matrix(q_all)
    T_all[:, :3, 3] = t_all * scale
    T_all[:, 3, 3] = 1.0
    stations = [Station(id=sid, base_T_flange=T_all[k], uv_px=uv, image=image, motion=motion, corners=corners)
                for k, (sid, motion, uv, image, corners) in enumerate(fields)]

    if any(s.image is not None and s.uv_px is None for s in stations) and marker is None and target is None:
        first = next(s for s in stations if s.image is not None and s.uv_px is None)
        raise ctx.fail("field image: given without a pixel, but the dataset has no marker section "
                       "(nor a target section) saying what to detect", first.id)

    return Dataset(setup=setup, image_size=image_size, stations=tuple(stations),
                   pixel_sigma=pixel_sigma, robot_sigma=robot_sigma, camera=camera, marker=marker,
                   length_unit=unit, path=Path(path) if path is not None else None, target=target)


def load_dataset(path: str | os.PathLike) -> Dataset:
    """Read and validate a v1 dataset (YAML or JSON, by extension).

    Raises
    ------
    InvalidInputError
        The file is missing or unreadable, or a field does not follow the spec.
    """
    return parse_dataset(files.read_document(path, "dataset file"), path)


def with_camera_info(ds: Dataset, camera_info: str | os.PathLike) -> Dataset:
    """The dataset with its camera from a ROS camera_info file (``--camera-info FILE``; the
    path as given, not relative to the dataset), held fixed.

    Raises
    ------
    InvalidInputError
        The dataset already has a camera (``camera`` or ``camera_info``), or the file is
        missing, malformed or for another image size.
    """
    ctx = _Ctx(ds.name)
    if ds.camera is not None:
        raise ctx.fail(f"--camera-info {camera_info}: the dataset already gives the camera (camera or "
                       f"camera_info); give one of them")
    return replace(ds, camera=_camera_info(ctx, camera_info, None, ds.image_size,
                                           field=f"--camera-info {camera_info}"))


# --------------------------------------------------------------------------- writing


def dataset_to_document(ds: Dataset) -> dict[str, Any]:
    """The v1 document of a dataset, in its ``length_unit``."""
    scale = 1.0 if ds.length_unit == "m" else 1e3
    doc: dict[str, Any] = {"fg_handeye": FORMAT_VERSION, "setup": ds.setup.value,
                           "length_unit": ds.length_unit, "image_size": list(ds.image_size)}
    if ds.pixel_sigma is not None:
        doc["pixel_sigma"] = float(ds.pixel_sigma)
    if ds.robot_sigma is not None:
        doc["robot_sigma"] = {"rotation_deg": math.degrees(ds.robot_sigma.rotation_rad),
                              "translation_mm": ds.robot_sigma.translation_m * 1e3}
    if ds.camera is not None:
        cam: dict[str, Any] = ds.camera.intrinsics.as_dict()
        if ds.camera.sigma is not None:
            cam["sigma"] = [float(s) for s in ds.camera.sigma]
        if ds.camera.lens is not None:
            cam["distortion"] = ds.camera.lens.as_dict()
        doc["camera"] = cam
    if ds.marker is not None:
        m = ds.marker
        doc["marker"] = ({"type": "aruco", "dictionary": m.dictionary, "id": m.id} if m.type == "aruco"
                         else {"type": "dot", "polarity": m.polarity})
    if ds.target is not None and ds.target.to_document() is not None:
        doc["target"] = ds.target.to_document(scale)
    stations = []
    for s in ds.stations:
        d: dict[str, Any] = {"id": s.id}
        if s.motion is not None:
            d["motion"] = s.motion
        d["base_T_flange"] = {"translation": [float(v) * scale for v in s.base_T_flange[:3, 3]],
                              "quaternion_xyzw": [float(v) for v in matrix_to_quat_xyzw(s.base_T_flange[:3, :3])]}
        d["pixel"] = None if s.uv_px is None else [float(v) for v in s.uv_px]
        if s.image is not None:
            d["image"] = s.image
        if s.corners is not None:
            d["corners"] = [[int(r[0]), float(r[1]), float(r[2])] for r in s.corners]
        if s.detection is not None:
            d["detection"] = s.detection
        stations.append(d)
    doc["stations"] = stations
    return doc


def save_dataset(ds: Dataset, path: str | os.PathLike) -> None:
    """Write a v1 dataset atomically (YAML or JSON by extension)."""
    files.write_document(dataset_to_document(ds), path)


__all__ = ["Setup", "Intrinsics", "CameraPrior", "RobotSigma", "Marker", "Station", "Dataset",
           "load_dataset", "parse_dataset", "save_dataset", "dataset_to_document", "with_camera_info"]
