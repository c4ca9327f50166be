"""The layout is the architecture: engine imports no io, io no render/cli, nothing imports cli."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "mimika"

# package -> the mimika packages it must never import
FORBIDDEN = {
    "engine": ("mimika.io", "mimika.render", "mimika.cli", "mimika.job"),
    "io": ("mimika.render", "mimika.cli", "mimika.job"),
    "render": ("mimika.cli", "mimika.job"),
    "job": ("mimika.cli",),
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_dependency_direction(package):
    offenders = []
    for path in sorted((PKG / package).rglob("*.py")):
        for mod in _imports(path):
            if any(mod == f or mod.startswith(f + ".") for f in FORBIDDEN[package]):
                offenders.append(f"{path.relative_to(PKG.parent)} imports {mod}")
    assert offenders == []


def test_no_import_inside_functions_to_dodge_cycles():
    """STYLE.md 1: imports sit at module top (the Blender helper script excepted: it runs in bpy)."""
    offenders = []
    for path in sorted(PKG.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(fn):
                    if isinstance(node, (ast.Import, ast.ImportFrom)):
                        offenders.append(f"{path.relative_to(PKG.parent)}:{node.lineno} in {fn.name}()")
    assert offenders == []
