"""A board capture's robust rounds: corners and stations rejected by deleted-residual tests (the
station's pose test against the robot's noise), a stated pixel or robot sigma too small for the
residuals, and the notes and flags the rejection gives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from ..errors import DegenerateMotionError
from .graph import BoardEstimate, BoardRefinement, Params, board_reproject, refine_board
from ..core.noise import (FIT_TEST_ALPHA, bartlett, chi2_quantile, chi2_sf, f_quantile, fit_test,
                          rejection_sigma)
from ..core.projection import board_jacobians
from ..io.result import Calibration, StationResult
from .robust import CAUCHY_K
from .board_capture import BoardCapture, ROBOT_FLOOR, robot_covariance_white
from .board_noise import STATION_SIGMA_ALPHA, block_normal, pixel_poses, pose_errors, shrunk_rel, vce_fit

Array = NDArray[np.float64]


#: per-corner false-alarm probability (chi-square, 2 dof: bound 18.4, 4.3 sigma).  A board capture
#: has thousands of corners: at the fixed point's 1e-3 per station a clean capture of 2000 corners
#: would lose two good ones every time; at 1e-4 one in five such captures loses one
CORNER_REJECT_PROBABILITY = 1e-4
#: per-station false-alarm probability of the pose test (chi-square, 6 dof: bound 22.5)
STATION_REJECT_PROBABILITY = 1e-3
#: the medians' robot noise counts as an estimate with this share of the pose residuals' degrees of
#: freedom (a median's efficiency is 2 / pi = 0.64 of the mean's; rounded down)
ROBOT_MEDIAN_DOF_SHARE = 0.5
#: a station that keeps fewer than this share of its corners is an outlier station
MIN_CORNER_SHARE = 0.5
MAX_REJECTION_ROUNDS = 8
#: the robust fit's rounds (the levels from medians), and the relative change of the noise levels
#: at which the rounds stop (the final fit's variance components then go to VCE_TOL)
MAX_ROBUST_ROUNDS = 5
ROUND_TOL = 0.05
#: the smallest pixel sigma a robust fit uses [px] (exact data would make the medians 0)
MIN_SIGMA_PX = 1e-6
#: the pose test needs the robot's noise from the others: at least this many stations
MIN_STATIONS_FOR_POSE_TEST = 6
#: beyond these shares of rejected stations / corners the capture itself is suspicious
SUSPICIOUS_STATIONS = 0.25
SUSPICIOUS_CORNERS = 0.05
#: medians of chi-square with 2 and 3 degrees of freedom (2 ln 2; 3 (1 - 2/27)^3 is 2.3639, the
#: exact value 2.36597 from noise.chi2_quantile(0.5, 3))
_MEDIAN_CHI2 = {2: 2.0 * math.log(2.0), 3: 2.365974}


@dataclass(frozen=True)
class BoardRejection:
    """What the robust rounds set aside: station ids (pose test or most corners) with why, and per
    kept station the ids of its rejected corners."""

    stations: dict[str, str]
    corners: dict[str, tuple[int, ...]]
    sigma_px: float                  # the tests' pixel sigma
    robot: tuple[float, float]       # the tests' robot sigma (rad, m)
    rounds: int
    #: stations whose pose failed the test in the last round but were kept: more than
    #: SUSPICIOUS_STATIONS of them disagree, so the noise model, not the stations, is off
    pose_spread: int = 0


def _subset(b: BoardCapture, keep_st: NDArray[np.bool_], keep_c: tuple[NDArray[np.bool_], ...]) -> BoardCapture:
    """The board data of the kept stations (positions in ``b.idx``) and their kept corners."""
    pos = [k for k in np.flatnonzero(keep_st)]
    return replace(b, idx=[b.idx[k] for k in pos], w_T_m=b.w_T_m[pos],
                   uv=tuple(b.uv[k][keep_c[k]] for k in pos), pts=tuple(b.pts[k][keep_c[k]] for k in pos),
                   ids=tuple(b.ids[k][keep_c[k]] for k in pos), rel=None if b.rel is None else b.rel[pos])


@dataclass(frozen=True)
class _Tests:
    corner: tuple[Array, ...]        # per station of the fit, per corner (all corners of b_all): statistic
    inside: tuple[NDArray[np.bool_], ...]
    pose: Array                      # (n,) pose statistic (chi-square 6)
    z2_pix: Array                    # standardised squared corner residuals (in-fit corners)
    z2_rot: Array                    # (n,) standardised squared pose residuals, rotation / translation
    z2_tra: Array


def _deleted_tests(b_all: BoardCapture, keep_st: NDArray[np.bool_], keep_c: tuple[NDArray[np.bool_], ...],
                   est: BoardEstimate, sigma: float, rot: float, tra: float) -> _Tests:
    r"""The deleted-residual statistics at a fit on the kept data, from the linearised, whitened
    system of the fit (unknowns: every kept station's pose tangent, then the free camera,
    hand-eye and board parameters; rows: the corners ``[B_i | J_i] / sigma`` and the pose priors
    ``L_i^-1``, ``S_i = L_i L_i^T``), ``H = A N^{-1} A^T``:

    - a corner in the fit: :math:`r^T (I - H_{cc})^{-1} r` (chi-square 2), its residual predicted
      without it; a corner set aside: :math:`r^T (I + H_{cc})^{-1} r`;
    - a station's pose (chi-square 6): the pose its corners and the rest imply against the
      commanded one, with both covariances (:func:`pose_errors`).
    """
    pos = np.flatnonzero(keep_st)
    n = len(pos)
    free = b_all.free()
    p = int(free.sum())
    q = 6 * n + p
    poses = est.w_T_m if est.w_T_m is not None else b_all.w_T_m[pos]
    b_in = _subset(b_all, keep_st, keep_c)
    S = robot_covariance_white(b_in, rot, tra)
    L = np.linalg.cholesky(S)
    Linv = np.linalg.inv(L)
    rows, res = [], []
    s_k = b_all.station_sigma(sigma)          # per station where the images' noise differs
    # the system is sparse: a corner's row touches its station's pose (6 columns) and the p free
    # unknowns only: each station's rows (k, 2, 6 + p) on those columns, N built by blocks
    for j, k in enumerate(pos):
        Jb, Bp = board_jacobians(poses[j], est.m_T_c, est.K, est.w_T_t, b_all.pts[k], b_all.model)
        rows.append(np.concatenate([Bp, Jb[:, :, free]], axis=2) / s_k[k])
    every = _subset(b_all, keep_st, tuple(np.ones(len(u), dtype=bool) for u in b_all.uv))
    uv_hat = board_reproject(every.problem(sigma, None), replace(est, w_T_m=poses))
    for j, k in enumerate(pos):
        res.append((b_all.uv[k] - uv_hat[j]) / s_k[k])
    N = block_normal([rows[j][keep_c[k]].reshape(-1, 6 + p) for j, k in enumerate(pos)])
    for j in range(n):
        N[6 * j:6 * j + 6, 6 * j:6 * j + 6] += Linv[j].T @ Linv[j]     # the pose prior's rows
    pi = b_all.prior_info()
    if pi is not None:
        N[6 * n:, 6 * n:] += pi
    Ninv = np.linalg.inv(N)
    eye2 = np.eye(2)
    corner, inside, z2_pix = [], [], []
    for j, k in enumerate(pos):
        cols = np.r_[6 * j:6 * j + 6, 6 * n:q]
        H = np.einsum("kaq,kbq->kab", rows[j] @ Ninv[np.ix_(cols, cols)], rows[j])
        inn = keep_c[k]
        G = eye2[None] + np.where(inn, -1.0, 1.0)[:, None, None] * H
        r = res[j]
        corner.append(np.einsum("ka,kab,kb->k", r, np.linalg.inv(G), r))
        inside.append(inn)
        z2_pix.append(corner[-1][inn])
    # the poses: each station's pose as its corners give it (:func:`pose_errors`), d_i, against
    # the commanded one: at the fit, d_i = A_i beta + e_i with Var(e_i) = V_i = P_i + S_i (the
    # corners' noise and the robot's, flange tangent), so d_i has the covariance V_i - A_i C A_i^T
    # (C: the fit's covariance of the free unknowns) and d_i^T that^-1 d_i is the deleted-residual
    # statistic of station i's pose prior.  (The prior rows' own (I - H)^-1, from N, lose every
    # digit where the robot's sigma is far below what the corners resolve: H -> I.)
    d, A, Pc = pose_errors(b_in, est, sigma)
    Ai = A.reshape(n, 6, -1)
    S_f = np.diag(np.r_[[rot**2] * 3, [tra**2] * 3])      # the robot's noise, per axis of the flange tangent
    V = Pc + S_f[None]
    Vr = V - np.einsum("nai,ij,nbj->nab", Ai, Ninv[6 * n:, 6 * n:], Ai)
    pose = np.einsum("na,nab,nb->n", d, np.linalg.pinv(Vr, rcond=1e-10, hermitian=True), d)
    # per axis, the robot's error each station shows (its best linear prediction S V^-1 d: what
    # the fit moves the pose by) standardised by its variance S V^-1 Vr V^-1 S
    Gs = S_f[None] @ np.linalg.inv(V)
    u = np.einsum("nab,nb->na", Gs, d)
    z2 = u**2 / np.maximum(np.einsum("nab,nbc,nac->na", Gs, Vr, Gs), 1e-300)
    return _Tests(corner=tuple(corner), inside=tuple(inside), pose=pose, z2_pix=np.concatenate(z2_pix),
                  z2_rot=z2[:, :3].sum(axis=1), z2_tra=z2[:, 3:].sum(axis=1))


def _robust_levels(t: _Tests, sigma: float, rot: float, tra: float) -> tuple[float, float, float]:
    """The noise levels from the medians of the standardised squared residuals (chi-square 2 per
    corner, 3 per station and part at the true levels)."""
    s = sigma * math.sqrt(float(np.median(t.z2_pix)) / _MEDIAN_CHI2[2])
    r = rot * math.sqrt(float(np.median(t.z2_rot)) / _MEDIAN_CHI2[3])
    u = tra * math.sqrt(float(np.median(t.z2_tra)) / _MEDIAN_CHI2[3])
    return s, max(r, ROBOT_FLOOR[0]), max(u, ROBOT_FLOOR[1])


def _test_levels(b: BoardCapture, robust: tuple[float, float, float], n_corners: int, n_stations: int
                 ) -> tuple[float, float, float]:
    """The levels the tests use: a stated one unless the medians show significantly more
    (:func:`noise.rejection_sigma`), else the medians'."""
    ds = b.ds
    s, r, u = robust
    if ds.pixel_sigma is not None:
        s = rejection_sigma(ds.pixel_sigma, s, n_corners)
    if ds.robot_sigma is not None:
        r = rejection_sigma(ds.robot_sigma.rotation_rad, r, n_stations)
        u = rejection_sigma(ds.robot_sigma.translation_m, u, n_stations)
    return s, r, u


def _pose_bound(b: BoardCapture, n_kept: int) -> tuple[float, str]:
    """The pose test's bound and its name: chi-square (6 dof) where the dataset states the robot's
    noise; where it is estimated (from the medians of the other stations), ``6 F(6, m)`` with
    ``m`` = :data:`ROBOT_MEDIAN_DOF_SHARE` of the others' 6 (n - 1) pose residuals."""
    if b.ds.robot_sigma is not None:
        return chi2_quantile(STATION_REJECT_PROBABILITY, 6), "chi-square, 6 dof"
    m = max(ROBOT_MEDIAN_DOF_SHARE * 6 * (n_kept - 1), 1.0)
    return 6.0 * f_quantile(STATION_REJECT_PROBABILITY, 6, m), f"6 F(6, {m:.0f}), the robot's noise estimated"


def _masks(b_all: BoardCapture, keep_st: NDArray[np.bool_], t: _Tests, pose_test: bool, max_pose: int = 0
           ) -> tuple[NDArray[np.bool_], tuple[NDArray[np.bool_], ...], dict[str, str], int]:
    """New station and corner masks from the tests; the stations newly set aside and why, and how
    many stations failed the pose test without being set aside.

    At most ``max_pose`` stations are set aside by the pose test: where more fail it, the
    stations' poses disagree with their corners more than the noise model says, all of them (a
    robot noise that the medians do not see, or errors shared by the corners of one image), and
    none is an outlier: the variance components then carry it."""
    bound_c = chi2_quantile(CORNER_REJECT_PROBABILITY, 2)
    bound_p, bound_name = _pose_bound(b_all, int(keep_st.sum()))
    pos = np.flatnonzero(keep_st)
    new_st = keep_st.copy()
    new_c = [np.ones(len(u), dtype=bool) for u in b_all.uv]
    why: dict[str, str] = {}
    pose_fail = []
    for j, k in enumerate(pos):
        ok = t.corner[j] <= bound_c
        new_c[k] = ok
        sid = b_all.ds.stations[b_all.idx[k]].id
        if ok.mean() < MIN_CORNER_SHARE or ok.sum() < 4:
            new_st[k] = False
            why[sid] = (f"{int((~ok).sum())} of its {len(ok)} corners disagree with the rest (a wrong pose or a "
                        f"wrong detection)")
        elif pose_test and t.pose[j] > bound_p:
            pose_fail.append((j, k, sid))
    if len(pose_fail) <= max_pose:
        for j, k, sid in pose_fail:
            new_st[k] = False
            why[sid] = (f"its pose disagrees with the one its corners and the other stations imply (statistic "
                        f"{t.pose[j]:.1f} > {bound_p:.1f}, {bound_name})")
        return new_st, tuple(new_c), why, 0
    return new_st, tuple(new_c), why, len(pose_fail)


#: the test that the stations' poses show robot noise at all, false-alarm probability
ROBOT_SEEN_ALPHA = 1e-3
#: :func:`robust_residual_scales`: a station's own pose is fitted again without its corners beyond this many
#: of its robust scales (5 sigma: a good corner beyond it once in ~3e6)
OWN_FIT_TRIM = 5.0


def robust_residual_scales(b: BoardCapture, est: BoardEstimate) -> Array | None:
    """Each station's pixel scale relative to the capture's, robustly, for the robust rounds: the
    corners' residuals with the station's pose fitted to its own corners (so a wrong robot pose
    does not pass for a noisy image, and fitted again without the corners beyond
    :data:`OWN_FIT_TRIM` robust scales), their median absolute value (so an outlier corner does
    not either), shrunk as :func:`station_sigmas` does; None where Bartlett's test on them (with a
    median's efficiency, 0.37 of the degrees of freedom) finds one scale for every image."""
    def own_fit(b_: BoardCapture, start: BoardEstimate) -> tuple[Array, list[Array]]:
        """Each station's pose fitted to its own corners, and their absolute residuals (k, 2)."""
        poses, _, _ = pixel_poses(b_, start, 1.0)
        uv_hat = board_reproject(b_.problem(1.0, None), replace(est, w_T_m=poses))
        return poses, [np.abs(b_.uv[i] - uv_hat[i]) for i in range(len(b_.idx))]

    def mad(r: Array) -> float:
        return 1.4826 * float(np.median(r))

    b = replace(b, rel=None)
    poses, res = own_fit(b, est)
    # an outlier corner pulls its station's least-squares pose, and with it every residual there:
    # the pose again without the corners beyond OWN_FIT_TRIM of the station's robust scale
    keep = tuple(np.all(r <= OWN_FIT_TRIM * max(mad(r), 1e-12), axis=1) for r in res)
    if not all(k.all() for k in keep):
        _, res = own_fit(_subset(b, np.ones(len(b.idx), dtype=bool), keep), replace(est, w_T_m=poses))
    res = [r.ravel() for r in res]
    scale2 = np.array([mad(r) ** 2 for r in res])
    dof = np.array([max(0.37 * (len(r) - 6), 1.0) for r in res])
    pooled2 = mad(np.concatenate(res)) ** 2
    k = len(res)
    if k < 3 or pooled2 <= 0:
        return None
    if bartlett(scale2, dof)[1] > STATION_SIGMA_ALPHA:
        return None
    return shrunk_rel(scale2, dof, pooled2)


def _gls_chi2(d: Array, A: Array, V: Array) -> tuple[float, int]:
    """The generalised least-squares residual's chi-square of the pose errors ``d (n, 6)`` with
    design ``A (6n, p)`` and per-station covariances ``V (n, 6, 6)``, and its degrees of freedom
    ``6 n - rank``."""
    n = len(d)
    W = np.zeros((6 * n, 6 * n))
    for i in range(n):
        W[6 * i:6 * i + 6, 6 * i:6 * i + 6] = np.linalg.inv(V[i])
    y = d.ravel()
    N = A.T @ W @ A
    beta = np.linalg.lstsq(N, A.T @ W @ y, rcond=None)[0]
    e = y - A @ beta
    return float(e @ W @ e), 6 * n - int(np.linalg.matrix_rank(N))


def robot_unseen(b: BoardCapture, est: BoardEstimate, sigma: float) -> str | None:
    """Where ``robot_sigma`` is not given: do the stations' poses, as their corners give them,
    disagree with the reported ones beyond the corners' own noise?  Under "no robot noise" the
    pose errors ``d`` (:func:`pose_errors`) are ``A beta + e`` with ``e_i ~ N(0, P_i)`` (``beta``
    the free unknowns' correction), so the generalised least-squares residual's chi-square has
    ``6 n - rank A`` degrees of freedom.  Where it is within its range (upper tail
    :data:`ROBOT_SEEN_ALPHA`) the robot's noise is below what the capture can see: the poses are
    taken as reported (the estimate's floor, :data:`ROBOT_FLOOR`) and the note says so; else None
    (the variance components estimate it).  A variance component left free where there is none
    comes out positive by chance and loosens every pose, which costs the hand-eye accuracy."""
    d, A, P = pose_errors(b, est, sigma)
    chi2, dof = _gls_chi2(d, A, P)
    if dof <= 0 or chi2_sf(chi2, dof) <= ROBOT_SEEN_ALPHA:
        return None
    return (f"robot_sigma not given: the stations' poses agree with their corners within the pixel noise "
            f"(chi-square {chi2:.1f} on {dof} degrees of freedom, p = {chi2_sf(chi2, dof):.2g}): no robot noise is "
            f"seen, the poses are taken as reported")


def understated_robot(b: BoardCapture, est: BoardEstimate, sigma: float, rot: float, tra: float, estimate_sigma: bool,
                      params: Params, timings: dict[str, float]) -> tuple[str, tuple[float, float]] | None:
    """Where ``robot_sigma`` is given: do the stations' poses, as their corners give them, disagree
    with the reported ones beyond the corners' noise and the stated robot noise (the chi-square of
    :func:`robot_unseen` with ``P_i + diag(rot^2, tra^2)``, upper tail :data:`ROBOT_SEEN_ALPHA`)?
    Then the robot's noise is estimated (variance components, beside the pixel sigma where that
    is estimated) and, per block, the larger of it and the stated one is used for the error bars;
    returns the note and those levels, or None where the stated noise stands."""
    d, A, P = pose_errors(b, est, sigma)
    S = np.diag([rot ** 2] * 3 + [tra ** 2] * 3)
    chi2, dof = _gls_chi2(d, A, P + S)
    if dof <= 0 or chi2_sf(chi2, dof) > ROBOT_SEEN_ALPHA:
        return None
    _, _, r_est, t_est, _ = vce_fit(b, est, sigma, rot, tra, estimate_sigma, True, params, timings)
    if r_est <= rot and t_est <= tra:
        return None
    r_use, t_use = max(r_est, rot), max(t_est, tra)
    return (f"robot_sigma {math.degrees(rot):.3g} deg / {tra * 1e3:.3g} mm is smaller than the stations' poses show "
            f"(their chi-square against their corners {chi2:.1f} on {dof} degrees of freedom, p = "
            f"{chi2_sf(chi2, dof):.2g}; variance components give {math.degrees(r_est):.3g} deg / {t_est * 1e3:.3g} mm): "
            f"the error bars use {math.degrees(r_use):.3g} deg / {t_use * 1e3:.3g} mm per axis"), (r_use, t_use)


def understated_sigma(b: BoardCapture, ref: BoardRefinement, rot: float, tra: float, estimate_robot: bool,
                      params: Params, timings: dict[str, float]
                      ) -> tuple[str | None, tuple[BoardRefinement, float, float, float, float] | None]:
    """A stated pixel sigma the residuals show too small (as calibrate.py's ``_least_squares``):
    where the fit's chi-square at the stated sigma (and the robot's noise, stated or estimated) is
    above its range, the sigma is estimated jointly with the robot's (variance components) and,
    where that is larger than the stated one, used for the error bars; returns the note saying so
    and that fit, or (None, None) where the stated sigma stands."""
    stated = b.ds.pixel_sigma
    dof = b.n_obs - int(b.free().sum())
    chi2 = 2.0 * ref.error
    if fit_test(chi2, dof) != "too_small":
        return None, None
    est = ref.estimate
    fit = vce_fit(b, est, stated, rot, tra, True, estimate_robot, params, timings)
    if fit[1] <= stated:           # the pixels agree with it: the robot's (stated) noise is what is off
        return None, None
    how = (f"chi-square {chi2:.4g} with {dof} degrees of freedom, outside its "
           f"{100 * (1 - 2 * FIT_TEST_ALPHA):.1f} % range")
    return (f"pixel_sigma {stated:.3g} px is smaller than the residuals show ({fit[1]:.3g} px; {how}): the error "
            f"bars use {fit[1]:.3g} px"), fit


def reject_outliers(b: BoardCapture, start: BoardEstimate, sigma: float, rot: float, tra: float, params: Params,
            timings: dict[str, float]) -> tuple[BoardCapture, BoardEstimate, float, float, float, BoardRejection]:
    """The robust rounds (see the section's comment).  Returns the inlier board, an estimate to
    start the final fit from, the noise levels to start its variance components from, and what
    was set aside.

    Raises
    ------
    DegenerateMotionError
        Fewer than 3 stations remain.
    """
    ds = b.ds
    n = len(b.idx)
    keep_st = np.ones(n, dtype=bool)
    keep_c = tuple(np.ones(len(u), dtype=bool) for u in b.uv)
    pose_test = n >= MIN_STATIONS_FOR_POSE_TEST
    # 1. the robust fit, the levels from medians; from a least-squares fit (as calibrate.py: the
    # Cauchy loss is flat far out, and the start of a capture with a wrong pose can be pixels off
    # everywhere: LM would stop at once)
    ls = refine_board(b.problem(sigma, robot_covariance_white(b, rot, tra)), start, params, covariance=False)
    for k, v in ls.timings_s.items():
        timings[k] = timings.get(k, 0.0) + v
    est = replace(ls.estimate, w_T_m=None)
    if ds.pixel_sigma is None:
        b = replace(b, rel=robust_residual_scales(b, est))
    levels = robust = (sigma, rot, tra)
    t = None
    for _ in range(MAX_ROBUST_ROUNDS):
        s, r, u = levels
        prob = replace(b.problem(s, robot_covariance_white(b, r, u)), robust_k=CAUCHY_K, robust_pose_k=CAUCHY_K)
        ref = refine_board(prob, est, params, covariance=False)
        for k, v in ref.timings_s.items():
            timings[k] = timings.get(k, 0.0) + v
        t = _deleted_tests(b, keep_st, keep_c, ref.estimate, s, r, u)
        new = _robust_levels(t, s, r, u)
        est = replace(ref.estimate, w_T_m=None)
        done = all(abs(a - c) < ROUND_TOL * c for a, c in zip(new, robust))
        robust = new
        # the fits' levels: the stated ones where the dataset gives them (as calibrate.py's Cauchy
        # loss: a stated sigma too small only flattens the good corners' weights alike), else the
        # medians'
        levels = (sigma if ds.pixel_sigma is not None else max(new[0], MIN_SIGMA_PX),
                  rot if ds.robot_sigma is not None else new[1], tra if ds.robot_sigma is not None else new[2])
        if done:
            break
    tl = _test_levels(b, robust, sum(len(x) for x in b.uv), n)
    # 2. set aside what fails at the robust fit (corners first; a station losing most of them);
    # the pose test waits for the least-squares fit (the Cauchy loss has let the pose move)
    t = _deleted_tests(b, keep_st, keep_c, ref.estimate, *tl)
    keep_st, keep_c, flagged, _ = _masks(b, keep_st, t, pose_test=False)
    max_pose = int(SUSPICIOUS_STATIONS * n)
    spread = 0
    # 3. least squares on the rest, deleted-residual tests, until stable
    seen: set[bytes] = set()
    rounds = 0
    s_ls, r_ls, u_ls = levels          # where stated, the dataset's; else the medians' (a start)
    for rounds in range(1, MAX_REJECTION_ROUNDS + 1):
        if keep_st.sum() < 3:
            raise DegenerateMotionError(
                f"{ds.name}: after setting aside {len(flagged)} station(s) whose board data disagree "
                f"({', '.join(list(flagged)[:10])}) only {int(keep_st.sum())} remain; a board calibration needs "
                f"at least 3")
        key = keep_st.tobytes() + b"".join(c.tobytes() for c in keep_c)
        if key in seen:
            break
        seen.add(key)
        b_in = _subset(b, keep_st, keep_c)
        ref, s_ls, r_ls, u_ls, _ = vce_fit(b_in, est, s_ls, r_ls, u_ls, ds.pixel_sigma is None,
                                            ds.robot_sigma is None, params, timings, tol=ROUND_TOL)
        est = ref.estimate
        t = _deleted_tests(b, keep_st, keep_c, ref.estimate, s_ls, r_ls, u_ls)
        robust = _robust_levels(t, s_ls, r_ls, u_ls)
        tl = _test_levels(b, robust, int(sum(c.sum() for c in keep_c)), int(keep_st.sum()))
        if any(abs(a - c) > 0.01 * c for a, c in zip(tl, (s_ls, r_ls, u_ls))):
            # the deleted residuals are those of a fit weighted as the test: refit at its levels
            # (an outlier station inflates the variance components, not the medians)
            ref_t = refine_board(b_in.problem(tl[0], robot_covariance_white(b_in, tl[1], tl[2])), est, params, covariance=False)
            t = _deleted_tests(b, keep_st, keep_c, ref_t.estimate, *tl)
        by_pose = sum(1 for w in flagged.values() if w.startswith("its pose"))
        keep_st, keep_c, why, spread = _masks(b, keep_st, t, pose_test and keep_st.sum() >= MIN_STATIONS_FOR_POSE_TEST,
                                              max_pose - by_pose)
        flagged.update(why)
    pos_out = {k for k in range(n) if not keep_st[k]}
    corners = {ds.stations[b.idx[k]].id: tuple(int(i) for i in b.ids[k][~keep_c[k]])
               for k in range(n) if k not in pos_out and (~keep_c[k]).any()}
    stations = {ds.stations[b.idx[k]].id: flagged.get(ds.stations[b.idx[k]].id, "its data disagree with the rest")
                for k in sorted(pos_out)}
    rej = BoardRejection(stations=stations, corners=corners, sigma_px=tl[0], robot=(tl[1], tl[2]), rounds=rounds,
                         pose_spread=spread)
    return _subset(b, keep_st, keep_c), est, s_ls, r_ls, u_ls, rej


def _short(items: list[str], k: int = 10) -> str:
    return ", ".join(items[:k]) + (f" and {len(items) - k} more" if len(items) > k else "")


def rejection_notes(rej: BoardRejection, b: BoardCapture, poses_agree: bool = False) -> list[str]:
    """The summary's lines on what the robust rounds set aside.  ``poses_agree``: the final fit's
    test found the stations' poses in agreement with their corners (:func:`robot_unseen`), so
    the rounds' many failed pose tests (at the medians' levels) are not reported as a
    disagreement the final fit does not see."""
    notes = []
    n = len(b.idx)
    n_corners = sum(len(u) for u in b.uv)
    if rej.stations:
        notes.append(f"rejected {len(rej.stations)} outlier station(s) (their board data disagree with the rest; "
                     f"pose test at {STATION_REJECT_PROBABILITY:g} false alarms per station): "
                     + "; ".join(f"{sid}: {why}" for sid, why in list(rej.stations.items())[:10]))
    if rej.corners:
        total = sum(len(c) for c in rej.corners.values())
        notes.append(f"rejected {total} outlier corner(s) in {len(rej.corners)} station(s) by the leave-one-out "
                     f"chi-square test ({CORNER_REJECT_PROBABILITY:g} false alarms per corner; pixel sigma "
                     f"{rej.sigma_px:.3g} px): "
                     + _short([f"{sid} ({', '.join(str(i) for i in ids[:8])}{' ...' if len(ids) > 8 else ''})"
                               for sid, ids in rej.corners.items()]))
        if total > SUSPICIOUS_CORNERS * n_corners:
            notes.append(f"{total} of {n_corners} corners ({100 * total / n_corners:.1f} %) disagree with the rest: "
                         f"check the detections (board size, square size, lens) before trusting the result")
    if rej.pose_spread and not poses_agree:
        notes.append(f"{rej.pose_spread} of {n} stations' poses disagree with their corners beyond the pixel noise "
                     f"and the robot noise the medians show (more than {100 * SUSPICIOUS_STATIONS:.0f} % of the "
                     f"stations, so none is rejected): the robot's pose error, or errors the corners of one image "
                     f"share, are larger than most stations show; the variance components carry them")
    if len(rej.stations) > SUSPICIOUS_STATIONS * n:
        notes.append(f"{len(rej.stations)} of {n} stations ({100 * len(rej.stations) / n:.0f} %) disagree with the "
                     f"rest: check the capture (poses, units, setup, the board's pose file layout)")
    return notes


def flag(cal: Calibration, rej: BoardRejection) -> Calibration:
    """The result's stations with the rejected ones flagged ``outlier`` and the rejected corners
    named."""
    out = []
    for s in cal.stations:
        if s.id in rej.stations:
            out.append(StationResult(id=s.id, used=False, residual_px=None, outlier=True,
                                     note=f"rejected as an outlier station: {rej.stations[s.id]}"))
        elif s.id in rej.corners:
            ids = rej.corners[s.id]
            out.append(replace(s, rejected_corners=ids,
                               note=f"{len(ids)} corner(s) rejected as outliers: {', '.join(str(i) for i in ids)}"))
        else:
            out.append(s)
    return replace(cal, stations=tuple(out))
