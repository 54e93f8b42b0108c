r"""Camera models as data: the pinhole intrinsics and OpenCV's lens models (numpy only).

Each lens model is one class that declares its parameters once (SymForce ``symforce/cam``
style): ``name`` (the spec's and ROS camera_info's ``distortion_model`` string),
``COEFFICIENTS`` (the names in file order, OpenCV's order) and ``n``.  Everything else (the
dataset and camera_info readers, the joint layout of the unknowns, the result, the report)
takes names and sizes from here.

The projection is OpenCV's, exactly (``shared/spec/dataset-v1.md``, "Lens distortion"):

.. math::

    (x, y) = (X / Z, Y / Z), \qquad (x_d, y_d) = d(x, y; c), \qquad
    u = f_x x_d + s\, y_d + c_x, \quad v = f_y y_d + c_y

with ``d`` the model's distortion on normalised coordinates and ``c`` its coefficients.
With skew ``s = 0`` this is ``cv2.projectPoints``; for ``equidistant`` it is
``cv2.fisheye.projectPoints`` with ``alpha = s / fx``.

References
----------
Brown, D. C. (1966), "Decentering distortion of lenses", Photogrammetric Engineering 32(3).
Kannala, J. and Brandt, S. S. (2006), "A generic camera model and calibration method for
conventional, wide-angle, and fish-eye lenses", IEEE TPAMI 28(8), doi:10.1109/TPAMI.2006.153.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.polynomial import Polynomial
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: the order of every intrinsics vector and covariance (the spec's)
INTRINSICS_NAMES = ("fx", "fy", "skew", "cx", "cy")

#: Newton iterations of :meth:`LensModel.undistort` (it converges quadratically: 5-8 suffice
#: for every coefficient set inside the monotonic radius; the rest is for damped starts)
UNDISTORT_ITERATIONS = 60
#: what :meth:`LensModel.undistort` accepts as converged: the re-distorted point within this
#: of the observed one (normalised units, about 1e-9 px at f = 1000 px)
UNDISTORT_TOL = 1e-12
#: the monotonic radius is where the radial map's slope (d r_d / d r; d theta_d / d theta for
#: equidistant) falls to this, not to 0: where a lens squeezes the image 20-fold the
#: tangential terms (8 (|p1| + |p2|) r, 0.016 at p = 1e-3, r = 1) could fold the 2-D map, and a
#: point there would have two pre-images.  With the slope above it and the tangential terms
#: below it, the 2-D Jacobian stays positive definite: one pre-image.
MIN_RADIAL_SLOPE = 0.05
#: below this normalised radius the equidistant model uses its series (the exact formula
#: divides by r)
_SMALL_R = 1e-6
#: ``_map(..., jacobians=_XY_ONLY)``: d xy_d / d xy only (undistortion needs no d / d c)
_XY_ONLY = "xy"


@dataclass(frozen=True, kw_only=True)
class Intrinsics:
    """Pinhole intrinsics ``K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`` in pixels."""

    fx: float
    fy: float
    skew: float
    cx: float
    cy: float

    NAMES = INTRINSICS_NAMES

    def vector(self) -> Array:
        """``[fx, fy, skew, cx, cy]``: the order of every intrinsics covariance."""
        return np.array([self.fx, self.fy, self.skew, self.cx, self.cy])

    def K(self) -> Array:
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_vector(cls, v: Any) -> "Intrinsics":
        v = [float(x) for x in v]
        return cls(fx=v[0], fy=v[1], skew=v[2], cx=v[3], cy=v[4])

    @classmethod
    def from_K(cls, K: Array) -> "Intrinsics":
        return cls(fx=float(K[0, 0]), fy=float(K[1, 1]), skew=float(K[0, 1]),
                   cx=float(K[0, 2]), cy=float(K[1, 2]))

    def as_dict(self) -> dict[str, float]:
        return {n: float(getattr(self, n)) for n in self.NAMES}


# --------------------------------------------------------------------------- lens models


class LensModel:
    """A lens distortion model on normalised image coordinates.

    Subclasses declare ``name``, ``COEFFICIENTS`` (file order) and implement :meth:`_map`
    (the distortion with its analytic Jacobians) and :meth:`monotonic_radius`.
    """

    name: str = ""
    COEFFICIENTS: tuple[str, ...] = ()
    n: int = 0
    #: coefficient counts a file may give (the rest are zero), besides ``n``
    SHORT_FORMS: tuple[int, ...] = ()

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LensModel) and other.name == self.name

    def __hash__(self) -> int:
        return hash(self.name)

    # the one method a model implements (besides _radial and monotonic_radius)
    def _map(self, xy: Array, c: Array, jacobians: bool | str) -> tuple[Array, Array | None, Array | None]:
        """``(xy_d, J_xy, J_c)``; the Jacobians None unless ``jacobians`` (J_c None also for
        ``jacobians=_XY_ONLY``)."""
        raise NotImplementedError

    def _check(self, xy: Any, c: Any) -> tuple[Array, Array]:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        c = np.asarray(c, dtype=np.float64).reshape(-1)
        if c.shape != (self.n,):
            raise ValueError(f"coefficients: {self.name} takes {self.n} ({' '.join(self.COEFFICIENTS)}), "
                             f"got {c.size}")
        return xy, c

    def distort(self, xy: Any, c: Any) -> Array:
        """Distorted normalised coordinates ``(n, 2)`` of ideal ones ``xy (n, 2)``."""
        xy, c = self._check(xy, c)
        return self._map(xy, c, False)[0]

    def distort_jacobians(self, xy: Any, c: Any) -> tuple[Array, Array]:
        """``(J_xy (n, 2, 2), J_c (n, 2, m))``: d xy_d / d xy and d xy_d / d c (analytic)."""
        xy, c = self._check(xy, c)
        _, J_xy, J_c = self._map(xy, c, True)
        return J_xy, J_c

    def _radial(self, r: Array, c: Array) -> tuple[Array, Array]:
        """The radial part ``r -> (r_d, d r_d / d r)`` (the map without its tangential terms)."""
        raise NotImplementedError

    def _invert_radial(self, rd: Array, c: Array, r_max: float) -> Array:
        """The ``r`` in ``[0, r_max)`` with ``r_d(r) = rd`` (safeguarded Newton in a bracket), to
        1e-10: a start for the 2-D Newton.  Where there is none (``rd`` beyond ``r_d(r_max)``)
        it ends near ``r_max``, and :meth:`undistort`'s check refuses the point."""
        hi = np.where(np.isfinite(r_max), r_max, np.maximum(2.0 * rd, 1.0))
        for _ in range(64):  # grow the bracket where r_max is infinite
            short = np.isfinite(hi) & (self._radial(hi, c)[0] < rd)
            if not short.any() or np.isfinite(r_max):
                break
            hi = np.where(short, 2.0 * hi, hi)
        lo = np.zeros_like(rd)
        # start strictly inside [0, r_max): at r_max itself a rational model may sit on its pole
        r = np.where(rd < hi, rd, 0.5 * hi)
        idx = np.flatnonzero(np.isfinite(rd) & np.isfinite(hi))
        for _ in range(100):  # a start for the 2-D Newton: 1e-10 is plenty
            if idx.size == 0:
                break
            ri = r[idx]
            f, df = self._radial(ri, c)
            g = f - rd[idx]
            lo[idx] = np.where(g < 0, ri, lo[idx])
            hi[idx] = np.where(g > 0, ri, hi[idx])
            nxt = ri - g / df
            bad = ~((nxt > lo[idx]) & (nxt < hi[idx])) | ~np.isfinite(nxt)
            nxt = np.where(bad, 0.5 * (lo[idx] + hi[idx]), nxt)
            r[idx] = nxt
            idx = idx[(np.abs(g) > 1e-10 * (1.0 + rd[idx])) & (np.abs(nxt - ri) > 1e-15 * (1.0 + ri))]
        return r

    def monotonic_radius(self, c: Any) -> float:
        """The normalised radius ``r = |(x, y)|`` below which the radial map ``r -> r_d`` is
        strictly increasing, hence invertible: its slope stays above :data:`MIN_RADIAL_SLOPE`
        (0.05, a margin over 0 for the tangential terms); ``inf`` if it does everywhere.
        Points beyond it are not reliably images of this lens: refuse them."""
        raise NotImplementedError

    def undistort(self, xy_d: Any, c: Any, r_max: float | None = None) -> Array:
        """Ideal normalised coordinates ``(n, 2)`` of distorted ones, NaN where there are none.

        Damped Newton on the analytic Jacobian, started from ``xy_d`` scaled by the exact
        inverse of the model's radial part on ``[0, monotonic_radius)`` (a start at ``xy_d``
        itself can fall into the far branch of a strongly distorting lens).  A point is accepted
        only where the re-distorted solution lies within :data:`UNDISTORT_TOL` of ``xy_d`` and
        inside :meth:`monotonic_radius` (a solution beyond it would be the wrong branch of a
        non-invertible map); every other point is NaN, never a wrong value.
        """
        xy_d, c = self._check(xy_d, c)
        r_max = self.monotonic_radius(c) if r_max is None else r_max  # (a Lens knows it)
        with np.errstate(all="ignore"):
            # start: the radial part inverted exactly on [0, r_max) (unique there), then Newton
            # on the whole map; a start at xy_d itself can fall into the far branch
            rd = np.hypot(xy_d[:, 0], xy_d[:, 1])
            r0 = self._invert_radial(rd, c, r_max)
            scale = np.where(rd > 0, r0 / np.where(rd > 0, rd, 1.0), 1.0)
            x = np.where(np.isfinite(scale)[:, None], xy_d * scale[:, None], xy_d)
            scale_d = np.maximum(1.0, np.abs(xy_d).max(axis=1))
            at_rounding = 4e-16 * scale_d  # a residual this small cannot decrease further
            f, J, _ = self._map(x, c, _XY_ONLY)
            res = f - xy_d
            err = np.sqrt(np.einsum("ni,ni->n", res, res))
            # the points still moving, compacted (they shrink as points converge)
            ida = np.flatnonzero(np.isfinite(err) & (err > at_rounding))
            xa, ra, ea, Ja, xda, tol = x[ida], res[ida], err[ida], J[ida], xy_d[ida], at_rounding[ida]
            for _ in range(UNDISTORT_ITERATIONS):
                if ida.size == 0:
                    break
                step = _solve2(Ja, ra)
                cand = xa - step
                fc, Jc, _ = self._map(cand, c, _XY_ONLY)
                rc = fc - xda
                ec = np.sqrt(np.einsum("ni,ni->n", rc, rc))
                ec[np.hypot(cand[:, 0], cand[:, 1]) >= r_max] = np.inf  # stay on this branch
                # backtracking: halve the step where it does not decrease the residual
                t = np.ones(ida.size)
                for _ in range(20):
                    worse = np.flatnonzero(~(ec < ea))  # NaN included
                    if worse.size == 0:
                        break
                    t[worse] *= 0.5
                    cw = xa[worse] - t[worse, None] * step[worse]
                    fw, Jw, _ = self._map(cw, c, _XY_ONLY)
                    rw = fw - xda[worse]
                    ew = np.sqrt(np.einsum("ni,ni->n", rw, rw))
                    ew[np.hypot(cw[:, 0], cw[:, 1]) >= r_max] = np.inf
                    cand[worse], Jc[worse], rc[worse], ec[worse] = cw, Jw, rw, ew
                good = ec < ea
                xa[good], ra[good], ea[good], Ja[good] = cand[good], rc[good], ec[good], Jc[good]
                # done: no decrease possible any more, or the residual is at rounding level
                keep = good & (ec > tol)
                done = ~keep
                x[ida[done]], err[ida[done]] = xa[done], ea[done]
                ida, xa, ra, ea, Ja, xda, tol = ida[keep], xa[keep], ra[keep], ea[keep], Ja[keep], xda[keep], tol[keep]
            x[ida], err[ida] = xa, ea  # out of iterations: as far as they got
            ok = (err <= UNDISTORT_TOL * scale_d) \
                & (np.hypot(x[:, 0], x[:, 1]) < r_max) & np.isfinite(x).all(axis=1)
        x[~ok] = np.nan
        return x


def _solve2(J: Array, r: Array) -> Array:
    """``J^-1 r`` for stacks of 2x2 systems (n, 2, 2), (n, 2)."""
    a, b, cc, d = J[:, 0, 0], J[:, 0, 1], J[:, 1, 0], J[:, 1, 1]
    det = a * d - b * cc
    return np.stack([(d * r[:, 0] - b * r[:, 1]) / det, (a * r[:, 1] - cc * r[:, 0]) / det], axis=1)


def _smallest_positive_root(p: Polynomial) -> float:
    """The smallest positive real root of a polynomial, ``inf`` if none."""
    coef = np.trim_zeros(p.coef, "b")
    if coef.size <= 1:
        return math.inf
    roots = np.roots(coef[::-1])
    real = roots[np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots))].real
    real = real[real > 0]
    return float(real.min()) if real.size else math.inf


def _rational(xy: Array, k8: Array, jacobians: bool) -> tuple[Array, Array | None, Array | None]:
    """OpenCV's radial-tangential model with the coefficients ``k1 k2 p1 p2 k3 k4 k5 k6``:

    .. math::

        x_d = x R + 2 p_1 x y + p_2 (r^2 + 2 x^2), \\quad
        y_d = y R + p_1 (r^2 + 2 y^2) + 2 p_2 x y, \\quad
        R = \\frac{1 + k_1 r^2 + k_2 r^4 + k_3 r^6}{1 + k_4 r^2 + k_5 r^4 + k_6 r^6}

    Returns the distorted points and, with ``jacobians``, d xy_d / d xy (n, 2, 2) and
    d xy_d / d k8 (n, 2, 8).
    """
    k1, k2, p1, p2, k3, k4, k5, k6 = k8
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    R = a / b
    xy_ = 2 * x * y
    out = np.stack([x * R + p1 * xy_ + p2 * (r2 + 2 * x * x),
                    y * R + p1 * (r2 + 2 * y * y) + p2 * xy_], axis=1)
    if not jacobians:
        return out, None, None
    da = k1 + r2 * (2 * k2 + 3 * k3 * r2)        # d a / d r2
    db = k4 + r2 * (2 * k5 + 3 * k6 * r2)        # d b / d r2
    dR = (da - R * db) / b                        # d R / d r2
    J_xy = np.empty((xy.shape[0], 2, 2))
    J_xy[:, 0, 0] = R + 2 * x * x * dR + 2 * p1 * y + 6 * p2 * x
    J_xy[:, 0, 1] = 2 * x * y * dR + 2 * p1 * x + 2 * p2 * y
    J_xy[:, 1, 0] = J_xy[:, 0, 1]
    J_xy[:, 1, 1] = R + 2 * y * y * dR + 6 * p1 * y + 2 * p2 * x
    if jacobians == _XY_ONLY:
        return out, J_xy, None
    J_c = np.empty((xy.shape[0], 2, 8))
    dRk = np.stack([r2 / b, r4 / b, r6 / b, -R * r2 / b, -R * r4 / b, -R * r6 / b], axis=1)
    for col, j in zip((0, 1, 4, 5, 6, 7), range(6)):  # k1 k2 k3 k4 k5 k6
        J_c[:, 0, col] = x * dRk[:, j]
        J_c[:, 1, col] = y * dRk[:, j]
    J_c[:, 0, 2], J_c[:, 1, 2] = xy_, r2 + 2 * y * y   # p1
    J_c[:, 0, 3], J_c[:, 1, 3] = r2 + 2 * x * x, xy_   # p2
    return out, J_xy, J_c


def _rational_radial(r: Array, k8: Array) -> tuple[Array, Array]:
    k1, k2, _, _, k3, k4, k5, k6 = k8
    s = r * r
    a, b = 1 + s * (k1 + s * (k2 + s * k3)), 1 + s * (k4 + s * (k5 + s * k6))   # Horner: no powers
    da, db = k1 + s * (2 * k2 + 3 * k3 * s), k4 + s * (2 * k5 + 3 * k6 * s)
    return r * a / b, a / b + 2 * s * (da * b - a * db) / (b * b)


def _rational_monotonic_radius(k8: Array) -> float:
    """First r where d(r R(r^2))/dr falls to MIN_RADIAL_SLOPE, or where R's denominator
    vanishes (polynomials in s = r^2)."""
    k1, k2, _, _, k3, k4, k5, k6 = k8
    s = Polynomial([0.0, 1.0])
    a, b = Polynomial([1.0, k1, k2, k3]), Polynomial([1.0, k4, k5, k6])
    # d(r a/b)/dr = [(a + 2 s a') b - 2 s a b'] / b^2, = MIN_RADIAL_SLOPE where num - m b^2 = 0
    num = (a + 2 * s * a.deriv()) * b - 2 * s * a * b.deriv() - MIN_RADIAL_SLOPE * b * b
    return math.sqrt(min(_smallest_positive_root(num), _smallest_positive_root(b)))


class PlumbBob(LensModel):
    """OpenCV's 5-coefficient radial-tangential (Brown-Conrady) model, ROS ``plumb_bob``.
    A file may give 4 coefficients (k3 = 0)."""

    name = "plumb_bob"
    COEFFICIENTS = ("k1", "k2", "p1", "p2", "k3")
    n = 5
    SHORT_FORMS = (4,)

    def _map(self, xy, c, jacobians):
        out, J_xy, J_c = _rational(xy, np.r_[c, 0.0, 0.0, 0.0], jacobians)
        return out, J_xy, None if J_c is None else J_c[:, :, :5]  # k4 k5 k6 = 0

    def _radial(self, r, c):
        return _rational_radial(r, np.r_[c, 0.0, 0.0, 0.0])

    def monotonic_radius(self, c):
        return _rational_monotonic_radius(np.r_[np.asarray(c, float).reshape(-1), 0.0, 0.0, 0.0])


class RationalPolynomial(LensModel):
    """OpenCV's 8-coefficient rational model (``CALIB_RATIONAL_MODEL``), ROS ``rational_polynomial``."""

    name = "rational_polynomial"
    COEFFICIENTS = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
    n = 8

    def _map(self, xy, c, jacobians):
        return _rational(xy, c, jacobians)

    def _radial(self, r, c):
        return _rational_radial(r, c)

    def monotonic_radius(self, c):
        return _rational_monotonic_radius(np.asarray(c, float).reshape(-1))


class Equidistant(LensModel):
    r"""OpenCV's fisheye model (``cv2.fisheye``), ROS ``equidistant``: with
    :math:`\theta = \arctan r`,

    .. math:: \theta_d = \theta (1 + k_1 \theta^2 + k_2 \theta^4 + k_3 \theta^6 + k_4 \theta^8),
              \qquad (x_d, y_d) = \frac{\theta_d}{r} (x, y)
    """

    name = "equidistant"
    COEFFICIENTS = ("k1", "k2", "k3", "k4")
    n = 4

    def _map(self, xy, c, jacobians):
        k1, k2, k3, k4 = c
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        r = np.sqrt(r2)
        small = r < _SMALL_R
        rs = np.where(small, 1.0, r)
        th = np.arctan(r)
        t2 = th * th
        poly = 1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
        th_over_r = np.where(small, 1.0 - r2 / 3.0, th / rs)          # atan(r) / r
        s = th_over_r * poly                                           # theta_d / r
        out = xy * s[:, None]
        if not jacobians:
            return out, None, None
        dthd_dth = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        # g = (ds/dr) / r, with ds/dr = (theta_d'(theta) / (1 + r^2) - s) / r;
        # its series at r = 0 is 2 (k1 - 1/3)
        g = np.where(small, 2.0 * (k1 - 1.0 / 3.0), (dthd_dth / (1 + r2) - s) / (rs * rs))
        J_xy = np.empty((xy.shape[0], 2, 2))
        J_xy[:, 0, 0] = s + g * x * x
        J_xy[:, 0, 1] = J_xy[:, 1, 0] = g * x * y
        J_xy[:, 1, 1] = s + g * y * y
        if jacobians == _XY_ONLY:
            return out, J_xy, None
        J_c = np.empty((xy.shape[0], 2, 4))
        for j in range(4):                                # d s / d k_j = (theta / r) theta^(2j+2)
            ds = th_over_r * t2 ** (j + 1)
            J_c[:, 0, j] = x * ds
            J_c[:, 1, j] = y * ds
        return out, J_xy, J_c

    def _radial(self, r, c):
        k1, k2, k3, k4 = c
        th = np.arctan(r)
        t2 = th * th
        thd = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        dthd = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        return thd, dthd / (1 + r * r)

    def monotonic_radius(self, c):
        k1, k2, k3, k4 = np.asarray(c, float).reshape(-1)
        # d theta_d / d theta = MIN_RADIAL_SLOPE, a polynomial in theta^2
        t = _smallest_positive_root(Polynomial([1.0 - MIN_RADIAL_SLOPE, 3 * k1, 5 * k2, 7 * k3, 9 * k4]))
        theta = math.sqrt(t) if math.isfinite(t) else math.inf
        return math.tan(theta) if theta < math.pi / 2 else math.inf


#: every lens model, by its ``distortion_model`` name
MODELS: dict[str, LensModel] = {m.name: m for m in (PlumbBob(), RationalPolynomial(), Equidistant())}


# --------------------------------------------------------------------------- a lens


def _model(model: Any) -> LensModel:
    if isinstance(model, LensModel):
        return model
    if isinstance(model, type) and issubclass(model, LensModel) and model.name in MODELS:
        return MODELS[model.name]
    if isinstance(model, str) and model in MODELS:
        return MODELS[model]
    raise ValueError(f"model: expected one of {', '.join(MODELS)}, got {model!r}")


@dataclass(frozen=True)
class Lens:
    """A lens: its model, coefficients ``(m,)`` in the model's order and, optionally, prior
    std-devs ``sigma (m,)`` (None = every coefficient held fixed; a 0 entry holds that one).

    Build one with :func:`make_lens` (or ``Lens(model, coefficients, sigma)``, which validates
    the same way): ``model`` may be a :class:`LensModel`, its class or its name.

    Raises
    ------
    ValueError
        An unknown model, the wrong number of coefficients or sigma entries, a non-finite
        value or a negative sigma.  The message starts with the sub-field (``model:``,
        ``coefficients:``, ``sigma:``) so a file reader can prefix the field's path.
    """

    model: LensModel
    coefficients: Array
    sigma: Array | None = None

    def __post_init__(self) -> None:
        model = _model(self.model)
        c = _numbers(self.coefficients, "coefficients", model)
        sigma = None
        if self.sigma is not None:
            sigma = _numbers(self.sigma, "sigma", model, pad=0.0)
            if np.any(sigma < 0):
                k = int(np.flatnonzero(sigma < 0)[0])
                raise ValueError(f"sigma: std-devs must be non-negative, got {sigma[k]:g} for "
                                 f"{model.COEFFICIENTS[k]}")
            sigma.setflags(write=False)
        c.setflags(write=False)
        object.__setattr__(self, "model", model)
        object.__setattr__(self, "coefficients", c)
        object.__setattr__(self, "sigma", sigma)
        object.__setattr__(self, "_r_max", model.monotonic_radius(c))  # computed once

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, Lens) and other.model == self.model
                and np.array_equal(other.coefficients, self.coefficients)
                and (other.sigma is None) == (self.sigma is None)
                and (self.sigma is None or np.array_equal(other.sigma, self.sigma)))

    __hash__ = None  # type: ignore[assignment]

    @property
    def name(self) -> str:
        """The model's ``distortion_model`` name."""
        return self.model.name

    @property
    def estimated(self) -> NDArray[np.bool_]:
        """(m,) which coefficients have a prior to be estimated from (sigma > 0)."""
        return np.zeros(self.model.n, bool) if self.sigma is None else self.sigma > 0

    def distort(self, xy: Any) -> Array:
        return self.model.distort(xy, self.coefficients)

    def undistort(self, xy_d: Any) -> Array:
        return self.model.undistort(xy_d, self.coefficients, self._r_max)  # type: ignore[attr-defined]

    def monotonic_radius(self) -> float:
        """:meth:`LensModel.monotonic_radius` of this lens."""
        return self._r_max  # type: ignore[attr-defined]

    def as_dict(self, sigma: bool = True) -> dict[str, Any]:
        """``{model, coefficients[, sigma]}``: the spec's ``distortion`` mapping."""
        d: dict[str, Any] = {"model": self.name, "coefficients": [float(v) for v in self.coefficients]}
        if sigma and self.sigma is not None:
            d["sigma"] = [float(v) for v in self.sigma]
        return d


def _numbers(value: Any, what: str, model: LensModel, pad: float = 0.0) -> Array:
    if isinstance(value, (list, tuple)):
        for k, v in enumerate(value):
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ValueError(f"{what}: expected a list of numbers, got {_show(v)} at [{k}]")
    elif not isinstance(value, np.ndarray):
        raise ValueError(f"{what}: expected a list of numbers, got {_show(value)}")
    a = np.array(value, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{what}: expected a flat list of numbers, got shape {a.shape}")
    if a.size != model.n and a.size not in model.SHORT_FORMS:
        allowed = " or ".join(str(k) for k in (*model.SHORT_FORMS, model.n))
        raise ValueError(f"{what}: {model.name} takes {allowed} numbers ({' '.join(model.COEFFICIENTS)}), "
                         f"got {a.size}")
    if not np.isfinite(a).all():
        k = int(np.flatnonzero(~np.isfinite(a))[0])
        raise ValueError(f"{what}: {a[k]} is not a finite number ({model.COEFFICIENTS[k]})")
    if a.size < model.n:
        a = np.r_[a, np.full(model.n - a.size, pad)]
    return a


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def make_lens(model: LensModel | type | str, coefficients: Any, sigma: Any = None) -> Lens:
    """A validated :class:`Lens` (see there); raises ValueError with the sub-field first."""
    return Lens(model, coefficients, sigma)


# --------------------------------------------------------------------------- projection


def _K5(K5: Any) -> Array:
    K5 = np.asarray(K5, dtype=np.float64).reshape(-1)
    if K5.shape != (5,):
        raise ValueError(f"K5: expected [fx, fy, skew, cx, cy], got shape {K5.shape}")
    return K5


def _normalise(p_cam: Any) -> tuple[Array, Array]:
    p = np.asarray(p_cam, dtype=np.float64).reshape(-1, 3)
    return p, p[:, :2] / p[:, 2:3]


def _apply_K(xy_d: Array, K5: Array) -> Array:
    fx, fy, s, cx, cy = K5
    return np.stack([fx * xy_d[:, 0] + s * xy_d[:, 1] + cx, fy * xy_d[:, 1] + cy], axis=1)


def _unapply_K(uv: Array, K5: Array) -> Array:
    fx, fy, s, cx, cy = K5
    y = (uv[:, 1] - cy) / fy
    return np.stack([(uv[:, 0] - cx - s * y) / fx, y], axis=1)


def project(p_cam: Any, K5: Any, lens: Lens | None) -> Array:
    """Pixels ``uv (n, 2)`` of points ``p_cam (n, 3)`` in the camera optical frame [m].

    ``K5 = [fx, fy, skew, cx, cy]`` [px]; ``lens`` None is the ideal pinhole.  No check of
    cheirality or of the monotonic radius: the caller refuses such points.
    """
    K5 = _K5(K5)
    _, xy = _normalise(p_cam)
    xy_d = xy if lens is None else lens.distort(xy)
    return _apply_K(xy_d, K5)


def project_jacobians(p_cam: Any, K5: Any, lens: Lens | None) -> tuple[Array, Array, Array]:
    """``(J_p (n, 2, 3), J_K (n, 2, 5), J_c (n, 2, m))`` of :func:`project`: with respect to the
    camera-frame point [px/m], to ``[fx, fy, skew, cx, cy]`` and to the lens coefficients
    (m = 0 without a lens)."""
    K5 = _K5(K5)
    p, xy = _normalise(p_cam)
    n = p.shape[0]
    if lens is None:
        xy_d, J_xy, J_c = xy, np.broadcast_to(np.eye(2), (n, 2, 2)), np.zeros((n, 2, 0))
    else:
        xy_d = lens.distort(xy)
        J_xy, J_c = lens.model.distort_jacobians(xy, lens.coefficients)
    fx, fy, s, _, _ = K5
    A = np.array([[fx, s], [0.0, fy]])                  # d uv / d xy_d
    z = p[:, 2]
    N = np.zeros((n, 2, 3))                              # d xy / d p
    N[:, 0, 0] = N[:, 1, 1] = 1.0 / z
    N[:, 0, 2] = -xy[:, 0] / z
    N[:, 1, 2] = -xy[:, 1] / z
    AJ = np.einsum("ij,njk->nik", A, J_xy)
    J_p = AJ @ N
    J_K = np.zeros((n, 2, 5))
    J_K[:, 0, 0] = xy_d[:, 0]
    J_K[:, 0, 2] = xy_d[:, 1]
    J_K[:, 0, 3] = 1.0
    J_K[:, 1, 1] = xy_d[:, 1]
    J_K[:, 1, 4] = 1.0
    return J_p, J_K, np.einsum("ij,njk->nik", A, J_c)


def undistort_pixels(uv: Any, K5: Any, lens: Lens | None) -> tuple[Array, Array]:
    """The pinhole pixel (same K, no lens) of each observed pixel, and its Jacobian.

    Returns
    -------
    uv_ideal : array, shape (n, 2)
        ``K (undistort(K^-1 uv))`` [px]; NaN where the pixel is no image of the lens (beyond
        its monotonic radius, or where undistortion does not converge).
    J : array, shape (n, 2, 2)
        ``d uv_ideal / d uv``, to carry a pixel's noise through the undistortion:
        ``C_ideal = J C J^T``.  ``A J_xy^-1 A^-1`` with ``A = [[fx, skew], [0, fy]]``.
    """
    K5 = _K5(K5)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    n = uv.shape[0]
    if lens is None:
        return uv.copy(), np.tile(np.eye(2), (n, 1, 1))
    xy = lens.undistort(_unapply_K(uv, K5))
    fx, fy, s, _, _ = K5
    A = np.array([[fx, s], [0.0, fy]])
    A_inv = np.linalg.inv(A)
    J_xy = lens.model._map(np.nan_to_num(xy), lens.coefficients, _XY_ONLY)[1]
    J = A @ np.linalg.inv(J_xy) @ A_inv
    J[~np.isfinite(xy).all(axis=1)] = np.nan
    return _apply_K(xy, K5), J


__all__ = ["INTRINSICS_NAMES", "Intrinsics", "LensModel", "PlumbBob", "RationalPolynomial", "Equidistant",
           "MODELS", "Lens", "make_lens", "project", "project_jacobians", "undistort_pixels"]
