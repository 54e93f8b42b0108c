"""The prediction: the covariance of ``calibrate``'s factor graph for a capture, linearised at a
guess (``shared/spec/plan-v1.md``, prediction v1): the Cramer-Rao bound if the guess were the
truth.  ``fg-handeye predict`` is :func:`predict_file`; no pixels are needed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..io import files
from ..solve.point_capture import robot_covariance
from ..core.camera import Intrinsics, Lens
from ..io.dataset import Dataset, Setup, moving_frame, parse_dataset
from ..errors import InvalidInputError
from ..io.fields import Ctx, choice, mapping, number, vector
from ..core.projection import PINHOLE, CameraModel
from .model import CameraSetup, Guess, camera_setup, guess_lens, pixels, ray_directions
from .request import read_pose

Array = NDArray[np.float64]

PREDICTION_VERSION = 1


class PlanLayout(NamedTuple):
    """Index ranges of the joint covariance (the order of ``graph.covariance_at``: the camera
    model's layout; ``lens`` is empty for the pinhole)."""

    size: int
    rotation: slice
    translation: slice
    hand_eye: slice
    intrinsics: slice
    lens: slice
    point: slice


def layout(model: CameraModel = PINHOLE) -> PlanLayout:
    """The joint layout of ``model`` (``unknowns.joint_layout``): every slice of a prediction's
    covariance comes from here."""
    lay = model.layout
    return PlanLayout(size=lay.size, rotation=lay.rotation(), translation=lay.translation(),
                      hand_eye=lay.slice("hand_eye"), intrinsics=lay.slice("intrinsics"), lens=lay.slice("lens"),
                      point=lay.slice("point"))


@dataclass(frozen=True, kw_only=True)
class Prediction:
    """The predicted covariance of a capture: ``graph.covariance_at`` at the guess."""

    setup: Setup
    stations: int
    m_T_camera: Array                       # the guess the tangent is at
    covariance: Array                       # (L, L) joint, in the camera model's layout (:func:`layout`)
    pixel_sigma: float
    notes: tuple[str, ...] = ()
    camera: CameraSetup = field(default_factory=CameraSetup)   # the camera model and priors predicted with
    lens: Lens | None = None                # the lens at the guess

    def block(self, name: str) -> Array:
        s = getattr(layout(self.camera.model), name)
        return self.covariance[s, s]

    def std_rotation_deg(self) -> Array:
        """1-sigma about the camera axes [deg]."""
        return np.degrees(np.sqrt(np.diag(self.block("rotation"))))

    def std_translation_mm(self) -> Array:
        """1-sigma of the translation as written, in the parent frame (results v1) [mm]."""
        R = self.m_T_camera[:3, :3]
        return 1e3 * np.sqrt(np.diag(R @ self.block("translation") @ R.T))

    def sigma_rotation_deg(self) -> float:
        """Total rotation 1-sigma, ``sqrt(tr C_rr)`` [deg]."""
        return float(np.degrees(np.sqrt(np.trace(self.block("rotation")))))

    def sigma_translation_mm(self) -> float:
        """Total translation 1-sigma, ``sqrt(tr C_tt)`` [mm]."""
        return float(1e3 * np.sqrt(np.trace(self.block("translation"))))

    def std_intrinsics_px(self) -> Array:
        return np.sqrt(np.diag(self.block("intrinsics")))

    def std_point_mm(self) -> Array:
        return 1e3 * np.sqrt(np.diag(self.block("point")))

    def _lens_estimated(self) -> tuple[list[str], Array]:
        """The estimated lens coefficients and their covariance (model order)."""
        model = self.camera.model
        est = set(self.camera.estimated_lens)
        lens_idx = layout(model).lens
        idx = [lens_idx.start + k for k, n in enumerate(model.lens_names) if n in est]
        return [n for n in model.lens_names if n in est], self.covariance[np.ix_(idx, idx)]

    def std_lens(self) -> dict[str, float]:
        """1-sigma of each estimated lens coefficient, by name."""
        names, C = self._lens_estimated()
        return {n: float(s) for n, s in zip(names, np.sqrt(np.diag(C)))}

    def to_document(self) -> dict[str, Any]:
        """The prediction v1 document (plus the spec-allowed extra keys std and joint_covariance)."""
        intr: dict[str, Any] = {"covariance": self.block("intrinsics").tolist(),
                                "std_px": self.std_intrinsics_px().tolist()}
        lm = self.camera.model.lens_model
        if lm is not None:
            names, C = self._lens_estimated()
            coeffs = self.lens.coefficients if self.lens is not None else np.zeros(lm.n)
            intr["distortion"] = {"model": lm.name, "coefficients": [float(v) for v in coeffs],
                                  "estimated": [c in names for c in lm.COEFFICIENTS], "covariance": C.tolist(),
                                  "std": self.std_lens()}
        doc: dict[str, Any] = {
            "fg_handeye_prediction": PREDICTION_VERSION,
            "setup": self.setup.value,
            "stations": int(self.stations),
            "hand_eye": {"frame": self.setup.hand_eye_frame, "covariance": self.block("hand_eye").tolist(),
                         "std": {"rotation_deg": self.std_rotation_deg().tolist(),
                                 "translation_mm": self.std_translation_mm().tolist()}},
            "intrinsics": intr,
            "point": {"frame": self.setup.point_frame, "covariance": self.block("point").tolist(),
                      "std_mm": self.std_point_mm().tolist()},
            "pixel_sigma": float(self.pixel_sigma),
            "camera_model": self.camera.describe(),
            "joint_covariance": {"order": list(self.camera.layout.names), "matrix": self.covariance.tolist()},
        }
        if self.notes:
            doc["notes"] = list(self.notes)
        return doc

    def summary(self) -> str:
        def vec(v: Array, fmt: str) -> str:
            return "[" + ", ".join(fmt.format(x) for x in v) + "]"

        cam = self.setup.hand_eye_frame.split("_T_")[1]
        lines = [f"predicted 1 sigma ({self.stations} stations, pixel_sigma {self.pixel_sigma:g} px):",
                 f"  hand-eye {self.setup.hand_eye_frame}: rotation {vec(self.std_rotation_deg(), '{:.3f}')} deg "
                 f"(about the {cam} axes), translation {vec(self.std_translation_mm(), '{:.2f}')} mm",
                 "  intrinsics: " + "  ".join(f"{n} {s:.2f}" for n, s in zip(Intrinsics.NAMES, self.std_intrinsics_px()))
                 + " px"]
        if self.camera.model.lens_model is not None:
            std = self.std_lens()
            lines.append(f"  lens: {self.camera.describe()}"
                         + (": " + "  ".join(f"{n} {s:.2g}" for n, s in std.items()) if std else ""))
        lines.append(f"  point in {self.setup.point_frame}: {vec(self.std_point_mm(), '{:.2f}')} mm")
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


def predict_capture(dataset: Dataset, guess: Guess, *, notes: tuple[str, ...] = (),
                    camera: CameraSetup | None = None) -> Prediction:
    """The covariance of ``calibrate``'s factor graph for every station of ``dataset`` (pixels or
    not), linearised at ``guess``: ``graph.covariance_at`` with the dataset's ``pixel_sigma``,
    ``robot_sigma`` and camera model and priors (:func:`model.camera_setup`, or ``camera``).

    Raises
    ------
    InvalidInputError
        The dataset gives no ``pixel_sigma``.
    DegenerateMotionError
        The capture does not determine every unknown.
    """
    from ..solve.graph import Estimate, Problem, covariance_at

    if dataset.pixel_sigma is None:
        raise InvalidInputError(f"{dataset.name}: field pixel_sigma: missing; the prediction needs the expected "
                                f"detection noise")
    cs = camera if camera is not None else camera_setup(dataset)
    b_T_f = dataset.base_T_flange()
    w_T_m = moving_frame(dataset.setup, b_T_f)
    uv, _, _ = pixels(w_T_m, guess.m_T_camera, guess.intrinsics.vector(), guess.w_p_point, guess.lens)
    problem = Problem(w_T_m=w_T_m, uv_px=uv, pixel_sigma=dataset.pixel_sigma,
                      cov_w_T_m=robot_covariance(dataset, b_T_f), camera_prior=cs.prior_mean,
                      camera_prior_sigma=cs.prior_sigma, camera_model=cs.model)
    cov = covariance_at(problem, Estimate(m_T_c=guess.m_T_camera, K=cs.vector(guess), w_p=guess.w_p_point))
    return Prediction(setup=dataset.setup, stations=len(w_T_m), m_T_camera=guess.m_T_camera, covariance=cov,
                      pixel_sigma=float(dataset.pixel_sigma), notes=notes, camera=cs, lens=guess.lens)


def triangulate_point(dataset: Dataset, m_T_camera: Array, intrinsics: Intrinsics, lens: Lens | None = None) -> Array:
    """The point closest (least squares) to the rays (through ``lens``) of the stations that have
    a pixel."""
    uv = dataset.uv_px()
    have = np.all(np.isfinite(uv), axis=1)
    if have.sum() < 2:
        raise InvalidInputError(f"{dataset.name}: the prediction needs a guess of the point: fewer than 2 stations "
                                f"have a pixel to triangulate it from; give --result")
    w_T_c = moving_frame(dataset.setup, dataset.base_T_flange()[have]) @ m_T_camera
    rays = ray_directions(intrinsics.vector(), uv[have], lens)
    ok = np.all(np.isfinite(rays), axis=1)
    d = np.einsum("nij,nj->ni", w_T_c[ok, :3, :3], rays[ok])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    Pj = np.eye(3) - d[:, :, None] * d[:, None, :]
    return np.linalg.solve(Pj.sum(axis=0), np.einsum("nij,nj->i", Pj, w_T_c[ok, :3, 3]))


def read_hand_eye_guess(path: str | os.PathLike) -> Array:
    """A hand-eye guess file: ``{translation, quaternion_xyzw}`` (optionally ``length_unit``), or a
    document holding it under ``hand_eye_guess`` (a plan request) or ``hand_eye`` (a result)."""
    ctx = Ctx(str(path))
    doc = mapping(ctx, files.read_document(path, "hand-eye guess file"), "hand-eye guess")
    unit = "m" if "fg_handeye_result" in doc else choice(ctx, doc.get("length_unit") or "m", "length_unit", ("m", "mm"))
    scale = 1.0 if unit == "m" else 1e-3
    for key in ("hand_eye_guess", "hand_eye"):
        if key in doc:
            return read_pose(ctx, doc[key], key, scale)
    return read_pose(ctx, doc, "hand-eye guess", scale)


def guess_for(dataset: Dataset, doc: dict[str, Any], *, m_T_camera: Array | None = None,
              calibration: Any = None) -> Guess:
    """The guess ``predict`` linearises at: a result's values (its lens included); else the
    hand-eye given (or the plan's ``plan.hand_eye_guess``), the dataset's ``camera`` and lens (or
    ``plan.intrinsics_guess``) and the plan's ``plan.point_guess`` (or the point triangulated from
    the pixels)."""
    if calibration is not None:
        if calibration.setup is not dataset.setup:
            raise InvalidInputError(f"{dataset.name}: field setup: {dataset.setup.value}, but the result is for "
                                    f"{calibration.setup.value}")
        return Guess(m_T_camera=calibration.m_T_camera, intrinsics=calibration.intrinsics,
                     w_p_point=calibration.w_p_point, lens=guess_lens(dataset, calibration))
    ctx = Ctx(dataset.name)
    extra = doc.get("plan") if isinstance(doc.get("plan"), dict) else {}
    scale = 1.0 if dataset.length_unit == "m" else 1e-3
    if m_T_camera is None:
        if "hand_eye_guess" not in extra:
            raise ctx.fail("field plan.hand_eye_guess: missing; give --hand-eye-guess FILE or --result RESULT")
        m_T_camera = read_pose(ctx, extra["hand_eye_guess"], "plan.hand_eye_guess", scale)
    if dataset.camera is not None:
        intr = dataset.camera.intrinsics
    elif "intrinsics_guess" in extra:
        d = mapping(ctx, extra["intrinsics_guess"], "plan.intrinsics_guess")
        intr = Intrinsics.from_vector([number(ctx, d.get(k, 0.0 if k == "skew" else None), f"plan.intrinsics_guess.{k}")
                                       for k in Intrinsics.NAMES])
    else:
        raise ctx.fail("field camera: missing; the prediction needs the intrinsics: give camera in the dataset or "
                       "--result RESULT")
    lens = guess_lens(dataset)
    if "point_guess" in extra:
        pg = mapping(ctx, extra["point_guess"], "plan.point_guess")
        w_p = vector(ctx, pg.get("position"), 3, "plan.point_guess.position") * scale
    else:
        w_p = triangulate_point(dataset, m_T_camera, intr, lens)
    return Guess(m_T_camera=m_T_camera, intrinsics=intr, w_p_point=w_p, lens=lens)


def predict_file(path: str | os.PathLike, *, hand_eye_guess: str | os.PathLike | None = None,
                 result: str | os.PathLike | None = None) -> Prediction:
    """``fg-handeye predict``: the prediction for the capture or plan in ``path`` (with a result,
    in the camera model the result was fitted with)."""
    from ..io.result import load_result

    doc = files.read_document(path, "dataset file")
    ds = parse_dataset(doc, path)
    cal = load_result(result) if result is not None else None
    he = read_hand_eye_guess(hand_eye_guess) if hand_eye_guess is not None else None
    return predict_capture(ds, guess_for(ds, doc, m_T_camera=he, calibration=cal), camera=camera_setup(ds, cal))


__all__ = ["PREDICTION_VERSION", "PlanLayout", "Prediction", "guess_for", "layout", "predict_capture", "predict_file",
           "read_hand_eye_guess", "triangulate_point"]
