"""vision/marker.py: accuracy against render_marker's ground truth, and every failure path."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fg_handeye.io.dataset import Marker
from fg_handeye.vision.marker import Detection, detect_images, detect_marker, read_image
from fg_handeye.errors import InvalidInputError
from fg_handeye.vision.render_marker import BACKGROUND, dot_image_centre, random_camera_T_marker, render_marker

K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
ARUCO = Marker(type="aruco", dictionary="DICT_4X4_50", id=7)
DOT = Marker(type="dot", polarity="dark")
BRIGHT = Marker(type="dot", polarity="bright")


def facing(x: float = 0.0, y: float = 0.0, z: float = 0.5) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [x, y, z]
    return T


def render(marker=ARUCO, T=None, size_m=0.04, **kw):
    return render_marker(camera_T_marker=facing() if T is None else T, K=K, image_size=SIZE,
                         marker=marker, marker_size_m=size_m, **kw)


def random_pose(seed, marker=ARUCO, size_px=(30, 200), max_tilt_deg=55, size_m=0.04):
    return random_camera_T_marker(np.random.default_rng(seed), K=K, image_size=SIZE, marker=marker,
                                  marker_size_m=size_m, size_px=size_px, max_tilt_deg=max_tilt_deg)


# --------------------------------------------------------------------------- accuracy


@pytest.mark.parametrize("seed", range(8))
def test_aruco_clean_render_within_0_1_px(seed):
    T = random_pose(seed)
    img, uv = render(T=T)
    d = detect_marker(img, ARUCO)
    assert d.status == "ok" and d.ok
    assert np.linalg.norm(d.uv_px - uv) < 0.1
    assert d.quality["edge_fit"] == 1.0 and d.quality["side_px"] > 20


@pytest.mark.parametrize("seed", range(6))
def test_aruco_blur_and_noise_within_0_5_px(seed):
    rng = np.random.default_rng(100 + seed)
    T = random_pose(100 + seed, size_px=(20, 200), max_tilt_deg=60)
    img, uv = render(T=T, blur_sigma_px=1.0, noise_sigma=3.0, lighting=0.2, rng=rng)
    d = detect_marker(img, ARUCO)
    assert d.status == "ok"
    assert np.linalg.norm(d.uv_px - uv) < 0.5


def test_aruco_uv_sigma_is_honest_under_noise():
    # the propagated 1-sigma of the centre is of the size of the scatter over noise draws
    T = random_pose(3)
    errs, sigmas = [], []
    for k in range(12):
        img, uv = render(T=T, blur_sigma_px=0.7, noise_sigma=3.0, rng=np.random.default_rng(k))
        d = detect_marker(img, ARUCO)
        errs.append(d.uv_px - uv)
        sigmas.append(d.quality["uv_sigma_px"])
    scatter = np.std(np.array(errs), axis=0).mean()
    assert 0.3 < scatter / np.mean(sigmas) < 3.0


@pytest.mark.parametrize("marker", [DOT, BRIGHT], ids=["dark", "bright"])
@pytest.mark.parametrize("seed", range(4))
def test_dot_finds_the_ellipse_centre_and_the_perspective_bias_is_real(marker, seed):
    T = random_pose(seed, marker=marker, size_px=(20, 100), max_tilt_deg=60, size_m=0.02)
    img, uv = render(marker=marker, T=T, size_m=0.02)
    d = detect_marker(img, marker)
    assert d.status == "ok"
    centre = dot_image_centre(camera_T_marker=T, K=K, marker_size_m=0.02)
    assert np.linalg.norm(d.uv_px - centre) < 0.05
    # the detector reports the image ellipse's centre, so its error against the projected
    # disc centre is the perspective bias (docs/detection.md)
    assert np.linalg.norm(d.uv_px - uv) == pytest.approx(np.linalg.norm(centre - uv), abs=0.05)
    assert 0.3 < d.quality["axis_ratio"] <= 1.0 and d.quality["contrast"] > 100


@pytest.mark.parametrize("marker", [DOT, BRIGHT], ids=["dark", "bright"])
def test_dot_blur_noise_lighting(marker):
    T = random_pose(11, marker=marker, size_px=(30, 80), max_tilt_deg=50, size_m=0.02)
    img, _ = render(marker=marker, T=T, size_m=0.02, blur_sigma_px=1.0, noise_sigma=3.0,
                    lighting=0.3, rng=np.random.default_rng(0))
    d = detect_marker(img, marker)
    centre = dot_image_centre(camera_T_marker=T, K=K, marker_size_m=0.02)
    assert d.status == "ok" and np.linalg.norm(d.uv_px - centre) < 0.1


def test_colour_image_array_is_accepted():
    img, uv = render()
    d = detect_marker(np.dstack([img, img, img]), ARUCO)
    assert d.status == "ok" and np.linalg.norm(d.uv_px - uv) < 0.1


# --------------------------------------------------------------------------- failures


@pytest.mark.parametrize("marker", [ARUCO, DOT], ids=["aruco", "dot"])
def test_no_marker(marker):
    blank = np.full((480, 640), int(BACKGROUND), np.uint8)
    d = detect_marker(blank, marker)
    assert d == Detection(uv_px=None, status="no marker", quality={})
    noisy = np.random.default_rng(0).integers(0, 256, (480, 640), dtype=np.uint8)
    assert detect_marker(noisy, marker).status.startswith("no marker")


def test_wrong_id():
    img, _ = render()
    d = detect_marker(img, Marker(type="aruco", dictionary="DICT_4X4_50", id=8))
    assert d.uv_px is None and d.status == "no marker with id 8 (found id 7)"


def test_aruco_of_the_other_polarity_is_not_a_dot():
    img, _ = render(marker=DOT, size_m=0.03)
    assert detect_marker(img, ARUCO).status == "no marker"


def two(marker, size_m):
    a, _ = render(marker=marker, T=facing(x=-0.12), size_m=size_m)
    b, _ = render(marker=marker, T=facing(x=0.12), size_m=size_m)
    return np.where(a != BACKGROUND, a, b)


@pytest.mark.parametrize("marker", [ARUCO, DOT, BRIGHT], ids=["aruco", "dark", "bright"])
def test_two_markers(marker):
    d = detect_marker(two(marker, 0.04), marker)
    assert d.uv_px is None and d.status == "2 candidates"


def test_aruco_with_another_id_alongside_is_fine():
    a, uv = render(T=facing(x=-0.12))
    b, _ = render(marker=Marker(type="aruco", dictionary="DICT_4X4_50", id=3), T=facing(x=0.12))
    d = detect_marker(np.where(a != BACKGROUND, a, b), ARUCO)
    assert d.status == "ok" and np.linalg.norm(d.uv_px - uv) < 0.1


@pytest.mark.parametrize("marker", [ARUCO, DOT, BRIGHT], ids=["aruco", "dark", "bright"])
@pytest.mark.parametrize("left_px", [-3.0, 0.0, 1.0])
def test_cut_by_the_image_border(marker, left_px):
    # a 48 px marker (or dot) whose left edge is at u = left_px; the image starts at -0.5
    x = (left_px + 24 - 319.5) * 0.5 / 600
    img, _ = render(marker=marker, T=facing(x=x), size_m=0.04)
    d = detect_marker(img, marker)
    assert d.uv_px is None and d.status == "cut by the image border"


@pytest.mark.parametrize("marker", [ARUCO, DOT], ids=["aruco", "dot"])
def test_near_but_clear_of_the_border_is_ok(marker):
    x = (4.0 + 24 - 319.5) * 0.5 / 600
    img, uv = render(marker=marker, T=facing(x=x), size_m=0.04)
    d = detect_marker(img, marker)
    assert d.status == "ok" and np.linalg.norm(d.uv_px - uv) < 0.1


def test_invalid_arguments():
    img, _ = render()
    with pytest.raises(InvalidInputError, match="dictionary"):
        detect_marker(img, Marker(type="aruco", dictionary="DICT_NOPE", id=0))
    with pytest.raises(InvalidInputError, match="marker.id"):
        detect_marker(img, Marker(type="aruco", dictionary="DICT_4X4_50", id=None))
    with pytest.raises(InvalidInputError, match="marker.type"):
        detect_marker(img, Marker(type="square"))
    with pytest.raises(InvalidInputError, match="polarity"):
        detect_marker(img, Marker(type="dot", polarity="grey"))
    with pytest.raises(InvalidInputError, match="uint8"):
        detect_marker(img.astype(np.float32), ARUCO)
    with pytest.raises(InvalidInputError, match="shape"):
        detect_marker(np.zeros((4, 4, 2), np.uint8), ARUCO)


# --------------------------------------------------------------------------- files


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """One clean ArUco render written in several encodings, plus broken files."""
    import cv2

    d = tmp_path_factory.mktemp("images")
    img, uv = render(T=random_pose(5))
    colour = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    colour[..., 2] = np.clip(colour[..., 2].astype(int) + 10, 0, 255).astype(np.uint8)  # a tint
    cv2.imwrite(str(d / "grey.png"), img)
    cv2.imwrite(str(d / "colour.png"), colour)
    cv2.imwrite(str(d / "grey.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    cv2.imwrite(str(d / "colour.jpeg"), colour, [cv2.IMWRITE_JPEG_QUALITY, 95])
    cv2.imwrite(str(d / "small.png"), img[:240, :320])
    (d / "notes.png").write_text("not an image\n")
    (d / "empty.png").write_bytes(b"")
    return d, img, uv


@pytest.mark.parametrize("name", ["grey.png", "colour.png", "grey.jpg", "colour.jpeg"])
def test_read_image_gives_grey_uint8(files, name):
    d, img, _ = files
    out = read_image(d / name)
    assert out.dtype == np.uint8 and out.shape == img.shape
    if name == "grey.png":
        np.testing.assert_array_equal(out, img)


@pytest.mark.parametrize("name, match", [("missing.png", "no such image file"),
                                         ("notes.png", "not an image"),
                                         ("empty.png", "empty file"),
                                         (".", "is a directory")])
def test_read_image_errors_name_the_path(files, name, match):
    d, _, _ = files
    with pytest.raises(InvalidInputError, match=match) as e:
        read_image(d / name)
    assert str(d / name) in str(e.value) or name == "."


def test_detect_images_in_order_with_every_failure_as_a_status(files, capsys):
    d, _, uv = files
    names = ["grey.png", "missing.png", "colour.png", "notes.png", "grey.jpg", "empty.png",
             "colour.jpeg", "small.png"]
    out = detect_images([d / n for n in names], ARUCO, image_size=SIZE, workers=2, progress=True)
    assert [o.status for o in out] == [
        "ok", f"unreadable image: {d / 'missing.png'}: no such image file", "ok",
        f"unreadable image: {d / 'notes.png'}: not an image (or a damaged one)", "ok",
        f"unreadable image: {d / 'empty.png'}: empty file, expected an image", "ok",
        "wrong image size 320x240, expected 640x480"]
    for o, n in zip(out, names):
        if o.ok:
            tol = 0.1 if n.endswith(".png") else 0.3  # JPEG at quality 95
            assert np.linalg.norm(o.uv_px - uv) < tol, n
        else:
            assert o.uv_px is None
    assert "8/8" in capsys.readouterr().err


def test_detect_images_workers_agree_with_one_process(files):
    d, _, _ = files
    paths = [d / "grey.png", d / "colour.png", d / "grey.jpg"] * 3
    a = detect_images(paths, ARUCO, workers=2)
    b = detect_images(paths, ARUCO, workers=1)
    assert [x.status for x in a] == [x.status for x in b] == ["ok"] * 9
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.uv_px, y.uv_px)
    # without image_size, any size is detected
    assert detect_images([d / "small.png"], ARUCO)[0].status != "wrong image size"
    assert detect_images([], ARUCO) == []


def test_detect_images_survives_a_script_without_main_guard(files, tmp_path):
    # fork-server workers re-run an unguarded script, which then fails in them; the pool
    # breaks and detect_images finishes in the calling process, with a warning
    import subprocess
    import sys

    d, _, _ = files
    script = tmp_path / "unguarded.py"
    script.write_text(
        "import logging\n"
        "from fg_handeye.io.dataset import Marker\n"
        "from fg_handeye.vision.marker import detect_images\n"
        "logging.basicConfig()\n"
        f"out = detect_images([{str(d / 'grey.png')!r}] * 4 + [{str(d / 'empty.png')!r}],\n"
        "                    Marker(type='aruco', dictionary='DICT_4X4_50', id=7), workers=2)\n"
        "print([o.status for o in out])\n")
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip().splitlines()[-1].startswith("['ok', 'ok', 'ok', 'ok', 'unreadable image:")
    assert "detecting the remaining" in run.stderr


@settings(max_examples=40, deadline=None)
@given(data=st.binary(max_size=2000))
def test_read_image_fuzz_never_crashes(tmp_path_factory, data):
    # any bytes: a grey uint8 image or an InvalidInputError naming the file, nothing else
    p = tmp_path_factory.mktemp("fuzz") / "x.png"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + data if data[:1] == b"\x00" else data)
    try:
        img = read_image(p)
    except InvalidInputError as e:
        assert str(p) in str(e)
    else:
        assert img.dtype == np.uint8 and img.ndim == 2
    assert detect_images([p], ARUCO)[0].status != ""


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(1, 64), w=st.integers(1, 64))
def test_detect_marker_fuzz_arrays(seed, h, w):
    img = np.random.default_rng(seed).integers(0, 256, (h, w), dtype=np.uint8)
    for marker in (ARUCO, DOT, BRIGHT):
        d = detect_marker(img, marker)
        assert (d.uv_px is None) == (d.status != "ok")
