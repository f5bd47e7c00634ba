"""The import order of the packages, read from the source (ast), so that no import is ever run.

Imports run downward only: rig over pipeline over model; inside pipeline
data < fit < dynamics < diagnosis; no cycles anywhere. Every import statement
counts, also one inside a function: a lazy import that dodges a cycle is
still a cycle.
"""
from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("model", "pipeline", "rig")
PIPELINE_ORDER = ("data", "fit", "dynamics", "diagnosis", "design")  # compare (dynamics) sets a run beside its fit


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


MODULES = _modules()


def _target(name: str) -> str | None:
    """The project module an imported name lives in: the longest prefix that is a module."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in MODULES:
            return candidate
    return None


def imports(module: str) -> set[str]:
    """The project modules that ``module`` imports, anywhere in its source."""
    path = MODULES[module]
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(_target(a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = ".".join(package[:len(package) - node.level + 1] + [node.module or ""]) if node.level \
                else node.module
            base = base.strip(".")
            # ``from pkg import name``: the submodule pkg.name if there is one, else pkg itself
            found.update(f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else _target(base) for a in node.names)
    return found - {None, module}


GRAPH = {m: imports(m) for m in MODULES}


def _cycle(graph: dict[str, set[str]], nodes) -> list[str] | None:
    """One import cycle among ``nodes`` (as a list of modules), or None."""
    nodes = set(nodes)
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m] & nodes):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                found = visit(n)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(nodes):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def _top(module: str) -> str:
    return module.split(".")[0]


def _edges(source_pkg: str, target_pkg: str) -> list[str]:
    return [f"{m} imports {t}" for m, ts in sorted(GRAPH.items()) if _top(m) == source_pkg
            for t in sorted(ts) if _top(t) == target_pkg]


def test_the_checker_sees_every_package_and_the_lazy_imports():
    assert {"model.effects", "model.params", "pipeline.fit.identify", "rig.cli"} <= set(MODULES)
    assert "model.effects" in GRAPH["model.params"]
    # rig.cli imports model.params inside functions only: those count too
    assert "model.params" in GRAPH["rig.cli"]
    assert _cycle({"a": {"b"}, "b": {"a"}}, "ab") == ["a", "b", "a"]


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_cycle(package):
    assert _cycle(GRAPH, [m for m in MODULES if _top(m) == package]) is None


def test_imports_run_downward_rig_pipeline_model():
    assert _edges("model", "pipeline") + _edges("model", "rig") == []
    assert _edges("pipeline", "rig") == []


def test_model_modules_do_not_import_the_model_package():
    """``model/__init__`` gathers the public names; a module importing it would close a cycle."""
    assert [m for m, ts in GRAPH.items() if _top(m) == "model" and m != "model" and "model" in ts] == []


def _pipeline_rank(module: str) -> int | None:
    parts = module.split(".")
    return PIPELINE_ORDER.index(parts[1]) if len(parts) > 1 and parts[1] in PIPELINE_ORDER else None


def test_pipeline_subpackages_import_only_their_own_or_lower_ones():
    upward = [f"{m} imports {t}" for m, ts in sorted(GRAPH.items()) if _pipeline_rank(m) is not None
              for t in sorted(ts) if _top(t) == "pipeline" and (_pipeline_rank(t) or 0) > _pipeline_rank(m)]
    assert upward == []


def test_every_model_module_declares_its_public_names():
    for module in (m for m in MODULES if _top(m) == "model" and m != "model"):
        tree = ast.parse(MODULES[module].read_text())
        assigned = [n for n in tree.body if isinstance(n, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__all__" for t in n.targets)]
        assert assigned, f"{module} has no __all__"
        mod = importlib.import_module(module)
        missing = [name for name in mod.__all__ if not hasattr(mod, name)]
        assert missing == [], f"{module}.__all__ names what it does not define"


def test_the_model_package_exports_the_public_names_and_stays_cheap_to_import():
    """``from model import simulate, ...`` works; ``import model`` alone loads neither numba nor any module."""
    code = ("import sys, model; assert 'numba' not in sys.modules and 'model.params' not in sys.modules; "
            "from model import simulate, Params, paper_params, CATALOGUE, VoltageProfile, signature; "
            "assert simulate.__module__ == 'model.integrate'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
    import model

    for name in model.__all__:
        value = getattr(model, name)
        home = importlib.import_module(next(m for m, names in model._EXPORTS.items() if name in names))
        assert value is getattr(home, name) and name in home.__all__
