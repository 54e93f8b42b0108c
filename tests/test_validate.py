"""fg-handeye validate: held-out stations against the error bars, without ground truth."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fg_handeye import cli
from fg_handeye.io.dataset import save_dataset
from fg_handeye.sim.point import simulate
from fg_handeye.sim.board import simulate_board
from fg_handeye.solve.options import Options
from fg_handeye.solve.validate import validate


def test_honest_error_bars_give_a_consistency_near_one():
    """Four simulated captures (25 stations each, 200 dof in all): the pooled figure is within its
    3-sigma range; a stated pixel_sigma 3x too large (kept: the larger) makes it fall below."""
    held = []
    for seed in range(4):
        ds, _ = simulate(seed=seed, n_translations=12, n_rotations=12, sigma_px=0.5)
        held += list(validate(ds).stations)
    d = sum(h.statistic for h in held) / sum(h.dof for h in held)
    assert 1 - 3 * np.sqrt(2 / 200) < d < 1 + 3 * np.sqrt(2 / 200), d
    ds, _ = simulate(seed=0, n_translations=12, n_rotations=12, sigma_px=0.5)
    v = validate(replace(ds, pixel_sigma=1.5))
    assert v.consistency < v.expected_range[0]
    assert "conservative" in v.summary()


def test_a_board_capture_validates(tmp_path, capsys):
    ds, _ = simulate_board(seed=2, n_stations=10, sigma_px=0.5)
    p = tmp_path / "b.yaml"
    save_dataset(ds, p)
    assert cli.main(["validate", str(p), "--folds", "5"]) == 0
    out = capsys.readouterr().out
    assert "consistency" in out and "held out" in out
    v = validate(ds, folds=5)
    lo, hi = v.expected_range
    assert lo < v.consistency < hi, v.consistency
    assert cli.main(["validate", str(p), "--folds", "1"]) == 2


@pytest.mark.parametrize("mode", ["none", pytest.param("auto", marks=pytest.mark.xfail(
    strict=True, reason="issue 20: under the default's nuisance lens the figure is 1.64, above its range 1.61"))])
def test_an_outlier_station_is_not_held_out(mode):
    """A gross outlier (25 px) among 25 stations: the calibrations reject it, and so must the
    consistency figure (held out, it gave a figure hundreds of times its range)."""
    ds, _ = simulate(seed=5, n_translations=12, n_rotations=12, sigma_px=0.5)
    st = list(ds.stations)
    st[17] = replace(st[17], uv_px=st[17].uv_px + np.array([25.0, 0.0]))
    v = validate(replace(ds, stations=tuple(st)), Options(distortion=mode))
    assert any(s.startswith(st[17].id + " (an outlier") for s in v.skipped)
    assert st[17].id not in {h.station for h in v.stations} and len(v.stations) == len(st) - 1
    lo, hi = v.expected_range
    assert lo < v.consistency < hi, v.consistency
