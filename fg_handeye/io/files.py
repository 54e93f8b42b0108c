"""Reading and writing YAML / JSON documents: the one place that touches the file system.

The format is chosen by the file's extension (``.json`` is JSON, anything else YAML).
Writes are atomic: a temporary file in the same folder, then ``os.replace``, so a
failed run never leaves a half-written file nor touches an existing one.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import yaml

from ..errors import InvalidInputError

try:  # libyaml parses ~10x faster than pure Python; PyYAML wheels ship it
    _BaseLoader: type = yaml.CSafeLoader
    _Dumper: type = yaml.CSafeDumper
except AttributeError:  # pragma: no cover - PyYAML built without libyaml
    _BaseLoader = yaml.SafeLoader
    _Dumper = yaml.SafeDumper

# Plain decimal numbers, a strict subset of what YAML 1.1 (PyYAML) resolves as int / float.
_INT = re.compile(r"[-+]?(?:0|[1-9][0-9]*)\Z")
_FLOAT = re.compile(r"[-+]?[0-9]+\.[0-9]*(?:[eE][-+][0-9]+)?\Z")


class _NoAliasDumper(_Dumper):  # type: ignore[misc, valid-type]
    """Never writes anchors or aliases (the reader refuses them)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


class _Alias(Exception):
    """An anchor or alias: refused (a dataset needs none, and aliases can expand exponentially)."""

    def __init__(self, mark: Any) -> None:
        super().__init__()
        self.mark = mark


class _Fallback(Exception):
    """The fast YAML builder met a feature it leaves to PyYAML (tags, anchors, merge keys)."""


def _yaml_fast(text: str) -> Any:
    """``yaml.safe_load`` built from libyaml's event stream, for the common case.

    PyYAML's node composition and resolver run in Python per scalar and took 3.4 s on a
    10,000-station dataset; libyaml's events take 0.6 s.  Plain scalars that are decimal
    numbers are converted here; every other plain scalar goes through PyYAML's own resolver
    and constructor, so the result equals ``yaml.safe_load``.  Explicit tags and merge keys raise
    :class:`_Fallback` (the caller then uses ``yaml.load``).  Anchors and aliases raise
    :class:`_Alias`: no document of this project needs them, and nine nested lists of nine
    aliases (a 14-line "billion laughs") would expand to 387 million items.
    """
    resolver = yaml.resolver.Resolver()
    constructor = yaml.SafeLoader("")
    S, MS, ME, QS, QE = (yaml.ScalarEvent, yaml.MappingStartEvent, yaml.MappingEndEvent,
                         yaml.SequenceStartEvent, yaml.SequenceEndEvent)
    stack: list[Any] = []      # open containers
    keys: list[Any] = []       # for mappings: the pending key (or _NO_KEY)
    no_key = object()
    docs = 0
    root: Any = None

    def add(value: Any) -> None:
        nonlocal root
        if not stack:
            root = value
            return
        top = stack[-1]
        if isinstance(top, list):
            top.append(value)
        elif keys[-1] is no_key:
            if isinstance(value, (list, dict)):
                raise _Fallback
            keys[-1] = value
        else:
            top[keys[-1]] = value
            keys[-1] = no_key

    for ev in yaml.parse(text, Loader=_BaseLoader):
        cls = ev.__class__
        if cls is S:
            if ev.anchor is not None:
                raise _Alias(ev.start_mark)
            value = ev.value
            if value == "<<":
                raise _Fallback
            if not ev.style and ev.implicit[0]:  # plain (libyaml gives "" , PyYAML None)
                if ev.tag is not None and ev.tag != "!":
                    raise _Fallback
                if _FLOAT.match(value):
                    add(float(value))
                elif _INT.match(value):
                    add(int(value))
                else:
                    tag = resolver.resolve(yaml.ScalarNode, value, (True, False))
                    add(constructor.construct_object(yaml.ScalarNode(tag, value)))
            elif ev.implicit[1] or ev.tag in (None, "!", "tag:yaml.org,2002:str"):
                add(value)
            else:
                raise _Fallback
        elif cls is MS or cls is QS:
            if ev.anchor is not None:
                raise _Alias(ev.start_mark)
            if ev.tag is not None and not ev.implicit:
                raise _Fallback
            c: Any = {} if cls is MS else []
            add(c)
            stack.append(c)
            keys.append(no_key)
        elif cls is ME or cls is QE:
            stack.pop()
            keys.pop()
        elif cls is yaml.AliasEvent:
            raise _Alias(ev.start_mark)
        elif cls is yaml.DocumentStartEvent:
            docs += 1
            if docs > 1:
                raise _Fallback  # let PyYAML raise its "expected a single document" error
    return root


def is_json(path: str | os.PathLike) -> bool:
    return Path(path).suffix.lower() == ".json"


def read_bytes(path: str | os.PathLike, what: str = "file") -> bytes:
    """The bytes of a file; a missing or unreadable one is an :class:`InvalidInputError` naming it."""
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise InvalidInputError(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise InvalidInputError(f"{path}: is a directory, expected a {what}") from None
    except OSError as e:
        raise InvalidInputError(f"{path}: cannot read: {e.strerror}") from None


def read_document(path: str | os.PathLike, what: str = "file") -> Any:
    """Parse a YAML or JSON file; every failure is an :class:`InvalidInputError` naming the file."""
    path = Path(path)
    try:
        text = read_bytes(path, what).decode("utf-8")
    except UnicodeDecodeError as e:
        raise InvalidInputError(f"{path}: not a text file ({e.reason} at byte {e.start})") from None
    if is_json(path):
        try:
            return json.loads(text)
        except json.JSONDecodeError as e:
            raise InvalidInputError(f"{path}: invalid JSON: line {e.lineno} column {e.colno}: {e.msg}") from None
        except RecursionError:
            raise InvalidInputError(f"{path}: invalid JSON: nested too deeply") from None
    try:
        try:
            return _yaml_fast(text)
        except _Fallback:
            return yaml.load(text, Loader=_BaseLoader)
        except _Alias as a:
            alias = a.mark
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1} column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise InvalidInputError(f"{path}: invalid YAML: {where}{problem}") from None
    except (RecursionError, ValueError, TypeError, OverflowError) as e:
        raise InvalidInputError(f"{path}: invalid YAML: {type(e).__name__}") from None
    raise InvalidInputError(f"{path}: invalid YAML: line {alias.line + 1} column {alias.column + 1}: anchors and "
                            f"aliases (&name, *name) are not allowed; write the values out")


def _clean(obj: Any) -> Any:
    """Plain Python containers and floats (numpy scalars/arrays converted), for dumping."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "tolist"):
        return _clean(obj.tolist())
    if isinstance(obj, bool) or obj is None or isinstance(obj, (int, str)):
        return obj
    if isinstance(obj, float):
        return obj
    raise TypeError(f"cannot serialise {type(obj).__name__}")


def dump_document(obj: Any, path: str | os.PathLike) -> str:
    """The text of ``obj`` as YAML or JSON, chosen by ``path``'s extension."""
    obj = _clean(obj)
    if is_json(path):
        # JSON has no NaN / inf: write null (the spec's "no value")
        def fix(o: Any) -> Any:
            if isinstance(o, dict):
                return {k: fix(v) for k, v in o.items()}
            if isinstance(o, list):
                return [fix(v) for v in o]
            if isinstance(o, float) and not math.isfinite(o):
                return None
            return o

        return json.dumps(fix(obj), indent=1, allow_nan=False) + "\n"
    return yaml.dump(obj, Dumper=_NoAliasDumper, sort_keys=False, default_flow_style=None, width=100)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temporary file in the same folder + ``os.replace``)."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InvalidInputError(f"{path}: folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_document(obj: Any, path: str | os.PathLike) -> None:
    """Dump ``obj`` (YAML or JSON by extension) and write it atomically."""
    write_text_atomic(path, dump_document(obj, path))
