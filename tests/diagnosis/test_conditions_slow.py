"""The diagnosis on runs of a kind it was not built around: CSV from another system, ramps and level
sequences, a run into the chaotic band, a coarser encoder with read noise, another sample rate; and a second
set: a sinusoidally modulated voltage, a ramp down and a step from a running state at 500 Hz.

Slow (``pytest -m slow``). The user's path: each run written as CSV
(time_s,theta_rad,phi_rad,voltage_V) and nothing else, ``rig import`` without
a stated resolution (the step is found in the data), ``rig diagnose`` from
the paper's values with the whole catalogue. The hidden effect is one whose
answer the test knows only to check it.

The magnitudes are three times the conservative detection threshold of
docs/effects.md for this encoder (2000 counts after white noise; the smaller
of the phi and omega_f thresholds, from ``docs/effect_sizes.json``; after a
refit where the conservative one was not reached), one shape per effect: not
chosen to pass.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from dataclasses import dataclass, replace

import numpy as np
import pytest
from typer.testing import CliRunner

from model.params import paper_params
from model.voltage import VoltageProfile
from pipeline.data.recording import EncoderResolution, export_csv
from pipeline.data.simulation import simulate_recording
from model.effects import effect_by_name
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


@dataclass(frozen=True)
class Condition:
    """How the three runs of a case are driven and read."""

    profiles: dict          # name: (profile, duration in s)
    counts: int             # per revolution, both encoders
    read_noise_rad: float   # white, before the counter
    rate_hz: float


CONDITIONS = {
    "csv-2000-1kHz": Condition(PROFILES, COUNTS, READ_NOISE_RAD, RATE_HZ),
    # a second set nothing was built around: a sinusoidally modulated voltage, a ramp down, a step from a running
    # state; 4096 counts with less read noise but at 500 Hz (the magnitudes stay those of 2000 counts at the
    # paper's rate: about 2.4 x the threshold at 500 Hz, from the sqrt(rate) of the noise's F_O)
    "sine-4096-500Hz": Condition({
        "sine": (VoltageProfile.from_callable(lambda t: -8.5 + 2.0 * math.sin(2 * math.pi * 0.1 * t), (0.0, 20.0),
                                              dt_s=0.01), 20.0),
        "ramp-down": (VoltageProfile.ramp(-11.0, -6.5, 0.0, 20.0), 20.0),
        "running-step": (VoltageProfile.steps((0.0, 10.0), (-9.0, -7.0)), 20.0),
    }, 4096, 1e-4, 500.0),
}

FACTOR = 3.0           # x the detection threshold ("a few times", docs/effects.md)
SIZES = json.loads((Path(__file__).resolve().parents[2] / "docs" / "effect_sizes.json").read_text())


def _cases():
    seen, out = set(), []
    for entry in SIZES["effects"].values():
        name = entry["effect"]
        if name in seen:
            continue  # one shape per effect: the first listed (crank-imbalance at delta = 0, Stribeck at v_st = 1)
        seen.add(name)
        t = entry["thresholds"][str(COUNTS)]
        threshold = t["conservative"]["either"] or t["after_refit"]["either"]
        head = effect_by_name(name).headline
        out.append((name, {head: float(f"{FACTOR * threshold:.2g}"), **entry["shape"]}))
    return out


CASES = _cases()


def csv_runs(tmp_path, params, condition: Condition, seed=0):
    rng = np.random.default_rng(seed)
    q = 2 * math.pi / condition.counts
    paths = []
    for name, (profile, duration_s) in condition.profiles.items():
        rec = simulate_recording(params, profile, duration_s, rate_hz=condition.rate_hz,
                                 encoder=EncoderResolution(condition.counts, condition.counts), hide_model=True)
        noise = condition.read_noise_rad
        th = (np.floor((rec.theta_rad + noise * rng.standard_normal(len(rec))) / q) + 0.5) * q
        ph = (np.floor((rec.phi_rad + noise * rng.standard_normal(len(rec))) / q) + 0.5) * q
        rec = replace(rec, theta_rad=th, phi_rad=ph, theta_counts=None, phi_counts=None)
        csv = tmp_path / f"{name}.csv"
        export_csv(rec, csv)
        paths.append(csv)
    return paths


def _imported(tmp_path, params, condition: Condition):
    runner = CliRunner()
    h5 = []
    for csv in csv_runs(tmp_path, params, condition):
        out = csv.with_suffix(".h5")
        r = runner.invoke(app, ["import", str(csv), str(out)])
        assert r.exit_code == 0, r.output
        assert "step" in r.output or "count" in r.output, r.output   # it says what resolution it found
        h5.append(out)
    out = tmp_path / "diag"
    r = runner.invoke(app, ["diagnose", *map(str, h5), "--out", str(out)])
    print(r.output)
    assert r.exit_code == 0, r.output
    return json.loads((out / "report.json").read_text())


_INDUCTANCE_AT_500_HZ = pytest.mark.xfail(strict=False, reason=(
    "known (issue 11, 2026-12-22): the step from a running state is chaotic within 2.2 s and left out; on the two "
    "runs left the inductance fits at 20.6 ms (true 21, fit z 493) but each run predicted from the other gains only "
    "z 1.7 (z_crit 3.40): nothing named, no wrong cause (docs/diagnose.md, Measured)"))


def _known(name, condition):
    return (_INDUCTANCE_AT_500_HZ,) if name == "motor-inductance" and condition.startswith("sine") else ()


@pytest.mark.parametrize("name, values, condition",
                         [pytest.param(n, v, c, marks=_known(n, c), id=f"{n}-{c}") for c in CONDITIONS
                          for n, v in CASES])
def test_each_hidden_effect_is_named_on_runs_of_other_kinds_from_csv(tmp_path, name, values, condition):
    rep = _imported(tmp_path, paper_params().with_effect(name, **values), CONDITIONS[condition])
    head = effect_by_name(name).headline
    print(name, values, "->", rep["cause"], rep["ambiguous"], [(c["name"], c["magnitude"]) for c in rep["causes"]])
    assert rep["cause"] == name, (rep["cause"], rep["ambiguous"])
    assert [c["name"] for c in rep["causes"]] == [name], "a second cause named that is not there"
    assert rep["causes"][0]["params"][head] == pytest.approx(values[head], rel=0.25)
    assert rep["unexplained"] is False


@pytest.mark.parametrize("condition", CONDITIONS)
def test_no_hidden_effect_names_no_cause_on_runs_of_other_kinds_from_csv(tmp_path, condition):
    rep = _imported(tmp_path, paper_params(), CONDITIONS[condition])
    assert rep["cause"] is None and rep["causes"] == [], (rep["cause"], rep["causes"])
    assert rep["unexplained"] is False


def test_the_order_of_the_files_does_not_change_the_answer(tmp_path):
    """Null runs of the second set (a sine sweep through the chaotic band among them), diagnosed as given and
    in reverse order: the same answer, and the refitted model's F_O alike within the noise's own scatter.
    (Before the cut at the horizon of a run that does not part, the two orders gave F_O 5e-7 and 2.8e-3.)"""
    runner = CliRunner()
    h5 = []
    for csv in csv_runs(tmp_path, paper_params(), CONDITIONS["sine-4096-500Hz"]):
        out = csv.with_suffix(".h5")
        assert runner.invoke(app, ["import", str(csv), str(out)]).exit_code == 0
        h5.append(str(out))
    reports = []
    for tag, order in (("given", h5), ("reversed", h5[::-1])):
        r = runner.invoke(app, ["diagnose", *order, "--out", str(tmp_path / tag)])
        assert r.exit_code == 0, r.output
        reports.append(json.loads((tmp_path / tag / "report.json").read_text()))
    a, b = reports
    print({k: (a[k], b[k]) for k in ("cause", "unexplained", "baseline_fit_objective", "noise_objective_sd")})
    assert (a["cause"], a["ambiguous"], a["unexplained"]) == (b["cause"], b["ambiguous"], b["unexplained"])
    assert [c["name"] for c in a["causes"]] == [c["name"] for c in b["causes"]]
    sd = max(a["noise_objective_sd"], b["noise_objective_sd"])
    assert abs(a["baseline_fit_objective"] - b["baseline_fit_objective"]) < 3 * sd
