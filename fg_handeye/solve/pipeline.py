"""The pipeline, a pure function under the CLI: stations -> closed form -> graph -> Calibration.

With ``Options.robust`` (the default): a consensus start, a Cauchy-loss refinement over every
station, rejection by a chi-square test (on leave-one-out residuals once refined), and a final
plain least-squares refinement on the inliers, repeated until the inliers are stable
(``robust.py``).

The fixed point's stages live beside it: ``point_capture`` (the stations and what every stage
asks of them), ``point_fit`` (least squares with the pixel noise, and the Calibration a fit
gives), ``point_robust`` (the robust rounds), ``lens_choice`` (the lens where the dataset gives
none); a board dataset goes to ``board_calibrate``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .closed_form import (MIN_ROTATION_RAD, ClosedForm, Motions, name_list, check_motions, classify_motions,
                          solve, translation_tolerance)
from ..io.dataset import Dataset
from .consistency import explain_misfit
from .free_start import start_without_translations
from ..errors import DegenerateMotionError, HandEyeError, InvalidInputError
from .graph import Estimate
from .observability import weak_blocks
from ..io.result import Calibration
from .robust import REJECT_PROBABILITY, fit_subset, consensus_start
from .options import Options
from .point_capture import Capture
from .point_fit import assemble, least_squares
from .point_robust import (LARGE_CAPTURE, MIN_DOF_FOR_REJECTION, SUSPICIOUS_REJECTED, explained, polisher,
                           robust_candidate, understated)
from .lens_choice import auto_lens, requested_model

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: the consensus start's inlier bound: max(START_THRESHOLD_PX, START_THRESHOLD_SIGMAS * sigma)
START_THRESHOLD_PX = 8.0
START_THRESHOLD_SIGMAS = 8.0
#: where the consensus explains fewer stations than this, look for a better reading of the file
SUSPICIOUS_SHARE = 0.6
#: where the residuals show a pixel noise this many times the stated one, look too
SUSPICIOUS_SIGMA_RATIO = 2.0
#: hypotheses of the consensus start where each is polished by least squares (small captures);
#: enough for 99.99 % confidence of one clean subset of 10 at 30 % outliers... up to 25 %
MAX_POLISHED_HYPOTHESES = 150
#: rotations all below this angle are reported as weak
SMALL_ROTATION_RAD = np.radians(5.0)


def detect_dataset(ds: Dataset, *, workers: int = 2, progress: bool = False) -> tuple[Dataset, dict[str, str]]:
    """Find the marker in the images of the stations that give an image but no pixel.

    Images are read relative to the dataset file's folder.  Returns the dataset with those
    pixels filled in (and each station's ``detection`` status and quality), and, for the
    stations where the marker was not found, the reason, by station id.
    """
    need = [i for i, s in enumerate(ds.stations) if s.uv_px is None and s.image is not None]
    if not need or ds.marker is None:   # no marker: board images, which calibrate() names
        return ds, {}
    from ..vision.marker import detect_images  # OpenCV lives there

    folder = ds.path.parent if ds.path is not None else Path(".")
    # through a known lens the marker is found on an undistorted window (vision/marker.py): its straight
    # edges are straight there
    cam = ds.camera
    lens_kw = ({"lens": cam.lens, "K5": cam.intrinsics.vector()} if cam is not None and cam.lens is not None
               and np.any(cam.lens.coefficients != 0) else {})
    dets = detect_images([folder / ds.stations[i].image for i in need], ds.marker, ds.image_size,
                         workers=workers, progress=progress, **lens_kw)
    stations = list(ds.stations)
    reasons: dict[str, str] = {}
    for i, d in zip(need, dets):
        info = {"status": d.status, "quality": {k: float(v) for k, v in d.quality.items() if np.isfinite(v)}}
        stations[i] = replace(stations[i], uv_px=None if d.uv_px is None else np.asarray(d.uv_px, float),
                              detection=info)
        if d.uv_px is None:
            reasons[stations[i].id] = f"marker not found in {stations[i].image}: {d.status}"
    found = len(need) - len(reasons)
    log.info("detected the marker in %d of %d images", found, len(need))
    for sid, why in reasons.items():
        log.warning("skipped station %s: %s", sid, why)
    return replace(ds, stations=tuple(stations)), reasons


def calibrate(dataset: Dataset, options: Options = Options()) -> Calibration:
    """Calibrate: closed form (robust: consensus), the factor graph, covariances.

    Stations without a pixel are skipped and named in the result; with ``options.robust``,
    outliers are rejected and flagged.

    Raises
    ------
    DegenerateMotionError
        The data cannot determine the answer.
    """
    if _is_board(dataset):
        return _calibrate_board(dataset, options)
    ds, reasons = detect_dataset(dataset, workers=options.workers, progress=options.progress)
    for st in ds.stations:
        board = st.corners is not None or (st.image is not None and ds.marker is None)
        if st.uv_px is None and board and st.id not in reasons:
            reasons[st.id] = ("board corners only, in a capture of the fixed point: a calibration uses the point or "
                              "the board, not both (give the board stations a dataset of their own)")
            log.warning("skipped station %s: %s", st.id, reasons[st.id])
    uv_all = ds.uv_px()
    used = np.all(np.isfinite(uv_all), axis=1)
    skipped = [s.id for s, u in zip(ds.stations, used) if not u and s.id not in reasons]
    if skipped:
        log.warning("skipped %d station(s) without a pixel: %s", len(skipped), name_list(skipped, 10))
    if not used.any():
        why = next(iter(reasons.values()), "no station has a pixel")
        raise DegenerateMotionError(f"{ds.name}: no station has a pixel to calibrate from "
                                    f"({len(ds.stations)} skipped; e.g. {ds.stations[0].id}: {why})")
    model, estimate, how = requested_model(ds, options)
    cap = Capture(ds, used, reasons, model, estimate)
    st = _start(cap, options)
    if how != "auto":
        cal = _solve(cap, st, options)
        lens_note = how
    else:
        cal, lens_note = auto_lens(cap, lambda c: _solve(c, st, options), options)
    notes = list(st.notes) + list(cal.notes)
    if lens_note:
        notes.append(lens_note)
    for note in notes:
        log.warning("%s", note) if not note.startswith("lens model:") else log.info("%s", note)
    cal = replace(cal, notes=tuple(notes), lens_choice=lens_note)
    return _judge(cal, ds)


def _is_board(ds: Dataset) -> bool:
    """A board dataset: a target section (not the fixed point) whose stations give corners or
    images to find the board in, and no station a fixed point's pixel."""
    t = ds.target
    if t is None or getattr(t, "type", "point") in ("point", "fixed_point"):
        return False
    if any(s.uv_px is not None for s in ds.stations):
        return False   # a fixed-point capture; its corner-only stations are skipped and named
    return any(s.corners is not None or (s.image is not None and ds.marker is None) for s in ds.stations)


def _calibrate_board(ds: Dataset, options: Options) -> Calibration:
    """A board dataset: the board found in the images where needed, then the board calibration."""
    from .board_calibrate import calibrate_board

    if options.distortion not in ("auto", "plumb_bob"):
        raise InvalidInputError(f"{ds.name}: --distortion {options.distortion}: a board calibration estimates "
                                f"its lens (k1 k2 p1 p2) unless the dataset gives one")
    need = [s for s in ds.stations if s.corners is None and s.image is not None]
    notes: list[str] = []
    if need:
        from ..vision.board import detect_dataset_boards   # OpenCV lives there

        ds, reasons, report = detect_dataset_boards(ds, workers=options.workers, progress=options.progress)
        for sid, why in reasons.items():
            log.warning("skipped station %s: %s", sid, why)
        summary = getattr(report, "summary", None)
        if callable(summary):
            notes.append(str(summary()))
    cal = calibrate_board(ds, options.lm, robust=options.robust)
    notes += list(cal.notes)
    for n in notes:
        log.warning("%s", n)
    return replace(cal, notes=tuple(notes))


@dataclass(frozen=True)
class _Start:
    """What every model's fit starts from: the motions, the closed form or consensus."""

    motions: Motions
    cf: ClosedForm
    cons: object | None       # robust.Consensus
    share: float
    threshold: float
    notes: tuple[str, ...]
    timings: dict[str, float]


def _start(cap: Capture, options: Options) -> _Start:
    ds = cap.ds
    notes: list[str] = []
    timings: dict[str, float] = {"closed_form": 0.0, "lm": 0.0, "covariance": 0.0}
    t0 = time.perf_counter()
    tol = translation_tolerance(None if ds.robot_sigma is None else ds.robot_sigma.rotation_rad,
                                None if options.translation_tol_deg is None else np.radians(options.translation_tol_deg))
    motions = classify_motions(cap.w_T_m[:, :3, :3], [ds.stations[i].motion for i in cap.index], cap.ids,
                               tol_rad=tol)
    notes.extend(motions.notes)
    sigma_hint = ds.pixel_sigma if ds.pixel_sigma is not None else 1.0
    threshold = max(START_THRESHOLD_PX, START_THRESHOLD_SIGMAS * sigma_hint)
    try:
        check_motions(cap.w_T_m, motions)
    except DegenerateMotionError as why:   # not the seed's protocol: free motions with a known camera
        free = start_without_translations(ds, cap.w_T_m, cap.uv_start, motions, len(cap.free), threshold, why)
        timings["closed_form"] = time.perf_counter() - t0
        return _Start(motions=motions, cf=free.consensus.start, cons=free.consensus if options.robust else None,
                      share=free.share, threshold=threshold, notes=(*notes, free.note), timings=timings)
    notes.extend(_motion_notes(motions, cap.ids))
    cons, share = None, 1.0
    used = np.zeros(len(ds.stations), dtype=bool)
    used[cap.index] = True
    if options.robust:
        small = len(cap.uv) <= LARGE_CAPTURE
        cons = consensus_start(cap.w_T_m, cap.uv_start, motions, threshold_px=threshold,
                               polish=polisher(cap, options) if small else None,
                               max_hypotheses=MAX_POLISHED_HYPOTHESES if small else 500)
        share = float(np.mean(cons.inliers))
        if share < SUSPICIOUS_SHARE:
            why = explain_misfit(ds, used, share, threshold)
            if why:
                raise InvalidInputError(why)
        cf = cons.start
    else:
        cf = solve(cap.w_T_m, cap.uv_start, motions, cap.ids)
    timings["closed_form"] = time.perf_counter() - t0
    return _Start(motions=motions, cf=cf, cons=cons, share=share, threshold=threshold, notes=tuple(notes),
                  timings=timings)


def _solve(cap: Capture, st: _Start, options: Options) -> Calibration:
    """The refinement of one camera model from the start: least squares, or the robust rounds."""
    ds = cap.ds
    motions, cf, cons, share, threshold = st.motions, st.cf, st.cons, st.share, st.threshold
    timings = dict(st.timings)
    notes: list[str] = []
    n = len(cap.uv)
    everyone = np.ones(n, dtype=bool)
    used = np.zeros(len(ds.stations), dtype=bool)
    used[cap.index] = True
    start = Estimate(m_T_c=cf.m_T_camera, K=cap.start_camera(cf.intrinsics.vector()), w_p=cf.w_p_point)

    nu = cap.dof(everyone)
    robust = options.robust and nu >= MIN_DOF_FOR_REJECTION * (1 if ds.pixel_sigma is not None else 2)
    if options.robust and not robust:
        notes.append(f"only {n} stations: too little redundancy ({nu} degrees of freedom) to judge "
                     f"outliers; none rejected")
    if not robust:
        mask = everyone
        fin = explained(cap, mask, start, lambda: least_squares(cap, mask, start, options, timings))
    else:
        # from each of the best few consensus hypotheses (one on large captures, whose closed
        # form is accurate): least squares on its consensus set, a Cauchy-loss refinement over
        # every station, chi-square rejection and least squares until the inliers are stable;
        # keep the candidate that explains every station best (inliers Gaussian at the sigma of its
        # fit, outliers anywhere in the image): "most inliers" would prefer a hypothesis that keeps
        # its outliers by estimating a sigma large enough for them
        results = []
        failure: HandEyeError | None = None
        for cand in cons.starts[:None if n <= LARGE_CAPTURE else 1]:
            try:
                got = robust_candidate(cap, cand, cons.threshold_px, options, timings)
            except HandEyeError as e:
                failure = failure or e
                continue
            results.append(got)
        # the hypotheses ranked at one pixel sigma (the smallest any of them found): a sigma of
        # each one's own would favour the one that keeps its outliers and inflates its sigma
        sigma_c = min((r[1].sigma for r in results), default=1.0)
        best = max(results, key=lambda r: cap.log_likelihood(r[1].ref.estimate, r[0], sigma_c), default=None)
        if best is None:
            raise DegenerateMotionError(
                f"{ds.name}: no subset of the {n} stations explains the others ({nu} degrees of freedom): "
                f"too little redundancy to tell outliers from good stations, or inconsistent data "
                f"(last problem: {failure}); add stations, or use --no-robust to use every station") from failure
        mask, fin, cf = best
        if ds.pixel_sigma is not None and not fin.estimated and not mask.all():
            mask, fin = understated(cap, mask, fin, options, timings)
        # the result's "initial" is the plain closed form on the final inliers (the consensus
        # hypothesis may have been polished by least squares on its subset)
        refs = [i for i in np.flatnonzero(mask & motions.is_translation)]
        if refs:
            ref = motions.reference if mask[motions.reference] else refs[0]
            cf = fit_subset(cap.w_T_m, cap.uv_start, motions, np.flatnonzero(mask), ref) or cf
        rejected = [cap.ids[i] for i in np.flatnonzero(~mask)]
        noisier = ds.pixel_sigma is not None and fin.sigma > SUSPICIOUS_SIGMA_RATIO * ds.pixel_sigma
        if len(rejected) > SUSPICIOUS_REJECTED * n or noisier:
            # the consensus share: what the stated noise explains (the rejection may have used a
            # larger, robust scale)
            why = explain_misfit(ds, used, min(share, 1.0 - len(rejected) / n), threshold)
            if why:
                raise InvalidInputError(why)
        if len(rejected) > SUSPICIOUS_REJECTED * n:
            notes.append(f"{len(rejected)} of {n} stations ({100 * len(rejected) / n:.0f} %) are inconsistent with "
                         f"the rest: check the capture (poses, units, setup, detections)")
        if rejected:
            notes.append(f"rejected {len(rejected)} outlier station(s) by the leave-one-out chi-square test "
                         f"(false alarms {REJECT_PROBABILITY:g} per station; pixel sigma {fin.sigma:.3g} px): "
                         f"{name_list(rejected, 10)}")
    if fin.note:
        notes.append(fin.note)
    if not fin.ref.converged:
        notes.append(f"the refinement stopped at its cap of {options.lm.max_iterations} Levenberg-Marquardt "
                     f"iterations before converging (graph error {fin.ref.errors[-2]:.6g} -> "
                     f"{fin.ref.errors[-1]:.6g} in the last one): the estimate may not be the optimum")
    return assemble(cap, cf, fin, mask, notes, timings)


def _motion_notes(motions: Motions, ids: list[str]) -> list[str]:
    """Warnings about motions that count for little (before solving)."""
    notes = []
    tiny = np.flatnonzero(~motions.is_translation & ~motions.is_rotation)
    if len(tiny):
        notes.append(f"{len(tiny)} station(s) rotate less than {np.degrees(MIN_ROTATION_RAD):g} deg from the "
                     f"reference ({name_list([ids[i] for i in tiny])}): they count neither as translations nor as "
                     f"rotations for the closed form")
    rot = motions.angle_rad[motions.is_rotation]
    if len(rot) and np.max(rot) < SMALL_ROTATION_RAD:
        notes.append(f"the rotations are small (at most {np.degrees(np.max(rot)):.2f} deg): the hand-eye "
                     f"translation and the point are weakly determined; rotate by 20-40 deg")
    return notes


def _judge(cal: Calibration, ds: Dataset) -> Calibration:
    """Weak directions become warnings; an undetermined one an error (exit code 3)."""
    K = cal.intrinsics
    if K.fx <= 0 or K.fy <= 0:
        raise InvalidInputError(
            f"{ds.name}: the pixels look mirrored (one image axis flipped): the best fit has fx = {K.fx:.1f} px, "
            f"fy = {K.fy:.1f} px; pixels are [u right, v down] in the camera's optical frame "
            f"(x right, y down, z forward): check the image orientation")
    notes = list(cal.notes)
    for d in weak_blocks(cal, ds.image_size):
        if d.undetermined:
            raise DegenerateMotionError(f"{ds.name}: the capture does not determine {d.description} "
                                        f"(1 sigma {d.sigma:.3g} {d.unit}). {d.advice}")
        if d.weak:
            log.warning("%s", d.message())
            notes.append(d.message())
    return replace(cal, notes=tuple(notes))


