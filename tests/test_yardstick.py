"""The benchmarks' yardstick (benchmarks/yardstick.py, numpy only, no estimator code) agrees with
the factor graph's own linearisation (graph.covariance_at) on random scenes, with and without
priors: two independent routes to the same Cramer-Rao bound."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import yardstick  # noqa: E402

from fg_handeye.solve.point_capture import robot_covariance
from fg_handeye.io.dataset import RobotSigma, moving_frame
from fg_handeye.solve.graph import Estimate, Problem, covariance_at
from fg_handeye.sim.point import random_scene


def _relative_difference(A, B, free):
    """max |A - B| / sqrt(diag(B) diag(B)^T) over the free parameters."""
    idx = np.flatnonzero(free)
    a, b = A[np.ix_(idx, idx)], B[np.ix_(idx, idx)]
    d = np.sqrt(np.diag(b))
    return float(np.max(np.abs(a - b) / np.outer(d, d)))


@pytest.mark.parametrize("case", ["plain", "camera_prior", "camera_fixed", "robot", "robot_and_prior"])
def test_the_yardstick_agrees_with_the_graph(case):
    rng = np.random.default_rng({"plain": 1, "camera_prior": 2, "camera_fixed": 3, "robot": 4,
                                 "robot_and_prior": 5}[case])
    worst = 0.0
    for _ in range(4):
        rs = RobotSigma(rotation_rad=np.radians(rng.uniform(0.01, 0.05)), translation_m=rng.uniform(1e-4, 5e-4))
        ds, truth = random_scene(rng, robot_sigma=rs if case.startswith("robot") else None)
        bTf = ds.base_T_flange()
        K = truth.intrinsics.vector()
        cam_sigma = None
        kw = {}
        if case in ("camera_prior", "robot_and_prior"):
            cam_sigma = np.array([5.0, 5.0, 0.5, 3.0, 3.0]) * rng.uniform(0.2, 2.0)
            kw = dict(camera_prior=K, camera_prior_sigma=cam_sigma)
        elif case == "camera_fixed":
            cam_sigma = "fixed"
            kw = dict(camera_prior=K)
        cov_w_T_m = robot_covariance(replace(ds, robot_sigma=rs), bTf) if case.startswith("robot") else None
        prob = Problem(w_T_m=moving_frame(ds.setup, bTf), uv_px=ds.uv_px(), pixel_sigma=truth.pixel_sigma,
                       cov_w_T_m=cov_w_T_m, **kw)
        graph_crb = covariance_at(prob, Estimate(m_T_c=truth.m_T_camera, K=K, w_p=truth.w_p_point))
        own = yardstick.bound(ds.setup.value, bTf, truth.m_T_camera, K, truth.w_p_point, truth.pixel_sigma,
                              camera_sigma=cam_sigma,
                              robot_sigma=(rs.rotation_rad, rs.translation_m) if case.startswith("robot") else None)
        free = np.ones(14, dtype=bool)
        if case == "camera_fixed":
            free[6:11] = False
            assert np.all(np.abs(graph_crb[6:11, 6:11]) < 1e-12)   # held by a 1e-8 prior
        worst = max(worst, _relative_difference(graph_crb, own, free))
    assert worst < 1e-4, worst


def test_the_yardstick_sees_a_wrong_model():
    """It can fail: a bound for the other setup, or without the robot noise, differs by far more."""
    rng = np.random.default_rng(7)
    rs = RobotSigma(rotation_rad=np.radians(0.03), translation_m=3e-4)
    ds, truth = random_scene(rng, robot_sigma=rs)
    bTf = ds.base_T_flange()
    K = truth.intrinsics.vector()
    prob = Problem(w_T_m=moving_frame(ds.setup, bTf), uv_px=ds.uv_px(), pixel_sigma=truth.pixel_sigma,
                   cov_w_T_m=robot_covariance(ds, bTf))
    graph_crb = covariance_at(prob, Estimate(m_T_c=truth.m_T_camera, K=K, w_p=truth.w_p_point))
    without_robot = yardstick.bound(ds.setup.value, bTf, truth.m_T_camera, K, truth.w_p_point, truth.pixel_sigma)
    assert _relative_difference(graph_crb, without_robot, np.ones(14, bool)) > 1e-2


@pytest.mark.parametrize("case", ["lens_estimated", "lens_fixed_k3"])
def test_the_yardstick_agrees_with_the_graph_through_a_lens(case):
    """Through a lens: Cal3DS2 with k1 k2 p1 p2 estimated, and the custom factor (plumb_bob with
    k3, held fixed, intrinsics from a prior): the yardstick's own plumb_bob against the graph."""
    from fg_handeye.core.camera import make_lens
    from fg_handeye.core.projection import camera_model
    from fg_handeye.sim.point import random_lens

    rng = np.random.default_rng(11 if case == "lens_estimated" else 12)
    worst = 0.0
    for _ in range(3):
        lens = random_lens(rng, k3=case == "lens_fixed_k3")
        ds, truth = random_scene(rng, lens=lens)
        bTf = ds.base_T_flange()
        K = truth.intrinsics.vector()
        model = camera_model("plumb_bob", k3=case == "lens_fixed_k3")
        cal = model.vector(K, lens)
        if case == "lens_estimated":
            sig = np.r_[[np.inf] * 5, [np.inf] * 4]
            free5 = np.array([True, True, True, True, False])
            cam_sigma = None
        else:
            cam_sigma = np.array([5.0, 5.0, 0.5, 3.0, 3.0])
            sig = np.r_[cam_sigma, [0.0] * 5]
            free5 = None
        prob = Problem(w_T_m=moving_frame(ds.setup, bTf), uv_px=ds.uv_px(), pixel_sigma=truth.pixel_sigma,
                       camera_model=model, camera_prior=cal, camera_prior_sigma=sig)
        g = covariance_at(prob, Estimate(m_T_c=truth.m_T_camera, K=cal, w_p=truth.w_p_point))
        own = yardstick.bound(ds.setup.value, bTf, truth.m_T_camera, K, truth.w_p_point, truth.pixel_sigma,
                              camera_sigma=cam_sigma, lens=lens.coefficients, lens_free=free5)
        lay = model.layout
        if case == "lens_estimated":
            keep = np.arange(lay.size)                      # same order, same size
        else:                                               # the graph carries the held lens too
            keep = np.r_[lay.indices("hand_eye"), lay.indices("intrinsics"), lay.indices("point")]
        worst = max(worst, _relative_difference(g[np.ix_(keep, keep)], own, np.ones(len(keep), bool)))
    assert worst < 1e-4, worst
