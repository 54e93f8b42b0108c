r"""The optimal design: which stations, by their information in ``calibrate``'s factor graph.

Each station adds :math:`A_i^T A_i` to the information of the free unknowns (hand-eye, the
camera's free entries, the point), with :math:`A_i` its pixel's Jacobian
(``projection.jacobians``, through the lens, in the camera model's layout) whitened by the
station's pixel covariance: the pixel noise plus the robot's pose noise carried through the
projection (the station's pose is a variable with the robot's prior in the graph, seen only by
its own projection: marginalising it is exact).  The camera's prior adds its information.

The criteria are weighted traces of the marginal hand-eye covariance, ``tr(W C)``:
:func:`criterion_weights`, :math:`\mathrm{tr}(C_{tt}) + d_0^2\,\mathrm{tr}(C_{rr})`, the
mean-square displacement at the working distance :math:`d_0` that the hand-eye error causes;
:func:`balanced_weights`, each block relative to a typical capture from the pool (the planner's
minimax criterion chooses the rotation's weight of the latter).  :func:`select` chooses from a
pool (greedy with rank-2 Woodbury updates, then a Fedorov exchange); :func:`refine_stations`
moves the chosen stations in the continuous workspace.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from ..solve.point_capture import robot_covariance
from ..io.dataset import Dataset, Setup, moving_frame
from ..core.geometry import exp_so3_many, log_so3
from ..core.noise import pose_noise_in_pixels, station_covariance
from ..core.projection import PINHOLE, CameraModel, jacobians
from ..core.unknowns import Layout
from .model import CameraSetup, Guess, pixels
from .pool import feasible, look, tilt_rad
from .request import MIN_PLAN_ROTATIONS, MIN_PLAN_TRANSLATIONS, Workspace
from .view import Roughness, perturbed_scenes

Array = NDArray[np.float64]

#: exchange passes over the selected stations at most
MAX_EXCHANGE_PASSES = 8
#: continuous refinement of the selected stations: passes, perturbations per station and pass,
#: first steps (rotation rad, pixel px, relative distance) and their shrink factor per pass
REFINE_PASSES = 6
REFINE_TRIES = 64
REFINE_STEPS = (math.radians(5.0), 50.0, 0.10)
REFINE_SHRINK = 0.65
#: the refinement checks the view of its improving moves this many at a time (best first; one
#: vectorised check of them all is cheaper than a few small ones)
REFINE_CHECK_CHUNK = 64


def station_information(setup: Setup, base_T_flange: Array, guess: Guess, pixel_sigma: float,
                        cov_w_T_m: Array | None, model: CameraModel = PINHOLE) -> Array:
    r"""Whitened Jacobians ``A_i`` (n, 2, L) in ``model``'s layout (hand-eye, camera vector,
    point): station i adds ``A_i^T A_i`` to the information.

    ``A_i = L_i^{-1} J_i`` with :math:`L_i L_i^T = \sigma^2 I + B_i \Sigma_i B_i^T`, ``B_i`` the
    pixel's Jacobian by its pose: the robot's noise :math:`\Sigma_i` marginalised into the pixel.
    """
    w_T_m = moving_frame(setup, base_T_flange)
    cal = model.vector(guess.intrinsics.vector(), guess.lens)
    J, B = jacobians(w_T_m, guess.m_T_camera, cal, guess.w_p_point, model)
    S = station_covariance(pixel_sigma, None if cov_w_T_m is None else pose_noise_in_pixels(B, cov_w_T_m), len(J))
    return np.linalg.solve(np.linalg.cholesky(S), J)


def criterion_weights(d0: float, size: int = PINHOLE.layout.size) -> Array:
    """Diagonal weights (size,) of the A-optimal criterion ``tr(W C)`` over a parameter vector
    that starts with the hand-eye (rotation, translation; every layout does, and the hand-eye is
    always free): translation (m^2) plus rotation times the working distance squared."""
    w = np.zeros(size)
    w[3:6] = 1.0
    w[0:3] = d0**2
    return w


def balanced_weights(A: Array, n: int, prior: Array, existing: Array | None = None, *,
                     rotation_weight: float = 1.0) -> Array:
    r"""Diagonal weights (p,) of the balanced criterion: each hand-eye block relative to what a
    typical capture of ``n`` stations from the pool gives.

    The typical capture is the pool's mean information: the first candidate ``A[0]`` (the start)
    once and ``n - 1`` times the mean of the others, plus the camera's prior and ``existing``
    (p, p), the information of stations already captured.  Its covariance :math:`\bar C` sets
    the scales:

    .. math:: \mathrm{tr}(W C) = \lambda \frac{\mathrm{tr}\,C_{rr}}{\mathrm{tr}\,\bar C_{rr}}
              + \frac{\mathrm{tr}\,C_{tt}}{\mathrm{tr}\,\bar C_{tt}},

    with :math:`\lambda` = ``rotation_weight``: the squared hand-eye rotation and translation
    1-sigma, each in units of a typical capture's, so that (at ``rotation_weight`` 1) a plan
    improves both alike instead of trading one for the other (the distance criterion,
    :func:`criterion_weights`, counts the rotation at the working distance).  A typical capture
    scores ``1 + rotation_weight``; a plan ``k`` times better in both blocks, ``(1 + rotation_weight) / k^2``.
    """
    infos = np.einsum("nji,njk->nik", A, A)
    H = prior + infos[0] + (n - 1) * infos[1:].mean(axis=0) + (existing if existing is not None else 0.0)
    C = np.linalg.inv(H)
    w = np.zeros(len(H))
    w[0:3] = rotation_weight / np.trace(C[0:3, 0:3])
    w[3:6] = 1.0 / np.trace(C[3:6, 3:6])
    return w


def closed_form_design(layout: Layout, free: NDArray[np.bool_], focal_px: float) -> tuple[NDArray[np.intp], Array]:
    """The closed form's step 1 as a design criterion: the columns (of the free parameters) that
    translation stations determine, and their weights.

    Pure translations at the start orientation give the intrinsics and the hand-eye rotation
    (METHOD.md step 1: a camera resection of the translations, which needs them well spread in
    3-D); the hand-eye translation and the point enter only as their difference, so the former's
    columns are left out.  The weights make ``tr(W C)`` the mean-square hand-eye rotation [rad^2]
    plus the intrinsics' relative to the focal length (an error of ``f * d`` px in cx is one of
    ``d`` rad in the rotation)."""
    idx = np.flatnonzero(free)
    he_t = set(range(layout.slice("hand_eye").start + 3, layout.slice("hand_eye").stop))
    cols = np.array([k for k, i in enumerate(idx) if i not in he_t], dtype=np.intp)
    w = np.zeros(len(cols))
    for k, c in enumerate(cols):
        i = idx[c]
        if i < 3:
            w[k] = 1.0
        elif layout.slice("intrinsics").start <= i < layout.slice("intrinsics").stop:
            w[k] = 1.0 / focal_px**2
    return cols, w


def regulariser(guess: Guess, image_size: tuple[int, int], d0: float, layout: Layout,
                free: NDArray[np.bool_] | None = None) -> Array:
    """A weak prior (p, p) on the free parameters that keeps the greedy start invertible before the
    capture determines everything: 1 rad, 1 m (and the working distance for the point), half the
    focal length, half the image, 1 for a lens coefficient: far weaker than one station's
    information, removed before the exchange."""
    f = float(np.mean(guess.intrinsics.vector()[:2]))
    sd = np.zeros(layout.size)
    sd[layout.slice("hand_eye")] = 1.0
    sd[layout.slice("intrinsics")] = [0.5 * f, 0.5 * f, 0.5 * f, 0.5 * image_size[0], 0.5 * image_size[1]]
    sd[layout.slice("lens")] = 1.0
    sd[layout.slice("point")] = max(d0, 0.1)
    sd = sd if free is None else sd[free]
    return np.diag(1.0 / sd**2)


def gains(A: Array, P: Array, w: Array) -> Array:
    """Decrease of ``tr(W P)`` when each candidate's ``A_c^T A_c`` is added (Woodbury, rank 2)."""
    B = A @ P                                             # (c, 2, p)
    M = np.eye(2) + B @ np.swapaxes(A, 1, 2)              # (c, 2, 2)
    G = (B * w) @ np.swapaxes(B, 1, 2)                    # B W B^T
    return np.einsum("nij,nji->n", np.linalg.inv(M), G)


def rank2_update(P: Array, a: Array, sign: float = 1.0) -> Array:
    """``(P^-1 + sign a^T a)^-1`` by Woodbury (a: (2, p))."""
    B = a @ P
    M = np.eye(2) + sign * B @ a.T
    return P - sign * B.T @ np.linalg.solve(M, B)


def select(A: Array, is_translation: NDArray[np.bool_], n: int, *, prior: Array, weights: Array,
           regulariser: Array, fixed: tuple[int, ...] = (0,), min_translations: int = MIN_PLAN_TRANSLATIONS,
           min_rotations: int = MIN_PLAN_ROTATIONS, existing: Array | None = None) -> NDArray[np.intp]:
    """Choose ``n`` candidates (``fixed`` ones included) minimising ``tr(W C)``, greedy then exchange.

    ``min_translations`` candidates flagged ``is_translation`` besides ``fixed`` and
    ``min_rotations`` others are kept at every step.  ``existing`` (p, p) is the information of
    stations already captured (``plan --add``).
    """
    c = len(A)
    base = prior + (existing if existing is not None else 0.0)
    chosen = list(fixed)
    H = base + regulariser + sum((A[i].T @ A[i] for i in chosen), np.zeros_like(prior))
    P = np.linalg.inv(H)
    free = np.ones(c, dtype=bool)
    free[list(fixed)] = False

    def needs(sel: list[int]) -> tuple[int, int]:
        t = int(is_translation[[i for i in sel if i not in fixed]].sum()) if sel else 0
        r = len([i for i in sel if i not in fixed]) - t
        return max(0, min_translations - t), max(0, min_rotations - r)

    while len(chosen) < n:
        nt, nr = needs(chosen)
        allowed = free.copy()
        if n - len(chosen) <= nt + nr:
            allowed &= is_translation if nt > 0 else ~is_translation
        if not allowed.any():
            break
        idx = np.flatnonzero(allowed)
        g = gains(A[idx], P, weights)
        k = int(idx[np.argmax(g)])
        chosen.append(k)
        free[k] = False
        P = rank2_update(P, A[k])
    # exchange (Fedorov, one station at a time) on the exact information, without the regulariser
    H = base + sum((A[i].T @ A[i] for i in chosen), np.zeros_like(prior))
    try:
        P = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return np.array(chosen, dtype=np.intp)
    if not np.all(np.isfinite(P)) or np.any(np.linalg.eigvalsh(0.5 * (P + P.T)) <= 0):
        return np.array(chosen, dtype=np.intp)
    for _ in range(MAX_EXCHANGE_PASSES):
        swapped = False
        for pos in range(len(fixed), len(chosen)):
            out = chosen[pos]
            P_out = rank2_update(P, A[out], -1.0)
            rest = chosen[:pos] + chosen[pos + 1:]
            nt, nr = needs(rest)
            allowed = free.copy()
            allowed[out] = True
            if nt > 0:
                allowed &= is_translation
            elif nr > 0:
                allowed &= ~is_translation
            idx = np.flatnonzero(allowed)
            g = gains(A[idx], P_out, weights)
            k = int(idx[np.argmax(g)])
            before = float(np.dot(weights, np.diag(P)))
            after = float(np.dot(weights, np.diag(P_out))) - float(g.max())
            if k != out and after < before * (1 - 1e-9):
                chosen[pos] = k
                free[out], free[k] = True, False
                P = rank2_update(P_out, A[k])
                swapped = True
        H = base + sum((A[i].T @ A[i] for i in chosen), np.zeros_like(prior))
        P = np.linalg.inv(H)          # re-anchor: no drift from the rank-2 updates
        if not swapped:
            break
    return np.array(chosen, dtype=np.intp)


def refine_stations(setup: Setup, base_T_flange: Array, is_translation: NDArray[np.bool_], guess: Guess,
                    image_size: tuple[int, int], workspace: Workspace, margin_px: float, T0: Array, uv0: Array,
                    d0: float, rng: np.random.Generator, *, pixel_sigma: float, model: Dataset, camera: CameraSetup,
                    weights: Array, fixed: int = 1, existing: Array | None = None, rough: Roughness = Roughness(),
                    passes: int | None = None, tries: int | None = None,
                    reweight: Callable[[Array], Array] | None = None) -> tuple[Array, Array]:
    """Move each selected station (but the first ``fixed``) in the continuous workspace, one at a
    time, to where it lowers ``tr(W C)`` most: ``tries`` feasible perturbations of its flange
    rotation (translations keep the start orientation), pixel and distance, steps shrinking each
    pass.  Every candidate passes the same checks as the pool's (box, tilt, ``check_view``).
    ``model`` gives the robot's noise, ``camera`` the unknowns and the prior; ``existing`` (p, p)
    is the information of stations already captured.  ``reweight``, if given, maps the covariance
    (p, p) of the stations after each pass to the weights of the next (the minimax criterion).

    Returns the stations (n, 4, 4) and their pixels at the guess (n, 2).
    """
    passes = REFINE_PASSES if passes is None else passes
    tries = REFINE_TRIES if tries is None else tries
    free = camera.free
    prior = camera.prior_info()
    T = base_T_flange.copy()
    w_T_m = moving_frame(setup, T)
    K5 = guess.intrinsics.vector()
    uv, _, _ = pixels(w_T_m, guess.m_T_camera, K5, guess.w_p_point, guess.lens)
    cams = (w_T_m @ guess.m_T_camera)[:, :3, 3]
    dist = np.linalg.norm(guess.w_p_point - cams, axis=1)
    w_R_m0 = moving_frame(setup, T0[None])[0][:3, :3]
    w, h = image_size

    def info(Ts: Array) -> Array:
        A_full = station_information(setup, Ts, guess, pixel_sigma, robot_covariance(model, Ts), camera.model)
        return A_full[:, :, free]

    A = info(T)
    H = prior + (existing if existing is not None else 0.0) + np.einsum("nji,njk->ik", A, A)
    P = np.linalg.inv(H)
    step_rot, step_px, step_d = REFINE_STEPS
    sc = perturbed_scenes(setup, T0, guess, uv0, d0, rough)
    for _ in range(passes):
        for i in range(fixed, len(T)):
            P_out = rank2_update(P, A[i], -1.0)
            if is_translation[i]:
                R = np.broadcast_to(w_R_m0, (tries, 3, 3))
            else:
                dR = exp_so3_many(rng.normal(scale=step_rot, size=(tries, 3)))
                R = w_T_m[i, :3, :3] @ dR
                rel = np.einsum("ji,njk->nik", w_R_m0, R)   # keep within the tilt: project back if beyond
                ang = np.arccos(np.clip((np.einsum("nii->n", rel) - 1) / 2, -1, 1))
                over = ang > workspace.max_tilt_rad
                if over.any():
                    vecs = np.stack([log_so3(r) for r in rel[over]])
                    vecs *= (workspace.max_tilt_rad * 0.999 / np.linalg.norm(vecs, axis=1))[:, None]
                    R = R.copy()
                    R[over] = np.einsum("ij,njk->nik", w_R_m0, exp_so3_many(vecs))
            uv_t = np.clip(uv[i] + rng.normal(scale=step_px, size=(tries, 2)), [margin_px, margin_px],
                           [w - 1 - margin_px, h - 1 - margin_px])
            d_t = dist[i] * np.exp(rng.normal(scale=step_d, size=tries))
            Tc = look(setup, np.asarray(R), guess, uv_t, d_t)
            pos = Tc[:, :3, 3]
            with np.errstate(invalid="ignore"):
                in_box = np.all((pos >= workspace.box_min) & (pos <= workspace.box_max), axis=1)
                in_box &= tilt_rad(Tc, T0[:3, :3]) <= workspace.max_tilt_rad + 1e-9
            if not in_box.any():
                continue
            Tc = Tc[in_box]
            Ac = info(Tc)
            g = gains(Ac, P_out, weights)
            g_now = float(gains(A[i:i + 1], P_out, weights)[0])
            # the best feasible move: the view checked in the order of the gain, until one passes
            order = np.argsort(-g, kind="stable")
            order = order[g[order] > g_now * (1 + 1e-9)]
            k = -1
            for start in range(0, len(order), REFINE_CHECK_CHUNK):
                chunk = order[start:start + REFINE_CHECK_CHUNK]
                _, ok, _ = feasible(setup, Tc[chunk], guess, image_size, workspace, margin_px, T0, uv0, d0, rough, sc)
                if ok.any():
                    k = int(chunk[np.argmax(ok)])
                    break
            if k < 0:
                continue
            T[i], A[i] = Tc[k], Ac[k]
            w_T_m[i] = moving_frame(setup, Tc[k:k + 1])[0]
            u, _, _ = pixels(w_T_m[i:i + 1], guess.m_T_camera, K5, guess.w_p_point, guess.lens)
            uv[i] = u[0]
            dist[i] = float(np.linalg.norm(guess.w_p_point - (w_T_m[i] @ guess.m_T_camera)[:3, 3]))
            P = rank2_update(P_out, A[i])
        H = prior + (existing if existing is not None else 0.0) + np.einsum("nji,njk->ik", A, A)
        P = np.linalg.inv(H)
        if reweight is not None:
            weights = reweight(P)
        step_rot, step_px, step_d = step_rot * REFINE_SHRINK, step_px * REFINE_SHRINK, step_d * REFINE_SHRINK
    return T, uv


__all__ = ["MAX_EXCHANGE_PASSES", "REFINE_PASSES", "REFINE_SHRINK", "REFINE_STEPS", "REFINE_TRIES",
           "balanced_weights", "closed_form_design", "criterion_weights", "gains", "rank2_update", "refine_stations",
           "regulariser", "select", "station_information"]
