"""The package's layers import in one direction only: a lower layer never imports a higher one.

    base (errors, files, integrate, progress, status) < declare < symbolic < codegen < compile < control < certify < sim
    < study < view < campaign < cli

(``cogsym/__init__.py``, the public API, may name anything: it imports lazily.)
The test reads every module's imports with ``ast`` (module level and inside
functions alike) and fails naming the module, the line and the layers.
"""

from __future__ import annotations

import ast
import json
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "cogsym"
LAYERS = ["base", "declare", "symbolic", "codegen", "compile", "control", "certify", "sim", "study", "view", "campaign", "cli"]
BASE = {"commands", "errors", "files", "integrate", "interrupts", "progress", "status"}
TOP = {"cli", "buildtool", "__main__"}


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


def violations(path: Path, module: str | None = None) -> list[str]:
    """What ``path`` (the module ``module``, by default the one its place in the package names)
    imports against the layers."""
    if module is None:
        module = module_name(path)
    rel = module.replace(".", "/")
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
    """A declare module that imports the simulator is caught (the probe is written outside the package)."""
    bad = tmp_path / "_layer_probe.py"
    bad.write_text("from cogsym.sim.simulate import simulate\n")
    found = violations(bad, "cogsym.declare._layer_probe")
    assert found and "higher layer" in found[0]


def module_name(path: Path) -> str:
    return ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts).removesuffix(".__init__")


def import_graph(paths) -> dict[str, set[str]]:
    """Module -> the cogsym modules it imports (at module level or inside a function), a name taken
    from a package counted as its submodule where it is one."""
    modules = {module_name(p): p for p in paths}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for m, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("cogsym"):
                targets = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                           for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names if a.name.startswith("cogsym")]
            else:
                continue
            graph[m] |= {t for t in targets if t in modules and t != m}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph``: its strongly connected components of more than one module
    (Tarjan's algorithm), each sorted."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circle():
    """No module reaches itself through imports, inside a layer as across them (``cogsym/__init__.py``,
    the lazy public API, aside)."""
    assert circles(import_graph(MODULES)) == []


def test_the_circle_check_can_fail(tmp_path):
    (tmp_path / "cogsym").mkdir()
    a, b, c = (tmp_path / "cogsym" / f"{n}.py" for n in "abc")
    a.write_text("from cogsym.b import f\n")
    b.write_text("def f():\n    from cogsym.a import g\n")
    c.write_text("import cogsym.a\n")
    global PACKAGE
    package, PACKAGE = PACKAGE, tmp_path / "cogsym"
    try:
        assert circles(import_graph([a, b, c])) == [["cogsym.a", "cogsym.b"]]
    finally:
        PACKAGE = package


def test_every_layer_is_a_package_in_the_tree():
    for name in LAYERS[1:-1]:
        assert (PACKAGE / name / "__init__.py").is_file(), name


def test_public_api_names_resolve_and_import_cogsym_is_light():
    import subprocess
    import sys

    code = ("import sys, cogsym; assert 'casadi' not in sys.modules and 'matplotlib' not in sys.modules; "
            "import json, inspect\n"
            "def own(o):\n"
            "    d = o.__dict__.get('__doc__') if inspect.isclass(o) else getattr(o, '__doc__', None)\n"
            "    return bool((d or '').strip()) and not (inspect.isclass(o) and d.startswith(o.__name__ + '('))\n"
            "print(json.dumps({n: own(getattr(cogsym, n)) for n in [*cogsym.__all__, *cogsym._HELPERS]\n"
            "                  if callable(getattr(cogsym, n))}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    documented = json.loads(out.stdout)
    assert {"Params", "load", "simulate", "FastStep", "CbfQpController", "MpcController", "run_study"} <= set(documented)
    assert [n for n, ok in documented.items() if not ok] == [], "public names without a docstring"


def test_the_api_reference_lists_every_public_name():
    import cogsym

    text = (PACKAGE.parent / "docs" / "api.md").read_text()
    listed = set(re.findall(r"^::: (cogsym\.[\w.]+)$", text, flags=re.M))
    names = cogsym._API | cogsym._HELPERS
    missing = [name for name, (module, attr) in names.items() if f"{module}.{attr}" not in listed]
    assert missing == [], "public names missing from docs/api.md"
    helpers = text.index("## Helpers")
    assert all(text.index(f"::: {m}.{a}\n") < helpers for m, a in cogsym._API.values()), "API after the helpers"


def test_the_public_api_fits_in_one_hand_and_exports_every_exception():
    import inspect

    import cogsym
    import cogsym.errors as errors

    assert len(cogsym.__all__) <= 40, len(cogsym.__all__)
    exceptions = {n for n, o in vars(errors).items() if inspect.isclass(o) and issubclass(o, errors.CogsymError)}
    assert exceptions <= set(cogsym.__all__), exceptions - set(cogsym.__all__)
    assert not set(cogsym._API) & set(cogsym._HELPERS)
    assert set(dir(cogsym)) >= set(cogsym.__all__) and not set(dir(cogsym)) & set(cogsym._HELPERS)
    for name in ("Settings", "LoadedModel", "Trajectory", "Envelope", "StepResult"):  # the types a call returns
        assert name in cogsym.__all__, name


EXAMPLES = sorted((PACKAGE.parent / "examples").glob("*.py"))


def submodule_imports(path: Path) -> list[str]:
    """The imports of ``path`` that reach past the public API (``cogsym.<submodule>``)."""
    return [f"{path.name}:{line}: {target}" for line, target in imports(path) if target != "cogsym"]


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_examples_import_only_the_public_api(path):
    assert submodule_imports(path) == []


def test_the_example_check_can_fail(tmp_path):
    bad = tmp_path / "probe.py"
    bad.write_text("import cogsym\ndef f():\n    from cogsym.sim.simulate import simulate\n")
    assert submodule_imports(bad) == ["probe.py:3: cogsym.sim.simulate"]
