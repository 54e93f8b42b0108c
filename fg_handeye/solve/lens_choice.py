"""The fixed point's lens where the dataset gives none: the model --distortion asks for, and under
auto (the default) a plumb_bob lens (k1 k2 p1 p2) carried as a nuisance with a prior that spans
real lenses, so that the hand-eye's error bars hold what the lens could be; where the capture
cannot determine the lens and it matters to the hand-eye, one note says so and how to fix it."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Callable

import numpy as np

from ..io.dataset import Dataset
from ..errors import HandEyeError, InvalidInputError
from ..core.geometry import pose_error
from ..core.projection import PINHOLE, CameraModel, camera_model, lens_camera_model
from ..io.result import Calibration
from .graph import Estimate
from .observability import NUISANCE_LENS
from .options import Options
from .point_capture import Capture
from .point_fit import assemble, least_squares


#: where a dataset gives no lens, ``--distortion`` estimates these coefficients (GTSAM's Cal3DS2)
DISTORTION_MODES = {"none": (), "k1": ("k1",), "k1k2": ("k1", "k2"), "plumb_bob": ("k1", "k2", "p1", "p2"),
                    "auto": ()}


def requested_model(ds: Dataset, options: Options) -> tuple[CameraModel, tuple[str, ...], str]:
    """The camera model to fit, the lens coefficients to estimate without a prior, and how it was
    chosen (``"auto"``: the nuisance lens of :func:`auto_lens`, after the start)."""
    mode = options.distortion
    if mode not in DISTORTION_MODES:
        raise InvalidInputError(f"--distortion: expected one of {', '.join(DISTORTION_MODES)}, got {mode!r}")
    lens = ds.camera.lens if ds.camera is not None else None
    if lens is not None:
        if mode != "auto":
            raise InvalidInputError(f"{ds.name}: --distortion {mode}: the dataset gives its lens (camera.distortion "
                                    f"or camera_info, {lens.name}); give its sigma to estimate it, or remove it")
        model = lens_camera_model(lens)
        held = "held fixed" if not lens.estimated.any() else "estimated from its prior"
        return model, (), f"lens model: {lens.name} from the dataset ({held})"
    if mode == "auto":
        return PINHOLE, (), "auto"
    if mode == "none":
        return PINHOLE, (), "lens model: pinhole (--distortion none)"
    est = DISTORTION_MODES[mode]
    return camera_model("plumb_bob"), est, f"lens model: plumb_bob, estimating {' '.join(est)} (--distortion {mode})"


#: the lens ``--distortion auto`` carries where the dataset gives none: OpenCV's default terms
#: without k3 (radial k1 k2, tangential p1 p2), GTSAM's Cal3DS2
AUTO_LENS = ("k1", "k2", "p1", "p2")

#: the nuisance prior of :data:`AUTO_LENS` (zero mean, these std-devs): wide enough for the lenses
#: of nine published plumb_bob calibrations of real cameras (eight ROS camera_info files in public
#: repositories, 640x480 to 1920x1080, and this project's UR5 capture): k1 from -0.42 to +0.17
#: (-0.415, -0.373, -0.362, -0.283, -0.280, -0.271, -0.257, -0.074, +0.170), k2 from -0.70 to +0.32 (+0.319,
#: +0.238, +0.181, +0.111, +0.104, +0.074, +0.052, +0.045, -0.697), p1 p2 up to 5e-3 in
#: magnitude (-5.05e-3, -4.96e-3, +3.96e-3, +2.98e-3, -2.94e-3, -2.83e-3); the strongest of them
#: within 1.7 (k1), 2.3 (k2) and 1.7 (p) sigma.  Not the simulator's draw range.
LENS_PRIOR_SIGMA = {"k1": 0.25, "k2": 0.3, "p1": 3e-3, "p2": 3e-3}

#: besides the refinement from the closed form (no distortion), the nuisance lens is refined again
#: from each of these k1 (held there first, then released; the best posterior kept): where the
#: point stays near the image centre, a strong lens' posterior has more than one optimum, and a
#: start without distortion can stop in the wrong one (8 deg off at k1 -0.4)
LENS_STARTS = (-0.3,)

#: the capture determines the lens poorly where a radial coefficient's posterior 1-sigma is more
#: than this share of its prior's (the data hold less than about 3x the prior's information)
POORLY_DETERMINED = 0.5
#: and the lens matters to the hand-eye where what it could be widens the hand-eye's rotation or
#: translation 1-sigma by more than this factor (against the lens held at its estimate)
MATTERS = 1.25

#: the one line of advice where the capture cannot determine the lens and it matters
LENS_ADVICE = ("spread the point to the image's corners, give camera_info, or calibrate the camera on a board")


def auto_lens(cap: Capture, fit: Callable[[Capture], Calibration], options: Options) -> tuple[Calibration, str]:
    """``--distortion auto`` where the dataset gives no lens: fit the plumb_bob lens
    :data:`AUTO_LENS` with the nuisance prior :data:`LENS_PRIOR_SIGMA` (never a pinhole on the
    strength of a test that cannot see the lens: a point that stays near the image centre hides a
    strong lens in the intrinsics and the hand-eye).  Returns the calibration, with a note where
    the capture cannot determine the lens and that widens the hand-eye's error bars
    (:func:`lens_advice`), and how the lens was chosen.  ``fit(cap)`` refines a camera model from
    the capture's start."""
    model = camera_model("plumb_bob")
    free = cap.with_model(model, (), dict(LENS_PRIOR_SIGMA))
    first = fit(free)
    fits = [first]
    if not well_determined(first):
        for k1 in LENS_STARTS:
            other = refit_from(free, first, k1, options)
            if other is not None:
                fits.append(other)
    # the optima compared at one pixel sigma (the smallest they found), as the robust rounds compare
    # their hypotheses: the posterior of each (every station's mixture likelihood, the lens prior)
    sigma = min(f.pixel_sigma for f in fits)
    cal = max(fits, key=lambda f: posterior_score(free, f, sigma))
    fitted = cal
    if not well_determined(cal):
        t0 = time.perf_counter()
        cal = marginalise_lens(free, cal, options)
        cal = replace(cal, timings_s={**cal.timings_s, "lens_sigma_points": time.perf_counter() - t0})
    prior = ", ".join(f"{k} {v:g}" for k, v in LENS_PRIOR_SIGMA.items())
    how = (f"lens model: plumb_bob, estimating {' '.join(AUTO_LENS)} {NUISANCE_LENS} (zero "
           f"mean, 1 sigma {prior}; --distortion auto, the default where the dataset gives no lens: "
           f"--distortion none for a pinhole)")
    advice = lens_advice(cal, fitted)
    if advice:
        cal = replace(cal, notes=(*cal.notes, advice))
    return cal, how


#: the data determine the lens where every radial coefficient's posterior 1-sigma is below this
#: share of its prior's (the data hold 100x the prior's information): its posterior is then
#: Gaussian to first order, and neither another start nor the sigma points change the fit (a
#: 10,000-station capture would otherwise refit the lens ten times)
WELL_DETERMINED = 0.1


def radial_sigmas(cal: Calibration) -> list[tuple[str, float]]:
    """The estimated radial coefficients of ``cal``'s nuisance lens (k1, k2) and their posterior
    1-sigma; empty without an estimated lens or its covariance."""
    if cal.lens is None or cal.cov_lens is None or cal.lens_estimated is None:
        return []
    names = [n for n, e in zip(cal.lens.model.COEFFICIENTS, cal.lens_estimated) if e]
    sd = np.sqrt(np.maximum(np.diag(cal.cov_lens), 0.0))
    return [(n, float(s)) for n, s in zip(names, sd) if n in ("k1", "k2") and n in LENS_PRIOR_SIGMA]


def well_determined(cal: Calibration) -> bool:
    """Whether the capture determines the nuisance lens of ``cal`` (:data:`WELL_DETERMINED`)."""
    radial = radial_sigmas(cal)
    return bool(radial) and max(s / LENS_PRIOR_SIGMA[n] for n, s in radial) < WELL_DETERMINED


def refit_from(free: Capture, first: Calibration, k1: float, options: Options) -> Calibration | None:
    """The nuisance-lens fit from another basin: from ``first`` (a fit of ``free``) with k1 held at
    ``k1``, then released, by least squares on ``first``'s inliers (its robust notes kept); None
    where a stage fails."""
    mask = np.array([s.used for s in first.stations])[free.index]
    K = free.model.vector(first.intrinsics.vector(), first.lens)
    K[5 + free.model.lens_names.index("k1")] = k1
    start = Estimate(m_T_c=first.m_T_camera, K=K, w_p=first.w_p_point)
    timings = dict(first.timings_s)
    try:
        held = least_squares(free.with_model(free.model, (), free.lens_prior, {"k1": k1}), mask, start, options,
                             timings)
        fin = least_squares(free, mask, replace(held.ref.estimate, w_T_m=None), options, timings)
    except HandEyeError:
        return None
    notes = [n for n in first.notes]
    if fin.note and fin.note not in notes:
        notes.append(fin.note)
    return assemble(free, first.initial, fin, mask, notes, timings)   # type: ignore[arg-type]


def marginalise_lens(free: Capture, cal: Calibration, options: Options) -> Calibration:
    """The covariance with the nuisance lens marginalised by sigma points instead of linearly.

    The lens' posterior (Gaussian at the fit) is spanned by ``2 m`` sigma points, ``+-sqrt(m)``
    standard deviations along its principal axes (``m`` = 4 coefficients, weights ``1 / 2m``);
    at each the lens is held and the rest refitted by least squares on the fit's inliers.  The
    joint covariance is then the covariance with the lens held (the Schur complement) plus the
    spread of those conditional optima, where that spread exceeds the linear one (a point near the
    image centre: the hand-eye bends with the lens far from linearly; the linear part is kept
    where it is larger: in a linear model the two agree exactly).  The estimate is not moved."""
    if cal.covariance is None or cal.lens is None or cal.cov_lens is None:
        return cal
    order = list(cal.joint_order)
    names = [n for n, e in zip(cal.lens.model.COEFFICIENTS, cal.lens_estimated) if e and n in LENS_PRIOR_SIGMA]
    if not names:
        return cal
    P = np.asarray(cal.covariance, dtype=np.float64)
    li = [order.index(n) for n in names]
    scale = np.array([LENS_PRIOR_SIGMA[n] for n in names])
    P_ll = P[np.ix_(li, li)]
    vals, vecs = np.linalg.eigh(P_ll / np.outer(scale, scale))
    lam = np.array([cal.lens.coefficients[cal.lens.model.COEFFICIENTS.index(n)] for n in names])
    K0 = free.model.vector(cal.intrinsics.vector(), cal.lens)
    mask = np.array([s.used for s in cal.stations])[free.index]
    lay = free.layout
    he, ki, pt = lay.slice("hand_eye"), lay.slice("intrinsics"), lay.slice("point")
    m = len(names)
    D = []
    for k in range(m):
        for sgn in (1.0, -1.0):
            point = lam + sgn * math.sqrt(m) * scale * vecs[:, k] * math.sqrt(max(vals[k], 0.0))
            K = K0.copy()
            for n, v in zip(names, point):
                K[5 + free.model.lens_names.index(n)] = v
            held = free.with_model(free.model, (), free.lens_prior, dict(zip(names, point.tolist())))
            try:
                fin = least_squares(held, mask, Estimate(m_T_c=cal.m_T_camera, K=K, w_p=cal.w_p_point), options, {})
            except HandEyeError:
                return cal    # a sigma point the data cannot fit: keep the linear covariance
            e = fin.ref.estimate
            d = np.zeros(len(order))
            d[he] = pose_error(cal.m_T_camera, e.m_T_c)
            d[ki] = e.K[:5] - K0[:5]
            d[li] = point - lam
            d[pt] = e.w_p - cal.w_p_point
            D.append(d)
    D_ = np.array(D)
    spread = D_.T @ D_ / len(D_)
    P_l = P[:, li]
    linear = P_l @ np.linalg.solve(P_ll, P_l.T)
    vals2, vecs2 = np.linalg.eigh(spread - linear)
    extra = (vecs2 * np.maximum(vals2, 0.0)) @ vecs2.T
    cov = P + 0.5 * (extra + extra.T)
    return replace(cal, covariance=cov, cov_m_T_camera=cov[he, he], cov_intrinsics=cov[ki, ki],
                   cov_w_p_point=cov[pt, pt])


def posterior_score(cap: Capture, cal: Calibration, sigma: float) -> float:
    """The log posterior of a nuisance-lens fit ``cal`` of ``cap`` at pixel sigma ``sigma``: every
    used station's mixture log-likelihood (``Capture.log_likelihood``: inliers Gaussian, outliers
    anywhere in the image) plus the log density of the lens prior."""
    est = Estimate(m_T_c=cal.m_T_camera, K=cap.model.vector(cal.intrinsics.vector(), cal.lens), w_p=cal.w_p_point)
    mask = np.array([s.used for s in cal.stations])[cap.index]
    prior = sum((cal.lens.coefficients[cal.lens.model.COEFFICIENTS.index(n)] / sd) ** 2
                for n, sd in LENS_PRIOR_SIGMA.items()) if cal.lens is not None else 0.0
    return cap.log_likelihood(est, mask, sigma) - 0.5 * prior


def lens_widening(cal: Calibration, fitted: Calibration | None = None) -> tuple[float, float]:
    """How much what the lens could be widens the hand-eye's 1-sigma: ``sqrt(trace)`` of the
    rotation's and the translation's marginal covariance (``cal``'s) over that with the estimated
    lens coefficients held at their estimate (the conditional covariance of ``fitted``'s joint
    covariance: the fit before :func:`marginalise_lens`; ``cal`` where None).  ``(1, 1)`` without
    an estimated lens or a joint covariance."""
    fitted = cal if fitted is None else fitted
    if fitted.covariance is None or cal.lens is None or cal.lens_estimated is None:
        return 1.0, 1.0
    order = list(fitted.joint_order)
    lens_idx = [order.index(n) for n, e in zip(cal.lens.model.COEFFICIENTS, cal.lens_estimated)
                if e and n in order]
    if not lens_idx:
        return 1.0, 1.0
    P = np.asarray(fitted.covariance, dtype=np.float64)
    he = list(range(6))
    P_hl = P[np.ix_(he, lens_idx)]
    cond = P[np.ix_(he, he)] - P_hl @ np.linalg.solve(P[np.ix_(lens_idx, lens_idx)], P_hl.T)
    out = []
    for b in (slice(0, 3), slice(3, 6)):
        marg = float(np.trace(cal.cov_m_T_camera[b, b]))
        out.append(float(np.sqrt(marg / max(float(np.trace(cond[b, b])), 1e-300 * max(marg, 1e-300)))))
    return out[0], out[1]


def lens_advice(cal: Calibration, fitted: Calibration | None = None) -> str | None:
    """The one note where the capture cannot determine the nuisance lens (a radial coefficient's
    posterior 1-sigma above :data:`POORLY_DETERMINED` of its prior's) and the lens matters to
    the hand-eye (:func:`lens_widening` of ``cal`` against ``fitted`` above :data:`MATTERS`), with
    the advice that fixes it; None otherwise."""
    poor = [(n, s) for n, s in radial_sigmas(cal) if s > POORLY_DETERMINED * LENS_PRIOR_SIGMA[n]]
    if not poor:
        return None
    rot, tra = lens_widening(cal, fitted)
    if max(rot, tra) <= MATTERS:
        return None
    said = ", ".join(f"{n} 1 sigma {s:.3g} of the prior's {LENS_PRIOR_SIGMA[n]:g}" for n, s in poor)
    return (f"the capture cannot determine the lens ({said}), and what it could be widens the hand-eye's error "
            f"bars {rot:.1f}x (rotation) / {tra:.1f}x (translation): {LENS_ADVICE}")
