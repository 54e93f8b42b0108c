"""Synthetic captures with ground truth (the simulator).

A scene is drawn in the moving-frame formulation of METHOD.md, so one code path serves both
setups: the camera pose at station i is ``w_T_c[i] = w_T_m[i] @ m_T_c``; we choose camera poses
that look at the fixed point ``w_p`` and derive the robot poses from them:

- translation stations keep the reference camera orientation and move its centre in 3-D
  (including along the viewing direction);
- rotation stations view the point from other directions (10-40 deg away), at other distances
  and rolls, so the relative rotations have varied axes;
- with ``motion="free"`` every station is drawn like a rotation station (free motions: no two
  share an orientation, so the seed's closed form cannot start them; ``free_start.py`` can
  where the camera is known, ``camera_in_file`` / ``lens_in_file``).

Then ``base_T_flange[i] = w_T_m[i]`` (eye-in-hand) or ``inv(w_T_m[i])`` (eye-to-hand).
With a ``lens``, the target pixels are pixels of the distorted image (the point is aimed
through the lens), every station keeps the point within 0.98 of the lens' monotonic radius
and inside the image after distortion, and the pixels are projected through the lens.
Pixels are the exact projections plus isotropic Gaussian noise of ``sigma_px``; with
``robot_sigma`` the robot reaches ``base_T_flange[i] @ exp(xi)`` (pixels are projected from
there) while the file keeps the commanded pose ``base_T_flange[i]``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..io import files
from ..core.camera import MODELS, Lens, make_lens
from ..core.camera import project as project_lens
from ..io.dataset import (CameraPrior, Dataset, Intrinsics, Marker, RobotSigma, Setup, Station, moving_frame,
                      save_dataset)
from ..errors import InvalidInputError
from ..core.geometry import exp_se3, exp_so3, inv_T, make_T, matrix_to_quat_xyzw

Array = NDArray[np.float64]

IMAGE_SIZES = ((640, 480), (800, 600), (1024, 768), (1280, 720), (1280, 1024), (1920, 1080))
MARGIN = 0.06  # keep the point this fraction of the image size away from the border
#: keep the point within this fraction of the lens' monotonic radius (normalised)
LENS_RADIUS_FRACTION = 0.98
#: what ``lens_in_file`` may say about the simulated lens in the dataset
LENS_IN_FILE = ("none", "fixed", "prior")
#: how the stations move: the seed's protocol (translations, then rotations) or free motions
MOTIONS = ("seed", "free")
#: prior std-devs of ``lens_in_file="prior"``: the intrinsics as fractions of fx, fy (1 %),
#: skew 1 px, cx, cy 1 % of the image size; each coefficient by its name
PRIOR_SIGMA_LENS = {"k1": 0.02, "k2": 0.02, "p1": 2e-4, "p2": 2e-4, "k3": 0.005,
                    "k4": 0.01, "k5": 0.005, "k6": 0.002}
PRIOR_SIGMA_FISHEYE = {"k1": 0.005, "k2": 0.002, "k3": 0.001, "k4": 5e-4}


@dataclass(frozen=True, kw_only=True)
class Truth:
    """What the simulator knows: the values a calibration should recover."""

    setup: Setup
    m_T_camera: Array             # flange_T_camera or base_T_camera
    intrinsics: Intrinsics
    w_p_point: Array              # base_p_point or flange_p_point
    uv_true_px: Array             # (n, 2) exact projections (from the reached poses)
    base_T_flange_reached: Array  # (n, 4, 4) where the robot really was
    pixel_sigma: float
    seed: int | None = None
    outliers: NDArray[np.bool_] | None = None  # (n,) stations whose pixel was replaced by a gross error
    lens: Lens | None = None                   # the lens every pixel went through (None: pinhole)

    def to_document(self, ids: list[str]) -> dict[str, Any]:
        return {
            "fg_handeye_truth": 1,
            "setup": self.setup.value,
            "seed": self.seed,
            "pixel_sigma": float(self.pixel_sigma),
            "hand_eye": {"frame": self.setup.hand_eye_frame,
                         "translation": [float(v) for v in self.m_T_camera[:3, 3]],
                         "quaternion_xyzw": [float(v) for v in matrix_to_quat_xyzw(self.m_T_camera[:3, :3])]},
            "intrinsics": {**self.intrinsics.as_dict(),
                           **({"distortion": self.lens.as_dict(sigma=False)} if self.lens is not None else {})},
            "point": {"frame": self.setup.point_frame, "position": [float(v) for v in self.w_p_point]},
            "stations": [{"id": i, "pixel_true": [float(u), float(v)],
                          **({"outlier": True} if self.outliers is not None and self.outliers[k] else {})}
                         for k, (i, (u, v)) in enumerate(zip(ids, self.uv_true_px))],
        }


def random_rotation(rng: np.random.Generator) -> Array:
    """A uniformly distributed rotation matrix."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def project(K: Array, camera_p: Array) -> Array:
    """Pixels (n, 2) of points (n, 3) in the camera optical frame."""
    h = camera_p @ K.T
    return h[:, :2] / h[:, 2:3]


def _look_at(w_p: Array, dir_from_point: Array, dist: float, uv_target: Array, roll: float,
             K: Array, lens: Lens | None = None) -> Array | None:
    """Camera pose ``w_T_c`` at ``w_p + dist * dir`` that sees ``w_p`` at pixel ``uv_target``
    (through ``lens``; None where that pixel is no image of the lens)."""
    if lens is not None:
        uv_target = _aim(uv_target, K, lens)
        if uv_target is None:
            return None
    z = -dir_from_point / np.linalg.norm(dir_from_point)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    B = np.column_stack([x, np.cross(z, x), z])          # world_R_(frame with z toward the point)
    ray = np.linalg.solve(K, np.array([uv_target[0], uv_target[1], 1.0]))
    ray /= np.linalg.norm(ray)
    # rotation taking the ray onto e_z
    axis = np.cross(ray, [0, 0, 1.0])
    s = np.linalg.norm(axis)
    align = exp_so3(axis / s * math.atan2(s, ray[2])) if s > 1e-12 else np.eye(3)
    w_R_c = B @ exp_so3([0, 0, roll]) @ align
    # distance along the ray: the point sits at depth dist * ray_z ... keep the centre at dist
    C = w_p - w_R_c @ ray * dist
    return make_T(w_R_c, C)


def _aim(uv_target: Array, K: Array, lens: Lens) -> Array | None:
    """The ideal pixel to aim at so that the point appears near ``uv_target`` through the lens.

    Fixed-point iterations ``x <- x + (x_d - distort(x))`` (cheap for one point): the point
    need not land exactly on the target (its pixel is projected through the lens afterwards
    and checked by :func:`_in_view`); None where they do not settle."""
    K5 = Intrinsics.from_K(K).vector()
    fx, fy, s, cx, cy = K5
    y_d = (uv_target[1] - cy) / fy
    xy_d = np.array([[(uv_target[0] - cx - s * y_d) / fx, y_d]])
    xy = xy_d.copy()
    with np.errstate(all="ignore"):
        for _ in range(30):
            step = xy_d - lens.distort(xy)
            if not np.abs(step).max() > 1e-9:  # NaN too
                break
            xy = xy + step
        if not (np.isfinite(xy).all() and np.abs(step).max() < 1e-6):
            return None
    return np.array([fx * xy[0, 0] + s * xy[0, 1] + cx, fy * xy[0, 1] + cy])


def _in_view(K: Array, image_size: tuple[int, int], c_T_w: Array | None, w_p: Array,
             lens: Lens | None = None) -> bool:
    if c_T_w is None:
        return False
    c_p = c_T_w[:3, :3] @ w_p + c_T_w[:3, 3]
    if c_p[2] < 0.1:
        return False
    if lens is None:
        u, v = project(K, c_p[None])[0]
    else:
        if not math.hypot(c_p[0] / c_p[2], c_p[1] / c_p[2]) < LENS_RADIUS_FRACTION * lens.monotonic_radius():
            return False
        u, v = project_lens(c_p[None], Intrinsics.from_K(K).vector(), lens)[0]
    w, h = image_size
    return MARGIN * w <= u <= (1 - MARGIN) * w and MARGIN * h <= v <= (1 - MARGIN) * h


def random_intrinsics(rng: np.random.Generator, image_size: tuple[int, int]) -> Intrinsics:
    """A plausible camera: horizontal FOV 45-75 deg, principal point near the centre."""
    w, h = image_size
    fx = w / 2 / math.tan(math.radians(rng.uniform(45, 75)) / 2)
    return Intrinsics(fx=fx, fy=fx * rng.uniform(0.98, 1.02), skew=rng.uniform(-1.0, 1.0),
                      cx=w / 2 + rng.uniform(-0.04, 0.04) * w, cy=h / 2 + rng.uniform(-0.04, 0.04) * h)


def simulate(*, setup: Setup | str = Setup.EYE_IN_HAND, seed: int | None = 0, n_translations: int = 10,
             n_rotations: int = 10, sigma_px: float = 0.5, image_size: tuple[int, int] = (1280, 720),
             intrinsics: Intrinsics | None = None, distance_m: float | None = None,
             m_T_camera: Array | None = None, w_p_point: Array | None = None,
             length_unit: str = "m", shuffle: bool = False, hints: bool = True,
             write_pixel_sigma: bool = True, robot_sigma: RobotSigma | None = None,
             outlier_fraction: float = 0.0, outlier_px: tuple[float, float] = (15.0, 60.0),
             translation_extent: tuple[float, float, float] = (0.25, 0.25, 0.25),
             rotation_deg: tuple[float, float] = (10.0, 40.0), rotation_axis: Array | None = None,
             roll_deg: float = 180.0, view_spread: float = 0.3,
             distance_range: tuple[float, float] = (0.8, 1.2), rng: np.random.Generator | None = None,
             lens: Lens | None = None, lens_in_file: str = "none",
             prior_sigma: tuple[Array, Array] | None = None, motion: str = "seed",
             camera_in_file: str = "none") -> tuple[Dataset, Truth]:
    """Simulate a capture: ``n_translations`` translation stations besides the reference, then
    ``n_rotations`` rotation stations (``motion="seed"``); or ``n_translations + n_rotations``
    free stations besides the reference (``motion="free"``).

    Parameters
    ----------
    setup : Setup or str
        eye_in_hand or eye_to_hand.
    seed : int
        Seed of ``numpy.random.default_rng`` (ignored if ``rng`` is given).
    sigma_px : float
        Pixel noise, 1 sigma per coordinate [px]; written as ``pixel_sigma`` if
        ``write_pixel_sigma``.
    distance_m : float
        Distance from the reference camera to the point (random in 0.3-1.5 m if None).
    outlier_fraction : float
        Fraction of the stations (at least one where > 0) whose pixel is moved by a gross error
        of ``outlier_px`` (min, max) pixels in a random direction (kept inside the image).
    translation_extent : (3,) floats
        Half-size of the translations' box along the reference camera's x, y, z (z = viewing
        direction), as fractions of the distance.
    rotation_deg : (lo, hi)
        Angle range of the rotation stations' viewing directions from the reference's.
    roll_deg : float
        Largest roll about the optical axis of a rotation station relative to the reference.
    view_spread : float
        Where the point appears at rotation stations: the reference's pixel plus up to this
        fraction of the image size (0 = the same pixel as the reference).
    distance_range : (lo, hi)
        Distance of the rotation stations as multiples of the reference's.
    rotation_axis : (3,) or None
        If given, every rotation station turns the camera about this one axis (reference camera
        frame) through the point: a degenerate capture.
    shuffle : bool
        Stations in random order (the reference is then not the first).
    hints : bool
        Write the ``motion`` hints.
    lens : Lens or None
        The camera's lens: every pixel goes through it (module docstring); None = pinhole.
    lens_in_file : none | fixed | prior
        What the dataset says about the camera: ``none`` nothing (the calibration must find
        the lens); ``fixed`` the true intrinsics and lens as a fixed ``camera`` (no sigma);
        ``prior`` a ``camera`` with sigma on the intrinsics and on every coefficient, its values
        drawn from that prior about the truth (the truth ~ N(file value, sigma^2)).
    motion : seed | free
        ``seed``: the seed's protocol (pure translations, then rotations); ``free``: every
        station, the reference too, views the point from its own direction (``rotation_deg``
        from the reference's), distance, roll and pixel (hinted ``free``): no pure translations.
    camera_in_file : none | fixed | prior
        For a scene without a lens: what the dataset says of the intrinsics (the ``camera``
        section without a distortion): ``fixed`` the truth, no sigma; ``prior`` with sigma,
        drawn from that prior about the truth.  With a lens, ``lens_in_file`` says it.
    prior_sigma : ((5,), (m,)) or None
        The ``prior`` std-devs of fx fy skew cx cy [px] and of the coefficients; None =
        fx, fy 1 %, skew 1 px, cx, cy 1 % of the image size, coefficients
        :data:`PRIOR_SIGMA_LENS` (:data:`PRIOR_SIGMA_FISHEYE` for equidistant).

    Returns
    -------
    (Dataset, Truth)

    Raises
    ------
    InvalidInputError
        ``lens_in_file`` other than none without a lens, or no station pose keeps the point
        inside the image and the lens' monotonic radius.
    """
    setup = Setup(setup)
    if lens_in_file not in LENS_IN_FILE:
        raise InvalidInputError(f"lens_in_file: expected one of {', '.join(LENS_IN_FILE)}, got {lens_in_file!r}")
    if lens_in_file != "none" and lens is None:
        raise InvalidInputError(f"lens_in_file: {lens_in_file} needs a lens")
    if motion not in MOTIONS:
        raise InvalidInputError(f"motion: expected one of {', '.join(MOTIONS)}, got {motion!r}")
    if camera_in_file not in LENS_IN_FILE:
        raise InvalidInputError(f"camera_in_file: expected one of {', '.join(LENS_IN_FILE)}, got {camera_in_file!r}")
    if camera_in_file != "none" and lens is not None:
        raise InvalidInputError("camera_in_file: for a scene with a lens, lens_in_file says what the file gives")
    free = motion == "free"
    rng = rng if rng is not None else np.random.default_rng(seed)
    intr = intrinsics if intrinsics is not None else random_intrinsics(rng, image_size)
    K = intr.K()
    if m_T_camera is None:
        if setup is Setup.EYE_IN_HAND:   # flange_T_camera: a camera a few cm off the flange
            t = rng.normal(size=3)
            m_T_camera = make_T(random_rotation(rng), t / np.linalg.norm(t) * rng.uniform(0.04, 0.15))
        else:                            # base_T_camera: a camera about a metre from the base
            t = rng.normal(size=3)
            m_T_camera = make_T(random_rotation(rng), t / np.linalg.norm(t) * rng.uniform(0.6, 1.5))
    if w_p_point is None:
        if setup is Setup.EYE_IN_HAND:   # base_p_point: in front of the robot
            w_p_point = np.array([0.6, 0.0, 0.0]) + rng.uniform(-0.2, 0.2, size=3)
        else:                            # flange_p_point: a marker a few cm off the flange
            t = rng.normal(size=3)
            w_p_point = t / np.linalg.norm(t) * rng.uniform(0.03, 0.15)
    w_p = np.asarray(w_p_point, dtype=np.float64)
    d0 = distance_m if distance_m is not None else rng.uniform(0.3, 1.5)
    w, h = image_size

    def target_px(spread: float) -> Array:
        return np.array([w / 2 + rng.uniform(-spread, spread) * w, h / 2 + rng.uniform(-spread, spread) * h])

    dir0 = rng.normal(size=3)
    dir0 /= np.linalg.norm(dir0)
    roll0 = rng.uniform(-np.pi, np.pi)
    uv0 = target_px(0.1)
    w_T_c0 = _look_at(w_p, dir0, d0, uv0, roll0, K, lens)
    if w_T_c0 is None:
        raise InvalidInputError(f"lens: the reference pixel [{uv0[0]:.1f}, {uv0[1]:.1f}] is no image of the lens")
    cams = [w_T_c0]
    extent = np.asarray(translation_extent, dtype=np.float64) * d0
    for _ in range(0 if free else n_translations):
        for attempt in range(1000):
            shrink = 0.97 ** (attempt // 10)
            T = w_T_c0.copy()   # a box in the reference camera's frame (z = the viewing direction)
            T[:3, 3] += w_T_c0[:3, :3] @ (rng.uniform(-1, 1, size=3) * extent * shrink)
            if _in_view(K, image_size, inv_T(T), w_p, lens):
                break
        cams.append(T)
    lo_deg, hi_deg = rotation_deg
    for _ in range(n_translations + n_rotations if free else n_rotations):
        for attempt in range(1000):
            angle = math.radians(rng.uniform(lo_deg, hi_deg)) * rng.choice([-1.0, 1.0])
            if rotation_axis is not None:
                # every rotation about one axis (given in the reference camera frame) through the point
                a = w_T_c0[:3, :3] @ (np.asarray(rotation_axis, float) / np.linalg.norm(rotation_axis))
                Rw = exp_so3(a * angle)
                T = make_T(Rw @ w_T_c0[:3, :3], w_p + Rw @ (w_T_c0[:3, 3] - w_p))
            else:
                axis = rng.normal(size=3)
                axis -= axis @ dir0 * dir0
                axis /= np.linalg.norm(axis)
                d = exp_so3(axis * angle) @ dir0
                uv_i = uv0 + (target_px(view_spread) - [w / 2, h / 2])
                T = _look_at(w_p, d, d0 * rng.uniform(*distance_range), uv_i,
                             roll0 + math.radians(rng.uniform(-roll_deg, roll_deg)), K, lens)
            if _in_view(K, image_size, None if T is None else inv_T(T), w_p, lens):
                break
        if T is None:
            raise InvalidInputError("lens: no rotation station found whose pixel is an image of the lens")
        cams.append(T)
    w_T_c_cmd = np.stack(cams)
    w_T_m = w_T_c_cmd @ inv_T(m_T_camera)
    base_T_flange_cmd = moving_frame(setup, w_T_m)  # its own inverse
    base_T_flange_reached = base_T_flange_cmd.copy()
    n = len(w_T_c_cmd)
    if robot_sigma is not None:
        # the robot reaches cmd @ exp(xi), xi ~ N(0, robot_sigma^2) per axis; the file keeps cmd
        sig = np.r_[[robot_sigma.rotation_rad] * 3, [robot_sigma.translation_m] * 3]
        for i in range(n):
            base_T_flange_reached[i] = base_T_flange_cmd[i] @ exp_se3(rng.normal(size=6) * sig)
    w_T_m_reached = moving_frame(setup, base_T_flange_reached)
    c_T_w = inv_T(w_T_m_reached @ m_T_camera)
    c_p = np.einsum("nij,j->ni", c_T_w[:, :3, :3], w_p) + c_T_w[:, :3, 3]
    if lens is None:
        uv_true = project(K, c_p)
    else:
        uv_true = project_lens(c_p, Intrinsics.from_K(K).vector(), lens)
        r = np.hypot(c_p[:, 0] / c_p[:, 2], c_p[:, 1] / c_p[:, 2])
        bad = ~(r < LENS_RADIUS_FRACTION * lens.monotonic_radius()) | (uv_true < -0.5).any(axis=1) \
            | (uv_true[:, 0] > w - 0.5) | (uv_true[:, 1] > h - 0.5) | (c_p[:, 2] <= 0)
        if bad.any():
            raise InvalidInputError(f"lens: {int(bad.sum())} of {n} stations see the point outside the image or "
                                    f"beyond the lens' monotonic radius; use a weaker lens or a smaller capture")
    uv = uv_true + rng.normal(scale=sigma_px, size=uv_true.shape) if sigma_px > 0 else uv_true.copy()
    outliers = np.zeros(n, dtype=bool)
    if outlier_fraction > 0:
        k = max(1, int(round(outlier_fraction * n)))
        for i in rng.choice(n, size=k, replace=False):
            for _ in range(100):
                ang, mag = rng.uniform(0, 2 * np.pi), rng.uniform(*outlier_px)
                cand = uv[i] + mag * np.array([np.cos(ang), np.sin(ang)])
                if 0 <= cand[0] <= w - 1 and 0 <= cand[1] <= h - 1:
                    break
            uv[i] = cand
            outliers[i] = True
    motions = (["free"] * n if free else ["translation"] * (n_translations + 1) + ["rotation"] * n_rotations)
    order = rng.permutation(n) if shuffle else np.arange(n)
    in_file = lens_in_file if lens is not None else camera_in_file
    camera = None if in_file == "none" else _camera_in_file(rng, in_file, intr, lens, image_size, prior_sigma)
    stations = tuple(
        Station(id=f"s{k:03d}", base_T_flange=base_T_flange_cmd[i], uv_px=uv[i],
                motion=motions[i] if hints else None)
        for k, i in enumerate(order))
    ds = Dataset(setup=setup, image_size=(int(w), int(h)), stations=stations,
                 pixel_sigma=float(sigma_px) if (write_pixel_sigma and sigma_px > 0) else None,
                 robot_sigma=robot_sigma, length_unit=length_unit, camera=camera)
    truth = Truth(setup=setup, m_T_camera=m_T_camera, intrinsics=intr, w_p_point=w_p,
                  uv_true_px=uv_true[order], base_T_flange_reached=base_T_flange_reached[order],
                  pixel_sigma=float(sigma_px), seed=seed, outliers=outliers[order], lens=lens)
    return ds, truth


def _camera_in_file(rng: np.random.Generator, mode: str, intr: Intrinsics, lens: Lens | None,
                    image_size: tuple[int, int], prior_sigma: tuple[Array, Array] | None) -> CameraPrior:
    """The dataset's ``camera`` for ``lens_in_file`` (or, without a lens, ``camera_in_file``)
    fixed (the truth) or prior (drawn about it)."""
    if mode == "fixed":
        return CameraPrior(intrinsics=intr, sigma=None,
                           lens=None if lens is None else make_lens(lens.model, lens.coefficients))
    w, h = image_size
    if prior_sigma is None:
        sigma_K = np.array([0.01 * intr.fx, 0.01 * intr.fy, 1.0, 0.01 * w, 0.01 * h])
        table = PRIOR_SIGMA_FISHEYE if lens is not None and lens.name == "equidistant" else PRIOR_SIGMA_LENS
        sigma_c = None if lens is None else np.array([table[k] for k in lens.model.COEFFICIENTS])
    else:
        sigma_K, sigma_c = (None if v is None else np.asarray(v, dtype=np.float64) for v in prior_sigma)
    K_file = intr.vector() + sigma_K * rng.normal(size=5)
    if lens is None:
        return CameraPrior(intrinsics=Intrinsics.from_vector(K_file), sigma=sigma_K)
    c_file = lens.coefficients + sigma_c * rng.normal(size=lens.model.n)
    return CameraPrior(intrinsics=Intrinsics.from_vector(K_file), sigma=sigma_K,
                       lens=make_lens(lens.model, c_file, sigma_c))


def random_lens(rng: np.random.Generator, model: str = "plumb_bob", k3: bool = False) -> Lens:
    """A lens in the issue's ranges: k1 in [-0.4, 0.1], k2 in [-0.1, 0.25], p1, p2 within
    +-1e-3, k3 in [-0.05, 0.05] if ``k3`` (else 0); rational: k4 in [-0.1, 0.3], k5 in
    [-0.05, 0.1], k6 in [-0.02, 0.05]; equidistant: k1 within +-0.1, k2 +-0.05, k3 +-0.02,
    k4 +-0.01."""
    if model == "equidistant":
        return make_lens(model, rng.uniform([-0.1, -0.05, -0.02, -0.01], [0.1, 0.05, 0.02, 0.01]))
    c = np.r_[rng.uniform(-0.4, 0.1), rng.uniform(-0.1, 0.25), rng.uniform(-1e-3, 1e-3, 2),
              rng.uniform(-0.05, 0.05) if k3 else 0.0]
    if model == "rational_polynomial":
        c = np.r_[c, rng.uniform(-0.1, 0.3), rng.uniform(-0.05, 0.1), rng.uniform(-0.02, 0.05)]
    elif model != "plumb_bob":
        raise InvalidInputError(f"model: expected one of {', '.join(MODELS)}, got {model!r}")
    return make_lens(model, c)


def random_scene(rng: np.random.Generator, lens: Lens | None = None, **overrides: Any) -> tuple[Dataset, Truth]:
    """A scene with every parameter drawn at random (the accuracy benchmark's distribution):
    image 640x480 to 1920x1080, random intrinsics and hand-eye pose, point at 0.3-1.5 m,
    6-30 translations, 4-30 rotations, 0.2-1 px noise, either setup, sometimes shuffled
    without hints, sometimes in millimetres, sometimes without ``pixel_sigma``; seen through
    ``lens`` where given (e.g. :func:`random_lens`; ``lens_in_file`` as an override)."""
    image_size = IMAGE_SIZES[rng.integers(len(IMAGE_SIZES))]
    kw: dict[str, Any] = dict(
        setup=Setup.EYE_IN_HAND if rng.random() < 0.5 else Setup.EYE_TO_HAND,
        n_translations=int(rng.integers(6, 31)), n_rotations=int(rng.integers(4, 31)),
        sigma_px=float(rng.uniform(0.2, 1.0)), image_size=image_size,
        distance_m=float(rng.uniform(0.3, 1.5)), length_unit="mm" if rng.random() < 0.25 else "m",
        write_pixel_sigma=rng.random() < 0.5)
    shuffled = rng.random() < 0.25
    kw.update(shuffle=shuffled, hints=not shuffled)
    kw.update(overrides)
    return simulate(rng=rng, seed=None, lens=lens, **kw)


DEFAULT_MARKER = Marker(type="aruco", dictionary="DICT_4X4_50", id=0)


@dataclass(frozen=True, kw_only=True)
class ImageOptions:
    """How to render the stations' images (``fg-handeye simulate --images``)."""

    marker: Marker = DEFAULT_MARKER
    marker_px: float = 60.0          # marker side in the reference image [px] (sets its size in m)
    blur_sigma_px: float = 0.6
    noise_sigma: float = 2.0         # grey levels
    lighting: float = 0.25           # relative amplitude of the uneven gain
    image_format: str = "png"        # png | jpg


def world_T_marker(truth: Truth) -> Array:
    """Pose of the marker plane in the point's frame: centred on the point, facing the cameras
    (its z axis towards the mean camera centre, OpenCV's ArUco convention)."""
    w_T_m = moving_frame(truth.setup, truth.base_T_flange_reached)
    centres = (w_T_m @ truth.m_T_camera)[:, :3, 3]
    z = centres.mean(axis=0) - truth.w_p_point
    z /= np.linalg.norm(z)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return make_T(np.column_stack([x, np.cross(z, x), z]), truth.w_p_point)


def render_images(ds: Dataset, truth: Truth, out_dir: str | os.PathLike, options: ImageOptions = ImageOptions(),
                  *, rng: np.random.Generator) -> Dataset:
    """Render every station's image into ``out_dir/images`` (perspective-correct marker, blur,
    noise, uneven lighting, through the truth's lens; ``vision/render_marker.py``) and return the dataset with ``image`` set, ``pixel``
    null and the ``marker`` section, as a capture script would write it."""
    from ..vision.render_marker import make_lens_map, render_marker, write_image  # OpenCV lives there

    folder = Path(out_dir) / "images"
    folder.mkdir(parents=True, exist_ok=True)
    w_T_marker = world_T_marker(truth)
    w_T_m = moving_frame(truth.setup, truth.base_T_flange_reached)
    c_T_w = inv_T(w_T_m @ truth.m_T_camera)
    K = truth.intrinsics.K()
    d0 = float(np.median((c_T_w @ w_T_marker)[:, 2, 3]))
    size_m = options.marker_px * d0 / truth.intrinsics.fx
    # through a lens: one map from output pixels to the ideal render, for every station
    remap = make_lens_map(K, truth.lens, ds.image_size) if truth.lens is not None else None
    stations = []
    for st, T in zip(ds.stations, c_T_w):
        image, _ = render_marker(camera_T_marker=T @ w_T_marker, K=K, image_size=ds.image_size,
                                 marker=options.marker, marker_size_m=size_m, blur_sigma_px=options.blur_sigma_px,
                                 noise_sigma=options.noise_sigma, lighting=options.lighting, rng=rng,
                                 lens=truth.lens, lens_map=remap)
        name = f"images/{st.id}.{options.image_format}"
        write_image(Path(out_dir) / name, image)
        stations.append(replace(st, uv_px=None, image=name))
    return replace(ds, stations=tuple(stations), marker=options.marker, pixel_sigma=None)


def write_simulation(out_dir: str | os.PathLike, ds: Dataset, truth: Truth,
                     dataset_name: str = "dataset.yaml", images: ImageOptions | None = None,
                     rng: np.random.Generator | None = None) -> tuple[Path, Path]:
    """Write ``DIR/dataset.yaml`` (v1) and ``DIR/truth.yaml`` (and, with ``images``, the rendered
    ``DIR/images/*``, the dataset then giving images instead of pixels); returns both paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ds_path, truth_path = out / dataset_name, out / "truth.yaml"
    if images is not None:
        ds = render_images(ds, truth, out, images,
                           rng=rng if rng is not None else np.random.default_rng(truth.seed))
    save_dataset(replace(ds, path=ds_path), ds_path)
    files.write_document(truth.to_document([s.id for s in ds.stations]), truth_path)
    return ds_path, truth_path


def load_truth(path: str | os.PathLike) -> dict[str, Any]:
    """Read a truth file written by :func:`write_simulation` (as a plain document)."""
    return files.read_document(path, "truth file")


def observe(*, setup: Setup | str, base_T_flange: Array, m_T_camera: Array, intrinsics: Intrinsics,
            w_p_point: Array, image_size: tuple[int, int], sigma_px: float = 0.5,
            robot_sigma: RobotSigma | None = None, ids: list[str] | None = None,
            motions: list[str | None] | None = None, length_unit: str = "m",
            rng: np.random.Generator | None = None, seed: int | None = 0) -> tuple[Dataset, Truth]:
    """Simulate a capture at given commanded poses (e.g. a plan): the robot reaches
    ``base_T_flange[i] @ exp(xi)`` (``xi ~ N(0, robot_sigma^2)`` per axis, if given), the camera
    sees the point there, plus Gaussian pixel noise of ``sigma_px``; the dataset keeps the
    commanded poses.  A point behind a camera or outside the image gets no pixel (the station is
    then skipped by calibrate, and named).

    Parameters
    ----------
    base_T_flange : array, shape (n, 4, 4)
        Commanded flange poses in base [m].
    m_T_camera, intrinsics, w_p_point
        The true hand-eye (flange_T_camera or base_T_camera), intrinsics and point (base or flange).
    """
    setup = Setup(setup)
    rng = rng if rng is not None else np.random.default_rng(seed)
    cmd = np.asarray(base_T_flange, dtype=np.float64)
    n = len(cmd)
    reached = cmd.copy()
    if robot_sigma is not None:
        sig = np.r_[[robot_sigma.rotation_rad] * 3, [robot_sigma.translation_m] * 3]
        for i in range(n):
            reached[i] = cmd[i] @ exp_se3(rng.normal(size=6) * sig)
    c_T_w = inv_T(moving_frame(setup, reached) @ m_T_camera)
    c_p = np.einsum("nij,j->ni", c_T_w[:, :3, :3], np.asarray(w_p_point, float)) + c_T_w[:, :3, 3]
    uv_true = project(intrinsics.K(), c_p)
    uv = uv_true + rng.normal(scale=sigma_px, size=uv_true.shape) if sigma_px > 0 else uv_true.copy()
    w, h = image_size
    seen = (c_p[:, 2] > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
    ids = ids if ids is not None else [f"s{k:03d}" for k in range(n)]
    motions = motions if motions is not None else [None] * n
    stations = tuple(Station(id=ids[i], base_T_flange=cmd[i], uv_px=uv[i] if seen[i] else None, motion=motions[i])
                     for i in range(n))
    ds = Dataset(setup=setup, image_size=(int(w), int(h)), stations=stations,
                 pixel_sigma=float(sigma_px) if sigma_px > 0 else None, robot_sigma=robot_sigma,
                 length_unit=length_unit)
    truth = Truth(setup=setup, m_T_camera=np.asarray(m_T_camera, float), intrinsics=intrinsics,
                  w_p_point=np.asarray(w_p_point, float), uv_true_px=uv_true, base_T_flange_reached=reached,
                  pixel_sigma=float(sigma_px), seed=seed)
    return ds, truth
