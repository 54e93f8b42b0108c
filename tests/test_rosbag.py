"""import-bag: real bags written with rosbags' own writers (ROS 1, ROS 2 sqlite3 and mcap), raw and
compressed images of a simulated scene, imported, calibrated, and compared with the truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bags import BagSpec, camera_info_of, write_bag
from fg_handeye import cli
from fg_handeye.io import files
from fg_handeye.solve.pipeline import calibrate
from fg_handeye.io.dataset import Marker, Setup, load_dataset
from fg_handeye.vision.marker import read_image
from fg_handeye.errors import InvalidInputError
from fg_handeye.core.geometry import exp_se3, make_T, pose_error
from fg_handeye.ros.bag import ImportOptions, import_bag
from fg_handeye.ros.frames import still_runs
from fg_handeye.vision.render_marker import write_image
from fg_handeye.sim.point import ImageOptions, render_images, simulate

ARUCO = Marker(type="aruco", dictionary="DICT_4X4_50", id=0)
SIZE = (640, 480)
FAST = dict(still_s=1.0, move_s=0.6, image_hz=4.0, tf_hz=50.0)


class Scene:
    def __init__(self, tmp: Path, setup: Setup, seed: int) -> None:
        self.ds, self.truth = simulate(setup=setup, seed=seed, n_translations=8, n_rotations=8, sigma_px=0.0,
                                       image_size=SIZE)
        rds = render_images(self.ds, self.truth, tmp, ImageOptions(), rng=np.random.default_rng(seed))
        self.images = [read_image(tmp / s.image) for s in rds.stations]
        self.png = [(tmp / s.image).read_bytes() for s in rds.stations]
        self.jpg = []
        for k, img in enumerate(self.images):
            write_image(tmp / f"{k}.jpg", img)
            self.jpg.append((tmp / f"{k}.jpg").read_bytes())
        write_image(tmp / "blank.jpg", np.full(SIZE[::-1], 128, np.uint8))
        self.blank_jpg = (tmp / "blank.jpg").read_bytes()
        self.base_T_flange = self.ds.base_T_flange()
        self.info = camera_info_of(self.truth.intrinsics.K(), SIZE)

    def encoded(self, fmt: str):
        data = self.png if fmt == "png" else self.jpg
        return lambda i: (data[i] if i >= 0 else self.blank_jpg, fmt)

    def bag(self, path: Path, n: int | None = None, fmt: str = "jpg", **kw) -> Path:
        """A bag of the first ``n`` stations (all by default); compressed images as ``fmt``."""
        spec = BagSpec(**{**FAST, "camera_info": self.info, **kw})
        write_bag(path, self.base_T_flange[:n], spec, image_of=lambda i: self.images[i],
                  encoded_of=self.encoded(fmt), grey_shape=SIZE[::-1])
        return path


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Scene:
    return Scene(tmp_path_factory.mktemp("scene"), Setup.EYE_IN_HAND, seed=3)


def _bag_path(tmp: Path, kind: str) -> Path:
    return tmp / ("cap.bag" if kind == "ros1" else "cap")


def _within_3_sigma(cal, truth) -> np.ndarray:
    xi = pose_error(cal.m_T_camera, truth.m_T_camera)
    return np.abs(xi) / np.sqrt(np.diag(cal.cov_m_T_camera))


@pytest.mark.parametrize("kind,encoding,camera_info", [
    ("ros1", "mono8", True),
    ("sqlite3", "compressed", True),
    ("mcap", "mono8", False),
])
def test_import_then_calibrate_recovers_the_truth(scene, tmp_path, kind, encoding, camera_info):
    bag = scene.bag(_bag_path(tmp_path, kind), kind=kind, encoding=encoding,
                    camera_info=scene.info if camera_info else None)
    res = import_bag(bag, tmp_path / "ds", ImportOptions(marker=ARUCO))
    n = len(scene.ds.stations)
    assert len(res.stations) == n and not res.skipped
    ds = load_dataset(res.dataset_path)
    assert ds.image_size == SIZE and ds.marker == ARUCO
    assert (ds.camera is not None) == camera_info
    if camera_info:
        np.testing.assert_allclose(ds.camera.intrinsics.vector(), scene.truth.intrinsics.vector(), rtol=0, atol=1e-9)
    # each station: the still pose (jitter 0.02 mm, 0.005 deg) and that station's own image
    for k, st in enumerate(ds.stations):
        xi = pose_error(st.base_T_flange, scene.base_T_flange[k])
        assert np.linalg.norm(xi[:3]) < math.radians(0.03) and np.linalg.norm(st.base_T_flange[:3, 3]
                                                                             - scene.base_T_flange[k][:3, 3]) < 1e-4
        img = read_image(res.dataset_path.parent / st.image)
        if encoding == "compressed":  # the JPEG bytes as they came
            assert (res.dataset_path.parent / st.image).read_bytes() == scene.jpg[k]
        else:
            assert np.array_equal(img, scene.images[k])
        assert st.image.endswith(".jpg" if encoding == "compressed" else ".png")
    doc = files.read_document(res.dataset_path)
    assert doc["bag"]["image_topic"] == "/camera/image_raw" and doc["bag"]["image_frame"] == "camera_optical_frame"
    assert "--child-frame camera_optical_frame" in res.summary()
    for s in doc["stations"]:
        assert set(s["bag"]) == {"stamp_ns", "pose_offset_ms", "still_s"}
        assert s["bag"]["pose_offset_ms"] <= 10.0 + 1e-6       # images 10 ms off the 50 Hz tf ticks
        assert FAST["still_s"] - 0.05 <= s["bag"]["still_s"] <= FAST["still_s"] + 0.3
        assert "distortion" not in (doc.get("camera") or {})
    cal = calibrate(ds)
    assert cal.n_used >= n - 1  # at 0.04 px a station may be rejected by the outlier test (a false alarm)
    z = _within_3_sigma(cal, scene.truth)
    assert np.all(z < 3.0), z
    if kind == "ros1":  # and on to ROS: the exported static transform is the calibrated one
        cal.save(tmp_path / "result.yaml")
        assert cli.main(["export", str(tmp_path / "result.yaml"), "--as", "tf-yaml", "-o", str(tmp_path / "tf.yaml")]) == 0
        tf = files.read_document(tmp_path / "tf.yaml")["transform"]
        assert np.allclose([tf["translation"][k] for k in "xyz"], cal.m_T_camera[:3, 3], rtol=0, atol=1e-12)
    if not camera_info:
        zK = np.abs(cal.intrinsics.vector() - scene.truth.intrinsics.vector()) / np.sqrt(np.diag(cal.cov_intrinsics))
        assert np.all(zK < 3.0), zK


def test_pose_topic_eye_to_hand(tmp_path_factory, tmp_path):
    sc = Scene(tmp_path_factory.mktemp("e2h"), Setup.EYE_TO_HAND, seed=5)
    bag = sc.bag(tmp_path / "cap", kind="sqlite3", pose_topic=True, skip_static=True)  # /tf does not connect
    res = import_bag(bag, tmp_path / "ds", ImportOptions(setup=Setup.EYE_TO_HAND, pose_topic="/tool_pose",
                                                         base_frame="base_link", marker=ARUCO))
    assert "/tool_pose" in res.pose_source
    ds = load_dataset(res.dataset_path)
    assert ds.setup is Setup.EYE_TO_HAND and len(ds.stations) == len(sc.ds.stations)
    cal = calibrate(ds)
    assert np.all(_within_3_sigma(cal, sc.truth) < 3.0)


@pytest.mark.parametrize("encoding", ["mono8", "bgr8", "rgb8", "mono16", "compressed"])
def test_images_decode_to_the_rendered_image(scene, tmp_path, encoding):
    bag = scene.bag(tmp_path / "small.bag", n=3, fmt="png", encoding=encoding)
    res = import_bag(bag, tmp_path / "ds", ImportOptions(marker=ARUCO))
    assert len(res.stations) == 3
    for k, st in enumerate(res.dataset.stations):
        if encoding == "compressed":  # written as they came
            assert (res.dataset_path.parent / st.image).read_bytes() == scene.png[k]
        img = read_image(res.dataset_path.parent / st.image)
        ref = scene.images[k].astype(float)
        if encoding == "mono16":  # stretched [0, max] -> [0, 255]
            ref = np.rint(ref * 255.0 / ref.max())
        assert np.array_equal(img, ref.astype(np.uint8))


def test_distortion_and_uncalibrated_camera_info(scene, tmp_path):
    D = (-0.28, 0.19, 1e-3, -2e-3, 0.05)

    def run(name, info):
        bag = scene.bag(tmp_path / f"{name}.bag", n=3, camera_info=info)
        return import_bag(bag, tmp_path / name, ImportOptions(marker=ARUCO))

    res = run("lens", camera_info_of(scene.truth.intrinsics.K(), SIZE, D=D, model="plumb_bob"))
    doc = files.read_document(res.dataset_path)
    assert doc["camera"]["distortion"] == {"model": "plumb_bob", "coefficients": list(D)}
    res = run("rational", camera_info_of(scene.truth.intrinsics.K(), SIZE, D=(0.1,) * 8,
                                         model="rational_polynomial"))
    assert files.read_document(res.dataset_path)["camera"]["distortion"]["model"] == "rational_polynomial"
    res = run("zero", camera_info_of(np.zeros(9), SIZE))
    assert "camera" not in files.read_document(res.dataset_path) and "uncalibrated" in res.camera_note
    with pytest.raises(InvalidInputError, match=r"/camera/camera_info: field distortion_model: 'kannala'"):
        run("odd", camera_info_of(scene.truth.intrinsics.K(), SIZE, D=(0.1,) * 4, model="kannala"))
    assert not (tmp_path / "odd").exists()
    with pytest.raises(InvalidInputError, match=r"/camera/camera_info: camera_info is 800x600, the images on "
                                                r"/camera/image_raw are 640x480"):
        run("size", camera_info_of(scene.truth.intrinsics.K(), (800, 600)))
    with pytest.raises(InvalidInputError, match=r"field D: plumb_bob takes 4 or 5 coefficients, got 3"):
        run("count", camera_info_of(scene.truth.intrinsics.K(), SIZE, D=(0.1, 0.0, 0.0)))
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_dir()) == ["lens", "rational", "zero"]


def test_unstamped_images_use_the_receive_time(scene, tmp_path):
    bag = scene.bag(tmp_path / "cap.bag", n=3, zero_image_stamps=True)
    res = import_bag(bag, tmp_path / "ds", ImportOptions(marker=ARUCO))
    assert len(res.stations) == 3 and any("receive times" in n for n in res.notes)
    for k, st in enumerate(res.dataset.stations):  # 1 ms late: the same still pose
        assert np.abs(st.base_T_flange - scene.base_T_flange[k]).max() < 1e-3
        assert np.array_equal(read_image(res.dataset_path.parent / st.image), scene.images[k])


def test_skipped_stretches_are_named(scene, tmp_path, capsys):
    scene.bag(tmp_path / "cap.bag", n=4, drop_images_of=(2,))
    assert cli.main(["import-bag", str(tmp_path / "cap.bag"), "-o", str(tmp_path / "ds"), "--marker", "aruco"]) == 0
    out = capsys.readouterr().out
    assert "3 stations" in out and "skipped stretch" in out and "no image on /camera/image_raw inside it" in out
    assert len(load_dataset(tmp_path / "ds" / "dataset.yaml").stations) == 3


def test_still_runs():
    T = np.stack([np.eye(4)] * 10 + [make_T(np.eye(3), [0.01 * k, 0, 0]) for k in range(1, 6)] + [np.eye(4)] * 3)
    rng = np.random.default_rng(0)
    J = np.stack([t @ exp_se3(rng.normal(size=6) * 1e-6) for t in T])
    runs = still_runs(J, 5e-4, math.radians(0.1))
    assert runs[0] == (0, 10) and runs[-1] == (15, 18) and sum(j - k for k, j in runs) == 18
    # a slow turn: each step 0.05 deg; a run lasts while within 0.1 deg of its first pose
    R = np.stack([make_T(exp_se3([0, 0, math.radians(0.05) * k, 0, 0, 0])[:3, :3], [0, 0, 0]) for k in range(9)])
    assert still_runs(R, 1.0, math.radians(0.1 + 1e-9)) == [(0, 3), (3, 6), (6, 9)]


# --------------------------------------------------------------------------- error paths


def _fails(args, tmp_path, capsys, *needles):
    out = tmp_path / "out"
    before = set(tmp_path.iterdir())
    code = cli.main(["import-bag", *map(str, args), "-o", str(out), "--marker", "aruco"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("fg-handeye: error: ")
    for n in needles:
        assert n in err, err
    assert set(tmp_path.iterdir()) == before  # nothing written, no temporary folder left
    return err


@pytest.fixture(scope="module")
def good_bag(scene, tmp_path_factory) -> Path:
    return scene.bag(tmp_path_factory.mktemp("good") / "cap.bag", n=3)


def test_missing_topic(good_bag, tmp_path, capsys):
    _fails([good_bag, "--image-topic", "/nope"], tmp_path, capsys, "topic /nope", "/camera/image_raw")
    _fails([good_bag, "--camera-info-topic", "/cam/info"], tmp_path, capsys, "topic /cam/info")
    _fails([good_bag, "--pose-topic", "/tool_pose"], tmp_path, capsys, "topic /tool_pose")
    _fails([good_bag, "--image-topic", "/tf"], tmp_path, capsys, "topic /tf", "TFMessage")
    _fails([tmp_path / "none.bag"], tmp_path, capsys, "none.bag: no such bag")


def test_frames_that_never_connect(scene, good_bag, tmp_path, capsys):
    from bags import _Msgs

    m = _Msgs("ros1")
    island = m.serialize(m.tf([m.transform(10**11, "world", "base_link", np.eye(4))]), "tf2_msgs/msg/TFMessage")
    p = tmp_path / "src"
    p.mkdir()
    scene.bag(p / "cap.bag", n=3, skip_static=True, extra=[("/tf_static", "tf2_msgs/msg/TFMessage", island)])
    _fails([p / "cap.bag"], tmp_path, capsys, "frames base_link and tool0 never connect",
           "base_link -> world", "tool0 -> link2 -> link1")
    _fails([good_bag, "--flange-frame", "camera"], tmp_path, capsys, "frame camera (--flange-frame) never appears")


def test_no_still_stretch(scene, good_bag, tmp_path, capsys):
    _fails([good_bag, "--min-still-s", "5"], tmp_path, capsys, "frames base_link -> tool0: no still stretch")
    p = tmp_path / "src"
    p.mkdir()
    scene.bag(p / "slow.bag", n=3, tf_hz=5.0)
    _fails([p / "slow.bag", "--max-offset-ms", "20"], tmp_path, capsys, "topic /camera/image_raw",
           "none of the 3 still stretches has a usable image", "from the nearest pose sample")


@pytest.mark.parametrize("topic,msgtype", [("/camera/image_raw", "sensor_msgs/msg/Image"),
                                           ("/tf", "tf2_msgs/msg/TFMessage")])
def test_unreadable_message(scene, tmp_path, capsys, topic, msgtype):
    p = tmp_path / "src"
    p.mkdir()
    scene.bag(p / "cap", n=3, kind="sqlite3", extra=[(topic, msgtype, b"\x00\x01\x00\x00bad")])
    _fails([p / "cap"], tmp_path, capsys, f"topic {topic}: unreadable")


def test_bad_images_and_tf_trees(scene, tmp_path, capsys):
    from bags import _Msgs

    m = _Msgs("ros1")
    p = tmp_path / "src"
    p.mkdir()
    short = m.image(10**11, scene.images[0], "mono8")
    short.data = short.data[:100]
    scene.bag(p / "short.bag", n=3, extra=[("/camera/image_raw", "sensor_msgs/msg/Image",
                                            m.serialize(short, "sensor_msgs/msg/Image"))])
    _fails([p / "short.bag"], tmp_path, capsys, "topic /camera/image_raw: unreadable image at ",
           "100 bytes of data for 480 rows of 640 bytes")
    scene.bag(p / "bayer.bag", n=3, encoding="bayer_rggb8")  # found when decoding, in pass 2
    _fails([p / "bayer.bag"], tmp_path, capsys, "topic /camera/image_raw: image encoding 'bayer_rggb8'")
    twice = m.serialize(m.tf([m.transform(10**11, "base_link", "link2", np.eye(4))]), "tf2_msgs/msg/TFMessage")
    scene.bag(p / "twice.bag", n=3, extra=[("/tf_static", "tf2_msgs/msg/TFMessage", twice)])
    _fails([p / "twice.bag"], tmp_path, capsys, "frame link2 has two parents")


def test_existing_output_is_kept(good_bag, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert cli.main(["import-bag", str(good_bag), "-o", str(out), "--marker", "aruco"]) == 2
    assert "not empty" in capsys.readouterr().err and (out / "keep.txt").read_text() == "mine"
    assert cli.main(["import-bag", str(good_bag), "-o", str(out), "--marker", "aruco", "--force"]) == 0
    assert not (out / "keep.txt").exists() and (out / "dataset.yaml").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert cli.main(["import-bag", str(good_bag), "-o", str(tmp_path / "x")]) == 2
    assert "--marker or --target" in capsys.readouterr().err


def test_target_section(good_bag, tmp_path, capsys):
    out = tmp_path / "ds"
    assert cli.main(["import-bag", str(good_bag), "-o", str(out), "--target", "charuco", "--target-cols", "7",
                     "--target-rows", "5", "--target-square", "0.03", "--target-marker", "0.022"]) == 0
    doc = files.read_document(out / "dataset.yaml")
    assert doc["target"] == {"type": "charuco", "cols": 7, "rows": 5, "square": 0.03, "marker": 0.022,
                             "dictionary": "DICT_6X6_250"}
    assert "marker" not in doc and len(doc["stations"]) == 3
    capsys.readouterr()
    assert cli.main(["import-bag", str(good_bag), "-o", str(tmp_path / "x"), "--target", "checkerboard"]) == 2
    assert "--target-cols, --target-rows and --target-square" in capsys.readouterr().err
