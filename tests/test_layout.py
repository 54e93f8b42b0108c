"""The package's layout is its architecture: each folder may import only the folders below it
(STYLE.md section 9), each foreign library has one home, and no private name crosses a module."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "fg_handeye"

#: what each part of the package may import of the package (itself always)
RIGHTS = {
    "errors": set(),
    "core": {"errors"},
    "io": {"errors", "core"},
    "vision": {"errors", "core", "io"},
    "solve": {"errors", "core", "io", "vision"},
    "sim": {"errors", "core", "io", "vision"},
    "ros": {"errors", "core", "io", "vision"},
    "inspect": {"errors", "core", "io", "solve"},
    "plan": {"errors", "core", "io", "solve", "sim"},
    "__init__": {"errors", "core", "io", "solve", "sim"},
    "cli": {"errors", "core", "io", "vision", "solve", "sim", "ros", "inspect", "plan"},
}
#: a foreign library and the only place (a folder or a module) that may import it
HOMES = {
    "cv2": "vision",
    "gtsam": "solve/graph.py",
    "gtsam_unstable": "solve/graph.py",
    "rerun": "inspect/rerun.py",
    "matplotlib": "inspect/figures.py",
    "rosbags": "ros",
    "yaml": "io/files.py",
}


def _part(relpath: Path) -> str:
    """The folder (or top-level module) a package file belongs to: 'core', 'cli', '__init__'."""
    return relpath.parts[0] if len(relpath.parts) > 1 else relpath.stem


def _module(relpath: Path) -> list[str]:
    parts = ["fg_handeye", *relpath.with_suffix("").parts]
    return parts[:-1] if parts[-1] == "__init__" else parts


def _imports(path: Path):
    """(line, absolute module name, imported names) of every import in the file, lazy ones too."""
    rel = path.relative_to(PACKAGE)
    module = _module(rel)
    package = module if path.name == "__init__.py" else module[:-1]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name, []
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            yield node.lineno, name, [a.name for a in node.names]


FILES = sorted(p for p in PACKAGE.rglob("*.py"))
#: the package's parts by name: its folders and top-level modules
PARTS = {p.relative_to(PACKAGE).parts[0].removesuffix(".py") for p in FILES}


def _target_part(name: str, imported: list[str]) -> list[str]:
    """The parts of the package an import reaches: ``from fg_handeye import x`` reaches x's part."""
    parts = name.split(".")
    if len(parts) >= 2:
        return [parts[1]]
    return [n if n in PARTS else "__init__" for n in imported]


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_each_file_imports_only_what_its_folder_may(path):
    rel = path.relative_to(PACKAGE)
    me = _part(rel)
    assert me in RIGHTS, f"{rel}: a new part of the package; give it its import rights in RIGHTS"
    for line, name, imported in _imports(path):
        top = name.split(".")[0]
        if top == "fg_handeye":
            for part in _target_part(name, imported):
                assert part == me or part in RIGHTS[me], f"{rel}:{line} imports {name} ({part}): {me} may not"
        elif top in HOMES:
            home = HOMES[top]
            ok = str(rel) == home if home.endswith(".py") else rel.parts[0] == home
            assert ok, f"{rel}:{line} imports {top}, whose only home is fg_handeye/{home}"


SOURCES = sorted([*FILES, *(ROOT / "tests").glob("*.py"), *(ROOT / "benchmarks").glob("*.py")])


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_private_name_crosses_a_module(path):
    """``from x import _y`` or ``module._y`` on one of the package's modules: make it public."""
    tree = ast.parse(path.read_text(), str(path))
    modules = set()  # local names bound to the package's modules
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("fg_handeye")):
            for a in node.names:
                if a.name.startswith("_") and not a.name.startswith("__"):
                    bad.append(f"{node.lineno}: from {'.' * node.level}{node.module or ''} import {a.name}")
                modules.add(a.asname or a.name)
        elif isinstance(node, ast.Import):
            modules.update(a.asname or a.name.split(".")[0] for a in node.names if a.name.startswith("fg_handeye"))
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                and isinstance(node.value, ast.Name) and node.value.id in modules):
            bad.append(f"{node.lineno}: {node.value.id}.{node.attr}")
        if (isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "setattr" and len(node.args) >= 2
                and isinstance(node.args[0], ast.Name) and node.args[0].id in modules
                and isinstance(node.args[1], ast.Constant) and str(node.args[1].value).startswith("_")):
            bad.append(f"{node.lineno}: setattr({node.args[0].id}, {node.args[1].value!r})")
    assert not bad, f"{path.relative_to(ROOT)}: private names across modules: {bad}"


def test_the_rights_can_fail(tmp_path):
    """The checks see a violation: core importing io, and a private import."""
    src = "from ..io.dataset import Dataset\nfrom .camera import _private\n"
    fake = PACKAGE / "core" / "_layout_probe.py"
    try:
        fake.write_text(src)
        with pytest.raises(AssertionError, match="core may not"):
            test_each_file_imports_only_what_its_folder_may(fake)
        with pytest.raises(AssertionError, match="_private"):
            test_no_private_name_crosses_a_module(fake)
    finally:
        fake.unlink()
