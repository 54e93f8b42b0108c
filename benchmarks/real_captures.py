"""Every real capture in ../shared/datasets/: leave-one-out at the reported pose, side by side.

Each capture is imported with ``fg-handeye import-folder`` (its layout in :data:`RECIPES`) and
its corners found with ``fg-handeye detect``, into a temporary folder (nothing is copied into
the repository).  A folder of ../shared/datasets/ without a recipe is named and skipped.

Per capture and per method, leave-one-out over stations: calibrate without station i, then
predict station i's corners at its REPORTED pose from what the method's result file holds (the
hand-eye, the board's pose and the camera: nothing kept in memory), RMS [px] over every
held-out corner of every fold.  The methods:

- OpenCV's seven: ``cv2.calibrateCamera`` on the training stations (k3 held at 0), PnP, then
  ``calibrateHandEye`` TSAI / PARK / HORAUD / ANDREFF / DANIILIDIS (the board: the mean of its
  per-station poses in the base) and ``calibrateRobotWorldHandEye`` SHAH / LI (their own board
  pose): ``fg_handeye/vision/opencv_handeye.py``, what ``fg-handeye opencv -o`` writes;
- a plain joint fit: every corner, pixel noise only, the poses as reported (least squares over
  the hand-eye, the board pose and, "camera free", fx fy cx cy k1 k2 p1 p2 with skew and k3 at 0,
  from TSAI and calibrateCamera's camera; "camera held": calibrateCamera's camera fixed);
- fg_handeye (``calibrate``, the defaults: lens, pixel and robot noise estimated), "camera
  free", and "camera held": calibrateCamera's camera and lens of the training stations given as
  the dataset's ``camera``, held fixed, as a factory camera would be.  Its result is saved and
  read back (``load_result``) before predicting;
- "fg + robot model": the same result file with its robot-error model applied (the file's
  ``robot_error`` section, docs/robot_error.md): the held-out station predicted at its kriged
  reached pose (``Calibration.reached_pose``) with the model's joint estimate
  (``Calibration.for_reached_poses``), where the fold's calibration found a smooth robot error;
  and the held-out corners' chi-square per degree of freedom against the covariance the file
  predicts for them (``validate.predict_station``: 1 is honest), with the model and without it
  (the result's hand-eye at the reported pose, the model's per-station noise as independent).

Also: each method's in-sample reprojection RMS on every station, the wall time of one fit
(mean over the folds; the OpenCV methods include calibrateCamera and PnP, the plain fit its
TSAI start), and ``fg-handeye validate``'s consistency (1 is honest; its 3-sigma range) with
the camera free and held.

    python benchmarks/real_captures.py [--captures ur5_checkerboard_chjohnkim ...] [--fast] [--folds N]
                                       [--no-validate] [--camera-free-only]

``--fast``: 3 folds per capture (stations spread over the capture) and validate, camera free
only, on 3 folds: 12 fg_handeye fits per capture (one took 28-37 s on the UR5 and 86-109 s on
the KUKA on the loaded 2-core machine of RESULTS.md).  Without it every station is held out once and validate runs its default folds.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fg_handeye import cli
from fg_handeye.core.camera import make_lens, project
from fg_handeye.io.dataset import CameraPrior, Dataset, Intrinsics, load_dataset, moving_frame
from fg_handeye.core.geometry import exp_se3, inv_T
from fg_handeye.io.result import load_result
from fg_handeye.vision.opencv_handeye import CameraModel, opencv_inputs, run_method, METHODS

ROOT = Path(__file__).resolve().parents[1]
DATASETS = ROOT / ".." / "shared" / "datasets"
if not DATASETS.is_dir():   # a git worktree: /work/wt-NAME
    DATASETS = ROOT.parent / "shared" / "datasets"


@dataclass(frozen=True)
class Recipe:
    """How one capture folder is imported: the folder holding the images, and import-folder's options."""

    folder: str
    args: tuple[str, ...]


#: the shared captures and their layouts (their SOURCE.txt give the formats)
RECIPES = {
    "ur5_checkerboard_chjohnkim": Recipe("sample_data", (
        "--setup", "eye_in_hand", "--layout", "per-image", "--image-glob", "*.jpg", "--pose-suffix", "_robot_pose.txt",
        "--pose-layout", "xyz_qxyzw", "--pose-unit", "m",
        "--target", "checkerboard", "--cols", "11", "--rows", "9", "--square", "0.0424")),
    "kuka_checkerboard_rwhe": Recipe("images", (
        "--setup", "eye_in_hand", "--layout", "pose-list", "--poses", "../RobotPosesVec.txt", "--image-glob", "*.png",
        "--pose-layout", "matrix16", "--pose-unit", "m",
        "--target", "checkerboard", "--cols", "24", "--rows", "17", "--square", "0.015")),
}


def captures(root: Path = DATASETS) -> tuple[list[str], dict[str, str]]:
    """The capture folders under ``root`` that have a recipe, and the others with why they are skipped."""
    names = sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []
    return [n for n in names if n in RECIPES], {n: "no import recipe in benchmarks/real_captures.py" for n in names
                                                if n not in RECIPES}


def import_capture(name: str, out_dir: Path, root: Path = DATASETS, workers: int = 2) -> tuple[Dataset, list[str]]:
    """``fg-handeye import-folder`` then ``fg-handeye detect`` on one shared capture: the dataset with
    its corners (written in ``out_dir``) and what the two commands printed."""
    recipe = RECIPES[name]
    raw, found = out_dir / f"{name}.yaml", out_dir / f"{name}_corners.yaml"
    lines = []
    for argv in (["import-folder", str(root / name / recipe.folder), "-o", str(raw), *recipe.args],
                 ["detect", str(raw), "-o", str(found), "--workers", str(workers)]):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code = cli.main(argv)
        lines += buf.getvalue().splitlines()
        if code != 0:
            raise RuntimeError(f"fg-handeye {argv[0]} failed on {name} (exit {code}): {' '.join(lines)}")
    return load_dataset(found), lines


# --------------------------------------------------------------------------- predictions and fits


@dataclass(frozen=True)
class Answer:
    """What a method's result file gives: the hand-eye, the board's pose, the camera."""

    m_T_camera: np.ndarray
    w_T_target: np.ndarray
    K5: np.ndarray            # fx fy skew cx cy
    lens: object              # fg_handeye.core.camera.Lens or None
    #: a result read back from its file whose robot-error model is applied: each station is
    #: predicted at ``cal.reached_pose`` (the kriged reached pose) with ``cal.for_reached_poses()``
    cal: object = None


def camera_answer(cam: CameraModel) -> tuple[np.ndarray, object]:
    return cam.intrinsics.vector(), make_lens("plumb_bob", np.asarray(cam.distortion, float))


def predict(ds: Dataset, i: int, a: Answer) -> np.ndarray:
    """Station i's corners (k, 2) [px] at its reported pose from an answer."""
    st = ds.stations[i]
    T = st.base_T_flange if a.cal is None else a.cal.reached_pose(st.base_T_flange)[0]
    c_T_t = inv_T(moving_frame(ds.setup, T) @ a.m_T_camera) @ a.w_T_target
    p = ds.target.points_target(st.corners[:, 0].astype(int))
    return project(p @ c_T_t[:3, :3].T + c_T_t[:3, 3], a.K5, a.lens)


def residuals(ds: Dataset, idx: list[int], a: Answer) -> np.ndarray:
    return np.concatenate([predict(ds, i, a) - ds.stations[i].corners[:, 1:] for i in idx])


def rms(r: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(r ** 2, axis=1))))


def solve_opencv(ds: Dataset, idx: list[int]) -> tuple[dict[str, tuple[Answer, float]], CameraModel]:
    """OpenCV's seven methods on the stations idx: {name: (answer, seconds)} and calibrateCamera's camera."""
    t0 = time.perf_counter()
    inputs = opencv_inputs(ds, idx=idx)
    t_in = time.perf_counter() - t0
    K5, lens = camera_answer(inputs.camera)
    out = {}
    for m in METHODS:
        t1 = time.perf_counter()
        r = run_method(inputs, m)
        out[m.upper()] = (Answer(r.m_T_camera, r.w_T_target, K5, lens), t_in + time.perf_counter() - t1)
    return out, inputs.camera


def plain_fit(ds: Dataset, idx: list[int], start: Answer, hold_camera: bool) -> Answer:
    """Least squares over every corner of the stations idx, pixel noise only, poses as reported: the
    hand-eye and the board pose (right perturbations of the start), and unless ``hold_camera`` fx fy
    cx cy k1 k2 p1 p2 (skew and k3 at 0, calibrateCamera's model)."""
    from scipy.optimize import least_squares

    w_T_m = [moving_frame(ds.setup, ds.stations[i].base_T_flange) for i in idx]
    pts = [ds.target.points_target(ds.stations[i].corners[:, 0].astype(int)) for i in idx]
    obs = np.concatenate([ds.stations[i].corners[:, 1:] for i in idx])
    c0 = np.asarray(start.lens.coefficients, float)

    def unpack(p: np.ndarray) -> Answer:
        X, W = start.m_T_camera @ exp_se3(p[:6]), start.w_T_target @ exp_se3(p[6:12])
        if hold_camera:
            return Answer(X, W, start.K5, start.lens)
        fx, fy, cx, cy = p[12:16]
        return Answer(X, W, np.array([fx, fy, 0.0, cx, cy]), make_lens("plumb_bob", [*p[16:20], 0.0]))

    def res(p: np.ndarray) -> np.ndarray:
        a = unpack(p)
        uv = []
        for T, q in zip(w_T_m, pts):
            c_T_t = inv_T(T @ a.m_T_camera) @ a.w_T_target
            uv.append(project(q @ c_T_t[:3, :3].T + c_T_t[:3, 3], a.K5, a.lens))
        return (np.concatenate(uv) - obs).ravel()

    p0 = np.zeros(12) if hold_camera else np.concatenate([np.zeros(12), start.K5[[0, 1, 3, 4]], c0[:4]])
    sol = least_squares(res, p0, method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12)
    return unpack(sol.x)


def solve_fg(ds: Dataset, idx: list[int], tmp: Path, camera: CameraModel | None = None) -> tuple[Answer, Answer | None]:
    """fg_handeye's calibration on the stations idx (the camera held where given), saved and read
    back: the answer at the reported poses (the result's hand-eye, board and camera), and the one
    with the result's robot-error model applied (None where the result has no smooth model)."""
    from fg_handeye.solve.pipeline import calibrate

    sub = replace(ds, stations=tuple(ds.stations[i] for i in idx))
    if camera is not None:
        K5, lens = camera_answer(camera)
        sub = replace(sub, camera=CameraPrior(intrinsics=Intrinsics.from_vector(K5), sigma=None, lens=lens))
    path = tmp / "fold_result.yaml"
    calibrate(sub).save(path)
    cal = load_result(path)
    bare = Answer(cal.m_T_camera, cal.w_T_target, cal.intrinsics.vector(), cal.lens)
    if cal.robot_error is None:
        return bare, None
    at = cal.for_reached_poses()
    return bare, Answer(at.m_T_camera, at.w_T_target, at.intrinsics.vector(), at.lens, cal=cal)


def held_out_chi2(ds: Dataset, i: int, a: Answer, with_model: bool) -> tuple[float, int] | None:
    """Station i's corners against the covariance the result file predicts for them (``validate``'s
    statistic, ``solve/validate.py``): with the robot-error model (the kriged pose's covariance
    included), or without it (the result's hand-eye at the reported pose, the model's per-station
    noise as independent)."""
    from fg_handeye.solve.validate import predict_station

    cal = a.cal if with_model else replace(a.cal, robot_error=None)
    got = predict_station(ds, cal, i)
    if got is None:
        return None
    obs, hat, C = got
    e = (obs - hat).ravel()
    return float(e @ np.linalg.solve(C, e)), len(e)


# --------------------------------------------------------------------------- one capture


def held_camera_dataset(ds: Dataset, cam: CameraModel) -> Dataset:
    K5, lens = camera_answer(cam)
    return replace(ds, camera=CameraPrior(intrinsics=Intrinsics.from_vector(K5), sigma=None, lens=lens))


def run_capture(name: str, ds: Dataset, folds: list[int], tmp: Path, validate_folds: int | None,
                lines: list[str], run_validate: bool = True, validate_held: bool = True, free_only: bool = False
                ) -> None:
    from fg_handeye.solve.validate import validate

    n = len(ds.stations)
    every = list(range(n))
    n_corners = sum(len(s.corners) for s in ds.stations if s.corners is not None)
    print(f"\n### {name}: {n} stations, {n_corners} corners, {ds.image_size[0]} x {ds.image_size[1]}, {ds.setup.value}")
    for line in lines:
        print(f"  {line.strip()}")
    loo: dict[str, list[np.ndarray]] = {}
    secs: dict[str, list[float]] = {}
    chi2: dict[tuple[str, bool], list[tuple[float, int]]] = {}

    def solvers(idx: list[int]) -> dict[str, tuple[Answer, float]]:
        out, cam = solve_opencv(ds, idx)
        tsai, t_tsai = out["TSAI"]
        for hold, label in ((False, "plain joint fit, camera free"), (True, "plain joint fit, camera held")):
            t0 = time.perf_counter()
            out[label] = (plain_fit(ds, idx, tsai, hold), t_tsai + time.perf_counter() - t0)
        for c, label in ((None, "fg_handeye, camera free"), (cam, "fg_handeye, camera held")):
            if free_only and c is not None:
                continue
            t0 = time.perf_counter()
            bare, kriged = solve_fg(ds, idx, tmp, c)
            out[label] = (bare, time.perf_counter() - t0)
            if kriged is not None:
                out[label.replace("fg_handeye,", "fg + robot model,")] = (kriged, out[label][1])
        return out

    t_all = time.perf_counter()
    for k, i in enumerate(folds):
        rest = [j for j in every if j != i]
        for label, (a, t) in solvers(rest).items():
            loo.setdefault(label, []).append(residuals(ds, [i], a))
            secs.setdefault(label, []).append(t)
            if a.cal is not None:    # the held-out corners against the covariance the file predicts
                for with_model in (True, False):
                    got = held_out_chi2(ds, i, a, with_model)
                    if got is not None:
                        chi2.setdefault((label, with_model), []).append(got)
        print(f"  fold {k + 1}/{len(folds)} (held out {ds.stations[i].id}) done, {time.perf_counter() - t_all:.0f} s",
              file=sys.stderr, flush=True)
    full = solvers(every)
    _, cam_all = solve_opencv(ds, every)
    print(f"  calibrateCamera on all {n}: RMS {cam_all.rms_px:.3f} px, fx {cam_all.intrinsics.fx:.1f} "
          f"fy {cam_all.intrinsics.fy:.1f} cx {cam_all.intrinsics.cx:.1f} cy {cam_all.intrinsics.cy:.1f}")
    held_ids = ", ".join(ds.stations[i].id for i in folds) if len(folds) < n else "every station"
    print(f"  leave-one-out over {len(folds)} folds ({held_ids}); LOO px: the held-out station's corners at its "
          f"reported pose from the result alone; in-sample px: all stations, the fit on all")
    print(f"  {'method':<30} {'LOO px':>8} {'in-sample px':>12} {'s per fit':>9}")
    best_cv = min((rms(np.concatenate(loo[m])), m) for m in METHODS)
    for label, rs in loo.items():
        ins = rms(residuals(ds, every, full[label][0])) if label in full else float("nan")
        print(f"  {label:<30} {rms(np.concatenate(rs)):>8.3f} {ins:>12.3f} {np.mean(secs[label]):>9.2f}"
              + ("" if len(rs) == len(folds) else f"  ({len(rs)} of {len(folds)} folds had a smooth model)"))
    for label in [k for k in loo if k.startswith("fg + robot model")]:
        base = label.replace("fg + robot model,", "fg_handeye,")
        held = [j for j, r in enumerate(loo[label])]
        print(f"  {label}: through the result file, at the kriged pose of the held-out station: "
              f"{rms(np.concatenate(loo[label])) / best_cv[0]:.3f}x the best OpenCV method (target <= 0.5), "
              f"{rms(np.concatenate(loo[label])) / rms(np.concatenate(loo[base])):.3f}x the bare hand-eye"
              + ("" if len(held) == len(folds) else " (on all folds where a model was found)"))
        for with_model in (True, False):
            got = chi2.get((label, with_model), [])
            if got:
                dof = sum(k for _, k in got)
                half = 3.0 * np.sqrt(2.0 / dof)
                print(f"    held-out corners' chi-square / dof against the file's predicted covariance, "
                      f"{'with the model' if with_model else 'bare hand-eye at the reported pose'}: "
                      f"{sum(d for d, _ in got) / dof:.3f} (3-sigma range {1 - half:.3f}-{1 + half:.3f}; "
                      f"per fold {', '.join(f'{d / k:.2f}' for d, k in got)})")
    def ratio(a: str, b: str) -> str:
        return f"{rms(np.concatenate(loo[a])) / rms(np.concatenate(loo[b])):.3f}x" if a in loo else "-"

    print(f"  best OpenCV: {best_cv[1]} {best_cv[0]:.3f} px; fg_handeye / best OpenCV: camera free "
          f"{rms(np.concatenate(loo['fg_handeye, camera free'])) / best_cv[0]:.3f}x, camera held "
          f"{ratio('fg_handeye, camera held', best_cv[1])}; / the plain joint fit "
          f"(same camera): free {ratio('fg_handeye, camera free', 'plain joint fit, camera free')}, "
          f"held {ratio('fg_handeye, camera held', 'plain joint fit, camera held')}")
    todo = [("camera free", ds)] + ([("camera held (calibrateCamera on all stations)", held_camera_dataset(ds, cam_all))]
                                    if validate_held else [])
    for label, d in todo if run_validate else ():
        t0 = time.perf_counter()
        v = validate(d, folds=validate_folds)
        print(f"  validate, {label}: consistency {v.consistency:.3f} (3-sigma range {v.expected_range[0]:.3f}-"
              f"{v.expected_range[1]:.3f}), {len(v.stations)} stations held out, {time.perf_counter() - t0:.0f} s")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DATASETS, help="the folder of captures (default ../shared/datasets)")
    p.add_argument("--captures", nargs="+", metavar="NAME", help="only these captures (folder names)")
    p.add_argument("--fast", action="store_true", help="3 folds per capture, validate (camera free) on 3 folds")
    p.add_argument("--folds", type=int, help="this many leave-one-out folds per capture (stations spread over it)")
    p.add_argument("--no-validate", action="store_true", help="leave validate out (it refits the capture 2 x its folds)")
    p.add_argument("--camera-free-only", action="store_true", help="fg_handeye with the camera free only (half "
                   "its fits)")
    p.add_argument("--validate-folds", type=int, help="validate's folds (default its own: leave-one-out up to 20 "
                   "stations; --fast: 3)")
    args = p.parse_args(argv)
    names, skipped = captures(args.data)
    if args.captures:
        unknown = [c for c in args.captures if c not in names]
        if unknown:
            print(f"--captures: {', '.join(unknown)} not among the captures with a recipe in {args.data} "
                  f"({', '.join(names) or 'none'})", file=sys.stderr)
            return 2
        names = args.captures
    for n, why in skipped.items():
        print(f"skipped {n}: {why}")
    if not names:
        print(f"no capture with a recipe in {args.data}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            t1 = time.perf_counter()
            ds, lines = import_capture(name, Path(tmp), args.data)
            lines.append(f"imported and detected in {time.perf_counter() - t1:.0f} s")
            n = len(ds.stations)
            k = args.folds or (3 if args.fast else n)
            folds = sorted({int(round(x)) for x in np.linspace(0, n - 1, min(k, n))})
            run_capture(name, ds, folds, Path(tmp), args.validate_folds or (3 if args.fast else None), lines,
                        not args.no_validate, validate_held=not args.fast, free_only=args.camera_free_only)
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
