"""rig identify and rig compare on real HDF5 recordings, through the typer app."""
from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from model.params import NAMES, load_params, paper_params, save_params
from pipeline.data.recording import write_recording
from rig.cli import app
from tests.identify_helpers import PAPER_U0_V, off_by

PAPER_TOML = Path(__file__).resolve().parents[2] / "model" / "paper.toml"

TINY_FIT = """
[params]
held = [{held}]
[params.fitted]
K_M = {{ lower = 1e-3, upper = 1.0 }}   # N m/V
r   = {{ lower = 1e-3, upper = 0.5 }}   # m
[restart]
n_rounds = 2        # -
maxiter_full = 30   # -
maxiter_boot = 10   # -
[[stage]]
name = "first second"
duration_s = 1.0    # s
[[stage]]
name = "whole runs"
"""


@pytest.fixture(scope="module")
def files(tmp_path_factory, paper_recordings):
    d = tmp_path_factory.mktemp("cli")
    runs = []
    for rec, u0 in zip(paper_recordings(2.0), PAPER_U0_V):
        runs.append(write_recording(d / f"run{u0}.h5", rec))
    held = ", ".join(f'"{n}"' for n in NAMES if n not in ("K_M", "r"))
    fit = d / "fit.toml"
    fit.write_text(TINY_FIT.format(held=held))
    init = save_params(off_by(paper_params(), ["K_M", "r"], 0.1), d / "init.toml")
    return d, runs, fit, init


def test_identify_writes_a_parameter_set_with_the_paper_keys_and_a_report(files):
    d, runs, fit, init = files
    out = d / "fitted.toml"
    result = CliRunner().invoke(app, ["identify", *map(str, runs), "--init", str(init), "--fit", str(fit),
                                      "--out", str(out), "--report", str(d / "report")])
    assert result.exit_code == 0, result.output
    assert "stage 2/2 (whole runs) round 2/2" in result.output and "best F_O" in result.output
    assert "profile from meta.voltage_profile, initial state from meta.initial" in result.output
    fitted = load_params(out)
    with PAPER_TOML.open("rb") as fh:
        assert set(tomllib.loads(out.read_text())) == set(tomllib.load(fh))
    truth = paper_params()
    assert abs(fitted.K_M / truth.K_M - 1) < 0.01 and abs(fitted.r / truth.r - 1) < 0.01
    assert fitted.I_O == truth.I_O  # held
    for name in ("fit.png", "restarts.png", "identify.json"):
        assert (d / "report" / name).stat().st_size > 1000
    summary = json.loads((d / "report" / "identify.json").read_text())
    assert [p["name"] for p in summary["parameters"]] == ["K_M", "r"]
    assert len(summary["stages"]) == 2 and summary["stages"][1]["k"] == [0, 1, 2]

    # the output is not overwritten, and a finished fit's checkpoints are not silently reused
    again = CliRunner().invoke(app, ["identify", *map(str, runs), "--fit", str(fit), "--out", str(out)])
    assert again.exit_code == 2 and "exists" in again.output
    resumed = CliRunner().invoke(app, ["identify", *map(str, runs), "--init", str(init), "--fit", str(fit),
                                       "--out", str(out), "--resume", "--force", "--json", "-"])
    assert resumed.exit_code == 0, resumed.output
    assert load_params(out) == fitted
    # --json -: the numbers alone on standard output (the table on stderr), as in identify.json
    piped = json.loads(resumed.stdout)
    assert piped["parameters"] == summary["parameters"] and "best F_O" not in resumed.stdout
    assert "best F_O" in resumed.stderr or "parameter" in resumed.stderr
    assert summary["software"] == piped["software"] and summary["software"]["pendulum_rig"]


def test_identify_refuses_bad_inputs_with_one_line(files, tmp_path):
    d, runs, fit, init = files
    bad = tmp_path / "bad.toml"
    bad.write_text(fit.read_text().replace("maxiter_full = 30", "maxiter_full = -30"))
    result = CliRunner().invoke(app, ["identify", str(runs[0]), "--fit", str(bad), "--out", str(tmp_path / "o.toml")])
    assert result.exit_code == 2
    assert "bad.toml: restart.maxiter_full" in result.output
    result = CliRunner().invoke(app, ["identify", str(tmp_path / "nope.h5"), "--out", str(tmp_path / "o.toml")])
    assert result.exit_code == 2 and "nope.h5" in result.output
    assert not (tmp_path / "o.toml").exists()


def test_compare_prints_the_table_and_saves_json(files, tmp_path):
    d, runs, fit, init = files
    out = tmp_path / "cmp.json"
    result = CliRunner().invoke(app, ["compare", str(runs[0]), "--params", str(PAPER_TOML), "--transient", "0.5",
                                      "--out", str(out), "--report", str(tmp_path / "figs")])
    assert result.exit_code == 0, result.output
    assert "0-1 test K" in result.output and "mean crank speed" in result.output
    assert "not chaotic over this run" in result.output
    assert json.loads(out.read_text())["chaotic"] is False
    assert len(list((tmp_path / "figs").glob("*.png"))) == 5
    again = CliRunner().invoke(app, ["compare", str(runs[0]), "--json", str(out)])  # --out is its old name
    assert again.exit_code == 2 and "exists" in again.output
    piped = CliRunner().invoke(app, ["compare", str(runs[0]), "--params", str(PAPER_TOML), "--transient", "0.5",
                                     "--json", "-"])
    assert piped.exit_code == 0, piped.output
    assert json.loads(piped.stdout) == {**json.loads(out.read_text()), "software": json.loads(piped.stdout)["software"]}
    assert "0-1 test K" in piped.stderr
