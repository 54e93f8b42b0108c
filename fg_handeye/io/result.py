"""Calibration results: the dataclass, results v1 (``shared/spec/dataset-v1.md``) read/write,
and the human summary.

Every covariance is in the tangent space at the estimate: the hand-eye ``[rx, ry, rz, tx, ty,
tz]`` (rad, m; right perturbation ``T_true = T_hat Exp(xi)``, GTSAM Pose3 local coordinates),
the intrinsics ``[fx, fy, skew, cx, cy]`` (px), the point ``[x, y, z]`` (m).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import files
from ..core.camera import Lens, make_lens
from .dataset import Intrinsics, Setup
from .fields import Ctx as _Ctx, format_version as _format_version, mapping as _mapping, number as _number, vector as _vector
from .fields import pose as _pose, symmetric_matrix as _matrix
from .robot_error_file import parse_section, section
from ..core.geometry import axis_angle_deg, matrix_to_quat_xyzw

Array = NDArray[np.float64]

RESULT_VERSION = 1
JOINT_ORDER = ("rx", "ry", "rz", "tx", "ty", "tz", "fx", "fy", "skew", "cx", "cy", "px", "py", "pz")


@dataclass(frozen=True, kw_only=True)
class InitialEstimate:
    """The closed-form estimate that started the refinement."""

    m_T_camera: Array
    intrinsics: Intrinsics
    w_p_point: Array


@dataclass(frozen=True, kw_only=True)
class StationResult:
    id: str
    used: bool
    residual_px: Array | None        # (2,) observed minus reprojected; None if no pixel
    outlier: bool = False
    note: str | None = None          # why a station was not used
    #: board captures: the ids of the station's corners rejected as outliers (the station used)
    rejected_corners: tuple[int, ...] = ()


def _parent_frame_std_mm(a_T_b: Array, cov: Array) -> Array:
    """1-sigma [mm] of ``a_T_b``'s translation in frame ``a``, from the (6, 6) right-perturbation
    covariance ``[rot; trans]`` whose translation part is in frame ``b``: ``R C_vv R^T``."""
    R = a_T_b[:3, :3]
    return 1e3 * np.sqrt(np.diag(R @ cov[3:, 3:] @ R.T))


@dataclass(frozen=True, kw_only=True)
class Calibration:
    """A calibration: estimates, covariances (tangent at the estimate), residuals, provenance."""

    setup: Setup
    m_T_camera: Array                # (4, 4) flange_T_camera or base_T_camera [m]
    cov_m_T_camera: Array            # (6, 6) [rad; m]
    intrinsics: Intrinsics
    cov_intrinsics: Array            # (5, 5) [px]
    w_p_point: Array                 # (3,) base_p_point or flange_p_point [m]
    cov_w_p_point: Array             # (3, 3) [m]
    initial: InitialEstimate
    stations: tuple[StationResult, ...]
    pixel_sigma: float               # [px], the one the covariance assumes
    pixel_sigma_estimated: bool      # True: estimated from the residuals
    covariance: Array | None = None  # (14, 14) joint, order JOINT_ORDER
    notes: tuple[str, ...] = ()
    iterations: int | None = None
    errors: tuple[float, ...] = ()   # graph error per LM iteration (start first)
    dataset: str | None = None
    timings_s: dict[str, float] = field(default_factory=dict)  # closed_form, lm, covariance [s]
    converged: bool = True           # False: LM stopped at its iteration cap
    lens: Lens | None = None         # the lens (all of its model's coefficients), None = pinhole
    lens_estimated: NDArray[np.bool_] | None = None   # per coefficient: estimated (else held)
    cov_lens: Array | None = None    # (k, k) over the estimated coefficients, in the model's order
    joint_order: tuple[str, ...] = JOINT_ORDER   # the order of ``covariance``
    lens_choice: str | None = None   # how the lens model was chosen (``--distortion``)
    w_T_target: Array | None = None  # a board's pose: base_T_target (eye_in_hand) | flange_T_target
    cov_w_T_target: Array | None = None   # (6, 6) its tangent [rx ry rz tx ty tz], right perturbation
    robot_sigma_estimated: tuple[float, float] | None = None   # (rotation rad, translation m) per axis
    #: a board calibration's robot error where it is smooth over poses (``robot_error.RobotErrorFit``:
    #: the model, the stations' errors, their joint covariance with the unknowns and the joint
    #: estimate they belong to, which is not ``m_T_camera``: that is the best constant transform at
    #: the reported poses), for predicting at other poses (:meth:`reached_pose`); written to and read
    #: from the result's ``robot_error`` section (``io/robot_error_file.py``, ``docs/robot_error.md``)
    robot_error: Any = None

    # ------------------------------------------------------------------ derived
    @property
    def target_frame(self) -> str | None:
        """A board calibration's target pose name (``base_T_target`` eye-in-hand, ``flange_T_target``
        eye-to-hand), None for one fixed point."""
        if self.w_T_target is None:
            return None
        return "base_T_target" if self.setup is Setup.EYE_IN_HAND else "flange_T_target"

    def std_target_translation_mm(self) -> Array:
        """A board's 1-sigma translation as written, in the parent frame (base or flange) [mm]
        (the tangent's translation is in the target frame, as :meth:`std_translation_mm`'s)."""
        return _parent_frame_std_mm(np.asarray(self.w_T_target), np.asarray(self.cov_w_T_target))

    @property
    def residuals_px(self) -> Array:
        """(n, 2) residuals, NaN where a station was not used or has no pixel."""
        out = np.full((len(self.stations), 2), np.nan)
        for i, s in enumerate(self.stations):
            if s.used and s.residual_px is not None:
                out[i] = s.residual_px
        return out

    @property
    def rms_px(self) -> float:
        """RMS of the used stations' residuals per coordinate [px]."""
        r = self.residuals_px
        r = r[np.all(np.isfinite(r), axis=1)]
        return float(np.sqrt(np.mean(r**2))) if len(r) else float("nan")

    @property
    def n_used(self) -> int:
        return sum(s.used for s in self.stations)

    def std_rotation_deg(self) -> Array:
        return np.degrees(np.sqrt(np.diag(self.cov_m_T_camera)[:3]))

    def std_translation_mm(self) -> Array:
        """1-sigma of the translation as written, in the parent frame (flange or base) [mm].

        The tangent's translation part is in the camera frame (``t_true = t_hat + R_hat v`` to
        first order), so the parent-frame covariance is ``R_hat C_vv R_hat^T``."""
        return _parent_frame_std_mm(self.m_T_camera, self.cov_m_T_camera)

    # ------------------------------------------------------------------ the robot's error
    def reached_pose(self, base_T_flange: Array) -> tuple[Array, Array]:
        """Where the robot is when it reports ``base_T_flange`` (4, 4) [m], by the result's robot-error
        model: ``(base_T_flange_reached (4, 4), covariance (6, 6))``.

        ``base_T_flange_reached = base_T_flange_reported Exp(xi)`` with ``xi`` the kriged mean of the
        robot's error there (flange frame ``[rx ry rz tx ty tz]``, rad and m), and the covariance is
        that of ``xi`` (the same tangent), given the calibration's data: the kriging's own plus what
        the stations' estimated errors' uncertainty does there (``docs/robot_error.md``).  Under the
        independent model (``robot_sigma_estimated`` only) the reached pose is the reported one and
        the covariance ``diag(rot^2 I, tra^2 I)``.  Pair the reached pose with
        :meth:`for_reached_poses`'s hand-eye, board and camera (the joint estimate the errors belong
        to), never with this result's own (the best constant transform at the REPORTED poses).

        Raises
        ------
        InvalidInputError
            The calibration has no robot-error model (it was given the robot's noise, or found none).
        """
        from ..core.geometry import exp_se3
        from ..errors import InvalidInputError

        T = np.asarray(base_T_flange, dtype=np.float64)
        if T.shape != (4, 4):
            raise InvalidInputError(f"reached_pose: expected a 4x4 base_T_flange, got shape {T.shape}")
        if self.robot_error is not None:
            mean, cov = self.robot_error.error_at(T[None])
            return T @ exp_se3(mean[0]), cov
        if self.robot_sigma_estimated is not None:
            rot, tra = self.robot_sigma_estimated
            return T.copy(), np.diag([rot ** 2] * 3 + [tra ** 2] * 3)
        raise InvalidInputError(f"{self.dataset or 'the calibration'}: no robot-error model (the robot's noise was "
                                f"given, or none was seen): the reached pose is the reported one")

    def for_reached_poses(self) -> "Calibration":
        """The calibration to use at reached poses (:meth:`reached_pose`): the hand-eye, board and
        camera of the joint estimate the robot-error model's station errors belong to; itself where
        there is no smooth model (its covariances stay this result's: the joint estimate's are in
        ``robot_error.joint_covariance``)."""
        from dataclasses import replace

        from .robot_error_file import camera_lens

        fit = self.robot_error
        if fit is None or fit.m_T_camera is None or fit.w_T_target is None or fit.camera is None:
            return self
        return replace(self, m_T_camera=fit.m_T_camera, w_T_target=fit.w_T_target,
                       intrinsics=Intrinsics.from_vector(np.asarray(fit.camera, float)[:5]),
                       lens=camera_lens(tuple(self.joint_order), fit.camera, self.lens))

    # ------------------------------------------------------------------ I/O
    def to_document(self) -> dict[str, Any]:
        """The results v1 document (plus optional extra keys the spec allows)."""
        def pose(T: Array) -> dict[str, Any]:
            return {"translation": [float(v) for v in T[:3, 3]],
                    "quaternion_xyzw": [float(v) for v in matrix_to_quat_xyzw(T[:3, :3])]}

        doc: dict[str, Any] = {
            "fg_handeye_result": RESULT_VERSION,
            "setup": self.setup.value,
            # extra keys (allowed by the spec): every length in this file is in metres
            "length_unit": "m",
            "converged": bool(self.converged),
            "hand_eye": {"frame": self.setup.hand_eye_frame, **pose(self.m_T_camera),
                         "covariance": self.cov_m_T_camera.tolist(),
                         "std": {"rotation_deg": self.std_rotation_deg().tolist(),
                                 "translation_mm": self.std_translation_mm().tolist()}},
            "intrinsics": {**self.intrinsics.as_dict(), "covariance": self.cov_intrinsics.tolist(),
                           **({"distortion": self._distortion()} if self.lens is not None else {})},
            "point": {"frame": self.setup.point_frame, "position": [float(v) for v in self.w_p_point],
                      "covariance": self.cov_w_p_point.tolist()},
            "initial": {"hand_eye": pose(self.initial.m_T_camera),
                        "intrinsics": self.initial.intrinsics.as_dict(),
                        "point": [float(v) for v in self.initial.w_p_point]},
            "residuals": {"rms_px": self.rms_px, "stations": [
                {"id": s.id, "used": bool(s.used),
                 "residual_px": None if s.residual_px is None else [float(v) for v in s.residual_px],
                 "outlier": bool(s.outlier), **({"note": s.note} if s.note else {}),
                 **({"rejected_corners": [int(i) for i in s.rejected_corners]} if s.rejected_corners else {})}
                for s in self.stations]},
            # extra keys (allowed by the spec): how the covariance was obtained
            "pixel_sigma": {"value": float(self.pixel_sigma), "estimated": bool(self.pixel_sigma_estimated)},
        }
        if self.w_T_target is not None:
            doc["target"] = {"frame": self.target_frame,
                             **pose(self.w_T_target), "covariance": np.asarray(self.cov_w_T_target).tolist()}
        if self.robot_sigma_estimated is not None:
            doc["robot_sigma_estimated"] = {"rotation_deg": float(np.degrees(self.robot_sigma_estimated[0])),
                                            "translation_mm": float(self.robot_sigma_estimated[1] * 1e3)}
        robot = section(self.robot_error, self.robot_sigma_estimated, hand_eye_frame=self.setup.hand_eye_frame,
                        target_frame=self.target_frame, joint_order=tuple(self.joint_order))
        if robot is not None:
            doc["robot_error"] = robot
        if self.covariance is not None:
            doc["joint_covariance"] = {"order": list(self.joint_order), "matrix": self.covariance.tolist()}
        if self.lens_choice:
            doc["lens_model"] = self.lens_choice
        if self.notes:
            doc["notes"] = list(self.notes)
        if self.iterations is not None:
            doc["optimizer"] = {"iterations": int(self.iterations), "converged": bool(self.converged),
                                "errors": [float(e) for e in self.errors]}
        if self.dataset is not None:
            doc["dataset"] = self.dataset
        return doc

    def _distortion(self) -> dict[str, Any]:
        """The spec's ``intrinsics.distortion``: model, coefficients, estimated, covariance."""
        est = (self.lens_estimated if self.lens_estimated is not None
               else np.zeros(self.lens.model.n, dtype=bool))
        cov = self.cov_lens if self.cov_lens is not None else np.zeros((0, 0))
        return {"model": self.lens.name, "coefficients": [float(v) for v in self.lens.coefficients],
                "estimated": [bool(e) for e in est], "covariance": np.asarray(cov).tolist()}

    def project(self, w_T_m: Array) -> tuple[Array, Array]:
        """Pixels (n, 2) of the point at the stations ``w_T_m`` through the estimated camera (its
        lens included), and the depths (n,) [m]."""
        from ..core.camera import project
        from ..core.projection import camera_points

        c_p = camera_points(w_T_m, self.m_T_camera, self.w_p_point)
        return project(c_p, self.intrinsics.vector(), self.lens), c_p[:, 2]

    def std_lens(self) -> Array:
        """1-sigma of the estimated lens coefficients (model order, estimated ones only)."""
        return np.sqrt(np.diag(self.cov_lens)) if self.cov_lens is not None else np.zeros(0)

    def save(self, path: str | os.PathLike) -> None:
        """Write the result (YAML, or JSON for a ``.json`` path) atomically."""
        files.write_document(self.to_document(), path)

    def summary(self) -> str:
        return summary(self)


def _intrinsics(ctx: _Ctx, value: Any, name: str) -> Intrinsics:
    d = _mapping(ctx, value, name)
    vals = []
    for key in Intrinsics.NAMES:
        if key not in d:
            raise ctx.fail(f"field {name}.{key}: missing")
        vals.append(_number(ctx, d[key], f"{name}.{key}"))
    return Intrinsics.from_vector(vals)


def parse_result(doc: Any, path: str | os.PathLike | None = None) -> Calibration:
    """Validate a results v1 document and build a :class:`Calibration`."""
    ctx = _Ctx(str(path) if path is not None else "<result>")
    _format_version(ctx, doc, "fg_handeye_result", RESULT_VERSION, "a result file")
    setup = doc.get("setup")
    if setup not in [s.value for s in Setup]:
        raise ctx.fail(f"field setup: expected eye_in_hand or eye_to_hand, got {setup!r}")
    setup = Setup(setup)
    for key in ("hand_eye", "intrinsics", "point", "initial", "residuals"):
        if key not in doc:
            raise ctx.fail(f"field {key}: missing")
    he = _mapping(ctx, doc["hand_eye"], "hand_eye")
    T = _pose(ctx, he, "hand_eye")
    cov_T = _matrix(ctx, he.get("covariance"), 6, "hand_eye.covariance")
    intr = _intrinsics(ctx, doc["intrinsics"], "intrinsics")
    cov_K = _matrix(ctx, doc["intrinsics"].get("covariance"), 5, "intrinsics.covariance")
    pt = _mapping(ctx, doc["point"], "point")
    p = _vector(ctx, pt.get("position"), 3, "point.position")
    cov_p = _matrix(ctx, pt.get("covariance"), 3, "point.covariance")
    ini = _mapping(ctx, doc["initial"], "initial")
    initial = InitialEstimate(m_T_camera=_pose(ctx, ini.get("hand_eye"), "initial.hand_eye"),
                              intrinsics=_intrinsics(ctx, ini.get("intrinsics"), "initial.intrinsics"),
                              w_p_point=_vector(ctx, ini.get("point"), 3, "initial.point"))
    res = _mapping(ctx, doc["residuals"], "residuals")
    raw = res.get("stations")
    if not isinstance(raw, list):
        raise ctx.fail("field residuals.stations: expected a list")
    stations = []
    for k, s in enumerate(raw):
        if not isinstance(s, dict) or not isinstance(s.get("id"), (str, int)) or isinstance(s.get("id"), bool):
            raise ctx.fail(f"field residuals.stations[{k}]: expected a mapping with an id")
        sid = str(s["id"])
        used = s.get("used")
        if not isinstance(used, bool):
            raise ctx.fail(f"field residuals.stations[{k}].used: expected true or false", sid)
        r = s.get("residual_px")
        r = None if r is None else _vector(ctx, r, 2, "residual_px", sid)
        outlier = s.get("outlier", False)
        if not isinstance(outlier, bool):
            raise ctx.fail("field outlier: expected true or false", sid)
        note = s.get("note")
        rc = s.get("rejected_corners", [])
        if not isinstance(rc, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in rc):
            raise ctx.fail("field rejected_corners: expected a list of corner ids", sid)
        stations.append(StationResult(id=sid, used=used, residual_px=r, outlier=outlier,
                                      note=note if isinstance(note, str) else None, rejected_corners=tuple(rc)))
    ps = doc.get("pixel_sigma")
    sigma, estimated = float("nan"), False
    if isinstance(ps, dict):
        sigma = _number(ctx, ps.get("value"), "pixel_sigma.value", positive=True)
        estimated = bool(ps.get("estimated", False))
    lens = lens_est = cov_lens = None
    dist = doc["intrinsics"].get("distortion") if isinstance(doc["intrinsics"], dict) else None
    if dist is not None:
        dist = _mapping(ctx, dist, "intrinsics.distortion")
        try:
            lens = make_lens(dist.get("model"), dist.get("coefficients"))
        except ValueError as e:
            raise ctx.fail(f"field intrinsics.distortion.{e}") from None
        est = dist.get("estimated", [False] * lens.model.n)
        if not isinstance(est, list) or len(est) != lens.model.n or not all(isinstance(e, bool) for e in est):
            raise ctx.fail(f"field intrinsics.distortion.estimated: expected {lens.model.n} booleans")
        lens_est = np.array(est, dtype=bool)
        cov_lens = _matrix(ctx, dist.get("covariance"), int(lens_est.sum()), "intrinsics.distortion.covariance") \
            if lens_est.any() else np.zeros((0, 0))
    w_T_target = cov_target = None
    if isinstance(doc.get("target"), dict):
        w_T_target = _pose(ctx, doc["target"], "target")
        cov_target = _matrix(ctx, doc["target"].get("covariance"), 6, "target.covariance")
    joint = None
    order = JOINT_ORDER
    jc = doc.get("joint_covariance")
    if isinstance(jc, dict) and jc.get("matrix") is not None:
        names = jc.get("order", list(JOINT_ORDER))
        if not isinstance(names, list) or not all(isinstance(x, str) for x in names):
            raise ctx.fail("field joint_covariance.order: expected a list of parameter names")
        order = tuple(names)
        joint = _matrix(ctx, jc["matrix"], len(order), "joint_covariance.matrix")
    robot = None
    rs = doc.get("robot_sigma_estimated")
    if rs is not None:
        rs = _mapping(ctx, rs, "robot_sigma_estimated")
        robot = (np.radians(_number(ctx, rs.get("rotation_deg"), "robot_sigma_estimated.rotation_deg", nonneg=True)),
                 1e-3 * _number(ctx, rs.get("translation_mm"), "robot_sigma_estimated.translation_mm", nonneg=True))
    robot_fit = None
    if doc.get("robot_error") is not None:
        target_frame = None if w_T_target is None else \
            ("base_T_target" if setup is Setup.EYE_IN_HAND else "flange_T_target")
        sec = doc["robot_error"]
        if isinstance(sec, dict) and sec.get("joint_estimate") is not None and joint is None:
            raise ctx.fail("field joint_covariance: missing (the robot_error section's joint estimate is in its order)")
        robot_fit, white = parse_section(ctx, sec, hand_eye_frame=setup.hand_eye_frame,
                                         target_frame=target_frame, joint_order=order)
        if robot is None and robot_fit is None:
            robot = white
    notes = doc.get("notes") or []
    if not isinstance(notes, list) or not all(isinstance(x, str) for x in notes):
        raise ctx.fail("field notes: expected a list of strings")
    opt = doc.get("optimizer") if isinstance(doc.get("optimizer"), dict) else {}
    iters = opt.get("iterations") if isinstance(opt.get("iterations"), int) else None
    errs = opt.get("errors") if isinstance(opt.get("errors"), list) else []
    errs = tuple(float(e) for e in errs if isinstance(e, (int, float)) and not isinstance(e, bool))
    return Calibration(setup=setup, m_T_camera=T, cov_m_T_camera=cov_T, intrinsics=intr, cov_intrinsics=cov_K,
                       w_p_point=p, cov_w_p_point=cov_p, initial=initial, stations=tuple(stations),
                       pixel_sigma=sigma, pixel_sigma_estimated=estimated, covariance=joint,
                       notes=tuple(notes), iterations=iters, errors=errs,
                       converged=doc.get("converged") is not False,
                       lens=lens, lens_estimated=lens_est, cov_lens=cov_lens, joint_order=order,
                       w_T_target=w_T_target, cov_w_T_target=cov_target, robot_sigma_estimated=robot,
                       robot_error=robot_fit,
                       lens_choice=doc.get("lens_model") if isinstance(doc.get("lens_model"), str) else None,
                       dataset=doc.get("dataset") if isinstance(doc.get("dataset"), str) else None)


def load_result(path: str | os.PathLike) -> Calibration:
    """Read and validate a results v1 file."""
    return parse_result(files.read_document(path, "result file"), path)


# ---------------------------------------------------------------------- summary


def _vec(v: Array, fmt: str = "{:+.3f}") -> str:
    return "[" + ", ".join(fmt.format(x) for x in v) + "]"


def summary(cal: Calibration) -> str:
    """A short human summary (what ``fg-handeye calibrate`` prints)."""
    lines = []
    src = f" of {cal.dataset}" if cal.dataset else ""
    lines.append(f"fg-handeye calibration{src} ({cal.setup.value})")
    skipped = [s for s in cal.stations if not s.used]
    lines.append(f"stations: {cal.n_used} used, {len(skipped)} skipped")
    for s in skipped[:10]:
        lines.append(f"  skipped {s.id}: {s.note or ('outlier' if s.outlier else 'not used')}")
    if len(skipped) > 10:
        lines.append(f"  ... and {len(skipped) - 10} more (see the result file)")
    T = cal.m_T_camera
    axis, angle = axis_angle_deg(T[:3, :3])
    lines.append(f"hand-eye {cal.setup.hand_eye_frame} (1 sigma):")
    lines.append(f"  translation      {_vec(T[:3, 3] * 1e3, '{:+.2f}')} mm  "
                 f"+- {_vec(cal.std_translation_mm(), '{:.2f}')} mm")
    lines.append(f"  quaternion_xyzw  {_vec(matrix_to_quat_xyzw(T[:3, :3]), '{:+.6f}')}")
    lines.append(f"  axis-angle       axis {_vec(axis, '{:+.4f}')}, angle {angle:.3f} deg")
    lines.append(f"  rotation 1 sigma {_vec(cal.std_rotation_deg(), '{:.3f}')} deg "
                 f"(about the x, y, z axes of {cal.setup.hand_eye_frame.split('_T_')[1]})")
    sd = np.sqrt(np.diag(cal.cov_intrinsics))
    lines.append("intrinsics (px, 1 sigma):")
    lines.append("  " + "  ".join(f"{n} {v:.2f} +- {s:.2f}" for n, v, s in
                                  zip(Intrinsics.NAMES, cal.intrinsics.vector(), sd)))
    if cal.lens is not None:
        est = cal.lens_estimated if cal.lens_estimated is not None else np.zeros(cal.lens.model.n, bool)
        sd = iter(cal.std_lens())
        parts = [f"{n} {v:+.5f}" + (f" +- {next(sd):.5f}" if e else " (held)")
                 for n, v, e in zip(cal.lens.model.COEFFICIENTS, cal.lens.coefficients, est)]
        lines.append(f"lens ({cal.lens.name}, 1 sigma):")
        lines.append("  " + "  ".join(parts))
    else:
        lines.append("lens: none (ideal pinhole)")
    if cal.w_T_target is not None:
        frame = cal.target_frame
        parent = frame.split("_T_")[0]
        sd = np.sqrt(np.diag(cal.cov_w_T_target))
        lines.append(f"board {frame} (1 sigma):")
        lines.append(f"  translation      {_vec(cal.w_T_target[:3, 3] * 1e3, '{:+.2f}')} mm  "
                     f"+- {_vec(cal.std_target_translation_mm(), '{:.2f}')} mm (in {parent})")
        lines.append(f"  quaternion_xyzw  {_vec(matrix_to_quat_xyzw(cal.w_T_target[:3, :3]), '{:+.6f}')}")
        lines.append(f"  rotation 1 sigma {_vec(np.degrees(sd[:3]), '{:.3f}')} deg (about the x, y, z axes of target)")
    if cal.robot_sigma_estimated is not None:
        lines.append(f"robot noise (estimated, per axis): rotation {np.degrees(cal.robot_sigma_estimated[0]):.3g} deg, "
                     f"translation {cal.robot_sigma_estimated[1] * 1e3:.3g} mm")
    if cal.w_T_target is None:      # a board's point is its origin: written above
        lines.append(f"point in {cal.setup.point_frame} (1 sigma): {_vec(cal.w_p_point * 1e3, '{:+.2f}')} mm "
                     f"+- {_vec(1e3 * np.sqrt(np.diag(cal.cov_w_p_point)), '{:.2f}')} mm")
    how = ("estimated from the residuals; the covariance is scaled to match"
           if cal.pixel_sigma_estimated else "given by the dataset")
    lines.append(f"residual RMS: {cal.rms_px:.3f} px; pixel_sigma {cal.pixel_sigma:.3f} px ({how})")
    if not cal.converged:
        lines.append("WARNING: the refinement stopped at its iteration cap before converging")
    if cal.iterations is not None:
        lines.append(f"refinement: {cal.iterations} LM iterations, error {cal.errors[0]:.4g} -> {cal.errors[-1]:.4g}"
                     if cal.errors else f"refinement: {cal.iterations} LM iterations")
    for note in cal.notes:
        lines.append(f"note: {note}")
    return "\n".join(lines)
