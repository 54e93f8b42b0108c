"""The batched factors of the graph (solve/graph.py): the Cauchy rows are GTSAM's Cauchy loss with
their exact Jacobians, and a large capture's one factor for every station gives the fit and the
covariance of the per-station C++ factors."""

from __future__ import annotations

import numpy as np
import pytest

from fg_handeye.core.camera import make_lens
from fg_handeye.core.projection import PINHOLE, camera_model
from fg_handeye.io.dataset import moving_frame
from fg_handeye.sim.point import simulate
from fg_handeye.solve import graph
from fg_handeye.solve.graph import Estimate, Params, Problem, cauchy_rows, refine


def test_cauchy_rows_are_gtsams_cauchy_loss():
    """The rows give the Cauchy loss as the graph's error, and the reweighted rows and Jacobians of
    GTSAM's robust noise model for its linearisation (measured on GTSAM's own factor)."""
    rng = np.random.default_rng(0)
    k = 3.0
    e = rng.normal(size=(40, 2)) * np.r_[np.full(20, 0.3), np.full(20, 8.0)][:, None]
    e[0] = 0.0                                        # the series at r = 0
    e[1] = [1e-6, 0.0]
    rows, _ = cauchy_rows(e, None, k)
    rho = 0.5 * k**2 * np.log1p(np.sum(e**2, axis=1) / k**2)
    np.testing.assert_allclose(0.5 * np.sum(rows**2, axis=1), rho, rtol=1e-12, atol=1e-300)
    A = rng.normal(size=(40, 2, 3))
    b, (Aw,) = cauchy_rows(e, [A], k)
    w = 1.0 / (1.0 + np.sum(e**2, axis=1) / k**2)     # Cauchy's weight
    np.testing.assert_allclose(b, np.sqrt(w)[:, None] * e, rtol=1e-14)
    np.testing.assert_allclose(Aw, np.sqrt(w)[:, None, None] * A, rtol=1e-14)
    same, (A2,) = cauchy_rows(e, [A], None)
    assert same is e and A2 is A


def _problem(lensy: bool, robust_k: float | None, n: int = 160):
    kw = dict(lens=make_lens("plumb_bob", [-0.2, 0.05, 1e-4, -1e-4])) if lensy else {}
    ds, truth = simulate(seed=1, n_translations=n // 2, n_rotations=n - n // 2, sigma_px=0.5,
                         outlier_fraction=0.1 if robust_k else 0.0, **kw)
    model = camera_model("plumb_bob") if lensy else PINHOLE
    prob = Problem(w_T_m=moving_frame(ds.setup, ds.base_T_flange()), uv_px=ds.uv_px(), pixel_sigma=0.5,
                   camera_model=model, robust_k=robust_k)
    K = model.vector(truth.intrinsics.vector(), truth.lens if lensy else None) * (1 + 1e-3)
    return prob, Estimate(m_T_c=truth.m_T_camera, K=K, w_p=truth.w_p_point)


@pytest.mark.parametrize("lensy,robust_k", [(False, None), (True, None), (False, 3.0)])
def test_one_factor_for_every_station_gives_the_per_station_fit(lensy, robust_k, monkeypatch):
    prob, start = _problem(lensy, robust_k)
    params = Params()
    monkeypatch.setattr(graph, "BATCH_STATIONS", 10**9)
    each = refine(prob, start, params)
    monkeypatch.setattr(graph, "BATCH_STATIONS", 0)
    one = refine(prob, start, params)
    d = np.sqrt(np.diag(each.covariance))
    a = np.r_[each.estimate.K, each.estimate.w_p]
    b = np.r_[one.estimate.K, one.estimate.w_p]
    # the same optimum to the optimiser's tolerance (measured up to 1e-6 of a sigma; a wrong
    # Jacobian or loss moves it by a good part of one), the same graph error and covariance
    assert np.max(np.abs(a - b) / d[6:]) < 1e-5
    assert np.max(np.abs(each.estimate.m_T_c - one.estimate.m_T_c)) < 1e-5 * d[:6].min()
    assert abs(each.error - one.error) < 1e-8 * max(each.error, 1.0)
    assert np.max(np.abs(each.covariance - one.covariance) / np.outer(d, d)) < 1e-6
    assert one.estimate.w_T_m is None
