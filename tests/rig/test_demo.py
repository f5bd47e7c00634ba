"""`rig demo` end to end on short runs: the simulated rig's serial devices, identification, diagnosis, page."""
from __future__ import annotations

import json

from typer.testing import CliRunner

from rig.cli import app


def test_rig_demo_finds_a_hidden_phi_offset_and_writes_its_page(tmp_path):
    out = tmp_path / "demo"
    # one cause at most: the search for a second is the subject of tests/diagnosis (two hidden effects)
    args = ["demo", "--effect", "phi-offset", "--duration", "6", "--rounds", "1", "--speed", "20", "--max-causes", "1",
            "--out", str(out)]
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
