"""The command line: argparse subcommands over the package's pure functions.

Exit codes: 0 success; 2 bad input (unreadable file, wrong field, inconsistent values);
3 data that cannot determine the answer; 1 anything else.  Errors are one line on stderr;
no result file is written or overwritten on failure (results are written atomically, last).
"""

from __future__ import annotations

import argparse
import logging
import sys
from importlib import resources
from pathlib import Path

from threadpoolctl import threadpool_limits

from .errors import HandEyeError, InvalidInputError

log = logging.getLogger("fg_handeye")

SAMPLE = "eye_in_hand_images/dataset.yaml"


def sample_path(name: str = SAMPLE) -> Path:
    """Path of a bundled sample dataset (``data/`` in the source tree, ``fg_handeye.data`` installed)."""
    return Path(str(resources.files("fg_handeye.data").joinpath(name)))


def _check_output(path: str | None) -> None:
    if path is None:
        return
    folder = Path(path).parent
    if not folder.is_dir():
        raise InvalidInputError(f"{path}: cannot write: folder {folder} does not exist")


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from .solve.pipeline import Options, calibrate
    from .io.dataset import load_dataset

    path = Path(args.dataset) if args.dataset else sample_path()
    if not args.dataset:
        log.info("no dataset given: calibrating the bundled sample %s", path)
    _check_output(args.output)
    _check_output(args.rerun)
    _check_output(args.report)
    ds = load_dataset(path)
    if args.camera_info:
        from .io.dataset import with_camera_info

        ds = with_camera_info(ds, args.camera_info)
    if args.translation_tol_deg is not None and not args.translation_tol_deg > 0:
        raise InvalidInputError(f"--translation-tol-deg: expected a positive angle, got {args.translation_tol_deg:g}")
    board = getattr(ds.target, "type", None) in ("checkerboard", "charuco")
    if ds.marker is None and not board and any(s.image is not None and s.uv_px is None for s in ds.stations):
        raise InvalidInputError(f"{path}: its stations give images but the dataset has neither a marker section "
                                f"(a fixed point) nor a checkerboard or charuco target: say what to find in them")
    cal = calibrate(ds, Options(robust=not args.no_robust, workers=args.workers,
                                progress=_progress(args), translation_tol_deg=args.translation_tol_deg,
                                distortion=args.distortion))
    if args.output:
        cal.save(args.output)
    print(cal.summary())
    if args.output:
        print(f"result written to {args.output}")
    if args.rerun or args.spawn or args.connect:
        from .inspect.rerun import record

        record(ds, cal, save=args.rerun, spawn=args.spawn, connect=args.connect)
        if args.rerun:
            print(f"recording written to {args.rerun}")
    if args.report:
        from .inspect.report import write_report

        print(f"report written to {write_report(cal, args.report, ds)}")
    return 0


def _progress(args: argparse.Namespace) -> bool:
    return not args.quiet and sys.stderr.isatty()


def _cmd_detect(args: argparse.Namespace) -> int:
    import os
    from dataclasses import replace

    from .solve.pipeline import detect_dataset
    from .io.dataset import load_dataset, save_dataset

    _check_output(args.output)
    ds = load_dataset(args.dataset)
    if ds.marker is None and ds.target is not None:  # a board: vision/board.py
        return _detect_board(args, ds)
    if ds.marker is None:
        raise InvalidInputError(f"{args.dataset}: field marker: missing; it says what to detect in the images")
    todo = [s for s in ds.stations if s.image is not None and (s.uv_px is None or args.force)]
    if args.force:
        ds = replace(ds, stations=tuple(replace(s, uv_px=None) if s.image is not None else s for s in ds.stations))
    out, reasons = detect_dataset(ds, workers=args.workers, progress=_progress(args))
    # image paths stay valid from the output's folder
    src, dst = Path(args.dataset).resolve().parent, Path(args.output).resolve().parent
    stations = tuple(replace(s, image=os.path.relpath(src / s.image, dst)) if s.image else s for s in out.stations)
    save_dataset(replace(out, stations=stations), args.output)
    print(f"detected the marker in {len(todo) - len(reasons)} of {len(todo)} images; wrote {args.output}")
    for sid, why in reasons.items():
        print(f"  {sid}: {why}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from .solve.pipeline import Options
    from .io.dataset import load_dataset
    from .solve.validate import validate

    if args.folds is not None and args.folds < 2:
        raise InvalidInputError(f"--folds: expected at least 2, got {args.folds}")
    ds = load_dataset(args.dataset)
    tty = sys.stderr.isatty()

    def progress(done: int, total: int) -> None:   # one line: rewritten in place on a terminal
        if tty or done == 1:
            end = "\n" if done == total or not tty else ""
            print(f"\rvalidate: {done} of {total} calibrations (all stations, then each fold)", end=end,
                  file=sys.stderr, flush=True)

    res = validate(ds, Options(distortion=args.distortion, workers=args.workers), folds=args.folds,
                   progress=None if args.quiet else progress)
    print(res.summary())
    if args.verbose:
        for h in res.stations:
            print(f"  {h.station}: statistic {h.statistic:.2f} over {h.dof} dof, RMS {h.rms_px:.3f} px"
                  + ("" if h.rms_bare_px is None else f"; without the robot-error model {h.statistic_bare:.2f}, "
                     f"RMS {h.rms_bare_px:.3f} px"))
        for msg, k in res.logged:
            print(f"  logged {k}x: {msg}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from .io.dataset import load_dataset
    from .inspect.report import write_report
    from .io.result import load_result

    _check_output(args.output)
    cal = load_result(args.result)
    ds = load_dataset(args.dataset) if args.dataset else None
    print(f"report written to {write_report(cal, args.output, ds)}")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .sim.point import simulate, write_simulation

    try:
        w, h = (int(v) for v in args.image_size.lower().split("x"))
    except ValueError:
        raise InvalidInputError(f"--image-size: expected WIDTHxHEIGHT, got {args.image_size!r}") from None
    for name in ("translations", "rotations"):
        if getattr(args, name) < 0:
            raise InvalidInputError(f"--{name}: expected a non-negative count")
    if args.sigma < 0:
        raise InvalidInputError("--sigma: expected a non-negative pixel noise")
    lens = _distortion_arg(args.distortion)
    if lens is None and args.distortion_in_file != "none":
        raise InvalidInputError(f"--distortion-in-file {args.distortion_in_file}: needs --distortion MODEL:c1,c2,...")
    if lens is not None and args.camera_in_file != "none":
        raise InvalidInputError(f"--camera-in-file {args.camera_in_file}: with --distortion, --distortion-in-file "
                                f"says what the dataset gives of the camera")
    ds, truth = simulate(setup=args.setup, seed=args.seed, n_translations=args.translations,
                         n_rotations=args.rotations, sigma_px=args.sigma, image_size=(w, h),
                         length_unit=args.unit, shuffle=args.shuffle, hints=not args.no_hints,
                         write_pixel_sigma=not args.no_pixel_sigma, distance_m=args.distance,
                         lens=lens, lens_in_file=args.distortion_in_file, motion=args.motion,
                         camera_in_file=args.camera_in_file)
    name = "dataset.json" if args.json else "dataset.yaml"
    images = None
    if args.images:
        from .io.dataset import Marker
        from .sim.point import ImageOptions

        marker = (Marker(type="aruco", dictionary="DICT_4X4_50", id=0) if args.marker == "aruco"
                  else Marker(type="dot", polarity="dark"))
        images = ImageOptions(marker=marker, marker_px=args.marker_px, blur_sigma_px=args.blur,
                              noise_sigma=args.noise, image_format=args.image_format)
    ds_path, truth_path = write_simulation(args.output, ds, truth, dataset_name=name, images=images)
    print(f"wrote {ds_path} ({len(ds.stations)} stations) and {truth_path}")
    return 0


def _distortion_arg(text: str | None):
    """``--distortion MODEL:c1,c2,...`` (e.g. ``plumb_bob:-0.28,0.19,0,0,0``) as a Lens."""
    from .core.camera import make_lens

    if text is None:
        return None
    model, sep, values = text.partition(":")
    try:
        coefficients = [float(v) for v in values.split(",")] if sep and values.strip() else []
    except ValueError:
        raise InvalidInputError(f"--distortion: expected MODEL:c1,c2,... with numbers, got {text!r}") from None
    try:
        return make_lens(model.strip(), coefficients)
    except ValueError as e:
        raise InvalidInputError(f"--distortion: {e}") from None


def _cmd_import_bag(args: argparse.Namespace) -> int:
    from .io.dataset import Marker, Setup
    from .ros.bag import ImportOptions, import_bag

    marker = None
    if args.marker == "aruco":
        marker = Marker(type="aruco", dictionary=args.dictionary, id=args.marker_id)
    elif args.marker == "dot":
        marker = Marker(type="dot", polarity=args.polarity)
    if args.marker == "aruco" and not args.dictionary.startswith("DICT_"):
        raise InvalidInputError(f"--dictionary: expected an OpenCV dictionary name such as DICT_4X4_50, "
                                f"got {args.dictionary!r}")
    target = None
    if args.target:
        if args.target_cols is None or args.target_rows is None or args.target_square is None:
            raise InvalidInputError("--target: give --target-cols, --target-rows and --target-square")
        target = {"type": args.target, "cols": args.target_cols, "rows": args.target_rows,
                  "square": args.target_square}
        if args.target == "charuco":
            if args.target_marker is None:
                raise InvalidInputError("--target charuco: give --target-marker (the marker side, m)")
            target.update(marker=args.target_marker, dictionary=args.target_dictionary)
    for name in ("still_mm", "still_deg", "min_still_s", "max_offset_ms"):
        if not getattr(args, name) > 0:
            raise InvalidInputError(f"--{name.replace('_', '-')}: expected a positive number")
    opts = ImportOptions(setup=Setup(args.setup), image_topic=args.image_topic,
                         camera_info_topic=args.camera_info_topic, pose_topic=args.pose_topic,
                         base_frame=args.base_frame, flange_frame=args.flange_frame, still_mm=args.still_mm,
                         still_deg=args.still_deg, min_still_s=args.min_still_s,
                         max_offset_ms=args.max_offset_ms, marker=marker, target=target, force=args.force)
    print(import_bag(args.bag, args.output, opts).summary())
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .io.export import export
    from .io.files import write_text_atomic
    from .io.result import load_result

    _check_output(args.output)
    out = export(load_result(args.result), args.fmt, parent_frame=args.parent_frame, child_frame=args.child_frame)
    if args.output:
        write_text_atomic(args.output, out.text)
        print(f"{out.format}: {out.parent_frame} -> {out.child_frame} written to {args.output}")
    else:
        sys.stdout.write(out.text)
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from .plan import load_request, plan, plan_additions, summary_lines, write_plan

    if args.add is None and args.request is None:
        raise InvalidInputError("plan: give a REQUEST, or --add N --from DATASET --result RESULT")
    if args.add is not None and (args.source is None or args.result is None):
        raise InvalidInputError("plan --add: needs --from DATASET and --result RESULT (the capture and its calibration)")
    if args.add is None and (args.source is not None or args.result is not None):
        raise InvalidInputError("plan: --from and --result go with --add N")
    for out in (args.output, args.csv):
        _check_output(out)
    request = load_request(args.request) if args.request is not None else None
    if args.add is not None:
        from .io.dataset import load_dataset
        from .io.result import load_result

        p = plan_additions(load_dataset(args.source), load_result(args.result), args.add, request=request,
                           seed=args.seed, criterion=args.criterion)
    else:
        p = plan(request, seed=args.seed, criterion=args.criterion)
    written = write_plan(p, args.output, args.csv)
    print("\n".join(summary_lines(p, added=args.add is not None)))
    print("wrote " + ", ".join(str(w) for w in written))
    return 0


def _cmd_predict(args: argparse.Namespace) -> int:
    from .io.files import write_document
    from .plan import predict_file

    _check_output(args.output)
    if args.hand_eye_guess is not None and args.result is not None:
        raise InvalidInputError("predict: give --hand-eye-guess or --result, not both")
    pred = predict_file(args.dataset, hand_eye_guess=args.hand_eye_guess, result=args.result)
    print(pred.summary())
    if args.output:
        write_document(pred.to_document(), args.output)
        print(f"prediction written to {args.output}")
    return 0


def _add_plan_parsers(sub: argparse._SubParsersAction) -> None:
    pl = sub.add_parser("plan", help="plan the stations to command, and predict their accuracy")
    pl.add_argument("request", nargs="?", help="plan request (shared/spec/plan-v1.md; YAML or JSON)")
    pl.add_argument("-o", "--output", required=True, help="the plan (a dataset v1 without pixels); the "
                    "prediction goes beside it (plan.prediction.yaml)")
    pl.add_argument("--csv", metavar="FILE", help="also write x,y,z,qx,qy,qz,qw per station (base_T_flange, m)")
    pl.add_argument("--add", type=int, metavar="N", help="plan N stations that most improve an existing capture")
    pl.add_argument("--from", dest="source", metavar="DATASET", help="with --add: the capture")
    pl.add_argument("--result", metavar="RESULT", help="with --add: its calibration (the guess)")
    pl.add_argument("--seed", type=int, default=0, help="seed of the candidate pool (default 0)")
    pl.add_argument("--criterion", choices=("minimax", "distance", "balanced"), default="minimax",
                    help="what the stations minimise: minimax (default), the hand-eye rotation's and "
                         "translation's variance improved by the same factor over a typical capture; distance, "
                         "the hand-eye error's mean-square displacement at the working distance; balanced, the "
                         "sum of the two variances each relative to a typical capture's (docs/plan.md)")
    pl.set_defaults(func=_cmd_plan)
    pr = sub.add_parser("predict", help="predict the accuracy of a capture or a plan (no pixels needed)")
    pr.add_argument("dataset", help="dataset v1 or plan")
    pr.add_argument("-o", "--output", help="write the prediction here (YAML, or JSON for .json)")
    pr.add_argument("--hand-eye-guess", metavar="FILE", help="{translation, quaternion_xyzw} (or a plan request)")
    pr.add_argument("--result", metavar="RESULT", help="take the hand-eye, intrinsics and point from a result")
    pr.set_defaults(func=_cmd_predict)
# --------------------------------------------------------------------------- boards (issue 10)


def _save_with_images(ds, source: Path, output: str) -> None:
    """Save a dataset to ``output`` with its image paths made relative to the output's folder."""
    import os
    from dataclasses import replace

    from .io.dataset import dataset_to_document, save_dataset
    from .io.files import write_document

    src, dst = source.resolve().parent, Path(output).resolve().parent
    stations = tuple(replace(s, image=os.path.relpath(src / s.image, dst)) if s.image else s for s in ds.stations)
    out = replace(ds, stations=stations, path=Path(output))
    if ds.target is None:
        save_dataset(out, output)
        return
    # a board station has no fixed point's pixel: the key is left out, not written null (a null pixel
    # means "skip this station" in dataset-v1.md)
    doc = dataset_to_document(out)
    for st in doc["stations"]:
        if st.get("pixel", 0) is None:
            del st["pixel"]
    write_document(doc, output)


def _found_by(ds) -> str:  # noqa: ANN001
    """`` (by findChessboardCornersSB 27, findChessboardCornersSB on the negative 1)``: which
    detector found the board, from the stations' detection status (``"ok: <detector>"``)."""
    from collections import Counter

    by = Counter(s.detection["status"][4:] for s in ds.stations
                 if s.detection and str(s.detection.get("status", "")).startswith("ok: "))
    return f" (by {', '.join(f'{k} {v}' for k, v in by.items())})" if by else ""


def _detect_board(args: argparse.Namespace, ds) -> int:
    from dataclasses import replace

    from .vision.board import detect_dataset_boards

    _check_output(args.output)
    if args.force:
        ds = replace(ds, stations=tuple(replace(s, corners=None) if s.image is not None else s for s in ds.stations))
    todo = sum(1 for s in ds.stations if s.image is not None and s.corners is None)
    out, reasons, order = detect_dataset_boards(ds, workers=args.workers, progress=_progress(args))
    _save_with_images(out, Path(args.dataset), args.output)
    print(f"found the {ds.target.type} in {todo - len(reasons)} of {todo} images{_found_by(out)}; wrote {args.output}")
    for sid, why in reasons.items():
        print(f"  skipped {sid}: {why}")
    print(order.summary())
    return 0


def _board_target(args: argparse.Namespace, where: str):
    from .core.target import parse_target

    section = {"type": args.target, "cols": args.cols, "rows": args.rows, "square": args.square}
    if args.target == "charuco":
        section.update(marker=args.marker_size, dictionary=args.dictionary)
    return parse_target(section, 1.0, lambda msg, station=None: InvalidInputError(f"{where}: {msg}"))


def _cmd_import_folder(args: argparse.Namespace) -> int:
    from .io.folder_import import import_folder

    _check_output(args.output)
    target = _board_target(args, "import-folder")
    pose_columns = None if args.pose_columns is None else [c.strip() for c in args.pose_columns.split(",")]
    res = import_folder(args.folder, setup=args.setup, target=target, output=args.output, layout=args.layout,
                        image_glob=args.image_glob, pose_suffix=args.pose_suffix,
                        pose_layout=args.pose_layout, pose_unit=args.pose_unit, order=args.order,
                        poses=args.poses, image_column=args.image_column, pose_columns=pose_columns,
                        pose_file=args.pose_file, pose_key=args.pose_key)
    ds = res.dataset
    for sid, why in res.skipped.items():
        print(f"  skipped {sid}: {why}")
    if args.detect:
        from .vision.board import detect_dataset_boards

        ds, reasons, order = detect_dataset_boards(ds, workers=args.workers, progress=_progress(args))
        for sid, why in reasons.items():
            print(f"  skipped {sid}: {why}")
        print(f"found the {target.type} in {len(ds.stations) - len(reasons)} of {len(ds.stations)} images"
              f"{_found_by(ds)}")
        print(order.summary())
    _save_with_images(ds, Path(args.output), args.output)
    print(f"wrote {args.output} ({len(ds.stations)} stations)")
    return 0


def _cmd_opencv(args: argparse.Namespace) -> int:
    from .io import files
    from .io.dataset import load_dataset
    from .core.geometry import matrix_to_quat_xyzw
    from .vision.opencv_handeye import opencv_methods, pose_spread, target_in_world

    _check_output(args.output)
    ds = load_dataset(args.dataset)
    if any(s.corners is None and s.image is not None for s in ds.stations):
        from .vision.board import detect_dataset_boards

        ds, _, order = detect_dataset_boards(ds, workers=args.workers, progress=_progress(args))
        print(order.summary())
    run = opencv_methods(ds)
    cam = run.inputs.camera
    print(f"calibrateCamera on {len(run.inputs.station_ids)} stations: RMS {cam.rms_px:.3f} px, "
          f"fx {cam.intrinsics.fx:.2f} fy {cam.intrinsics.fy:.2f} cx {cam.intrinsics.cx:.2f} "
          f"cy {cam.intrinsics.cy:.2f}, k1..k3 {', '.join(f'{v:.5f}' for v in cam.distortion)}")
    for sid, why in run.inputs.skipped.items():
        print(f"  skipped {sid}: {why}")
    frame = ds.setup.hand_eye_frame
    print(f"{'method':<11} {frame} translation [m]      quaternion_xyzw                    "
          f"board spread [deg, mm]")
    doc: dict = {"fg_handeye_opencv": 1, "setup": ds.setup.value,
                 "camera": {**cam.intrinsics.as_dict(), "distortion": {"model": "plumb_bob",
                            "coefficients": [float(v) for v in cam.distortion]}, "rms_px": cam.rms_px},
                 "methods": {}}
    for name, r in run.results.items():
        rot, tra = pose_spread(target_in_world(run.inputs, r.m_T_camera))
        q = matrix_to_quat_xyzw(r.m_T_camera[:3, :3])
        print(f"{name:<11} [{', '.join(f'{v:8.4f}' for v in r.m_T_camera[:3, 3])}]  "
              f"[{', '.join(f'{v:7.4f}' for v in q)}]  {rot:6.3f} {tra:7.2f}")
        doc["methods"][name] = {
            "hand_eye": {"frame": frame, "translation": r.m_T_camera[:3, 3], "quaternion_xyzw": q},
            "target": {"frame": "base_T_target" if frame == "flange_T_camera" else "flange_T_target",
                       "translation": r.w_T_target[:3, 3], "quaternion_xyzw": matrix_to_quat_xyzw(r.w_T_target[:3, :3])},
            "board_spread": {"rotation_deg": rot, "translation_mm": tra}}
    if args.output:
        files.write_document(doc, args.output)
        print(f"wrote {args.output}")
    return 0


def _cmd_simulate_board(args: argparse.Namespace) -> int:
    from .sim.board import simulate_board, write_board_simulation

    if args.stations is not None and args.stations < 3:
        raise InvalidInputError("--stations: expected at least 3")
    ds, truth = simulate_board(setup=args.setup, seed=args.seed, board=args.board, n_stations=args.stations,
                               sigma_px=args.sigma)
    ds_path, truth_path = write_board_simulation(args.output, ds, truth, images=args.images)
    print(f"wrote {ds_path} ({len(ds.stations)} stations, {truth.target.type} "
          f"{truth.target.cols} x {truth.target.rows}) and {truth_path}")
    return 0


def _add_board_commands(sub) -> None:  # noqa: ANN001
    from .io.folder_import import LAYOUTS, ORDERS, POSE_LAYOUTS

    f = sub.add_parser("import-folder", help="a capture folder (images + robot poses) -> a board dataset")
    f.add_argument("folder", help="the capture folder")
    f.add_argument("-o", "--output", required=True, help="the dataset v1 to write")
    f.add_argument("--setup", required=True, choices=["eye_in_hand", "eye_to_hand"])
    f.add_argument("--layout", default="per-image", choices=LAYOUTS,
                   help="per-image: a pose file beside each image (default); pose-list: one file, a pose a line "
                        "in the images' name order (--poses); csv: a table with an image column (--poses); "
                        "station-folders: a sub-folder per station with an image and a JSON file (--pose-key)")
    f.add_argument("--image-glob", default="*.jpg", help="which files are the images (default *.jpg)")
    f.add_argument("--pose-suffix", default="_robot_pose.txt",
                   help="per-image: pose file = image stem + this (default _robot_pose.txt)")
    f.add_argument("--poses", metavar="FILE", help="pose-list, csv: the pose file (relative to the folder, "
                   "unless it exists as given)")
    f.add_argument("--image-column", default="image", help="csv: the column naming the image (default image)")
    f.add_argument("--pose-columns", metavar="A,B,...",
                   help="csv: the pose's columns in --pose-layout's order (default: every other column)")
    f.add_argument("--pose-file", default="*.json", help="station-folders: the JSON file's name or glob (default *.json)")
    f.add_argument("--pose-key", help="station-folders: the JSON key holding the pose (dotted for nested keys)")
    f.add_argument("--order", default="natural", choices=ORDERS,
                   help="station order (and pose-list's line-to-image pairing): natural (im_2 before im_10, "
                        "default), lexical (plain string order), file (csv: the rows' order)")
    f.add_argument("--pose-layout", default="xyz_qxyzw", choices=list(POSE_LAYOUTS),
                   help="the numbers of one pose, base_T_flange (default xyz_qxyzw); matrix16 is a 4 x 4 "
                        "row-major, matrix16_colmajor column-major")
    f.add_argument("--pose-unit", default="m", choices=["m", "mm"], help="unit of the pose translations")
    f.add_argument("--target", required=True, choices=["checkerboard", "charuco"])
    f.add_argument("--cols", type=int, required=True, help="inner corners along the board's x axis")
    f.add_argument("--rows", type=int, required=True, help="inner corners along the board's y axis")
    f.add_argument("--square", type=float, required=True, help="square side [m]")
    f.add_argument("--marker-size", type=float, help="charuco: marker side [m]")
    f.add_argument("--dictionary", default="DICT_6X6_250", help="charuco: OpenCV dictionary name")
    f.add_argument("--detect", action="store_true", help="find the corners now (else: fg-handeye detect)")
    f.add_argument("--workers", type=int, default=2, help="processes for the detection (default 2)")
    f.set_defaults(func=_cmd_import_folder)

    o = sub.add_parser("opencv", help="OpenCV's seven hand-eye methods on a board dataset (the baselines)")
    o.add_argument("dataset", help="dataset v1 with a target and corners (or images)")
    o.add_argument("-o", "--output", help="write every method's hand-eye and board pose here (YAML/JSON)")
    o.add_argument("--workers", type=int, default=2, help="processes for a detection (default 2)")
    o.set_defaults(func=_cmd_opencv)

    b = sub.add_parser("simulate-board", help="write a simulated board capture (free motions, lens) and its truth")
    b.add_argument("-o", "--output", required=True, help="output folder (dataset.yaml + truth.yaml)")
    b.add_argument("--setup", choices=["eye_in_hand", "eye_to_hand"], default="eye_in_hand")
    b.add_argument("--board", choices=["checkerboard", "charuco"], default="checkerboard")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--stations", type=int, default=None, help="stations (default random 8-30)")
    b.add_argument("--sigma", type=float, default=None, help="pixel noise [px] (default random 0.2-1)")
    b.add_argument("--images", action="store_true", help="render the board images (the dataset then gives images)")
    b.set_defaults(func=_cmd_simulate_board)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fg-handeye", description="Hand-eye calibration from one fixed point, "
                                "with covariances (closed form + GTSAM factor graph).")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress (info level)")
    p.add_argument("-q", "--quiet", action="store_true", help="log errors only")
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("calibrate", help="calibrate from a dataset (default: the bundled sample)")
    c.add_argument("dataset", nargs="?", help="dataset v1 file (YAML or JSON); default: the bundled sample")
    c.add_argument("-o", "--output", help="write the result v1 here (YAML, or JSON for .json)")
    c.add_argument("--no-robust", action="store_true",
                   help="plain least squares: no consensus start, no outlier rejection")
    c.add_argument("--rerun", metavar="OUT.rrd", help="save a Rerun recording")
    c.add_argument("--spawn", action="store_true", help="open a Rerun viewer with the recording")
    c.add_argument("--connect", metavar="URL", nargs="?", const="rerun+http://127.0.0.1:9876/proxy",
                   help="stream the recording to a running Rerun viewer (default URL: the local one)")
    c.add_argument("--report", metavar="DIR", help="write the HTML uncertainty report into DIR")
    c.set_defaults(func=_cmd_calibrate)

    c.add_argument("--workers", type=int, default=2, help="processes for marker detection (default 2)")
    c.add_argument("--distortion", choices=["auto", "none", "k1", "k1k2", "plumb_bob"], default="auto",
                   help="the lens where the dataset gives none: auto (default: k1 k2 p1 p2 estimated with a "
                        "prior spanning real lenses), none (pinhole), or estimate k1, k1 k2, or k1 k2 p1 p2 "
                        "(plumb_bob) without a prior")
    c.add_argument("--camera-info", metavar="FILE", help="a ROS camera_info YAML: the camera and lens, held fixed")
    c.add_argument("--translation-tol-deg", type=float, default=None, metavar="DEG",
                   help="stations whose flange orientation is within DEG of the reference's are translations "
                        "(default: the larger of 0.05 deg and 5.7 x robot_sigma.rotation_deg)")

    d = sub.add_parser("detect", help="find the marker in the images: write the dataset with pixels filled in")
    d.add_argument("dataset", help="dataset v1 whose stations give images (and a marker section)")
    d.add_argument("-o", "--output", required=True, help="the dataset with pixel and detection per station")
    d.add_argument("--force", action="store_true", help="detect also where a station already has a pixel")
    d.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    d.set_defaults(func=_cmd_detect)

    v = sub.add_parser("validate", help="honesty without ground truth: hold each station out, predict it, "
                                         "compare with the error bars")
    v.add_argument("dataset", help="dataset v1 (fixed point or board)")
    v.add_argument("--folds", type=int, default=None, help="folds (default: leave-one-out up to 20 stations)")
    v.add_argument("--distortion", choices=["auto", "none", "k1", "k1k2", "plumb_bob"], default="auto")
    v.add_argument("--workers", type=int, default=2)
    v.set_defaults(func=_cmd_validate)

    r = sub.add_parser("report", help="write the HTML uncertainty report of a result file")
    r.add_argument("result", help="result v1 file (YAML or JSON)")
    r.add_argument("--dataset", help="the dataset it came from (adds the capture's geometry)")
    r.add_argument("-o", "--output", required=True, help="output folder (index.html + PNGs)")
    r.set_defaults(func=_cmd_report)

    s = sub.add_parser("simulate", help="write a simulated dataset and its truth file")
    s.add_argument("-o", "--output", required=True, help="output folder (dataset.yaml + truth.yaml)")
    s.add_argument("--setup", choices=["eye_in_hand", "eye_to_hand"], default="eye_in_hand")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--translations", type=int, default=10, help="translation stations besides the reference")
    s.add_argument("--rotations", type=int, default=10)
    s.add_argument("--sigma", type=float, default=0.5, help="pixel noise, 1 sigma per coordinate [px]")
    s.add_argument("--image-size", default="1280x720", help="WIDTHxHEIGHT")
    s.add_argument("--distance", type=float, default=None, help="camera-point distance [m] (random 0.3-1.5)")
    s.add_argument("--unit", choices=["m", "mm"], default="m", help="length_unit of the file")
    s.add_argument("--shuffle", action="store_true", help="stations in random order")
    s.add_argument("--no-hints", action="store_true", help="omit the motion hints")
    s.add_argument("--no-pixel-sigma", action="store_true", help="omit pixel_sigma (estimated at calibration)")
    s.add_argument("--json", action="store_true", help="write dataset.json instead of dataset.yaml")
    s.add_argument("--images", action="store_true", help="render each station's image (the dataset then "
                   "gives images, not pixels)")
    s.add_argument("--marker", choices=["aruco", "dot"], default="aruco", help="what the images show")
    s.add_argument("--marker-px", type=float, default=60.0, help="marker side in the reference image [px]")
    s.add_argument("--blur", type=float, default=0.6, help="Gaussian blur of the images, 1 sigma [px]")
    s.add_argument("--noise", type=float, default=2.0, help="image noise, 1 sigma [grey levels]")
    s.add_argument("--image-format", choices=["png", "jpg"], default="png")
    s.add_argument("--distortion", metavar="MODEL:c1,c2,...",
                   help="a lens every pixel (and image) goes through, e.g. plumb_bob:-0.28,0.19,0,0,0 "
                        "(plumb_bob, rational_polynomial, equidistant; OpenCV's coefficient order)")
    s.add_argument("--distortion-in-file", choices=["none", "fixed", "prior"], default="none",
                   help="what the dataset says of the lens: none (default: to be estimated), fixed (the true "
                        "camera and lens, held fixed), prior (a camera with sigma, drawn about the truth)")
    s.add_argument("--motion", choices=["seed", "free"], default="seed",
                   help="seed (default: pure translations, then rotations) or free (every one of the 1 + "
                        "translations + rotations stations a free motion: give the camera to calibrate it)")
    s.add_argument("--camera-in-file", choices=["none", "fixed", "prior"], default="none",
                   help="without --distortion: what the dataset says of the intrinsics: none (default), fixed "
                        "(the true camera, held fixed), prior (a camera with sigma, drawn about the truth)")
    s.set_defaults(func=_cmd_simulate)

    b = sub.add_parser("import-bag", help="a ROS 1 .bag or ROS 2 bag folder to a dataset folder (dataset.yaml + images/)")
    b.add_argument("bag", help="ROS 1 .bag file or ROS 2 bag folder (sqlite3 or mcap)")
    b.add_argument("-o", "--output", required=True, help="dataset folder to write (must not exist, or be empty)")
    b.add_argument("--force", action="store_true", help="replace an existing output folder")
    b.add_argument("--setup", choices=["eye_in_hand", "eye_to_hand"], default="eye_in_hand")
    b.add_argument("--image-topic", help="sensor_msgs/Image or CompressedImage topic (default: the only one)")
    b.add_argument("--camera-info-topic", help="sensor_msgs/CameraInfo topic (default: beside the image topic)")
    b.add_argument("--pose-topic", help="geometry_msgs/PoseStamped flange poses instead of /tf")
    b.add_argument("--base-frame", help="tf base frame (default base_link)")
    b.add_argument("--flange-frame", default="tool0", help="tf flange frame (default tool0)")
    b.add_argument("--still-mm", type=float, default=0.5, help="a still stretch stays within this [mm] (0.5)")
    b.add_argument("--still-deg", type=float, default=0.1, help="... and this [deg] of its first pose (0.1)")
    b.add_argument("--min-still-s", type=float, default=0.5, help="shortest still stretch [s] (0.5)")
    b.add_argument("--max-offset-ms", type=float, default=50.0,
                   help="largest time from an image to the nearest pose sample [ms] (50)")
    b.add_argument("--marker", choices=["aruco", "dot"], help="what the images show (the dataset's marker)")
    b.add_argument("--dictionary", default="DICT_4X4_50", help="ArUco dictionary (DICT_4X4_50)")
    b.add_argument("--marker-id", type=int, default=0, help="ArUco marker id (0)")
    b.add_argument("--polarity", choices=["dark", "bright"], default="dark", help="dot polarity (dark)")
    b.add_argument("--target", choices=["checkerboard", "charuco"], help="a board instead of a marker")
    b.add_argument("--target-cols", type=int, help="inner corners along the board's x")
    b.add_argument("--target-rows", type=int, help="inner corners along the board's y")
    b.add_argument("--target-square", type=float, help="square side [m]")
    b.add_argument("--target-marker", type=float, help="charuco marker side [m]")
    b.add_argument("--target-dictionary", default="DICT_6X6_250", help="charuco dictionary (DICT_6X6_250)")
    b.set_defaults(func=_cmd_import_bag)

    e = sub.add_parser("export", help="a result's hand-eye pose as a ROS static transform, launch file, URDF, ...")
    e.add_argument("result", help="result v1 file (YAML or JSON)")
    e.add_argument("--as", dest="fmt", required=True,
                   choices=["static-tf", "ros2-launch", "ros1-launch", "easy-handeye", "urdf", "tf-yaml", "json"])
    e.add_argument("-o", "--output", help="write here (default: standard output)")
    e.add_argument("--parent-frame", help="tf parent (default tool0 for eye_in_hand, base_link for eye_to_hand)")
    e.add_argument("--child-frame", help="tf child (default camera_optical_frame)")
    e.set_defaults(func=_cmd_export)
    _add_plan_parsers(sub)
    _add_board_commands(sub)
    from .inspect.predict_pose import add_parser

    add_parser(sub)
    return p


class _OneLine(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return f"fg-handeye: {record.levelname.lower()}: {record.getMessage()}"


#: BLAS threads for a command: the estimator's dense matrices are small (a few hundred rows), and
#: on a machine shared with other work OpenBLAS' waiting threads cost more than they give
#: (benchmarks/speed_board.py's 30-station board capture, 2026-12-21: the process' CPU 28.6 s at 2
#: threads, load average 8, and 9.9 s at 1, load 5.5; the same calibration at 1 and 2 threads:
#: tests/test_blas_threads.py)
BLAS_THREADS = 1


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``fg-handeye``; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: usage errors are bad input
        return 0 if e.code == 0 else 2
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_OneLine())
    log.handlers[:] = [h for h in log.handlers if not isinstance(h, logging.StreamHandler)] + [handler]
    log.setLevel(logging.ERROR if args.quiet else logging.INFO if args.verbose else logging.WARNING)
    log.propagate = False
    try:
        with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
            return args.func(args)
    except HandEyeError as e:
        print(f"fg-handeye: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("fg-handeye: interrupted", file=sys.stderr)
        return 130
    finally:
        log.removeHandler(handler)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
