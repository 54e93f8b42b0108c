"""ROS bags to datasets v1: the only module that imports ``rosbags``.

``import_bag`` reads a ROS 1 ``.bag`` file or a ROS 2 bag folder (sqlite3 or mcap) in two
streaming passes and writes a dataset folder (``dataset.yaml`` + ``images/``):

1. poses, image stamps and the first camera_info (no image is kept in memory);
2. the chosen images only (one indexed read each), decoded and written one at a time.

ROS conventions are translated here and nowhere else:

- a ``geometry_msgs/TransformStamped`` on ``/tf`` or ``/tf_static`` is ``parent_T_child`` with
  parent = ``header.frame_id`` and child = ``child_frame_id`` (``p_parent = T p_child``), in
  metres, quaternion ``[x, y, z, w]``; ``base_T_flange`` is composed along the tf tree
  (``inv(anc_T_base) @ anc_T_flange`` through the nearest common ancestor);
- a ``geometry_msgs/PoseStamped`` on ``--pose-topic`` is ``frame_T_flange`` with frame =
  ``header.frame_id`` (the base);
- ``sensor_msgs/CameraInfo.K`` is the row-major 3x3 ``[[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``
  (ROS 1 names it ``K``/``D``, ROS 2 ``k``/``d``); ``distortion_model`` plumb_bob,
  rational_polynomial and equidistant are the spec's model names one to one;
- every time is the message's ``header.stamp`` (not the bag's receive time), in ns.

Between poses a link's transform is interpolated (linear translation, slerp rotation); no pose
is extrapolated past a link's first or last sample.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import tempfile
import time
from array import array
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from numpy.typing import NDArray

from ..io import files
from ..io.dataset import Dataset, Marker, Setup, Station, dataset_to_document, CameraPrior, Intrinsics
from ..errors import InvalidInputError
from .frames import Track, tf_chain, compose_chain, poses_from_xyz_quat, still_runs

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
DATASET_NAME = "dataset.yaml"
#: ROS distortion_model -> coefficient counts the spec's model accepts
DISTORTION_COEFFS = {"plumb_bob": (4, 5), "rational_polynomial": (8,), "equidistant": (4,)}
#: a run shorter than --min-still-s but at least this share of it is reported as a skipped
#: stretch; shorter runs are motion (an arm passing slowly through the tolerance)
SHORT_STILL_SHARE = 0.25
#: zlib level of the PNGs written from raw images: 1 is ~6x faster than 9 for ~7 % larger files
PNG_COMPRESSION = 1
QUAT_TOL = 1e-3  # as the spec's: a quaternion whose norm is off by more is an input error


@dataclass(frozen=True, kw_only=True)
class ImportOptions:
    """How to read a bag (``fg-handeye import-bag``'s options)."""

    setup: Setup = Setup.EYE_IN_HAND
    image_topic: str | None = None        # None: the bag's only image topic
    camera_info_topic: str | None = None  # None: <image namespace>/camera_info, else the only one
    pose_topic: str | None = None         # PoseStamped instead of /tf
    base_frame: str | None = None         # None: base_link (tf), header.frame_id (pose topic)
    flange_frame: str = "tool0"
    still_mm: float = 0.5                 # a still stretch stays within this of its first pose
    still_deg: float = 0.1
    min_still_s: float = 0.5
    max_offset_ms: float = 50.0           # image stamp to the nearest pose sample, at most
    marker: Marker | None = None
    target: dict[str, Any] | None = None
    force: bool = False                   # replace an existing output folder


@dataclass(frozen=True, kw_only=True)
class StationInfo:
    """Where a station came from in the bag."""

    id: str
    stamp_ns: int          # the image's header stamp
    time_s: float          # the same, from the bag's first message
    pose_offset_ms: float  # image stamp to the farthest of the nearest samples of each moving link
    still_s: float         # duration of its still stretch
    image: str             # path relative to the dataset


@dataclass(frozen=True, kw_only=True)
class Skipped:
    """A still stretch that gave no station, and why."""

    start_s: float  # from the bag's first message
    end_s: float
    reason: str


@dataclass(frozen=True, kw_only=True)
class BagImport:
    """What ``import_bag`` wrote and found."""

    bag: Path
    dataset_path: Path
    dataset: Dataset
    stations: tuple[StationInfo, ...]
    skipped: tuple[Skipped, ...]
    n_images: int
    n_pose_samples: int
    image_topic: str
    pose_source: str
    camera_note: str
    image_frame: str | None = None   # the images' header.frame_id: the export's child frame
    notes: tuple[str, ...] = ()
    timings_s: dict[str, float] = field(default_factory=dict)  # poses_and_stamps, images [s]

    def summary(self) -> str:
        lines = [f"imported {self.bag}: {len(self.stations)} stations from {self.n_images} images on "
                 f"{self.image_topic} and {self.n_pose_samples} poses ({self.pose_source})",
                 f"camera: {self.camera_note}"]
        for s in self.stations:
            lines.append(f"  {s.id}: {s.image} at {s.time_s:.3f} s, still {s.still_s:.2f} s, "
                         f"pose offset {s.pose_offset_ms:.1f} ms")
        for k in self.skipped:
            lines.append(f"  skipped stretch {k.start_s:.2f}-{k.end_s:.2f} s: {k.reason}")
        lines += [f"note: {n}" for n in self.notes]
        if self.image_frame:
            lines.append(f"the images are in frame {self.image_frame}: export the result with "
                         f"--child-frame {self.image_frame}")
        lines.append(f"wrote {self.dataset_path}")
        return "\n".join(lines)


# --------------------------------------------------------------------------- reading


def _frame(name: str) -> str:
    return name[1:] if name.startswith("/") else name  # tf1 frame ids may start with '/'


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


class BagReader:
    """An open bag: its connections by topic, and messages that name their topic when unreadable."""

    def __init__(self, path: Path) -> None:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.typesys import Stores, get_typestore

        self.path = path
        self._error = AnyReaderError
        if path.is_file() and path.suffix in (".db3", ".mcap"):
            path = path.parent   # a ROS 2 bag is its folder
        if not path.exists():
            raise InvalidInputError(f"{self.path}: no such bag")
        if path.is_dir() and not (path / "metadata.yaml").is_file():
            raise InvalidInputError(f"{self.path}: not a ROS 2 bag folder (no metadata.yaml)")
        if path.is_file() and path.suffix != ".bag":
            raise InvalidInputError(f"{self.path}: expected a ROS 1 .bag file or a ROS 2 bag folder")
        try:
            self.reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            self.reader.open()
        except (AnyReaderError, OSError, ValueError, KeyError) as e:
            raise InvalidInputError(f"{self.path}: cannot read the bag: {e}") from None
        self.topics: dict[str, list[Any]] = {}
        for c in self.reader.connections:
            self.topics.setdefault(c.topic, []).append(c)
        self.start_ns = int(self.reader.start_time) if self.reader.connections else 0

    def close(self) -> None:
        self.reader.close()

    def types(self, topic: str) -> set[str]:
        return {c.msgtype for c in self.topics.get(topic, [])}

    def topics_of(self, types: tuple[str, ...]) -> list[str]:
        return sorted(t for t, cs in self.topics.items() if any(c.msgtype in types for c in cs))

    def require(self, topic: str, types: tuple[str, ...], option: str) -> list[Any]:
        """The connections of ``topic``; a missing topic or a wrong type names it."""
        if topic not in self.topics:
            have = ", ".join(self.topics_of(types)) or "none"
            raise InvalidInputError(f"{self.path}: topic {topic} ({option}) is not in the bag "
                                    f"(topics of type {'/'.join(t.split('/')[-1] for t in types)}: {have})")
        bad = self.types(topic) - set(types)
        if bad:
            raise InvalidInputError(f"{self.path}: topic {topic} ({option}) carries {', '.join(sorted(bad))}, "
                                    f"expected {' or '.join(types)}")
        return self.topics[topic]

    def messages(self, connections: list[Any], start: int | None = None,
                 stop: int | None = None) -> Iterator[tuple[Any, int, Any]]:
        """(connection, bag time [ns], message) in bag-time order."""
        it = self.reader.messages(connections=connections, start=start, stop=stop)
        while True:
            try:
                conn, t, raw = next(it)
            except StopIteration:
                return
            except Exception as e:  # a damaged chunk or index inside rosbags
                raise InvalidInputError(f"{self.path}: cannot read the bag's messages: {e}") from None
            try:
                msg = self.reader.deserialize(raw, conn.msgtype)
            except self._error as e:
                raise InvalidInputError(f"{self.path}: topic {conn.topic}: unreadable {conn.msgtype} message at "
                                        f"{(t - self.start_ns) * 1e-9:.3f} s: {e}") from None
            yield conn, t, msg


def _check_quat(bag: BagReader, topic: str, what: str, t_ns: int, q: tuple[float, ...]) -> None:
    norm = math.sqrt(sum(v * v for v in q))
    if not math.isfinite(norm) or abs(norm - 1.0) > QUAT_TOL:
        raise InvalidInputError(f"{bag.path}: topic {topic}: {what} at {(t_ns - bag.start_ns) * 1e-9:.3f} s: "
                                f"rotation quaternion has norm {norm:.6g}, expected 1")


@dataclass
class FirstPass:
    """What the first pass keeps: poses, image stamps, the first camera_info."""

    tracks: dict[tuple[str, str], Track] = field(default_factory=dict)  # (parent, child) -> samples
    static: dict[tuple[str, str], Array] = field(default_factory=dict)   # (parent, child) -> parent_T_child
    image_stamps: array = field(default_factory=lambda: array("q"))
    image_times: array = field(default_factory=lambda: array("q"))       # bag times, for pass 2
    image_frame: str | None = None     # header.frame_id of the first image
    camera_info: Any = None
    camera_info_changed: bool = False
    pose_frame: str | None = None


def _read_poses_and_stamps(bag: BagReader, opt: ImportOptions, image_conns: list[Any], info_conns: list[Any],
                           pose_conns: list[Any], tf_conns: list[Any], static_conns: list[Any]) -> FirstPass:
    p = FirstPass()
    image_ids = {id(c) for c in image_conns}
    info_ids = {id(c) for c in info_conns}
    pose_ids = {id(c) for c in pose_conns}
    static_ids = {id(c) for c in static_conns}
    for conn, t_bag, msg in bag.messages(image_conns + info_conns + pose_conns + tf_conns + static_conns):
        cid = id(conn)
        if cid in image_ids:
            stamp = _stamp(msg.header)
            if conn.msgtype == IMAGE_TYPES[0]:
                _check_raw(bag, conn.topic, stamp, msg)
            p.image_stamps.append(stamp)
            p.image_times.append(t_bag)
            if p.image_frame is None:
                p.image_frame = _frame(msg.header.frame_id)
        elif cid in info_ids:
            if p.camera_info is None:
                p.camera_info = msg
            elif not np.array_equal(_k(msg), _k(p.camera_info)):
                p.camera_info_changed = True
        elif cid in pose_ids:
            stamp = _stamp(msg.header)
            pos, ori = msg.pose.position, msg.pose.orientation
            q = (ori.x, ori.y, ori.z, ori.w)
            _check_quat(bag, conn.topic, "pose", stamp, q)
            frame = _frame(msg.header.frame_id)
            if p.pose_frame is None:
                p.pose_frame = frame
            elif frame != p.pose_frame:
                raise InvalidInputError(f"{bag.path}: topic {conn.topic}: header.frame_id changes from "
                                        f"{p.pose_frame!r} to {frame!r}")
            p.tracks.setdefault(("", ""), Track()).add(stamp, (pos.x, pos.y, pos.z), q)
        else:
            is_static = cid in static_ids
            for tf in msg.transforms:
                parent, child = _frame(tf.header.frame_id), _frame(tf.child_frame_id)
                tr, ro = tf.transform.translation, tf.transform.rotation
                q = (ro.x, ro.y, ro.z, ro.w)
                stamp = _stamp(tf.header)
                _check_quat(bag, conn.topic, f"transform {parent} -> {child}", stamp, q)
                if is_static:
                    p.static[(parent, child)] = poses_from_xyz_quat(np.array([[tr.x, tr.y, tr.z]]), np.array([q]))[0]
                else:
                    p.tracks.setdefault((parent, child), Track()).add(stamp, (tr.x, tr.y, tr.z), q)
    for track in p.tracks.values():
        track.freeze()
    return p


def _check_raw(bag: BagReader, topic: str, stamp: int, msg: Any) -> None:
    need = int(msg.step) * int(msg.height)
    if msg.height <= 0 or msg.width <= 0 or len(msg.data) < need:
        raise InvalidInputError(f"{bag.path}: topic {topic}: unreadable image at {(stamp - bag.start_ns) * 1e-9:.3f} s: "
                                f"{len(msg.data)} bytes of data for {msg.height} rows of {msg.step} bytes")


def _k(info: Any) -> Array:
    return np.asarray(info.K if hasattr(info, "K") else info.k, dtype=np.float64)


# --------------------------------------------------------------------------- the tf chain


# --------------------------------------------------------------------------- still stretches


# --------------------------------------------------------------------------- images


def _decode_raw(bag: BagReader, topic: str, stamp: int, msg: Any) -> NDArray[np.uint8]:
    """A raw ``sensor_msgs/Image`` as a uint8 (h, w) grey or (h, w, 3) BGR array."""
    enc = msg.encoding.lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    rows = np.asarray(msg.data, dtype=np.uint8)[: h * step].reshape(h, step)
    if enc in ("mono8", "8uc1"):
        return np.ascontiguousarray(rows[:, :w])
    if enc in ("bgr8", "rgb8", "8uc3", "bgra8", "rgba8", "8uc4"):
        c = 4 if enc in ("bgra8", "rgba8", "8uc4") else 3
        img = rows[:, : w * c].reshape(h, w, c)[:, :, :3]
        return np.ascontiguousarray(img[:, :, ::-1] if enc.startswith("rgb") else img)
    if enc in ("mono16", "16uc1"):
        dt = np.dtype(">u2" if msg.is_bigendian else "<u2")
        img = rows[:, : w * 2].copy().view(dt).reshape(h, w).astype(np.float64)
        # the detector works on 8 bits: stretch [0, max] of the image linearly onto [0, 255]
        top = float(img.max())
        return np.rint(img * (255.0 / top)).astype(np.uint8) if top > 0 else np.zeros((h, w), np.uint8)
    raise InvalidInputError(f"{bag.path}: topic {topic}: image encoding {msg.encoding!r} at "
                            f"{(stamp - bag.start_ns) * 1e-9:.3f} s is not supported "
                            f"(mono8, bgr8, rgb8, bgra8, rgba8, mono16, 16UC1)")


def _compressed_kind(data: bytes) -> str | None:
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    if data[:3] == b"\xff\xd8\xff":
        return "jpg"
    return None


def _compressed_size(data: bytes, kind: str) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR or a JPEG's SOFn header, None if not found."""
    if kind == "png":
        return (int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")) if len(data) >= 24 else None
    k = 2
    while k + 9 < len(data):
        if data[k] != 0xFF:
            return None
        marker = data[k + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            k += 2
            continue
        length = int.from_bytes(data[k + 2:k + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return int.from_bytes(data[k + 7:k + 9], "big"), int.from_bytes(data[k + 5:k + 7], "big")
        k += 2 + length
    return None


def _write_image(bag: BagReader, topic: str, conn_type: str, stamp: int, msg: Any, folder: Path,
                 sid: str) -> tuple[str, tuple[int, int]]:
    """Write one image into ``folder/images``; returns its relative path and (width, height)."""
    where = f"{bag.path}: topic {topic}: image at {(stamp - bag.start_ns) * 1e-9:.3f} s"
    if conn_type == IMAGE_TYPES[0]:
        from ..vision.render_marker import write_image  # PNG encoding is OpenCV's (vision/render_marker.py)

        img = _decode_raw(bag, topic, stamp, msg)
        name = f"images/{sid}.png"
        write_image(folder / name, img, png_compression=PNG_COMPRESSION)
        return name, (img.shape[1], img.shape[0])
    data = np.asarray(msg.data, dtype=np.uint8).tobytes()
    kind = _compressed_kind(data)
    size = _compressed_size(data, kind) if kind else None
    if kind is None or size is None:
        raise InvalidInputError(f"{where}: format {msg.format!r}: not a PNG or JPEG stream")
    name = f"images/{sid}.{kind}"
    (folder / name).write_bytes(data)
    return name, size


# --------------------------------------------------------------------------- camera_info


def _camera(bag: BagReader, topic: str, info: Any) -> tuple[dict[str, Any] | None, str]:
    """The dataset's ``camera`` section from a CameraInfo (None where it is uncalibrated)."""
    K = _k(info)
    D = np.asarray(info.D if hasattr(info, "D") else info.d, dtype=np.float64)
    if K.shape != (9,) or not np.all(np.isfinite(K)):
        raise InvalidInputError(f"{bag.path}: topic {topic}: field K: expected 9 finite numbers")
    if K[0] == 0 and K[4] == 0:
        return None, f"{topic} gives K = 0 (an uncalibrated camera): no camera section, intrinsics estimated"
    if K[0] <= 0 or K[4] <= 0 or K[3] != 0 or K[6] != 0 or K[7] != 0 or K[8] != 1:
        raise InvalidInputError(f"{bag.path}: topic {topic}: field K: {K.tolist()} is not a camera matrix "
                                f"[[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    roi = info.roi
    if int(info.binning_x) > 1 or int(info.binning_y) > 1 or int(roi.width) or int(roi.height):
        raise InvalidInputError(f"{bag.path}: topic {topic}: binning or a region of interest is set; "
                                f"their K refers to the full sensor, not supported")
    cam: dict[str, Any] = {"fx": float(K[0]), "fy": float(K[4]), "skew": float(K[1]),
                           "cx": float(K[2]), "cy": float(K[5])}
    note = f"{topic}: fx {K[0]:.2f} fy {K[4]:.2f} skew {K[1]:.3g} cx {K[2]:.2f} cy {K[5]:.2f} (held fixed)"
    if D.size and np.any(D != 0):
        model = info.distortion_model
        counts = DISTORTION_COEFFS.get(model)
        if counts is None:
            raise InvalidInputError(f"{bag.path}: topic {topic}: field distortion_model: {model!r} is not one of "
                                    f"{', '.join(DISTORTION_COEFFS)}")
        if D.size not in counts:
            raise InvalidInputError(f"{bag.path}: topic {topic}: field D: {model} takes "
                                    f"{' or '.join(map(str, counts))} coefficients, got {D.size}")
        cam["distortion"] = {"model": model, "coefficients": [float(v) for v in D]}
        note += f", distortion {model} {[float(v) for v in D]}"
    return cam, note


# --------------------------------------------------------------------------- the import


def _resolve_topics(bag: BagReader, opt: ImportOptions) -> tuple[str, str | None]:
    image_topic = opt.image_topic
    if image_topic is None:
        cands = bag.topics_of(IMAGE_TYPES)
        if len(cands) != 1:
            raise InvalidInputError(f"{bag.path}: --image-topic: choose one of the image topics: "
                                    f"{', '.join(cands) or 'none in the bag'}")
        image_topic = cands[0]
    info_topic = opt.camera_info_topic
    if info_topic is None:
        cands = bag.topics_of((INFO_TYPE,))
        sibling = image_topic.rsplit("/", 1)[0] + "/camera_info"
        info_topic = sibling if sibling in cands else (cands[0] if len(cands) == 1 else None)
        if info_topic is None and cands:
            raise InvalidInputError(f"{bag.path}: --camera-info-topic: choose one of {', '.join(cands)}")
    return image_topic, info_topic


def _prepare_output(out: Path, force: bool) -> None:
    if not out.parent.is_dir():
        raise InvalidInputError(f"{out}: cannot write: folder {out.parent} does not exist")
    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise InvalidInputError(f"{out}: folder exists and is not empty (use --force to replace it)")


def _publish(tmp: Path, out: Path) -> None:
    """Move the finished folder into place (replacing an old one only after the new is complete)."""
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, old / out.name)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def import_bag(bag_path: str | os.PathLike, out_dir: str | os.PathLike,
               options: ImportOptions = ImportOptions()) -> BagImport:
    """Read a bag and write a dataset v1 folder ``out_dir`` (``dataset.yaml`` + ``images/``).

    Stations are the still stretches of ``base_T_flange`` (within ``still_mm`` / ``still_deg``
    of the stretch's first pose for at least ``min_still_s``), one image each: the one whose
    stamp is nearest the stretch's middle among those inside it; its pose is the tf chain at
    the image's stamp.

    Raises
    ------
    InvalidInputError
        A missing topic, frames that never connect, no still stretch with an image, an
        unreadable message or image; nothing is written then.
    """
    opt = options
    out = Path(out_dir)
    _prepare_output(out, opt.force)
    if opt.marker is None and opt.target is None:
        raise InvalidInputError("import-bag: give --marker or --target (what the images show)")
    bag = BagReader(Path(bag_path))
    try:
        return _import(bag, out, opt)
    finally:
        bag.close()


def _import(bag: BagReader, out: Path, opt: ImportOptions) -> BagImport:
    image_topic, info_topic = _resolve_topics(bag, opt)
    image_conns = bag.require(image_topic, IMAGE_TYPES, "--image-topic")
    if len({c.msgtype for c in image_conns}) > 1:
        raise InvalidInputError(f"{bag.path}: topic {image_topic} mixes Image and CompressedImage messages")
    info_conns = bag.require(info_topic, (INFO_TYPE,), "--camera-info-topic") if info_topic else []
    notes: list[str] = []
    if opt.pose_topic:
        pose_conns = bag.require(opt.pose_topic, (POSE_TYPE,), "--pose-topic")
        tf_conns, static_conns = [], []
    else:
        pose_conns = []
        tf_conns = bag.require("/tf", TF_TYPES, "poses of --base-frame -> --flange-frame")
        static_conns = bag.require("/tf_static", TF_TYPES, "") if "/tf_static" in bag.topics else []

    clock = time.perf_counter()
    p1 = _read_poses_and_stamps(bag, opt, image_conns, info_conns, pose_conns, tf_conns, static_conns)
    timings = {"poses_and_stamps": time.perf_counter() - clock}
    if p1.camera_info_changed:
        notes.append(f"{info_topic}: K changes during the bag; the first camera_info is used")
    headers = np.frombuffer(p1.image_stamps, dtype=np.int64)
    if not len(headers):
        raise InvalidInputError(f"{bag.path}: topic {image_topic}: no messages")
    stamps = headers
    if not headers.any():  # a driver that does not stamp its images
        stamps = np.frombuffer(p1.image_times, dtype=np.int64)
        notes.append(f"{image_topic}: every header.stamp is 0; the bag's receive times are used instead")

    if opt.pose_topic:
        if not p1.tracks:
            raise InvalidInputError(f"{bag.path}: topic {opt.pose_topic}: no messages")
        if opt.base_frame is not None and p1.pose_frame not in ("", opt.base_frame):
            raise InvalidInputError(f"{bag.path}: topic {opt.pose_topic}: poses are in frame {p1.pose_frame}, "
                                    f"not --base-frame {opt.base_frame}")
        chain = [(("", ""), False)]
        what = f"topic {opt.pose_topic}"
        pose_source = f"{opt.pose_topic}, frame {p1.pose_frame or '(empty)'} -> {opt.flange_frame}"
    else:
        base = opt.base_frame or "base_link"
        chain = tf_chain(bag, p1, base, opt.flange_frame)
        what = f"frames {base} -> {opt.flange_frame}"
        moving = [e for e, _ in chain if e in p1.tracks]
        if not moving:
            raise InvalidInputError(f"{bag.path}: frames {base} -> {opt.flange_frame}: every link is on /tf_static; "
                                    f"the flange never moves")
        pose_source = (f"/tf, {base} -> {opt.flange_frame} through "
                       f"{len(chain)} links, {len(moving)} moving")
    tracks = [p1.tracks[e] for e, _ in chain if e in p1.tracks]
    grid = np.unique(np.concatenate([tr.t for tr in tracks]))
    T_grid, ok = compose_chain(p1, chain, grid)
    grid, T_grid = grid[ok], T_grid[ok]
    if not len(grid):
        raise InvalidInputError(f"{bag.path}: {what}: the moving links' samples never overlap in time")

    # --- still stretches and one image each
    runs = still_runs(T_grid, opt.still_mm * 1e-3, math.radians(opt.still_deg))
    rel = lambda t: (int(t) - bag.start_ns) * 1e-9  # noqa: E731
    order = np.argsort(stamps, kind="stable")
    sorted_stamps = stamps[order]
    chosen: list[tuple[int, float, float]] = []  # (image index, still_s, pose_offset_ms)
    skipped: list[Skipped] = []
    n_still = 0
    for k, j in runs:
        t0, t1 = int(grid[k]), int(grid[j - 1])
        dur = (t1 - t0) * 1e-9
        if dur < opt.min_still_s:
            if dur >= SHORT_STILL_SHARE * opt.min_still_s:
                skipped.append(Skipped(start_s=rel(t0), end_s=rel(t1), reason=f"still for only {dur:.2f} s "
                                       f"(--min-still-s {opt.min_still_s:g})"))
            continue
        n_still += 1
        lo, hi = int(np.searchsorted(sorted_stamps, t0, "left")), int(np.searchsorted(sorted_stamps, t1, "right"))
        if hi <= lo:
            skipped.append(Skipped(start_s=rel(t0), end_s=rel(t1), reason=f"no image on {image_topic} inside it"))
            continue
        cand = sorted_stamps[lo:hi]
        offsets = np.max([tr.gap_ms(cand) for tr in tracks], axis=0)
        fine = offsets <= opt.max_offset_ms
        if not fine.any():
            skipped.append(Skipped(start_s=rel(t0), end_s=rel(t1), reason=f"its {hi - lo} images are "
                                   f"{offsets.min():.1f} ms or more from the nearest pose sample "
                                   f"(--max-offset-ms {opt.max_offset_ms:g})"))
            continue
        # the image nearest the stretch's middle among those close enough to a pose sample
        best = int(np.argmin(np.where(fine, np.abs(cand - (t0 + t1) / 2), np.inf)))
        chosen.append((int(order[lo + best]), dur, float(offsets[best])))
    if not n_still:
        raise InvalidInputError(f"{bag.path}: {what}: no still stretch (within {opt.still_mm:g} mm and "
                                f"{opt.still_deg:g} deg for at least {opt.min_still_s:g} s) in "
                                f"{len(grid)} poses")
    if not chosen:
        raise InvalidInputError(f"{bag.path}: topic {image_topic}: none of the {n_still} still stretches has a "
                                f"usable image ({skipped[-1].reason})")

    idxs = np.array([c[0] for c in chosen])
    T_st, _ = compose_chain(p1, chain, stamps[idxs])
    sid = {idx: f"s{n:03d}" for n, idx in enumerate(idxs.tolist())}
    used = len(chosen)
    n_motion = int(np.count_nonzero(~np.isin(np.arange(len(stamps)), idxs)))
    if n_motion:
        notes.append(f"{n_motion} images not used (during motion, or besides the chosen one of a stretch)")

    # --- pass 2: the chosen images, into a temporary folder beside the output
    clock = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        (tmp / "images").mkdir()
        times = np.frombuffer(p1.image_times, dtype=np.int64)
        names: dict[int, str] = {}
        size: tuple[int, int] | None = None
        # a chosen image is found again by its bag time and header stamp
        # (one indexed read per chosen image: the bag is not read a second time in full)
        for idx in idxs.tolist():
            t = int(times[idx])
            for conn, _, msg in bag.messages(image_conns, start=t, stop=t + 1):
                if idx in names or _stamp(msg.header) != headers[idx]:
                    continue
                name, wh = _write_image(bag, image_topic, conn.msgtype, _stamp(msg.header), msg, tmp, sid[idx])
                if size is not None and wh != size:
                    raise InvalidInputError(f"{bag.path}: topic {image_topic}: image {name} is {wh[0]}x{wh[1]}, "
                                            f"the first was {size[0]}x{size[1]}")
                size = size or wh
                names[idx] = name
        if len(names) != used:
            raise InvalidInputError(f"{bag.path}: topic {image_topic}: the second reading found "
                                    f"{len(names)} of {used} chosen images")
        camera, camera_note = (None, "no camera_info topic: intrinsics estimated")
        if info_topic:
            if p1.camera_info is None:
                raise InvalidInputError(f"{bag.path}: topic {info_topic}: no messages")
            camera, camera_note = _camera(bag, info_topic, p1.camera_info)
            w_h = (int(p1.camera_info.width), int(p1.camera_info.height))
            if w_h != size and w_h != (0, 0):
                raise InvalidInputError(f"{bag.path}: topic {info_topic}: camera_info is {w_h[0]}x{w_h[1]}, the "
                                        f"images on {image_topic} are {size[0]}x{size[1]}")
        stations = tuple(Station(id=sid[idx], base_T_flange=T, image=names[idx])
                         for idx, T in zip(idxs.tolist(), T_st))
        prior = (None if camera is None else
                 CameraPrior(intrinsics=Intrinsics(**{n: camera[n] for n in Intrinsics.NAMES})))
        from ..core.target import parse_target

        ds = Dataset(setup=Setup(opt.setup), image_size=size, stations=stations, camera=prior,
                     marker=opt.marker, target=None if opt.target is None else parse_target(opt.target))
        doc = dataset_to_document(ds)
        if camera is not None and "distortion" in camera:
            doc["camera"]["distortion"] = camera["distortion"]
        doc["bag"] = {"path": str(bag.path), "image_topic": image_topic, "camera_info_topic": info_topic,
                      "image_frame": p1.image_frame, "poses": pose_source}  # extra key: where it came from
        infos = []
        for st_doc, (idx, dur, offset) in zip(doc["stations"], chosen):
            del st_doc["pixel"]  # no pixel yet: the image is detected at calibration
            st_doc["bag"] = {"stamp_ns": int(stamps[idx]), "pose_offset_ms": round(offset, 4),
                             "still_s": round(dur, 4)}
            infos.append(StationInfo(id=sid[idx], stamp_ns=int(stamps[idx]), time_s=rel(stamps[idx]),
                                     pose_offset_ms=offset, still_s=dur, image=names[idx]))
        files.write_document(doc, tmp / DATASET_NAME)
        _publish(tmp, out)
        timings["images"] = time.perf_counter() - clock
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    path = out / DATASET_NAME
    return BagImport(bag=bag.path, dataset_path=path, dataset=replace(ds, path=path), stations=tuple(infos),
                     skipped=tuple(skipped), n_images=len(stamps), n_pose_samples=len(grid),
                     image_topic=image_topic, pose_source=pose_source, camera_note=camera_note,
                     image_frame=p1.image_frame,
                     notes=tuple(notes), timings_s=timings)


__all__ = ["ImportOptions", "BagImport", "StationInfo", "Skipped", "import_bag", "still_runs"]
