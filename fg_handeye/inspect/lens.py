"""The lens a calibration estimated, in pixels a user reads: the displacement it makes at a pixel,
its 1 sigma there (first order, through the joint covariance), and along the image diagonal."""

from __future__ import annotations


import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..core.camera import project_jacobians, undistort_pixels
from ..io.result import Calibration

Array = NDArray[np.float64]


#: where the lens section states the displacement and its 1 sigma: these fractions of the way
#: from the principal point to the image corner farthest from it
LENS_FRACTIONS = (0.25, 0.5, 0.75, 1.0)


@dataclass(frozen=True, kw_only=True)
class LensPoint:
    """The lens' displacement at one image pixel, and its 1 sigma from the lens coefficients."""

    radius_px: float            # distance of the pixel from the principal point [px]
    uv_px: Array                # (2,) the image (observed, distorted) pixel [px]
    uv_ideal_px: Array          # (2,) where the ideal pinhole (same K) puts the same ray [px]
    displacement_px: Array      # (2,) uv_px - uv_ideal_px [px]
    cov_px2: Array              # (2, 2) covariance of the displacement from ``cov_lens`` [px^2]

    @property
    def sigma_along_px(self) -> float:
        """1 sigma of the displacement along its own direction (of its length, to first order)."""
        n = float(np.hypot(*self.displacement_px))
        u = self.displacement_px / n if n > 0 else np.array([1.0, 0.0])
        return float(math.sqrt(max(u @ self.cov_px2 @ u, 0.0)))

    @property
    def sigma_max_px(self) -> float:
        """1 sigma along the displacement's worst-determined direction in the image."""
        return float(math.sqrt(max(np.linalg.eigvalsh(self.cov_px2)[-1], 0.0)))


def lens_displacement(cal: Calibration, uv_px: Array) -> tuple[Array, Array]:
    """Ideal pixels and displacements of image pixels through the estimated lens.

    Parameters
    ----------
    cal : Calibration
        With ``cal.lens`` (None: the displacement is zero).
    uv_px : array, shape (n, 2)
        Image (distorted) pixels [px].

    Returns
    -------
    uv_ideal : array, shape (n, 2)
        The pinhole pixel (same K, no lens) of the same ray [px]; NaN where the pixel is no
        image of the lens (beyond its monotonic radius).
    displacement : array, shape (n, 2)
        ``uv_px - uv_ideal``: where the lens moves the ideal pixel [px], so that
        ``camera.project(p, K, lens) - camera.project(p, K, None) == displacement`` for the ray
        ``p = K^-1 [uv_ideal, 1]``.
    """
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    ideal, _ = undistort_pixels(uv, cal.intrinsics.vector(), cal.lens)
    return ideal, uv - ideal


def rays(cal: Calibration, uv_ideal: Array) -> Array:
    """Camera-frame rays ``K^-1 [u, v, 1]`` (z = 1) of ideal pixels."""
    h = np.c_[uv_ideal, np.ones(len(uv_ideal))]
    return np.linalg.solve(cal.intrinsics.K(), h.T).T


def lens_displacement_cov(cal: Calibration, uv_ideal: Array) -> Array:
    """(n, 2, 2) covariance [px^2] of the displacement at the rays of ideal pixels, from the lens
    coefficients' covariance ``cal.cov_lens`` alone (K held at its estimate): ``J C J^T`` with
    ``J`` the lens columns of :func:`camera.project_jacobians`.  Zero where no coefficient was
    estimated."""
    uv_ideal = np.asarray(uv_ideal, dtype=np.float64).reshape(-1, 2)
    out = np.zeros((len(uv_ideal), 2, 2))
    est = lens_estimated(cal)
    if cal.lens is None or not est.any() or cal.cov_lens is None:
        return out
    ok = np.all(np.isfinite(uv_ideal), axis=1)
    _, _, J_c = project_jacobians(rays(cal, uv_ideal[ok]), cal.intrinsics.vector(), cal.lens)
    J = J_c[:, :, est]
    out[ok] = J @ np.asarray(cal.cov_lens) @ np.transpose(J, (0, 2, 1))
    out[~ok] = np.nan
    return out


def lens_estimated(cal: Calibration) -> NDArray[np.bool_]:
    if cal.lens is None:
        return np.zeros(0, dtype=bool)
    if cal.lens_estimated is None:
        return np.zeros(cal.lens.model.n, dtype=bool)
    return np.asarray(cal.lens_estimated, dtype=bool)


def far_corner(cal: Calibration, image_size: tuple[int, int]) -> Array:
    w, h = image_size
    c = np.array([[0.0, 0.0], [w - 1.0, 0.0], [0.0, h - 1.0], [w - 1.0, h - 1.0]])  # corner pixels
    pp = np.array([cal.intrinsics.cx, cal.intrinsics.cy])
    return c[int(np.argmax(np.hypot(*(c - pp).T)))]


def lens_diagonal(cal: Calibration, image_size: tuple[int, int],
                  fractions: tuple[float, ...] = LENS_FRACTIONS) -> list[LensPoint]:
    """The displacement and its 1 sigma at image pixels on the line from the principal point to
    the image corner farthest from it (``fractions`` of the way); pixels that are no image of
    the lens are left out."""
    pp = np.array([cal.intrinsics.cx, cal.intrinsics.cy])
    corner = far_corner(cal, image_size)
    uv = pp + np.asarray(fractions, dtype=np.float64)[:, None] * (corner - pp)
    ideal, d = lens_displacement(cal, uv)
    cov = lens_displacement_cov(cal, ideal)
    return [LensPoint(radius_px=float(np.hypot(*(uv[k] - pp))), uv_px=uv[k], uv_ideal_px=ideal[k],
                      displacement_px=d[k], cov_px2=cov[k])
            for k in range(len(uv)) if np.all(np.isfinite(d[k]))]


def lens_rows(cal: Calibration) -> list[tuple[str, float, float | None]]:
    """(coefficient, value, 1 sigma or None where it was held) in the model's order."""
    if cal.lens is None:
        return []
    est = lens_estimated(cal)
    sd = iter(cal.std_lens())
    return [(n, float(v), float(next(sd)) if e else None)
            for n, v, e in zip(cal.lens.model.COEFFICIENTS, cal.lens.coefficients, est)]


def lens_choice_text(cal: Calibration) -> str:
    """How the lens model was chosen, as the calibration recorded it (``cal.lens_choice`` without
    its "lens model: " prefix)."""
    choice = cal.lens_choice or "not recorded in this result (written before the lens choice was saved)"
    return choice[len("lens model: "):] if choice.startswith("lens model: ") else choice


def format_coefficient(v: float) -> str:
    """A lens coefficient to 1e-6 (no "-0.000000" for a held value of -3e-14)."""
    return f"{round(v, 6) + 0.0:+.6f}"


def image_size_guess(cal: Calibration) -> tuple[int, int]:
    """Without a dataset: an image twice the principal point (the usual centred principal point)."""
    return (max(2, round(2 * cal.intrinsics.cx + 1)), max(2, round(2 * cal.intrinsics.cy + 1)))
