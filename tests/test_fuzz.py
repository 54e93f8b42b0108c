"""Hostile files: every reader rejects them with InvalidInputError, never another exception."""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fg_handeye import cli
from fg_handeye.io.dataset import load_dataset
from fg_handeye.errors import HandEyeError, InvalidInputError
from fg_handeye.io.files import read_document
from fg_handeye.io.result import load_result

from fuzzing import dump, mutate_document, mutate_text

ROOT = Path(__file__).resolve().parents[1]
DATASET = ROOT / "data/eye_in_hand/dataset.yaml"


@pytest.fixture(scope="module")
def result_text(tmp_path_factory):
    out = tmp_path_factory.mktemp("r") / "r.yaml"
    assert cli.main(["calibrate", str(DATASET), "-o", str(out)]) == 0
    return out.read_text()


def _try(loader, path):
    try:
        loader(path)
    except InvalidInputError as e:
        assert "\n" not in str(e) and str(path) in str(e)


SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), json_format=st.booleans(), n=st.integers(1, 6))
def test_mutated_datasets(tmp_path_factory, seed, json_format, n):
    rng = random.Random(seed)
    doc = read_document(DATASET)
    p = tmp_path_factory.mktemp("f") / ("d.json" if json_format else "d.yaml")
    p.write_text(dump(mutate_document(doc, rng, n), json_format))
    _try(load_dataset, p)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1))
def test_damaged_dataset_text(tmp_path_factory, seed):
    rng = random.Random(seed)
    p = tmp_path_factory.mktemp("f") / rng.choice(["d.json", "d.yaml"])
    p.write_text(mutate_text(DATASET.read_text(), rng))
    _try(load_dataset, p)


@SETTINGS
@given(data=st.binary(max_size=2000))
def test_random_bytes(tmp_path_factory, data):
    for name in ("d.yaml", "d.json"):
        p = tmp_path_factory.mktemp("f") / name
        p.write_bytes(data)
        _try(load_dataset, p)
        _try(load_result, p)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), text=st.booleans())
def test_mutated_results(tmp_path_factory, result_text, seed, n, text):
    import yaml
    rng = random.Random(seed)
    p = tmp_path_factory.mktemp("f") / "r.yaml"
    p.write_text(mutate_text(result_text, rng) if text else dump(mutate_document(yaml.safe_load(result_text), rng, n), False))
    _try(load_result, p)


@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
@given(seed=st.integers(0, 2**32 - 1))
def test_cli_never_tracebacks_on_mutated_datasets(tmp_path_factory, capsys, seed):
    """Through the whole pipeline: exit 0, 2 or 3 and one line on stderr, whatever the file."""
    rng = random.Random(seed)
    doc = read_document(DATASET)
    d = tmp_path_factory.mktemp("f")
    p = d / "d.yaml"
    p.write_text(dump(mutate_document(doc, rng, 2), False))
    code = cli.main(["calibrate", str(p), "-o", str(d / "r.yaml")])
    err = capsys.readouterr().err
    assert code in (0, 2, 3), err
    if code:
        assert not (d / "r.yaml").exists()
        assert err.strip().splitlines()[-1].startswith("fg-handeye: error:")
