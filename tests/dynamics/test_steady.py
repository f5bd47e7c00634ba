"""Steady states of the simulator and of recordings, and the commands that report them."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from model.errors import RigError
from model.integrate import simulate
from model.params import paper_params
from pipeline.data.recording import EncoderResolution, write_recording
from pipeline.data.simulation import simulate_recording
from pipeline.dynamics.steady import mean_crank_speed, recording_orbit, settle, steady_orbit
from rig.cli import app

P = paper_params()
runner = CliRunner()


def test_settle_keeps_exactly_the_revolutions_asked_for_after_the_transient():
    s = settle(P, -10.5, None, transient_s=50.0, revolutions=40)
    assert len(s.sections) == 40
    assert s.sections.t[0] > 50.0
    # crossings of successive multiples of 2 pi, backwards at negative u0
    assert np.array_equal(np.diff(s.sections.k), -np.ones(39))
    # the same points as one plain simulation over the same span
    ref = simulate(P, -10.5, t_span=(0.0, 50.0), rate_hz=0)
    ref = simulate(P, -10.5, y0=ref.y_final, t_span=(50.0, s.t_final_s), rate_hz=0).sections
    assert np.allclose(ref.phi[:40], s.sections.phi, atol=1e-7)
    # without a transient the first revolutions are kept
    assert len(settle(P, -10.5, None, transient_s=0.0, revolutions=32).sections) == 32


def test_a_crank_that_does_not_turn_is_a_clear_error():
    with pytest.raises(RigError, match="does not turn"):
        settle(P, -0.5, None, transient_s=20.0, revolutions=40)
    with pytest.raises(RigError) as e:
        settle(P, -9.0, None, transient_s=10.0, revolutions=2)
    assert e.value.field == "revolutions"


def test_mean_crank_speed_is_revolutions_over_time():
    class S:  # 10 revolutions backwards in 5 s
        t = np.linspace(0.0, 5.0, 11)
        k = -np.arange(11)

    assert mean_crank_speed(S) == pytest.approx(-2 * np.pi * 10 / 5.0)


def test_the_orbit_at_minus_10_5_volts_is_period_3_as_in_fig_4():
    o = steady_orbit(P, -10.5, transient_s=300.0, revolutions=300, sample_s=60.0)
    assert (o.kind, o.period) == ("periodic", 3)             # paper Sect. 4.1
    assert abs(o.K) < 0.1
    assert o.phi_rad.size == int(60.0 * 3124.0) + 1 and o.spectrum is not None
    # all spectral peaks on harmonics of a third of the revolution rate
    assert "all peaks on harmonics of f_crank/3" in o.state.reason
    s = o.summary()
    assert (s["class"], s["period"]) == ("periodic", 3) and isinstance(s["K"], float)


def test_a_recording_gives_the_same_verdict_through_the_encoder(tmp_path):
    """-10.5 V simulated, quantised to 4096 counts: still period 3, the points within encoder noise."""
    rec = simulate_recording(P, -10.5, 260.0, encoder=EncoderResolution(4096, 4096))
    o = recording_orbit(rec, transient_s=100.0)
    assert (o.kind, o.period) == ("periodic", 3)
    assert o.notes and "revolutions" in o.notes[0]          # fewer than 1000: said so
    exact = simulate(P, -10.5, t_span=(0.0, 260.0), rate_hz=0).sections
    exact_phi = exact.phi[exact.t > 100.0]
    n = min(len(exact_phi), len(o.sections.phi)) - 1
    # the Savitzky-Golay slope and the crossing interpolation keep phi within ~2 counts
    assert np.max(np.abs(o.sections.phi[:n] - exact_phi[:n])) < 2 * 2 * np.pi / 4096
    with pytest.raises(RigError, match="transient"):
        recording_orbit(rec, transient_s=300.0)


# ------------------------------------------------------------------ the CLI

def test_rig_orbit_writes_json_and_figure(tmp_path):
    js, png = tmp_path / "o.json", tmp_path / "o.png"
    args = ["orbit", "--u0", "-10.5", "--transient", "300", "--revolutions", "300", "--sample", "30",
            "--json", str(js), "--plot", str(png)]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "periodic, period 3" in r.output
    d = json.loads(js.read_text())
    assert d["class"] == "periodic" and d["period"] == 3 and isinstance(d["K"], float)
    assert png.stat().st_size > 10_000
    r = runner.invoke(app, args)                            # exists: refused, nothing computed
    assert r.exit_code == 2 and "exists" in r.output


def test_rig_orbit_period_1_has_null_k(tmp_path):
    js = tmp_path / "o.json"
    r = runner.invoke(app, ["orbit", "--u0", "-8.25", "--transient", "300", "--revolutions", "100",
                            "--json", str(js)])
    assert r.exit_code == 0, r.output
    d = json.loads(js.read_text())
    assert (d["class"], d["period"], d["K"]) == ("periodic", 1, None)


def test_rig_chaos_and_portrait_on_a_recording(tmp_path):
    rec = tmp_path / "run.h5"
    write_recording(rec, simulate_recording(P, -10.5, 200.0, encoder=EncoderResolution(4096, 4096)))
    js = tmp_path / "c.json"
    r = runner.invoke(app, ["chaos", str(rec), "--transient", "100", "--json", str(js)])
    assert r.exit_code == 0, r.output
    assert "K =" in r.output and "periodic, period 3" in r.output
    assert json.loads(js.read_text())["period"] == 3
    # --json -: the JSON alone on standard output, the human lines on standard error
    r = runner.invoke(app, ["chaos", str(rec), "--transient", "100", "--json", "-"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["period"] == 3 and "mean crank speed" in r.stderr and "mean crank speed" not in r.stdout
    from importlib import metadata
    assert d["software"]["libraries"].startswith(f"numpy {metadata.version('numpy')}, scipy {metadata.version('scipy')}")
    png = tmp_path / "p.png"
    r = runner.invoke(app, ["portrait", str(rec), "--transient", "100", "--out", str(png)])
    assert r.exit_code == 0, r.output
    assert png.stat().st_size > 10_000
    r = runner.invoke(app, ["chaos", str(tmp_path / "missing.h5")])
    assert r.exit_code == 2 and "missing.h5" in r.output


def test_rig_bifurcation_writes_table_sections_and_figure(tmp_path):
    args = ["bifurcation", "--out", str(tmp_path), "--u0-min", "-10.6", "--u0-max", "-10.5",
            "--step", "0.05", "--direction", "both", "--transient", "50", "--start-transient", "100",
            "--revolutions", "60", "--segment", "2", "--overlap", "1", "--workers", "2"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["bifurcation.png", "sweep-down.csv", "sweep-down.h5", "sweep-up.csv", "sweep-up.h5"]
    up = pd.read_csv(tmp_path / "sweep-up.csv")
    assert up["u0_V"].tolist() == [-10.6, -10.55, -10.5]
    assert pd.read_csv(tmp_path / "sweep-down.csv")["u0_V"].tolist() == [-10.5, -10.55, -10.6]
    assert "simulated s per wall s" in r.output
    r = runner.invoke(app, args)
    assert r.exit_code == 2 and "exists" in r.output
    r = runner.invoke(app, args[:-2] + ["--direction", "sideways"])
    assert r.exit_code == 2 and "--direction" in r.output
    r = runner.invoke(app, ["bifurcation", "--out", str(tmp_path / "nowhere")])
    assert r.exit_code == 2 and "directory does not exist" in r.output


def test_rig_map(tmp_path):
    r = runner.invoke(app, ["map", "--out", str(tmp_path), "--param", "M_B", "--values", "0.002,0.0025",
                            "--u0-min", "-10.6", "--u0-max", "-10.55", "--step", "0.05",
                            "--transient", "50", "--start-transient", "100", "--revolutions", "60"])
    assert r.exit_code == 0, r.output
    t = pd.read_csv(tmp_path / "map.csv")
    assert t["M_B"].tolist() == [0.002, 0.002, 0.0025, 0.0025]
    assert (tmp_path / "map.png").stat().st_size > 10_000
    r = runner.invoke(app, ["map", "--out", str(tmp_path), "--param", "M_B", "--values", "x", "--force"])
    assert r.exit_code == 2 and "--values" in r.output


def test_rig_bifurcation_on_a_dask_scheduler(tmp_path):
    """--scheduler ADDRESS: the same sweep through a Dask cluster (here a local one)."""
    import distributed      # in the test extra

    base = ["bifurcation", "--u0-min", "-10.6", "--u0-max", "-10.55", "--step", "0.05",
            "--transient", "50", "--start-transient", "100", "--revolutions", "60",
            "--segment", "1", "--overlap", "1"]
    (tmp_path / "local").mkdir()
    (tmp_path / "dask").mkdir()
    assert runner.invoke(app, base + ["--out", str(tmp_path / "local")]).exit_code == 0
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        r = runner.invoke(app, base + ["--out", str(tmp_path / "dask"),
                                       "--scheduler", cluster.scheduler_address])
    assert r.exit_code == 0, r.output
    a = pd.read_csv(tmp_path / "local" / "sweep-up.csv")
    b = pd.read_csv(tmp_path / "dask" / "sweep-up.csv")
    pd.testing.assert_frame_equal(a, b)
