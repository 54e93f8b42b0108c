"""Uncertainty report: one offline HTML page (tables, plots, diagnostics) per calibration.

:func:`write_report` writes ``DIR/index.html`` and the PNGs it links (relative links, inline CSS,
no JavaScript), so the folder can be mailed, archived or opened from a file share.  Sections:

1. the estimates with 1-sigma and 95 % bounds in mm, deg and px (lens coefficients included);
2. the lens: its coefficients, the displacement it makes over the image (``lens.png``) and that
   displacement's 1 sigma along the image diagonal; or one line saying the pinhole was used, and why;
3. the correlation matrix of the joint covariance (``Calibration.covariance``, order
   ``Calibration.joint_order``);
4. residuals: (du, dv) scatter with the ``pixel_sigma`` circle, per-station bars, outliers;
5. where the capture is weak: the least-determined directions of the estimate, from the
   eigen-decomposition of the information matrix in a unit-normalised parameterisation
   (1 unit = 1 deg, 1 mm or 1 px), what they mean physically, and what to add to the capture;
6. the closed form against the refinement.

matplotlib is imported inside the functions and used through ``matplotlib.figure.Figure`` with
the Agg canvas (``savefig``), never through pyplot: writing a report does not change the backend
of a notebook or a GUI that imported us.
"""

from __future__ import annotations

import html
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from .camera import project_jacobians, undistort_pixels
from .dataset import Dataset, Setup, moving_frame
from .errors import InvalidInputError
from .geometry import axis_angle_deg, log_so3, matrix_to_quat_xyzw
from .observability import (FIXED_STD, WeakDirection, correlation, explain, joint_covariance,
                            median_depth, weak_directions)
from .result import Calibration
from .unknowns import kind_of, unit_names

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

Array = NDArray[np.float64]

Z95 = 1.959964    # two-sided 95 % of a normal: value +- 1.96 sigma
K95_3D = 2.7955   # sqrt(chi2_3(0.95)): semi-axes of the 95 % ellipsoid of a 3-D Gaussian (GTSAM plot.py)
MARKER = ".fg_handeye_report"  # marks a folder this module wrote, so that it may be replaced


FIGURES = {"correlation": "correlation.png", "scatter": "residuals_scatter.png",
           "stations": "residuals_stations.png", "weak": "weak_directions.png", "coverage": "coverage.png",
           "lens": "lens.png"}

#: where the lens section states the displacement and its 1 sigma: these fractions of the way
#: from the principal point to the image corner farthest from it
LENS_FRACTIONS = (0.25, 0.5, 0.75, 1.0)


# the analysis (joint covariance, weak directions and their meaning) lives in observability.py


def capture_diagnostics(cal: Calibration, dataset: Dataset) -> list[tuple[str, str, str | None]]:
    """(quantity, value, warning or None) rows describing the capture geometry."""
    setup = Setup(dataset.setup)
    used_ids = {s.id for s in cal.stations if s.used}
    board = cal.w_T_target is not None
    st = [s for s in dataset.stations if s.id in used_ids and (s.corners is not None if board else s.uv_px is not None)]
    rows: list[tuple[str, str, str | None]] = []
    n = len(st)
    rows.append(("stations used", f"{n} of {len(dataset.stations)}",
                 "few stations: add more (uncertainty ~ 1/sqrt(n))" if n < 15 else None))
    if n < 2:
        return rows
    b_T_f = np.stack([s.base_T_flange for s in st])
    w_T_m = moving_frame(setup, b_T_f)
    _, depth = cal.project(w_T_m)
    med = float(np.median(depth))
    var = float((depth.max() - depth.min()) / med) if med > 0 else float("nan")
    rows.append(("distance camera-board origin" if board else "distance camera-point",
                 f"{1e3 * depth.min():.0f} to {1e3 * depth.max():.0f} mm "
                 f"(range {100 * var:.0f} % of the median)",
                 "little depth variation: the focal length couples with depth" if var < 0.2 else None))
    w_R_c = (w_T_m @ cal.m_T_camera)[:, :3, :3]
    axes = w_R_c[:, :, 2]
    ang = np.degrees(np.arccos(np.clip(axes @ axes.T, -1, 1)))
    rows.append(("spread of viewing directions", f"up to {ang.max():.0f} deg apart",
                 "narrow: add views from directions 30-40 deg apart" if ang.max() < 25 else None))
    rel = [np.degrees(np.linalg.norm(log_so3(w_R_c[0].T @ R))) for R in w_R_c]
    rows.append(("largest rotation from the first station", f"{max(rel):.0f} deg",
                 "small rotations: the hand-eye translation is weakly determined" if max(rel) < 20 else None))
    uv = np.concatenate([s.corners[:, 1:3] for s in st]) if board else np.stack([s.uv_px for s in st])
    w, h = dataset.image_size
    cover = float((np.ptp(uv[:, 0]) * np.ptp(uv[:, 1])) / (w * h))
    what = "the corners" if board else "the point"
    rows.append((f"image area covered by {what}", f"{100 * cover:.0f} % (bounding box)",
                 f"{what} stay near one place: the principal point and the lens are poorly determined"
                 if board and cover < 0.25 else
                 "the point stays near one place: the principal point couples with the rotation"
                 if cover < 0.25 else None))
    return rows


# ---------------------------------------------------------------------- the lens (numpy only)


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


def _rays(cal: Calibration, uv_ideal: Array) -> Array:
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
    est = _lens_estimated(cal)
    if cal.lens is None or not est.any() or cal.cov_lens is None:
        return out
    ok = np.all(np.isfinite(uv_ideal), axis=1)
    _, _, J_c = project_jacobians(_rays(cal, uv_ideal[ok]), cal.intrinsics.vector(), cal.lens)
    J = J_c[:, :, est]
    out[ok] = J @ np.asarray(cal.cov_lens) @ np.transpose(J, (0, 2, 1))
    out[~ok] = np.nan
    return out


def _lens_estimated(cal: Calibration) -> NDArray[np.bool_]:
    if cal.lens is None:
        return np.zeros(0, dtype=bool)
    if cal.lens_estimated is None:
        return np.zeros(cal.lens.model.n, dtype=bool)
    return np.asarray(cal.lens_estimated, dtype=bool)


def _far_corner(cal: Calibration, image_size: tuple[int, int]) -> Array:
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
    corner = _far_corner(cal, image_size)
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
    est = _lens_estimated(cal)
    sd = iter(cal.std_lens())
    return [(n, float(v), float(next(sd)) if e else None)
            for n, v, e in zip(cal.lens.model.COEFFICIENTS, cal.lens.coefficients, est)]


def lens_choice_text(cal: Calibration) -> str:
    """How the lens model was chosen, as the calibration recorded it (``cal.lens_choice`` without
    its "lens model: " prefix)."""
    choice = cal.lens_choice or "not recorded in this result (written before the lens choice was saved)"
    return choice[len("lens model: "):] if choice.startswith("lens model: ") else choice


# ---------------------------------------------------------------------- figures (matplotlib, Agg)


def _figure(w: float, h: float) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=110, layout="constrained")


def _fig_correlation(R: Array, names: list[str], path: Path, joint: bool) -> None:
    fig = _figure(7.2, 6.0)
    ax = fig.add_subplot()
    im = ax.imshow(np.ma.masked_invalid(R), cmap="RdBu_r", vmin=-1, vmax=1)
    ax.set_xticks(range(len(names)), names, rotation=90)
    ax.set_yticks(range(len(names)), names)
    for i in range(len(names)):
        for j in range(len(names)):
            if np.isfinite(R[i, j]) and i != j and abs(R[i, j]) >= 0.5:
                ax.text(j, i, f"{R[i, j]:.2f}".replace("0.", "."), ha="center", va="center", fontsize=6,
                        color="white" if abs(R[i, j]) > 0.8 else "black")
    for k in _block_starts(tuple(names)):
        ax.axhline(k - 0.5, color="k", lw=0.8)
        ax.axvline(k - 0.5, color="k", lw=0.8)
    ax.set_title("correlation of the estimates" + ("" if joint else " (blocks only: no joint covariance)"))
    fig.colorbar(im, ax=ax, shrink=0.8, label="correlation")
    fig.savefig(path)


def _block_starts(order: tuple[str, ...]) -> list[int]:
    """Indices where a new unknown (hand-eye, intrinsics, lens, point) starts in ``order``."""
    group = ["hand_eye" if kind_of(n) in ("rotation", "translation") else kind_of(n) for n in order]
    return [k for k in range(1, len(group)) if group[k] != group[k - 1]]


def _fig_scatter(res: Array, outlier: NDArray[np.bool_], sigma: float, path: Path) -> None:
    fig = _figure(5.2, 5.0)
    ax = fig.add_subplot()
    ok = ~outlier
    ax.scatter(res[ok, 0], res[ok, 1], s=18, color="#1f77b4", label="station")
    if outlier.any():
        ax.scatter(res[outlier, 0], res[outlier, 1], s=60, marker="x", color="#d62728", label="outlier")
    t = np.linspace(0, 2 * np.pi, 200)
    if math.isfinite(sigma):
        for k, ls in ((1, "-"), (3, ":")):
            ax.plot(k * sigma * np.cos(t), k * sigma * np.sin(t), ls, color="0.4", lw=1,
                    label=f"{k} x pixel_sigma ({k * sigma:.2f} px)")
    lim = max(float(np.nanmax(np.abs(res))) if res.size else 0.0, 3 * sigma if math.isfinite(sigma) else 0) * 1.15
    lim = lim if lim > 0 else 1.0
    ax.set_xlim(-lim, lim)
    ax.set_ylim(lim, -lim)  # v down, as in the image
    ax.set_aspect("equal")
    ax.axhline(0, color="0.85", lw=0.8, zorder=0)
    ax.axvline(0, color="0.85", lw=0.8, zorder=0)
    ax.set_xlabel("du = observed - reprojected [px]")
    ax.set_ylabel("dv [px] (down)")
    ax.set_title("residuals at the final estimate")
    ax.legend(fontsize=7, loc="upper right")
    fig.savefig(path)


def _fig_stations(ids: list[str], norm: Array, status: list[str], sigma: float, path: Path) -> None:
    fig = _figure(min(max(6.0, 0.22 * len(ids) + 1.5), 12.0), 3.4)
    ax = fig.add_subplot()
    colors = {"used": "#1f77b4", "outlier": "#d62728", "skipped": "#bbbbbb"}
    x = np.arange(len(ids))
    h = np.where(np.isfinite(norm), norm, 0.0)
    ax.bar(x, h, color=[colors[s] for s in status])
    top = max(float(np.nanmax(norm)) if np.isfinite(norm).any() else 0.0, 1e-9)
    for k, s in enumerate(status):
        if s == "skipped":
            if len(ids) <= 60:
                ax.text(k, 0.02 * top, "skipped", rotation=90, ha="center", va="bottom", fontsize=7, color="0.3")
        elif s == "outlier":
            ax.text(k, h[k], "outlier", rotation=90, ha="center", va="bottom", fontsize=7, color="#d62728")
    if math.isfinite(sigma):
        ax.axhline(sigma * math.sqrt(2), ls="--", color="0.4", lw=1, label="pixel_sigma x sqrt(2): expected RMS")
        ax.axhline(3 * sigma * math.sqrt(2), ls=":", color="0.4", lw=1, label="3 x that")
        ax.legend(fontsize=7, loc="upper right")
    step = max(1, math.ceil(len(ids) / 50))  # at most ~50 readable station labels
    ax.set_xticks(x[::step], ids[::step], rotation=90, fontsize=7)
    ax.set_ylabel("|residual| [px]")
    ax.set_title("residual per station (blue used, red outlier, grey skipped)")
    fig.savefig(path)


def _fig_weak(dirs: list[WeakDirection], order: tuple[str, ...], path: Path) -> None:
    fig = _figure(7.2, 0.6 + 1.5 * len(dirs))
    names = list(order)
    colours = {"rotation": "#9467bd", "translation": "#9467bd", "pixel": "#2ca02c", "coefficient": "#d62728",
               "position": "#ff7f0e"}
    for k, d in enumerate(dirs):
        ax = fig.add_subplot(len(dirs), 1, k + 1)
        ax.bar(range(len(names)), d.vector, color=[colours[kind_of(n)] for n in names])
        ax.axhline(0, color="k", lw=0.6)
        ax.set_ylim(-1, 1)
        ax.set_xticks(range(len(names)), names, fontsize=7)
        ax.set_ylabel(f"#{k + 1}")
        ax.set_title(f"weak direction #{k + 1}: 1 sigma = {d.sigma:.3g} px-equivalent", fontsize=9)
    fig.suptitle("least-determined directions (components in px-equivalent units)", fontsize=10)
    fig.savefig(path)


def _fig_coverage(uv: Array, status: list[str], size: tuple[int, int], path: Path, what: str = "the point") -> None:
    w, h = size
    fig = _figure(6.0, 6.0 * h / w + 0.8)
    ax = fig.add_subplot()
    colors = {"used": "#1f77b4", "outlier": "#d62728", "skipped": "#bbbbbb"}
    dot = 16 if len(uv) <= 200 else 3
    for s in ("used", "outlier", "skipped"):
        m = np.array([x == s for x in status], dtype=bool) & np.all(np.isfinite(uv), axis=1)
        if m.any():
            ax.scatter(uv[m, 0], uv[m, 1], s=dot if s == "used" else 3 * dot, color=colors[s], label=s,
                       marker="x" if s == "outlier" else "o")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_title(f"where {what} {'were' if what.endswith('s') else 'was'} seen ({w} x {h} image)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.savefig(path)


def observed_pixels(cal: Calibration, dataset: Dataset) -> tuple[Array, list[str]]:
    """Every observed pixel of the dataset, (n, 2), and its status (used / outlier / skipped): a
    station's pixel for one fixed point; for a board every corner found, its station's status, or
    outlier where the calibration rejected that corner."""
    by_id = {s.id: s for s in dataset.stations}
    status = {s.id: "outlier" if s.outlier else ("used" if s.used else "skipped") for s in cal.stations}
    uv: list[Array] = []
    out: list[str] = []
    for r in cal.stations:
        st = by_id.get(r.id)
        if st is None:
            continue
        if cal.w_T_target is None:
            uv.append(np.asarray(st.uv_px if st.uv_px is not None else [np.nan, np.nan], float).reshape(1, 2))
            out.append(status[r.id])
        elif st.corners is not None and len(st.corners):
            uv.append(np.asarray(st.corners[:, 1:3], float))
            rejected = set(r.rejected_corners)
            out += ["outlier" if int(k) in rejected else status[r.id] for k in st.corners[:, 0]]
    return (np.concatenate(uv) if uv else np.zeros((0, 2))), out


def _nice_at_least(x: float) -> float:
    """The smallest 1-2-5 number >= x."""
    e = 10.0 ** math.floor(math.log10(x))
    return next(m * e for m in (1.0, 2.0, 5.0, 10.0) if m * e >= x * (1 - 1e-12))


def arrow_magnification(longest_px: float, spacing_px: float) -> float:
    """How much to magnify displacement arrows drawn at a grid of ``spacing_px``: 1 (true size)
    when the longest is at least a quarter of the spacing, else the 1-2-5 factor that brings it
    there."""
    if not (longest_px > 0) or longest_px >= 0.25 * spacing_px:
        return 1.0
    return _nice_at_least(0.25 * spacing_px / longest_px)


def _fig_lens(cal: Calibration, uv: Array, status: list[str], size: tuple[int, int], path: Path) -> None:
    """The lens' displacement over the image (colour = |displacement|, contours, arrows from the
    pinhole pixel to the image pixel), the observed pixels on it, and |displacement| +- 1 sigma
    along the diagonal."""
    from matplotlib.colors import PowerNorm

    assert cal.lens is not None
    w, h = size
    fig = _figure(11.0, max(3.8, 5.6 * h / w + 1.2))
    gs = fig.add_gridspec(1, 2, width_ratios=[1.6, 1.0])
    ax = fig.add_subplot(gs[0, 0])
    # |displacement| on a dense grid of image pixels
    nx = 120
    ny = max(2, round(nx * h / w))
    gu, gv = np.meshgrid(np.linspace(-0.5, w - 0.5, nx), np.linspace(-0.5, h - 0.5, ny))
    _, d = lens_displacement(cal, np.c_[gu.ravel(), gv.ravel()])
    mag = np.hypot(d[:, 0], d[:, 1]).reshape(gu.shape)
    finite = np.isfinite(mag)
    top = float(np.nanmax(mag)) if finite.any() else 0.0
    # square-root colour scale and 1-2-5 contours: the centre's sub-pixel to few-pixel structure
    # stays visible beside corners that move by hundreds of px
    im = ax.imshow(np.ma.masked_invalid(mag), extent=(-0.5, w - 0.5, h - 0.5, -0.5), origin="upper",
                   cmap="YlOrRd", norm=PowerNorm(0.5, vmin=0.0, vmax=max(top, 1e-9)), interpolation="bilinear")
    if top > 0:
        series = [m * 10.0 ** e for e in range(-2, 5) for m in (1, 2, 5)]
        levels = [x for x in series if 0.01 * top < x < top][-8:]
        if levels:
            cs = ax.contour(gu, gv, np.ma.masked_invalid(mag), levels=levels, colors="0.15", linewidths=0.6, alpha=0.8)
            ax.clabel(cs, fmt=lambda x: f"{x:g} px", fontsize=7)
    fig.colorbar(im, ax=ax, shrink=0.85, label="|displacement| [px]", pad=0.01)
    # arrows on a coarse grid: tail at the pinhole pixel, tip at the image pixel
    mx = 15
    my = max(2, round(mx * h / w))
    step = w / mx
    au, av = np.meshgrid((np.arange(mx) + 0.5) * w / mx - 0.5, (np.arange(my) + 0.5) * h / my - 0.5)
    _, da = lens_displacement(cal, np.c_[au.ravel(), av.ravel()])
    amax = float(np.nanmax(np.hypot(da[:, 0], da[:, 1]))) if np.isfinite(da).any() else 0.0
    mag_x = arrow_magnification(amax, step)
    ok = np.all(np.isfinite(da), axis=1)
    ax.quiver(au.ravel()[ok], av.ravel()[ok], da[ok, 0], da[ok, 1], angles="xy", scale_units="xy",
              scale=1.0 / mag_x, pivot="tip", color="black", width=0.0025, headwidth=4)
    # the observed pixels
    used = np.array([s == "used" for s in status], dtype=bool) & np.all(np.isfinite(uv), axis=1)
    outl = np.array([s == "outlier" for s in status], dtype=bool) & np.all(np.isfinite(uv), axis=1)
    if used.any():
        many = used.sum() > 200       # a board's corners: small dots, no edge
        ax.scatter(uv[used, 0], uv[used, 1], s=3 if many else 16, facecolor="#1f77b4",
                   edgecolor="none" if many else "white", linewidth=0.6,
                   label="observed pixel (used station)", zorder=3)
    if outl.any():
        ax.scatter(uv[outl, 0], uv[outl, 1], s=60, marker="X", facecolor="#e31ad1", edgecolor="black",
                   linewidth=0.6, label="outlier", zorder=3)
    pts = lens_diagonal(cal, size)
    ax.plot([cal.intrinsics.cx, _far_corner(cal, size)[0]], [cal.intrinsics.cy, _far_corner(cal, size)[1]],
            ls=":", color="0.3", lw=1.0)
    ax.plot([cal.intrinsics.cx], [cal.intrinsics.cy], "+", color="black", ms=10, mew=1.5, label="principal point")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    arrows = "arrows true size" if mag_x == 1.0 else f"arrows x{mag_x:g}"
    if not finite.all():
        ax.text(0.01, 0.01, "white: no image of the lens (beyond its monotonic radius)", transform=ax.transAxes,
                fontsize=7, va="bottom", ha="left", bbox=dict(facecolor="white", edgecolor="0.6", lw=0.5))
    ax.set_title(f"{cal.lens.name}: image pixel - pinhole pixel ({arrows})", fontsize=9)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3, frameon=False)
    # |displacement| +- 1 sigma along the diagonal
    ax2 = fig.add_subplot(gs[0, 1])
    pp = np.array([cal.intrinsics.cx, cal.intrinsics.cy])
    corner = _far_corner(cal, size)
    t = np.linspace(0.0, 1.0, 60)
    line = pp + t[:, None] * (corner - pp)
    ideal, dl = lens_displacement(cal, line)
    cov = lens_displacement_cov(cal, ideal)
    r = np.hypot(*(line - pp).T)
    n = np.hypot(dl[:, 0], dl[:, 1])
    u = np.where(n[:, None] > 0, dl / np.where(n > 0, n, 1.0)[:, None], np.array([1.0, 0.0]))
    sig = np.sqrt(np.clip(np.einsum("ni,nij,nj->n", u, cov, u), 0, None))
    ax2.plot(r, n, color="#1f77b4", label="|displacement|")
    if np.nanmax(sig, initial=0.0) > 0:
        ax2.fill_between(r, n - sig, n + sig, color="#1f77b4", alpha=0.25, lw=0,
                         label="+- 1 sigma (lens coefficients)")
    for p in pts:
        ax2.errorbar([p.radius_px], [float(np.hypot(*p.displacement_px))], yerr=[p.sigma_along_px],
                     fmt="o", color="#1f77b4", ms=4, capsize=3)
    seen = used | outl
    if seen.any():
        r_seen = float(np.max(np.hypot(*(uv[seen] - pp).T)))
        ax2.axvline(r_seen, ls="--", color="0.4", lw=1,
                    label=f"farthest observation ({r_seen:.0f} px)")
    ax2.axhline(0, color="0.6", lw=0.6)
    ax2.set_xlabel("distance from the principal point [px]")
    ax2.set_ylabel("|displacement| [px]")
    ax2.set_title(f"along the diagonal to the corner ({corner[0]:.0f}, {corner[1]:.0f})", fontsize=9)
    ax2.legend(fontsize=7, loc="upper left")
    choice = lens_choice_text(cal)
    fig.suptitle(choice if len(choice) <= 110 else choice[:107] + "...", fontsize=9)
    fig.savefig(path)


# ---------------------------------------------------------------------- HTML


def _esc(x: object) -> str:
    return html.escape(str(x))


def _table(header: list[str], rows: list[list[str]], cls: str = "") -> str:
    out = [f'<table class="{cls}"><thead><tr>' + "".join(f"<th>{_esc(h)}</th>" for h in header) + "</tr></thead><tbody>"]
    for r in rows:
        out.append("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def _bounds(v: float, s: float, fmt: str, fixed: bool = False) -> list[str]:
    if fixed or not math.isfinite(s) or s <= 0:
        return [fmt.format(v), "fixed", "fixed"]
    return [fmt.format(v), fmt.format(s), f"[{fmt.format(v - Z95 * s)}, {fmt.format(v + Z95 * s)}]"]


def estimate_rows(cal: Calibration) -> list[list[str]]:
    """The estimates table: quantity, unit, value, 1 sigma, 95 % interval."""
    setup = Setup(cal.setup)
    parent, child = setup.hand_eye_frame.split("_T_")
    T = cal.m_T_camera
    R = T[:3, :3]
    rows = []
    Ct = R @ cal.cov_m_T_camera[3:, 3:] @ R.T
    for k, ax in enumerate("xyz"):
        rows.append([f"hand-eye translation {ax} (in {parent})", "mm",
                     *_bounds(1e3 * T[k, 3], 1e3 * math.sqrt(max(Ct[k, k], 0)), "{:.2f}")])
    half = K95_3D * 1e3 * np.sqrt(np.clip(np.linalg.eigvalsh(Ct), 0, None))
    rows.append(["hand-eye translation 95 % ellipsoid semi-axes", "mm",
                 " / ".join(f"{x:.2f}" for x in half), "", ""])
    rows += _rotation_rows("hand-eye", f"{parent}_R_{child}", R, cal.std_rotation_deg(), "camera")
    sK = np.sqrt(np.clip(np.diag(cal.cov_intrinsics), 0, None))
    fixed = sK <= FIXED_STD
    for name, v, s, f in zip(("fx", "fy", "skew", "cx", "cy"), cal.intrinsics.vector(), sK, fixed):
        rows.append([f"intrinsics {name}", "px", *_bounds(float(v), float(s), "{:.2f}", bool(f))])
    for name, v, s in lens_rows(cal):
        rows.append([f"lens {name} ({cal.lens.name})", "-", *_coefficient_cells(v, s)])
    if cal.w_T_target is not None:
        rows += _board_rows(cal)
    else:
        sp = np.sqrt(np.clip(np.diag(cal.cov_w_p_point), 0, None))
        for k, ax in enumerate("xyz"):
            rows.append([f"point {ax} (in {setup.point_frame})", "mm",
                         *_bounds(1e3 * cal.w_p_point[k], 1e3 * sp[k], "{:.2f}")])
        half = K95_3D * 1e3 * np.sqrt(np.clip(np.linalg.eigvalsh(cal.cov_w_p_point), 0, None))
        rows.append(["point 95 % ellipsoid semi-axes", "mm", " / ".join(f"{x:.3f}" for x in half), "", ""])
    return [[_esc(r[0]), _esc(r[1]), r[2], _esc(r[3]), _esc(r[4])] for r in rows]


def _rotation_rows(what: str, name: str, R: Array, sd_deg: Array, axes: str) -> list[list[str]]:
    """A rotation's rows: axis-angle and quaternion, then its 1 sigma about each of the ``axes``
    frame's axes (the tangent) with the 95 % half-width."""
    axis, angle = axis_angle_deg(R)
    q = matrix_to_quat_xyzw(R)
    rows = [[f"{what} rotation {name}", "deg",
             f"{angle:.3f} about [{axis[0]:+.4f}, {axis[1]:+.4f}, {axis[2]:+.4f}]<br>"
             f"<small>quaternion_xyzw [{', '.join(f'{v:+.6f}' for v in q)}]</small>", "", ""]]
    for k, ax in enumerate("xyz"):
        rows.append([f"{what} rotation error about the {axes} {ax} axis", "deg", "(tangent)",
                     f"{sd_deg[k]:.3f}", f"+-{Z95 * sd_deg[k]:.3f}"])
    return rows


def _board_rows(cal: Calibration) -> list[list[str]]:
    """A board's pose rows (the result's ``target``): translation in the parent frame, rotation."""
    frame = str(cal.target_frame)
    parent = frame.split("_T_")[0]
    T = np.asarray(cal.w_T_target)
    st = cal.std_target_translation_mm()
    rows = [[f"board translation {ax} ({frame}, in {parent})", "mm", *_bounds(1e3 * T[k, 3], st[k], "{:.2f}")]
            for k, ax in enumerate("xyz")]
    sd = np.degrees(np.sqrt(np.clip(np.diag(np.asarray(cal.cov_w_T_target))[:3], 0, None)))
    return rows + _rotation_rows("board", f"{parent}_R_target", T[:3, :3], sd, "target")


def closed_form_rows(cal: Calibration) -> list[list[str]]:
    """Refined minus closed form, in mm / deg / px and in units of the reported sigma."""
    ini = cal.initial
    setup = Setup(cal.setup)
    R = cal.m_T_camera[:3, :3]
    Ct = R @ cal.cov_m_T_camera[3:, 3:] @ R.T
    rows = []

    def row(name: str, unit: str, a: float, b: float, s: float, fmt: str = "{:.2f}") -> list[str]:
        d = a - b
        z = f"{d / s:+.1f}" if s > FIXED_STD and math.isfinite(s) else "-"
        return [_esc(name), unit, fmt.format(b), fmt.format(a), f"{fmt.format(d)}", z]

    for k, ax in enumerate("xyz"):
        rows.append(row(f"hand-eye translation {ax}", "mm", 1e3 * cal.m_T_camera[k, 3], 1e3 * ini.m_T_camera[k, 3],
                        1e3 * math.sqrt(max(Ct[k, k], 0))))
    dt = 1e3 * np.linalg.norm(cal.m_T_camera[:3, 3] - ini.m_T_camera[:3, 3])
    rows.append([_esc("hand-eye translation |difference|"), "mm", "", "", f"{dt:.2f}", ""])
    w = log_so3(ini.m_T_camera[:3, :3].T @ R)   # closed form -> refined, about the camera axes
    sd = cal.std_rotation_deg()
    for k, ax in enumerate("xyz"):
        rows.append([_esc(f"hand-eye rotation about camera {ax}"), "deg", "", "", f"{math.degrees(w[k]):+.3f}",
                     f"{math.degrees(w[k]) / sd[k]:+.1f}" if sd[k] > 0 else "-"])
    rows.append([_esc("hand-eye rotation angle between them"), "deg", "", "", f"{math.degrees(np.linalg.norm(w)):.3f}", ""])
    sK = np.sqrt(np.clip(np.diag(cal.cov_intrinsics), 0, None))
    for name, a, b, s in zip(("fx", "fy", "skew", "cx", "cy"), cal.intrinsics.vector(), ini.intrinsics.vector(), sK):
        rows.append(row(name, "px", float(a), float(b), float(s)))
    sp = np.sqrt(np.clip(np.diag(cal.cov_w_p_point), 0, None))
    what = "board origin" if cal.w_T_target is not None else "point"
    for k, ax in enumerate("xyz"):
        rows.append(row(f"{what} {ax} (in {setup.point_frame})", "mm", 1e3 * cal.w_p_point[k], 1e3 * ini.w_p_point[k],
                        1e3 * sp[k]))
    return rows


_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif; margin: 2em auto;
       max-width: 1100px; padding: 0 1em; color: #222; line-height: 1.4; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; } h2 { margin-top: 1.6em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.92em; }
th, td { border: 1px solid #ddd; padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: #f3f3f3; } td.num, table.num td:nth-child(n+3) { font-variant-numeric: tabular-nums; }
pre { background: #f7f7f7; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
img { max-width: 100%; height: auto; border: 1px solid #eee; margin: 0.4em 0; }
.warn { color: #a33; } .muted { color: #777; font-size: 0.9em; }
.weak { border-left: 4px solid #9467bd; padding: 0.2em 0.8em; margin: 0.8em 0; background: #faf8fd; }
.row { display: flex; flex-wrap: wrap; gap: 1em; align-items: flex-start; }
.row img { max-width: calc(50% - 1em); }
"""


def _img(key: str, alt: str) -> str:
    return f'<img src="{FIGURES[key]}" alt="{_esc(alt)}">'


def render_lens(cal: Calibration, dataset: Dataset | None, figures: set[str]) -> str:
    """The page's "Lens" section: the coefficients, the displacement figure and its 1 sigma at a
    few radii; for a pinhole calibration one line saying so and why."""
    if cal.lens is None:
        return ("<h2>Lens</h2><p>The ideal pinhole was used (no lens distortion); how it was chosen: "
                f"{_esc(lens_choice_text(cal))}.</p>")
    choice = lens_choice_text(cal)
    parts = ["<h2>Lens</h2>",
             f"<p>Lens model <b>{_esc(cal.lens.name)}</b>; how it was chosen: {_esc(choice)}.</p>"]
    rows = [[_esc(n), *_coefficient_cells(v, s)] for n, v, s in lens_rows(cal)]
    parts.append(_table(["coefficient", "value", "1 sigma", "95 % interval"], rows, "num"))
    parts.append("<p class='muted'>Coefficients are unitless, in OpenCV's order and convention "
                 "(normalised image coordinates); <i>held</i>: not estimated, kept at the value shown.</p>")
    if "lens" in figures:
        parts.append(_img("lens", f"displacement of the {cal.lens.name} lens over the image"))
        where = ("the observed pixels of the stations are on it (blue: used, magenta cross: outlier)"
                 if dataset is not None else "no dataset was given, so the observed pixels are not shown")
        parts.append("<p class='muted'>Left: the displacement <i>image pixel &minus; pinhole pixel</i> the "
                     "estimated lens makes at every pixel of the image (colour and contours: its length in px; "
                     "arrows: from where the ideal pinhole with the same K would put the ray to where the lens "
                     f"puts it); {where}. Right: its length along the diagonal from the principal point to the "
                     "farthest image corner, with the 1 sigma band from the lens coefficients' covariance "
                     "(K held at its estimate).</p>")
    size = dataset.image_size if dataset is not None else _image_size_guess(cal)
    pts = lens_diagonal(cal, size)
    if pts:
        est = bool(_lens_estimated(cal).any()) and cal.cov_lens is not None
        # the worst direction differs from the displacement's own only for a lens with tangential terms
        worst = est and any(p.sigma_max_px > 1.1 * p.sigma_along_px + 1e-3 for p in pts)
        rows = [[f"{p.radius_px:.0f}", f"({p.uv_px[0]:.0f}, {p.uv_px[1]:.0f})",
                 f"[{p.displacement_px[0]:+.2f}, {p.displacement_px[1]:+.2f}]",
                 f"{np.hypot(*p.displacement_px):.2f}", f"{p.sigma_along_px:.2f}" if est else "held"]
                + ([f"{p.sigma_max_px:.2f}"] if worst else []) for p in pts]
        parts.append(_table(["distance from the principal point [px]", "image pixel [px]", "displacement [px]",
                             "|displacement| [px]", "1 sigma of |displacement| [px]"]
                            + (["1 sigma, worst direction [px]"] if worst else []), rows, "num"))
        note = "" if dataset is not None else (f" No dataset was given: the image size is taken as "
                                               f"{size[0]} x {size[1]} (twice the principal point).")
        parts.append("<p class='muted'>The displacement of the image pixel at that distance from the principal "
                     "point, and its 1 sigma propagated from the covariance of the estimated coefficients through "
                     "the lens Jacobian of the projection (first order). The sigma holds for this model with its "
                     "held coefficients at the values shown: it says nothing of a coefficient the model leaves "
                     "out. Beyond the farthest observed pixel the lens is extrapolated."
                     + _esc(note) + "</p>")
    else:
        parts.append("<p class='warn'>No pixel on the image diagonal is an image of this lens (beyond its "
                     "monotonic radius).</p>")
    return "\n".join(parts)


def format_coefficient(v: float) -> str:
    """A lens coefficient to 1e-6 (no "-0.000000" for a held value of -3e-14)."""
    return f"{round(v, 6) + 0.0:+.6f}"


def _coefficient_cells(v: float, s: float | None) -> list[str]:
    """value, 1 sigma, 95 % interval of a lens coefficient; "held" where it was not estimated."""
    if s is None:
        return [format_coefficient(v), "held", "held"]
    return [format_coefficient(v), format_coefficient(s).lstrip("+"),
            f"[{format_coefficient(v - Z95 * s)}, {format_coefficient(v + Z95 * s)}]"]


def _image_size_guess(cal: Calibration) -> tuple[int, int]:
    """Without a dataset: an image twice the principal point (the usual centred principal point)."""
    return (max(2, round(2 * cal.intrinsics.cx + 1)), max(2, round(2 * cal.intrinsics.cy + 1)))


def render_html(cal: Calibration, dataset: Dataset | None, figures: set[str],
                dirs: list[WeakDirection] | None = None) -> str:
    """The page (figures named in ``figures`` are linked)."""
    depth = median_depth(cal, dataset)
    if dirs is None:
        dirs = weak_directions(cal, depth_m=depth)
    setup = Setup(cal.setup)
    C, joint = joint_covariance(cal)
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             '<meta name="viewport" content="width=device-width, initial-scale=1">',
             f"<title>fg-handeye uncertainty report ({_esc(setup.value)})</title>",
             f"<style>{_CSS}</style></head><body>"]
    src = f" of {_esc(cal.dataset)}" if cal.dataset else ""
    parts.append(f"<h1>fg-handeye uncertainty report</h1><p class='muted'>Calibration{src}, {_esc(setup.value)}: "
                 f"unknown {_esc(setup.hand_eye_frame)}, "
                 + (f"the board pose {_esc(cal.target_frame)}. " if cal.target_frame else
                    f"the point in {_esc(setup.point_frame)}. ")
                 + f"{cal.n_used} stations used; residual RMS {cal.rms_px:.3f} px; pixel_sigma "
                 f"{cal.pixel_sigma:.3f} px ({'estimated from the residuals' if cal.pixel_sigma_estimated else 'given by the dataset'}).</p>")
    parts.append("<h2>Summary</h2><pre>" + _esc(cal.summary()) + "</pre>")

    parts.append("<h2>Estimates</h2>")
    parts.append("<p class='muted'>1 sigma from the factor graph's marginal covariance (tangent space at the estimate, "
                 "right perturbation); 95 % intervals are value &plusmn; 1.96 sigma per parameter; the 95 % ellipsoid "
                 "semi-axes use k = 2.7955 (chi-square, 3 dof). Translations are in the frame the result file "
                 "writes them in; rotation errors are about the camera's own axes.</p>")
    parts.append(_table(["quantity", "unit", "estimate", "1 sigma", "95 % interval"], estimate_rows(cal), "num"))

    parts.append(render_lens(cal, dataset, figures))

    parts.append("<h2>Correlations</h2>")
    if "correlation" in figures:
        parts.append(_img("correlation", "correlation matrix heat map"))
    Rc = correlation(C)
    pairs = []
    order = tuple(cal.joint_order)
    for i in range(len(order)):
        for j in range(i + 1, len(order)):
            if np.isfinite(Rc[i, j]) and abs(Rc[i, j]) >= 0.8:
                pairs.append((abs(Rc[i, j]), order[i], order[j], Rc[i, j]))
    pairs.sort(reverse=True)
    if pairs:
        parts.append("<p>Strongly correlated pairs (|r| &ge; 0.8): " + ", ".join(
            f"<b>{a}&ndash;{b}</b> {r:+.2f}" for _, a, b, r in pairs[:8]) + ".</p>")
    if not joint:
        parts.append("<p class='warn'>This result has no joint covariance: the blocks between hand-eye, "
                     "intrinsics and point are shown as zero.</p>")
    lens_names = [n for n in order if kind_of(n) == "coefficient"]
    parts.append("<p class='muted'>Order: rx ry rz tx ty tz (hand-eye tangent: rotation about / translation "
                 "along the camera axes), fx fy skew cx cy"
                 + (f", {_esc(' '.join(lens_names))} (the lens)" if lens_names else "")
                 + (", trx try trz ttx tty ttz (the board pose: rotation about / translation along the target's "
                    "axes)" if cal.target_frame else ", px py pz (the point)")
                 + ". Parameters held fixed are blank.</p>")

    parts.append("<h2>Residuals</h2><div class='row'>")
    for key, alt in (("scatter", "residual scatter"), ("coverage", "image coverage")):
        if key in figures:
            parts.append(_img(key, alt))
    parts.append("</div>")
    if cal.target_frame:
        parts.append("<p class='muted'>A board station's residual is the RMS over its corners (per coordinate) "
                     "at the final estimate; the image shows every corner found, the corners rejected as outliers "
                     "marked.</p>")
    if "stations" in figures:
        parts.append(_img("stations", "residual per station"))
    flagged = [s for s in cal.stations if s.outlier or not s.used]
    if flagged:
        parts.append(_table(["station", "status", "note"], [
            [_esc(s.id), "outlier" if s.outlier else "skipped", _esc(s.note or "")] for s in flagged]))
    else:
        parts.append("<p>No station was skipped or rejected.</p>")
    corners = [s for s in cal.stations if s.rejected_corners]
    if corners:
        parts.append("<p>Corners rejected as outliers (the station kept): " + "; ".join(
            f"{_esc(s.id)}: {', '.join(str(k) for k in s.rejected_corners)}" for s in corners) + ".</p>")

    parts.append("<h2>Where the capture is weak</h2>")
    where = (f"the median camera-point distance, {1e3 * depth:.0f} mm" if depth else
             "an assumed distance of 500 mm (no dataset given)")
    parts.append("<p class='muted'>The least-determined directions of the estimate: eigenvectors of the "
                 "information matrix (inverse joint covariance) with the smallest eigenvalues, in a "
                 "unit-normalised parameterisation where one unit of every parameter moves the point by about "
                 "one pixel in the image: rotations in units of 1/f rad (f the focal length, "
                 f"{math.degrees(2 / (abs(cal.intrinsics.fx) + abs(cal.intrinsics.fy))):.3f} deg here), translations "
                 f"in units of depth/f (at {where}), intrinsics in px. A direction mixes parameters that the data "
                 "cannot tell apart; moving the estimate along it changes the reprojections least.</p>")
    if "weak" in figures:
        parts.append(_img("weak", "components of the weakest directions"))
    for k, d in enumerate(dirs):
        comp = ", ".join(f"{n} {c:+.2f}" for n, c in d.dominant)
        moves = ", ".join(f"{n} {m:+.3g} {unit_names((n,))[0]}" for n, m in d.moves)
        parts.append(f"<div class='weak'><p><b>#{k + 1}</b> 1 sigma = {d.sigma:.3g} px-equivalent "
                     f"(dominant components: {_esc(comp)}; one sigma along it moves {_esc(moves)} together).</p>"
                     f"<p>{_esc(d.meaning[0].upper() + d.meaning[1:])}.</p><p>To fix it:</p><ul>"
                     + "".join(f"<li>{_esc(a)}</li>" for a in d.advice) + "</ul></div>")
    if dataset is not None:
        parts.append("<h3>Capture geometry</h3>")
        parts.append(_table(["quantity", "value", "comment"], [
            [_esc(a), _esc(b), f"<span class='warn'>{_esc(c)}</span>" if c else "ok"]
            for a, b, c in capture_diagnostics(cal, dataset)]))

    parts.append("<h2>Closed form against the refinement</h2>")
    if any(n.startswith("start: free motions") for n in cal.notes):   # free_start.py
        parts.append("<p class='muted'>This capture has no pure translations: the free-motion start (a global search "
                     "over the hand-eye rotation with the known camera, free_start.py) takes the closed form's place "
                     "in the columns below; the last column is the difference in units of the refined estimate's "
                     "1 sigma.</p>")
    else:
        parts.append("<p class='muted'>The closed form (METHOD.md steps 1-2) starts the refinement; the last column "
                     "is the difference in units of the refined estimate's 1 sigma.</p>")
    if cal.lens is not None and "--distortion" in (cal.lens_choice or ""):  # a lens the dataset did not give
        parts.append("<p class='muted'>The closed form has no lens: it is a pinhole fit of the pixels as observed, "
                     f"so these differences include what the {_esc(cal.lens.name)} lens estimated in the refinement "
                     "accounts for.</p>")
    parts.append(_table(["quantity", "unit", "closed form", "refined", "refined - closed form", "in sigma"],
                        closed_form_rows(cal), "num"))
    if cal.errors:
        parts.append(f"<p>Levenberg-Marquardt: {len(cal.errors) - 1} iterations, graph error "
                     + " &rarr; ".join(f"{e:.4g}" for e in cal.errors) + ".</p>")
    if cal.notes:
        parts.append("<h2>Notes</h2><ul>" + "".join(f"<li>{_esc(n)}</li>" for n in cal.notes) + "</ul>")
    parts.append("<p class='muted'>Written by fg_handeye.report.</p></body></html>")
    return "\n".join(parts)


def _write_figures(cal: Calibration, dataset: Dataset | None, out: Path, dirs: list[WeakDirection]) -> set[str]:
    made = set()
    C, joint = joint_covariance(cal)
    _fig_correlation(correlation(C), list(cal.joint_order), out / FIGURES["correlation"], joint)
    made.add("correlation")
    ids = [s.id for s in cal.stations]
    status = ["outlier" if s.outlier else ("used" if s.used else "skipped") for s in cal.stations]
    res = np.array([s.residual_px if s.residual_px is not None else [np.nan, np.nan] for s in cal.stations],
                   dtype=np.float64).reshape(-1, 2)
    have = np.all(np.isfinite(res), axis=1) & np.array([st != "skipped" for st in status], dtype=bool)
    if have.any():
        outl = np.array([st == "outlier" for st in status], dtype=bool)
        if cal.w_T_target is None:    # a board station's residual is an RMS over corners, not a vector
            _fig_scatter(res[have], outl[have], cal.pixel_sigma, out / FIGURES["scatter"])
            made.add("scatter")
        norm = np.where(have, np.hypot(res[:, 0], res[:, 1]), np.nan)
        _fig_stations(ids, norm, status, cal.pixel_sigma, out / FIGURES["stations"])
        made.add("stations")
    _fig_weak(dirs, tuple(cal.joint_order), out / FIGURES["weak"])
    made.add("weak")
    uv = np.full((len(ids), 2), np.nan)
    if dataset is not None:
        uv, status = observed_pixels(cal, dataset)
        _fig_coverage(uv, status, dataset.image_size, out / FIGURES["coverage"],
                      "the corners" if cal.w_T_target is not None else "the point")
        made.add("coverage")
    if cal.lens is not None:
        size = dataset.image_size if dataset is not None else _image_size_guess(cal)
        _fig_lens(cal, uv, status, size, out / FIGURES["lens"])
        made.add("lens")
    return made


def write_report(cal: Calibration, out_dir: str | os.PathLike, dataset: Dataset | None = None) -> Path:
    """Write the uncertainty report ``out_dir/index.html`` and its PNGs; return the HTML path.

    The folder is built next to ``out_dir`` under a temporary name and then moved into place, so a
    reader never sees half a report.  An existing ``out_dir`` is replaced only if it is empty or
    was written by this function (it holds a ``.fg_handeye_report`` marker).

    Parameters
    ----------
    cal : Calibration
        The calibration (``calibrate(...)`` or ``load_result(...)``).
    out_dir : path
        The report folder; its parent must exist.
    dataset : Dataset, optional
        The calibrated dataset: adds the capture geometry (depths, viewing directions, image
        coverage) to the diagnostics.

    Raises
    ------
    InvalidInputError
        The parent folder does not exist, or ``out_dir`` is a file or a folder of something else.
    """
    out = Path(out_dir)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise InvalidInputError(f"{out}: cannot write the report: folder {parent} does not exist")
    if out.exists():
        if not out.is_dir():
            raise InvalidInputError(f"{out}: exists and is not a folder")
        if any(out.iterdir()) and not (out / MARKER).exists():
            raise InvalidInputError(f"{out}: folder exists and is not a report written by fg-handeye; "
                                    f"give a new or empty folder")
    if dataset is not None and Setup(dataset.setup) is not Setup(cal.setup):
        raise InvalidInputError(f"{dataset.name}: the dataset is {dataset.setup.value} but the calibration is "
                                f"{Setup(cal.setup).value}")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=parent))
    try:
        dirs = weak_directions(cal, depth_m=median_depth(cal, dataset))
        figures = _write_figures(cal, dataset, tmp, dirs)
        (tmp / "index.html").write_text(render_html(cal, dataset, figures, dirs), encoding="utf-8")
        (tmp / MARKER).write_text("written by fg_handeye.report.write_report\n", encoding="utf-8")
        os.chmod(tmp, 0o755)
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=parent))
            os.replace(out, old / "r")
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out / "index.html"


__all__ = ["write_report", "weak_directions", "WeakDirection", "capture_diagnostics", "estimate_rows",
           "closed_form_rows", "joint_covariance", "correlation", "explain", "LensPoint", "lens_displacement",
           "lens_displacement_cov", "lens_diagonal", "lens_rows", "render_lens", "arrow_magnification",
           "format_coefficient"]
