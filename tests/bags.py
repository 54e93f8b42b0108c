"""Real bags of simulated captures, written with rosbags' own writers (tests and benchmarks).

The robot stands still at each station of a simulated scene (``still_s``, with a little
jitter on /tf) and moves between stations (``move_s``, interpolated).  The tf chain is
``base_link -> link1`` (/tf_static) ``-> link2 -> tool0`` (/tf), split so that
``base_T_flange = base_T_link1 @ link1_T_link2(t) @ link2_T_tool0(t)`` is the scene's pose.
Images are published at ``image_hz`` all along: the station's rendered image while still,
a grey frame while moving.  Bag time = header stamp + 1 ms.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from fg_handeye.core.geometry import exp_se3, exp_so3, inv_T, log_se3, make_T, matrix_to_quat_xyzw

BASE_T_LINK1 = make_T(exp_so3([0.0, 0.0, 0.4]), [0.05, -0.02, 0.3])


@dataclass
class BagSpec:
    kind: str = "ros1"                  # ros1 | sqlite3 | mcap
    start_s: float = 100.0              # stamp of the first message (s)
    still_s: float = 1.2
    move_s: float = 0.8
    tf_hz: float = 50.0
    image_hz: float = 10.0
    jitter_mm: float = 0.02             # 1 sigma per axis while still
    jitter_deg: float = 0.005
    encoding: str = "mono8"             # raw: mono8 | bgr8 | rgb8 | mono16 ; or "compressed"
    camera_info: dict[str, Any] | None = None  # {K: 9 floats, D: list, model: str, width, height}
    pose_topic: bool = False            # also publish /tool_pose (PoseStamped, base_link)
    image_topic: str = "/camera/image_raw"
    info_topic: str = "/camera/camera_info"
    drop_images_of: tuple[int, ...] = ()  # stations whose still images are not published
    zero_image_stamps: bool = False     # images with header.stamp 0 (a driver that does not stamp)
    skip_static: bool = False           # leave /tf_static out (frames then never connect)
    extra: list[tuple[str, str, bytes]] = field(default_factory=list)  # (topic, msgtype, raw) written at start
    seed: int = 0


def _typestore(kind: str):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # the noetic store lacks it
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


class _Msgs:
    """Messages of one typestore (ROS 1 and ROS 2 differ in a few field names)."""

    def __init__(self, kind: str) -> None:
        self.ros1 = kind == "ros1"
        self.ts = _typestore(kind)
        self.T = self.ts.types

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        return bytes(self.ts.serialize_ros1(msg, msgtype) if self.ros1 else self.ts.serialize_cdr(msg, msgtype))

    def header(self, t_ns: int, frame: str):
        stamp = self.T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        H = self.T["std_msgs/msg/Header"]
        return H(seq=0, stamp=stamp, frame_id=frame) if self.ros1 else H(stamp=stamp, frame_id=frame)

    def transform(self, t_ns: int, parent: str, child: str, T: np.ndarray):
        q = matrix_to_quat_xyzw(T[:3, :3])
        g = "geometry_msgs/msg/"
        tr = self.T[g + "Transform"](translation=self.T[g + "Vector3"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                                     rotation=self.T[g + "Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))
        return self.T[g + "TransformStamped"](header=self.header(t_ns, parent), child_frame_id=child, transform=tr)

    def tf(self, transforms: list) -> Any:
        return self.T["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def pose(self, t_ns: int, frame: str, T: np.ndarray):
        q = matrix_to_quat_xyzw(T[:3, :3])
        g = "geometry_msgs/msg/"
        p = self.T[g + "Pose"](position=self.T[g + "Point"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                               orientation=self.T[g + "Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))
        return self.T[g + "PoseStamped"](header=self.header(t_ns, frame), pose=p)

    def image(self, t_ns: int, grey: np.ndarray, encoding: str):
        h, w = grey.shape
        if encoding in ("mono8", "bayer_rggb8"):
            data, step = grey, w
        elif encoding in ("bgr8", "rgb8"):
            data, step = np.repeat(grey[:, :, None], 3, axis=2), 3 * w
        elif encoding == "mono16":  # 12-bit data in 16 bits: 16 x the grey level
            data, step = (grey.astype("<u2") * 16).view(np.uint8), 2 * w
        else:
            raise ValueError(encoding)
        return self.T["sensor_msgs/msg/Image"](header=self.header(t_ns, "camera_optical_frame"), height=h, width=w,
                                               encoding=encoding, is_bigendian=0, step=step,
                                               data=np.ascontiguousarray(data).reshape(-1))

    def compressed(self, t_ns: int, data: bytes, fmt: str):
        return self.T["sensor_msgs/msg/CompressedImage"](header=self.header(t_ns, "camera_optical_frame"),
                                                         format=fmt, data=np.frombuffer(data, np.uint8))

    def camera_info(self, t_ns: int, ci: dict[str, Any]):
        s = "sensor_msgs/msg/"
        roi = self.T[s + "RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        K = np.asarray(ci["K"], float)
        P = np.array([K[0], K[1], K[2], 0, K[3], K[4], K[5], 0, K[6], K[7], K[8], 0], float)
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        vals = (np.asarray(ci["D"], float), K, np.eye(3).reshape(-1), P)
        return self.T[s + "CameraInfo"](header=self.header(t_ns, "camera_optical_frame"), height=ci["height"],
                                        width=ci["width"], distortion_model=ci["model"], binning_x=0, binning_y=0,
                                        roi=roi, **dict(zip(names, vals)))


class _Writer:
    def __init__(self, path: Path, kind: str, msgs: _Msgs) -> None:
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin, Writer as Writer2

        self.msgs = msgs
        if kind == "ros1":
            self.w = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer2(path, version=9, storage_plugin=plugin)
        self.w.open()
        self.conns: dict[str, Any] = {}

    def conn(self, topic: str, msgtype: str):
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.msgs.ts)
        return self.conns[topic]

    def write(self, topic: str, msgtype: str, t_ns: int, msg: Any) -> None:
        self.write_raw(topic, msgtype, t_ns, self.msgs.serialize(msg, msgtype))

    def write_raw(self, topic: str, msgtype: str, t_ns: int, raw: bytes) -> None:
        self.w.write(self.conn(topic, msgtype), t_ns + 1_000_000, raw)

    def close(self) -> None:
        self.w.close()


def _interp(A: np.ndarray, B: np.ndarray, a: float) -> np.ndarray:
    return A @ exp_se3(a * log_se3(inv_T(A) @ B))


def write_bag(path: str | Path, base_T_flange: np.ndarray, spec: BagSpec,
              image_of: Callable[[int], np.ndarray] | None = None,
              encoded_of: Callable[[int], tuple[bytes, str]] | None = None,
              grey_shape: tuple[int, int] = (480, 640)) -> dict[str, Any]:
    """Write a bag of stations ``base_T_flange[i]`` (n, 4, 4); images from ``image_of(i)`` (grey
    uint8) for raw encodings or ``encoded_of(i)`` -> (file bytes, format) for compressed.

    Returns what the bag holds: the still stretches' [start, end] stamps (ns) and counts.
    """
    rng = np.random.default_rng(spec.seed)
    msgs = _Msgs(spec.kind)
    w = _Writer(Path(path), spec.kind, msgs)
    n = len(base_T_flange)
    ns = lambda s: int(round(s * 1e9))  # noqa: E731
    t_end = spec.start_s + n * spec.still_s + (n - 1) * spec.move_s
    # link1_T_link2: a "joint" turning about z by 0.2 rad per station, smoothly between them
    joint = [make_T(exp_so3([0, 0, 0.2 * i]), [0.0, 0.0, 0.25]) for i in range(n)]
    stills = [(spec.start_s + i * (spec.still_s + spec.move_s),) for i in range(n)]
    stills = [(s, s + spec.still_s) for (s,) in stills]

    def state(t: float) -> tuple[np.ndarray, np.ndarray, int | None]:
        """(base_T_flange, link1_T_link2, station index if still) at time t."""
        for i, (a, b) in enumerate(stills):
            if a <= t <= b:
                return base_T_flange[i], joint[i], i
            if i + 1 < n and b < t < stills[i + 1][0]:
                f = (t - b) / spec.move_s
                f = 0.5 - 0.5 * np.cos(np.pi * f)  # smooth start and stop
                return _interp(base_T_flange[i], base_T_flange[i + 1], f), _interp(joint[i], joint[i + 1], f), None
        return (base_T_flange[0], joint[0], 0) if t < stills[0][0] else (base_T_flange[-1], joint[-1], n - 1)

    events: list[tuple[int, int, Any]] = []  # (stamp, kind, payload)
    for t in np.arange(spec.start_s, t_end + 1e-9, 1.0 / spec.tf_hz):
        events.append((ns(t), 0, None))
    for t in np.arange(spec.start_s + 0.5 / spec.image_hz, t_end, 1.0 / spec.image_hz):
        events.append((ns(t), 1, None))
    events.sort(key=lambda e: (e[0], e[1]))

    t0 = ns(spec.start_s)
    for topic, msgtype, raw in spec.extra:
        w.write_raw(topic, msgtype, t0, raw)
    if not spec.skip_static:
        w.write("/tf_static", "tf2_msgs/msg/TFMessage", t0,
                msgs.tf([msgs.transform(t0, "base_link", "link1", BASE_T_LINK1)]))
    if spec.camera_info is not None:
        w.write(spec.info_topic, "sensor_msgs/msg/CameraInfo", t0, msgs.camera_info(t0, spec.camera_info))
    sig = np.r_[[np.radians(spec.jitter_deg)] * 3, [spec.jitter_mm * 1e-3] * 3]
    blank = np.full(grey_shape, 128, np.uint8)
    n_images = 0
    for stamp, kind, _ in events:
        T, J, station = state(stamp * 1e-9)
        if kind == 0:
            if station is not None:
                T = T @ exp_se3(rng.normal(size=6) * sig)
            link2_T_tool0 = inv_T(BASE_T_LINK1 @ J) @ T
            w.write("/tf", "tf2_msgs/msg/TFMessage", stamp,
                    msgs.tf([msgs.transform(stamp, "link1", "link2", J),
                             msgs.transform(stamp, "link2", "tool0", link2_T_tool0)]))
            if spec.pose_topic:
                w.write("/tool_pose", "geometry_msgs/msg/PoseStamped", stamp, msgs.pose(stamp, "base_link", T))
        else:
            if station in spec.drop_images_of:
                continue
            n_images += 1
            hs = 0 if spec.zero_image_stamps else stamp
            if spec.encoding == "compressed":
                data, fmt = encoded_of(station) if station is not None else encoded_of(-1)
                w.write(spec.image_topic, "sensor_msgs/msg/CompressedImage", stamp, msgs.compressed(hs, data, fmt))
            else:
                grey = image_of(station) if station is not None else blank
                w.write(spec.image_topic, "sensor_msgs/msg/Image", stamp, msgs.image(hs, grey, spec.encoding))
    w.close()
    return {"stills_ns": [(ns(a), ns(b)) for a, b in stills], "n_images": n_images}


def camera_info_of(K: np.ndarray, image_size: tuple[int, int], D=(0.0, 0.0, 0.0, 0.0, 0.0),
                   model: str = "plumb_bob") -> dict[str, Any]:
    return {"K": np.asarray(K, float).reshape(-1).tolist(), "D": list(D), "model": model,
            "width": image_size[0], "height": image_size[1]}
