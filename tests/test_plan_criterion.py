"""The plan's design criteria (issue 12): minimax (the default), distance and balanced.

The balanced criterion scores each hand-eye block relative to the typical capture of the pool
(``design.balanced_weights``); the minimax one weighs the rotation so that both blocks improve
alike.  Checked: the typical capture's score, that balancing moves the plan along the trade-off
(translation better, rotation worse than the distance criterion), that the minimax plan is even
where the others are not, that every criterion keeps every constraint and beats random
captures, and the CLI and the errors."""

from __future__ import annotations

import numpy as np
import pytest

from fg_handeye import cli
from fg_handeye import plan as P
from fg_handeye.solve.closed_form import MIN_ROTATIONS, MIN_TRANSLATIONS
from fg_handeye.errors import InvalidInputError

from test_plan import _check_static, _independent_check, _write_request, request, run

#: the scenes of these tests (seed, setup): measured below for the distance, balanced and
#: minimax plans at N = 20
SCENES = [(3, "eye_in_hand"), (6, "eye_to_hand")]


def _pool_information(req: P.PlanRequest, seed: int) -> tuple[P.Pool, P.Guess, np.ndarray]:
    guess, pool = P.request_pool(req, seed=seed)
    A = P.station_information(req.setup, pool.base_T_flange, guess, req.pixel_sigma, None)
    return pool, guess, A


def _imbalance(w1: np.ndarray, C: np.ndarray) -> float:
    """log of the rotation's relative variance over the translation's (0: even)."""
    return float(np.log(w1[0] * np.trace(C[:3, :3]) / (w1[3] * np.trace(C[3:6, 3:6]))))


@pytest.mark.parametrize("rotation_weight", [1.0, 2.5])
def test_the_typical_capture_scores_one_plus_the_rotation_weight(rotation_weight):
    req = request(3, "eye_in_hand")
    pool, _, A = _pool_information(req, 3)
    n = 20
    w = P.balanced_weights(A, n, np.zeros((14, 14)), rotation_weight=rotation_weight)
    infos = np.einsum("nji,njk->nik", A, A)
    typical = infos[0] + (n - 1) * infos[1:].mean(axis=0)
    C = np.linalg.inv(typical)
    assert np.all(w[6:] == 0) and np.all(w[:6] > 0)
    np.testing.assert_allclose(w @ np.diag(C), 1 + rotation_weight, rtol=1e-10)
    # four times the information: half the 1-sigma in both blocks, a quarter of the score
    np.testing.assert_allclose(w @ np.diag(np.linalg.inv(4 * typical)), (1 + rotation_weight) / 4, rtol=1e-10)
    # existing information counts in the typical capture (plan --add)
    w_more = P.balanced_weights(A, n, np.zeros((14, 14)), existing=typical, rotation_weight=rotation_weight)
    np.testing.assert_allclose(w_more[:6], 2 * w[:6], rtol=1e-10)


def _random_medians(req: P.PlanRequest, pool: P.Pool, A: np.ndarray, k: int = 15) -> np.ndarray:
    """Median total 1-sigma (rotation deg, translation mm) of ``k`` random captures of the request's
    size from the pool, with what the closed form needs (benchmarks/plan.py's baseline)."""
    infos = np.einsum("nji,njk->nik", A, A)
    rng = np.random.default_rng(7)
    out = []
    while len(out) < k:
        idx = np.r_[0, 1 + rng.choice(len(A) - 1, req.stations - 1, replace=False)]
        n_t = int(pool.is_translation[idx[1:]].sum())
        if n_t < MIN_TRANSLATIONS or req.stations - 1 - n_t < MIN_ROTATIONS:
            continue
        C = np.linalg.inv(infos[idx].sum(axis=0))
        out.append([np.degrees(np.sqrt(np.trace(C[:3, :3]))), 1e3 * np.sqrt(np.trace(C[3:6, 3:6]))])
    return np.median(out, axis=0)


@pytest.mark.parametrize("seed,setup", SCENES)
def test_balancing_trades_rotation_for_translation_and_minimax_evens_them(seed, setup):
    req = request(seed, setup)
    pool, _, A = _pool_information(req, seed)
    w1 = P.balanced_weights(A, req.stations, np.zeros((14, 14)))
    plans = {c: P.plan(req, seed=seed, criterion=c) for c in P.CRITERIA}
    sig = {c: np.array([p.prediction.sigma_rotation_deg(), p.prediction.sigma_translation_mm()])
           for c, p in plans.items()}
    # the balanced plan: a smaller translation and a larger rotation 1-sigma than the distance
    # criterion's (measured x 0.90 / x 1.10 and x 0.84 / x 1.12 on these scenes)
    assert sig["balanced"][1] < 0.95 * sig["distance"][1]
    assert sig["balanced"][0] > 1.03 * sig["distance"][0]
    # the minimax plan lies between them, and is the most even of the three (measured |log| of
    # the relative variances' quotient 0.03 and 0.002; distance -0.03 and -0.20, balanced 0.39 and 0.38)
    imb = {c: _imbalance(w1, p.prediction.covariance) for c, p in plans.items()}
    assert abs(imb["minimax"]) < 0.1
    assert abs(imb["minimax"]) < abs(imb["balanced"]) - 0.2
    for k in (0, 1):
        lo, hi = sorted([sig["distance"][k], sig["balanced"][k]])
        assert lo * 0.98 <= sig["minimax"][k] <= hi * 1.02
    # every criterion keeps what the plan must hold, and beats random captures from the same pool
    # in both blocks (ratios measured 2.40-3.23 at N = 20)
    rand = _random_medians(req, pool, A)
    for c, p in plans.items():
        _check_static(req, p)
        rng = np.random.default_rng(seed)
        for _ in range(5):
            _independent_check(req, p.dataset.base_T_flange(), P.perturbed_truth(req, rng))
        assert np.all(rand / sig[c] > 2.2), (c, rand / sig[c])


def test_minimax_adds_stations_to_a_capture():
    """plan --add with the minimax criterion: the whole capture's prediction improves in both
    blocks, and the typical capture includes the stations already made."""
    req = request(6, "eye_to_hand")
    base = P.plan(req, seed=6)
    truth = P.perturbed_truth(req, np.random.default_rng(1), P.Roughness(rotation_rad=0.01, translation_m=0.002,
                                                                          focal=0.01))
    ds = P.observe_plan(base.dataset, truth, np.random.default_rng(2), pixel_sigma=req.pixel_sigma)
    from fg_handeye.solve.pipeline import calibrate

    cal = calibrate(ds)
    more = P.plan_additions(ds, cal, 6, request=req, criterion="minimax")
    b, a = more.before, more.prediction
    assert a.sigma_rotation_deg() < 0.95 * b.sigma_rotation_deg()
    assert a.sigma_translation_mm() < 0.95 * b.sigma_translation_mm()


def test_a_criterion_that_does_not_exist_is_refused(tmp_path, capsys):
    req = request(3, "eye_in_hand", stations=12)
    with pytest.raises(InvalidInputError, match="criterion"):
        P.plan(req, criterion="d-optimal")
    with pytest.raises(InvalidInputError, match="rotation_weight"):
        P.plan(req, criterion="balanced", rotation_weight=0.0)
    src = _write_request(tmp_path, P.request_to_document(req))
    code, _, err = run(capsys, "plan", src, "-o", tmp_path / "p.yaml", "--criterion", "d-optimal")
    assert code == 2 and "--criterion" in err
    # the CLI offers exactly the planner's criteria
    action = next(a for a in cli.build_parser()._subparsers._group_actions[0].choices["plan"]._actions
                  if a.dest == "criterion")
    import inspect

    assert tuple(action.choices) == P.CRITERIA and action.default == "minimax"
    assert inspect.signature(P.plan).parameters["criterion"].default == action.default
    assert inspect.signature(P.plan_additions).parameters["criterion"].default == action.default


def test_plan_cli_with_the_minimax_criterion(tmp_path, capsys):
    req = request(3, "eye_in_hand", stations=14)
    src = _write_request(tmp_path, P.request_to_document(req))
    code, out, err = run(capsys, "plan", src, "-o", tmp_path / "p.yaml", "--criterion", "minimax")
    assert code == 0, err
    from fg_handeye.io.dataset import load_dataset

    np.testing.assert_allclose(load_dataset(tmp_path / "p.yaml").base_T_flange(),
                               P.plan(req, criterion="minimax").dataset.base_T_flange(), atol=1e-9)
