"""camera.py: the lens models against OpenCV, their Jacobians, undistortion, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fg_handeye.core.camera import (INTRINSICS_NAMES, MODELS, Equidistant, Intrinsics, Lens, PlumbBob,
                               RationalPolynomial, make_lens, project, project_jacobians,
                               undistort_pixels)

cv2 = pytest.importorskip("cv2")


def random_coefficients(rng, model: str, n: int | None = None) -> np.ndarray:
    """Coefficients in the issue's ranges (k1 in [-0.4, 0.1], k2 in [-0.1, 0.25], p up to 1e-3)."""
    if model == "equidistant":
        return rng.uniform([-0.1, -0.05, -0.02, -0.01], [0.1, 0.05, 0.02, 0.01])
    c = np.r_[rng.uniform(-0.4, 0.1), rng.uniform(-0.1, 0.25), rng.uniform(-1e-3, 1e-3, 2),
              rng.uniform(-0.05, 0.05)]
    if model == "rational_polynomial":
        c = np.r_[c, rng.uniform(-0.1, 0.3), rng.uniform(-0.05, 0.1), rng.uniform(-0.02, 0.05)]
    return c if n is None else c[:n]


def random_K5(rng, skew: bool = False) -> np.ndarray:
    fx = rng.uniform(400, 1500)
    return np.array([fx, fx * rng.uniform(0.95, 1.05), rng.uniform(-3, 3) if skew else 0.0,
                     rng.uniform(300, 700), rng.uniform(200, 500)])


def random_points(rng, lens: Lens | None, n: int = 300, r_cap: float = 1.0) -> np.ndarray:
    """Camera-frame points whose normalised radius stays within 0.95 of the monotonic radius."""
    r_max = min(r_cap, 0.95 * lens.monotonic_radius()) if lens is not None else r_cap
    rho = r_max * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0.2, 3.0, n)
    return np.c_[rho * np.cos(phi) * z, rho * np.sin(phi) * z, z]


def K_matrix(K5):
    fx, fy, s, cx, cy = K5
    return np.array([[fx, s, cx], [0, fy, cy], [0, 0, 1.0]])


def test_models_declare_their_parameters_once():
    assert INTRINSICS_NAMES == ("fx", "fy", "skew", "cx", "cy") == Intrinsics.NAMES
    assert set(MODELS) == {"plumb_bob", "rational_polynomial", "equidistant"}
    assert MODELS["plumb_bob"].COEFFICIENTS == ("k1", "k2", "p1", "p2", "k3")
    assert RationalPolynomial.COEFFICIENTS == ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
    assert Equidistant.COEFFICIENTS == ("k1", "k2", "k3", "k4")
    for m in MODELS.values():
        assert m.n == len(m.COEFFICIENTS) and MODELS[m.name] is m


@pytest.mark.parametrize("model,n", [("plumb_bob", 4), ("plumb_bob", 5), ("rational_polynomial", 8)])
@pytest.mark.parametrize("seed", range(6))
def test_project_equals_cv2_projectPoints(model, n, seed):
    rng = np.random.default_rng(seed)
    c = random_coefficients(rng, model, n)
    lens = make_lens(model, c)
    assert lens.coefficients.shape == (MODELS[model].n,)
    K5 = random_K5(rng)
    p = random_points(rng, lens)
    ref, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K_matrix(K5), c)
    np.testing.assert_allclose(project(p, K5, lens), ref[:, 0], atol=1e-9, rtol=0)


@pytest.mark.parametrize("seed", range(6))
def test_equidistant_equals_cv2_fisheye_projectPoints_with_alpha(seed):
    rng = np.random.default_rng(seed)
    c = random_coefficients(rng, "equidistant")
    lens = make_lens("equidistant", c)
    K5 = random_K5(rng, skew=seed % 2 == 1)  # fisheye has skew: alpha = skew / fx
    p = random_points(rng, lens, r_cap=3.0)  # up to 72 deg off axis
    K = K_matrix(K5)
    K[0, 1] = 0.0
    ref, _ = cv2.fisheye.projectPoints(p[None], np.zeros(3), np.zeros(3), K, c, alpha=K5[2] / K5[0])
    np.testing.assert_allclose(project(p, K5, lens), ref[0], atol=1e-9, rtol=0)


def test_skew_follows_the_hand_formula():
    rng = np.random.default_rng(7)
    K5 = random_K5(rng, skew=True)
    lens = make_lens("plumb_bob", [-0.2, 0.05, 5e-4, -3e-4, 0.01])
    p = random_points(rng, lens, n=50)
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    r2 = x * x + y * y
    radial = 1 - 0.2 * r2 + 0.05 * r2 ** 2 + 0.01 * r2 ** 3
    xd = x * radial + 2 * 5e-4 * x * y - 3e-4 * (r2 + 2 * x * x)
    yd = y * radial + 5e-4 * (r2 + 2 * y * y) + 2 * -3e-4 * x * y
    fx, fy, s, cx, cy = K5
    np.testing.assert_allclose(project(p, K5, lens), np.c_[fx * xd + s * yd + cx, fy * yd + cy], atol=1e-9)
    # without a lens: the pinhole K p / z
    h = p @ K_matrix(K5).T
    np.testing.assert_allclose(project(p, K5, None), h[:, :2] / h[:, 2:], atol=1e-9)


def _all_lenses(rng):
    return [make_lens(m, random_coefficients(rng, m)) for m in MODELS]


@pytest.mark.parametrize("seed", range(4))
def test_distort_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    for lens in _all_lenses(rng):
        p = random_points(rng, lens, n=40)
        xy = p[:, :2] / p[:, 2:]
        xy[0] = [0.0, 0.0]       # the centre (the fisheye's series branch)
        xy[1] = [3e-7, -2e-7]
        J_xy, J_c = lens.model.distort_jacobians(xy, lens.coefficients)
        h = 1e-6
        for k in range(2):
            e = np.zeros(2)
            e[k] = h
            fd = (lens.distort(xy + e) - lens.distort(xy - e)) / (2 * h)
            np.testing.assert_allclose(J_xy[:, :, k], fd, atol=2e-9, err_msg=f"{lens.name} d/dxy[{k}]")
        for k in range(lens.model.n):
            e = np.zeros(lens.model.n)
            e[k] = h
            fd = (lens.model.distort(xy, lens.coefficients + e) - lens.model.distort(xy, lens.coefficients - e)) / (2 * h)
            np.testing.assert_allclose(J_c[:, :, k], fd, atol=2e-9, err_msg=f"{lens.name} d/d{lens.model.COEFFICIENTS[k]}")


@pytest.mark.parametrize("seed", range(4))
def test_project_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    K5 = random_K5(rng, skew=True)
    for lens in [None, *_all_lenses(rng)]:
        p = random_points(rng, lens, n=30)
        J_p, J_K, J_c = project_jacobians(p, K5, lens)
        assert J_c.shape == (30, 2, 0 if lens is None else lens.model.n)
        for k in range(3):
            h = 1e-6 * p[:, 2:3]
            e = np.zeros(3)
            e[k] = 1.0
            fd = (project(p + h * e, K5, lens) - project(p - h * e, K5, lens)) / (2 * h)
            np.testing.assert_allclose(J_p[:, :, k], fd, rtol=1e-6, atol=1e-5)
        for k in range(5):
            e = np.zeros(5)
            e[k] = 1e-3
            fd = (project(p, K5 + e, lens) - project(p, K5 - e, lens)) / 2e-3
            np.testing.assert_allclose(J_K[:, :, k], fd, atol=1e-8)
        for k in range(0 if lens is None else lens.model.n):
            e = np.zeros(lens.model.n)
            e[k] = 1e-6
            up = make_lens(lens.model, lens.coefficients + e)
            dn = make_lens(lens.model, lens.coefficients - e)
            fd = (project(p, K5, up) - project(p, K5, dn)) / 2e-6
            np.testing.assert_allclose(J_c[:, :, k], fd, rtol=1e-6, atol=2e-6)


@pytest.mark.parametrize("seed", range(10))
def test_undistort_inverts_distort_inside_the_monotonic_radius(seed):
    rng = np.random.default_rng(100 + seed)
    for lens in _all_lenses(rng):
        p = random_points(rng, lens, n=500, r_cap=1.5)
        xy = p[:, :2] / p[:, 2:]
        back = lens.undistort(lens.distort(xy))
        assert np.isfinite(back).all(), lens
        np.testing.assert_allclose(back, xy, atol=1e-12, rtol=0)


def test_a_lens_that_nearly_folds_is_refused_not_inverted_to_a_wrong_point():
    # the radial slope of this rational lens dips to 1e-4 near r = 1.15 without reaching 0: with
    # p1 = -1e-3 the 2-D map folds there, and a point had two pre-images 0.014 apart
    c = [-0.36003587467707876, 0.035606267319741425, -0.0009814752474110171, 0.0001308943290140776,
         0.02378963516268537, 0.04803679076248857, 0.03521121328810507, 0.0064433946668055984]
    lens = make_lens("rational_polynomial", c)
    assert lens.monotonic_radius() < 1.15
    xy = np.array([[-0.08236862, 1.15806771]])
    assert np.isnan(lens.undistort(lens.distort(xy))).all()


def test_undistort_near_the_pole_of_a_rational_lens():
    # the denominator 1 + k4 r^2 + k5 r^4 + k6 r^6 vanishes at r = 2.103: r_d grows without
    # bound towards it, and undistortion must still find the pre-image well inside
    lens = make_lens("rational_polynomial", [2.5e-3, 0.1828, 3.07e-5, -4.28e-4, -0.0446, 0.0533, 0.01127, -0.01683])
    r_star = lens.monotonic_radius()
    assert 2.0 < r_star < 2.2
    rng = np.random.default_rng(3)
    rho = 0.95 * r_star * np.sqrt(rng.uniform(0, 1, 2000))
    phi = rng.uniform(0, 2 * np.pi, 2000)
    xy = np.c_[rho * np.cos(phi), rho * np.sin(phi)]
    np.testing.assert_allclose(lens.undistort(lens.distort(xy)), xy, atol=1e-12, rtol=0)


def test_monotonic_radius_of_a_strong_barrel_lens():
    # k1 = -0.4 alone: r_d = r (1 - 0.4 r^2) peaks at r = 1 / sqrt(1.2); its slope
    # 1 - 1.2 r^2 falls to MIN_RADIAL_SLOPE = 0.05 at r = sqrt(0.95 / 1.2)
    lens = make_lens("plumb_bob", [-0.4, 0, 0, 0, 0])
    r_star = lens.monotonic_radius()
    assert r_star == pytest.approx(math.sqrt(0.95 / 1.2), rel=1e-12)
    # a distorted radius beyond the peak has no pre-image: NaN, never a wrong value
    r_peak = 1 / math.sqrt(1.2)
    peak = r_peak * (1 - 0.4 * r_peak ** 2)
    out = lens.undistort([[peak * 1.01, 0.0], [0.0, peak * 0.9999], [5.0, 5.0]])
    assert np.isnan(out[0]).all() and np.isnan(out[2]).all()
    # just below the peak, the pre-image lies between r_star and the peak: refused too
    assert np.isnan(out[1]).all()
    inside = r_star * (1 - 0.4 * r_star ** 2)
    out = lens.undistort([[0.0, 0.999 * inside]])
    assert np.isfinite(out).all() and np.hypot(*out[0]) < r_star
    # just inside the peak it is still exact
    x = np.array([[0.98 * r_star, 0.0]])
    np.testing.assert_allclose(lens.undistort(lens.distort(x)), x, atol=1e-12)
    # monotonic models report inf; a rational model's pole bounds it
    assert make_lens("plumb_bob", [0.1, 0.05, 0, 0, 0]).monotonic_radius() == math.inf
    assert make_lens("rational_polynomial", [0, 0, 0, 0, 0, -1.0, 0, 0]).monotonic_radius() <= 1.0
    # fisheye: theta_d'(theta) = 1 - 0.9 theta^2 falls to 0.05 at theta = sqrt(0.95 / 0.9) < pi/2
    fe = make_lens("equidistant", [-0.3, 0, 0, 0])
    assert fe.monotonic_radius() == pytest.approx(math.tan(math.sqrt(0.95 / 0.9)), rel=1e-12)
    assert make_lens("equidistant", [0.01, 0, 0, 0]).monotonic_radius() == math.inf


@pytest.mark.parametrize("seed", range(3))
def test_undistort_pixels_is_the_pinhole_pixel_with_its_jacobian(seed):
    rng = np.random.default_rng(200 + seed)
    K5 = random_K5(rng, skew=True)
    for lens in _all_lenses(rng):
        p = random_points(rng, lens, n=60)
        uv = project(p, K5, lens)
        ideal, J = undistort_pixels(uv, K5, lens)
        np.testing.assert_allclose(ideal, project(p, K5, None), atol=1e-8)
        h = 1e-4
        for k in range(2):
            e = np.zeros(2)
            e[k] = h
            fd = (undistort_pixels(uv + e, K5, lens)[0] - undistort_pixels(uv - e, K5, lens)[0]) / (2 * h)
            np.testing.assert_allclose(J[:, :, k], fd, atol=1e-6)
    uv = rng.uniform(0, 600, (5, 2))
    ideal, J = undistort_pixels(uv, K5, None)
    np.testing.assert_array_equal(ideal, uv)
    np.testing.assert_array_equal(J, np.tile(np.eye(2), (5, 1, 1)))
    # a pixel beyond the lens' monotonic radius: NaN value and Jacobian
    strong = make_lens("plumb_bob", [-0.4, 0, 0, 0, 0])
    ideal, J = undistort_pixels([[K5[3] + K5[0] * 0.9, K5[4]]], K5, strong)
    assert np.isnan(ideal).all() and np.isnan(J).all()


def test_lens_validation():
    lens = make_lens(PlumbBob, [-0.1, 0.01, 0, 0])             # 4 coefficients: k3 = 0
    assert lens.name == "plumb_bob" and lens.coefficients.tolist() == [-0.1, 0.01, 0, 0, 0]
    assert lens.sigma is None and not lens.estimated.any()
    lens = Lens("plumb_bob", [-0.1, 0.01, 0, 0, 0], [0.01, 0.01, 1e-4, 1e-4, 0])
    assert lens.estimated.tolist() == [True, True, True, True, False]
    assert lens == make_lens(MODELS["plumb_bob"], [-0.1, 0.01, 0, 0, 0], [0.01, 0.01, 1e-4, 1e-4, 0])
    assert lens.as_dict() == {"model": "plumb_bob", "coefficients": [-0.1, 0.01, 0, 0, 0],
                              "sigma": [0.01, 0.01, 1e-4, 1e-4, 0]}
    with pytest.raises(ValueError, match=r"^model: expected one of plumb_bob, rational_polynomial, equidistant"):
        make_lens("fov", [0.1])
    with pytest.raises(ValueError, match=r"^coefficients: rational_polynomial takes 8 numbers"):
        make_lens("rational_polynomial", [0.1] * 5)
    with pytest.raises(ValueError, match=r"^coefficients: equidistant takes 4 numbers .*got 5"):
        make_lens("equidistant", [0.1] * 5)
    with pytest.raises(ValueError, match=r"^coefficients: nan is not a finite number \(k2\)"):
        make_lens("equidistant", [0.1, float("nan"), 0, 0])
    with pytest.raises(ValueError, match=r"^coefficients: expected a list of numbers"):
        make_lens("equidistant", "0.1 0 0 0")
    with pytest.raises(ValueError, match=r"^sigma: plumb_bob takes 4 or 5 numbers"):
        make_lens("plumb_bob", [0.1] * 5, [0.1] * 3)
    with pytest.raises(ValueError, match=r"^sigma: std-devs must be non-negative, got -0.1 for p1"):
        make_lens("plumb_bob", [0.1] * 5, [0.1, 0.1, -0.1, 0, 0])
    with pytest.raises(ValueError, match=r"^sigma: inf is not a finite number"):
        make_lens("plumb_bob", [0.1] * 5, [math.inf, 0, 0, 0, 0])
