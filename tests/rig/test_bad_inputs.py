"""Bad inputs end at once with one red line and exit code 2: never a hang, never a traceback.

Every case runs the real command in a child process with a timeout, so a hang
fails the test instead of blocking the suite. Files are real: HDF5 recordings
cut short, empty, foreign or left open by a killed writer; binary files where
text is expected; TOML that is not UTF-8.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.data.recording import Recording, RecordingMeta, RecordingWriter, write_recording

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 120  # far more than any of these needs; a hang (minutes at 0 % CPU) fails instead
RATE_HZ = 3124.0
NOT_UTF8 = "u0_V = -9.0  # caf\u00e9\n".encode("latin-1")  # a TOML file saved in Latin-1


def rig(tmp_path: Path, *args, env=None) -> subprocess.CompletedProcess:
    environment = {**os.environ, "PYTHONPATH": str(REPO), "HOME": str(tmp_path),
                   "XDG_CONFIG_HOME": str(tmp_path / ".config"), **(env or {})}
    environment.pop("RIG_CONFIG", None)
    return subprocess.run([sys.executable, "-m", "rig.cli", *map(str, args)], cwd=tmp_path, env=environment,
                          capture_output=True, text=True, timeout=TIMEOUT_S)


def one_red_line(r: subprocess.CompletedProcess, *words: str) -> str:
    """Assert exit code 2 and a single error line holding every word; return it."""
    assert r.returncode == 2, (r.returncode, r.stderr[-3000:])
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr[-3000:]
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


def spinning(seconds: float = 5.0, turns_per_s: float = -7.0) -> Recording:
    """A recording of a crank at constant speed and a swinging pendulum (no simulation needed)."""
    t = np.arange(int(seconds * RATE_HZ)) / RATE_HZ
    return Recording(t, -np.pi / 2 + 2 * np.pi * turns_per_s * t, 0.3 * np.sin(7.6 * t), np.full_like(t, -9.0),
                     meta=RecordingMeta("simulated", RATE_HZ))


@pytest.fixture
def run_h5(tmp_path) -> Path:
    return write_recording(tmp_path / "run.h5", spinning())


def cut(src: Path, dst: Path, fraction: float) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


# ---------------------------------------------------------------- recordings that cannot be read


@pytest.mark.parametrize("command", [
    ("export", "{f}", "out.csv"),
    ("chaos", "{f}"),
    ("portrait", "{f}", "--out", "p.png"),
    ("compare", "{f}", "--transient", "1"),
    ("info", "{f}"),
])
def test_a_truncated_recording_fails_at_once(tmp_path, run_h5, command):
    bad = cut(run_h5, tmp_path / "t.h5", 0.5)
    line = one_red_line(rig(tmp_path, *(a.format(f=bad) for a in command)), "t.h5", "truncated")
    assert "rig recover" in line
    assert not (tmp_path / "out.csv").exists() and not (tmp_path / "p.png").exists()


@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.9, 0.999])
def test_a_recording_cut_anywhere_fails_at_once(tmp_path, run_h5, fraction):
    bad = cut(run_h5, tmp_path / "t.h5", fraction)
    one_red_line(rig(tmp_path, "export", bad, "out.csv"), "t.h5")


def test_an_empty_file_and_a_foreign_file_fail_at_once(tmp_path):
    (tmp_path / "empty.h5").write_bytes(b"")
    one_red_line(rig(tmp_path, "export", "empty.h5", "out.csv"), "empty.h5", "empty")
    (tmp_path / "foreign.h5").write_bytes(os.urandom(4096))
    one_red_line(rig(tmp_path, "export", "foreign.h5", "out.csv"), "foreign.h5", "not an HDF5 file")


def test_a_recording_its_writer_never_closed_says_how_to_recover(tmp_path):
    writer = RecordingWriter(tmp_path / "run.h5", RecordingMeta("simulated", RATE_HZ))
    rec = spinning(1.0)
    writer.append(rec.time_s, rec.theta_rad, rec.phi_rad, rec.voltage_V)
    writer.flush()
    # the file as a killed writer leaves it, copied under the final name (a copy of a crashed run)
    shutil.copy(tmp_path / "run.h5.partial", tmp_path / "copied.h5")
    one_red_line(rig(tmp_path, "export", "copied.h5", "out.csv"), "copied.h5", "not closed", "rig recover")
    # the partial file itself is a live file: read by following it
    r = rig(tmp_path, "export", "run.h5.partial", "out.csv")
    assert r.returncode == 0, r.stderr
    # ... unless it is cut short
    cut(tmp_path / "run.h5.partial", tmp_path / "cut.h5.partial", 0.5)
    one_red_line(rig(tmp_path, "export", "cut.h5.partial", "out2.csv"), "cut.h5.partial", "truncated")
    writer.close("complete")


# ---------------------------------------------------------------- other inputs


def test_a_binary_file_given_to_import(tmp_path):
    (tmp_path / "data.csv").write_bytes(bytes(range(256)) * 4)
    one_red_line(rig(tmp_path, "import", "data.csv", "run.h5"), "data.csv", "UTF-8")
    assert not (tmp_path / "run.h5").exists()


def test_a_sample_count_that_does_not_fit_in_memory_is_refused_before_allocating(tmp_path):
    one_red_line(rig(tmp_path, "simulate", "--rate", "1e9", "--duration", "60", "--out", "sim.h5"),
                 "--rate", "memory")
    one_red_line(rig(tmp_path, "simulate", "--rate", "0", "--out", "sim.h5"), "--rate")
    assert not (tmp_path / "sim.h5").exists()


@pytest.mark.parametrize("command", [
    ("simulate", "--duration", "1", "--out", "{d}", "--force"),
    ("export", "{run}", "{d}", "--force"),
    ("chaos", "{run}", "--json", "{d}", "--force"),
    ("portrait", "{run}", "--out", "{d}", "--force"),
])
def test_an_output_that_is_a_directory_is_refused_even_with_force(tmp_path, run_h5, command):
    (tmp_path / "outdir").mkdir()
    args = [a.format(d=tmp_path / "outdir", run=run_h5) for a in command]
    one_red_line(rig(tmp_path, *args), "outdir", "directory")
    assert list((tmp_path / "outdir").iterdir()) == []


@pytest.mark.parametrize("command", ["chaos", "portrait"])
def test_less_than_a_crank_turn_after_the_transient(tmp_path, command):
    slow = write_recording(tmp_path / "slow.h5", spinning(4.0, turns_per_s=-0.1))
    extra = ("--out", "p.png") if command == "portrait" else ()
    one_red_line(rig(tmp_path, command, slow, "--transient", "1", *extra), "slow.h5")
    assert not (tmp_path / "p.png").exists()


@pytest.mark.parametrize("command", [
    ("simulate", "--duration", "1", "--out", "sim.h5", "--params", "{t}"),
    ("simulate", "--duration", "1", "--out", "sim.h5", "--profile", "{t}"),
    ("acquire", "--sim", "--dry-run", "--out", "acq.h5", "--config", "{t}"),
    ("config", "show", "--config", "{t}"),
    ("identify", "{run}", "--out", "fit.toml", "--fit", "{t}"),
    ("compare", "{run}", "--params", "{t}"),
])
def test_toml_that_is_not_utf8(tmp_path, run_h5, command):
    (tmp_path / "latin1.toml").write_bytes(NOT_UTF8)
    args = [a.format(t=tmp_path / "latin1.toml", run=run_h5) for a in command]
    one_red_line(rig(tmp_path, *args), "latin1.toml", "UTF-8")


def test_a_negative_transient_is_refused_by_compare_as_by_orbit(tmp_path):
    rec = write_recording(tmp_path / "run.h5", spinning(4.0, turns_per_s=-1.5))
    one_red_line(rig(tmp_path, "compare", rec, "--transient", "-5"), "transient_s", ">= 0 s")
    one_red_line(rig(tmp_path, "orbit", "--u0", "-9", "--transient", "-5"), "transient_s", ">= 0 s")
