"""Numpy SE(3) / SO(3) / quaternion helpers and validators (no gtsam here).

Conventions (STYLE.md): ``a_T_b`` is a (4, 4) float64 pose of frame b in frame a,
``a_p = a_T_b @ b_p``.  Quaternions carry their order in their name; files use
``quat_xyzw`` (ROS order).  Tangent vectors are ``xi = [wx, wy, wz, vx, vy, vz]``
(rad, m) with right perturbation ``T = T_hat @ exp(xi)``, which is GTSAM's Pose3
local coordinate.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

QUAT_NORM_TOL = 1e-3  # spec: a quaternion whose norm is off by more than 1e-3 is an input error


def skew(w: Array) -> Array:
    """Cross-product matrix ``[w]x`` of a 3-vector (or a stack, shape (n, 3) -> (n, 3, 3))."""
    w = np.asarray(w, dtype=np.float64)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


def quat_xyzw_to_matrix(quat_xyzw: Array) -> Array:
    """Rotation matrix of a unit quaternion [x, y, z, w]; works on stacks (n, 4) -> (n, 3, 3)."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat_xyzw(R: Array) -> Array:
    """Unit quaternion [x, y, z, w] of a rotation matrix, with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def make_T(R: Array, t: Array) -> Array:
    """Pose from rotation (3, 3) and translation (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def inv_T(a_T_b: Array) -> Array:
    """``b_T_a`` from ``a_T_b``; works on stacks (n, 4, 4)."""
    a_T_b = np.asarray(a_T_b, dtype=np.float64)
    R = a_T_b[..., :3, :3]
    t = a_T_b[..., :3, 3]
    out = np.zeros_like(a_T_b)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def exp_so3(w: Array) -> Array:
    """Rodrigues: rotation matrix of a rotation vector (rad)."""
    w = np.asarray(w, dtype=np.float64)
    theta = np.linalg.norm(w)
    K = skew(w)
    if theta < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(theta) / theta * K + (1 - np.cos(theta)) / theta**2 * (K @ K)


def log_so3(R: Array) -> Array:
    """Rotation vector (rad) of a rotation matrix, accurate near 0 and pi."""
    R = np.asarray(R, dtype=np.float64)
    cos_t = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos_t)
    vee = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-6:
        return 0.5 * vee
    if np.pi - theta < 1e-4:
        # near pi: axis from the symmetric part
        B = (R + np.eye(3)) / 2.0
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / np.sqrt(max(B[k, k], 1e-300))
        axis /= np.linalg.norm(axis)
        if np.dot(axis, vee) < 0:
            axis = -axis
        return theta * axis
    return theta / (2.0 * np.sin(theta)) * vee


def _left_jacobian_so3(w: Array) -> Array:
    theta = np.linalg.norm(w)
    K = skew(w)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * K
    return (np.eye(3) + (1 - np.cos(theta)) / theta**2 * K
            + (theta - np.sin(theta)) / theta**3 * (K @ K))


def exp_se3(xi: Array) -> Array:
    """Pose of a tangent vector ``[w; v]`` (GTSAM Pose3.Expmap convention)."""
    xi = np.asarray(xi, dtype=np.float64)
    w, v = xi[:3], xi[3:]
    return make_T(exp_so3(w), _left_jacobian_so3(w) @ v)


def log_se3(T: Array) -> Array:
    """Tangent vector ``[w; v]`` of a pose (GTSAM Pose3.Logmap convention)."""
    w = log_so3(T[:3, :3])
    return np.concatenate([w, np.linalg.solve(_left_jacobian_so3(w), T[:3, 3])])


def pose_error(T_hat: Array, T_true: Array) -> Array:
    """``xi`` with ``T_true = T_hat @ exp(xi)``: the error in the tangent space at ``T_hat``."""
    return log_se3(inv_T(T_hat) @ T_true)


def adjoint(a_T_b: Array) -> Array:
    """Adjoint of a pose in the [w; v] ordering: ``a_T_b exp(xi) = exp(Ad xi) a_T_b``."""
    R, t = a_T_b[:3, :3], a_T_b[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, 3:] = R
    Ad[3:, :3] = skew(t) @ R
    return Ad


def project_to_so3(M: Array) -> Array:
    """Closest rotation matrix (Frobenius) to a 3x3 matrix."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.linalg.det(U @ Vt)])
    return U @ D @ Vt


def axis_angle_deg(R: Array) -> tuple[Array, float]:
    """Unit axis and angle in degrees of a rotation (axis [0, 0, 1] for the identity)."""
    w = log_so3(R)
    angle = float(np.linalg.norm(w))
    axis = w / angle if angle > 1e-15 else np.array([0.0, 0.0, 1.0])
    return axis, float(np.degrees(angle))


def project_point(w_T_m: Array, m_T_c: Array, K: Array, w_p: Array) -> tuple[Array, Array]:
    """Pixels (n, 2) of the point ``w_p`` seen by the cameras ``w_T_m[i] @ m_T_c`` with
    intrinsics ``K`` (a (3, 3) matrix or ``[fx, fy, skew, cx, cy]``), and its depth (n,) [m]."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape == (5,):
        fx, fy, s, cx, cy = K
    else:
        fx, fy, s, cx, cy = K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]
    w_T_c = np.asarray(w_T_m) @ m_T_c
    R, t = w_T_c[:, :3, :3], w_T_c[:, :3, 3]
    c_p = np.einsum("nji,nj->ni", R, np.asarray(w_p) - t)
    x, y = c_p[:, 0] / c_p[:, 2], c_p[:, 1] / c_p[:, 2]
    return np.column_stack([fx * x + s * y + cx, fy * y + cy]), c_p[:, 2]


def exp_so3_many(w: Array) -> Array:
    """Rodrigues for a stack of rotation vectors (n, 3) -> (n, 3, 3) (vectorised :func:`exp_so3`)."""
    w = np.asarray(w, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1)[:, None, None]
    K = skew(w)
    small = theta < 1e-12
    t = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(t) / t)
    b = np.where(small, 0.5, (1 - np.cos(t)) / t**2)
    return np.eye(3) + a * K + b * (K @ K)
