"""The ArUco square's four outer edges fitted together to the pixels of a band around each edge
(Levenberg-Marquardt on a blurred, unevenly lit step; see marker's docstring for the model):
the corners and the centre, with the fit's covariance."""

from __future__ import annotations


import math

import numpy as np
from numpy.typing import NDArray




def diagonals(quad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Intersection of the diagonals 0-2 and 1-3 of a quadrilateral."""
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = quad
    ax, ay, bx, by = x2 - x0, y2 - y0, x3 - x1, y3 - y1
    s = ((x1 - x0) * by - (y1 - y0) * bx) / (ax * by - ay * bx)
    return np.array([x0 + s * ax, y0 + s * ay])


def _corners(lines: NDArray[np.float64]) -> NDArray[np.float64]:
    """Corner k of the quadrilateral whose edge k is the line cos(t) u + sin(t) v = d, lines[k] = (t, d)."""
    out = np.empty((4, 2))
    for k in range(4):  # corner k is where edge k-1 meets edge k
        (t1, d1), (t2, d2) = lines[k - 1], lines[k]
        c1, s1, c2, s2 = math.cos(t1), math.sin(t1), math.cos(t2), math.sin(t2)
        det = c1 * s2 - s1 * c2
        out[k] = ((d1 * s2 - s1 * d2) / det, (c1 * d2 - d1 * c2) / det)
    return out


class _EdgeBand:
    """The pixels near one edge of the marker's black square, in coordinates about its middle."""

    def __init__(self, image: NDArray[np.uint8], quad: NDArray[np.float64], k: int,
                 n_modules: int) -> None:
        import cv2

        h, w = image.shape
        p0, p1 = quad[k], quad[(k + 1) % 4]
        self.length = float(np.linalg.norm(p1 - p0))
        e = (p1 - p0) / self.length
        nrm = np.array([e[1], -e[0]])
        if nrm @ (quad.mean(axis=0) - p0) > 0:  # the normal points out of the square, towards the light
            nrm = -nrm
        # a module's width across the edge (at its narrower end: perspective): the distance
        # to the opposite edge over the modules across
        across = -(quad[[(k + 2) % 4, (k + 3) % 4]] - p0) @ nrm
        module = float(across.min()) / n_modules
        # half width of the band of pixels fitted: half a module keeps the neighbouring edges
        # (the inner bits, the quiet zone's outer edge) out of it
        self.band = float(np.clip(0.5 * module, 1.0, 5.0))
        self.margin = min(self.band + 1.5, 0.3 * self.length)  # clear of the corners [px]
        self.half = 0.5 * self.length
        self.mid = 0.5 * (p0 + p1)
        self.theta = math.atan2(nrm[1], nrm[0])
        self.dm = 0.0  # the line is n(theta) . (p - mid) = dm
        # the pixels that any band can reach: within the coarse band of the line, once it
        # has moved as far as it may (a rotated rectangle, rasterised by OpenCV)
        reach = WIDE_BAND_PX + MAX_SHIFT_PX
        t_dir = np.array([-nrm[1], nrm[0]])
        rect = np.array([self.mid + a * self.half * t_dir + b * reach * nrm
                         for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        u0, v0 = np.maximum(np.floor(rect.min(axis=0)).astype(int), 0)
        u1, v1 = np.minimum(np.ceil(rect.max(axis=0)).astype(int), [w - 1, h - 1])
        mask = np.zeros((max(v1 - v0 + 1, 0), max(u1 - u0 + 1, 0)), np.uint8)
        if mask.size:
            cv2.fillConvexPoly(mask, np.round((rect - [u0, v0]) * 16).astype(np.int32), 1, shift=4)
        vs, us = np.nonzero(mask)
        self.P = np.column_stack([us + (u0 - self.mid[0]), vs + (v0 - self.mid[1])])
        self.I = image[vs + v0, us + u0].astype(np.float64)
        # coordinates about the square's centre, in units of its size, for the lighting model
        centre = quad.mean(axis=0)
        self.Q = (self.P + self.mid - centre) / max(float(np.ptp(quad, axis=0).max()), 1.0)

    def select(self, band: float, max_pixels: int) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                           NDArray[np.float64]]:
        """(P, Q, I) of the pixels within ``band`` px of the current line.

        At most about ``max_pixels``: a long edge keeps whole cross-sections, the pixels
        of every k-th 1 px slice along it (thinning in raster order would keep pixels at
        the same places across the edge, row after row, and bias its position).
        """
        c, s = math.cos(self.theta), math.sin(self.theta)
        dist = self.P[:, 0] * c + self.P[:, 1] * s - self.dm
        along = self.P[:, 1] * c - self.P[:, 0] * s
        sel = (np.abs(dist) <= band) & (np.abs(along) <= self.half - self.margin)
        n = int(sel.sum())
        if n > max_pixels:
            k = -(-n // max_pixels)
            sel &= np.floor(along).astype(np.int64) % k == 0
        return self.P[sel], self.Q[sel], self.I[sel]

    def line(self, theta: float, dm: float) -> tuple[float, float, NDArray[np.float64]]:
        """(theta, d) of ``cos(theta) u + sin(theta) v = d`` and the Jacobian of (theta, d) wrt (theta, dm)."""
        c, s = math.cos(theta), math.sin(theta)
        A = np.array([[1.0, 0.0], [-s * self.mid[0] + c * self.mid[1], 1.0]])
        return theta, dm + c * self.mid[0] + s * self.mid[1], A


def refine_quad(image: NDArray[np.uint8], quad: NDArray[np.float64], n_modules: int):
    """Fit the four outer edges of the black square; return (corners (4, 2), quality) or None.

    One Levenberg-Marquardt problem: a line per edge, and shared photometry (the black and
    white levels, planar across the image to follow uneven lighting, and the blur), which
    keeps a thin, foreshortened edge well determined.  Each edge's band of pixels is selected
    around its current line, and reselected after a fit that moved the line.
    """
    if min(np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1)) < 6:
        return None
    edges = [_EdgeBand(image, quad, k, n_modules) for k in range(4)]
    x = None
    for it in range(4):  # until no band moves by more than 0.25 px
        # a first, coarse fit on wider bands brings OpenCV's corners (up to ~3 px off for
        # small blurred markers) close enough for the narrow bands
        parts = [e.select(max(e.band, WIDE_BAND_PX), COARSE_EDGE_PIXELS) if it == 0
                 else e.select(e.band, MAX_EDGE_PIXELS) for e in edges]
        if any(p[2].size < 8 for p in parts):
            return None
        P, Q, I = (np.concatenate([p[j] for p in parts]) for j in range(3))
        idx = np.repeat(np.arange(4), [p[2].size for p in parts])
        if x is None:
            dark, light = np.percentile(I, [10, 90])
            if light - dark <= 5:
                return None  # no dark-to-light step here
            x = np.zeros(_N_STEP)
            x[:8] = [v for e in edges for v in (e.theta, e.dm)]
            x[8], x[11], x[14] = dark, light - dark, 0.3
            prior = _edge_prior(x, float(np.ptp(quad, axis=0).max()) / max(image.shape))
        fit = _fit_steps(x, P, Q, I, idx, np.array([e.half for e in edges]), prior,
                         iterations=3 if it == 0 else 12)  # the coarse fit need not converge
        if fit is None:
            return None
        x, r, J = fit
        moved = max(abs(x[2 * k + 1] - e.dm) + abs(x[2 * k] - e.theta) * e.half for k, e in enumerate(edges))
        for k, e in enumerate(edges):
            e.theta, e.dm = float(x[2 * k]), float(x[2 * k + 1])
        if moved > MAX_SHIFT_PX:  # the fit wandered off
            return None
        if moved < 0.25 and it > 0:
            break
    sigma2 = float(r @ r) / max(r.size - _N_STEP, 1)
    try:
        cov = np.linalg.inv(J.T @ J + prior[1])[:8, :8] * sigma2  # of the lines' (theta, dm)
    except np.linalg.LinAlgError:
        return None
    lines = np.empty((4, 2))
    A = np.zeros((8, 8))  # d (theta, d) / d (theta, dm), edge by edge
    for k, e in enumerate(edges):
        theta, d, A[2 * k:2 * k + 2, 2 * k:2 * k + 2] = e.line(x[2 * k], x[2 * k + 1])
        lines[k] = theta, d
    corners = _corners(lines)
    if np.max(np.linalg.norm(corners - quad, axis=1)) > MAX_SHIFT_PX:  # the fit wandered off
        return None
    # propagate the lines' covariance to the centre (numerical Jacobian, 8 parameters)
    uv = diagonals(corners)
    Juv = np.zeros((2, 8))
    for j in range(8):
        dp = lines.copy()
        eps = 1e-6 if j % 2 == 0 else 1e-4
        dp[j // 2, j % 2] += eps
        Juv[:, j] = (diagonals(_corners(dp)) - uv) / eps
    cov_uv = Juv @ A @ cov @ A.T @ Juv.T
    quality = {"edge_rms": math.sqrt(sigma2), "contrast": float(x[11]),
               "uv_sigma_px": float(math.sqrt(max(np.trace(cov_uv), 0.0) / 2))}
    return corners, quality


WIDE_BAND_PX = 3.0  # half width of the bands of the first, coarse edge fit [px]


# Pixels fitted per edge and pass, at most.  An edge's place is known to about
# noise / (contrast sqrt(n)) px; with n = 200, noise 3 and contrast 200 that is ~0.001 px,
# far below the other errors, while the fit's time grows with n.
MAX_EDGE_PIXELS = 200


COARSE_EDGE_PIXELS = 80  # the same for the coarse fit, which only has to come within a band


MAX_SHIFT_PX = 5.0  # farther than this from OpenCV's corners, the edge fit is deemed lost [px]


S_MIN = 0.02  # least blur scale of the edge model [px]; 0 would divide by zero


_N_STEP = 15  # [theta_k, dm_k] for 4 edges, then a0, a_u, a_v, b0, b_u, b_v, s


LIGHTING_VARIATION = 0.3  # relative change of the contrast across the image, 1 sigma


BLUR_PRIOR = (0.5, 0.5)  # the edge's logistic scale s [px]: mean, sigma (s = 0.55 for a 1 px Gaussian)


_RESIDUAL_GREY = 5.0  # a typical residual [grey levels]: the unit of the priors' weights


def _edge_prior(x0: NDArray[np.float64], share: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Mean and information of a weak prior on the edge model's parameters.

    The data of a large marker swamp it.  It matters for a tiny, blurred one, whose edges are
    a few dozen pixels of nearly linear ramp (the bands are half a module wide): there the
    fit could trade the edges' places for a change of the grey levels, the blur or a lighting
    gradient.  The prior holds
      - the lighting slopes a_u, a_v, b_u, b_v [grey levels per marker size] at 0 +- a
        ``LIGHTING_VARIATION`` change of the contrast across the image, scaled to the
        marker's ``share`` of the image (lighting varies smoothly across a scene, so over a
        small marker it is nearly flat);
      - the levels a0, b0 at their initial estimates (``x0``) +- half the contrast;
      - the blur s at ``BLUR_PRIOR``.
    """
    contrast = float(x0[11])
    sigma = np.full(_N_STEP, np.inf)
    sigma[[9, 10, 12, 13]] = max(LIGHTING_VARIATION * contrast * share, 0.5)
    sigma[[8, 11]] = 0.5 * contrast
    sigma[14] = BLUR_PRIOR[1]
    mu = x0.copy()
    mu[[9, 10, 12, 13]] = 0.0
    mu[14] = BLUR_PRIOR[0]
    return mu, np.diag((_RESIDUAL_GREY / sigma) ** 2)


def _step_residual(x: NDArray[np.float64], P: NDArray[np.float64], Q: NDArray[np.float64],
                   I: NDArray[np.float64], idx: NDArray[np.intp]):
    """Residual ``model - I`` of the edge model and its Jacobian, (n,) and (n, 15).

    Pixel j belongs to edge ``k = idx[j]``; ``P[j]`` is its position about the edge's middle,
    ``Q[j]`` about the square's centre in units of its size.  The model is

    .. math:: I = A(Q) + B(Q) \\, F\\big(n(\\theta_k) \\cdot P - d_k\\big), \\quad
              A = a_0 + a_u Q_u + a_v Q_v, \\quad B = b_0 + b_u Q_u + b_v Q_v,

    with the profile across the edge ``F`` a logistic step of scale ``s`` (the blur) averaged
    over a pixel, taken as a 1 px box along the normal (a square pixel projects onto any
    direction with the box's variance, 1/12 px^2):

    .. math:: F(\\delta) = \\int_{-1/2}^{1/2} \\sigma\\Big(\\frac{\\delta + x}{s}\\Big) dx
              = s \\big(\\operatorname{sp}(z_+) - \\operatorname{sp}(z_-)\\big),
              \\quad z_\\pm = (\\delta \\pm 1/2) / s,

    with the softplus ``sp(z) = log(1 + e^z)``.  For ``s -> 0`` it is the exact ramp of a sharp
    edge, whose position a bare step could not pin down between two pixel centres.  Like the
    error function of a Gaussian blur, F is odd about the edge, which is all the edge's
    position depends on.
    """
    cos4, sin4 = np.cos(x[0:8:2]), np.sin(x[0:8:2])
    c, sn, dm = cos4[idx], sin4[idx], x[1:8:2][idx]
    a0, au, av, b0, bu, bv, s = x[8:]
    delta = P[:, 0] * c + P[:, 1] * sn - dm
    zp = (delta + 0.5) / s
    zm = (delta - 0.5) / s
    sp_p, sg_p = _softplus_sigmoid(zp)
    sp_m, sg_m = _softplus_sigmoid(zm)
    F = s * (sp_p - sp_m)
    B = b0 + bu * Q[:, 0] + bv * Q[:, 1]
    r = a0 + au * Q[:, 0] + av * Q[:, 1] + B * F - I
    g = B * (sg_p - sg_m)  # d model / d delta
    J = np.zeros((I.size, _N_STEP))
    rows = np.arange(I.size)
    J[rows, 2 * idx] = g * (P[:, 1] * c - P[:, 0] * sn)
    J[rows, 2 * idx + 1] = -g
    J[:, 8] = 1.0
    J[:, 9] = Q[:, 0]
    J[:, 10] = Q[:, 1]
    J[:, 11] = F
    J[:, 12] = Q[:, 0] * F
    J[:, 13] = Q[:, 1] * F
    J[:, 14] = B * (sp_p - sp_m - zp * sg_p + zm * sg_m)
    return r, J


def _softplus_sigmoid(z: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``log(1 + e^z)`` and ``1 / (1 + e^-z)``, stable for any z, from one exponential."""
    e = np.exp(-np.abs(z))
    inv = 1.0 / (1.0 + e)
    return np.maximum(z, 0.0) + np.log1p(e), np.where(z >= 0, inv, e * inv)


def _fit_steps(x: NDArray[np.float64], P: NDArray[np.float64], Q: NDArray[np.float64],
               I: NDArray[np.float64], idx: NDArray[np.intp], half: NDArray[np.float64],
               prior: tuple[NDArray[np.float64], NDArray[np.float64]], iterations: int = 12):
    """Levenberg-Marquardt on the edge model; ``half[k]`` is half the length of edge k [px].

    ``prior = (mean, information)``, (15,) and (15, 15), of a Gaussian prior on x.
    Returns (x, residual, Jacobian), or None if it fails.
    """
    mu, info = prior
    lam = 1e-3
    r, J = _step_residual(x, P, Q, I, idx)
    cost = float(r @ r) + float((x - mu) @ info @ (x - mu))
    for _ in range(iterations):
        A = J.T @ J + info
        g = J.T @ r + info @ (x - mu)
        try:
            step = np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), -g)
        except np.linalg.LinAlgError:
            return None
        x_new = x + step
        x_new[14] = max(x_new[14], S_MIN)
        r_new, J_new = _step_residual(x_new, P, Q, I, idx)
        cost_new = float(r_new @ r_new) + float((x_new - mu) @ info @ (x_new - mu))
        if cost_new < cost:
            x, r, J, cost = x_new, r_new, J_new, cost_new
            lam *= 0.1
            # every line moved by well below 0.01 px anywhere along its edge
            if np.max(np.abs(step[1:8:2]) + np.abs(step[0:8:2]) * half) < 1e-3:
                break
        else:
            lam *= 10
            if lam > 1e8:
                break
    if not (x[14] < 10 and x[11] > 0):
        return None
    return x, r, J
