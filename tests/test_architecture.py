"""The layout is the architecture: engine imports no io, io no render/cli, nothing imports cli."""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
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


def _names(node) -> list[str]:
    if isinstance(node, ast.ImportFrom):
        return ["." * node.level + (node.module or "")]
    return [a.name for a in node.names]


def test_no_import_inside_functions_to_dodge_cycles():
    """STYLE.md 1: no import of mimika inside a function to dodge a cycle. A third-party library
    used by one function only (matplotlib for plots, scipy.signal for the low-pass) may be
    imported there, to keep it out of every command's start-up; it cannot hide a mimika cycle."""
    offenders = []
    for path in sorted(PKG.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(fn):
                    if isinstance(node, (ast.Import, ast.ImportFrom)):
                        if any(n.startswith((".", "mimika")) for n in _names(node)):
                            offenders.append(f"{path.relative_to(PKG.parent)}:{node.lineno} in {fn.name}()")
    assert offenders == []


def test_lazy_imports_stay_out_of_start_up():
    """The reason the libraries above are imported in their functions: the CLI starts without them."""
    import subprocess
    import sys

    code = "import sys, mimika.cli; print(sorted(m for m in ('matplotlib', 'scipy.signal') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("package", ["mimika.engine", "mimika.io", "mimika.render", "mimika.job"])
def test_each_name_a_package_exports_is_in_its_modules_all(package):
    """A package's public names exist, and each is also in the ``__all__`` of the module that
    defines it (``from mimika.engine.records import *`` lacked ExampleShapes, which
    ``mimika.engine`` exports from there)."""
    pkg = importlib.import_module(package)
    missing = [n for n in pkg.__all__ if not hasattr(pkg, n)]
    assert missing == []
    offenders = []
    for name in pkg.__all__:
        value = getattr(pkg, name)
        home = getattr(value, "__module__", None)
        if inspect.ismodule(value) or not isinstance(home, str) or not home.startswith("mimika.") or home == package:
            continue
        if name not in getattr(importlib.import_module(home), "__all__", (name,)):
            offenders.append(f"{package}.{name} is not in {home}.__all__")
    assert offenders == []


@pytest.mark.parametrize("package", ["mimika.engine", "mimika.io", "mimika.render", "mimika.job", "mimika.cli"])
def test_each_public_function_and_class_is_in_its_modules_all(package):
    """A module's ``__all__`` names everything it defines without a leading underscore: a helper
    is either public (in ``__all__``, so ``import *``, API docs and IDEs see it) or private
    (``_name``). Before, nine were neither: e.g. ``check_spike_options``, ``write_stage``,
    ``usd_weights`` (documented in docs/usd.md), ``exr_rgba``."""
    pkg = importlib.import_module(package)
    offenders = []
    for info in pkgutil.iter_modules(pkg.__path__):
        if info.ispkg or info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{package}.{info.name}")
        public = getattr(mod, "__all__", ())
        for name, value in vars(mod).items():
            if name.startswith("_") or not (inspect.isfunction(value) or inspect.isclass(value)):
                continue
            if value.__module__ == mod.__name__ and name not in public:
                offenders.append(f"{mod.__name__}.{name}")
    assert offenders == []
