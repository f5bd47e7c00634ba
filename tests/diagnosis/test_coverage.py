"""What runs cannot tell apart, from their number and voltages (pipeline.diagnosis.coverage)."""
from __future__ import annotations

from model.params import paper_params
from model.voltage import VoltageProfile
from pipeline.data.runs import prepare_run
from pipeline.data.simulation import simulate_recording
from pipeline.diagnosis.coverage import coverage_notes, voltage_span_V
from pipeline.fit.config import paper_fit_config

P = paper_params()
CFG = paper_fit_config()


def run(u, duration_s=3.0, source=""):
    return prepare_run(simulate_recording(P, u, duration_s), CFG, source=source or f"{u}")


def test_runs_at_different_voltages_get_no_note():
    assert coverage_notes([run(-10.8), run(-8.0), run(-6.5)]) == ()


def test_two_runs_are_noted_and_three_at_one_voltage_are_noted():
    two = coverage_notes([run(-10.8), run(-6.5)])
    assert len(two) == 1 and "only 2 runs" in two[0]
    same = coverage_notes([run(-9.0), run(-9.2), run(-9.4)])
    assert len(same) == 1 and "between 9.00 and 9.40 V" in same[0] and "u sin(theta)" in same[0]
    both = coverage_notes([run(-9.0), run(-9.1)])
    assert len(both) == 2


def test_a_ramp_spans_its_voltages_and_counts_as_another_voltage():
    ramp = run(VoltageProfile.ramp(-6.0, -11.0, 0.0, 3.0), source="ramp")
    lo, hi = voltage_span_V(ramp)
    assert 6.0 < lo < 8.0 and 10.5 < hi <= 11.0   # the first second is the settling, left out
    assert coverage_notes([run(-10.8), run(-10.7), ramp]) == ()


def test_runs_recorded_on_the_simulated_rig_faster_than_2x_are_noted(tmp_path):
    # through the simulated rig's serial devices, as rig acquire --sim records them; 4 x, not 20 x: on a loaded
    # machine a host at 20 x read its frames late and sent the step after the end of a 2 s run (seen in CI)
    from pipeline.data.runs import load_runs
    from pipeline.diagnosis.coverage import simulated_speed
    from rig.acquire import acquire_sim
    from rig.config import load_rig_config
    from rig.demo import shipped_rig_config

    cfg = load_rig_config(shipped_rig_config())
    paths = []
    for speed, u in ((4.0, -10.8), (2.0, -8.0)):
        result, _ = acquire_sim(cfg, VoltageProfile.step(u), 3.0, tmp_path / f"run{speed:g}.h5", speed=speed)
        assert result.status == "complete", result.message
        paths.append(result.path)
    fast, slow = load_runs(paths, CFG)
    assert simulated_speed(fast) == 4.0 and simulated_speed(slow) == 2.0 and simulated_speed(run(-6.5)) is None
    (note,) = coverage_notes([fast, slow, run(-6.5)])
    assert "faster than real time: " in note and "run4.h5 (4 x)" in note and "run2.h5" not in note
    assert coverage_notes([slow, run(-6.5), run(-10.8)]) == ()
