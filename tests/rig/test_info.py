"""`rig --version` and `rig info RUN.h5`, as real processes on real files."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from pipeline.data.recording import (AcquisitionStats, EncoderResolution, Recording, RecordingMeta, software_version,
                                     write_recording)

REPO = Path(__file__).resolve().parents[2]


def rig(cwd, *args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig.cli", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(REPO)})


def test_version(tmp_path):
    r = rig(tmp_path, "--version")
    assert r.returncode == 0 and r.stdout.startswith(f"pendulum-rig {software_version()} (numpy ")
    assert "h5py" in r.stdout


def test_info_tells_what_a_recording_holds(tmp_path):
    t = np.arange(3125) / 3124.0
    counts = np.arange(t.size)
    meta = RecordingMeta("hardware", 3124.0, status="disconnected", voltage_profile='kind = "step"\nu0_V = -9.5\n',
                         encoder=EncoderResolution(4000, 2000),
                         config='[run.config]\nfile = "/lab/rig.toml"\norigin = "$RIG_CONFIG"\n',
                         stats=AcquisitionStats(frames=3100, crc_failures=7, lost_frames=25, gaps=3))
    path = write_recording(tmp_path / "run.h5", Recording(t, t, t, -9.5 + 0 * t, meta=meta, theta_counts=counts,
                                                          phi_counts=counts))
    r = rig(tmp_path, "info", path)
    assert r.returncode == 0, r.stderr
    for words in ("disconnected", "3125 over 1 s at 3124 Hz", "theta 4000, phi 2000 counts/rev",
                  'kind = "step" u0_V = -9.5', "25 lost in 3 gaps, 7 CRC failures",
                  "/lab/rig.toml (from $RIG_CONFIG)", f"pendulum-rig {software_version()}", "numpy"):
        assert words in r.stdout, (words, r.stdout)
    # --json -: every field as recorded, on standard output alone
    import json

    d = json.loads(rig(tmp_path, "info", path, "--json", "-").stdout)
    assert (d["samples"], d["raw_counts"], d["meta"]["status"]) == (3125, True, "disconnected")
    assert d["meta"]["stats"] == {"frames": 3100, "crc_failures": 7, "lost_frames": 25, "gaps": 3}
    assert d["meta"]["encoder"] == {"theta_counts_per_rev": 4000, "phi_counts_per_rev": 2000}
    assert d["software"]["pendulum_rig"] == software_version()
    assert rig(tmp_path, "info", path, "--json", tmp_path / "i.json").returncode == 0
    assert json.loads((tmp_path / "i.json").read_text())["meta"] == d["meta"]
    again = rig(tmp_path, "info", path, "--json", tmp_path / "i.json")
    assert again.returncode == 2 and "--force" in again.stderr
