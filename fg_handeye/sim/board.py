"""Simulated board captures with ground truth: free motions, a real lens, partial views.

A scene, in the moving-frame formulation of METHOD.md (one code path for both setups):

- the board (checkerboard or ChArUco) is fixed in the world frame ``w`` (base for eye-in-hand,
  flange for eye-to-hand) at ``w_T_target``;
- every station's camera looks at the board from its own direction (up to 50 deg off the board's
  normal), distance and roll: FREE motions, no two stations share an orientation (no pure
  translations, so the seed's closed form cannot start these captures);
- ``w_T_m[i] = w_T_c[i] @ inv(m_T_camera)``, ``base_T_flange[i] = w_T_m[i]`` (eye-in-hand) or
  its inverse (eye-to-hand);
- the corners are projected through the lens (OpenCV ``plumb_bob``, :func:`project_plumb_bob`),
  plus isotropic Gaussian pixel noise; corners behind the camera, outside the image, or beyond
  the radius where the lens model folds back, are dropped.  Checkerboard stations see the
  whole board (a checkerboard detector needs it), ChArUco stations may see part of it.

The camera has no skew (OpenCV's model has none) and a lens with k1 in [-0.4, 0.1],
k2 in [-0.1, 0.25], |p1|, |p2| <= 1e-3, k3 = 0.

``camera.project`` does not exist on main (checked 2026-12-16), so the plumb_bob projection is
written here, once; it equals ``cv2.projectPoints`` (tests/test_simulate_board.py).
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
from ..io.dataset import Dataset, Intrinsics, Setup, Station, moving_frame, save_dataset
from ..core.geometry import exp_se3, exp_so3, inv_T, make_T, matrix_to_quat_xyzw
from ..core.robot_error import RobotErrorModel
from .point import IMAGE_SIZES, random_intrinsics, random_rotation
from ..core.target import Charuco, Checkerboard, Target

Array = NDArray[np.float64]

LENS_K1 = (-0.4, 0.1)
LENS_K2 = (-0.1, 0.25)
LENS_P = 1e-3           # |p1|, |p2| at most this
MAX_TILT_DEG = 50.0     # largest angle between a camera's optical axis and the board's normal
MIN_CORNERS_CHARUCO = 8  # a partial ChArUco view keeps at least this many corners
BORDER_PX = 3.0         # a projected corner this close to the image edge counts as outside


def project_plumb_bob(camera_p: Array, intrinsics: Intrinsics | Array, distortion: Array) -> Array:
    """Pixels (n, 2) of camera-frame points (n, 3) through OpenCV's plumb_bob lens.

    ``distortion`` is ``[k1, k2, p1, p2]`` or ``[k1, k2, p1, p2, k3]``; ``intrinsics`` an
    :class:`Intrinsics` or ``[fx, fy, skew, cx, cy]``.  Exactly ``cv2.projectPoints`` (plus
    the skew term ``skew * y_d`` of the spec, zero for OpenCV).
    """
    fx, fy, s, cx, cy = intrinsics.vector() if isinstance(intrinsics, Intrinsics) else np.asarray(intrinsics, float)
    d = np.zeros(5)
    d[:len(distortion)] = distortion
    k1, k2, p1, p2, k3 = d
    camera_p = np.asarray(camera_p, dtype=np.float64)
    x, y = camera_p[:, 0] / camera_p[:, 2], camera_p[:, 1] / camera_p[:, 2]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.column_stack([fx * xd + s * yd + cx, fy * yd + cy])


def monotonic_radius(distortion: Array) -> float:
    """The undistorted radius (normalised) up to which the radial model still grows: beyond it the
    lens model folds back, and no real lens images a point there (inf if it never does)."""
    k1, k2 = distortion[0], distortion[1]
    k3 = distortion[4] if len(distortion) > 4 else 0.0
    r = np.linspace(0, 3.0, 3001)
    r2 = r * r
    grow = 1 + 3 * k1 * r2 + 5 * k2 * r2 ** 2 + 7 * k3 * r2 ** 3  # d/dr of r * radial(r)
    bad = np.nonzero(grow <= 0.05)[0]
    return float(r[bad[0]]) if bad.size else math.inf


@dataclass(frozen=True, kw_only=True)
class BoardTruth:
    """What the board simulator knows."""

    setup: Setup
    m_T_camera: Array            # flange_T_camera (eye-in-hand) or base_T_camera (eye-to-hand)
    w_T_target: Array            # base_T_target (eye-in-hand) or flange_T_target (eye-to-hand)
    intrinsics: Intrinsics       # skew 0
    distortion: Array            # plumb_bob [k1, k2, p1, p2, k3]
    camera_T_target: Array       # (n, 4, 4) per station
    corners_true: tuple[Array, ...]  # per station (k, 3) [id, u, v], exact projections
    pixel_sigma: float
    target: Target
    seed: int | None = None
    robot_delta: Array | None = None   # (n, 6) the robot's pose errors (flange tangent: reached = reported Exp(delta))

    def to_document(self, ids: list[str]) -> dict[str, Any]:
        def pose(T: Array) -> dict[str, Any]:
            return {"translation": [float(v) for v in T[:3, 3]],
                    "quaternion_xyzw": [float(v) for v in matrix_to_quat_xyzw(T[:3, :3])]}

        return {
            "fg_handeye_truth": 1, "setup": self.setup.value, "seed": self.seed,
            "pixel_sigma": float(self.pixel_sigma),
            "hand_eye": {"frame": self.setup.hand_eye_frame, **pose(self.m_T_camera)},
            "intrinsics": self.intrinsics.as_dict(),
            "distortion": {"model": "plumb_bob", "coefficients": [float(v) for v in self.distortion]},
            "target": {"frame": "base_T_target" if self.setup is Setup.EYE_IN_HAND else "flange_T_target",
                       **pose(self.w_T_target)},
            "stations": [{"id": i, "camera_T_target": pose(T)} for i, T in zip(ids, self.camera_T_target)],
        }


def random_lens(rng: np.random.Generator) -> Array:
    """plumb_bob ``[k1, k2, p1, p2, 0]`` in the simulator's ranges."""
    return np.array([rng.uniform(*LENS_K1), rng.uniform(*LENS_K2), rng.uniform(-LENS_P, LENS_P),
                     rng.uniform(-LENS_P, LENS_P), 0.0])


def random_smooth_robot_error(rng: np.random.Generator) -> RobotErrorModel:
    """A robot error smooth over poses plus a small independent part, in the benchmarks' ranges
    (the kind the UR5 capture shows): smooth 0.1-0.4 deg / 0.5-2 mm per axis, correlated over
    0.1-0.4 m and 30-90 deg, independent 0.005-0.02 deg / 0.02-0.1 mm (drawn in that order)."""
    return RobotErrorModel(white_rot=math.radians(rng.uniform(0.005, 0.02)), white_tra=rng.uniform(0.02, 0.1) * 1e-3,
                           smooth_rot=math.radians(rng.uniform(0.1, 0.4)), smooth_tra=rng.uniform(0.5, 2.0) * 1e-3,
                           length_m=rng.uniform(0.1, 0.4), length_rad=math.radians(rng.uniform(30, 90)))


def random_board(rng: np.random.Generator, kind: str) -> Target:
    """A checkerboard (5-11 x 4-9 inner corners) or a ChArUco board (5-11 x 4-8), 15-45 mm squares."""
    square = float(rng.uniform(0.015, 0.045))
    if kind == "checkerboard":
        cols = int(rng.integers(5, 12))
        rows = int(rng.integers(4, 10))
        if rows == cols:
            rows -= 1
        return Checkerboard(cols, rows, square)
    if kind == "charuco":
        cols, rows = int(rng.integers(5, 12)), int(rng.integers(4, 9))
        return Charuco(cols, rows, square, marker=square * float(rng.uniform(0.6, 0.8)), dictionary="DICT_6X6_250")
    raise ValueError(f"unknown board kind {kind!r}")


def _fit_lens_in_image(rng: np.random.Generator, image_size: tuple[int, int], lens: Array) -> Intrinsics:
    """Random intrinsics (no skew) whose image stays inside the lens model's monotonic zone."""
    w, h = image_size
    intr = random_intrinsics(rng, image_size)
    r_lim = monotonic_radius(lens)
    if math.isfinite(r_lim):
        r = np.linspace(0, r_lim, 500)
        r2 = r * r
        rd_max = float(np.max(r * (1 + lens[0] * r2 + lens[1] * r2 * r2)))
        half_diag_px = math.hypot(max(intr.cx, w - intr.cx), max(intr.cy, h - intr.cy))
        fx_min = half_diag_px / (0.9 * rd_max)
        if intr.fx < fx_min:
            intr = replace(intr, fx=fx_min * 1.02, fy=fx_min * 1.02 * intr.fy / intr.fx)
    return replace(intr, skew=0.0)


def _look_at_board(rng: np.random.Generator, board_T_centre: Array, dist: float, tilt_deg: float) -> Array:
    """``target_T_camera``: a camera at ``dist`` from the aim point, optical axis within
    ``tilt_deg`` of the board's normal (looking at its front, the target's -z side), random roll."""
    tilt = math.radians(rng.uniform(0, tilt_deg))
    az = rng.uniform(-math.pi, math.pi)
    d = np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), -math.cos(tilt)])  # centre -> camera
    z = -d  # optical axis
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z]) @ exp_so3([0, 0, rng.uniform(-math.pi, math.pi)])
    return make_T(R, board_T_centre + d * dist)


def simulate_board(*, setup: Setup | str = Setup.EYE_IN_HAND, seed: int | None = 0, board: str | Target = "checkerboard",
                   n_stations: int | None = None, sigma_px: float | None = None,
                   image_size: tuple[int, int] | None = None, lens: Array | None = None,
                   intrinsics: Intrinsics | None = None, write_pixel_sigma: bool = True,
                   rng: np.random.Generator | None = None,
                   target_T_cameras: Array | None = None, robot_error: RobotErrorModel | None = None
                   ) -> tuple[Dataset, BoardTruth]:
    """Simulate a board capture (free motions, lens, partial ChArUco views).

    Parameters
    ----------
    setup : eye_in_hand or eye_to_hand
    seed : int, optional
        Seed of ``numpy.random.default_rng`` (ignored where ``rng`` is given).
    board : "checkerboard", "charuco" or a Checkerboard / Charuco
        A random board of that kind, or this one.
    n_stations : int, optional
        Stations (random 8-30).
    sigma_px : float, optional
        Pixel noise, 1 sigma per coordinate (random 0.2-1 px).
    image_size : (w, h), optional
        Random from ``simulate.IMAGE_SIZES``.
    lens : array, shape (5,), optional
        plumb_bob coefficients (random, see :func:`random_lens`).
    target_T_cameras : array, shape (n, 4, 4), optional
        The cameras' poses in the target frame [m] instead of random views (degenerate captures:
        rotations about one axis, views of the centre only); each keeps the corners it sees.
    robot_error : RobotErrorModel, optional
        The robot's pose error (``robot_error.py``: smooth over poses plus independent): the
        reported ``base_T_flange[i]`` is the reached one times ``Exp(-delta_i)`` (flange tangent),
        ``delta`` drawn jointly for all stations (after everything else, so a seed's scene is
        the same with and without it); ``BoardTruth.robot_delta`` keeps it.  Not written to
        the dataset (``robot_sigma`` stays unset: the calibration estimates it).

    Returns
    -------
    (Dataset, BoardTruth)
        The dataset has the ``target`` and per-station ``corners`` (rows ``[id, u, v]``), no pixel.
    """
    setup = Setup(setup)
    rng = rng if rng is not None else np.random.default_rng(seed)
    image_size = tuple(image_size) if image_size is not None else IMAGE_SIZES[rng.integers(len(IMAGE_SIZES))]
    w, h = image_size
    target = board if not isinstance(board, str) else random_board(rng, board)
    partial = isinstance(target, Charuco)
    lens = np.asarray(lens, float) if lens is not None else random_lens(rng)
    intr = intrinsics if intrinsics is not None else _fit_lens_in_image(rng, image_size, lens)
    n = int(n_stations) if n_stations is not None else int(rng.integers(8, 31))
    sigma = float(sigma_px) if sigma_px is not None else float(rng.uniform(0.2, 1.0))
    r_lim = monotonic_radius(lens)

    if setup is Setup.EYE_IN_HAND:   # flange_T_camera a few cm off the flange; the board on a table
        t = rng.normal(size=3)
        m_T_camera = make_T(random_rotation(rng), t / np.linalg.norm(t) * rng.uniform(0.04, 0.15))
        w_T_target = make_T(random_rotation(rng), np.array([0.6, 0.0, 0.0]) + rng.uniform(-0.2, 0.2, 3))
    else:                            # base_T_camera about a metre off; the board a few cm off the flange
        t = rng.normal(size=3)
        m_T_camera = make_T(random_rotation(rng), t / np.linalg.norm(t) * rng.uniform(0.6, 1.5))
        t = rng.normal(size=3)
        w_T_target = make_T(random_rotation(rng), t / np.linalg.norm(t) * rng.uniform(0.03, 0.12))

    pts = target.all_points()
    # a checkerboard view keeps the squares round the inner corners (and a margin) in the image
    lo, hi = pts.min(axis=0) - 1.5 * target.square, pts.max(axis=0) + 1.5 * target.square
    frame = np.array([[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0], [lo[0], hi[1], 0]])
    ids_all = np.arange(target.n_points)
    centre = pts.mean(axis=0)
    size_m = float(np.ptp(pts[:, 0]) + np.ptp(pts[:, 1])) / 2
    # distance at which the board spans about half the image width
    d_fill = size_m * intr.fx / (0.5 * w)
    t_T_cams, kept = [], []
    if target_T_cameras is not None:
        for t_T_c in np.asarray(target_T_cameras, dtype=np.float64):
            c_p = (inv_T(t_T_c) @ np.c_[pts, np.ones(len(pts))].T).T[:, :3]
            t_T_cams.append(t_T_c)
            kept.append(visible(c_p, intr, lens, image_size, r_lim))
        n = len(t_T_cams)
    for _ in range(n - len(t_T_cams)):
        for attempt in range(2000):
            if partial:
                aim = centre + np.r_[rng.uniform(-0.5, 0.5, 2) * np.ptp(pts[:, :2], axis=0), 0.0]
                dist = d_fill * rng.uniform(0.5, 1.3)
            else:
                aim = centre + np.r_[rng.uniform(-0.1, 0.1, 2) * np.ptp(pts[:, :2], axis=0), 0.0]
                dist = d_fill * rng.uniform(0.8, 1.6) * (1 + attempt / 400)
            t_T_c = _look_at_board(rng, aim, dist, MAX_TILT_DEG)
            c_p = (inv_T(t_T_c) @ np.c_[pts, np.ones(len(pts))].T).T[:, :3]
            ok = visible(c_p, intr, lens, image_size, r_lim)
            if partial:
                good = ok.sum() >= MIN_CORNERS_CHARUCO
            else:
                c_f = (inv_T(t_T_c) @ np.c_[frame, np.ones(4)].T).T[:, :3]
                good = ok.all() and visible(c_f, intr, lens, image_size, r_lim).all()
            if good:
                break
        else:
            raise RuntimeError("simulate_board: no camera pose sees the board (increase the image or shrink it)")
        t_T_cams.append(t_T_c)
        kept.append(ok)
    camera_T_target = inv_T(np.stack(t_T_cams))
    w_T_c = w_T_target @ np.stack(t_T_cams)
    base_T_flange = moving_frame(setup, w_T_c @ inv_T(m_T_camera))
    stations, truth_corners = [], []
    for i in range(n):
        c_p = (camera_T_target[i] @ np.c_[pts, np.ones(len(pts))].T).T[:, :3]
        uv = project_plumb_bob(c_p, intr, lens)[kept[i]]
        ids = ids_all[kept[i]].astype(float)
        truth_corners.append(np.column_stack([ids, uv]))
        noisy = uv + rng.normal(scale=sigma, size=uv.shape)
        stations.append(Station(id=f"s{i:03d}", base_T_flange=base_T_flange[i], motion="free",
                                corners=np.column_stack([ids, noisy])))
    delta = None
    if robot_error is not None:
        S = robot_error.covariance(base_T_flange)
        # Cholesky, not an eigen-decomposition: the eigenvectors of near-equal eigenvalues (a long
        # correlation length) differ with the BLAS's threads, and the scene with them; a jitter of
        # 1e-12 of the largest variance where S is that near singular
        jitter = 0.0
        while True:
            try:
                L = np.linalg.cholesky(S + jitter * np.eye(len(S)))
                break
            except np.linalg.LinAlgError:
                jitter = max(10 * jitter, 1e-12 * float(np.max(np.diag(S))))
        delta = (L @ rng.normal(size=len(S))).reshape(n, 6)
        stations = [replace(st, base_T_flange=st.base_T_flange @ exp_se3(-delta[i])) for i, st in enumerate(stations)]
    ds = Dataset(setup=setup, image_size=(int(w), int(h)), stations=tuple(stations),
                 pixel_sigma=sigma if write_pixel_sigma else None, target=target)
    truth = BoardTruth(setup=setup, m_T_camera=m_T_camera, w_T_target=w_T_target, intrinsics=intr,
                       distortion=lens, camera_T_target=camera_T_target, corners_true=tuple(truth_corners),
                       pixel_sigma=sigma, target=target, seed=seed, robot_delta=delta)
    return ds, truth


def visible(camera_p: Array, intrinsics: Intrinsics, lens: Array, image_size: tuple[int, int],
            r_lim: float | None = None) -> NDArray[np.bool_]:
    """Which camera-frame points (n, 3) are imaged: in front, inside the lens model's monotonic
    zone and at least ``BORDER_PX`` inside the image."""
    w, h = image_size
    r_lim = monotonic_radius(lens) if r_lim is None else r_lim
    front = camera_p[:, 2] > 0.02
    z = np.where(front, camera_p[:, 2], 1.0)
    r = np.hypot(camera_p[:, 0] / z, camera_p[:, 1] / z)
    uv = project_plumb_bob(np.column_stack([camera_p[:, :2], z]), intrinsics, lens)
    inside = ((uv[:, 0] >= BORDER_PX) & (uv[:, 0] <= w - 1 - BORDER_PX)
              & (uv[:, 1] >= BORDER_PX) & (uv[:, 1] <= h - 1 - BORDER_PX))
    return front & (r < 0.95 * r_lim) & inside


def move_corners(stations: list[Station], rng: np.random.Generator, which: Any,
                 px: tuple[float, float] = (5.0, 30.0)) -> set[tuple[str, int]]:
    """Outlier corners: in each station ``stations[k]`` for ``k`` in ``which`` (in place), one
    corner drawn at random moved by ``px`` (uniform) in a random direction; returns the moved
    ``(station id, corner id)`` pairs."""
    moved = set()
    for k in which:
        c = stations[k].corners.copy()
        j = int(rng.integers(len(c)))
        ang = rng.uniform(0, 2 * np.pi)
        c[j, 1:] += rng.uniform(*px) * np.array([np.cos(ang), np.sin(ang)])
        stations[k] = replace(stations[k], corners=c)
        moved.add((stations[k].id, int(c[j, 0])))
    return moved


def random_board_scene(rng: np.random.Generator, **overrides: Any) -> tuple[Dataset, BoardTruth]:
    """A board scene with everything random (the vs_opencv benchmark's distribution): either
    setup, checkerboard or ChArUco, 8-30 stations, 0.2-1 px."""
    kw: dict[str, Any] = dict(setup=Setup.EYE_IN_HAND if rng.random() < 0.5 else Setup.EYE_TO_HAND,
                              board="checkerboard" if rng.random() < 0.5 else "charuco")
    kw.update(overrides)
    return simulate_board(rng=rng, seed=None, **kw)


def write_board_simulation(out_dir: str | os.PathLike, ds: Dataset, truth: BoardTruth, *,
                           images: bool = False, blur_sigma_px: float = 0.7, noise_sigma: float = 2.0,
                           rng: np.random.Generator | None = None) -> tuple[Path, Path]:
    """Write ``DIR/dataset.yaml`` and ``DIR/truth.yaml``; with ``images``, render every station's
    board image (``vision/render_board.py``) into ``DIR/images``: the dataset then gives images,
    not corners, as a capture script would write it."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ds_path, truth_path = out / "dataset.yaml", out / "truth.yaml"
    if images:
        from ..vision.render_board import render_board, write_image  # OpenCV lives there

        rng = rng if rng is not None else np.random.default_rng(truth.seed)
        (out / "images").mkdir(exist_ok=True)
        stations = []
        for st, T in zip(ds.stations, truth.camera_T_target):
            img = render_board(truth.target, camera_T_target=T, intrinsics=truth.intrinsics,
                               distortion=truth.distortion, image_size=ds.image_size,
                               blur_sigma_px=blur_sigma_px, noise_sigma=noise_sigma, rng=rng)
            name = f"images/{st.id}.png"
            write_image(out / name, img)
            stations.append(replace(st, corners=None, image=name))
        ds = replace(ds, stations=tuple(stations))
    save_dataset(replace(ds, path=ds_path), ds_path)
    files.write_document(truth.to_document([s.id for s in ds.stations]), truth_path)
    return ds_path, truth_path


__all__ = ["BoardTruth", "simulate_board", "random_board_scene", "write_board_simulation",
           "project_plumb_bob", "monotonic_radius", "random_lens", "random_board", "random_smooth_robot_error",
           "visible"]
