r"""The robot's pose error as a smooth function of the pose, plus an independent part (numpy;
the hyperparameters' search from ``scipy.optimize``).

A real arm's reported flange pose is off the reached one mostly by its kinematic model's errors
(joint offsets, link lengths, gear and mount compliance): deterministic, and smooth in the arm's
configuration, so two stations near each other in pose err alike; repeatability adds a small
independent part.  The error of station ``i``, in the flange tangent (right perturbation of
``base_T_flange[i]``, ``[rot; trans]`` rad, m), is modelled as a Gaussian process over poses:

.. math::
    \operatorname{cov}(\delta_i, \delta_j) = k_{ij}\,\operatorname{diag}(s_r^2 I_3, s_t^2 I_3)
      + [i = j]\,\operatorname{diag}(w_r^2 I_3, w_t^2 I_3), \qquad
    k_{ij} = \exp\!\Big(-\tfrac12\Big(\frac{|t_i - t_j|^2}{\ell_t^2}
      + \frac{2 (1 - \cos\theta_{ij})}{\ell_r^2}\Big)\Big)

(``t_i`` the flange position [m], ``theta_ij`` the angle between the two flange orientations
[rad]; ``2 (1 - cos theta) = |R_i - R_j|_F^2 / 2`` is ``theta^2`` for small angles and keeps
the kernel a covariance: :func:`distances`).  With ``s_r = s_t = 0`` this is the independent per-axis noise of ``robot_sigma``.

The six hyperparameters are estimated by restricted maximum likelihood (REML, Patterson and
Thompson 1971, doi:10.1093/biomet/58.3.545) from the stations' pose errors as their corners
alone give them (``d_i``, each station's camera pose from its own corners carried to the
flange), with the hand-eye and the board as the fixed effects (their design ``A``), so what the
calibration absorbs is not counted as robot noise.  Prediction at a pose the calibration did
not see (leave-one-out, ``fg-handeye validate``) conditions the error there on the calibration
stations' errors (kriging): the robot is predicted to err where its neighbours erred.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: the smallest hyperparameters the search considers: below them a part is absent [rad, m]
FLOOR = (math.radians(1e-4), 1e-7)
#: the independent part is at least this fraction of the smooth one (per component): it keeps the
#: joint covariance invertible where the correlation length exceeds the stations' spread (the
#: kernel matrix then near singular); 0.3 % of a 0.5 deg smooth error is 0.0015 deg
WHITE_MIN_RATIO = 3e-3


@dataclass(frozen=True)
class RobotErrorModel:
    """Hyperparameters of the robot's pose error (flange tangent, per axis, 1 sigma)."""

    white_rot: float          # independent part, rotation [rad]
    white_tra: float          # independent part, translation [m]
    smooth_rot: float = 0.0   # smooth part, rotation [rad]
    smooth_tra: float = 0.0   # smooth part, translation [m]
    length_m: float = 1.0     # correlation length in flange position [m]
    length_rad: float = 1.0   # correlation length in flange orientation [rad]

    @property
    def smooth(self) -> bool:
        return self.smooth_rot > 0 or self.smooth_tra > 0

    @property
    def total(self) -> tuple[float, float]:
        """Per-station (marginal) rotation [rad] and translation [m] per axis."""
        return math.hypot(self.white_rot, self.smooth_rot), math.hypot(self.white_tra, self.smooth_tra)

    def describe(self) -> str:
        w = f"independent {math.degrees(self.white_rot):.3g} deg / {self.white_tra * 1e3:.3g} mm per axis"
        if not self.smooth:
            return w
        return (f"smooth over poses {math.degrees(self.smooth_rot):.3g} deg / {self.smooth_tra * 1e3:.3g} mm per axis "
                f"(correlation length {self.length_m * 1e3:.0f} mm, {math.degrees(self.length_rad):.0f} deg) plus {w}")

    def kernel(self, a_T: Array, b_T: Array) -> Array:
        """(n, m) correlation ``k_ij`` of the smooth part between flange poses ``a_T (n, 4, 4)`` and
        ``b_T (m, 4, 4)`` (``base_T_flange``)."""
        return kernel(a_T, b_T, self.length_m, self.length_rad)

    def covariance(self, a_T: Array, b_T: Array | None = None) -> Array:
        """(6n, 6m) covariance of the pose errors at ``a_T`` and ``b_T`` (``None``: ``a_T`` with
        itself, the independent part on the diagonal), stacked station by station."""
        same = b_T is None
        b_T = a_T if b_T is None else b_T
        S = np.kron(self.kernel(a_T, b_T), np.diag([self.smooth_rot ** 2] * 3 + [self.smooth_tra ** 2] * 3))
        if same:
            S += np.kron(np.eye(len(a_T)), np.diag([self.white_rot ** 2] * 3 + [self.white_tra ** 2] * 3))
        return S


def distances(a_T: Array, b_T: Array) -> tuple[Array, Array]:
    """(n, m) squared distances between flange poses: positions [m^2], and orientations as
    ``2 (1 - cos theta) = 3 - tr(Ra^T Rb)`` [rad^2] (half the squared Frobenius distance of the
    rotation matrices: ``theta^2`` to within ``theta^4 / 12``).  Not ``theta^2`` itself: a
    Gaussian of the angle is no covariance on SO(3) (its matrices over a capture's orientations
    have negative eigenvalues at long correlation lengths: -7e-3 at 75 deg over the 27 stations
    of one simulated capture, larger than its independent part, and the smooth model's Cholesky
    failed), while a Gaussian of the chordal distance is one (a Gaussian kernel of the matrices'
    entries)."""
    a_T, b_T = np.asarray(a_T, float), np.asarray(b_T, float)
    dt2 = np.sum((a_T[:, None, :3, 3] - b_T[None, :, :3, 3]) ** 2, axis=2)
    tr = np.einsum("aji,bji->ab", a_T[:, :3, :3], b_T[:, :3, :3])
    th2 = np.clip(3.0 - tr, 0.0, 4.0)
    return dt2, th2


def kernel(a_T: Array, b_T: Array, length_m: float, length_rad: float) -> Array:
    """Squared-exponential correlation over flange position and orientation (module docstring)."""
    dt2, th2 = distances(a_T, b_T)
    return np.exp(-0.5 * (dt2 / length_m ** 2 + th2 / length_rad ** 2))


def _vector(m: RobotErrorModel) -> Array:
    return np.log(np.maximum([m.white_rot, m.white_tra, m.smooth_rot, m.smooth_tra, m.length_m, m.length_rad],
                             FLOOR * 3))


def _model(h: Array, smooth: bool) -> RobotErrorModel:
    e = np.exp(h)
    if not smooth:
        return RobotErrorModel(white_rot=float(e[0]), white_tra=float(e[1]))
    e[0] = max(e[0], WHITE_MIN_RATIO * e[2])
    e[1] = max(e[1], WHITE_MIN_RATIO * e[3])
    return RobotErrorModel(*[float(v) for v in e])


def block_forward(L: Array, B: Array) -> Array:
    """``L^-1 B`` for a lower-triangular ``L (6n, 6n)``, by 6 x 6 blocks (LAPACK's solve on a
    shared machine costs more than this loop)."""
    n = len(L) // 6
    Dinv = np.linalg.inv(np.stack([L[6 * i:6 * i + 6, 6 * i:6 * i + 6] for i in range(n)]))
    Y = np.empty_like(B)
    for i in range(n):
        a = 6 * i
        Y[a:a + 6] = Dinv[i] @ (B[a:a + 6] - L[a:a + 6, :a] @ Y[:a])
    return Y


def reml(model: RobotErrorModel, base_T_flange: Array, d: Array, A: Array,
         dist: tuple[Array, Array] | None = None, noise: Array | None = None) -> float:
    """The restricted negative log-likelihood of the pose errors ``d (n, 6)`` (flange tangent)
    under ``model``, with the fixed effects' design ``A (6n, p)`` (hand-eye and board);
    ``dist``: :func:`distances` of the poses, if at hand; ``noise (n, 6, 6)``: the covariance
    with which each ``d_i`` is measured (its corners' pixel noise), added to the robot's.

    Without ``noise`` the covariance is ``kron(k, Ds) + kron(I, Dw)`` with diagonal ``Ds``,
    ``Dw``: per tangent axis ``a`` the stations' errors have ``Ds_a k + Dw_a I = U diag(Ds_a lambda
    + Dw_a) U^T`` (``k = U diag(lambda) U^T``): one eigen-decomposition of the ``n x n`` kernel
    serves all six axes."""
    dt2, th2 = dist if dist is not None else distances(base_T_flange, base_T_flange)
    k = np.exp(-0.5 * (dt2 / model.length_m ** 2 + th2 / model.length_rad ** 2))
    if noise is not None:
        n, p = len(k), A.shape[1]
        S = (np.kron(k, np.diag([model.smooth_rot ** 2] * 3 + [model.smooth_tra ** 2] * 3))
             + np.kron(np.eye(n), np.diag([model.white_rot ** 2] * 3 + [model.white_tra ** 2] * 3)))
        for i in range(n):
            S[6 * i:6 * i + 6, 6 * i:6 * i + 6] += noise[i]
        try:
            L = np.linalg.cholesky(S)
        except np.linalg.LinAlgError:
            return math.inf
        Y = block_forward(L, np.column_stack([np.asarray(d, float).ravel(), A]))
        y, Aw = Y[:, 0], Y[:, 1:]
        N = Aw.T @ Aw
        try:
            Lc = np.linalg.cholesky(N)
        except np.linalg.LinAlgError:
            return math.inf
        z = np.linalg.solve(Lc, Aw.T @ y)
        return 0.5 * (float(y @ y - z @ z) + 2.0 * float(np.sum(np.log(np.diag(L))))
                      + 2.0 * float(np.sum(np.log(np.diag(Lc)))) + (6 * n - p) * math.log(2 * math.pi))
    lam, U = np.linalg.eigh(k)
    lam = np.maximum(lam, 0.0)
    n, p = len(k), A.shape[1]
    d = np.asarray(d, float).reshape(n, 6)
    A3 = A.reshape(n, 6, p)
    smooth = np.array([model.smooth_rot ** 2] * 3 + [model.smooth_tra ** 2] * 3)
    white = np.array([model.white_rot ** 2] * 3 + [model.white_tra ** 2] * 3)
    var = lam[:, None] * smooth[None] + white[None]            # (n, 6): eigenvalues per axis
    if np.any(var <= 0):
        return math.inf
    dt = U.T @ d                                               # (n, 6)
    At = np.einsum("ji,jap->iap", U, A3)                       # (n, 6, p)
    w = 1.0 / var
    N = np.einsum("iap,ia,iaq->pq", At, w, At)
    g = np.einsum("iap,ia,ia->p", At, w, dt)
    try:
        Lc = np.linalg.cholesky(N)
    except np.linalg.LinAlgError:
        return math.inf
    z = np.linalg.solve(Lc, g)
    quad = float(np.sum(w * dt * dt) - z @ z)                  # the GLS residual's whitened square
    logdet_N = 2.0 * float(np.sum(np.log(np.diag(Lc))))
    return 0.5 * (quad + float(np.sum(np.log(var))) + logdet_N + (6 * n - p) * math.log(2 * math.pi))


def reml_gradient(h: Array, smooth: bool, base_T_flange: Array, d: Array, A: Array,
                  dist: tuple[Array, Array] | None = None, noise: Array | None = None) -> tuple[float, Array]:
    r""":func:`reml` at the log-hyperparameters ``h`` (``log`` of white rot, white tra[, smooth rot,
    smooth tra, length m, length rad]: :class:`RobotErrorModel`'s order, the floor of
    :data:`WHITE_MIN_RATIO` applied) and its gradient by ``h``, from the dense covariance ``V``:
    ``d nll = 1/2 (tr(P dV) - y^T P dV P y)``, ``P = V^-1 - V^-1 A (A^T V^-1 A)^-1 A^T V^-1``.
    Every ``dV`` is ``kron(M, D)`` (``M`` the kernel, its derivative by a length, or ``I``;
    ``D`` diagonal per tangent axis), so each term is a sum over ``M``'s entries.  ``inf`` (and a
    zero gradient) where ``V`` or ``A^T V^-1 A`` is not positive definite."""
    m = _model(np.asarray(h, float), smooth)
    dt2, th2 = dist if dist is not None else distances(base_T_flange, base_T_flange)
    n, p = len(dt2), A.shape[1]
    k = np.exp(-0.5 * (dt2 / m.length_m ** 2 + th2 / m.length_rad ** 2))
    ds = np.array([m.smooth_rot ** 2] * 3 + [m.smooth_tra ** 2] * 3)
    dw = np.array([m.white_rot ** 2] * 3 + [m.white_tra ** 2] * 3)
    V = np.kron(k, np.diag(ds)) + np.kron(np.eye(n), np.diag(dw))
    if noise is not None:
        for i in range(n):
            V[6 * i:6 * i + 6, 6 * i:6 * i + 6] += noise[i]
    grad = np.zeros(len(h))
    try:
        L = np.linalg.cholesky(V)
    except np.linalg.LinAlgError:
        return math.inf, grad
    Linv = block_forward(L, np.eye(6 * n))
    y = np.asarray(d, float).ravel()
    Aw, yw = Linv @ A, Linv @ y
    N = Aw.T @ Aw
    try:
        Lc = np.linalg.cholesky(N)
    except np.linalg.LinAlgError:
        return math.inf, grad
    z = np.linalg.solve(Lc, Aw.T @ yw)
    nll = 0.5 * (float(yw @ yw - z @ z) + 2.0 * float(np.sum(np.log(np.diag(L))))
                 + 2.0 * float(np.sum(np.log(np.diag(Lc)))) + (6 * n - p) * math.log(2 * math.pi))
    Vinv = Linv.T @ Linv
    VA = Linv.T @ Aw                                            # V^-1 A
    P = Vinv - VA @ np.linalg.solve(N, VA.T)
    u = (P @ y).reshape(n, 6)
    P4 = P.reshape(n, 6, n, 6)
    Q = np.einsum("iaja->ija", P4) - u[:, None, :] * u[None, :, :]    # (n, n, 6)
    g_rot, g_tra = Q[:, :, :3].sum(axis=2), Q[:, :, 3:].sum(axis=2)
    e = np.exp(np.asarray(h, float))
    tr_rot, tr_tra = float(np.trace(g_rot)), float(np.trace(g_tra))
    # the white parts: d(w^2) / dh = 2 w^2 where w is its own, else (held at WHITE_MIN_RATIO x the
    # smooth part) it moves with the smooth part's h
    own_r = not smooth or e[0] >= WHITE_MIN_RATIO * e[2]
    own_t = not smooth or e[1] >= WHITE_MIN_RATIO * e[3]
    grad[0] = m.white_rot ** 2 * tr_rot if own_r else 0.0
    grad[1] = m.white_tra ** 2 * tr_tra if own_t else 0.0
    if smooth:
        grad[2] = m.smooth_rot ** 2 * float(np.sum(k * g_rot)) + (0.0 if own_r else m.white_rot ** 2 * tr_rot)
        grad[3] = m.smooth_tra ** 2 * float(np.sum(k * g_tra)) + (0.0 if own_t else m.white_tra ** 2 * tr_tra)
        g_s = m.smooth_rot ** 2 * g_rot + m.smooth_tra ** 2 * g_tra
        grad[4] = 0.5 * float(np.sum(k * dt2 * g_s)) / m.length_m ** 2
        grad[5] = 0.5 * float(np.sum(k * th2 * g_s)) / m.length_rad ** 2
    return nll, grad


#: the lengths' upper bound in the search [m, rad]: beyond it the kernel is constant over any capture
MAX_LENGTH = 1e3


def fit(base_T_flange: Array, d: Array, A: Array, *, smooth: bool, start: RobotErrorModel | None = None,
        noise: Array | None = None) -> tuple[RobotErrorModel, float]:
    """REML estimate of the hyperparameters (``smooth=False``: the independent part only) and its
    restricted negative log-likelihood (``noise``: as in :func:`reml`): a bounded quasi-Newton
    search (``scipy.optimize``'s L-BFGS-B) on the log-hyperparameters with the analytic gradient
    (:func:`reml_gradient`)."""
    from scipy.optimize import minimize

    d = np.asarray(d, float)
    if start is None:
        rot = max(float(np.sqrt(np.mean(d[:, :3] ** 2))), FLOOR[0])
        tra = max(float(np.sqrt(np.mean(d[:, 3:] ** 2))), FLOOR[1])
        spread = float(np.sqrt(np.mean(np.sum((base_T_flange[:, :3, 3] - base_T_flange[:, :3, 3].mean(0)) ** 2, 1))))
        start = RobotErrorModel(white_rot=rot / 3, white_tra=tra / 3, smooth_rot=rot, smooth_tra=tra,
                                length_m=max(spread, 1e-3), length_rad=0.5)
    h0 = _vector(start)
    h0 = h0 if smooth else h0[:2]
    lo = np.log(FLOOR * 3)[:len(h0)]
    hi = [None] * 4 + [math.log(MAX_LENGTH)] * 2
    bounds = list(zip(lo, hi[:len(h0)]))
    h0 = np.clip(h0, lo, [math.inf if b is None else b for b in hi[:len(h0)]])
    dist = distances(base_T_flange, base_T_flange)

    def f(h: Array) -> tuple[float, Array]:
        v, g = reml_gradient(h, smooth, base_T_flange, d, A, dist, noise)
        return (v, g) if math.isfinite(v) else (1e300, g)

    res = minimize(f, h0, jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": 500, "ftol": 1e-13, "gtol": 1e-7})
    h = np.asarray(res.x, float)
    return _model(h, smooth), float(f(h)[0])


@dataclass(frozen=True)
class RobotErrorFit:
    """What a calibration knows of the robot's error at its stations, for predicting elsewhere."""

    model: RobotErrorModel
    base_T_flange: Array      # (n, 4, 4) the calibration stations' reported poses
    delta: Array              # (n, 6) their estimated errors (flange tangent, posterior mean)
    #: (p + 6n) square joint covariance of the calibration's unknowns (joint layout) and ``delta``
    joint_covariance: Array | None = None
    #: the joint estimate that ``delta`` and ``joint_covariance`` belong to (the generalised least
    #: squares under this model): ``m_T_camera`` (4, 4), ``w_T_target`` (4, 4) and the camera vector
    #: (intrinsics then lens coefficients); a calibration that reports another hand-eye (the best
    #: constant transform at the reported poses) predicts through these; None: the calibration's own
    m_T_camera: Array | None = None
    w_T_target: Array | None = None
    camera: Array | None = None
    #: the ids of the stations ``base_T_flange`` and ``delta`` belong to (the result file names them)
    station_ids: tuple[str, ...] = ()

    def predict(self, base_T_flange: Array) -> tuple[Array, Array, Array]:
        """At new reported poses ``(m, 4, 4)``: the expected error ``(m, 6)`` (flange tangent: the
        reached pose is ``base_T_flange Exp(delta)``), the gain ``G (6m, 6n)`` with which it follows
        the stations' errors, and its covariance given them ``(6m, 6m)``."""
        S = self.model.covariance(self.base_T_flange)
        k = self.model.covariance(np.asarray(base_T_flange, float), self.base_T_flange)   # (6m, 6n)
        G = np.linalg.solve(S, k.T).T
        mean = (G @ self.delta.ravel()).reshape(-1, 6)
        cond = self.model.covariance(np.asarray(base_T_flange, float)) - G @ k.T
        return mean, G, 0.5 * (cond + cond.T)

    def error_at(self, base_T_flange: Array) -> tuple[Array, Array]:
        """The robot's error at new reported poses ``(m, 4, 4)``: its mean ``(m, 6)`` and its
        covariance ``(6m, 6m)`` given the calibration's data (flange tangent ``[rx ry rz tx ty tz]``,
        rad and m: reached = reported ``Exp(xi)``).  The covariance is the kriging's own (the error
        there given the stations' errors) plus what the stations' errors' own uncertainty does
        there (``G C_delta G^T``, ``C_delta`` the ``delta`` block of ``joint_covariance``; none
        where that is not known): ``docs/robot_error.md``."""
        mean, G, cond = self.predict(base_T_flange)
        if self.joint_covariance is not None:
            n6 = self.delta.size
            C = np.asarray(self.joint_covariance, float)[-n6:, -n6:]
            cond = cond + G @ C @ G.T
        return mean, 0.5 * (cond + cond.T)


__all__ = ["RobotErrorModel", "RobotErrorFit", "fit", "reml", "reml_gradient", "kernel", "distances"]
