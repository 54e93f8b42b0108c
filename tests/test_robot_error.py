"""The robot's error smooth over poses (robot_error.py): the restricted likelihood, the
hyperparameters it finds, and the prediction at poses the calibration did not see."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fg_handeye.io.dataset import Setup
from fg_handeye.core.geometry import exp_so3, make_T
from fg_handeye.core.noise import pose_covariance
from fg_handeye.core.robot_error import WHITE_MIN_RATIO, RobotErrorFit, RobotErrorModel, fit, reml, reml_gradient

MODEL = RobotErrorModel(white_rot=math.radians(0.01), white_tra=0.1e-3, smooth_rot=math.radians(0.3),
                        smooth_tra=1.5e-3, length_m=0.25, length_rad=math.radians(60))


def _poses(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.stack([make_T(exp_so3(rng.normal(size=3) * 0.6), rng.uniform(-0.3, 0.3, 3) + [0.6, 0, 0.4])
                     for _ in range(n)])


def _draw(rng: np.random.Generator, model: RobotErrorModel, T: np.ndarray) -> np.ndarray:
    S = model.covariance(T)
    return (np.linalg.cholesky(S) @ rng.normal(size=len(S))).reshape(len(T), 6)


def test_reml_is_the_dense_restricted_likelihood():
    rng = np.random.default_rng(1)
    T = _poses(rng, 9)
    d = _draw(rng, MODEL, T)
    A = rng.normal(size=(54, 12))
    S = MODEL.covariance(T)
    Si = np.linalg.inv(S)
    N = A.T @ Si @ A
    r = d.ravel() - A @ np.linalg.solve(N, A.T @ Si @ d.ravel())
    dense = 0.5 * (r @ Si @ r + np.linalg.slogdet(S)[1] + np.linalg.slogdet(N)[1] + 42 * math.log(2 * math.pi))
    assert reml(MODEL, T, d, A) == pytest.approx(dense, rel=1e-10)


@pytest.mark.parametrize("smooth, with_noise, white_floor", [(True, True, False), (True, False, False),
                                                              (False, True, False), (True, True, True)])
def test_the_reml_gradient_is_the_likelihood_s(smooth, with_noise, white_floor):
    """reml_gradient's value is :func:`reml`'s and its gradient the central differences' (to 1e-6
    of its largest entry), with the measurement noise and without, the smooth part and without,
    and where the white rotation sits on its floor (WHITE_MIN_RATIO x the smooth one)."""
    rng = np.random.default_rng(4)
    T = _poses(rng, 10)
    d = _draw(rng, MODEL, T)
    A = rng.normal(size=(60, 12)) * 1e-2
    noise = np.stack([np.diag(rng.uniform(0.5, 2.0, 6)) * 1e-8 for _ in range(10)]) if with_noise else None
    h = np.log([MODEL.white_rot, MODEL.white_tra, MODEL.smooth_rot, MODEL.smooth_tra, MODEL.length_m,
                MODEL.length_rad]) + rng.normal(size=6) * 0.2
    if white_floor:
        h[0] = h[2] + math.log(1e-3)
    h = h if smooth else h[:2]
    e = np.exp(h)
    if smooth:
        e[:2] = np.maximum(e[:2], WHITE_MIN_RATIO * e[2:4])
        model = RobotErrorModel(*e)
    else:
        model = RobotErrorModel(white_rot=e[0], white_tra=e[1])
    v, g = reml_gradient(h, smooth, T, d, A, noise=noise)
    assert v == pytest.approx(reml(model, T, d, A, noise=noise), rel=1e-10)
    eps = 1e-6
    fd = np.array([(reml_gradient(h + eps * e, smooth, T, d, A, noise=noise)[0]
                    - reml_gradient(h - eps * e, smooth, T, d, A, noise=noise)[0]) / (2 * eps) for e in np.eye(len(h))])
    np.testing.assert_allclose(g, fd, atol=1e-6 * np.abs(fd).max())
    if white_floor:
        assert g[0] == 0.0


def test_without_the_smooth_part_it_is_robot_sigma():
    rng = np.random.default_rng(2)
    T = _poses(rng, 5)
    m = RobotErrorModel(white_rot=1e-3, white_tra=2e-4)
    S = pose_covariance(Setup.EYE_IN_HAND, T, 1e-3, 2e-4)
    dense = m.covariance(T)
    for i in range(5):
        np.testing.assert_allclose(dense[6 * i:6 * i + 6, 6 * i:6 * i + 6], S[i], rtol=1e-12)
    assert np.count_nonzero(dense - np.kron(np.eye(5), S[0])) == 0


def test_predictions_at_held_out_poses_are_within_their_covariance():
    """Condition on 25 stations' errors, predict 5 others: the prediction errors' NEES (chi2 with
    6 dof each) averages 6 over 40 draws (3-sigma band 6 +- 3 sqrt(12 / 200) = 6 +- 0.73), and
    the smooth part makes them smaller than the errors themselves."""
    rng = np.random.default_rng(3)
    nees, ratio = [], []
    for _ in range(40):
        T = _poses(rng, 30)
        d = _draw(rng, MODEL, T)
        f = RobotErrorFit(model=MODEL, base_T_flange=T[:25], delta=d[:25])
        mean, G, C = f.predict(T[25:])
        e = (d[25:] - mean).ravel()
        nees.append(e @ np.linalg.solve(C, e) / 5)
        ratio.append(np.sum(e ** 2) / np.sum(d[25:] ** 2))
    assert 5.27 < np.mean(nees) < 6.73, np.mean(nees)
    assert np.mean(ratio) < 0.7, np.mean(ratio)      # measured 0.54 (1 without the prediction)


def test_the_hyperparameters_are_found_and_the_smooth_part_only_where_it_is():
    """REML on 60 stations: the smooth amplitude within 40 % and the independent part within 30 %
    (one draw; its spread measured over seeds is about 15 %); on independent noise, the smooth
    model's likelihood gain stays below the chi-square(4) 1e-3 quantile (18.47)."""
    rng = np.random.default_rng(4)
    T = _poses(rng, 60)
    A = np.zeros((360, 0))
    d = _draw(rng, MODEL, T)
    m, _ = fit(T, d, A, smooth=True)
    assert abs(m.smooth_rot / MODEL.smooth_rot - 1) < 0.4 and abs(m.smooth_tra / MODEL.smooth_tra - 1) < 0.4, m
    assert abs(m.white_tra / MODEL.white_tra - 1) < 0.3, m
    white = RobotErrorModel(white_rot=math.radians(0.1), white_tra=0.5e-3)
    d = _draw(rng, white, T)
    _, nll_w = fit(T, d, A, smooth=False)
    _, nll_s = fit(T, d, A, smooth=True)
    assert 2 * (nll_w - nll_s) < 18.47


@pytest.mark.parametrize("length_deg", [30, 75, 180])
def test_the_kernel_is_a_covariance_over_any_orientations(length_deg):
    """Orientations spread over all of SO(3) (eye-in-hand views of a board from every side differ
    by up to 180 deg), positions close together: the kernel matrix has no negative eigenvalue
    at any correlation length.  A Gaussian of the angle itself had -7e-3 at 75 deg over one
    capture's 27 stations, larger than its independent part: the smooth model's Cholesky failed
    and the calibration fell back to independent noise (hand-eye NEES 640)."""
    from fg_handeye.core.geometry import exp_so3 as exp
    from fg_handeye.core.robot_error import kernel

    rng = np.random.default_rng(1)
    T = np.stack([make_T(exp(rng.normal(size=3) * 2.0), rng.uniform(-0.05, 0.05, 3)) for _ in range(60)])
    k = kernel(T, T, 1.0, math.radians(length_deg))
    assert np.linalg.eigvalsh(k)[0] > -1e-10
    theta = np.arccos(np.clip((np.einsum("aji,bji->ab", T[:, :3, :3], T[:, :3, :3]) - 1) / 2, -1, 1))
    geodesic = np.exp(-0.5 * (theta / math.radians(length_deg)) ** 2)
    if length_deg >= 75:                          # what the angle itself gives: not a covariance
        assert np.linalg.eigvalsh(geodesic)[0] < -1e-3
