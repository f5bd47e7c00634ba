"""examples/from_python.py runs to the end and writes what it says; the names docs/python.md imports exist.

The example is run as a newcomer runs it: a subprocess from the repository
root, into a fresh directory. It takes one to three minutes (a first run on a
fresh checkout also compiles the simulator, which the rest of the suite does
anyway).
"""
from __future__ import annotations

import ast
import importlib
import math
import pkgutil
import re
import subprocess
import sys
import types
from pathlib import Path

import pytest

from model.params import load_params
from pipeline.data.recording import read_recording

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    out = tmp_path_factory.mktemp("example") / "out"
    proc = subprocess.run([sys.executable, "examples/from_python.py", str(out)], cwd=ROOT, capture_output=True,
                          text=True, timeout=1200)
    return out, proc


def _written(stdout: str) -> list[Path]:
    """The paths listed after the example's ``wrote:`` line."""
    lines = stdout.splitlines()
    return [Path(line.strip()) for line in lines[lines.index("wrote:") + 1:] if line.strip()]


def test_the_example_runs_and_writes_valid_files_into_its_directory_only(example):
    out, proc = example
    assert proc.returncode == 0, proc.stdout + proc.stderr
    written = _written(proc.stdout)
    assert sorted(written) == sorted(out.iterdir())   # every file it made is listed, and lies in out
    kinds = {p.suffix for p in written}
    assert kinds == {".h5", ".toml", ".png"}
    for path in written:
        if path.suffix == ".h5":
            rec = read_recording(path)
            assert len(rec) > 10_000 and rec.meta.params == ""   # as the rig records: no model in the file
        elif path.suffix == ".png":
            assert path.read_bytes()[:8] == PNG_MAGIC and path.stat().st_size > 10_000
        else:
            assert load_params(path).K_M > 0
    f_o = float(re.search(r"identified in .*F_O = (\S+)", proc.stdout).group(1))
    assert math.isfinite(f_o) and f_o > 0
    k = float(re.search(r"0-1 test at -9 V: K = (\S+)", proc.stdout).group(1))
    assert k > 0.8                                    # -9 V is chaotic
    assert "cause: guide-tilt" in proc.stdout         # the effect it hid is the one the diagnosis names


def test_the_example_refuses_to_overwrite_without_force(example):
    out, proc = example
    assert proc.returncode == 0
    again = subprocess.run([sys.executable, "examples/from_python.py", str(out)], cwd=ROOT, capture_output=True,
                           text=True, timeout=600)
    assert again.returncode == 2 and "exists" in again.stderr and "Traceback" not in again.stderr


def _submodules(package: types.ModuleType) -> list[str]:
    return [m.name for m in pkgutil.walk_packages(package.__path__, package.__name__ + ".")]


@pytest.mark.parametrize("package", ["model", "pipeline.data", "pipeline.fit", "pipeline.dynamics",
                                     "pipeline.diagnosis"])
def test_every_exported_name_is_its_modules_object_whatever_was_imported_first(package):
    # a name exported from a package that is also a submodule's name would become that module once it is
    # imported; so every submodule is imported first, then each name looked up
    pkg = importlib.import_module(package)
    for name in _submodules(pkg):
        importlib.import_module(name)
    for name in pkg.__all__:
        value = getattr(pkg, name)
        assert not isinstance(value, types.ModuleType), f"{package}.{name} is a module"


def test_the_imports_of_the_python_docs_page_work():
    text = (ROOT / "docs" / "python.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    imports = [node for block in blocks for node in ast.walk(ast.parse(block))
               if isinstance(node, (ast.Import, ast.ImportFrom))]
    assert len(imports) >= 10
    for node in imports:
        exec(ast.unparse(node), {})
