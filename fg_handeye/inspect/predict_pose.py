"""``fg-handeye predict-pose``: where the robot is when it reports a pose, by a result's robot-error model.

Reads the result file's ``robot_error`` section (``docs/robot_error.md``) and applies it to
reported flange poses given on the command line (``--pose``, in ``import-folder``'s layouts and
units) or to a dataset's stations (``--dataset``): per pose, the kriged reached pose
``base_T_flange_reached = base_T_flange_reported Exp(xi)``, ``xi``'s mean and its covariance
(flange frame, rad and m), via :meth:`Calibration.reached_pose`.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..core.geometry import log_se3, matrix_to_quat_xyzw
from ..errors import InvalidInputError
from ..io.folder_import import POSE_LAYOUTS, POSE_UNITS, pose_from_numbers
from ..io.result import Calibration, load_result
from ..io.robot_error_file import PERTURBATION, XI_ORDER

Array = NDArray[np.float64]

FORMAT = "fg_handeye_pose_prediction"


def poses_from_arguments(values: list[list[str]], layout: str, unit: str) -> list[tuple[str, Array]]:
    """``--pose`` arguments (each a list of numbers as text) as ``(name, base_T_flange)``."""
    out = []
    for k, nums in enumerate(values, 1):
        where = f"--pose {k}"
        try:
            v = [float(x) for x in nums]
        except ValueError:
            bad = next(x for x in nums if not _is_number(x))
            raise InvalidInputError(f"{where}: {bad!r} is not a number (expected {POSE_LAYOUTS.get(layout, '?')} "
                                    f"numbers, {layout})") from None
        out.append((f"pose {k}", pose_from_numbers(v, layout, unit, where)))
    return out


def _is_number(x: str) -> bool:
    try:
        float(x)
    except ValueError:
        return False
    return True


def poses_from_dataset(path: str, cal: Calibration) -> list[tuple[str, Array]]:
    from ..io.dataset import load_dataset

    ds = load_dataset(path)
    if ds.setup is not cal.setup:
        raise InvalidInputError(f"{path}: field setup: the dataset is {ds.setup.value} but the result is "
                                f"{cal.setup.value}")
    return [(f"station {s.id}", s.base_T_flange) for s in ds.stations]


def _pose_doc(T: Array) -> dict[str, Any]:
    return {"translation": [float(v) for v in T[:3, 3]],
            "quaternion_xyzw": [float(v) for v in matrix_to_quat_xyzw(T[:3, :3])]}


def _vec(v: Array, fmt: str) -> str:
    return "[" + ", ".join(fmt.format(x) for x in v) + "]"


def predict(cal: Calibration, poses: list[tuple[str, Array]], source: str) -> tuple[list[str], dict[str, Any]]:
    """The printed lines and the document of the predictions at ``poses``."""
    at = cal.for_reached_poses()
    fit = cal.robot_error
    model = "smooth" if fit is not None else "independent"
    desc = fit.model.describe() if fit is not None else (
        f"independent {math.degrees(cal.robot_sigma_estimated[0]):.3g} deg / "
        f"{cal.robot_sigma_estimated[1] * 1e3:.3g} mm per axis: the reached pose is the reported one")
    lines = [f"robot-error model of {source}: {model}, {desc}",
             f"reached pose: {PERTURBATION}; xi = [{' '.join(XI_ORDER)}] in the flange frame; 1 sigma per axis"]
    if fit is not None and fit.m_T_camera is not None:
        lines.append(f"use the reached poses with the model's {cal.setup.hand_eye_frame} (not the result's hand_eye, "
                     f"which is for reported poses): translation {_vec(at.m_T_camera[:3, 3] * 1e3, '{:+.2f}')} mm, "
                     f"quaternion_xyzw {_vec(matrix_to_quat_xyzw(at.m_T_camera[:3, :3]), '{:+.6f}')}")
    rows = []
    for name, T in poses:
        reached, cov = cal.reached_pose(T)
        xi = log_se3(np.linalg.inv(T) @ reached)
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        lines.append(f"{name}: reported translation {_vec(T[:3, 3] * 1e3, '{:+.2f}')} mm, quaternion_xyzw "
                     f"{_vec(matrix_to_quat_xyzw(T[:3, :3]), '{:+.6f}')}")
        lines.append(f"  reached  translation {_vec(reached[:3, 3] * 1e3, '{:+.2f}')} mm, quaternion_xyzw "
                     f"{_vec(matrix_to_quat_xyzw(reached[:3, :3]), '{:+.6f}')}")
        lines.append(f"  xi: rotation {_vec(np.degrees(xi[:3]), '{:+.4f}')} deg +- {_vec(np.degrees(sd[:3]), '{:.4f}')}"
                     f", translation {_vec(xi[3:] * 1e3, '{:+.3f}')} mm +- {_vec(sd[3:] * 1e3, '{:.3f}')}")
        rows.append({"name": name, "reported": _pose_doc(T), "reached": _pose_doc(reached),
                     "xi": [float(v) for v in xi], "covariance": np.asarray(cov).tolist()})
    doc: dict[str, Any] = {FORMAT: 1, "result": source, "model": model, "perturbation": PERTURBATION,
                           "xi": list(XI_ORDER), "units": {"rotation": "rad", "translation": "m"}}
    if fit is not None and fit.m_T_camera is not None:
        doc["hand_eye"] = {"frame": cal.setup.hand_eye_frame, **_pose_doc(at.m_T_camera)}
        if at.w_T_target is not None:
            doc["target"] = {"frame": cal.target_frame, **_pose_doc(at.w_T_target)}
    doc["poses"] = rows
    return lines, doc


def run(args: argparse.Namespace) -> int:
    """The command (``cli.py`` dispatches here)."""
    from ..io.files import write_document

    if args.output is not None and not Path(args.output).parent.is_dir():
        raise InvalidInputError(f"{args.output}: cannot write: folder {Path(args.output).parent} does not exist")
    if (args.pose is None) == (args.dataset is None):
        raise InvalidInputError("predict-pose: give --pose (one or more) or --dataset, one of the two")
    if args.pose_layout not in POSE_LAYOUTS:
        raise InvalidInputError(f"--pose-layout: expected one of {', '.join(POSE_LAYOUTS)}, got {args.pose_layout!r}")
    if args.pose_unit not in POSE_UNITS:
        raise InvalidInputError(f"--pose-unit: expected m or mm, got {args.pose_unit!r}")
    cal = load_result(args.result)
    if cal.robot_error is None and cal.robot_sigma_estimated is None:
        raise InvalidInputError(f"{args.result}: field robot_error: missing (the calibration was given the robot's "
                                f"noise, or saw none, or calibrated one fixed point): no model to apply, the reached "
                                f"pose is the reported one")
    poses = (poses_from_arguments(args.pose, args.pose_layout, args.pose_unit) if args.pose is not None
             else poses_from_dataset(args.dataset, cal))
    lines, doc = predict(cal, poses, str(args.result))
    print("\n".join(lines))
    if args.output:
        write_document(doc, args.output)
        print(f"predictions written to {args.output}")
    return 0


def add_parser(sub: Any) -> None:
    """Register ``predict-pose`` on argparse's subparsers."""
    p = sub.add_parser("predict-pose", help="where the robot is when it reports a pose: the result's robot-error "
                       "model applied (the kriged reached pose and its covariance)")
    p.add_argument("result", help="result v1 file with a robot_error section")
    p.add_argument("--pose", nargs="+", action="append", metavar="N",
                   help="a reported base_T_flange (repeat for more), in --pose-layout's numbers")
    p.add_argument("--dataset", help="predict at every station of this dataset instead")
    p.add_argument("--pose-layout", default="xyz_qxyzw", help=f"the numbers of --pose: {', '.join(POSE_LAYOUTS)} "
                   f"(default xyz_qxyzw)")
    p.add_argument("--pose-unit", default="m", help="the unit of --pose's translation: m (default) or mm")
    p.add_argument("-o", "--output", help="write the predictions here (YAML, or JSON for .json)")
    p.set_defaults(func=run)


__all__ = ["add_parser", "run", "predict", "poses_from_arguments", "poses_from_dataset"]
