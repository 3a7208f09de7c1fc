"""The package's layers import in one direction only: a lower layer never imports a higher one.

    base (errors, files, status) < declare < symbolic < codegen < compile < control < sim < study < campaign < cli

(``cogsym/__init__.py``, the public API, may name anything: it imports lazily.)
The test reads every module's imports with ``ast`` (module level and inside
functions alike) and fails naming the module, the line and the layers.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "cogsym"
LAYERS = ["base", "declare", "symbolic", "codegen", "compile", "control", "sim", "study", "campaign", "cli"]
BASE = {"errors", "files", "status"}
TOP = {"cli", "buildtool"}


def layer_of(module: str) -> str:
    """The layer of ``cogsym.<...>`` (a dotted module name)."""
    parts = module.split(".")
    assert parts[0] == "cogsym", module
    first = parts[1] if len(parts) > 1 else ""
    if first in BASE:
        return "base"
    if first in TOP:
        return "cli"
    if first in LAYERS:
        return first
    raise AssertionError(f"cogsym.{first} belongs to no layer: add it to LAYERS in tests/test_layers.py")


def imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text())
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and node.module.startswith("cogsym"):
            out.append((node.lineno, node.module))
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            out.append((node.lineno, "relative"))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.startswith("cogsym")]
    return out


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent != PACKAGE)


def violations(path: Path) -> list[str]:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    module = ".".join(rel.parts).removesuffix(".__init__")
    own = LAYERS.index(layer_of(module))
    bad = []
    for line, target in imports(path):
        if target == "relative":
            bad.append(f"{rel}.py:{line}: a relative import (cogsym imports absolutely, so layers are visible)")
            continue
        if target == "cogsym":
            bad.append(f"{rel}.py:{line}: imports the public API package cogsym (import from its layer instead)")
            continue
        if LAYERS.index(layer_of(target)) > own:
            bad.append(f"{rel}.py:{line}: {layer_of(module)} imports {target} ({layer_of(target)}), a higher layer")
    return bad


@pytest.mark.parametrize("path", MODULES, ids=[str(p.relative_to(PACKAGE)) for p in MODULES])
def test_no_module_imports_a_higher_layer(path):
    assert violations(path) == []


def test_the_check_can_fail(tmp_path):
    """A declare module that imports the simulator is caught."""
    bad = PACKAGE / "declare" / "_layer_probe.py"
    try:
        bad.write_text("from cogsym.sim.simulate import simulate\n")
        found = violations(bad)
    finally:
        bad.unlink()
    assert found and "higher layer" in found[0]


def test_every_layer_is_a_package_in_the_tree():
    for name in LAYERS[1:-1]:
        assert (PACKAGE / name / "__init__.py").is_file(), name


def test_public_api_names_resolve_and_import_cogsym_is_light():
    import subprocess
    import sys

    code = ("import sys, cogsym; assert 'casadi' not in sys.modules and 'matplotlib' not in sys.modules; "
            "[getattr(cogsym, n) for n in cogsym.__all__]; print(len(cogsym.__all__))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert int(out.stdout) >= 12
