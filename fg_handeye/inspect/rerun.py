"""Rerun recordings of a calibration: the only module that imports rerun (rerun-sdk 0.41).

The entity path is the frame chain (STYLE.md section 7): the entity ``.../a/b`` carries
``a_T_b`` as a :class:`rerun.Transform3D` (Rerun's default relation ``ParentFromChild`` is our
``parent_T_child``).  Every entity and archetype logged here is listed in ``docs/rerun.md``.

eye_in_hand (camera on the flange, point fixed in base)::

    /world                                   ViewCoordinates RIGHT_HAND_Z_UP          static
    /world/base                              Transform3D identity + axes              static
    /world/base/point                        Points3D + Ellipsoids3D (3 sigma)        static
    /world/base/flange                       Transform3D(base_T_flange[i])            "station"
    /world/base/flange/camera                Transform3D(flange_T_camera) + Ellipsoids3D
    /world/base/flange/camera/image          Pinhole (static) + EncodedImage          "station"

eye_to_hand (camera fixed in base, point on the flange)::

    /world/base/camera                       Transform3D(base_T_camera) + Ellipsoids3D  static
    /world/base/camera/image                 Pinhole + EncodedImage + Points2D          "station"
    /world/base/flange                       Transform3D(base_T_flange[i])              "station"
    /world/base/flange/point                 Points3D + Ellipsoids3D (3 sigma)          static

plus the image overlays under ``.../camera/image`` (picture, observed, reprojected, closed_form,
residual, residual_x20, border, all_observed, and with a lens lens_displacement: Arrows2D from the
pinhole pixel to the image pixel), the lens' coefficients at ``.../camera/lens`` (TextDocument +
AnyValues), the closed-form camera and point beside the refined ones, ``/metrics/residual_px/*``
and ``/optim/error`` plots, ``/stations`` (TextLog) and
``/summary`` (TextDocument).  docs/rerun.md has the full table.

rerun is imported inside the functions, so importing this module is cheap.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..io.dataset import Dataset, Setup, moving_frame
from ..errors import InvalidInputError
from ..core.geometry import inv_T, matrix_to_quat_xyzw, project_point

if TYPE_CHECKING:  # pragma: no cover
    import rerun as rr
    import rerun.blueprint as rrb

    from ..io.result import Calibration

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

APPLICATION_ID = "fg_handeye"
STATION_TIMELINE = "station"
ITERATION_TIMELINE = "iteration"

# 3 sigma per principal axis: the ellipsoid holds 97.1 % of a 3-D Gaussian (chi-square, 3 dof, 9).
ELLIPSOID_SIGMAS = 3.0
# residuals are sub-pixel; this magnified copy makes their direction visible in the image view
RESIDUAL_MAGNIFICATION = 20.0

# colours (RGBA)
C_OBSERVED = (40, 220, 90, 255)       # green: what the camera saw
C_REFINED = (40, 160, 255, 255)       # blue: reprojection at the final estimate
C_CLOSED_FORM = (255, 160, 30, 255)   # orange: reprojection at the closed form
C_RESIDUAL = (255, 240, 60, 255)      # yellow: observed - reprojected
C_OUTLIER = (255, 40, 200, 255)       # magenta: rejected as an outlier
C_SKIPPED = (150, 150, 150, 255)      # grey: not used (no pixel, marker not found)
C_POINT = (255, 60, 60, 255)
C_ELLIPSOID = (255, 60, 60, 160)
C_HAND_EYE_ELLIPSOID = (40, 160, 255, 160)
C_LENS = (0, 220, 220, 200)           # cyan: the lens' displacement, pinhole pixel -> image pixel

# the lens' displacement field is drawn at LENS_GRID[0] x LENS_GRID[1] image pixels (columns x
# rows, for a 16:9 image; rows follow the aspect ratio)
LENS_GRID_COLUMNS = 16


@dataclass(frozen=True)
class Paths:
    """The entity paths of one setup (see the module docstring and docs/rerun.md)."""

    world: str = "/world"
    base: str = "/world/base"
    flange: str = "/world/base/flange"
    camera: str = "/world/base/flange/camera"
    camera_closed_form: str = "/world/base/flange/camera_closed_form"
    point: str = "/world/base/point"
    point_closed_form: str = "/world/base/point_closed_form"
    #: a board's pose (base_T_target eye-in-hand, flange_T_target eye-to-hand) and its corners
    target: str = "/world/base/target"
    flange_origins: str = "/world/base/flange_origins"
    residual_metrics: str = "/metrics/residual_px"
    lm_error: str = "/optim/error"
    lm_error_bars: str = "/optim/error_per_iteration"
    summary: str = "/summary"
    station_log: str = "/stations"

    @property
    def image(self) -> str:
        return self.camera + "/image"

    @property
    def image_closed_form(self) -> str:
        return self.camera_closed_form + "/image"

    @property
    def picture(self) -> str:
        """The station's image, under the pinhole (its own entity, so clearing it keeps the Pinhole)."""
        return self.camera + "/image/picture"

    @property
    def ray(self) -> str:
        return self.camera + "/ray"

    @property
    def lens(self) -> str:
        """The lens' coefficients (TextDocument + AnyValues), under the camera."""
        return self.camera + "/lens"

    @property
    def lens_displacement(self) -> str:
        """The lens' displacement field on the image plane (Arrows2D), under the pinhole."""
        return self.camera + "/image/lens_displacement"

    @property
    def lens_displacement_magnified(self) -> str:
        """The same arrows magnified (a weak lens only), ending at the same image pixels."""
        return self.camera + "/image/lens_displacement_magnified"


def entity_paths(setup: Setup | str) -> Paths:
    """The entity paths used for ``setup``."""
    if Setup(setup) is Setup.EYE_IN_HAND:
        return Paths()
    return Paths(camera="/world/base/camera", camera_closed_form="/world/base/camera_closed_form",
                 point="/world/base/flange/point", point_closed_form="/world/base/flange/point_closed_form",
                 target="/world/base/flange/target")


# ---------------------------------------------------------------------- numpy helpers


def covariance_ellipsoid(cov: Array, n_sigma: float = ELLIPSOID_SIGMAS) -> tuple[Array, Array]:
    """Half sizes (3,) and orientation ``quat_xyzw`` (4,) of the ``n_sigma`` ellipsoid of a 3x3
    covariance: eigh, with a column flipped where det < 0 so the axes form a rotation."""
    cov = 0.5 * (np.asarray(cov, dtype=np.float64) + np.asarray(cov, dtype=np.float64).T)
    vals, vecs = np.linalg.eigh(cov)
    if np.linalg.det(vecs) < 0:
        vecs[:, 0] = -vecs[:, 0]
    half = n_sigma * np.sqrt(np.clip(vals, 0.0, None))
    return half, matrix_to_quat_xyzw(vecs)


def _fmt_mm(half_m: Array) -> str:
    return " x ".join(f"{2e3 * h:.2g}" for h in half_m) + " mm"


def _station_rows(dataset: Dataset, cal: Calibration) -> list[dict[str, Any]]:
    """What the image view shows per station: observed, reprojected (final, closed form), flags."""
    setup = dataset.setup
    base_T_flange = dataset.base_T_flange()
    w_T_m = moving_frame(setup, base_T_flange)
    uv_ref, depth = cal.project(w_T_m)
    ini = cal.initial
    # the closed form is a pinhole fit (on undistorted pixels where the lens was known)
    uv_cf, _ = project_point(w_T_m, ini.m_T_camera, ini.intrinsics.vector(), ini.w_p_point)
    c_T_w = inv_T(w_T_m @ cal.m_T_camera)
    c_p = np.einsum("nij,j->ni", c_T_w[:, :3, :3], cal.w_p_point) + c_T_w[:, :3, 3]
    by_id = {s.id: s for s in cal.stations}
    rows = []
    for i, st in enumerate(dataset.stations):
        sr = by_id.get(st.id)
        used = bool(sr.used) if sr is not None else False
        outlier = bool(sr.outlier) if sr is not None else False
        note = (sr.note if sr is not None else None) or ("outlier" if outlier else None)
        if sr is None:
            note = "not in the calibration"
        rows.append(dict(index=i, id=st.id, uv_obs=st.uv_px, uv_ref=uv_ref[i], uv_cf=uv_cf[i],
                         depth=float(depth[i]), camera_p_point=c_p[i], used=used, outlier=outlier,
                         note=note, residual_px=None if sr is None else sr.residual_px,
                         image=st.image, corners=_board_corners(dataset, cal, i)))
    return rows


def _board_corners(dataset: Dataset, cal: Calibration, i: int) -> dict[str, Any] | None:
    """A board station's corners: observed (k, 2), reprojected at the final estimate (k, 2; at the
    pose the robot is estimated to have reached where the calibration found a smooth robot error,
    else at the reported one) and which were rejected; None for one fixed point or no corners."""
    st = dataset.stations[i]
    if cal.w_T_target is None or dataset.target is None or st.corners is None or not len(st.corners):
        return None
    from ..core.camera import project

    ids = st.corners[:, 0].astype(int)
    if cal.robot_error is not None:   # at the kriged reached pose, with the estimate the model's errors belong to
        cal = cal.for_reached_poses()
        w_T_m = moving_frame(dataset.setup, cal.reached_pose(st.base_T_flange)[0][None])[0]
    else:
        w_T_m = moving_frame(dataset.setup, st.base_T_flange[None])[0]
    c_T_w = inv_T(w_T_m @ cal.m_T_camera)
    w_p = np.asarray(dataset.target.points_target(ids)) @ cal.w_T_target[:3, :3].T + cal.w_T_target[:3, 3]
    c_p = w_p @ c_T_w[:3, :3].T + c_T_w[:3, 3]
    sr = next((r for r in cal.stations if r.id == st.id), None)
    rejected = np.isin(ids, list(sr.rejected_corners) if sr is not None else [])
    return dict(uv_obs=np.asarray(st.corners[:, 1:3], float), uv_ref=project(c_p, cal.intrinsics.vector(), cal.lens),
                rejected=rejected)


def _image_file(dataset: Dataset, image: str | None) -> Path | None:
    if image is None:
        return None
    p = Path(image)
    if not p.is_absolute():
        folder = dataset.path.parent if dataset.path is not None else Path.cwd()
        p = folder / p
    return p if p.is_file() else None


# ---------------------------------------------------------------------- logging


def log_pose(rec: rr.RecordingStream, path: str, a_T_b: Array, *, static: bool = False,
             axis_length: float = 0.05) -> None:
    """Log ``a_T_b`` at ``path`` (a full Transform3D: since 0.28 an update replaces the whole one)."""
    import rerun as rr

    rec.log(path, rr.Transform3D(translation=a_T_b[:3, 3], mat3x3=a_T_b[:3, :3]),
            rr.TransformAxes3D(axis_length), static=static)


def log_ellipsoid(rec: rr.RecordingStream, path: str, center: Array, cov: Array, *, color: Any,
                  label: str, static: bool = True) -> None:
    """A ``3 sigma`` covariance ellipsoid (Ellipsoids3D) of a 3x3 covariance [m^2] at ``center``."""
    import rerun as rr

    half, quat_xyzw = covariance_ellipsoid(cov)
    rec.log(path, rr.Ellipsoids3D(half_sizes=[half], centers=[center], quaternions=[quat_xyzw],
                                  colors=[color], fill_mode="majorwireframe", labels=[label],
                                  show_labels=False), static=static)


def log_static_scene(rec: rr.RecordingStream, dataset: Dataset, cal: Calibration) -> None:
    """Everything that does not change from station to station."""
    import rerun as rr

    P = entity_paths(dataset.setup)
    rec.log(P.world, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    log_pose(rec, P.base, np.eye(4), static=True, axis_length=0.1)

    rows = _station_rows(dataset, cal)
    depth = float(np.median([r["depth"] for r in rows])) if rows else 1.0
    depth = depth if math.isfinite(depth) and depth > 0 else 1.0
    w, h = dataset.image_size

    # hand-eye: refined (with the 3 sigma ellipsoid of its translation) and closed form
    # The translation block of the right-perturbation covariance is in the camera's own axes
    # (T Exp(xi) moves the origin by R v), so the ellipsoid is logged in the camera entity.
    log_pose(rec, P.camera, cal.m_T_camera, static=True, axis_length=0.05)
    half, _ = covariance_ellipsoid(cal.cov_m_T_camera[3:, 3:])
    std_deg = cal.std_rotation_deg()
    log_ellipsoid(rec, P.camera + "/translation_covariance", np.zeros(3), cal.cov_m_T_camera[3:, 3:],
                  color=C_HAND_EYE_ELLIPSOID,
                  label=f"{dataset.setup.hand_eye_frame} translation 3 sigma: {_fmt_mm(half)}; "
                        f"rotation 1 sigma [{', '.join(f'{s:.2g}' for s in std_deg)}] deg")
    K = cal.intrinsics.K()
    rec.log(P.image, rr.Pinhole(image_from_camera=K, resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF,
                                image_plane_distance=0.25 * depth, color=C_REFINED), static=True)
    # the image's border and every station's observation, for context in the image view
    rec.log(P.image + "/border", rr.LineStrips2D([[[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5],
                                                   [-0.5, -0.5]]], colors=[C_SKIPPED], radii=[-1.0],
                                                 draw_order=1.0), static=True)
    if cal.w_T_target is not None:        # every corner found, as the report's coverage shows them
        from .figures import observed_pixels

        uv_all = observed_pixels(cal, dataset)[0]
    else:
        uv_all = dataset.uv_px()
    uv_all = uv_all[np.all(np.isfinite(uv_all), axis=1)]
    if len(uv_all):
        rec.log(P.image + "/all_observed", rr.Points2D(uv_all, colors=[(150, 150, 150, 150)],
                                                       radii=[-1.0 if len(uv_all) > 200 else -2.5],
                                                       draw_order=5.0), static=True)
    ini = cal.initial
    log_pose(rec, P.camera_closed_form, ini.m_T_camera, static=True, axis_length=0.03)
    rec.log(P.image_closed_form, rr.Pinhole(image_from_camera=ini.intrinsics.K(), resolution=[w, h],
                                            camera_xyz=rr.ViewCoordinates.RDF,
                                            image_plane_distance=0.25 * depth, color=C_CLOSED_FORM),
            static=True)

    if cal.w_T_target is not None and dataset.target is not None:
        _log_board(rec, dataset, cal)
    else:
        _log_point(rec, dataset, cal)

    # where the flange went, for orientation in the 3-D view
    o = dataset.base_T_flange()[:, :3, 3]
    rec.log(P.flange_origins, rr.Points3D(o, radii=[0.002], colors=[(150, 150, 150, 120)],
                                          labels=[s.id for s in dataset.stations], show_labels=False),
            static=True)

    rec.log(P.summary, rr.TextDocument(cal.summary(), media_type=rr.MediaType.TEXT), static=True)


def _log_board(rec: rr.RecordingStream, dataset: Dataset, cal: Calibration) -> None:
    """A board: its pose (``<parent>_T_target``) with axes, every corner of its layout, and the
    3 sigma ellipsoid of its translation (the tangent's translation is in the target's own axes)."""
    import rerun as rr

    P = entity_paths(dataset.setup)
    frame = str(cal.target_frame)
    log_pose(rec, P.target, np.asarray(cal.w_T_target), static=True, axis_length=0.05)
    ids = sorted({int(k) for st in dataset.stations if st.corners is not None for k in st.corners[:, 0]})
    pts = np.asarray(dataset.target.points_target(np.asarray(ids, dtype=int))) if ids else np.zeros((0, 3))
    rec.log(P.target + "/corners", rr.Points3D(pts, colors=[C_POINT], radii=[0.002]), static=True)
    cov = np.asarray(cal.cov_w_T_target)[3:, 3:]
    half, _ = covariance_ellipsoid(cov)
    sd = np.degrees(np.sqrt(np.clip(np.diag(np.asarray(cal.cov_w_T_target))[:3], 0, None)))
    log_ellipsoid(rec, P.target + "/translation_covariance", np.zeros(3), cov, color=C_ELLIPSOID,
                  label=f"{frame} translation 3 sigma: {_fmt_mm(half)}; rotation 1 sigma "
                        f"[{', '.join(f'{x:.2g}' for x in sd)}] deg")
    rec.log(P.target + "/label", rr.Points3D([np.zeros(3)], colors=[C_POINT], radii=[0.004],
                                             labels=[f"board ({frame})"], show_labels=True), static=True)


def _log_point(rec: rr.RecordingStream, dataset: Dataset, cal: Calibration) -> None:
    """The fixed point: refined with its 3 sigma ellipsoid, and the closed form."""
    import rerun as rr

    P = entity_paths(dataset.setup)
    ini = cal.initial
    half, _ = covariance_ellipsoid(cal.cov_w_p_point)
    rec.log(P.point, rr.Points3D([cal.w_p_point], colors=[C_POINT], radii=[0.008],
                                 labels=[f"point ({dataset.setup.point_frame})"], show_labels=True),
            static=True)
    log_ellipsoid(rec, P.point, cal.w_p_point, cal.cov_w_p_point, color=C_ELLIPSOID,
                  label=f"point 3 sigma: {_fmt_mm(half)}")
    rec.log(P.point_closed_form, rr.Points3D([ini.w_p_point], colors=[C_CLOSED_FORM], radii=[0.005],
                                             labels=["point (closed form)"], show_labels=False),
            static=True)


def lens_grid(image_size: tuple[int, int], columns: int = LENS_GRID_COLUMNS) -> Array:
    """(n, 2) image pixels at the centres of a ``columns`` x rows grid over the image (rows from
    the aspect ratio), row by row."""
    w, h = image_size
    rows = max(2, round(columns * h / w))
    u, v = np.meshgrid((np.arange(columns) + 0.5) * w / columns - 0.5, (np.arange(rows) + 0.5) * h / rows - 0.5)
    return np.c_[u.ravel(), v.ravel()]


def _lens_markdown(cal: Calibration, image_size: tuple[int, int]) -> str:
    from .lens import format_coefficient, lens_choice_text, lens_diagonal, lens_rows

    if cal.lens is None:
        return ("# Lens\n\nThe ideal pinhole was used (no lens distortion); how it was chosen: "
                f"{lens_choice_text(cal)}.\n")
    choice = lens_choice_text(cal)
    lines = ["# Lens", "", f"Lens model **{cal.lens.name}**; how it was chosen: {choice}.", "",
             "| coefficient | value | 1 sigma |", "| --- | --- | --- |"]
    for n, v, sd in lens_rows(cal):
        lines.append(f"| {n} | {format_coefficient(v)} | {'held' if sd is None else f'{sd:.6f}'} |")
    lines += ["", "Displacement *image pixel - pinhole pixel* along the diagonal from the principal point to the "
              "farthest corner (1 sigma from the lens coefficients, K held):", "",
              "| radius [px] | displacement [px] | abs [px] | 1 sigma [px] |", "| --- | --- | --- | --- |"]
    for p in lens_diagonal(cal, image_size):
        lines.append(f"| {p.radius_px:.0f} | [{p.displacement_px[0]:+.2f}, {p.displacement_px[1]:+.2f}] | "
                     f"{np.hypot(*p.displacement_px):.2f} | {p.sigma_along_px:.2f} |")
    lines += ["", f"The image view's cyan arrows (`{entity_paths(cal.setup).lens_displacement}`) go from where "
              "the pinhole with the same K puts a ray to where the lens puts it, true size (a weak lens also "
              "gets a magnified copy, `lens_displacement_magnified`, its factor in the labels)."]
    return "\n".join(lines) + "\n"


def log_lens(rec: rr.RecordingStream, dataset: Dataset, cal: Calibration) -> None:
    """The lens: its coefficients (``<camera>/lens``: TextDocument in markdown + AnyValues) and
    its displacement field on the image plane (``<camera>/image/lens_displacement``: Arrows2D
    from the pinhole pixel of a ray to its image pixel, true size, at a grid of image pixels),
    all static.  A pinhole calibration logs only the text, saying so."""
    import rerun as rr

    from .figures import arrow_magnification
    from .lens import lens_displacement, lens_rows

    P = entity_paths(dataset.setup)
    rec.log(P.lens, rr.TextDocument(_lens_markdown(cal, dataset.image_size), media_type=rr.MediaType.MARKDOWN),
            static=True)
    if cal.lens is None:
        rec.log(P.lens, rr.AnyValues(model="pinhole", lens_choice=cal.lens_choice or ""), static=True)
        return
    rows = lens_rows(cal)
    rec.log(P.lens, rr.AnyValues(model=cal.lens.name, lens_choice=cal.lens_choice or "",
                                 coefficient_names=[n for n, _, _ in rows],
                                 coefficients=[v for _, v, _ in rows],
                                 estimated=[sd is not None for _, _, sd in rows],
                                 sigma=[math.nan if sd is None else sd for _, _, sd in rows]), static=True)
    uv = lens_grid(dataset.image_size)
    ideal, d = lens_displacement(cal, uv)
    ok = np.all(np.isfinite(d), axis=1)
    if not ok.all():
        log.info("lens: %d of %d grid pixels are no image of the lens (beyond its monotonic radius); "
                 "no arrow there", int((~ok).sum()), len(ok))
    mag = np.hypot(d[ok, 0], d[ok, 1])
    rec.log(P.lens_displacement, rr.Arrows2D(origins=ideal[ok], vectors=d[ok], colors=[C_LENS], radii=[-1.0],
                                             labels=[f"{m:.1f} px" for m in mag], show_labels=False,
                                             draw_order=3.0), static=True)
    # a weak lens' arrows are too short to see at the image's scale: a magnified copy, ending at
    # the same image pixels (as in the report's figure)
    x = arrow_magnification(float(mag.max()) if mag.size else 0.0, dataset.image_size[0] / LENS_GRID_COLUMNS)
    if x > 1:
        rec.log(P.lens_displacement_magnified,
                rr.Arrows2D(origins=uv[ok] - x * d[ok], vectors=x * d[ok], colors=[C_LENS], radii=[-1.0],
                            labels=[f"x{x:g}: {m:.2f} px" for m in mag], show_labels=False, draw_order=3.0),
                static=True)


def log_stations(rec: rr.RecordingStream, dataset: Dataset, cal: Calibration) -> None:
    """Per station (timeline ``station``, sequence = the station's index in the dataset): the
    flange pose, the ray to the point, the image, observed / reprojected pixels, residuals."""
    import rerun as rr

    P = entity_paths(dataset.setup)
    rows = _station_rows(dataset, cal)
    base_T_flange = dataset.base_T_flange()
    rec.log(P.residual_metrics + "/du", rr.SeriesLines(names=["du (observed - reprojected)"]), static=True)
    rec.log(P.residual_metrics + "/dv", rr.SeriesLines(names=["dv"]), static=True)
    rec.log(P.residual_metrics + "/norm", rr.SeriesPoints(names=["|residual|"], marker_sizes=[3.0]), static=True)
    rec.log(P.residual_metrics + "/three_sigma", rr.SeriesLines(names=["3 pixel_sigma"], colors=[C_SKIPPED]),
            static=True)
    had_image = False
    for r in rows:
        i, sid = r["index"], r["id"]
        rec.set_time(STATION_TIMELINE, sequence=i)
        log_pose(rec, P.flange, base_T_flange[i], axis_length=0.05)
        rec.log(P.ray, rr.LineStrips3D([[np.zeros(3), r["camera_p_point"]]], colors=[C_RESIDUAL],
                                       radii=[0.001], labels=[f"{sid} ray to the point"], show_labels=False))

        img = _image_file(dataset, r["image"])
        if img is not None:
            rec.log(P.picture, rr.EncodedImage(path=img, draw_order=-10.0))
            had_image = True
        else:
            if r["image"] is not None:
                log.warning("station %s: image %s not found; the recording shows no image there",
                            r["id"], r["image"])
            if had_image:  # do not leave the previous station's image on screen
                rec.log(P.picture, rr.Clear(recursive=False))

        status = ("outlier" if r["outlier"] else "used") if r["used"] else f"skipped: {r['note'] or 'not used'}"
        flagged = r["outlier"] or not r["used"]
        mark = C_OUTLIER if r["outlier"] else (C_SKIPPED if not r["used"] else C_OBSERVED)
        uv_obs = r["uv_obs"]
        board = r["corners"]
        if board is not None:
            o, q, bad = board["uv_obs"], board["uv_ref"], board["rejected"]
            colours = np.where(bad[:, None], np.array(C_OUTLIER), np.array(mark))
            rec.log(P.image + "/observed", rr.Points2D(o, colors=colours, radii=np.where(bad, -5.0, -2.5),
                                                       draw_order=30.0))
            rec.log(P.image + "/residual", rr.LineStrips2D(np.stack([o, q], axis=1), colors=[C_RESIDUAL],
                                                           radii=[-0.75], draw_order=25.0))
            rec.log(P.image + "/residual_x20", rr.LineStrips2D(
                np.stack([o, o + RESIDUAL_MAGNIFICATION * (q - o)], axis=1), radii=[-1.0], draw_order=24.0,
                colors=np.where(bad[:, None], np.array(C_OUTLIER), np.array(C_RESIDUAL))))
            rec.log(P.image + "/reprojected", rr.Points2D(q, colors=[C_SKIPPED if not r["used"] else C_REFINED],
                                                          radii=[-2.0], draw_order=20.0))
        elif uv_obs is not None:
            rec.log(P.image + "/observed", rr.Points2D([uv_obs], colors=[mark], radii=[-7.0 if flagged else -5.0],
                                                       labels=[f"{sid} observed" + ("" if not flagged else f" ({status})")],
                                                       show_labels=flagged, draw_order=[30.0]))
            res = [[uv_obs, r["uv_ref"]]]
            big = [[uv_obs, uv_obs + RESIDUAL_MAGNIFICATION * (r["uv_ref"] - uv_obs)]]
            rec.log(P.image + "/residual", rr.LineStrips2D(res, colors=[C_RESIDUAL], radii=[-1.0],
                                                           labels=[f"{sid} residual"], show_labels=False,
                                                           draw_order=25.0))
            rec.log(P.image + "/residual_x20", rr.LineStrips2D(big, colors=[C_OUTLIER if r["outlier"] else C_RESIDUAL],
                                                               radii=[-1.5], draw_order=24.0,
                                                               labels=[f"residual x{RESIDUAL_MAGNIFICATION:g}"],
                                                               show_labels=False))
        else:
            for sub in ("/observed", "/residual", "/residual_x20"):
                rec.log(P.image + sub, rr.Clear(recursive=False))
        if board is None:        # a board's reprojections are logged above; its closed form is OpenCV's
            rec.log(P.image + "/reprojected", rr.Points2D([r["uv_ref"]],
                                                          colors=[C_SKIPPED if not r["used"] else C_REFINED],
                                                          radii=[-4.0], draw_order=20.0,
                                                          labels=[f"{sid} reprojected" + ("" if r["used"] else f" ({status})")],
                                                          show_labels=not r["used"]))
            rec.log(P.image + "/closed_form", rr.Points2D([r["uv_cf"]], colors=[C_CLOSED_FORM], radii=[-3.5],
                                                          draw_order=15.0, labels=[f"{sid} closed form"],
                                                          show_labels=False))

        if r["used"] and r["residual_px"] is not None:
            du, dv = (float(x) for x in r["residual_px"])
            rec.log(P.residual_metrics + "/du", rr.Scalars(du))
            rec.log(P.residual_metrics + "/dv", rr.Scalars(dv))
            rec.log(P.residual_metrics + "/norm", rr.Scalars(math.hypot(du, dv)))
            if math.isfinite(cal.pixel_sigma):
                rec.log(P.residual_metrics + "/three_sigma", rr.Scalars(3.0 * cal.pixel_sigma))
            text = f"{sid}: {status}, residual [{du:+.3f}, {dv:+.3f}] px, |r| {math.hypot(du, dv):.3f} px"
        else:
            text = f"{sid}: {status}"
        level = rr.TextLogLevel.WARN if flagged else rr.TextLogLevel.INFO
        rec.log(P.station_log, rr.TextLog(text, level=level))
    rec.reset_time()


def log_optimizer(rec: rr.RecordingStream, cal: Calibration) -> None:
    """The LM error per iteration on the ``iteration`` timeline (iteration 0 = the start), and the
    same values as a static bar chart, which the default layout shows whatever the timeline."""
    import rerun as rr

    P = Paths()
    if not cal.errors:
        return
    errors = np.asarray(cal.errors, dtype=np.float64)
    rec.log(P.lm_error, rr.SeriesLines(names=["graph error (GTSAM: 0.5 x sum of whitened squared residuals)"]), static=True)
    rec.send_columns(P.lm_error, indexes=[rr.TimeColumn(ITERATION_TIMELINE, sequence=np.arange(len(errors)))],
                     columns=rr.Scalars.columns(scalars=errors))
    rec.log(P.lm_error_bars, rr.BarChart(errors, color=C_REFINED), static=True)


def log_calibration(rec: rr.RecordingStream, dataset: Dataset, cal: Calibration) -> None:
    """Log a whole calibration of ``dataset`` to ``rec`` (layout in docs/rerun.md).

    Parameters
    ----------
    rec : rerun.RecordingStream
        Where to log; its sinks (file, viewer) are the caller's business.
    dataset : Dataset
        The dataset that was calibrated (poses, pixels, image paths relative to ``dataset.path``).
    cal : Calibration
        The result of :func:`fg_handeye.solve.pipeline` on it, or one read back with ``load_result``.
    """
    if Setup(cal.setup) is not Setup(dataset.setup):
        raise InvalidInputError(f"{dataset.name}: the dataset is {dataset.setup.value} but the calibration "
                                f"is {Setup(cal.setup).value}")
    log_static_scene(rec, dataset, cal)
    log_lens(rec, dataset, cal)
    log_stations(rec, dataset, cal)
    log_optimizer(rec, cal)


def blueprint(dataset: Dataset, cal: Calibration) -> rrb.Blueprint:
    """The default layout: the 3-D scene on the left; the camera image, the plots and the summary
    on the right; the time panel on the ``station`` timeline."""
    import rerun.blueprint as rrb

    P = entity_paths(dataset.setup)
    w, h = dataset.image_size
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin=P.world, name="scene (base frame)"),
            rrb.Vertical(
                rrb.Spatial2DView(origin=P.image, name="camera image: observed / reprojected",
                                  visual_bounds=rrb.VisualBounds2D(x_range=[-0.5, w - 0.5], y_range=[-0.5, h - 0.5])),
                rrb.Tabs(
                    rrb.TimeSeriesView(origin=P.residual_metrics, name="residual per station [px]",
                                       plot_legend=rrb.PlotLegend(rrb.components.Corner2D.LeftTop)),
                    rrb.BarChartView(origin=P.lm_error_bars, name="LM error per iteration"),
                    rrb.TimeSeriesView(origin=P.lm_error, name="LM error (iteration timeline)"),
                ),
                rrb.Tabs(
                    rrb.TextDocumentView(origin=P.summary, name="summary"),
                    rrb.TextDocumentView(origin=P.lens, name="lens"),
                    rrb.TextLogView(origin=P.station_log, name="stations"),
                ),
                row_shares=[3, 2, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=STATION_TIMELINE),
        rrb.SelectionPanel(expanded=False),
        collapse_panels=False,
    )


def record(dataset: Dataset, cal: Calibration, *, save: str | os.PathLike | None = None, spawn: bool = False,
           connect: str | None = None) -> None:
    """Record a calibration: to an ``.rrd`` file, a spawned viewer, and/or a running viewer.

    What the CLI flags ``--rerun out.rrd``, ``--spawn`` and ``--connect URL`` call.  The file is
    written atomically (a temporary file in the same folder, then ``os.replace``), with the default
    blueprint in it.

    Parameters
    ----------
    save : path, optional
        The ``.rrd`` file to write.
    spawn : bool
        Start a Rerun viewer (the ``rerun`` binary of rerun-sdk) and stream to it.
    connect : str, optional
        The gRPC URL of a running viewer, e.g. ``rerun+http://127.0.0.1:9876/proxy``.

    Raises
    ------
    InvalidInputError
        Nothing to record to, or the output folder does not exist.
    """
    import rerun as rr

    if save is None and not spawn and connect is None:
        raise InvalidInputError("record: give save=PATH, spawn=True or connect=URL")
    rec = rr.RecordingStream(APPLICATION_ID)
    bp = blueprint(dataset, cal)
    sinks: list[Any] = []
    tmp: str | None = None
    if save is not None:
        out = Path(save)
        if not out.parent.is_dir():
            raise InvalidInputError(f"{save}: cannot write the recording: folder {out.parent} does not exist")
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
        os.close(fd)
        sinks.append(rr.FileSink(tmp))
    if spawn:
        rec.spawn(connect=False)  # starts the viewer on the default port; we connect below
        sinks.append(rr.GrpcSink())
    if connect is not None and (not spawn or connect.rstrip("/") != "rerun+http://127.0.0.1:9876/proxy"):
        sinks.append(rr.GrpcSink(connect))
    try:
        rec.set_sinks(*sinks, default_blueprint=bp)
        log_calibration(rec, dataset, cal)
        rec.disconnect()  # flushes, and writes the file's footer
        if tmp is not None:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp made it 0600; give it a normal file's mode
            os.replace(tmp, save)  # type: ignore[arg-type]
            tmp = None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


__all__ = ["log_calibration", "blueprint", "record", "entity_paths", "covariance_ellipsoid", "log_pose", "log_lens",
           "lens_grid"]
