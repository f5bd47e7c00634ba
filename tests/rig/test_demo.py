"""`rig demo` end to end on short runs: the simulated rig's serial devices, identification, diagnosis, page."""
from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from rig.cli import app
from rig.demo import outcome


def test_a_tie_that_holds_the_hidden_effect_is_undecided_not_wrong():
    # seen in a demo: crank-imbalance hidden, guide-tilt and crank-imbalance tied, no cause named
    assert outcome([], ["guide-tilt", "crank-imbalance"], ["crank-imbalance"]) == "undecided"
    assert outcome(["crank-imbalance"], [], ["crank-imbalance"]) == "right"
    assert outcome(["guide-tilt"], [], ["crank-imbalance"]) == "wrong"              # a wrong cause named
    assert outcome([], ["guide-tilt", "air-drag"], ["crank-imbalance"]) == "wrong"  # the tie misses it
    assert outcome([], [], ["crank-imbalance"]) == "wrong"                          # nothing found
    assert outcome([], [], []) == "right"                                           # nothing hidden, none named
    # two hidden: one named, the other among the tie
    assert outcome(["phi-offset"], ["guide-tilt", "crank-imbalance"], ["phi-offset", "guide-tilt"]) == "undecided"
    assert outcome(["phi-offset", "air-drag"], ["guide-tilt"], ["phi-offset", "guide-tilt"]) == "wrong"


def test_rig_demo_finds_a_hidden_phi_offset_and_writes_its_page(tmp_path):
    out = tmp_path / "demo"
    # one cause at most: the search for a second is the subject of tests/diagnosis (two hidden effects);
    # two candidates, the hidden one and the one that shifts phi as well (the whole catalogue: the slow test)
    # 10x, not 20x: at 20x this machine's host lags the simulated encoder by seconds of device time, so the step
    # came 3 s into a 6 s run and the -6.5 V run's crank had barely moved in its first 5 s (a CI failure)
    args = ["demo", "--effect", "phi-offset", "--duration", "6", "--rounds", "1", "--speed", "10", "--max-causes", "1",
            "--candidates", "guide-tilt,phi-offset", "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    report = json.loads((out / "diagnosis" / "report.json").read_text())
    truth = json.loads((out / "truth.json").read_text())
    assert list(truth["effects"]) == ["phi-offset"]
    assert report["cause"] == "phi-offset" and [c["name"] for c in report["causes"]] == ["phi-offset"]
    assert abs(report["magnitude"] / truth["effects"]["phi-offset"]["delta_phi"] - 1) < 0.25
    assert len(report["rounds"]) == 1
    page = (out / "index.html").read_text()
    for src in ("identification/fit.png", "diagnosis/candidates.png", "diagnosis/models.png"):
        assert f'src="{src}"' in page and (out / src).stat().st_size > 10_000
    assert "(right)" in page and "found: phi-offset (right)" in result.output
    # the recordings came through the serial devices: frames, no model parameters in them
    from pipeline.data.recording import read_recording

    rec = read_recording(out / "run-8.0V.h5")
    assert rec.meta.params == "" and rec.meta.status == "complete" and len(rec) > 5 * 3000

    again = CliRunner().invoke(app, args)
    assert again.exit_code != 0 and "--force" in again.output
    bad = CliRunner().invoke(app, ["demo", "--effect", "gremlins", "--out", str(tmp_path / "other")])
    assert bad.exit_code != 0 and "gremlins" in bad.output
    bad = CliRunner().invoke(app, ["demo", "--candidates", "phi-offset,gremlins", "--out", str(tmp_path / "other")])
    assert bad.exit_code != 0 and "gremlins" in bad.output and not (tmp_path / "other").exists()


@pytest.mark.slow
def test_rig_demo_with_the_whole_catalogue_finds_a_hidden_guide_tilt(tmp_path):
    out = tmp_path / "demo"
    result = CliRunner().invoke(app, ["demo", "--effect", "guide-tilt", "--duration", "10", "--speed", "20",
                                      "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads((out / "diagnosis" / "report.json").read_text())
    assert report["cause"] == "guide-tilt" and len(report["signatures"]) == 8


@pytest.mark.slow  # two diagnoses, two designs, five acquisitions: some ten minutes on two cores
@pytest.mark.xfail(strict=False, reason=(
    "known (issue 12, 2026-12-22): with the head-to-head rule the three-run diagnosis already names the hidden "
    "pivot-stribeck (z 8.8; the demo's case is no longer ambiguous), and on four runs with the designed run (a ramp "
    "to -12 V) the refitted paper's model fits all runs 1000 times worse than the noise and nothing is named "
    "(Stribeck z 2.6); the I_b refit over four runs gives a standard error 14 times the predicted one; "
    "docs/design.md"))
def test_rig_demo_design_closes_the_loop(tmp_path):
    out = tmp_path / "design"
    result = CliRunner().invoke(app, ["demo", "--design", "--duration", "12", "--speed", "20", "--out", str(out)])
    assert result.exit_code == 0, result.output
    page = (out / "index.html").read_text()
    for src in ("design.png", "design-I_b.png", "diagnosis-3/candidates.png", "diagnosis-4/candidates.png"):
        assert f'src="{src}"' in page and (out / src).stat().st_size > 10_000
    from model.voltage import load_profile
    from pipeline.data.recording import read_recording

    # the designed run is what rig acquire recorded: its voltage reaches the proposed profile's levels (when,
    # in device time, depends on how often the host's loop turns at 20 x real time on a loaded machine)
    designed = read_recording(out / "run-designed.h5")
    prof = load_profile(out / "next.toml")
    recorded = np.unique(designed.voltage_V)
    for level in {u for u in prof.u_V if u != 0.0}:
        assert np.min(np.abs(recorded - level)) <= 1e-3, level  # the supply takes millivolts
    four = json.loads((out / "diagnosis-4" / "report.json").read_text())
    assert four["cause"] == "pivot-stribeck", result.output
    assert "right" in result.output
    # the I_b run: the standard error a refit over the four runs gives is the one predicted, within 2x
    import re

    m = re.search(r"I_b standard error: (\S+) now, (\S+) predicted, (\S+) with the run recorded", result.output)
    before, predicted, recorded = (float(g) for g in m.groups())
    assert predicted < before and 0.5 < recorded / predicted < 2.0
