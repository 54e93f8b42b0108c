"""The board yardstick (benchmarks/board_yardstick.py, numpy only, no estimator code): its
plumb_bob is OpenCV's, its bound agrees with the board graph's own linearisation
(board_calibrate.bound_at) where both are right, and its noise fit recovers a known simulated
station-level component."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import board_yardstick as by  # noqa: E402

from fg_handeye.solve.board_calibrate import bound_at
from fg_handeye.sim.board import simulate_board
from fg_handeye.core.target import Checkerboard

#: bound_at's layout [hand-eye 6, fx fy skew cx cy k1 k2 p1 p2, board 6] inside the yardstick's 22
_GRAPH_IN_YARDSTICK = np.r_[0:15, 16:22]


def _inputs(ds):
    used = [s for s in ds.stations if s.corners is not None and len(s.corners) >= 4]
    return (np.stack([s.base_T_flange for s in used]),
            [ds.target.points_target(s.corners[:, 0].astype(int)) for s in used])


def test_the_plumb_bob_is_opencvs():
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(3)
    p = np.c_[rng.uniform(-0.4, 0.4, (50, 2)), rng.uniform(0.8, 1.5, 50)]
    K5 = np.array([900.0, 880.0, 0.0, 320.0, 250.0])
    lens = np.array([-0.3, 0.12, 8e-4, -6e-4, 0.02])
    want, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3),
                                np.array([[K5[0], 0, K5[3]], [0, K5[1], K5[4]], [0, 0, 1]]), lens)
    got = by.project(p, np.r_[K5, lens])
    assert np.max(np.abs(got - want[:, 0])) < 1e-9


@pytest.mark.parametrize("setup,robot", [("eye_in_hand", False), ("eye_to_hand", False), ("eye_to_hand", True)])
def test_the_yardstick_agrees_with_the_graph(setup, robot):
    """Two independent routes to one bound (tiny scenes: 8 stations, a 4 x 3 board): the graph's
    board is exactly rigid (one factor per station), and the two agree to ~1e-6 of a variance."""
    rot_tra = (np.radians(0.03), 2e-4)
    worst = 0.0
    for seed in range(2):
        ds, truth = simulate_board(setup=setup, seed=seed, board=Checkerboard(cols=4, rows=3, square=0.04),
                                   n_stations=8)
        crb_graph = bound_at(ds, truth.m_T_camera, truth.intrinsics.vector(), truth.distortion, truth.w_T_target,
                             truth.pixel_sigma, robot=rot_tra if robot else None)
        bTf, pts = _inputs(ds)
        own = by.bound(setup, bTf, pts, truth.m_T_camera, truth.w_T_target, truth.intrinsics.vector(),
                       truth.distortion, truth.pixel_sigma, robot_cov=by.diagonal_cov(*rot_tra) if robot else None)
        own = own[np.ix_(_GRAPH_IN_YARDSTICK, _GRAPH_IN_YARDSTICK)]
        keep = np.delete(np.arange(21), 8)             # skew: held (the graph by a 1e-8 prior)
        a, b = crb_graph[np.ix_(keep, keep)], own[np.ix_(keep, keep)]
        d = np.sqrt(np.diag(a))
        worst = max(worst, float(np.max(np.abs(a - b) / np.outer(d, d))))
        assert np.all(own[8] == 0.0)
    assert worst < 1e-5, worst


def _station_geometry(seed: int, n: int):
    """True camera_T_target, board points and camera of a simulated scene (the noise is drawn here)."""
    ds, truth = simulate_board(setup="eye_in_hand", seed=seed, board="checkerboard", n_stations=n)
    camera = np.r_[truth.intrinsics.vector(), truth.distortion]
    pts = truth.target.all_points()
    geo = []
    for T, c in zip(truth.camera_T_target, truth.corners_true):
        P = pts[c[:, 0].astype(int)]
        geo.append((by.camera_jacobian(T, P, camera), c[:, 1:]))
    return geo, ds.image_size


@pytest.mark.parametrize("seed", range(2))
def test_the_fit_recovers_a_station_component(seed):
    """e_i = B_i delta_i + n_i with known rotation / translation variances (camera frame) and iid
    pixel noise: the ML fit finds all three (60 images: std-devs within 35 %, the pixel sigma within
    5 %), and the structure check sees the component under iid noise and none left under the fit."""
    rng = np.random.default_rng(100 + seed)
    geo, size = _station_geometry(seed, 60)
    sigma, rot, tra = 0.05, 1e-4, 2e-4         # 0.05 px; each part moves the corners by ~0.1-0.3 px
    errs, uvs, Bs = [], [], []
    for B, uv in geo:
        delta = np.r_[rng.normal(scale=rot, size=3), rng.normal(scale=tra, size=3)]
        errs.append((B @ delta).reshape(-1, 2) + rng.normal(scale=sigma, size=uv.shape))
        uvs.append(uv)
        Bs.append(B)
    fit = by.fit_station_noise(errs, Bs)
    assert abs(fit.sigma_px[0] / sigma - 1) < 0.05, fit.sigma_px[0]
    assert abs(fit.rotation_rad / rot - 1) < 0.35, fit.rotation_rad
    assert abs(fit.translation_m / tra - 1) < 0.35, fit.translation_m
    assert fit.loglik - fit.loglik_iid > 100
    left_iid = by.structure_check(errs, uvs, Bs, fit.sigma_iid_px, None, size)
    left_fit = by.structure_check(errs, uvs, Bs, fit.sigma_px, fit.cov, size)
    assert left_iid["affine"] > 3.0, left_iid
    assert all(0.6 < v < 1.4 for v in left_fit.values()), left_fit


def test_the_fit_finds_no_component_where_there_is_none():
    """Pure iid noise: the fitted station component moves the corners by a small share of sigma."""
    rng = np.random.default_rng(7)
    geo, _ = _station_geometry(5, 30)
    errs = [rng.normal(scale=0.05, size=uv.shape) for _, uv in geo]
    Bs = [B for B, _ in geo]
    fit = by.fit_station_noise(errs, Bs, max_iter=3000)
    station_var = np.mean([np.trace(B @ fit.cov @ B.T) / len(B) for B in Bs])
    assert station_var < 0.05 * fit.sigma_px[0] ** 2, station_var / fit.sigma_px[0] ** 2
    assert abs(fit.sigma_px[0] / 0.05 - 1) < 0.05


def test_the_fit_recovers_each_images_sigma():
    """iid noise whose sigma differs per image (0.02-0.1 px) plus a station component: the per-image
    fit finds each image's sigma (to 1/sqrt(2M) statistically) and the component; one pooled sigma
    fits worse by far."""
    rng = np.random.default_rng(11)
    geo, _ = _station_geometry(6, 40)
    sig = rng.uniform(0.02, 0.1, len(geo))
    errs, Bs = [], []
    for (B, uv), s in zip(geo, sig):
        delta = np.r_[rng.normal(scale=1e-4, size=3), rng.normal(scale=2e-4, size=3)]
        errs.append((B @ delta).reshape(-1, 2) + rng.normal(scale=s, size=uv.shape))
        Bs.append(B)
    fit = by.fit_station_noise(errs, Bs, per_image_sigma=True)
    pooled = by.fit_station_noise(errs, Bs)
    m = np.array([e.size for e in errs])
    z = (fit.sigma_px / sig - 1) * np.sqrt(2 * m)          # each about N(0, 1)
    assert np.sqrt(np.mean(z ** 2)) < 1.5, z
    assert fit.loglik - pooled.loglik > 50
    assert abs(fit.rotation_rad / 1e-4 - 1) < 0.35 and abs(fit.translation_m / 2e-4 - 1) < 0.35
