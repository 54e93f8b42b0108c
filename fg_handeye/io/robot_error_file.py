"""The result file's optional ``robot_error`` section (``shared/spec/dataset-v1.md``, "Optional: the
robot's pose error"): write it from a calibration's robot-error model, read it back, validate it.

The formula that turns the section into the mean and covariance of the robot's error at any
reported pose is in ``docs/robot_error.md`` (and :meth:`RobotErrorFit.error_at`).  Two models:

- ``smooth``: a Gaussian process over flange poses plus an independent part
  (``core/robot_error.py``): the kernel's hyperparameters, the reported poses it was fitted on
  (``fitted_on``: each station's id, ``base_T_flange`` and estimated error ``xi``), the joint
  estimate those errors belong to (``joint_estimate``: the hand-eye, the board and the camera to
  use at REACHED poses), and the joint covariance of that estimate's unknowns and the stations'
  errors (``covariance``);
- ``independent``: per-axis noise, the same at every pose (mean zero).

Every number is in radians and metres (the file's ``length_unit``); every error names the file
and the field (``r.yaml: field robot_error.fitted_on[3].xi: expected a list of 6 numbers``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..core.camera import Lens, make_lens
from ..core.geometry import matrix_to_quat_xyzw
from ..core.robot_error import RobotErrorFit, RobotErrorModel
from ..core.unknowns import HAND_EYE_NAMES, TARGET_NAMES
from .fields import Ctx, mapping, number, pose, symmetric_matrix, vector

Array = NDArray[np.float64]

#: the only convention the section is written and read in
PERTURBATION = "base_T_flange_reached = base_T_flange_reported * Exp(xi)"
#: xi's components, in order (rad, rad, rad, m, m, m; in the flange frame)
XI_ORDER = ("rx", "ry", "rz", "tx", "ty", "tz")
#: the smooth model's kernel (docs/robot_error.md)
KERNEL = "squared_exponential_chordal"
MODELS = ("smooth", "independent")


def _pose_doc(T: Array, frame: str | None = None) -> dict[str, Any]:
    return {**({"frame": frame} if frame else {}), "translation": [float(v) for v in T[:3, 3]],
            "quaternion_xyzw": [float(v) for v in matrix_to_quat_xyzw(T[:3, :3])]}


def camera_names(joint_order: tuple[str, ...]) -> tuple[str, ...]:
    """The camera's entries of a board calibration's joint order (intrinsics, then lens coefficients)."""
    return tuple(n for n in joint_order if n not in HAND_EYE_NAMES and n not in TARGET_NAMES)


def covariance_names(joint_order: tuple[str, ...], station_ids: tuple[str, ...]) -> list[str]:
    """The order of the section's ``covariance``: the joint estimate's unknowns, then each station's xi."""
    return list(joint_order) + [f"{sid}/{c}" for sid in station_ids for c in XI_ORDER]


def _sigmas(rot: float, tra: float) -> dict[str, float]:
    return {"rotation_rad": float(rot), "translation_m": float(tra)}


def section(fit: RobotErrorFit | None, robot_sigma: tuple[float, float] | None, *, hand_eye_frame: str,
            target_frame: str | None, joint_order: tuple[str, ...]) -> dict[str, Any] | None:
    """The ``robot_error`` section: the smooth model where ``fit`` is given, else the independent
    noise ``robot_sigma`` (rad, m per axis) where that is, else None (no section)."""
    head = {"perturbation": PERTURBATION, "xi": list(XI_ORDER), "units": {"rotation": "rad", "translation": "m"},
            "formula": "docs/robot_error.md"}
    if fit is None:
        if robot_sigma is None:
            return None
        return {"model": "independent", **head, "independent_sigma": _sigmas(*robot_sigma)}
    m = fit.model
    ids = tuple(fit.station_ids) or tuple(f"station_{k}" for k in range(len(fit.delta)))
    out: dict[str, Any] = {
        "model": "smooth", **head, "kernel": KERNEL,
        "smooth_sigma": _sigmas(m.smooth_rot, m.smooth_tra),
        "independent_sigma": _sigmas(m.white_rot, m.white_tra),
        "length": {"translation_m": float(m.length_m), "rotation_rad": float(m.length_rad)},
        "fitted_on": [{"id": sid, "base_T_flange": _pose_doc(T), "xi": [float(v) for v in d]}
                      for sid, T, d in zip(ids, fit.base_T_flange, fit.delta)],
    }
    if fit.m_T_camera is None or fit.w_T_target is None or fit.camera is None or fit.joint_covariance is None:
        raise ValueError("robot_error: a smooth model without its joint estimate and covariance cannot be written "
                         "(no reader could apply it)")
    names = camera_names(joint_order)
    if len(names) != len(fit.camera):
        raise ValueError(f"robot_error: the camera vector has {len(fit.camera)} entries, the joint order "
                         f"{len(names)} ({', '.join(names)})")
    out["joint_estimate"] = {"hand_eye": _pose_doc(fit.m_T_camera, hand_eye_frame),
                             "target": _pose_doc(fit.w_T_target, target_frame),
                             "camera": {"names": list(names), "values": [float(v) for v in fit.camera]}}
    out["covariance"] = {"order": covariance_names(joint_order, ids),
                         "matrix": np.asarray(fit.joint_covariance, float).tolist()}
    return out


def _pair(ctx: Ctx, d: dict, name: str, keys: tuple[str, str], positive: bool = False) -> tuple[float, float]:
    d = mapping(ctx, d.get(name.rsplit(".", 1)[-1]), name)
    return tuple(number(ctx, d.get(k), f"{name}.{k}", positive=positive, nonneg=True) for k in keys)  # type: ignore[return-value]


def parse_section(ctx: Ctx, value: Any, *, hand_eye_frame: str, target_frame: str | None,
                  joint_order: tuple[str, ...]) -> tuple[RobotErrorFit | None, tuple[float, float]]:
    """Validate a ``robot_error`` section: the smooth model's fit (None for ``independent``) and
    the independent part's (rotation rad, translation m) per axis."""
    d = mapping(ctx, value, "robot_error")
    model = d.get("model")
    if model not in MODELS:
        raise ctx.fail(f"field robot_error.model: expected one of {', '.join(MODELS)}, got {model!r}")
    pert = d.get("perturbation")
    if not isinstance(pert, str) or " ".join(pert.split()) != PERTURBATION:
        raise ctx.fail(f"field robot_error.perturbation: expected {PERTURBATION!r} (the one convention this "
                       f"reader applies), got {pert!r}")
    if d.get("xi", list(XI_ORDER)) != list(XI_ORDER):
        raise ctx.fail(f"field robot_error.xi: expected [{', '.join(XI_ORDER)}], got {d.get('xi')!r}")
    units = d.get("units", {"rotation": "rad", "translation": "m"})
    if units != {"rotation": "rad", "translation": "m"}:
        raise ctx.fail(f"field robot_error.units: expected rotation rad and translation m, got {units!r}")
    white = _pair(ctx, d, "robot_error.independent_sigma", ("rotation_rad", "translation_m"))
    if model == "independent":
        return None, white
    if d.get("kernel") != KERNEL:
        raise ctx.fail(f"field robot_error.kernel: expected {KERNEL} (docs/robot_error.md), got {d.get('kernel')!r}")
    smooth = _pair(ctx, d, "robot_error.smooth_sigma", ("rotation_rad", "translation_m"))
    length = _pair(ctx, d, "robot_error.length", ("translation_m", "rotation_rad"), positive=True)
    if white[0] <= 0 or white[1] <= 0:
        raise ctx.fail("field robot_error.independent_sigma: expected positive numbers under the smooth model "
                       "(its covariance at the stations must be invertible)")
    raw = d.get("fitted_on")
    if not isinstance(raw, list) or not raw:
        raise ctx.fail("field robot_error.fitted_on: expected a non-empty list of stations (id, base_T_flange, xi)")
    ids, poses, xis = [], [], []
    for k, s in enumerate(raw):
        name = f"robot_error.fitted_on[{k}]"
        s = mapping(ctx, s, name)
        sid = s.get("id")
        if not isinstance(sid, (str, int)) or isinstance(sid, bool):
            raise ctx.fail(f"field {name}.id: expected a station id, got {sid!r}")
        sid = str(sid)
        if sid in ids:
            raise ctx.fail(f"field {name}.id: station {sid} is listed twice")
        ids.append(sid)
        poses.append(pose(ctx, s.get("base_T_flange"), f"{name}.base_T_flange", sid))
        xi = vector(ctx, s.get("xi"), 6, f"{name}.xi", sid)
        if np.linalg.norm(xi[:3]) > np.pi or np.abs(xi[3:]).max() > 1e3:
            raise ctx.fail(f"field {name}.xi: [{', '.join(f'{v:.3g}' for v in xi)}] is not a pose error (a rotation "
                           f"above pi rad or a translation above 1 km)", sid)
        xis.append(xi)
    m = RobotErrorModel(white_rot=white[0], white_tra=white[1], smooth_rot=smooth[0], smooth_tra=smooth[1],
                        length_m=length[0], length_rad=length[1])
    n = len(ids)
    je = d.get("joint_estimate")
    if je is None:
        raise ctx.fail("field robot_error.joint_estimate: missing (the hand-eye, board and camera the stations' "
                       "errors belong to)")
    je = mapping(ctx, je, "robot_error.joint_estimate")
    X = pose(ctx, je.get("hand_eye"), "robot_error.joint_estimate.hand_eye")
    B = pose(ctx, je.get("target"), "robot_error.joint_estimate.target")
    for key, want in (("hand_eye", hand_eye_frame), ("target", target_frame)):
        got = je[key].get("frame")
        if got != want:
            raise ctx.fail(f"field robot_error.joint_estimate.{key}.frame: expected {want}, got {got!r}")
    cam = mapping(ctx, je.get("camera"), "robot_error.joint_estimate.camera")
    names = list(camera_names(joint_order))
    if cam.get("names") != names:
        raise ctx.fail(f"field robot_error.joint_estimate.camera.names: expected [{', '.join(names)}] (the "
                       f"joint_covariance's camera entries), got {cam.get('names')!r}")
    K = vector(ctx, cam.get("values"), len(names), "robot_error.joint_estimate.camera.values")
    joint = None
    cv = d.get("covariance")
    if cv is not None:
        cv = mapping(ctx, cv, "robot_error.covariance")
        want = covariance_names(joint_order, tuple(ids))
        if cv.get("order") != want:
            got = cv.get("order")
            bad = next((f"entry {k}: expected {w!r}, got {g!r}" for k, (w, g) in enumerate(zip(want, got)) if w != g),
                       f"{len(got)} entries, expected {len(want)}") if isinstance(got, list) else f"got {got!r}"
            raise ctx.fail(f"field robot_error.covariance.order: expected the joint order then each fitted station's "
                           f"{'/'.join(XI_ORDER)} ({bad})")
        joint = symmetric_matrix(ctx, cv.get("matrix"), len(want), "robot_error.covariance.matrix")
        if np.any(np.diag(joint) < 0):
            raise ctx.fail(f"field robot_error.covariance.matrix: a negative variance on the diagonal "
                           f"({want[int(np.argmin(np.diag(joint)))]})")
    else:
        raise ctx.fail("field robot_error.covariance: missing (the joint estimate's covariance with the stations' xi)")
    fit = RobotErrorFit(model=m, base_T_flange=np.stack(poses), delta=np.stack(xis), joint_covariance=joint,
                        m_T_camera=X, w_T_target=B, camera=K, station_ids=tuple(ids))
    try:
        with np.errstate(all="ignore"):
            S = m.covariance(fit.base_T_flange)
        if not np.isfinite(S).all():
            raise ctx.fail(f"field robot_error.length: {length[0]:g} m, {length[1]:g} rad give a kernel that is not "
                           f"finite at the fitted poses")
        np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        raise ctx.fail(f"field robot_error: the model's covariance at the {n} fitted poses is not positive "
                       f"definite (two stations at one pose with a zero independent part?)") from None
    return fit, white


def camera_lens(joint_order: tuple[str, ...], camera: Array, lens: Lens | None) -> Lens | None:
    """The lens of a joint estimate's camera vector: ``lens``'s model and held coefficients, the
    ones the joint order names from ``camera``."""
    if lens is None:
        return None
    full = np.array(lens.coefficients, dtype=float)
    for name, v in zip(camera_names(joint_order)[5:], np.asarray(camera, float)[5:]):
        if name in lens.model.COEFFICIENTS:
            full[lens.model.COEFFICIENTS.index(name)] = v
    return make_lens(lens.model.name, full)


__all__ = ["PERTURBATION", "XI_ORDER", "KERNEL", "section", "parse_section", "camera_names", "covariance_names",
           "camera_lens"]
