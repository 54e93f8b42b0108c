r"""An independent Cramer-Rao bound for board captures, and the fit of a station-level noise
component: the yardstick of the board benchmarks, sharing no code with the estimator (no gtsam,
no fg_handeye import: yardstick.py's SE(3) exponential and plumb_bob, numeric Jacobians).

The unknowns ``theta`` (always in this order, 22 entries; the fixed ones get zero rows and
columns in the bound):

- the hand-eye ``m_T_camera`` (flange_T_camera or base_T_camera), right perturbation
  ``T Exp(xi)``, ``xi = [rot; trans]`` in rad and m;
- the camera ``[fx, fy, skew, cx, cy, k1, k2, p1, p2, k3]`` (px, unitless); which are estimated
  is an argument (:data:`BOARD_FREE` by default: what a board calibration estimates when the
  dataset gives no camera, OpenCV's model: no skew, k3 held at 0);
- the board pose ``w_T_target`` (base_T_target eye-in-hand, flange_T_target eye-to-hand), right
  perturbation.

The board's points are known in its frame; the stations' ``base_T_flange`` are the dataset's.
Station ``i``'s 2M pixels ``u_i`` (rows ``u0, v0, u1, v1, ...``) are

.. math:: u_i = \pi\big(K, d;\ (w\_T\_m[i]\ m\_T\_camera)^{-1}\ w\_T\_target\ p_j\big) + e_i,

with ``w_T_m[i] = base_T_flange[i]`` (eye-in-hand) or its inverse (eye-to-hand), and the errors

.. math:: e_i \sim N(0, C_i), \quad C_i = \sigma_i^2 I + B^r_i S_r B^{rT}_i + B^c_i S_c B^{cT}_i

where ``B^r_i`` is the pixels' Jacobian by the robot's pose error (``base_T_flange[i] Exp(delta)``,
flange frame, as yardstick.py) and ``B^c_i`` by a perturbation of the camera's pose shared by the
image's corners (``Exp(delta) camera_T_target``, camera frame): a station-level component of the
detector's error; ``sigma_i`` one for all stations or one per station.  The bound is
:math:`(\sum_i J_i^T C_i^{-1} J_i)^{-1}` over the estimated entries.

:func:`fit_station_noise` fits ``sigma`` (pooled or per image) and ``S_c`` by maximum likelihood
(EM) from known errors (detected minus true projections), and :func:`structure_check` tests what
low-order structure (per-image mean, affine, quadratic maps of the image) a fitted model leaves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from yardstick import exp_se3, inv_se3, plumb_bob

CAMERA_NAMES = ("fx", "fy", "skew", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
#: what a board calibration estimates when the dataset gives no camera (OpenCV's model)
BOARD_FREE = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")
#: hand-eye 6, camera 10, board pose 6
N_BOARD = 22
HAND_EYE, CAMERA, BOARD = slice(0, 6), slice(6, 16), slice(16, 22)
#: central-difference steps per entry of theta (rad, m, px, unitless): truncation O(h^2) and
#: rounding (1e-16 |u| / h) both below 1e-9 of the derivatives at pixel scales of 1e3
_STEP = np.r_[[1e-6] * 6, [1e-3] * 5, [1e-6] * 5, [1e-6] * 6]
_STEP_POSE = 1e-6


def project(camera_p: np.ndarray, camera: np.ndarray) -> np.ndarray:
    """(M, 2) pixels of camera-frame points (M, 3) through ``camera`` (the 10 entries of
    :data:`CAMERA_NAMES`): OpenCV's plumb_bob, then ``u = fx x + skew y + cx``, ``v = fy y + cy``."""
    x, y = camera_p[:, 0] / camera_p[:, 2], camera_p[:, 1] / camera_p[:, 2]
    x, y = plumb_bob(x, y, camera[5:10])
    fx, fy, s, cx, cy = camera[:5]
    return np.stack([fx * x + s * y + cx, fy * y + cy], axis=1)


def camera_pixels(camera_T_target: np.ndarray, target_p: np.ndarray, camera: np.ndarray,
                  xi_camera: np.ndarray | None = None) -> np.ndarray:
    """(M, 2) pixels of the board points ``target_p`` (M, 3) seen from ``camera_T_target``, the
    camera's pose perturbed by ``Exp(xi_camera) camera_T_target`` (camera frame) if given."""
    T = camera_T_target if xi_camera is None else exp_se3(xi_camera) @ camera_T_target
    return project(target_p @ T[:3, :3].T + T[:3, 3], camera)


def camera_T_target_of(setup: str, base_T_flange: np.ndarray, m_T_camera: np.ndarray,
                       w_T_target: np.ndarray) -> np.ndarray:
    """``camera_T_target`` of one station: ``inv(w_T_m m_T_camera) w_T_target``."""
    w_T_m = base_T_flange if setup == "eye_in_hand" else inv_se3(base_T_flange)
    return inv_se3(w_T_m @ m_T_camera) @ w_T_target


def _flat(f, x0: np.ndarray, steps: np.ndarray, cols) -> np.ndarray:  # noqa: ANN001
    """(2M, len(cols)) central differences of the flattened pixels ``f(x)`` (M, 2)."""
    out = []
    for j in cols:
        e = np.zeros_like(x0)
        e[j] = steps[j]
        out.append(((f(x0 + e) - f(x0 - e)) / (2 * steps[j])).ravel())
    return np.stack(out, axis=1)


def camera_jacobian(camera_T_target: np.ndarray, target_p: np.ndarray, camera: np.ndarray) -> np.ndarray:
    """(2M, 6) Jacobian of the pixels by the camera-frame pose perturbation ``xi_camera``."""
    return _flat(lambda d: camera_pixels(camera_T_target, target_p, camera, d), np.zeros(6),
                 np.full(6, _STEP_POSE), range(6))


def station_jacobians(setup: str, base_T_flange: np.ndarray, target_p: np.ndarray, m_T_camera: np.ndarray,
                      w_T_target: np.ndarray, camera: np.ndarray, free: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One station's (2M, n_free) Jacobian by the free entries of theta, (2M, 6) by the robot's
    pose error (``base_T_flange Exp(delta)``) and (2M, 6) by the camera-frame perturbation."""
    def f(d: np.ndarray) -> np.ndarray:
        cTt = camera_T_target_of(setup, base_T_flange, m_T_camera @ exp_se3(d[HAND_EYE]),
                                 w_T_target @ exp_se3(d[BOARD]))
        return camera_pixels(cTt, target_p, camera + d[CAMERA])

    J = _flat(f, np.zeros(N_BOARD), _STEP, np.flatnonzero(free))
    Br = _flat(lambda d: camera_pixels(camera_T_target_of(setup, base_T_flange @ exp_se3(d), m_T_camera, w_T_target),
                                       target_p, camera), np.zeros(6), np.full(6, _STEP_POSE), range(6))
    Bc = camera_jacobian(camera_T_target_of(setup, base_T_flange, m_T_camera, w_T_target), target_p, camera)
    return J, Br, Bc


def diagonal_cov(rotation_rad: float, translation_m: float) -> np.ndarray:
    """(6, 6) per-axis covariance ``diag(r^2 I3, t^2 I3)``."""
    return np.diag([rotation_rad ** 2] * 3 + [translation_m ** 2] * 3)


def free_mask(camera_free: tuple[str, ...] = BOARD_FREE) -> np.ndarray:
    """(22,) which entries of theta are estimated: hand-eye and board always, the named camera ones."""
    m = np.ones(N_BOARD, bool)
    m[CAMERA] = [n in camera_free for n in CAMERA_NAMES]
    return m


def bound(setup: str, base_T_flange: np.ndarray, target_points: list[np.ndarray], m_T_camera: np.ndarray,
          w_T_target: np.ndarray, K5: np.ndarray, lens: np.ndarray, sigma_px: float | np.ndarray, *,
          camera_free: tuple[str, ...] = BOARD_FREE, robot_cov: np.ndarray | None = None,
          camera_cov: np.ndarray | None = None) -> np.ndarray:
    """The Cramer-Rao bound (22, 22) of [hand-eye 6, camera 10, board 6] at the given (true) values.

    Parameters
    ----------
    setup : "eye_in_hand" or "eye_to_hand"
    base_T_flange : array, shape (n, 4, 4)
        The stations' poses (the dataset's).
    target_points : list of arrays, shape (M_i, 3)
        Per station the board points it sees, in the board frame [m].
    m_T_camera, w_T_target : array, shape (4, 4)
        The hand-eye and the board's pose (the board frame ``target_points`` are given in).
    K5 : [fx, fy, skew, cx, cy] [px];  lens : plumb_bob [k1, k2, p1, p2(, k3)]
    sigma_px : the independent part of the corner noise, per coordinate [px]: one, or (n,) per station
    camera_free : the camera entries estimated (the others known)
    robot_cov, camera_cov : array, shape (6, 6), optional
        Covariance of the robot's pose error (flange tangent, ``base_T_flange Exp(delta)``) and of
        the station-level detector component (camera frame), both marginalised per station.

    Returns
    -------
    array, shape (22, 22): tangent of m_T_camera at the truth [rad; m], the camera, the tangent
    of w_T_target; zero rows and columns for the known camera entries.
    """
    camera = np.zeros(10)
    camera[:5] = K5
    camera[5:5 + len(lens)] = lens
    free = free_mask(camera_free)
    nf = int(free.sum())
    N = np.zeros((nf, nf))
    sig = np.broadcast_to(np.asarray(sigma_px, float), (len(base_T_flange),))
    for bTf, pts, si in zip(base_T_flange, target_points, sig):
        J, Br, Bc = station_jacobians(setup, bTf, np.asarray(pts, float), m_T_camera, w_T_target, camera, free)
        C = si ** 2 * np.eye(len(J))
        if robot_cov is not None:
            C += Br @ robot_cov @ Br.T
        if camera_cov is not None:
            C += Bc @ camera_cov @ Bc.T
        L = np.linalg.cholesky(C)
        W = np.linalg.solve(L, J)
        N += W.T @ W
    d = 1.0 / np.sqrt(np.diag(N))          # Jacobi scaling: radians, metres and pixels side by side
    out = np.zeros((N_BOARD, N_BOARD))
    out[np.ix_(free, free)] = d[:, None] * np.linalg.inv(d[:, None] * N * d[None, :]) * d[None, :]
    return 0.5 * (out + out.T)


# --------------------------------------------------------------------------- the noise's structure


@dataclass(frozen=True)
class StationNoise:
    """A fitted noise model ``e_i = B_i delta_i + n_i``: ``n`` iid per coordinate with
    ``sigma_px`` (one for all images, or one per image), ``delta_i ~ N(0, cov)`` (camera frame,
    [rad; m]); its log-likelihood, and that of iid noise alone with one pooled sigma."""

    sigma_px: np.ndarray          # (n,) per image (all equal where one sigma was fitted)
    cov: np.ndarray
    loglik: float
    loglik_iid: float
    sigma_iid_px: float
    iterations: int

    @property
    def rotation_rad(self) -> float:
        return float(np.sqrt(np.mean(np.diag(self.cov)[:3])))

    @property
    def translation_m(self) -> float:
        return float(np.sqrt(np.mean(np.diag(self.cov)[3:])))


def _loglik(stats: tuple, s2: np.ndarray, S_diag: np.ndarray) -> float:
    """sum_i log N(e_i; 0, s2_i I + B_i S B_i^T), from per-image BtB, Bte, ete and 2M (determinant
    lemma and Woodbury: only 6 x 6 matrices)."""
    BtB, Bte, ete, m = stats
    live = S_diag > 0
    A = BtB[:, live][:, :, live] / s2[:, None, None] + np.diag(1.0 / S_diag[live])
    b = Bte[:, live] / s2[:, None]
    quad = ete / s2 - np.einsum("ni,ni->n", b, np.linalg.solve(A, b[..., None])[..., 0])
    logdet = m * np.log(s2) + np.sum(np.log(S_diag[live])) + np.linalg.slogdet(A)[1]
    return float(-0.5 * np.sum(quad + logdet + m * np.log(2 * np.pi)))


def fit_station_noise(errors: list[np.ndarray], B: list[np.ndarray], *,
                      groups: tuple[tuple[int, ...], ...] = ((0, 1, 2), (3, 4, 5)),
                      per_image_sigma: bool = False, max_iter: int = 20000, tol: float = 1e-10) -> StationNoise:
    """Maximum-likelihood fit (EM) of the pixel sigma and the station-level covariance.

    Parameters
    ----------
    errors : list of arrays, shape (M_i, 2)
        Per image the corners' errors [px] (detected minus the TRUE projections).
    B : list of arrays, shape (2M_i, 6)
        Per image the pixels' Jacobian by the camera-frame perturbation (:func:`camera_jacobian`).
    groups : the entries of ``delta`` that share one variance (default: rotation, translation).
    per_image_sigma : one iid sigma per image instead of one for all.
    """
    e = [np.asarray(x, float).ravel() for x in errors]
    BtB = np.stack([b.T @ b for b in B])
    Bte = np.stack([b.T @ x for b, x in zip(B, e)])
    ete = np.array([x @ x for x in e])
    m = np.array([len(x) for x in e], float)
    stats = (BtB, Bte, ete, m)
    s2_iid = float(ete.sum() / m.sum())
    ll_iid = float(-0.5 * np.sum(ete / s2_iid + m * np.log(2 * np.pi * s2_iid)))
    # start: half the variance in the iid part, half in the station component's groups
    s2 = np.full(len(e), 0.5 * s2_iid)
    S = np.zeros(6)
    for g in groups:
        share = np.mean([np.trace(BtB[i][np.ix_(g, g)]) for i in range(len(B))]) / np.mean(m)
        S[list(g)] = 0.5 * s2_iid / len(groups) / share
    ll, ll_old, it = -np.inf, -np.inf, 0
    for it in range(1, max_iter + 1):
        A = BtB / s2[:, None, None] + np.diag(1.0 / S)
        P = np.linalg.inv(A)                                   # posterior covariance of delta_i
        mu = np.einsum("nij,nj->ni", P, Bte / s2[:, None])     # posterior mean
        r2 = ete - 2 * np.einsum("ni,ni->n", mu, Bte) + np.einsum("ni,nij,nj->n", mu, BtB, mu)
        r2 = r2 + np.einsum("nij,nji->n", BtB, P)              # E ||e_i - B_i delta_i||^2
        s2 = r2 / m if per_image_sigma else np.full(len(e), r2.sum() / m.sum())
        second = mu ** 2 + np.einsum("nii->ni", P)             # E[delta_k^2] per image
        for g in groups:
            S[list(g)] = max(float(np.mean(second[:, list(g)])), 1e-30)
        ll = _loglik(stats, s2, S)
        if abs(ll - ll_old) < tol * max(1.0, abs(ll)):
            break
        ll_old = ll
    return StationNoise(sigma_px=np.sqrt(s2), cov=np.diag(S), loglik=ll, loglik_iid=ll_iid,
                        sigma_iid_px=float(np.sqrt(s2_iid)), iterations=it)


def _design(uv: np.ndarray, order: int, centre: np.ndarray, scale: float) -> np.ndarray:
    """(2M, 2 k) polynomial maps of the image of total degree <= order, one set per coordinate."""
    x, y = ((uv - centre) / scale).T
    terms = [np.ones_like(x)]
    if order >= 1:
        terms += [x, y]
    if order >= 2:
        terms += [x * x, x * y, y * y]
    T = np.stack(terms, axis=1)
    D = np.zeros((2 * len(uv), 2 * T.shape[1]))
    D[0::2, :T.shape[1]] = T
    D[1::2, T.shape[1]:] = T
    return D


def structure_check(errors: list[np.ndarray], uv_true: list[np.ndarray], B: list[np.ndarray],
                    sigma_px: float | np.ndarray, cov: np.ndarray | None, image_size: tuple[int, int]
                    ) -> dict[str, float]:
    """How much low-order structure per image the noise model leaves: for the per-image mean
    (order 0, 2 dof), affine (order 1, 6 dof) and quadratic (order 2, 12 dof) maps, the mean over
    images of ``q_i = (D^T e_i)^T (D^T C_i D)^{-1} (D^T e_i)`` divided by its dof: 1 where the
    model accounts for that structure, above 1 where the errors hold more of it than the model says.
    ``sigma_px``: one for all images or one per image."""
    w, h = image_size
    sig = np.broadcast_to(np.asarray(sigma_px, float), (len(errors),))
    centre, scale = np.array([w / 2, h / 2]), max(w, h) / 2
    out = {}
    for order, name in ((0, "mean"), (1, "affine"), (2, "quadratic")):
        q = []
        for err, uv, b, si in zip(errors, uv_true, B, sig):
            if len(uv) < 8:
                continue
            D = _design(uv, order, centre, scale)
            C = si ** 2 * np.eye(len(D)) + (b @ cov @ b.T if cov is not None else 0.0)
            g = D.T @ np.asarray(err, float).ravel()
            q.append(g @ np.linalg.solve(D.T @ C @ D, g) / D.shape[1])
        out[name] = float(np.mean(q))
    return out
