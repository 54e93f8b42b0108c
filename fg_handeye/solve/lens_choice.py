"""The fixed point's lens where the dataset gives none: the model --distortion asks for, and under
auto the score tests (and the rejections a lens would predict) that choose between a pinhole and a
lens.
"""

from __future__ import annotations

from typing import Callable

import math

import numpy as np

from .closed_form import name_list
from ..io.dataset import Dataset
from ..errors import DegenerateMotionError, HandEyeError, InvalidInputError, OptimizationError
from ..core.projection import PINHOLE, CameraModel, camera_model, lens_camera_model
from .graph import Estimate
from ..core.noise import chi2_quantile, f_quantile, station_covariance, whiten
from ..io.result import Calibration
from .robust import REJECT_PROBABILITY
from .options import Options
from .point_capture import Capture
from .point_fit import least_squares


#: where a dataset gives no lens, ``--distortion`` estimates these coefficients (GTSAM's Cal3DS2)
DISTORTION_MODES = {"none": (), "k1": ("k1",), "k1k2": ("k1", "k2"), "plumb_bob": ("k1", "k2", "p1", "p2"),
                    "auto": ()}


#: the level of the tests that choose the lens under ``--distortion auto`` (at 1e-2 auto chose a
#: lens in 2-4 % of pinhole scenes and the pinhole benchmark's error / bound rose to 1.11)
LENS_TEST_ALPHA = 1e-3


def requested_model(ds: Dataset, options: Options) -> tuple[CameraModel, tuple[str, ...], str]:
    """The camera model to fit, the lens coefficients to estimate without a prior, and how it was
    chosen (``"auto"``: decided after a pinhole fit)."""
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


#: the lens ``--distortion auto`` fits where the pinhole's residuals show one: OpenCV's default
#: terms without k3 (radial k1 k2, tangential p1 p2).  All four are estimated: a term left out
#: because it is not significant (a decentring of a few 1e-4, which the principal point and the
#: hand-eye rotation nearly absorb) still biases the hand-eye by more than its error bars.
AUTO_LENS = ("k1", "k2", "p1", "p2")
#: the score tests at the pinhole fit, each at half of :data:`LENS_TEST_ALPHA` (Bonferroni)
AUTO_LENS_TESTS = (("k1", "k2"), AUTO_LENS)


def auto_lens(cap: Capture, fit: Callable[[Capture], Calibration], options: Options) -> tuple[Calibration, str]:
    """``--distortion auto`` where the dataset gives no lens: fit the pinhole, and fit the lens
    :data:`AUTO_LENS` where its residuals show one: a score test at the pinhole fit of the radial
    terms (2 dof) or of all four (4 dof) is significant (each at half of
    :data:`LENS_TEST_ALPHA`).  Where the pinhole fit rejected more stations than its false alarms
    give (a strong lens makes the image's border look like outliers), a lens is fitted on the
    pinhole's inliers: where it predicts at least half of the rejected stations, and two or more,
    the lens is chosen (a gross outlier is not predicted by a lens that never saw it; on a small
    capture the lens' prediction is wide enough to take one in).  ``fit(cap)`` refines a camera model
    from the capture's start."""
    lens_cap = cap.with_model(camera_model("plumb_bob"), AUTO_LENS)
    names = " ".join(AUTO_LENS)
    try:
        pinhole: Calibration | None = fit(cap)
    except (DegenerateMotionError, OptimizationError) as e:  # a strongly distorted capture may not fit a pinhole
        pinhole, why = None, f"the pinhole fit failed ({e})"
    if pinhole is not None:
        significant, said = lens_tests(cap, pinhole)
        rejected = [s.id for s in pinhole.stations if s.outlier]
        if not more_than_false_alarms(len(rejected), int(sum(s.used or s.outlier for s in pinhole.stations))):
            rejected = []   # what the test's false alarms give: no sign of a lens
        if significant:
            why = f"a lens explains the residuals significantly better than a pinhole, at {LENS_TEST_ALPHA:g}: {said}"
        elif not rejected:
            return pinhole, (f"lens model: pinhole (--distortion auto: a lens does not explain the residuals "
                             f"significantly better, at {LENS_TEST_ALPHA:g}: {said})")
        else:
            back = predicted_by_a_lens(lens_cap, pinhole, options)
            if len(back) >= max(2, (len(rejected) + 1) // 2):
                return fit(lens_cap), (
                    f"lens model: plumb_bob, estimating {names} (--distortion auto: the pinhole fit rejected "
                    f"{len(rejected)} station(s), and a lens fitted on the others predicts {name_list(back)} within "
                    f"their error (a strong lens: the image's border looks like outliers to a pinhole); the "
                    f"pinhole's score tests at {LENS_TEST_ALPHA:g}: {said})")
            return pinhole, (f"lens model: pinhole (--distortion auto: a lens does not explain the residuals "
                             f"significantly better, at {LENS_TEST_ALPHA:g}: {said}; nor does a lens fitted on "
                             f"the other stations predict the {len(rejected)} the pinhole rejected)")
    return fit(lens_cap), f"lens model: plumb_bob, estimating {names} (--distortion auto: {why})"


def predicted_by_a_lens(lens_cap: Capture, pinhole: Calibration, options: Options) -> list[str]:
    """The stations the pinhole rejected that a lens fitted on the pinhole's inliers predicts
    (the deleted-residual test of a station outside the fit: its residual against the prediction's
    covariance).  A lens that never saw them cannot bend towards a gross outlier, so an outlier is
    not predicted; the border of a strongly distorted image is."""
    idx = lens_cap.index
    was = np.array([s.used for s in pinhole.stations])[idx]
    out = np.array([s.outlier for s in pinhole.stations])[idx]
    start = Estimate(m_T_c=pinhole.m_T_camera, K=lens_cap.model.vector(pinhole.intrinsics.vector(), None),
                     w_p=pinhole.w_p_point)
    try:
        fin = least_squares(lens_cap, was, start, options, {})
    except HandEyeError:
        return []
    # at the pinhole's pixel sigma: a lens fit free to widen its own (a stated sigma too small for
    # the residuals) would predict anything
    ok = lens_cap.inlier_test(fin.ref.estimate, was, pinhole.pixel_sigma, False)
    return [lens_cap.ids[i] for i in np.flatnonzero(out & ok)]


def more_than_false_alarms(r: int, n: int, alpha: float = LENS_TEST_ALPHA) -> bool:
    """Whether ``r`` rejections among ``n`` stations are more than the outlier test's false alarms
    (:data:`REJECT_PROBABILITY` each) give, at ``alpha``: a Poisson tail ``P(X >= r) < alpha``.
    Ten rejections of 10,000 good stations are the test's size, not a lens."""
    if r == 0:
        return False
    lam = n * REJECT_PROBABILITY
    term = math.exp(-lam)
    below = 0.0
    for k in range(r):          # P(X <= r - 1)
        below += term
        term *= lam / (k + 1)
    return 1.0 - below < alpha


def lens_tests(cap: Capture, pinhole: Calibration) -> tuple[bool, str]:
    """The score tests of :data:`AUTO_LENS_TESTS` at a pinhole fit: (any significant, what they said)."""
    tests = []
    for group in AUTO_LENS_TESTS:
        score, bound = lens_score(cap, pinhole, group, LENS_TEST_ALPHA / len(AUTO_LENS_TESTS))
        tests.append((group, score, bound))
    said = "; ".join(f"{' '.join(g)}: score statistic {sc:.3g} {'>' if sc > b else '<='} {b:.3g}" for g, sc, b in tests)
    return any(sc > b for _, sc, b in tests), said


def lens_score(cap: Capture, fit: Calibration, group: tuple[str, ...], alpha: float = LENS_TEST_ALPHA
               ) -> tuple[float, float]:
    """Score (Lagrange multiplier) statistic of adding the lens terms ``group`` at ``fit`` (a
    pinhole fit of ``cap``), and its bound at ``alpha``.

    At the fit's optimum on its inliers, with the residuals and Jacobians whitened by each
    station's covariance (pixel sigma of the fit, robot noise): ``S = g_k^T [N^-1]_kk g_k`` with
    ``g = A^T r`` and ``N = A^T A`` (+ priors) over the fit's free parameters and ``group``;
    chi-square with ``len(group)`` dof where the terms are not there.  Where the pixel sigma was
    estimated from the fit's residuals (which hold the terms' misfit too), ``S`` is measured
    against the variance the residuals keep with them, ``(RSS0 - S) / (nu0 - k)`` (k F(k, nu0 - k),
    for which chi-square k is the large-sample bound)."""
    model = camera_model("plumb_bob")
    test_cap = cap.with_model(model, group)
    mask = np.array([s.used for s in fit.stations])[cap.index]
    K = model.vector(fit.intrinsics.vector(), fit.lens)
    est = Estimate(m_T_c=fit.m_T_camera, K=K, w_p=fit.w_p_point)
    J, R = test_cap.linearise(est)
    C = station_covariance(fit.pixel_sigma, R, len(cap.uv))
    Jw, rw = whiten(J[mask], test_cap.commanded_residuals(est)[mask], C[mask])
    A = Jw.reshape(-1, Jw.shape[2])
    N = A.T @ A
    pi = test_cap.prior_info()
    if pi is not None:
        N = N + pi
    g = A.T @ rw.ravel()
    free = list(test_cap.free)
    k = [free.index(test_cap.layout.index(name)) for name in group]
    Ninv = np.linalg.pinv(N)
    score = float(g[k] @ Ninv[np.ix_(k, k)] @ g[k])
    if fit.pixel_sigma_estimated:
        # the fit's sigma includes what the terms would explain: measure the score against the
        # residual variance left with them (to first order: RSS1 = RSS0 - S sigma0^2); the
        # statistic is then k F(k, nu0 - k), whose bound is F's, not chi-square's
        q = len(group)
        rss0, dof0 = max(float(np.sum(rw**2)), 1e-300), max(cap.residual_dof(mask), q + 1)
        rss1 = max(rss0 - score, 1e-12 * rss0)
        score = score / (rss1 / (dof0 - q))
        return score, q * f_quantile(alpha, q, dof0 - q)
    return score, chi2_quantile(alpha, len(group))
