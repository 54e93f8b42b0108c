"""Simulated captures and rendered images through a lens."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from fg_handeye import cli
from fg_handeye.core.camera import make_lens, project
from fg_handeye.io.dataset import Marker, load_dataset, moving_frame
from fg_handeye.vision.marker import detect_marker, read_image
from fg_handeye.errors import InvalidInputError
from fg_handeye.core.geometry import inv_T
from fg_handeye.vision.render_marker import make_lens_map, random_camera_T_marker, render_marker, undistort_image
from fg_handeye.sim.point import ImageOptions, random_lens, random_scene, simulate, write_simulation

BARREL = make_lens("plumb_bob", [-0.28, 0.19, 5e-4, -5e-4, 0.0])


def camera_points(truth):
    """The point in the camera frame at every station (from the reached poses)."""
    w_T_m = moving_frame(truth.setup, truth.base_T_flange_reached)
    c_T_w = inv_T(w_T_m @ truth.m_T_camera)
    return np.einsum("nij,j->ni", c_T_w[:, :3, :3], truth.w_p_point) + c_T_w[:, :3, 3]


@pytest.mark.parametrize("seed", range(12))
def test_pixels_go_through_the_lens_and_stay_where_it_is_invertible(seed):
    rng = np.random.default_rng(seed)
    lens = random_lens(rng, model=("plumb_bob", "rational_polynomial", "equidistant")[seed % 3], k3=True)
    ds, truth = random_scene(rng, lens=lens, sigma_px=0.0)
    c_p = camera_points(truth)
    K5 = truth.intrinsics.vector()
    np.testing.assert_allclose(ds.uv_px(), project(c_p, K5, lens), atol=1e-9)
    assert truth.lens == lens and ds.camera is None
    r = np.hypot(c_p[:, 0] / c_p[:, 2], c_p[:, 1] / c_p[:, 2])
    assert np.all(r < 0.98 * lens.monotonic_radius())
    w, h = ds.image_size
    uv = ds.uv_px()
    assert np.all((uv >= -0.5) & (uv <= [w - 0.5, h - 0.5]))


def test_a_strong_barrel_lens_keeps_every_point_inside_its_monotonic_radius():
    # k1 = -0.4, k2 = -0.1: r_d peaks at r = 0.81, inside a 75 deg field of view
    lens = make_lens("plumb_bob", [-0.4, -0.1, 0, 0, 0])
    ds, truth = simulate(seed=5, lens=lens, sigma_px=0.0, n_translations=20, n_rotations=20)
    c_p = camera_points(truth)
    r = np.hypot(c_p[:, 0] / c_p[:, 2], c_p[:, 1] / c_p[:, 2])
    assert r.max() < 0.98 * lens.monotonic_radius() < 0.81
    np.testing.assert_allclose(ds.uv_px(), project(c_p, truth.intrinsics.vector(), lens), atol=1e-9)


def test_the_scene_is_the_same_with_and_without_the_lens_in_the_file():
    a, ta = simulate(seed=2, lens=BARREL)
    b, tb = simulate(seed=2, lens=BARREL, lens_in_file="fixed")
    c, tc = simulate(seed=2, lens=BARREL, lens_in_file="prior")
    np.testing.assert_array_equal(a.uv_px(), b.uv_px())
    np.testing.assert_array_equal(a.uv_px(), c.uv_px())
    assert b.camera.intrinsics == tb.intrinsics and b.camera.sigma is None
    assert b.camera.lens == make_lens("plumb_bob", BARREL.coefficients) and b.camera.lens.sigma is None


def test_the_prior_in_the_file_is_drawn_about_the_truth():
    z = []
    for seed in range(60):
        ds, truth = simulate(seed=seed, lens=BARREL, lens_in_file="prior", n_translations=6, n_rotations=4)
        cam = ds.camera
        z.append((cam.intrinsics.vector() - truth.intrinsics.vector()) / cam.sigma)
        z.append((cam.lens.coefficients - truth.lens.coefficients) / cam.lens.sigma)
    z = np.concatenate(z)
    # 600 standard normals: mean square 1 within +-0.2 (4.3 standard errors), mean 0 within +-0.15
    assert abs(np.mean(z ** 2) - 1) < 0.2 and abs(np.mean(z)) < 0.15


def test_truth_and_dataset_files_carry_the_lens(tmp_path):
    ds, truth = simulate(seed=4, lens=BARREL, lens_in_file="prior")
    ds_path, truth_path = write_simulation(tmp_path, ds, truth)
    back = load_dataset(ds_path)
    assert back.camera.lens == ds.camera.lens and back.camera.intrinsics == ds.camera.intrinsics
    doc = yaml.safe_load(truth_path.read_text())
    assert doc["intrinsics"]["distortion"] == {"model": "plumb_bob", "coefficients": BARREL.coefficients.tolist()}
    _, pinhole = simulate(seed=4)
    assert "distortion" not in pinhole.to_document([])["intrinsics"]


def test_simulate_errors():
    with pytest.raises(InvalidInputError, match="lens_in_file: fixed needs a lens"):
        simulate(seed=0, lens_in_file="fixed")
    with pytest.raises(InvalidInputError, match="lens_in_file: expected one of none, fixed, prior"):
        simulate(seed=0, lens=BARREL, lens_in_file="sometimes")


def test_cli_simulate_with_a_lens(tmp_path, capsys):
    out = tmp_path / "sim"
    assert cli.main(["simulate", "-o", str(out), "--seed", "3", "--distortion", "equidistant:0.05,-0.01,0.002,0",
                     "--distortion-in-file", "fixed"]) == 0
    ds = load_dataset(out / "dataset.yaml")
    assert ds.camera.lens.name == "equidistant" and ds.camera.lens.coefficients.tolist() == [0.05, -0.01, 0.002, 0]
    doc = yaml.safe_load((out / "truth.yaml").read_text())
    assert doc["intrinsics"]["distortion"]["model"] == "equidistant"
    capsys.readouterr()
    for argv, msg in [
        (["--distortion", "plumb:0.1"], "--distortion: model: expected one of plumb_bob"),
        (["--distortion", "plumb_bob:0.1,0.2"], "--distortion: coefficients: plumb_bob takes 4 or 5 numbers"),
        (["--distortion", "plumb_bob:0.1,zero,0,0"], "--distortion: expected MODEL:c1,c2,... with numbers"),
        (["--distortion", "plumb_bob:nan,0,0,0"], "--distortion: coefficients: nan is not a finite number"),
        (["--distortion-in-file", "prior"], "--distortion-in-file prior: needs --distortion"),
    ]:
        assert cli.main(["simulate", "-o", str(tmp_path / "x"), *argv]) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"fg-handeye: error: {msg}"), (argv, err)
    assert not (tmp_path / "x").exists()


# --------------------------------------------------------------------------- rendered images

K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
K5 = np.array([600.0, 600.0, 0.0, 319.5, 239.5])
SIZE = (640, 480)
ARUCO = Marker(type="aruco", dictionary="DICT_4X4_50", id=7)


@pytest.fixture(scope="module")
def barrel_map():
    return make_lens_map(K, BARREL, SIZE)


def _renders(barrel_map, size_px, n, seed=1):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        T = random_camera_T_marker(rng, K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.04, size_px=size_px)
        yield render_marker(camera_T_marker=T, K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.04,
                            lens=BARREL, lens_map=barrel_map)


def _ideal_to_observed(uv_ideal):
    y = (uv_ideal[1] - K5[4]) / K5[1]
    x = (uv_ideal[0] - K5[3]) / K5[0]
    return project([[x, y, 1.0]], K5, BARREL)[0]


def test_rendered_centre_lands_at_the_projection_through_the_lens(barrel_map):
    # the image undistorted with the same lens has straight edges again; its detected centre,
    # projected through the lens, is the observed pixel of the marker's centre
    err = []
    for image, uv_true in _renders(barrel_map, (40, 160), 20):
        det = detect_marker(undistort_image(image, K, BARREL), ARUCO)
        assert det.ok, det.status
        err.append(np.linalg.norm(_ideal_to_observed(det.uv_px) - uv_true))
    assert np.sqrt(np.mean(np.square(err))) < 0.05


def test_detecting_straight_edges_in_the_distorted_image_is_biased(barrel_map):
    # vision/marker.py fits straight edges; through k1 = -0.28 they bow: a marker of 80-160 px is
    # off by 0.35 px RMS (measured), which is why undistort_image exists
    err = [np.linalg.norm(detect_marker(image, ARUCO).uv_px - uv_true)
           for image, uv_true in _renders(barrel_map, (80, 160), 10)]
    assert np.sqrt(np.mean(np.square(err))) > 0.15


def test_render_through_a_lens_validates_its_map(barrel_map):
    T = random_camera_T_marker(np.random.default_rng(0), K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.04)
    other = make_lens("plumb_bob", [-0.1, 0, 0, 0, 0])
    with pytest.raises(InvalidInputError, match="lens_map: made for another camera"):
        render_marker(camera_T_marker=T, K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.04,
                      lens=other, lens_map=barrel_map)
    # without a map one is built; the same image
    a, uv_a = render_marker(camera_T_marker=T, K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.04,
                            lens=BARREL, lens_map=barrel_map)
    b, uv_b = render_marker(camera_T_marker=T, K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.04, lens=BARREL)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(uv_a, uv_b)
    np.testing.assert_allclose(uv_a, project(T[:3, 3][None], K5, BARREL)[0], atol=1e-12)
    # barrel distortion: the ideal canvas is larger than the image
    assert barrel_map.canvas_size[0] > SIZE[0] and barrel_map.canvas_size[1] > SIZE[1]


def test_simulated_images_go_through_the_lens(tmp_path):
    ds, truth = simulate(seed=6, lens=BARREL, image_size=SIZE, n_translations=3, n_rotations=2, sigma_px=0.0)
    ds_path, _ = write_simulation(tmp_path, ds, truth, images=ImageOptions(marker_px=60.0, noise_sigma=0.0,
                                                                           blur_sigma_px=0.0, lighting=0.0))
    back = load_dataset(ds_path)
    K_true = truth.intrinsics.K()
    for st, uv_true in zip(back.stations, truth.uv_true_px):
        image = read_image(tmp_path / st.image)
        det = detect_marker(undistort_image(image, K_true, BARREL), back.marker)
        assert det.ok, (st.id, det.status)
        x = np.linalg.solve(K_true, [det.uv_px[0], det.uv_px[1], 1.0])
        assert np.linalg.norm(project(x[None], truth.intrinsics.vector(), BARREL)[0] - uv_true) < 0.1, st.id


def test_a_marker_in_the_corner_of_a_barrel_image_is_found_on_the_ideal_canvas(barrel_map):
    # the image's corner sees ideal pixels beyond the ideal image of the same size: on the
    # canvas of the lens map the marker is whole, and its centre maps back to the observed pixel
    from fg_handeye.core.camera import undistort_pixels

    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    uv_ideal, _ = undistort_pixels([[34.0, 30.0]], K5, BARREL)    # near the distorted image's corner
    ray = np.linalg.solve(K, [uv_ideal[0, 0], uv_ideal[0, 1], 1.0])
    T[:3, 3] = ray * 0.5
    image, uv_true = render_marker(camera_T_marker=T, K=K, image_size=SIZE, marker=ARUCO, marker_size_m=0.03,
                                   lens=BARREL, lens_map=barrel_map)
    np.testing.assert_allclose(uv_true, [34.0, 30.0], atol=1e-9)
    assert uv_ideal[0, 0] < 20 and uv_ideal[0, 1] < 20                  # its ideal pixel: near the edge
    assert detect_marker(image, ARUCO).ok                                # whole in the distorted image
    assert not detect_marker(undistort_image(image, K, BARREL), ARUCO).ok   # cut on the same-size one
    canvas = undistort_image(image, K, BARREL, origin=barrel_map.origin, size=barrel_map.canvas_size)
    det = detect_marker(canvas, ARUCO)
    assert det.ok, det.status
    uv_ideal = det.uv_px + barrel_map.origin
    assert np.linalg.norm(_ideal_to_observed(uv_ideal) - uv_true) < 0.1


def test_detect_marker_through_a_known_lens(barrel_map):
    # vision/marker.py with the lens: found in the distorted image, refined in the undistorted window
    err = []
    for image, uv_true in _renders(barrel_map, (40, 160), 20, seed=4):
        det = detect_marker(image, ARUCO, lens=BARREL, K5=K5)
        assert det.ok, det.status
        err.append(np.linalg.norm(det.uv_px - uv_true))
    assert np.sqrt(np.mean(np.square(err))) < 0.05
    with pytest.raises(InvalidInputError, match="K5: needed with a lens"):
        detect_marker(image, ARUCO, lens=BARREL)


def test_detect_images_through_a_known_lens_on_two_workers(tmp_path, barrel_map):
    from fg_handeye.vision.marker import detect_images
    from fg_handeye.vision.render_marker import write_image

    paths, truth = [], []
    for k, (image, uv_true) in enumerate(_renders(barrel_map, (40, 120), 6, seed=5)):
        write_image(tmp_path / f"{k}.png", image)
        paths.append(tmp_path / f"{k}.png")
        truth.append(uv_true)
    one = detect_images(paths, ARUCO, SIZE, workers=1, lens=BARREL, K5=K5)
    two = detect_images(paths, ARUCO, SIZE, workers=2, lens=BARREL, K5=K5)
    assert [d.status for d in one] == ["ok"] * 6
    np.testing.assert_array_equal(np.array([d.uv_px for d in one]), np.array([d.uv_px for d in two]))
    assert np.sqrt(np.mean(np.sum((np.array([d.uv_px for d in one]) - truth) ** 2, axis=1))) < 0.05
