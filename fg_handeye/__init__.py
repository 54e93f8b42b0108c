"""fg_handeye: hand-eye calibration from one fixed point, with covariances you can bet on.

Public API (numpy and dataclasses only)::

    from fg_handeye import load_dataset, calibrate, simulate
    ds = load_dataset("data/eye_in_hand/dataset.yaml")
    cal = calibrate(ds)
    print(cal.summary()); cal.save("result.yaml")
"""

from __future__ import annotations

import logging

from .solve.pipeline import Options, calibrate
from .solve.closed_form import ClosedForm, closed_form
from .io.dataset import Dataset, Intrinsics, Setup, Station, load_dataset, save_dataset
from .errors import DegenerateMotionError, HandEyeError, InvalidInputError, OptimizationError
from .io.result import Calibration, load_result
from .sim.point import Truth, simulate

__version__ = "0.1.0"

__all__ = [
    "Calibration", "ClosedForm", "Dataset", "DegenerateMotionError", "HandEyeError", "Intrinsics",
    "InvalidInputError", "OptimizationError", "Options", "Setup", "Station", "Truth", "calibrate",
    "closed_form", "load_dataset", "load_result", "save_dataset", "simulate", "__version__",
]

logging.getLogger(__name__).addHandler(logging.NullHandler())
