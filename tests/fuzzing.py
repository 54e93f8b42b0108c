"""Mutators shared by tests/test_fuzz.py and benchmarks/fuzz.py: hostile variants of valid files."""

from __future__ import annotations

import copy
import json
import math
import random
from typing import Any

import yaml

HOSTILE_VALUES: list[Any] = [None, True, False, 0, -1, 1e308, -1e308, float("nan"), float("inf"), "", "x",
                             "1.5", [], [1], [1, 2, 3, 4, 5], {}, {"a": 1}, 2**70, -(2**70), 0.5, [[1]],
                             [None, None], ["a", "b"], [float("nan")] * 4, "DICT_4X4_50", "eye_in_hand"]


def _paths(obj: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, prefix + (i,))
    return out


def _get(obj: Any, path: tuple) -> Any:
    for p in path:
        obj = obj[p]
    return obj


def mutate_document(doc: Any, rng: random.Random, n_mutations: int = 3) -> Any:
    """Replace, delete, duplicate or retype random nodes of a parsed document."""
    doc = copy.deepcopy(doc)
    for _ in range(n_mutations):
        paths = _paths(doc)
        path = rng.choice(paths)
        if not path:
            if rng.random() < 0.2:
                doc = rng.choice(HOSTILE_VALUES)
            continue
        parent = _get(doc, path[:-1])
        key = path[-1]
        op = rng.randrange(5)
        if op == 0:
            parent[key] = copy.deepcopy(rng.choice(HOSTILE_VALUES))
        elif op == 1:
            del parent[key]
        elif op == 2 and isinstance(parent, list):
            parent.insert(key, copy.deepcopy(parent[key]))
        elif op == 3:
            v = parent[key]
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                parent[key] = rng.choice([v * 1000, -v, v + 1e-3, str(v), [v]])
        else:
            if isinstance(parent, dict):
                parent[rng.choice(["extra", "id", "pixel", "fg_handeye", "setup"])] = rng.choice(HOSTILE_VALUES)
    return doc


def mutate_text(text: str, rng: random.Random) -> str:
    """Byte-level damage: truncation, deletion, insertion of syntax characters, duplication."""
    ops = rng.randrange(4)
    if not text:
        return rng.choice(["", "{", "[", "- -", ":", "\x00"])
    i = rng.randrange(len(text))
    if ops == 0:
        return text[:i]
    if ops == 1:
        j = min(len(text), i + rng.randrange(1, 50))
        return text[:i] + text[j:]
    if ops == 2:
        return text[:i] + rng.choice(["{", "}", "[", "]", ":", "-", "'", '"', "&a", "*a", "!!python/object:os.system",
                                      "\t", "\x00", "\ufffd", "? ", "|", ">", "%YAML 1.1\n", "---\n", "NaN", "1e999"]) + text[i:]
    return text[:i] + text[i: i + 200] * rng.randrange(2, 5) + text[i:]


def dump(doc: Any, json_format: bool) -> str:
    if json_format:
        return json.dumps(doc, allow_nan=True)
    try:
        return yaml.safe_dump(doc, sort_keys=False)
    except yaml.YAMLError:
        return json.dumps(doc)


__all__ = ["mutate_document", "mutate_text", "dump", "HOSTILE_VALUES", "math"]
