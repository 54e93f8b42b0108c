"""The report's figures (matplotlib, through matplotlib.figure.Figure and the Agg canvas, never
pyplot): the correlation matrix, the residuals, the weak directions, the coverage of the image and
the lens' displacement field.  The only module that imports matplotlib."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ..io.dataset import Dataset
from ..solve.observability import WeakDirection, correlation, joint_covariance
from ..io.result import Calibration
from ..core.unknowns import kind_of
from .lens import (far_corner, lens_choice_text, lens_diagonal, lens_displacement, lens_displacement_cov,
                   image_size_guess)

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

Array = NDArray[np.float64]


FIGURES = {"correlation": "correlation.png", "scatter": "residuals_scatter.png",
           "stations": "residuals_stations.png", "weak": "weak_directions.png", "coverage": "coverage.png",
           "lens": "lens.png"}


def new_figure(w: float, h: float) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=110, layout="constrained")


def _fig_correlation(R: Array, names: list[str], path: Path, joint: bool) -> None:
    fig = new_figure(7.2, 6.0)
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
    fig = new_figure(5.2, 5.0)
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
    fig = new_figure(min(max(6.0, 0.22 * len(ids) + 1.5), 12.0), 3.4)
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
    fig = new_figure(7.2, 0.6 + 1.5 * len(dirs))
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
    fig = new_figure(6.0, 6.0 * h / w + 0.8)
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
    fig = new_figure(11.0, max(3.8, 5.6 * h / w + 1.2))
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
    ax.plot([cal.intrinsics.cx, far_corner(cal, size)[0]], [cal.intrinsics.cy, far_corner(cal, size)[1]],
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
    corner = far_corner(cal, size)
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


def write_figures(cal: Calibration, dataset: Dataset | None, out: Path, dirs: list[WeakDirection]) -> set[str]:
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
        size = dataset.image_size if dataset is not None else image_size_guess(cal)
        _fig_lens(cal, uv, status, size, out / FIGURES["lens"])
        made.add("lens")
    return made
