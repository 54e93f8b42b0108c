r"""The observation noise: each station's pixel covariance, the pixel-noise variance component,
and the test of fit of a stated ``pixel_sigma`` (numpy; the distributions from ``scipy.special``).

A station's pixel is ``uv_i = pi(w_T_m[i] Exp(delta_i), theta) + eps_i`` with pixel noise
``eps_i ~ N(0, sigma^2 I)`` and, where the dataset gives ``robot_sigma``, the reached pose off the
commanded one by ``delta_i ~ N(0, S_i)`` (tangent of ``w_T_m[i]``, right perturbation).  With the
poses eliminated (the reduced model), the pixel at the commanded pose has the covariance

.. math:: C_i = \sigma^2 I + B_i S_i B_i^T, \qquad B_i = \partial uv_i / \partial \delta_i .

Everything statistical about the residuals is done in this reduced model, whitened by ``C_i``:
the outlier test, the variance component ``sigma^2`` (Foerstner's estimator, which counts what
the free poses and the priors absorb) and the chi-square test of fit.  The factor graph itself
keeps the poses as variables; to first order both give the same estimate.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: level of the chi-square test of fit of a stated pixel_sigma (each tail).  A false alarm costs
#: little (the sigma is then estimated, with Student-t error bars); a miss of a 4x too small sigma
#: on the smallest captures (8 dof) has 0.4 % probability at this level, 1 % at 1e-3
FIT_TEST_ALPHA = 0.01


def pose_covariance(setup, base_T_flange: Array, rotation_rad: float, translation_m: float) -> Array:
    """(n, 6, 6) covariance of each ``w_T_m[i]`` in its tangent space from the robot's noise per
    axis (``robot_sigma``: right perturbation of ``base_T_flange``, [rot; trans]); for eye-to-hand,
    ``inv(T Exp(xi)) = inv(T) Exp(-Ad_T xi)`` gives ``Ad_T Sigma Ad_T^T``."""
    from .geometry import adjoint

    sig = np.diag(np.r_[[max(rotation_rad, 1e-12) ** 2] * 3, [max(translation_m, 1e-12) ** 2] * 3])
    if getattr(setup, "value", setup) == "eye_in_hand":
        return np.broadcast_to(sig, (len(base_T_flange), 6, 6)).copy()
    Ad = np.stack([adjoint(T) for T in base_T_flange])
    return Ad @ sig @ np.swapaxes(Ad, 1, 2)


def prior_information(layout, sigma: Array | None) -> tuple[NDArray[np.bool_], Array | None]:
    """Which parameters of ``layout`` the data estimate, and the information (absolute units) of
    the camera's prior on them (None where there is none).

    ``sigma`` (the camera vector's prior std-devs, intrinsics then lens, or None: no prior
    factor): 0 holds an entry fixed, ``inf`` estimates it without a prior."""
    free = np.ones(layout.size, dtype=bool)
    if sigma is None:
        return free, None
    cam = np.r_[layout.indices("intrinsics"), layout.indices("lens")]
    free[cam] = sigma > 0
    info = np.zeros(layout.size)
    with np.errstate(divide="ignore"):
        info[cam] = np.where(np.isfinite(sigma) & (sigma > 0), 1.0 / np.maximum(sigma, 1e-300) ** 2, 0.0)
    info = info[free]
    return free, (np.diag(info) if np.any(info > 0) else None)


def station_covariance(sigma_px: float, R: Array | None, n: int) -> Array:
    """(n, 2, 2) pixel covariance of each station: ``sigma^2 I + R_i`` [px^2]."""
    C = np.broadcast_to(np.eye(2) * sigma_px**2, (n, 2, 2)).copy()
    if R is not None:
        C += R
    return C


def mixture_log_likelihood(e: Array, C: Array, inliers: NDArray[np.bool_], image_size: tuple[int, int]) -> float:
    """Log-likelihood of every station's residual under "inlier or outlier": an inlier's residual
    ``e_i`` (px) is Gaussian with covariance ``C_i`` (px^2), an outlier's pixel is anywhere in the
    image (uniform over ``width x height``).

    It ranks hypotheses that split the same stations differently, also where the pixel sigma is
    estimated from each hypothesis' own inliers: keeping an outlier among the inliers costs the
    inflated ``log det C`` of every station, rejecting a good one costs the outlier's
    ``log(width height)`` (a station is better called an outlier only about 5 sigma out).
    """
    e, C = np.asarray(e, dtype=np.float64), np.asarray(C, dtype=np.float64)
    m = np.asarray(inliers, dtype=bool)
    w = np.einsum("na,nab,nb->n", e[m], np.linalg.inv(C[m]), e[m])
    _, logdet = np.linalg.slogdet(2.0 * np.pi * C[m])
    return float(-0.5 * np.sum(w + logdet) - np.count_nonzero(~m) * np.log(float(image_size[0]) * image_size[1]))


def pose_noise_in_pixels(B: Array, S: Array) -> Array:
    """(n, 2, 2) ``B_i S_i B_i^T``: the robot's pose noise carried through the projection [px^2].

    ``B``: (n, 2, 6) Jacobian of each pixel by its pose's tangent; ``S``: (n, 6, 6) covariance of
    that tangent [rad, m]."""
    return np.einsum("nak,nkl,nbl->nab", B, S, B)


def whiten(J: Array, r: Array, C: Array) -> tuple[Array, Array]:
    """``L_i^{-1} J_i`` and ``L_i^{-1} r_i`` with ``C_i = L_i L_i^T`` (Cholesky): unit-variance
    residuals.  ``J``: (n, 2, p), ``r``: (n, 2), ``C``: (n, 2, 2)."""
    L = np.linalg.cholesky(C)
    Linv = np.linalg.inv(L)
    return np.einsum("nab,nbp->nap", Linv, J), np.einsum("nab,nb->na", Linv, r)


def _normal(J: Array, C: Array, mask: NDArray[np.bool_], prior_info: Array | None) -> Array:
    Ci = np.linalg.inv(C[mask])
    N = np.einsum("nap,nab,nbq->pq", J[mask], Ci, J[mask])
    return N if prior_info is None else N + prior_info


def pixel_redundancy(J: Array, C: Array, sigma_px: float, mask: NDArray[np.bool_],
                     prior_info: Array | None = None) -> float:
    r"""Redundancy of the pixel observations of the stations ``mask`` (Foerstner):

    .. math:: r_{pix} = \sigma^2 \sum_i \operatorname{tr}(C_i^{-1} Q_i C_i^{-1}), \qquad
              Q_i = C_i - J_i N^{-1} J_i^T,

    the covariance of a residual ``Q_i`` and ``N = sum J^T C^{-1} J + prior``.  Without pose noise
    and priors it is ``2 n - p``; the poses and the priors each take their share.  Then
    ``E[sum |v_i|^2] = sigma^2 r_pix`` for the pixel residuals ``v_i = sigma^2 C_i^{-1} e_i`` (the
    pixel-noise part of the reduced residual ``e_i``; what the graph's refined poses leave)."""
    Jm, Cm = J[mask], C[mask]
    Ninv = np.linalg.inv(_normal(J, C, mask, prior_info))
    Q = Cm - np.einsum("nap,pq,nbq->nab", Jm, Ninv, Jm)
    Ci = np.linalg.inv(Cm)
    return float(sigma_px**2 * np.einsum("nab,nbc,nca->", Ci, Q, Ci))


def chi2_sf(x: float, nu: float) -> float:
    """``P(chi2_nu > x)``: the regularised upper incomplete gamma ``Q(nu / 2, x / 2)``
    (``scipy.special.gammaincc``)."""
    from scipy.special import gammaincc

    if x <= 0:
        return 1.0
    return float(gammaincc(0.5 * nu, 0.5 * x))


def chi2_quantile(p: float, nu: float) -> float:
    """The ``x`` with ``P(chi2_nu > x) = p`` (``scipy.special.chdtri``)."""
    from scipy.special import chdtri

    return float(chdtri(nu, p))


def bartlett(variances: Array, dof: Array) -> tuple[float, float]:
    """Bartlett's test that independent variance estimates ``variances`` (each with ``dof``
    degrees of freedom) share one variance: the statistic (chi-square with ``k - 1`` dof) and its
    upper-tail probability."""
    v, r = np.asarray(variances, dtype=np.float64), np.asarray(dof, dtype=np.float64)
    k = len(v)
    pooled = float(np.sum(r * v) / r.sum())
    stat = (r.sum() * math.log(pooled) - float(np.sum(r * np.log(np.maximum(v, 1e-300))))) \
        / (1.0 + (np.sum(1.0 / r) - 1.0 / r.sum()) / (3.0 * (k - 1)))
    return float(stat), chi2_sf(float(stat), k - 1)


def fit_test(chi2: float, nu: float, alpha: float = FIT_TEST_ALPHA) -> str:
    """Two-sided chi-square test of the whitened sum of squares ``chi2`` with ``nu`` degrees of
    freedom: ``"ok"``, ``"too_small"`` (the stated noise is smaller than the residuals show) or
    ``"too_large"``."""
    if nu < 1:
        return "ok"
    if chi2 > chi2_quantile(alpha, nu):
        return "too_small"
    if chi2 < chi2_quantile(1.0 - alpha, nu):
        return "too_large"
    return "ok"


def robust_scale(e: Array, R: Array | None, shrink: float = 1.0) -> float:
    """Pixel sigma from the median of the stations' whitened squared residuals (robust to
    outliers): the ``sigma`` at which ``median(e_i^T C_i(sigma)^{-1} e_i) = 2 ln 2 * shrink``
    (``2 ln 2``: the median of chi-square with 2 dof; ``shrink`` < 1 for residuals at an optimum).
    Without pose noise this is ``sqrt(median |e|^2 / (2 ln 2 shrink))``."""
    target = 2.0 * math.log(2.0) * shrink
    d2_plain = np.sum(e**2, axis=1)
    if R is None:
        return float(np.sqrt(np.median(d2_plain) / target))
    lo, hi = 1e-6, max(float(np.sqrt(np.median(d2_plain) / target)), 1e-6) * 2 + 1e-3
    for _ in range(60):  # median d2 decreases with sigma: bisection in log space
        mid = math.sqrt(lo * hi)
        C = station_covariance(mid, R, len(e))
        d2 = np.einsum("na,nab,nb->n", e, np.linalg.inv(C), e)
        if np.median(d2) > target:
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi)


#: a robust scale beats a stated sigma where its square exceeds the stated one's by this many
#: standard deviations of the median of n chi-square(2) / 2 (relative sd 1.44 / sqrt(n))
ROBUST_EXCEEDS_SD = 3.0


def rejection_sigma(stated: float, robust: float, n: int) -> float:
    """The pixel sigma an outlier test should use where the dataset states one: the stated value,
    unless the residuals' robust scale is significantly larger (then that scale), so a stated
    noise smaller than the real one never turns good stations into outliers.  (The median of
    ``n`` squared residuals is uncertain by about 1.44 / sqrt(n) relative.)"""
    if robust**2 > stated**2 * (1.0 + ROBUST_EXCEEDS_SD * 1.44 / math.sqrt(max(n, 1))):
        return robust
    return stated


def beta_inc(a: float, b: float, x: float) -> float:
    """The regularised incomplete beta function ``I_x(a, b)`` (``scipy.special.betainc``)."""
    from scipy.special import betainc

    return float(betainc(a, b, min(max(x, 0.0), 1.0)))


def f_sf(f: float, d1: float, d2: float) -> float:
    """``P(F(d1, d2) > f)``: ``I_{d2 / (d2 + d1 f)}(d2 / 2, d1 / 2)``."""
    if f <= 0:
        return 1.0
    return beta_inc(0.5 * d2, 0.5 * d1, d2 / (d2 + d1 * f))


def f_quantile(p: float, d1: float, d2: float) -> float:
    """The ``f`` with ``P(F(d1, d2) > f) = p``: the inverse of :func:`f_sf` through
    ``scipy.special.betaincinv`` (exact in the far tail, where ``1 - p`` would round)."""
    from scipy.special import betaincinv

    x = float(betaincinv(0.5 * d2, 0.5 * d1, p))
    return d2 * (1.0 - x) / (d1 * x)
