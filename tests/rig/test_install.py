"""The package as a user gets it: a wheel, unpacked away from the source tree, run from an empty directory.

The wheel is built by pip from the repository (no build isolation, so no
network: the test extra brings a setuptools that builds wheels itself) and
unpacked into a temporary site directory; the commands run with that directory
first on the path and the working directory an empty one, so a default that is
looked up beside the source tree, or in the current directory, is not found.
.ci/wheel-check does the same with a real venv and a full install.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 300  # a hang fails the test instead of blocking the suite


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The built wheel's contents, unpacked (what pip would put in site-packages)."""
    # a copy of the source, so that a stale build/ of the working tree cannot leak into the wheel
    source = tmp_path_factory.mktemp("source") / "pendulum-rig"
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(".git", ".venv", "build", "*.egg-info",
                                                                 "__pycache__", ".pytest_cache"))
    wheels = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                    "-w", str(wheels), str(source)], check=True, capture_output=True, timeout=TIMEOUT_S,
                   cwd=wheels)
    (wheel,) = wheels.glob("pendulum_rig-*.whl")
    site = tmp_path_factory.mktemp("site")
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    return site


def run_rig(site: Path, cwd: Path, *args, env=None) -> subprocess.CompletedProcess:
    environment = {k: v for k, v in os.environ.items() if k not in ("RIG_CONFIG", "PYTHONPATH")}
    environment.update(PYTHONPATH=str(site), XDG_CONFIG_HOME=str(cwd / ".config"), HOME=str(cwd), **(env or {}))
    return subprocess.run([sys.executable, "-m", "rig.cli", *map(str, args)], cwd=cwd, env=environment,
                          capture_output=True, text=True, timeout=TIMEOUT_S)


def test_the_wheel_carries_every_shipped_default(site):
    for data in ("model/paper.toml", "pipeline/fit/fit.toml", "rig/rig.toml"):
        assert (site / data).is_file(), f"{data} is not in the wheel"


def test_the_wheel_reads_its_defaults_from_an_empty_directory(site, tmp_path):
    code = ("from pipeline.fit.config import paper_fit_config; from rig.config import load_rig_config; "
            "from rig.config_lookup import TEMPLATE; from model.params import load_params, paper_params; "
            "from importlib.resources import files; "
            "paper_fit_config(); load_rig_config(TEMPLATE); "
            "assert load_params(files('model').joinpath('paper.toml')) == paper_params(); print('ok')")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(site)},
                       capture_output=True, text=True, timeout=TIMEOUT_S)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


@pytest.mark.slow  # each command compiles the model afresh in the unpacked copy: minutes on a loaded machine
def test_the_wheel_runs_from_an_empty_directory(site, tmp_path):
    probe = subprocess.run([sys.executable, "-c", "import rig, pipeline, model; "
                            "print(rig.__file__, pipeline.__file__, model.__file__)"],
                           cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(site)}, capture_output=True,
                           text=True, timeout=TIMEOUT_S)
    assert probe.returncode == 0, probe.stderr
    assert all(path.startswith(str(site)) for path in probe.stdout.split()), probe.stdout
    steps = [
        ("simulate", "--duration", "8", "--out", "sim.h5"),
        ("acquire", "--sim", "--duration", "1", "--speed", "2", "--out", "acq.h5"),
        ("compare", "sim.h5", "--transient", "2"),
        ("identify", "--help"),
    ]
    for args in steps:
        r = run_rig(site, tmp_path, *args)
        assert r.returncode == 0, f"rig {' '.join(args)}: {r.stderr[-2000:]}"
    assert {"sim.h5", "acq.h5", "sim.compare.json"} <= {p.name for p in tmp_path.iterdir()}


def test_recordings_carry_the_library_versions(tmp_path):
    import h5py
    import numba
    import numpy as np
    import scipy

    from pipeline.data.recording import Recording, RecordingMeta, read_recording, write_recording

    t = np.arange(10) / 100.0
    path = write_recording(tmp_path / "run.h5", Recording(t, t, t, t, meta=RecordingMeta("simulated", 100.0)))
    text = read_recording(path).meta.library_versions
    for module in (np, scipy, numba, h5py):
        assert f"{module.__name__} {module.__version__}" in text
    with h5py.File(path, "r+") as f:  # a file written before the versions were recorded
        del f.attrs["library_versions"]
    assert read_recording(path).meta.library_versions == ""
