"""Which rig config `rig acquire` uses: --config, then $RIG_CONFIG, then the user's, the template only for --sim.

Every test runs the real command in a child process with a temporary HOME and
XDG_CONFIG_HOME, so the user's real config directory is never read or written,
and from a directory that is not the project's root, so nothing depends on the
working directory.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from pipeline.data.recording import read_recording
from rig.config_lookup import TEMPLATE, find_rig_config, user_config_path

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 300
TIGHT = TEMPLATE.read_text().replace("u_min_V = -12.0", "u_min_V = -5.0")


@pytest.fixture
def home(tmp_path, monkeypatch) -> Path:
    """A temporary home with an empty config directory, for this process and its children."""
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "home" / ".config"))
    monkeypatch.delenv("RIG_CONFIG", raising=False)
    (tmp_path / "home").mkdir()
    return tmp_path / "home"


def rig(cwd: Path, *args, env=None) -> subprocess.CompletedProcess:
    environment = {**os.environ, "PYTHONPATH": str(REPO), **(env or {})}
    return subprocess.run([sys.executable, "-m", "rig.cli", *map(str, args)], cwd=cwd, env=environment,
                          capture_output=True, text=True, timeout=TIMEOUT_S)


def test_the_order_is_option_environment_user_template(home, tmp_path):
    option, env = tmp_path / "a.toml", tmp_path / "b.toml"
    assert find_rig_config(option, template_allowed=False, environ={"RIG_CONFIG": str(env)}).path == option
    assert find_rig_config(None, template_allowed=False, environ={"RIG_CONFIG": str(env)}).origin == "$RIG_CONFIG"
    assert find_rig_config(None, template_allowed=True, environ={}).path == TEMPLATE
    user = user_config_path()
    assert user == home / ".config" / "pendulum-rig" / "rig.toml"
    user.parent.mkdir(parents=True)
    user.write_text(TIGHT)
    assert find_rig_config(None, template_allowed=False, environ={}).path == user


def test_real_hardware_without_a_config_is_refused_with_how_to_make_one(home, tmp_path):
    r = rig(tmp_path, "acquire", "--voltage", "-4", "--duration", "1", "--out", tmp_path / "run.h5")
    assert r.returncode == 2, r.stderr
    assert "rig config init" in r.stderr and "RIG_CONFIG" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.glob("run.h5*"))


def test_the_environment_variable_applies_from_any_directory(home, tmp_path):
    lab = tmp_path / "lab-rig.toml"
    lab.write_text(TIGHT)
    elsewhere = tmp_path / "somewhere" / "else"
    elsewhere.mkdir(parents=True)
    for cwd in (REPO, elsewhere):
        r = rig(cwd, "acquire", "--dry-run", "--voltage", "-9", "--out", tmp_path / "run.h5",
                env={"RIG_CONFIG": str(lab)})
        assert r.returncode == 2 and "-5" in r.stderr and "lab-rig.toml" in r.stderr, r.stderr


def test_config_init_writes_the_template_and_show_says_where_it_came_from(home, tmp_path):
    r = rig(tmp_path, "config", "show")
    assert r.returncode == 0 and "packaged template" in r.stdout and "rig config init" in r.stdout
    r = rig(tmp_path, "config", "init")
    assert r.returncode == 0, r.stderr
    user = home / ".config" / "pendulum-rig" / "rig.toml"
    assert user.read_text() == TEMPLATE.read_text()
    r = rig(tmp_path, "config", "init")
    assert r.returncode == 2 and "--force" in r.stderr and str(user) in r.stderr
    user.write_text(TIGHT)
    r = rig(tmp_path, "config", "show")
    assert r.returncode == 0 and str(user) in r.stdout and "user's config directory" in r.stdout
    assert "u_min_V = -5.0" in r.stdout
    r = rig(tmp_path, "acquire", "--dry-run", "--voltage", "-9", "--out", tmp_path / "run.h5")
    assert r.returncode == 2 and "-5" in r.stderr and str(user) in r.stderr, r.stderr
    r = rig(tmp_path, "config", "show", env={"RIG_CONFIG": str(tmp_path / "missing.toml")})
    assert r.returncode == 2 and "missing.toml" in r.stderr and "no such file" in r.stderr


def test_a_simulated_acquisition_prints_and_records_its_config(home, tmp_path):
    out = tmp_path / "run.h5"
    r = rig(tmp_path, "acquire", "--sim", "--duration", "0.5", "--out", out)
    assert r.returncode == 0, r.stderr
    assert f"rig config: {TEMPLATE} (from the packaged template)" in r.stdout
    recorded = tomllib.loads(read_recording(out).meta.config)["run"]["config"]
    assert recorded == {"file": str(TEMPLATE), "origin": "the packaged template"}
