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
    from .calibrate import Options, calibrate
    from .dataset import load_dataset

    path = Path(args.dataset) if args.dataset else sample_path()
    if not args.dataset:
        log.info("no dataset given: calibrating the bundled sample %s", path)
    _check_output(args.output)
    _check_output(args.rerun)
    _check_output(args.report)
    ds = load_dataset(path)
    cal = calibrate(ds, Options(robust=not args.no_robust, workers=args.workers,
                                progress=_progress(args)))
    if args.output:
        cal.save(args.output)
    print(cal.summary())
    if args.output:
        print(f"result written to {args.output}")
    if args.rerun or args.spawn or args.connect:
        from .viz import record

        record(ds, cal, save=args.rerun, spawn=args.spawn, connect=args.connect)
        if args.rerun:
            print(f"recording written to {args.rerun}")
    if args.report:
        from .report import write_report

        print(f"report written to {write_report(cal, args.report, ds)}")
    return 0


def _progress(args: argparse.Namespace) -> bool:
    return not args.quiet and sys.stderr.isatty()


def _cmd_detect(args: argparse.Namespace) -> int:
    import os
    from dataclasses import replace

    from .calibrate import detect_dataset
    from .dataset import load_dataset, save_dataset

    _check_output(args.output)
    ds = load_dataset(args.dataset)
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


def _cmd_report(args: argparse.Namespace) -> int:
    from .dataset import load_dataset
    from .report import write_report
    from .result import load_result

    _check_output(args.output)
    cal = load_result(args.result)
    ds = load_dataset(args.dataset) if args.dataset else None
    print(f"report written to {write_report(cal, args.output, ds)}")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .simulate import simulate, write_simulation

    try:
        w, h = (int(v) for v in args.image_size.lower().split("x"))
    except ValueError:
        raise InvalidInputError(f"--image-size: expected WIDTHxHEIGHT, got {args.image_size!r}") from None
    for name in ("translations", "rotations"):
        if getattr(args, name) < 0:
            raise InvalidInputError(f"--{name}: expected a non-negative count")
    if args.sigma < 0:
        raise InvalidInputError("--sigma: expected a non-negative pixel noise")
    ds, truth = simulate(setup=args.setup, seed=args.seed, n_translations=args.translations,
                         n_rotations=args.rotations, sigma_px=args.sigma, image_size=(w, h),
                         length_unit=args.unit, shuffle=args.shuffle, hints=not args.no_hints,
                         write_pixel_sigma=not args.no_pixel_sigma, distance_m=args.distance)
    name = "dataset.json" if args.json else "dataset.yaml"
    images = None
    if args.images:
        from .dataset import Marker
        from .simulate import ImageOptions

        marker = (Marker(type="aruco", dictionary="DICT_4X4_50", id=0) if args.marker == "aruco"
                  else Marker(type="dot", polarity="dark"))
        images = ImageOptions(marker=marker, marker_px=args.marker_px, blur_sigma_px=args.blur,
                              noise_sigma=args.noise, image_format=args.image_format)
    ds_path, truth_path = write_simulation(args.output, ds, truth, dataset_name=name, images=images)
    print(f"wrote {ds_path} ({len(ds.stations)} stations) and {truth_path}")
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from .plan import load_request, plan, plan_additions, write_plan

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
        from .dataset import load_dataset
        from .result import load_result

        p = plan_additions(load_dataset(args.source), load_result(args.result), args.add, request=request,
                           seed=args.seed)
    else:
        p = plan(request, seed=args.seed)
    written = write_plan(p, args.output, args.csv)
    what = "new stations to add to the capture" if args.add is not None else "stations"
    print(f"planned {len(p.dataset.stations)} {what} from {p.pool['candidates']} feasible candidates "
          f"in {p.timings_s['total']:.2f} s")
    if p.before is not None:
        b, a = p.before, p.prediction
        print(f"the capture now ({b.stations} stations): hand-eye 1 sigma {b.sigma_rotation_deg():.3f} deg, "
              f"{b.sigma_translation_mm():.2f} mm; with the new stations: {a.sigma_rotation_deg():.3f} deg, "
              f"{a.sigma_translation_mm():.2f} mm (sqrt of the trace of each block)")
    print(p.prediction.summary())
    print("wrote " + ", ".join(str(w) for w in written))
    return 0


def _cmd_predict(args: argparse.Namespace) -> int:
    from .files import write_document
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
    pl.set_defaults(func=_cmd_plan)
    pr = sub.add_parser("predict", help="predict the accuracy of a capture or a plan (no pixels needed)")
    pr.add_argument("dataset", help="dataset v1 or plan")
    pr.add_argument("-o", "--output", help="write the prediction here (YAML, or JSON for .json)")
    pr.add_argument("--hand-eye-guess", metavar="FILE", help="{translation, quaternion_xyzw} (or a plan request)")
    pr.add_argument("--result", metavar="RESULT", help="take the hand-eye, intrinsics and point from a result")
    pr.set_defaults(func=_cmd_predict)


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

    d = sub.add_parser("detect", help="find the marker in the images: write the dataset with pixels filled in")
    d.add_argument("dataset", help="dataset v1 whose stations give images (and a marker section)")
    d.add_argument("-o", "--output", required=True, help="the dataset with pixel and detection per station")
    d.add_argument("--force", action="store_true", help="detect also where a station already has a pixel")
    d.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    d.set_defaults(func=_cmd_detect)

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
    s.set_defaults(func=_cmd_simulate)
    _add_plan_parsers(sub)
    return p


class _OneLine(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return f"fg-handeye: {record.levelname.lower()}: {record.getMessage()}"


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
