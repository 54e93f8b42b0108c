"""What a plan is, and how it is written: the plan (a dataset v1 without pixels), its prediction
beside it, and the CSV a robot script drives."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..io import files
from ..io.dataset import Dataset, dataset_to_document
from ..core.geometry import matrix_to_quat_xyzw
from .model import Guess
from .prediction import Prediction

Array = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class Plan:
    """A planned capture: the stations to command, where the point should appear, the prediction."""

    dataset: Dataset                       # stations with base_T_flange, no pixel
    guess: Guess
    expected_uv_px: Array                  # (n, 2) the point's pixel at each station, at the guess
    prediction: Prediction
    pool: dict[str, int] = field(default_factory=dict)     # candidates kept / drawn
    timings_s: dict[str, float] = field(default_factory=dict)
    request: str | None = None
    before: Prediction | None = None       # plan --add: the capture's prediction without the new stations
    #: the robust view's risk (an ellipsoid's: guess_sigma, or plan --add's): the expected number
    #: of stations whose point leaves the margin, and the image (first order); None: the worst case
    risk: tuple[float, float] | None = None

    def to_document(self) -> dict[str, Any]:
        """The plan: a dataset v1 without pixels, plus the spec-allowed extras ``plan`` (the guess)
        and ``expected_pixel`` per station."""
        doc = dataset_to_document(self.dataset)
        scale = 1.0 if self.dataset.length_unit == "m" else 1e3
        for st, uv in zip(doc["stations"], self.expected_uv_px):
            st.pop("pixel", None)
            st["expected_pixel"] = [float(v) for v in uv]
        setup = self.dataset.setup
        doc["plan"] = {
            "hand_eye_guess": {"frame": setup.hand_eye_frame,
                               "translation": [float(v) * scale for v in self.guess.m_T_camera[:3, 3]],
                               "quaternion_xyzw": [float(v) for v in matrix_to_quat_xyzw(self.guess.m_T_camera[:3, :3])]},
            "intrinsics_guess": self.guess.intrinsics.as_dict(),
            "point_guess": {"frame": setup.point_frame,
                            "position": [float(v) * scale for v in self.guess.w_p_point]},
            **({"request": self.request} if self.request else {}),
        }
        return doc


def prediction_path(plan_path: str | os.PathLike) -> Path:
    """``plan.yaml`` -> ``plan.prediction.yaml`` (``.json`` likewise)."""
    p = Path(plan_path)
    return p.with_name(f"{p.stem}.prediction{p.suffix or '.yaml'}")


def csv_text(base_T_flange: Array) -> str:
    """``x,y,z,qx,qy,qz,qw`` per station (a header line first): base_T_flange in metres, ROS
    quaternion order."""
    lines = ["x,y,z,qx,qy,qz,qw"]
    for T in base_T_flange:
        vals = list(T[:3, 3]) + list(matrix_to_quat_xyzw(T[:3, :3]))
        lines.append(",".join(repr(float(v)) for v in vals))
    return "\n".join(lines) + "\n"


def write_plan(p: Plan, path: str | os.PathLike, csv: str | os.PathLike | None = None) -> list[Path]:
    """Write the plan, its prediction beside it (and the CSV), each atomically; returns the paths."""
    path = Path(path)
    out = [path, prediction_path(path)]
    texts = [files.dump_document(p.to_document(), path), files.dump_document(p.prediction.to_document(), out[1])]
    if csv is not None:
        out.append(Path(csv))
        texts.append(csv_text(p.dataset.base_T_flange()))
    for target, text in zip(out, texts):
        files.write_text_atomic(target, text)
    return out


def summary_lines(p: Plan, *, added: bool = False) -> list[str]:
    """What ``fg-handeye plan`` prints of a plan: how many stations, what a phase gains (``plan
    --add``), the expected losses of view, and the prediction's summary."""
    what = "new stations to add to the capture" if added else "stations"
    out = [f"planned {len(p.dataset.stations)} {what} from {p.pool['candidates']} feasible candidates "
           f"in {p.timings_s['total']:.2f} s"]
    if p.before is not None:
        b, a = p.before, p.prediction
        out.append(f"the capture now ({b.stations} stations): hand-eye 1 sigma {b.sigma_rotation_deg():.3f} deg, "
                   f"{b.sigma_translation_mm():.2f} mm; with the new stations: {a.sigma_rotation_deg():.3f} deg, "
                   f"{a.sigma_translation_mm():.2f} mm (sqrt of the trace of each block)")
        out.append(f"phase gain: rotation 1 sigma x {b.sigma_rotation_deg() / a.sigma_rotation_deg():.2f} smaller, "
                   f"translation x {b.sigma_translation_mm() / a.sigma_translation_mm():.2f} smaller; calibrate "
                   f"the whole capture after it, then plan --add again while a phase still gains much")
    if p.risk is not None:
        out.append(f"the point kept in view with high probability under the guess' error bars: expected "
                   f"stations out of the margin {p.risk[0]:.3f}, out of the image {p.risk[1]:.4f} (first order)")
    out.append(p.prediction.summary())
    return out


__all__ = ["Plan", "csv_text", "prediction_path", "summary_lines", "write_plan"]
