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

The figures are drawn by ``figures`` (matplotlib, imported inside its functions and used through
``matplotlib.figure.Figure`` with the Agg canvas, never pyplot: writing a report does not change
the backend of a notebook or a GUI that imported us); the lens' displacement maths is ``lens``.
"""

from __future__ import annotations

import html
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..io.dataset import Dataset, Setup, moving_frame
from ..errors import InvalidInputError
from ..core.geometry import axis_angle_deg, log_so3, matrix_to_quat_xyzw
from ..solve.observability import (FIXED_STD, WeakDirection, correlation, explain, joint_covariance,
                            median_depth, weak_directions)
from ..io.result import Calibration
from ..core.unknowns import kind_of, unit_names
from .lens import (lens_estimated, format_coefficient, lens_choice_text, lens_diagonal, lens_rows,
                   image_size_guess)
from .figures import FIGURES, write_figures

Array = NDArray[np.float64]

Z95 = 1.959964    # two-sided 95 % of a normal: value +- 1.96 sigma
K95_3D = 2.7955   # sqrt(chi2_3(0.95)): semi-axes of the 95 % ellipsoid of a 3-D Gaussian (GTSAM plot.py)
MARKER = ".fg_handeye_report"  # marks a folder this module wrote, so that it may be replaced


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


# ---------------------------------------------------------------------- figures (matplotlib, Agg)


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
    size = dataset.image_size if dataset is not None else image_size_guess(cal)
    pts = lens_diagonal(cal, size)
    if pts:
        est = bool(lens_estimated(cal).any()) and cal.cov_lens is not None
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


def _coefficient_cells(v: float, s: float | None) -> list[str]:
    """value, 1 sigma, 95 % interval of a lens coefficient; "held" where it was not estimated."""
    if s is None:
        return [format_coefficient(v), "held", "held"]
    return [format_coefficient(v), format_coefficient(s).lstrip("+"),
            f"[{format_coefficient(v - Z95 * s)}, {format_coefficient(v + Z95 * s)}]"]


def _corner_rms(cal: Calibration, dataset: Dataset, i: int, base_T_flange: Array) -> float | None:
    """RMS [px, per coordinate] of station i's corners predicted at ``base_T_flange`` by ``cal``."""
    from ..core.camera import project
    from ..core.geometry import inv_T

    st = dataset.stations[i]
    if st.corners is None or len(st.corners) == 0 or dataset.target is None:
        return None
    w_T_m = moving_frame(dataset.setup, base_T_flange[None])[0]
    c_T_t = inv_T(w_T_m @ cal.m_T_camera) @ cal.w_T_target
    p = np.asarray(dataset.target.points_target(st.corners[:, 0].astype(int)))
    c_p = p @ c_T_t[:3, :3].T + c_T_t[:3, 3]
    if np.any(c_p[:, 2] <= 0):
        return None
    e = project(c_p, cal.intrinsics.vector(), cal.lens) - st.corners[:, 1:3]
    return float(np.sqrt(np.mean(e ** 2)))


def render_robot_error(cal: Calibration, dataset: Dataset | None) -> str:
    """The robot-error model (the result's ``robot_error`` section, docs/robot_error.md) and, with
    the dataset, each board station predicted with it (at the kriged reached pose, the model's
    joint estimate) and without it (the result's hand-eye at the reported pose)."""
    fit = cal.robot_error
    if fit is None:
        if cal.robot_sigma_estimated is None:
            return ""
        rot, tra = cal.robot_sigma_estimated
        return (f"<h2>The robot's pose error</h2><p>Independent per station: {math.degrees(rot):.3g} deg / "
                f"{tra * 1e3:.3g} mm per axis (1 sigma), no correlation between poses, so the reached pose is "
                f"predicted to be the reported one.</p>")
    at = cal.for_reached_poses()
    d_rot, d_tra = axis_angle_deg(cal.m_T_camera[:3, :3].T @ at.m_T_camera[:3, :3])[1], \
        1e3 * float(np.linalg.norm(at.m_T_camera[:3, 3] - cal.m_T_camera[:3, 3]))
    out = [f"<h2>The robot's pose error</h2><p>{_esc(fit.model.describe()[0].upper() + fit.model.describe()[1:])}"
           f"; fitted on {len(fit.delta)} stations (docs/robot_error.md gives the formula). A reported pose is "
           f"corrected to the kriged reached pose (<code>fg-handeye predict-pose</code>, "
           f"<code>Calibration.reached_pose</code>), to be used with the model's own hand-eye, which differs from "
           f"the result's (the best constant transform at the reported poses) by {d_rot:.3f} deg and "
           f"{d_tra:.2f} mm.</p>"]
    if dataset is None or cal.w_T_target is None:
        return "\n".join(out)
    fitted = set(fit.station_ids)
    rows, bare, model = [], [], []
    for i, st in enumerate(dataset.stations):
        b = _corner_rms(cal, dataset, i, st.base_T_flange)
        m = _corner_rms(at, dataset, i, cal.reached_pose(st.base_T_flange)[0])
        if b is None or m is None:
            continue
        bare.append(b)
        model.append(m)
        rows.append([_esc(st.id), f"{b:.3f}", f"{m:.3f}", "yes" if st.id in fitted else "no"])
    if rows:
        out.append(f"<p>The stations' corners predicted without the model (the result's hand-eye and board at the "
                   f"reported pose): RMS {math.sqrt(np.mean(np.square(bare))):.3f} px; with it (at the kriged "
                   f"reached pose): RMS {math.sqrt(np.mean(np.square(model))):.3f} px. At a station the model was "
                   f"fitted on, the kriged pose is its own estimate (in sample); <code>fg-handeye validate</code> "
                   f"gives both at held-out stations.</p>")
        out.append(_table(["station", "without the model [px]", "with the model [px]", "fitted on"], rows, "num"))
    return "\n".join(out)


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

    parts.append(render_robot_error(cal, dataset))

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
    parts.append("<p class='muted'>Written by fg_handeye.inspect.report.</p></body></html>")
    return "\n".join(parts)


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
        figures = write_figures(cal, dataset, tmp, dirs)
        (tmp / "index.html").write_text(render_html(cal, dataset, figures, dirs), encoding="utf-8")
        (tmp / MARKER).write_text("written by fg_handeye.inspect.report.write_report\n", encoding="utf-8")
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
           "closed_form_rows", "joint_covariance", "correlation", "explain", "render_lens"]
