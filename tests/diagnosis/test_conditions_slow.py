"""The diagnosis on runs of a kind it was not built around: CSV from another system, ramps and level
sequences, a run into the chaotic band, a coarser encoder with read noise, another sample rate.

Slow (``pytest -m slow``). The user's path: each run written as CSV
(time_s,theta_rad,phi_rad,voltage_V) and nothing else, ``rig import`` without
a stated resolution (the step is found in the data), ``rig diagnose`` from
the paper's values with the whole catalogue. The hidden effect is one whose
answer the test knows only to check it.
"""
from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from model.params import paper_params
from model.voltage import VoltageProfile
from pipeline.data.recording import EncoderResolution, export_csv
from pipeline.data.simulation import simulate_recording
from rig.cli import app

pytestmark = pytest.mark.slow

COUNTS = 2000          # per revolution, both encoders: half the paper's
READ_NOISE_RAD = 3e-4  # white, before the counter
RATE_HZ = 1000.0       # the paper's is 3.124 kHz

PROFILES = {
    "ramp": (VoltageProfile.ramp(-6.0, -11.0, 0.0, 15.0), 15.0),
    "levels": (VoltageProfile.steps((0.0, 6.0, 11.0), (-7.0, -10.0, -8.5)), 15.0),
    "chaotic": (VoltageProfile.step(-9.6), 15.0),
}


def csv_runs(tmp_path, params, seed=0):
    rng = np.random.default_rng(seed)
    q = 2 * math.pi / COUNTS
    paths = []
    for name, (profile, duration_s) in PROFILES.items():
        rec = simulate_recording(params, profile, duration_s, rate_hz=RATE_HZ,
                                 encoder=EncoderResolution(COUNTS, COUNTS), hide_model=True)
        th = (np.floor((rec.theta_rad + READ_NOISE_RAD * rng.standard_normal(len(rec))) / q) + 0.5) * q
        ph = (np.floor((rec.phi_rad + READ_NOISE_RAD * rng.standard_normal(len(rec))) / q) + 0.5) * q
        rec = replace(rec, theta_rad=th, phi_rad=ph, theta_counts=None, phi_counts=None)
        csv = tmp_path / f"{name}.csv"
        export_csv(rec, csv)
        paths.append(csv)
    return paths


def test_a_hidden_pendulum_offset_is_named_on_ramps_levels_and_a_chaotic_run_from_csv(tmp_path):
    runner = CliRunner()
    h5 = []
    for csv in csv_runs(tmp_path, paper_params().with_effect("phi-offset", delta_phi=0.02)):
        out = csv.with_suffix(".h5")
        r = runner.invoke(app, ["import", str(csv), str(out)])
        assert r.exit_code == 0, r.output
        assert "step" in r.output or "count" in r.output, r.output   # it says what resolution it found
        h5.append(out)
    out = tmp_path / "diag"
    r = runner.invoke(app, ["diagnose", *map(str, h5), "--out", str(out)])
    print(r.output)
    assert r.exit_code == 0, r.output
    rep = json.loads((out / "report.json").read_text())
    assert rep["cause"] == "phi-offset", (rep["cause"], rep["ambiguous"])
    assert rep["causes"][0]["params"]["delta_phi"] == pytest.approx(0.02, rel=0.1)
    assert rep["unexplained"] is False
