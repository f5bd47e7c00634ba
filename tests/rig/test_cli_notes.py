"""--operator, --sample, --note and --tag of `rig acquire`, `rig simulate` (`rig import`: tests/data/test_recording.py).

As real processes: an acquisition against the built-in simulated rig (`--sim`),
its recovery from the raw log, and `rig info` on the results.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py

from pipeline.data.recording import RunNotes, read_recording
from rig.acquire import rawlog_path

REPO = Path(__file__).resolve().parents[2]
NOTES = RunNotes(operator="Ann Lee", sample="arm 2 (aluminium)", note="friction check\nafter service",
                 tags=("friction", "after service"))


def rig(cwd, *args, timeout=180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig.cli", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, "PYTHONPATH": str(REPO)})


def note_args(notes: RunNotes) -> list[str]:
    args = ["--operator", notes.operator, "--sample", notes.sample, "--note", notes.note]
    for tag in notes.tags:
        args += ["--tag", tag]
    return args


def assert_info_shows(r: subprocess.CompletedProcess, notes: RunNotes) -> None:
    assert r.returncode == 0, r.stderr
    for words in (notes.operator, notes.sample, " ".join(notes.note.split()), ", ".join(notes.tags)):
        assert words in r.stdout, (words, r.stdout)


def test_acquire_sim_records_the_notes_and_recover_rebuilds_them(tmp_path):
    out = tmp_path / "run.h5"
    r = rig(tmp_path, "acquire", "--sim", "--speed", 4, "--duration", 0.5, "--out", out, *note_args(NOTES))
    assert r.returncode == 0, r.stderr
    rec = read_recording(out)
    assert rec.meta.notes == NOTES and rec.meta.source == "simulated"
    with h5py.File(out, "r") as f:  # written in flushes by the acquisition: the view is there all the same
        assert f["entry/data/phi_rad"] == f["phi_rad"] and f["entry/data/phi_rad"].shape == (len(rec),)
    assert_info_shows(rig(tmp_path, "info", out), NOTES)
    # the raw log's header carries them: the recovered recording says the same
    r = rig(tmp_path, "recover", rawlog_path(out), "--out", tmp_path / "rebuilt.h5")
    assert r.returncode == 0, r.stderr
    rebuilt = read_recording(tmp_path / "rebuilt.h5")
    assert rebuilt.meta.notes == NOTES and len(rebuilt) == len(rec)
    with h5py.File(tmp_path / "rebuilt.h5", "r") as f:
        assert f["entry/data/time_s"] == f["time_s"]


def test_simulate_records_the_notes(tmp_path):
    out = tmp_path / "sim.h5"
    r = rig(tmp_path, "simulate", "--duration", 0.2, "--out", out, *note_args(NOTES))
    assert r.returncode == 0, r.stderr
    meta = read_recording(out).meta
    assert meta.notes == NOTES and meta.source == "simulated" and meta.import_source == ""
    assert_info_shows(rig(tmp_path, "info", out), NOTES)
    # without the options: none, and info shows no empty lines for them
    r = rig(tmp_path, "simulate", "--duration", 0.2, "--out", tmp_path / "plain.h5")
    assert r.returncode == 0, r.stderr
    assert read_recording(tmp_path / "plain.h5").meta.notes == RunNotes()
    r = rig(tmp_path, "info", tmp_path / "plain.h5")
    assert r.returncode == 0 and "operator" not in r.stdout and "tags" not in r.stdout


def test_a_bad_tag_is_refused_before_anything_runs(tmp_path):
    r = rig(tmp_path, "acquire", "--sim", "--duration", 0.5, "--out", tmp_path / "run.h5", "--tag", " ")
    assert r.returncode == 2 and "tags" in r.stderr and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == []
