"""Planning: from a request (or a capture and its calibration) to the plan and its prediction.

1. the guess: the start pixel back-projected (through the lens) to the start distance;
2. the candidate pool (``pool.candidate_pool``);
3. the selection by information (``design.select``) and the continuous refinement
   (``design.refine_stations``), in ``calibrate``'s camera model for the plan's dataset
   (``model.camera_setup``);
4. the order (``route.order_path``);
5. the prediction (``prediction.predict_capture``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from ..solve.point_capture import robot_covariance
from ..solve.closed_form import check_motions, classify_motions
from ..io.dataset import CameraPrior, Dataset, RobotSigma, Setup, Station, moving_frame
from ..errors import DegenerateMotionError, InvalidInputError
from .design import (balanced_weights, closed_form_design, criterion_weights, refine_stations, regulariser, select,
                     station_information)
from .model import CameraSetup, Guess, camera_setup, guess_lens, guess_point, pixels
from .output import Plan
from .pool import MIN_TILT_RAD, Pool, candidate_pool, scattered_stations, tilt_rad
from .prediction import predict_capture
from .request import MIN_PLAN_ROTATIONS, MIN_PLAN_TRANSLATIONS, GuessSigma, PlanRequest, Workspace
from .route import order_path
from .view import GUESS_SIGMA_DISTANCE, VIEW_Z, Roughness, loss_probability

Array = NDArray[np.float64]

#: the intrinsics' std-dev [px] a plan writes where the request's are a rough guess but the plan
#: must carry a ``camera`` (to hold its lens): no prior (``graph.NO_PRIOR_SIGMA``; dataset v1
#: cannot say "no prior" for the intrinsics of a camera it gives)
FREE_SIGMA_PX = 1e8


def _too_small(what: str, request_name: str, pool: Pool, need: str) -> DegenerateMotionError:
    return DegenerateMotionError(
        f"{request_name}: the workspace is too small for a determinable capture: {what} "
        f"({len(pool.base_T_flange) - 1} feasible poses of {pool.drawn} drawn; {pool.rejected['box']} left the box "
        f"or the tilt, {pool.rejected['view']} lost the point, with the margin widened for a rough guess): {need}")


def _plan_dataset(setup: Setup, image_size: tuple[int, int], base_T_flange: Array, motions: list[str],
                  pixel_sigma: float, robot_sigma: RobotSigma | None, camera: CameraPrior | None,
                  length_unit: str, prefix: str = "p", taken: frozenset[str] = frozenset()) -> Dataset:
    ids = (f"{prefix}{k:03d}" for k in range(len(base_T_flange) + len(taken)))
    ids = [i for i in ids if i not in taken][:len(base_T_flange)]
    stations = tuple(Station(id=i, base_T_flange=T, motion=m) for i, T, m in zip(ids, base_T_flange, motions))
    return Dataset(setup=setup, image_size=image_size, stations=stations, pixel_sigma=pixel_sigma,
                   robot_sigma=robot_sigma, camera=camera, length_unit=length_unit)


#: the design criteria :func:`plan` offers: "minimax" (the default), the balanced criterion with
#: the rotation weighted so that both hand-eye blocks improve by the same factor (:class:`_Minimax`);
#: "distance", the mean-square displacement the hand-eye error causes at the working distance
#: (``design.criterion_weights``); "balanced", each hand-eye block relative to a typical capture
#: from the pool (``design.balanced_weights``)
CRITERIA = ("minimax", "distance", "balanced")
#: "minimax": selections tried at most, the imbalance (log of the two blocks' relative
#: variances) accepted, the first guess of its slope by the log rotation weight (measured about
#: 0.3 on the benchmark's scenes), and the log weights searched
MINIMAX_STEPS = 4
MINIMAX_TOLERANCE = 0.03
MINIMAX_SLOPE = 0.3
MINIMAX_LOG_RANGE = 3.0
#: plan --add's candidate pool: after a calibration the view barely binds, and richer candidates
#: pay: 2.5x the candidates at 0.4-1.6 x the distance (rather than 0.6-1.4) made the 2-phase
#: capture's translation 1-sigma 0.82x (median; the rotation's unchanged) on 4 hidden-like scenes
#: at N = 20; 0.25-2.0 x the distance, 0.90x that again (6 scenes; the rotation's again unchanged,
#: as with 20 deg tilts at least, or 2x the refinement's passes and tries: benchmarks/RESULTS.md)
ADD_POOL_TRANSLATIONS = 2000
ADD_POOL_ROTATIONS = 8000
ADD_DISTANCE_RANGE = (0.25, 2.0)
#: the typical capture the balanced criteria (and the minimax) measure a plan against: "pool", the
#: candidate pool's (the default), or "scattered", stations scattered through the box keeping
#: the point in view (an operator's, ``pool.scattered_stations``; on 4 hidden-like scenes of
#: benchmarks/plan_operator.py it moved the ratios to the operator by -11 % to +8 %, no gain)
TYPICAL = ("pool", "scattered")


def _reference(typical: str, setup: Setup, guess: Guess, image_size: tuple[int, int], workspace: Workspace,
               margin: float, T0: Array, seed: int) -> Array | None:
    if typical not in TYPICAL:
        raise InvalidInputError(f"typical: expected one of {', '.join(TYPICAL)}, got {typical!r}")
    if typical == "pool":
        return None
    return scattered_stations(setup, guess, image_size, workspace, margin, T0, np.random.default_rng([seed, 2]))


def _weights(A: Array, n: int, prior: Array, d0: float, existing: Array | None, criterion: str,
             rotation_weight: float) -> Array:
    if criterion == "balanced":
        return balanced_weights(A, n, prior, existing, rotation_weight=rotation_weight)
    return criterion_weights(d0, A.shape[2])


def _check_criterion(criterion: str, rotation_weight: float) -> None:
    if criterion not in CRITERIA:
        raise InvalidInputError(f"criterion: expected one of {', '.join(CRITERIA)}, got {criterion!r}")
    if not (np.isfinite(rotation_weight) and rotation_weight > 0):
        raise InvalidInputError(f"rotation_weight: expected a positive number, got {rotation_weight!r}")


def _choose(setup: Setup, pool: Pool, guess: Guess, image_size: tuple[int, int], n: int, d0: float,
            ds_model: Dataset, name: str, camera: CameraSetup, *, existing: Array | None = None,
            fixed: tuple[int, ...] = (0,), min_t: int = MIN_PLAN_TRANSLATIONS,
            min_r: int = MIN_PLAN_ROTATIONS, criterion: str = "distance",
            rotation_weight: float = 1.0,
            reference: Array | None = None) -> tuple[NDArray[np.intp], int, Array, Callable[[Array], Array] | None]:
    """Select ``n`` pool entries for the model of ``ds_model`` (noise, robot) and ``camera``; returns
    them, how many of them (the first) are fixed (``fixed``, or, for a plan from a request, the
    start and the closed form's translations: :func:`design.closed_form_design`), the
    criterion's weights and, for the minimax, how the refinement updates them.  ``reference``
    (m, 4, 4): the stations whose mean information makes the balanced criteria's typical capture
    (:func:`pool.scattered_stations`), instead of the pool's."""
    n_t = int(pool.is_translation.sum()) - len(fixed)
    n_r = int((~pool.is_translation).sum())
    if n_t < min_t:
        raise _too_small(f"only {max(n_t, 0)} pure translations at the start orientation keep the point in view "
                         f"and the flange in the box, {min_t} are needed", name, pool,
                         "enlarge the box around the start (along the viewing direction too) or reduce margin_px")
    if n_r < min_r:
        raise _too_small(f"only {n_r} rotations fit, {min_r} are needed", name, pool,
                         "enlarge max_tilt_deg and the box, or reduce margin_px")
    if len(pool.base_T_flange) - len(fixed) < n - len(fixed):
        raise _too_small(f"only {len(pool.base_T_flange) - len(fixed)} feasible poses for {n - len(fixed)} stations",
                         name, pool, "enlarge the box and max_tilt_deg, reduce margin_px, or plan fewer stations")
    free = camera.free
    cov = robot_covariance(ds_model, pool.base_T_flange)
    A = station_information(setup, pool.base_T_flange, guess, ds_model.pixel_sigma, cov, camera.model)[:, :, free]
    prior, reg = camera.prior_info(), regulariser(guess, image_size, d0, camera.layout, free)
    A_ref = A
    if reference is not None and len(reference) >= 2 * A.shape[2]:
        A_ref = np.concatenate([A[:1], station_information(setup, reference, guess, ds_model.pixel_sigma,
                                                           robot_covariance(ds_model, reference),
                                                           camera.model)[:, :, free]])
    if fixed == (0,) and min_t > 0:
        # the closed form's translations first: the start and min_t translations that determine its
        # step 1 best (a camera resection needs them spread in 3-D; the factor graph's criterion
        # alone may leave them nearly coplanar, and the start then fails on noisy pixels)
        t_idx = np.flatnonzero(pool.is_translation)            # the start first
        cols, w_cf = closed_form_design(camera.layout, free, float(np.mean(guess.intrinsics.vector()[:2])))
        sel = select(A[t_idx][:, :, cols], np.ones(len(t_idx), dtype=bool), 1 + min_t,
                     prior=prior[np.ix_(cols, cols)], weights=w_cf, regulariser=reg[np.ix_(cols, cols)], fixed=(0,),
                     min_translations=min_t, min_rotations=0)
        fixed, min_t = tuple(int(t_idx[k]) for k in sel), 0

    def run(w: Array) -> NDArray[np.intp]:
        return select(A, pool.is_translation, n, prior=prior, weights=w, regulariser=reg, fixed=fixed,
                      min_translations=min_t, min_rotations=min_r, existing=existing)

    if criterion != "minimax":
        weights = _weights(A_ref, n, prior, d0, existing, criterion, rotation_weight)
        return run(weights), len(fixed), weights, None
    mm = _Minimax(A_ref, n, prior, existing)
    chosen = mm.select(A, prior + (existing if existing is not None else 0.0), run)
    return chosen, len(fixed), mm.weights(), mm.reweight


class _Minimax:
    """The minimax criterion: the balanced criterion (``design.balanced_weights``) with the
    rotation weighted so that the hand-eye rotation and translation improve by the same factor
    over the typical capture.  The larger of the two relative variances is then the smallest
    the criteria of this family reach.  The weight's log follows secant steps on the imbalance
    (the log of the two relative variances' quotient): over :data:`MINIMAX_STEPS` selections,
    then once per refinement pass (:meth:`reweight`)."""

    def __init__(self, A: Array, n: int, prior: Array, existing: Array | None) -> None:
        self.w1 = balanced_weights(A, n, prior, existing)
        self.log_weight, self.slope = 0.0, MINIMAX_SLOPE

    def weights(self, log_weight: float | None = None) -> Array:
        w = self.w1.copy()
        w[0:3] *= math.exp(self.log_weight if log_weight is None else log_weight)
        return w

    def imbalance(self, C: Array) -> float:
        return float(np.log(self.w1[0] * np.trace(C[0:3, 0:3]) / (self.w1[3] * np.trace(C[3:6, 3:6]))))

    def step(self, g: float) -> float:
        return float(np.clip(self.log_weight + g / self.slope, -MINIMAX_LOG_RANGE, MINIMAX_LOG_RANGE))

    def select(self, A: Array, base: Array, run: Callable[[Array], NDArray[np.intp]]) -> NDArray[np.intp]:
        def imbalance(chosen: NDArray[np.intp]) -> float:
            return self.imbalance(np.linalg.inv(base + np.einsum("nji,njk->ik", A[chosen], A[chosen])))

        x = self.log_weight
        chosen = run(self.weights(x))
        g = imbalance(chosen)
        best = (abs(g), chosen, x)
        for _ in range(MINIMAX_STEPS - 1):
            if abs(g) < MINIMAX_TOLERANCE:
                break
            self.log_weight = x
            x_new = self.step(g)
            if x_new == x:
                break
            c_new = run(self.weights(x_new))
            g_new = imbalance(c_new)
            if abs(g_new) < best[0]:
                best = (abs(g_new), c_new, x_new)
            if g_new != g:
                self.slope = float(np.clip((g - g_new) / (x_new - x), 0.05, 5.0))
            x, g = x_new, g_new
        self.log_weight = best[2]
        return best[1]

    def reweight(self, C: Array) -> Array:
        """The weights for the next refinement pass, from the stations' covariance ``C`` now."""
        self.log_weight = self.step(self.imbalance(C))
        return self.weights()


def request_guess(request: PlanRequest) -> Guess:
    """The guess of a request: its hand-eye, intrinsics and lens, and the point back-projected from
    the start pixel (through the lens) to the start distance."""
    r = request
    w_p = guess_point(r.setup, r.base_T_flange_start, r.m_T_camera_guess, r.intrinsics, r.point_pixel,
                      r.point_distance_m, r.lens)
    return Guess(m_T_camera=r.m_T_camera_guess, intrinsics=r.intrinsics, w_p_point=w_p, lens=r.lens)


def guess_roughness(sigma: GuessSigma, z: float | None = None) -> Roughness:
    """The robust view's set for a guess error of 1-sigma ``sigma``: the ellipsoid of ``z``
    (:data:`view.VIEW_Z` by default) sigmas, the start distance's sigma
    :data:`view.GUESS_SIGMA_DISTANCE`."""
    var = np.r_[[sigma.rotation_rad**2] * 3, [sigma.translation_m**2] * 3, sigma.focal**2, GUESS_SIGMA_DISTANCE**2]
    return Roughness.gaussian(np.diag(var), VIEW_Z if z is None else z)


def request_roughness(request: PlanRequest, z: float | None = None) -> Roughness:
    """The set a request's plan keeps the point in view over: the worst case of the rough set
    (:class:`view.Roughness`'s defaults) without ``guess_sigma``, else :func:`guess_roughness`."""
    return Roughness() if request.guess_sigma is None else guess_roughness(request.guess_sigma, z)


def result_roughness(calibration, d0: float, ray: Array, z: float | None = None) -> Roughness:  # noqa: ANN001
    """The robust view's set after a calibration: the ellipsoid of ``z`` sigmas of its own error
    bars: the hand-eye's covariance (6 x 6, its correlations kept), the focal length's relative
    variance and the point's along the reference ray ``ray`` (unit, in the point's frame) at the
    distance ``d0`` (the blocks taken as uncorrelated)."""
    C = np.zeros((8, 8))
    C[:6, :6] = calibration.cov_m_T_camera
    f = float(np.mean(calibration.intrinsics.vector()[:2]))
    C[6, 6] = float(np.max(np.diag(calibration.cov_intrinsics)[:2])) / f**2
    C[7, 7] = float(ray @ calibration.cov_w_p_point @ ray) / d0**2
    return Roughness.gaussian(C, VIEW_Z if z is None else z)


def request_pool(request: PlanRequest, seed: int = 0, rough: Roughness | None = None) -> tuple[Guess, Pool]:
    """The guess and the candidate pool of a request (kept in view over ``rough``, by default
    :func:`request_roughness`)."""
    r = request
    guess = request_guess(r)
    pool = candidate_pool(r.setup, guess, r.image_size, r.workspace, r.margin_px, r.base_T_flange_start,
                          r.point_pixel, r.point_distance_m, np.random.default_rng(seed),
                          rough=request_roughness(r) if rough is None else rough)
    return guess, pool


def plan_camera(request: PlanRequest) -> CameraPrior | None:
    """The ``camera`` a plan's dataset carries: none for rough intrinsics without a lens (calibrate
    estimates them); the request's prior where it gives ``sigma``; with a lens, the lens (held
    fixed, or a prior with its ``sigma``) and the intrinsics with the request's ``sigma``, or
    without a prior (:data:`FREE_SIGMA_PX`)."""
    r = request
    if r.lens is None:
        return None if r.camera_sigma is None else CameraPrior(intrinsics=r.intrinsics, sigma=r.camera_sigma)
    sigma = r.camera_sigma if r.camera_sigma is not None else np.full(5, FREE_SIGMA_PX)
    return CameraPrior(intrinsics=r.intrinsics, sigma=sigma, lens=r.lens)


def plan_model(request: PlanRequest, base_T_flange: Array | None = None) -> Dataset:
    """A plan dataset with the request's noise, robot and camera model (the start alone by default)."""
    r = request
    T = r.base_T_flange_start[None] if base_T_flange is None else base_T_flange
    is_t = tilt_rad(T, r.base_T_flange_start[:3, :3]) < 1e-9
    return _plan_dataset(r.setup, r.image_size, T, ["translation" if t else "rotation" for t in is_t],
                         r.pixel_sigma, r.robot_sigma, plan_camera(r), r.length_unit)


def plan(request: PlanRequest, *, seed: int = 0, refine: bool = True, criterion: str = "minimax",
         rotation_weight: float = 1.0, view_z: float | None = None, typical: str = TYPICAL[0]) -> Plan:
    """Plan ``request.stations`` stations (the start first) and predict their covariance.

    The stations are chosen from the candidate pool (``design.select``), then, with ``refine``,
    moved in the continuous workspace (``design.refine_stations``), both minimising ``criterion``
    (:data:`CRITERIA`; "balanced" weighs its rotation block by ``rotation_weight``,
    ``design.balanced_weights``; "minimax" chooses that weight).  The point is kept in view over
    :func:`request_roughness` (``view_z``: the ellipsoid's radius where the request states
    ``guess_sigma``; :data:`view.VIEW_Z` by default).

    Raises
    ------
    DegenerateMotionError
        The workspace (box, tilt, margin) is too small for a capture that determines the
        calibration; the message says what to enlarge.
    """
    t_start = time.perf_counter()
    _check_criterion(criterion, rotation_weight)
    r = request
    rough = request_roughness(r, view_z)
    guess, pool = request_pool(r, seed, rough)
    t_pool = time.perf_counter()
    model = plan_model(r)
    cs = camera_setup(model)
    ref = _reference(typical, r.setup, guess, r.image_size, r.workspace, r.margin_px, r.base_T_flange_start, seed)
    chosen, n_fixed, weights, reweight = _choose(r.setup, pool, guess, r.image_size, r.stations, r.point_distance_m,
                                                 model, r.name, cs, criterion=criterion,
                                                 rotation_weight=rotation_weight, reference=ref)
    T, is_t, uv = pool.base_T_flange[chosen], pool.is_translation[chosen], pool.uv_px[chosen]
    t_sel = time.perf_counter()
    if refine:
        T, uv = refine_stations(r.setup, T, is_t, guess, r.image_size, r.workspace, r.margin_px, T0=r.base_T_flange_start,
                                uv0=r.point_pixel, d0=r.point_distance_m, rng=np.random.default_rng([seed, 1]),
                                pixel_sigma=r.pixel_sigma, model=model, camera=cs,
                                weights=weights, fixed=n_fixed, reweight=reweight, rough=rough)
    t_ref = time.perf_counter()
    p = _finish(r.setup, r.image_size, pool, T, is_t, uv, guess, model, r.name, cs,
                timings={"pool": t_pool - t_start, "select": t_sel - t_pool, "refine": t_ref - t_sel},
                t_start=t_start)
    return replace(p, risk=_risk(p, r.image_size, r.margin_px, r.base_T_flange_start, r.point_pixel,
                                 r.point_distance_m, rough))


def _risk(p: Plan, image_size: tuple[int, int], margin: float, T0: Array, uv0: Array, d0: float,
          rough: Roughness) -> tuple[float, float] | None:
    if not rough.ellipsoid:
        return None
    setup = p.dataset.setup
    pm, pi = loss_probability(setup, moving_frame(setup, p.dataset.base_T_flange()), p.guess, image_size, margin, T0,
                              uv0, d0, rough)
    return float(pm.sum()), float(pi.sum())


def _finish(setup: Setup, image_size: tuple[int, int], pool: Pool, T: Array, is_t: NDArray[np.bool_], uv: Array,
            guess: Guess, model: Dataset, name: str, camera: CameraSetup, *, timings: dict[str, float],
            t_start: float, existing: Dataset | None = None, prefix: str = "p",
            taken: frozenset[str] = frozenset()) -> Plan:
    if existing is None:
        order = order_path(T)
    else:   # start from the existing capture's last station
        order = order_path(np.concatenate([existing.base_T_flange()[-1:], T]))[1:] - 1
    T, is_t, uv = T[order], is_t[order], uv[order]
    motions = ["translation" if t else "rotation" for t in is_t]
    ds = _plan_dataset(setup, image_size, T, motions, model.pixel_sigma, model.robot_sigma, model.camera,
                       model.length_unit, prefix, taken)
    whole = ds if existing is None else replace(existing, stations=existing.stations + ds.stations)
    w_T_m = moving_frame(setup, whole.base_T_flange())
    hints = [s.motion for s in whole.stations]
    try:
        check_motions(w_T_m, classify_motions(w_T_m[:, :3, :3], hints, [s.id for s in whole.stations]))
    except DegenerateMotionError as e:
        raise DegenerateMotionError(f"{name}: the workspace is too small for a determinable capture: {e}; "
                                    f"enlarge the box and max_tilt_deg") from e
    t0 = time.perf_counter()
    pred = predict_capture(whole, guess, camera=camera)
    timings = {**timings, "predict": time.perf_counter() - t0, "total": time.perf_counter() - t_start}
    return Plan(dataset=ds, guess=guess, expected_uv_px=uv, prediction=pred,
                pool={"candidates": len(pool.base_T_flange), "drawn": pool.drawn, **pool.rejected},
                timings_s=timings, request=name)


def plan_additions(dataset: Dataset, calibration, n: int, *, request: PlanRequest | None = None,  # noqa: ANN001
                   seed: int = 0, refine: bool = True, criterion: str = "minimax", view_z: float | None = None,
                   rough: Roughness | None = None, typical: str = TYPICAL[0], rotation_weight: float = 1.0) -> Plan:
    """The ``n`` stations that most reduce the predicted hand-eye covariance of an existing capture.

    The guess is the calibration (its lens included), and so is the camera model (the dataset's
    camera, else the lens the calibration chose); the point is kept in view over the ellipsoid
    of ``view_z`` sigmas of the calibration's own error bars (:func:`result_roughness`; or over
    ``rough`` if given): the margin shrinks with the result's error bars.  The capture counts with the stations the calibration used
    (skipped and rejected ones left out).  The workspace comes from ``request`` if given, else
    from the capture: the box of its flange positions, its largest tilt from the reference
    orientation, its smallest observed margin (at least 10 px).  The plan holds only the new
    stations (ids ``a000``..., motion hints relative to the capture's reference); its prediction
    is of the whole capture.  ``criterion`` is :func:`plan`'s (the typical capture of "balanced"
    and "minimax" is the existing one plus ``n`` typical pool stations).
    """
    t_start = time.perf_counter()
    _check_criterion(criterion, rotation_weight)
    name = dataset.name
    if n < 1:
        raise InvalidInputError(f"--add: expected a positive number of stations, got {n}")
    if dataset.setup is not calibration.setup:
        raise InvalidInputError(f"{name}: field setup: {dataset.setup.value}, but the result is for "
                                f"{calibration.setup.value}")
    if dataset.pixel_sigma is None:
        dataset = replace(dataset, pixel_sigma=float(calibration.pixel_sigma))
    taken = frozenset(s.id for s in dataset.stations)
    used = {s.id for s in calibration.stations if s.used}
    if used and any(s.id in used for s in dataset.stations):
        # the information already captured is that of the stations the calibration used
        dataset = replace(dataset, stations=tuple(s for s in dataset.stations if s.id in used))
    guess = Guess(m_T_camera=calibration.m_T_camera, intrinsics=calibration.intrinsics,
                  w_p_point=calibration.w_p_point, lens=guess_lens(dataset, calibration))
    cs = camera_setup(dataset, calibration)
    b_T_f = dataset.base_T_flange()
    w_T_m = moving_frame(dataset.setup, b_T_f)
    motions = classify_motions(w_T_m[:, :3, :3], [s.motion for s in dataset.stations], [s.id for s in dataset.stations])
    ref = motions.reference
    T0 = b_T_f[ref]
    uv0_all, _, _ = pixels(w_T_m, guess.m_T_camera, guess.intrinsics.vector(), guess.w_p_point, guess.lens)
    uv0, d0 = uv0_all[ref], float(np.linalg.norm(guess.w_p_point - (w_T_m[ref] @ guess.m_T_camera)[:3, 3]))
    if request is not None:
        workspace, margin = request.workspace, request.margin_px
    else:
        pos = b_T_f[:, :3, 3]
        workspace = Workspace(box_min=pos.min(axis=0), box_max=pos.max(axis=0),
                              max_tilt_rad=float(max(tilt_rad(b_T_f, T0[:3, :3]).max(), MIN_TILT_RAD * 2)))
        w, h = dataset.image_size
        obs = dataset.uv_px()
        obs = obs[np.all(np.isfinite(obs), axis=1)]
        obs = obs if len(obs) else uv0_all
        margin = float(max(10.0, np.min(np.minimum.reduce([obs[:, 0], obs[:, 1], w - 1 - obs[:, 0], h - 1 - obs[:, 1]]))))
    if rough is None:
        c_ref = (w_T_m[ref] @ guess.m_T_camera)[:3, 3]
        rough = result_roughness(calibration, d0, (guess.w_p_point - c_ref) / d0, view_z)
    before = predict_capture(dataset, guess, camera=cs)
    rng = np.random.default_rng(seed)
    pool = candidate_pool(dataset.setup, guess, dataset.image_size, workspace, margin, T0, uv0, d0, rng, rough=rough,
                          n_translations=ADD_POOL_TRANSLATIONS, n_rotations=ADD_POOL_ROTATIONS,
                          distance_range=ADD_DISTANCE_RANGE)
    t_pool = time.perf_counter()
    # the existing capture's information (its stations at the guess), then choose n new ones
    cov = robot_covariance(dataset, b_T_f)
    A_old = station_information(dataset.setup, b_T_f, guess, dataset.pixel_sigma, cov, cs.model)[:, :, cs.free]
    existing = np.einsum("nji,njk->ik", A_old, A_old)
    sub = Pool(base_T_flange=pool.base_T_flange[1:], is_translation=pool.is_translation[1:], uv_px=pool.uv_px[1:],
               drawn=pool.drawn, rejected=pool.rejected)   # the reference is already captured
    if len(sub.base_T_flange) < n:
        raise _too_small(f"only {len(sub.base_T_flange)} feasible poses for {n} stations", name, pool,
                         "enlarge the box and max_tilt_deg (give a plan request), or add fewer stations")
    ref = _reference(typical, dataset.setup, guess, dataset.image_size, workspace, margin, T0, seed)
    chosen, _, weights, reweight = _choose(dataset.setup, sub, guess, dataset.image_size, n, d0, dataset, name, cs,
                                           existing=existing, fixed=(), min_t=0, min_r=0, criterion=criterion,
                                           rotation_weight=rotation_weight, reference=ref)
    T, is_t, uv = sub.base_T_flange[chosen], sub.is_translation[chosen], sub.uv_px[chosen]
    t_sel = time.perf_counter()
    if refine:
        T, uv = refine_stations(dataset.setup, T, is_t, guess, dataset.image_size, workspace, margin, T0=T0, uv0=uv0,
                                d0=d0, rng=np.random.default_rng([seed, 1]), pixel_sigma=dataset.pixel_sigma,
                                model=dataset, camera=cs, weights=weights, reweight=reweight, fixed=0,
                                existing=existing, rough=rough)
    t_ref = time.perf_counter()
    p = _finish(dataset.setup, dataset.image_size, sub, T, is_t, uv, guess, dataset, name, cs,
                timings={"pool": t_pool - t_start, "select": t_sel - t_pool, "refine": t_ref - t_sel},
                t_start=t_start,
                existing=replace(dataset, stations=tuple(replace(s, uv_px=None) for s in dataset.stations)),
                prefix="a", taken=taken)
    return replace(p, before=before, risk=_risk(p, dataset.image_size, margin, T0, uv0, d0, rough))


__all__ = ["CRITERIA", "TYPICAL", "FREE_SIGMA_PX", "guess_roughness", "plan", "plan_additions", "plan_camera", "plan_model",
           "request_guess", "request_pool", "request_roughness", "result_roughness"]
