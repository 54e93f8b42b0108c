import numpy as np
import pytest

from fg_handeye.core import geometry as g
from fg_handeye.sim.point import random_rotation


@pytest.mark.parametrize("seed", range(20))
def test_quaternion_round_trip(seed):
    R = random_rotation(np.random.default_rng(seed))
    q = g.matrix_to_quat_xyzw(R)
    assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(g.quat_xyzw_to_matrix(q), R, atol=1e-12)


def test_quaternion_order_is_xyzw():
    # 90 deg about z: [x, y, z, w] = [0, 0, sin45, cos45]
    R = g.quat_xyzw_to_matrix([0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)


@pytest.mark.parametrize("seed", range(10))
def test_exp_log_inverse_and_adjoint(seed):
    rng = np.random.default_rng(seed)
    xi = rng.normal(size=6)
    xi[:3] *= 3.0 / max(np.linalg.norm(xi[:3]), 1)  # angles up to ~3 rad
    T = g.exp_se3(xi)
    np.testing.assert_allclose(g.log_se3(T), xi, atol=1e-9)
    np.testing.assert_allclose(g.inv_T(T) @ T, np.eye(4), atol=1e-12)
    eta = rng.normal(size=6) * 1e-3
    # T exp(eta) = exp(Ad_T eta) T
    np.testing.assert_allclose(T @ g.exp_se3(eta), g.exp_se3(g.adjoint(T) @ eta) @ T, atol=1e-12)


def test_log_near_pi():
    R = g.exp_so3([np.pi - 1e-7, 0, 0])
    np.testing.assert_allclose(g.log_so3(R), [np.pi - 1e-7, 0, 0], atol=1e-6)


def test_matches_gtsam_pose3_convention():
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(1)
    xi = rng.normal(size=6)
    np.testing.assert_allclose(gtsam.Pose3.Expmap(xi).matrix(), g.exp_se3(xi), atol=1e-12)
    T = g.exp_se3(xi)
    np.testing.assert_allclose(gtsam.Pose3.Logmap(gtsam.Pose3(T)), g.log_se3(T), atol=1e-10)


def test_project_to_so3():
    R = g.project_to_so3(np.diag([1.0013, 1, 1]))
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)
