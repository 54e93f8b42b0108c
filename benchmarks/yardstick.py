r"""An independent Cramer-Rao bound: the yardstick of the benchmarks, sharing no code with the
estimator (no gtsam, no fg_handeye import: its own SE(3) exponential, its own projection, numeric
Jacobians, priors added as information).

The unknowns ``theta`` are the hand-eye pose (right perturbation ``T Exp(xi)``, ``xi = [rot;
trans]`` in rad and m: to first order every chart with an identity differential, GTSAM's
included, agrees), the intrinsics ``[fx, fy, skew, cx, cy]`` and the point.  Where the robot's
reached pose is off the reported one (``robot_sigma``: ``base_T_flange Exp(delta)``, ``delta`` per
axis in the flange frame), the station's pose error is marginalised: the pixel of station ``i``
then has the covariance ``sigma^2 I + B_i S B_i^T`` with ``B_i`` the pixel's Jacobian by
``delta``.  The bound is

.. math:: \operatorname{CRB} = \Big(\sum_i J_i^T C_i^{-1} J_i + \Lambda_{prior}\Big)^{-1}

and, for intrinsics held fixed, the inverse over the remaining parameters (zeros in the
intrinsics' rows and columns).
"""

from __future__ import annotations

import numpy as np

N_THETA = 14   # hand-eye 6, intrinsics 5, point 3: the order of fg_handeye's joint covariance


def _hat(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def exp_se3(xi: np.ndarray) -> np.ndarray:
    """SE(3) exponential of ``[w; v]`` (Rodrigues, with the left Jacobian for the translation)."""
    w, v = np.asarray(xi[:3], float), np.asarray(xi[3:], float)
    th = float(np.linalg.norm(w))
    W = _hat(w)
    if th < 1e-9:
        R, V = np.eye(3) + W, np.eye(3) + 0.5 * W
    else:
        a, b = np.sin(th) / th, (1 - np.cos(th)) / th**2
        R = np.eye(3) + a * W + b * W @ W
        V = np.eye(3) + b * W + (th - np.sin(th)) / th**3 * W @ W
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, V @ v
    return T


def inv_se3(T: np.ndarray) -> np.ndarray:
    """Inverse of SE(3) matrices (..., 4, 4)."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros_like(T)
    out[..., :3, :3] = np.swapaxes(R, -1, -2)
    out[..., :3, 3] = -np.einsum("...ji,...j->...i", R, t)
    out[..., 3, 3] = 1.0
    return out


def plumb_bob(x: np.ndarray, y: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's radial-tangential distortion (k1 k2 p1 p2 k3), written out from its documentation."""
    k1, k2, p1, p2, k3 = c
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def pixels(setup: str, base_T_flange: np.ndarray, hand_eye: np.ndarray, K: np.ndarray,
           point: np.ndarray, lens: np.ndarray | None = None) -> np.ndarray:
    """(n, 2) pixels of the point. eye_in_hand: hand_eye = flange_T_camera, point in base;
    eye_to_hand: hand_eye = base_T_camera, point in flange; ``lens``: plumb_bob k1 k2 p1 p2 k3."""
    ph = np.r_[point, 1.0]
    if setup == "eye_in_hand":
        camera_T_base = inv_se3(base_T_flange @ hand_eye)
        c = camera_T_base @ ph
    else:
        c = (inv_se3(hand_eye) @ base_T_flange) @ ph
    x, y = c[:, 0] / c[:, 2], c[:, 1] / c[:, 2]
    if lens is not None:
        x, y = plumb_bob(x, y, lens)
    fx, fy, s, cx, cy = K
    return np.stack([fx * x + s * y + cx, fy * y + cy], axis=1)


def bound(setup: str, base_T_flange: np.ndarray, hand_eye: np.ndarray, K: np.ndarray, point: np.ndarray,
          sigma_px: float, *, camera_sigma: np.ndarray | str | None = None,
          robot_sigma: tuple[float, float] | None = None, lens: np.ndarray | None = None,
          lens_free: np.ndarray | None = None, lens_sigma: np.ndarray | None = None) -> np.ndarray:
    """The Cramer-Rao bound of [hand-eye 6, intrinsics 5, point 3] (14, 14), or with estimated
    lens coefficients [hand-eye 6, intrinsics 5, lens (the free ones), point 3].

    camera_sigma: None (no prior), ``"fixed"`` (intrinsics known), or (5,) prior std-devs [px].
    robot_sigma: None (poses exact) or (rotation rad, translation m) per axis of base_T_flange.
    lens: the true plumb_bob coefficients (k1 k2 p1 p2 k3), None = pinhole; lens_free: which of
    them are estimated (without a prior), the rest known; lens_sigma: (m,) zero-mean prior std-devs
    of the free coefficients, in order (a Bayesian bound: the prior's information is added), None =
    no prior."""
    n = len(base_T_flange)
    lens_free = np.zeros(5, bool) if lens_free is None else np.asarray(lens_free, bool)
    m = int(lens_free.sum())
    L = N_THETA + m
    h = np.r_[[1e-6] * 6, [1e-4] * 5, [1e-7] * m, [1e-6] * 3]

    def f(d: np.ndarray) -> np.ndarray:
        c = None
        if lens is not None:
            c = np.array(lens, float).copy()
            c[lens_free] += d[11:11 + m]
        return pixels(setup, base_T_flange, hand_eye @ exp_se3(d[:6]), K + d[6:11], point + d[11 + m:], c)

    J = np.empty((n, 2, L))
    for j in range(L):
        e = np.zeros(L)
        e[j] = h[j]
        J[:, :, j] = (f(e) - f(-e)) / (2 * h[j])
    C = np.broadcast_to(np.eye(2) * sigma_px**2, (n, 2, 2)).copy()
    if robot_sigma is not None:
        B = np.empty((n, 2, 6))
        for j in range(6):
            e = np.zeros(6)
            e[j] = 1e-6
            up = pixels(setup, base_T_flange @ exp_se3(e), hand_eye, K, point, lens)
            dn = pixels(setup, base_T_flange @ exp_se3(-e), hand_eye, K, point, lens)
            B[:, :, j] = (up - dn) / 2e-6
        S = np.diag([robot_sigma[0] ** 2] * 3 + [robot_sigma[1] ** 2] * 3)
        C += np.einsum("nak,kl,nbl->nab", B, S, B)
    Ci = np.linalg.inv(C)
    N = np.einsum("nap,nab,nbq->pq", J, Ci, J)
    free = np.ones(L, dtype=bool)
    if isinstance(camera_sigma, str):
        if camera_sigma != "fixed":
            raise ValueError(camera_sigma)
        free[6:11] = False
    elif camera_sigma is not None:
        sig = np.asarray(camera_sigma, float)
        free[6:11] = sig > 0
        N[6:11, 6:11] += np.diag(np.where(sig > 0, 1.0 / np.maximum(sig, 1e-300) ** 2, 0.0))
    if lens_sigma is not None:
        N[11:11 + m, 11:11 + m] += np.diag(1.0 / np.asarray(lens_sigma, float) ** 2)
    out = np.zeros((L, L))
    out[np.ix_(free, free)] = np.linalg.inv(N[np.ix_(free, free)])
    return 0.5 * (out + out.T)
