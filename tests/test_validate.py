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


def test_validate_shows_the_prediction_with_and_without_the_robot_error_model(tmp_path, capsys):
    """A board with a smooth robot error (0.3 deg / 1.5 mm, correlated over 0.7 m and 65 deg), 4
    folds of 5: validate's summary gives the RMS and consistency with the model (at the kriged
    pose) and without it (the result's hand-eye at the reported pose), the model's under 0.7x the
    other; its output is one progress line on stderr (not a terminal) and the summary, the
    calibrations' log lines counted in one line."""
    import math
    import re

    from fg_handeye.core.robot_error import RobotErrorModel

    model = RobotErrorModel(white_rot=math.radians(0.01), white_tra=0.05e-3, smooth_rot=math.radians(0.3),
                            smooth_tra=1.5e-3, length_m=0.7, length_rad=math.radians(65))
    ds, _ = simulate_board(seed=5, n_stations=20, sigma_px=0.3, robot_error=model)
    p = tmp_path / "b.yaml"
    save_dataset(replace(ds, pixel_sigma=None), p)
    assert cli.main(["validate", str(p), "--folds", "4"]) == 0
    out, err = capsys.readouterr()
    assert err.strip().splitlines() == ["validate: 1 of 5 calibrations (all stations, then each fold)"], err
    m = re.search(r"with the robot-error model \(kriged to the held-out pose; (\d+) of 20 stations' folds had one\): "
                  r"RMS ([\d.]+) px, consistency ([\d.]+); without it \(the result's hand-eye at the reported pose\): "
                  r"RMS ([\d.]+) px, consistency ([\d.]+)", out)
    assert m is not None, out
    assert int(m.group(1)) == 20 and float(m.group(2)) < 0.7 * float(m.group(4)), out
    logged = re.search(r"the calibrations logged (\d+) message\(s\), (\d+) distinct, not shown", out)
    assert logged is not None and int(logged.group(1)) > 5, out
    assert len(out.strip().splitlines()) == 5, out


def test_the_folds_in_two_processes_give_what_they_give_here(monkeypatch):
    """Where the calibration on every station is slow enough, the folds run in Options.workers
    processes: the same held-out figures, skipped stations and collected log as one after another."""
    from fg_handeye.solve import validate as V

    ds, _ = simulate_board(seed=3, n_stations=9, sigma_px=0.5)
    monkeypatch.setattr(V, "PARALLEL_MIN_S", float("inf"))
    here = validate(ds, Options(workers=2))
    monkeypatch.setattr(V, "PARALLEL_MIN_S", 0.0)
    calls = []
    two = validate(ds, Options(workers=2), progress=lambda done, total: calls.append((done, total)))
    assert [h.station for h in two.stations] == [h.station for h in here.stations] and len(here.stations) >= 8
    np.testing.assert_allclose([h.statistic for h in two.stations], [h.statistic for h in here.stations],
                               rtol=1e-9)
    assert two.skipped == here.skipped and dict(two.logged) == dict(here.logged)
    assert calls == [(n, len(here.stations) + len(here.skipped) + 1) for n in range(1, len(calls) + 1)]
