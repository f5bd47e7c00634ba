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


@pytest.fixture(scope="module")
def design_demo(tmp_path_factory):
    """rig demo --design once for the tests below: (its directory, its output)."""
    out = tmp_path_factory.mktemp("demo") / "design"
    # at 2 x real time (the default): at 20 x the host's lag before a command, times the speed, was fitted as an
    # armature lag and the loop named the wrong cause or none (docs/acquisition.md)
    result = CliRunner().invoke(app, ["demo", "--design", "--duration", "12", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out, result.output


@pytest.mark.slow  # two diagnoses, two designs, five acquisitions: some two minutes on two cores
def test_rig_demo_design_closes_the_loop(design_demo):
    out, output = design_demo
    page = (out / "index.html").read_text()
    for src in ("design.png", "design-I_b.png", "diagnosis-3/candidates.png", "diagnosis-4/candidates.png"):
        assert f'src="{src}"' in page and (out / src).stat().st_size > 10_000
    # precision is not accuracy: the page sets the refitted I_b beside the simulated rig's
    assert "the simulated rig's is 2.373e-06" in page and "standard errors away" in page
    from model.voltage import load_profile
    from pipeline.data.recording import read_recording

    # the designed run is what rig acquire recorded: its voltage stays within the proposed profile's range and
    # reaches its extremes (when, in device time, and which knots of a sine or ramp the host sets exactly,
    # depends on how often its loop turns faster than real time on a loaded machine; the extremes of a sine are
    # flat, so a tick off them is a fraction of a volt)
    designed = read_recording(out / "run-designed.h5")
    prof = load_profile(out / "next.toml")
    # from where the slew from 0 V reaches the profile's first level (the ramp in is the supply's, not the design's)
    first_level = next(u for u in prof.u_V if u != 0.0)
    start = int(np.argmax(np.abs(designed.voltage_V - first_level) < 0.0011))
    driven = designed.voltage_V[start:][designed.voltage_V[start:] != 0.0]
    lo, hi = min(prof.u_V[1:]), max(prof.u_V[1:])
    assert lo - 1e-3 <= driven.min() <= lo + 0.3 and hi - 0.3 <= driven.max() <= hi + 1e-3, (lo, hi)
    assert designed.time_s[-1] > 0.9 * float(prof.t_s[-1])   # recorded for as long as designed
    # the loop's premise: three runs at one voltage leave the case open, and the designed run settles it
    three = json.loads((out / "diagnosis-3" / "report.json").read_text())
    assert three["cause"] is None, output
    four = json.loads((out / "diagnosis-4" / "report.json").read_text())
    assert four["cause"] == "pivot-stribeck", output
    assert "right" in output


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason=(
    "known (issue 12): the refit gave 0.87, 1.34, 13, 240 (2026-12-22), 0.59 and 6.4 (2026-12-24, the paper's "
    "three steps) times the predicted standard error of I_b, and 8.3, 0.38 and 9.9 with three steps to -8 V "
    "(2026-12-24, later). Not the bound, and with the -8 V runs not the command lead either (the true model fits "
    "every run at the noise): I_b's column is the fit's smallest singular direction, where a linearised prediction "
    "from one proposed run is not the curvature a refit finds (docs/design.md)"))
def test_rig_demo_design_predicts_the_standard_error_of_I_b(design_demo):
    out, output = design_demo
    # the I_b run: the standard error a refit over the four runs gives is the one predicted, within 2x
    import re

    m = re.search(r"I_b standard error: (\S+) now, (\S+) predicted, (\S+) with the run recorded", output)
    before, predicted, recorded = (float(g) for g in m.groups())
    assert predicted < before and 0.5 < recorded / predicted < 2.0
