"""vision/render_marker.py: geometry and photometry of the synthetic marker images."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fg_handeye.io.dataset import Marker
from fg_handeye.errors import InvalidInputError
from fg_handeye.vision.render_marker import (BACKGROUND, BLACK, WHITE, dot_image_centre, marker_extent,
                               random_camera_T_marker, render_marker)

K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
ARUCO = Marker(type="aruco", dictionary="DICT_4X4_50", id=7)
DOT = Marker(type="dot", polarity="dark")


def facing(x: float = 0.0, y: float = 0.0, z: float = 0.5) -> np.ndarray:
    """A marker facing the camera squarely (marker z towards it, marker y up in the image)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [x, y, z]
    return T


def test_shape_dtype_and_uv_true_is_the_projection_of_the_centre():
    rng = np.random.default_rng(0)
    T = random_camera_T_marker(rng, K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.04)
    img, uv = render_marker(camera_T_marker=T, K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.04)
    assert img.shape == (480, 640) and img.dtype == np.uint8
    p = K @ T[:3, 3]
    np.testing.assert_allclose(uv, p[:2] / p[2], atol=1e-12)


def test_frontal_aruco_is_pixel_exact():
    # 0.06 m at 0.5 m with f = 600: a 72 px black square, 12 px modules, centred on (319.5, 239.5)
    img, uv = render_marker(camera_T_marker=facing(), K=K, image_size=SIZE, marker=ARUCO,
                            marker_size_m=0.06)
    np.testing.assert_allclose(uv, [319.5, 239.5])
    # the black square covers pixels 284..355, the quiet zone 272..367, the rest is background
    assert np.all(img[240, 284:296] == BLACK)  # the black border module, left
    assert np.all(img[240, 272:284] == WHITE)  # the quiet zone
    assert np.all(img[240, :272] == BACKGROUND) and np.all(img[240, 368:] == BACKGROUND)
    assert np.all(img[204:216, 300] == BLACK)  # the top border module
    import cv2

    bits = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), 7, 6, borderBits=1)
    sampled = img[204 + 6:276:12, 284 + 6:356:12]  # the module centres
    np.testing.assert_array_equal(sampled > 128, bits > 127)


def test_dot_area_is_anti_aliased_exactly():
    # the grey-level deficit over the square is the disc's area in pixels (box-filtered edges)
    T = facing(0.0013, -0.0007, 0.5)  # off the pixel grid
    img, _ = render_marker(camera_T_marker=T, K=K, image_size=SIZE, marker=DOT, marker_size_m=0.05,
                           supersample=8)
    r_px = 0.025 * 600 / 0.5
    cover = (WHITE - img[200:280, 280:360].astype(float)) / (WHITE - BLACK)
    assert cover.sum() == pytest.approx(math.pi * r_px ** 2, rel=2e-3)


@pytest.mark.parametrize("seed", range(4))
def test_tilted_dot_centroid_is_the_ellipse_centre_not_the_projected_centre(seed):
    rng = np.random.default_rng(seed)
    T = random_camera_T_marker(rng, K=K, image_size=SIZE, marker=DOT, marker_size_m=0.05,
                               size_px=(80, 120), max_tilt_deg=60)
    img, uv = render_marker(camera_T_marker=T, K=K, image_size=SIZE, marker=DOT, marker_size_m=0.05)
    centre = dot_image_centre(camera_T_marker=T, K=K, marker_size_m=0.05)
    # weigh the pixels whose centre maps within 1.4 radii of the disc's centre on the plane:
    # the whole anti-aliased disc, and none of the square's edge (2 radii away)
    x0, y0 = np.floor(centre - 70).astype(int)
    win = img[y0:y0 + 140, x0:x0 + 140].astype(float)
    V, U = np.mgrid[0:140, 0:140]
    H = K @ T[:3][:, [0, 1, 3]]
    q = np.linalg.solve(H, np.stack([U.ravel() + x0, V.ravel() + y0, np.ones(U.size)]))
    near = (np.hypot(q[0] / q[2], q[1] / q[2]) < 1.4 * 0.025).reshape(U.shape)
    w = np.where(near, (WHITE - win) / (WHITE - BLACK), 0.0)
    centroid = np.array([(w * U).sum(), (w * V).sum()]) / w.sum() + [x0, y0]
    np.testing.assert_allclose(centroid, centre, atol=0.02)
    assert np.linalg.norm(centre - uv) > 0.05  # the perspective bias exists


def test_dot_image_centre_equals_projection_when_frontal():
    T = facing(0.01, 0.02, 0.4)
    centre = dot_image_centre(camera_T_marker=T, K=K, marker_size_m=0.05)
    p = K @ T[:3, 3]
    np.testing.assert_allclose(centre, p[:2] / p[2], atol=1e-9)


def test_bright_dot_inverts_the_polarity():
    img, _ = render_marker(camera_T_marker=facing(), K=K, image_size=SIZE,
                           marker=Marker(type="dot", polarity="bright"), marker_size_m=0.05)
    assert img[240, 320] == WHITE and img[240, 320 + 45] == BLACK and img[0, 0] == BACKGROUND
    assert marker_extent(DOT, 0.05) == pytest.approx(0.05)


def test_back_side_shows_only_background():
    T = facing()
    T[:3, :3] = np.diag([1.0, 1.0, 1.0])  # marker z pointing away from the camera
    img, uv = render_marker(camera_T_marker=T, K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.06)
    assert np.all(img == BACKGROUND)
    np.testing.assert_allclose(uv, [319.5, 239.5])


def test_plane_crossing_behind_the_camera_renders_only_the_front():
    # a huge marker seen nearly edge-on: the horizon runs through the image; rays above it
    # would meet the plane behind the camera and must show background, not a mirrored pattern
    c, s = math.cos(math.radians(80)), math.sin(math.radians(80))
    T = facing(z=0.5)
    T[:3, :3] = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ np.diag([1.0, -1.0, -1.0])
    img, _ = render_marker(camera_T_marker=T, K=K, image_size=SIZE, marker=DOT, marker_size_m=50.0)
    # the camera sees the plane's front, up to the horizon v = cy + f tan(10 deg); below it
    # the rays meet the plane behind the camera
    rows_marked = np.where(np.any(img != BACKGROUND, axis=1))[0]
    horizon = 239.5 + 600 * math.tan(math.radians(10))
    assert rows_marked.size > 0 and rows_marked.max() <= horizon + 1
    assert img[240, 320] == BLACK  # the dot's centre


def test_noise_is_seeded_and_has_the_requested_sigma():
    kw = dict(camera_T_marker=facing(), K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.06, noise_sigma=3.0)
    a, _ = render_marker(**kw, rng=np.random.default_rng(5))
    b, _ = render_marker(**kw, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    flat = a[:150, :].astype(float)  # background only
    assert flat.std() == pytest.approx(3.0, rel=0.05)
    assert flat.mean() == pytest.approx(BACKGROUND, abs=0.1)


def test_blur_and_lighting():
    kw = dict(camera_T_marker=facing(), K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.06)
    sharp, _ = render_marker(**kw)
    blurred, _ = render_marker(**kw, blur_sigma_px=1.5)
    assert np.abs(np.diff(blurred.astype(float), axis=1)).max() < 0.5 * np.abs(np.diff(sharp.astype(float), axis=1)).max()
    lit, _ = render_marker(**kw, lighting=0.3, rng=np.random.default_rng(1))
    bg = lit[:150].astype(float) / BACKGROUND
    assert bg.min() >= 0.7 - 0.01 and bg.max() <= 1.3 + 0.01 and bg.max() - bg.min() > 0.1


@pytest.mark.parametrize("seed", range(10))
def test_random_pose_faces_the_camera_inside_the_image(seed):
    rng = np.random.default_rng(seed)
    T = random_camera_T_marker(rng, K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.05,
                               size_px=(20, 150), max_tilt_deg=60, margin_px=5)
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    view = -T[:3, 3] / np.linalg.norm(T[:3, 3])
    assert math.degrees(math.acos(R[:, 2] @ view)) <= 60 + 1e-9
    img, _ = render_marker(camera_T_marker=T, K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.05)
    marked = np.argwhere(img != BACKGROUND)
    assert marked.min() >= 4 and marked[:, 0].max() <= 480 - 5 and marked[:, 1].max() <= 640 - 5


@pytest.mark.parametrize("bad, match", [
    (dict(camera_T_marker=np.eye(3)), "camera_T_marker"),
    (dict(camera_T_marker=np.diag([1.0, 1.0, 2.0, 1.0])), "rotation"),
    (dict(K=np.eye(2)), "K"),
    (dict(image_size=(640,)), "image_size"),
    (dict(image_size=(640.5, 480)), "image_size"),
    (dict(marker_size_m=-1.0), "marker_size_m"),
    (dict(noise_sigma=-1.0), "noise_sigma"),
    (dict(supersample=0), "supersample"),
    (dict(marker=Marker(type="aruco", dictionary="DICT_NOPE", id=0)), "dictionary"),
    (dict(marker=Marker(type="aruco", dictionary="DICT_4X4_50", id=50)), "marker.id"),
    (dict(marker=Marker(type="square")), "marker.type"),
])
def test_invalid_arguments(bad, match):
    kw = dict(camera_T_marker=facing(), K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.06)
    kw.update(bad)
    with pytest.raises(InvalidInputError, match=match):
        render_marker(**kw)


def test_marker_behind_the_camera_is_an_error():
    with pytest.raises(InvalidInputError, match="in front of the camera"):
        render_marker(camera_T_marker=facing(z=-0.5), K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.06)
