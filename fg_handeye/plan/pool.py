"""The candidate pool: feasible stations the design chooses from.

Translations keep the start orientation (the closed form's reference); rotations turn the
flange within the tilt.  Each candidate places the flange so that the guessed point appears at a
chosen pixel (through the lens) and distance, and is kept where the flange is in the box, within
the tilt, and :func:`view.check_view` holds (the point in view for every truth the rough guess
allows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..solve.closed_form import MIN_ROTATION_RAD
from ..io.dataset import Setup, moving_frame
from ..core.geometry import exp_so3_many
from .model import Guess, ray_directions
from .request import Workspace
from .view import Roughness, check_view, perturbed_scenes

Array = NDArray[np.float64]

#: candidates place the point at these multiples of the start distance
DISTANCE_RANGE = (0.6, 1.4)
#: rotation candidates turn the flange by at least this (the closed form counts >= 0.5 deg)
MIN_TILT_RAD = math.radians(5.0)
#: candidate pool: translations and rotations kept (drawn until found, or MAX_DRAWS_FACTOR x)
POOL_TRANSLATIONS = 1000
POOL_ROTATIONS = 3000
MAX_DRAWS_FACTOR = 12


@dataclass(frozen=True, kw_only=True)
class Pool:
    """Candidate stations (the start first)."""

    base_T_flange: Array             # (c, 4, 4)
    is_translation: NDArray[np.bool_]   # (c,) at the start orientation (the start included)
    uv_px: Array                     # (c, 2) at the guess
    drawn: int                       # candidates drawn to find them
    rejected: dict[str, int]         # why the others were dropped: box, view


def tilt_rad(base_T_flange: Array, R0: Array) -> Array:
    """Rotation angle of each flange orientation from ``R0`` [rad]."""
    tr = np.einsum("ij,nij->n", R0, base_T_flange[:, :3, :3])
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def look(setup: Setup, w_R_m: Array, guess: Guess, uv_t: Array, dist: Array) -> Array:
    """``base_T_flange`` (n, 4, 4) whose camera, with moving-frame orientations ``w_R_m``, sees the
    guessed point at pixels ``uv_t`` (through the lens) at distances ``dist``; NaN where a pixel
    is no image of the lens."""
    n = len(w_R_m)
    m_R_c, m_t_c = guess.m_T_camera[:3, :3], guess.m_T_camera[:3, 3]
    rays = ray_directions(guess.intrinsics.vector(), uv_t, guess.lens)
    w_R_c = w_R_m @ m_R_c
    C = guess.w_p_point - np.einsum("nij,nj->ni", w_R_c, rays) * dist[:, None]
    w_T_m = np.zeros((n, 4, 4))
    w_T_m[:, :3, :3] = w_R_m
    w_T_m[:, :3, 3] = C - w_R_m @ m_t_c
    w_T_m[:, 3, 3] = 1.0
    return moving_frame(setup, w_T_m)


def feasible(setup: Setup, T: Array, guess: Guess, image_size: tuple[int, int], workspace: Workspace,
             margin_px: float, T0: Array, uv0: Array, d0: float, rough: Roughness,
             scenes: list | None = None) -> tuple[NDArray[np.bool_], NDArray[np.bool_], Array]:
    """For candidate flange poses ``T`` (n, 4, 4): in the box and the tilt, then in view
    (:func:`check_view`, only where in the box); returns ``(in_box, ok, uv)``."""
    pos = T[:, :3, 3]
    with np.errstate(invalid="ignore"):
        in_box = np.all((pos >= workspace.box_min) & (pos <= workspace.box_max), axis=1)
        in_box &= tilt_rad(T, T0[:3, :3]) <= workspace.max_tilt_rad + 1e-9
    ok = np.zeros(len(T), dtype=bool)
    uv = np.full((len(T), 2), np.nan)
    if in_box.any():
        chk = check_view(setup, moving_frame(setup, T[in_box]), guess, image_size, margin_px, T0, uv0, d0, rough,
                         scenes=scenes)
        ok[in_box] = chk.ok
        uv[in_box] = chk.uv
    return in_box, ok, uv


#: :func:`scattered_stations`: poses drawn per batch, and the most batches
SCATTER_DRAWS = 4000
SCATTER_BATCHES = 8


def scattered_stations(setup: Setup, guess: Guess, image_size: tuple[int, int], workspace: Workspace,
                       margin_px: float, T0: Array, rng: np.random.Generator, n: int = 1000) -> Array:
    """Up to ``n`` poses (m, 4, 4) of an operator who keeps the point in view: the flange uniform
    in the box, half at the start orientation (pure translations), half tilted about a random
    axis by :data:`MIN_TILT_RAD` to the largest tilt, kept where the guessed point is inside the
    image by the margin (at the guess alone, not robustly).  The design's reference capture."""
    from .model import pixels

    w, h = image_size
    out: dict[bool, list[Array]] = {False: [], True: []}
    for _ in range(SCATTER_BATCHES):
        for tilted in (False, True):
            if sum(len(t) for t in out[tilted]) >= n // 2:
                continue
            T = np.tile(T0, (SCATTER_DRAWS, 1, 1))
            T[:, :3, 3] = rng.uniform(workspace.box_min, workspace.box_max, size=(SCATTER_DRAWS, 3))
            if tilted:
                axis = rng.normal(size=(SCATTER_DRAWS, 3))
                axis /= np.linalg.norm(axis, axis=1, keepdims=True)
                ang = rng.uniform(min(MIN_TILT_RAD, workspace.max_tilt_rad), workspace.max_tilt_rad, SCATTER_DRAWS)
                T[:, :3, :3] = np.einsum("ij,njk->nik", T0[:3, :3], exp_so3_many(axis * ang[:, None]))
            uv, z, _ = pixels(moving_frame(setup, T), guess.m_T_camera, guess.intrinsics.vector(), guess.w_p_point,
                              guess.lens)
            with np.errstate(invalid="ignore"):
                ok = ((z > 0) & (uv[:, 0] >= margin_px) & (uv[:, 0] <= w - 1 - margin_px) & (uv[:, 1] >= margin_px)
                      & (uv[:, 1] <= h - 1 - margin_px))
            out[tilted].append(T[ok])
    parts = [np.concatenate(out[t])[:n // 2] if out[t] else np.zeros((0, 4, 4)) for t in (False, True)]
    return np.concatenate(parts)


def candidate_pool(setup: Setup, guess: Guess, image_size: tuple[int, int], workspace: Workspace, margin_px: float,
                   T0: Array, uv0: Array, d0: float, rng: np.random.Generator, *, rough: Roughness = Roughness(),
                   n_translations: int | None = None, n_rotations: int | None = None,
                   distance_range: tuple[float, float] | None = None) -> Pool:
    """Feasible candidates: translations at the start orientation and rotations within the tilt.

    Each draw picks a pixel inside the margin, a distance in ``distance_range``
    (:data:`DISTANCE_RANGE` by default) times ``d0``
    and (rotations) a flange rotation of :data:`MIN_TILT_RAD` to ``max_tilt`` about a random axis,
    and places the flange so that the guessed point appears there; it is kept where the flange is
    in the box, within the tilt, and :func:`check_view` holds.
    """
    w, h = image_size
    n_translations = POOL_TRANSLATIONS if n_translations is None else n_translations
    n_rotations = POOL_ROTATIONS if n_rotations is None else n_rotations
    w_R_m0 = moving_frame(setup, T0[None])[0][:3, :3]
    kept_T, kept_t, kept_uv = [T0[None]], [np.array([True])], [uv0[None]]
    drawn, rejected = 0, {"box": 0, "view": 0}
    # rotations count for the closed form from MIN_ROTATION_RAD on: keep twice that at least
    tilt_lo = max(min(MIN_TILT_RAD, 0.5 * workspace.max_tilt_rad), 2 * MIN_ROTATION_RAD)
    sc = perturbed_scenes(setup, T0, guess, uv0, d0, rough)
    for is_t, want in ((True, n_translations), (False, n_rotations if tilt_lo <= workspace.max_tilt_rad else 0)):
        found, batch = 0, max(want, 200)
        for _ in range(MAX_DRAWS_FACTOR * max(want, 1) // batch + 1):
            if found >= want:
                break
            uv_t = np.column_stack([rng.uniform(margin_px, w - 1 - margin_px, batch),
                                    rng.uniform(margin_px, h - 1 - margin_px, batch)])
            dist = d0 * rng.uniform(*(DISTANCE_RANGE if distance_range is None else distance_range), batch)
            if is_t:
                w_R_m = np.broadcast_to(w_R_m0, (batch, 3, 3))
            else:
                axis = rng.normal(size=(batch, 3))
                axis /= np.linalg.norm(axis, axis=1, keepdims=True)
                ang = rng.uniform(tilt_lo, workspace.max_tilt_rad, batch)
                w_R_m = np.einsum("ij,njk->nik", w_R_m0, exp_so3_many(axis * ang[:, None]))
            T = look(setup, w_R_m, guess, uv_t, dist)
            drawn += batch
            in_box, ok, uv = feasible(setup, T, guess, image_size, workspace, margin_px, T0, uv0, d0, rough, sc)
            no_image = ~np.isfinite(T[:, 0, 3])      # a target pixel that is no image of the lens
            rejected["box"] += int((~in_box & ~no_image).sum())
            rejected["view"] += int((in_box & ~ok).sum() + no_image.sum())
            take = np.flatnonzero(ok)[:want - found]
            kept_T.append(T[take])
            kept_t.append(np.full(len(take), is_t))
            kept_uv.append(uv[take])
            found += len(take)
    return Pool(base_T_flange=np.concatenate(kept_T), is_translation=np.concatenate(kept_t),
                uv_px=np.concatenate(kept_uv), drawn=drawn, rejected=rejected)


__all__ = ["SCATTER_BATCHES", "SCATTER_DRAWS", "scattered_stations", "DISTANCE_RANGE", "MAX_DRAWS_FACTOR", "MIN_TILT_RAD", "POOL_ROTATIONS", "POOL_TRANSLATIONS", "Pool",
           "candidate_pool", "feasible", "look", "tilt_rad"]
