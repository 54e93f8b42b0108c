r"""Honesty without ground truth: does each station's data land where the others predict?

Leave-one-out (or k-fold over stations on large captures): calibrate without a station, predict
where it sees the point (or the board's corners) from the others' calibration, and compare the
error with the covariance the calibration predicts for it:

.. math:: d_i = e_i^T (J_i \Sigma J_i^T + B_i S_i B_i^T + \sigma^2 I)^{-1} e_i \sim \chi^2_{2 k_i}

(``J_i``: the pixels' Jacobian by the joint unknowns, ``Sigma`` their covariance, ``B_i S_i B_i^T``
the robot's pose noise at the station, ``sigma`` the pixel noise; ``k_i`` points).  The summary
figure is ``sum d_i / sum 2 k_i``: 1 where the error bars are honest, within
``1 +- 3 sqrt(2 / sum 2 k_i)`` (3 sigma) by chance; above, the error bars are too small.
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from .pipeline import Options, calibrate
from ..core.camera import project
from ..io.dataset import Dataset, Setup, moving_frame
from ..errors import DegenerateMotionError, HandEyeError
from ..core.geometry import adjoint, exp_se3
from ..core.noise import pose_covariance
from ..core.projection import CameraModel, board_jacobians, camera_points, jacobians
from ..io.result import Calibration
from ..core.unknowns import kind_of

Array = NDArray[np.float64]

#: leave-one-out up to this many stations, else this many folds
MAX_FOLDS = 20
#: the folds run in ``Options.workers`` processes where the calibration on every station took at
#: least this long [s]; a process costs about a second to start, so shorter ones run here, one
#: after another (the same figures either way: each fold is its own calibration)
PARALLEL_MIN_S = 2.0
#: a worker process' BLAS limit (threadpoolctl's, kept for the process' life)
_BLAS_LIMIT = None


@dataclass(frozen=True)
class HeldOut:
    station: str
    statistic: float          # d_i
    dof: int                  # 2 k_i
    rms_px: float             # RMS of the prediction error [px]
    #: where the fold's calibration has a robot-error model (``statistic`` and ``rms_px`` are then
    #: at the kriged reached pose): the same at the reported pose with the result's own hand-eye
    #: and board, the model's per-station noise taken as independent (what a user without the
    #: model gets); None where the fold has no model
    statistic_bare: float | None = None
    rms_bare_px: float | None = None


@dataclass(frozen=True)
class Validation:
    stations: tuple[HeldOut, ...]
    skipped: tuple[str, ...]  # held-out stations that could not be predicted (and why)
    #: what the calibrations logged (the full one's and every fold's), not printed as they ran:
    #: (message, count) in order of first appearance
    logged: tuple[tuple[str, int], ...] = ()

    @property
    def consistency(self) -> float:
        return sum(h.statistic for h in self.stations) / max(sum(h.dof for h in self.stations), 1)

    @property
    def with_model(self) -> tuple[HeldOut, ...]:
        """The held-out stations whose fold had a robot-error model."""
        return tuple(h for h in self.stations if h.statistic_bare is not None)

    @property
    def expected_range(self) -> tuple[float, float]:
        n = max(sum(h.dof for h in self.stations), 1)
        half = 3.0 * math.sqrt(2.0 / n)
        return 1.0 - half, 1.0 + half

    def summary(self) -> str:
        lo, hi = self.expected_range
        c = self.consistency
        rms = math.sqrt(np.mean([h.rms_px ** 2 for h in self.stations])) if self.stations else float("nan")
        if c > hi:
            verdict = ("the held-out stations land farther from their predictions than the error bars say: "
                       "the error bars are too small (unmodelled noise: robot, lens, detections)")
        elif c < lo:
            verdict = "the held-out stations land closer than the error bars say: the error bars are conservative"
        else:
            verdict = "the held-out stations land where the error bars say: the error bars can be trusted"
        lines = [f"validation: {len(self.stations)} stations held out one at a time (or by folds)",
                 f"prediction error RMS {rms:.3f} px; consistency {c:.3f} (1 is honest; 3-sigma range "
                 f"{lo:.3f} to {hi:.3f})", verdict]
        m = self.with_model
        if m:
            dof = sum(h.dof for h in m)
            half = 3.0 * math.sqrt(2.0 / dof)
            w = math.sqrt(np.mean([h.rms_px ** 2 for h in m]))
            b = math.sqrt(np.mean([h.rms_bare_px ** 2 for h in m]))
            lines.append(f"with the robot-error model (kriged to the held-out pose; {len(m)} of {len(self.stations)} "
                         f"stations' folds had one): RMS {w:.3f} px, consistency {sum(h.statistic for h in m) / dof:.3f}; "
                         f"without it (the result's hand-eye at the reported pose): RMS {b:.3f} px, consistency "
                         f"{sum(h.statistic_bare for h in m) / dof:.3f} (3-sigma range {1 - half:.3f} to {1 + half:.3f})")
        for sid in self.skipped:
            lines.append(f"  not predicted: {sid}")
        if self.logged:
            n = sum(k for _, k in self.logged)
            lines.append(f"the calibrations logged {n} message(s), {len(self.logged)} distinct, not shown "
                         f"(fg-handeye -v validate lists them)")
        return "\n".join(lines)


def _model_of(cal: Calibration) -> CameraModel:
    if cal.lens is None:
        return CameraModel()
    names = tuple(n for n in cal.joint_order if kind_of(n) == "coefficient")
    return CameraModel(cal.lens.model, names, "custom")


def _camera_vector(cal: Calibration, model: CameraModel) -> Array:
    return model.vector(cal.intrinsics.vector(), cal.lens)


def predict_station(ds: Dataset, cal: Calibration, i: int, with_model: bool = True
                    ) -> tuple[Array, Array, Array] | None:
    """(observed (k, 2), predicted (k, 2), covariance of the difference (2k, 2k)) of station i: at
    the kriged reached pose where the calibration has a robot-error model (``with_model=False``:
    at the reported pose with the result's own hand-eye and board, the model's per-station noise
    taken as independent)."""
    st = ds.stations[i]
    if not with_model:
        cal = replace(cal, robot_error=None)
    robot_fit = cal.robot_error
    # the stations' errors and their joint covariance belong to the estimate under the error
    # model, not to the best constant transform the calibration reports: predict through it
    cal = cal.for_reached_poses()
    model = _model_of(cal)
    K = _camera_vector(cal, model)
    bTf = st.base_T_flange[None]
    if robot_fit is not None:   # the robot errs here as its errors at the calibration's stations say
        delta, G, S_cond = robot_fit.predict(bTf)
        bTf = bTf @ exp_se3(delta[0])[None]
    w_T_m = moving_frame(ds.setup, bTf)
    order = tuple(cal.joint_order)
    if cal.w_T_target is not None:
        if st.corners is None or len(st.corners) < 4:
            return None
        p_t = ds.target.points_target(st.corners[:, 0].astype(int))
        w_p = p_t @ cal.w_T_target[:3, :3].T + cal.w_T_target[:3, 3]
        Wm = np.repeat(w_T_m, len(w_p), axis=0)
        Jt, B = board_jacobians(w_T_m[0], cal.m_T_camera, K, cal.w_T_target, p_t, model)
        uv_obs = st.corners[:, 1:3]
        c_p = camera_points(Wm, cal.m_T_camera, w_p)
    else:
        if st.uv_px is None:
            return None
        J, B = jacobians(w_T_m, cal.m_T_camera, K, cal.w_p_point, model)
        Jt = J
        uv_obs = st.uv_px[None]
        c_p = camera_points(w_T_m, cal.m_T_camera, cal.w_p_point)
    if np.any(c_p[:, 2] <= 0):
        return None
    uv_hat = project(c_p, cal.intrinsics.vector(), cal.lens)
    names = model.layout.names[:-3] + (order[-6:] if cal.w_T_target is not None else order[-3:])
    if names != order:
        raise HandEyeError(f"validate: the calibration's parameters {order} are not the model's {names}")
    A = Jt.reshape(-1, len(order))
    C = A @ cal.covariance @ A.T + cal.pixel_sigma ** 2 * np.eye(A.shape[0])
    if robot_fit is not None:
        # d uv = J d theta + B_f (G d delta_stations + e): B_f by the flange tangent, e ~ S_cond
        Bf = B.reshape(-1, 6)
        if ds.setup is not Setup.EYE_IN_HAND:
            Bf = Bf @ -adjoint(bTf[0])
        H = np.hstack([A, Bf @ G])
        C = H @ robot_fit.joint_covariance @ H.T + Bf @ S_cond @ Bf.T + cal.pixel_sigma ** 2 * np.eye(A.shape[0])
        return uv_obs, uv_hat, C
    robot = cal.robot_sigma_estimated
    if robot is None and ds.robot_sigma is not None:
        robot = (ds.robot_sigma.rotation_rad, ds.robot_sigma.translation_m)
    if robot is not None:
        S = pose_covariance(ds.setup, bTf, robot[0], robot[1])[0]
        Bf = B.reshape(-1, 6)
        C = C + Bf @ S @ Bf.T
    return uv_obs, uv_hat, C


class _Collect(logging.Handler):
    """Keeps the records logged while the calibrations run (validate prints one summary)."""

    def __init__(self) -> None:
        super().__init__()
        self.counts: dict[str, int] = {}

    def emit(self, record: logging.LogRecord) -> None:
        msg = record.getMessage()
        self.counts[msg] = self.counts.get(msg, 0) + 1


@contextmanager
def _collected() -> Iterator[_Collect]:
    lg = logging.getLogger("fg_handeye")
    saved = lg.handlers[:], lg.propagate
    cap = _Collect()
    lg.handlers[:] = [cap]
    lg.propagate = False
    try:
        yield cap
    finally:
        lg.handlers[:], lg.propagate = saved


def validate(ds: Dataset, options: Options = Options(), folds: int | None = None,
             progress: Callable[[int, int], None] | None = None) -> Validation:
    """Leave-one-out (k-fold beyond :data:`MAX_FOLDS` stations) over the stations with data; the
    stations (and board corners) that the calibration on every station rejects are not held out
    (they are named in ``skipped``).  What the calibrations log is collected in
    ``Validation.logged``, not passed on; ``progress(done, total)`` is called after each fit (the
    calibration on every station first, then each fold)."""
    with _collected() as cap:
        v = _validate(ds, options, folds, progress, cap)
    return replace(v, logged=tuple(cap.counts.items()))


def _fold(job: tuple[Dataset, Options]) -> tuple[Calibration | None, str | None, dict[str, int]]:
    """One fold's calibration (in a worker process): the calibration or why it failed, and what it
    logged."""
    ds, options = job
    with _collected() as cap:
        try:
            return calibrate(ds, options), None, cap.counts
        except HandEyeError as e:
            return None, str(e), cap.counts


def _one_blas_thread() -> None:
    """A worker's BLAS at one thread (as the CLI's): the workers already share the cores."""
    from threadpoolctl import threadpool_limits

    global _BLAS_LIMIT
    _BLAS_LIMIT = threadpool_limits(limits=1, user_api="blas")


def _fits(jobs: list[tuple[Dataset, Options]], workers: int) -> Iterator[tuple[Calibration | None, str | None,
                                                                             dict[str, int]]]:
    """Each fold's :func:`_fold`, in order: here, or in ``workers`` processes."""
    if workers <= 1 or len(jobs) <= 1:
        yield from map(_fold, jobs)
        return
    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    with mp.get_context(method).Pool(min(workers, len(jobs)), initializer=_one_blas_thread) as pool:
        yield from pool.imap(_fold, jobs)


def _validate(ds: Dataset, options: Options, folds: int | None, progress: Callable[[int, int], None] | None,
              cap: _Collect) -> Validation:
    usable = [i for i, s in enumerate(ds.stations)
              if s.uv_px is not None or (s.corners is not None and len(s.corners) >= 4)]
    if len(usable) < 4:
        raise DegenerateMotionError(f"{ds.name}: {len(usable)} stations with data: too few to hold one out")
    # what the calibration on every station rejects is not held out: an outlier station (or
    # corner) is not a prediction the error bars promise
    t0 = time.perf_counter()
    full = calibrate(ds, options)
    workers = options.workers if time.perf_counter() - t0 >= PARALLEL_MIN_S else 1
    outliers = {s.id for s in full.stations if s.outlier}
    dropped = {s.id: set(s.rejected_corners) for s in full.stations if s.rejected_corners}
    held, skipped = [], []
    skipped.extend(f"{ds.stations[i].id} (an outlier of the calibration on every station)"
                   for i in usable if ds.stations[i].id in outliers)
    usable = [i for i in usable if ds.stations[i].id not in outliers]
    if dropped:
        st = list(ds.stations)
        for i, s in enumerate(st):
            if s.id in dropped and s.corners is not None:
                keep = ~np.isin(s.corners[:, 0].astype(int), sorted(dropped[s.id]))
                st[i] = replace(s, corners=s.corners[keep])
        ds_pred = replace(ds, stations=tuple(st))
    else:
        ds_pred = ds
    k = min(len(usable), folds or MAX_FOLDS)
    groups = [usable[j::k] for j in range(k)]
    if progress is not None:
        progress(1, k + 1)
    jobs = [(replace(ds, stations=tuple(s for j, s in enumerate(ds.stations) if j not in g)), options)
            for g in groups]
    for n_done, (g, (cal, failed, logged)) in enumerate(zip(groups, _fits(jobs, workers)), 2):
        for msg, count in logged.items():
            cap.counts[msg] = cap.counts.get(msg, 0) + count
        if progress is not None:
            progress(n_done, k + 1)
        if cal is None:
            skipped.extend(f"{ds.stations[i].id} (the others do not calibrate: {failed})" for i in g)
            continue
        for i in g:
            got = predict_station(ds_pred, cal, i)
            if got is None:
                skipped.append(f"{ds.stations[i].id} (no data in view)")
                continue
            d, e = _statistic(got)
            bare = predict_station(ds_pred, cal, i, with_model=False) if cal.robot_error is not None else None
            d_b, e_b = _statistic(bare) if bare is not None else (None, None)
            held.append(HeldOut(station=ds.stations[i].id, statistic=d, dof=len(e),
                                rms_px=float(np.sqrt(np.mean(e ** 2))), statistic_bare=d_b,
                                rms_bare_px=None if e_b is None else float(np.sqrt(np.mean(e_b ** 2)))))
    return Validation(stations=tuple(held), skipped=tuple(skipped))


def _statistic(got: tuple[Array, Array, Array]) -> tuple[float, Array]:
    obs, hat, C = got
    e = (obs - hat).ravel()
    return float(e @ np.linalg.solve(C, e)), e
