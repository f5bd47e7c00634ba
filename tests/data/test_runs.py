"""Runs prepared from recordings with lost samples: a few lost frames are bridged, a stall cuts the run."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from model.errors import RigError
from model.params import paper_params
from pipeline.data.recording import EncoderResolution
from pipeline.data.runs import first_harmful_gap, prepare_run
from pipeline.data.simulation import simulate_recording
from pipeline.fit.config import paper_fit_config

CFG = paper_fit_config()


@pytest.fixture(scope="module")
def recording():
    return simulate_recording(paper_params(), -8.0, 6.0, encoder=EncoderResolution(4096, 4096))


def _without(rec, drop):
    keep = np.ones(len(rec), dtype=bool)
    keep[drop] = False
    return replace(rec, time_s=rec.time_s[keep], theta_rad=rec.theta_rad[keep], phi_rad=rec.phi_rad[keep],
                   voltage_V=rec.voltage_V[keep], theta_counts=rec.theta_counts[keep],
                   phi_counts=rec.phi_counts[keep])


def test_single_lost_frames_are_bridged_and_the_run_kept_whole(recording):
    rng = np.random.default_rng(0)
    drop = rng.choice(np.arange(10, len(recording) - 10), size=len(recording) // 20, replace=False)
    rec = _without(recording, drop)  # 5 % of the frames lost, one or two at a time
    assert first_harmful_gap(rec) is None
    run = prepare_run(rec, CFG, source="lossy")
    whole = prepare_run(recording, CFG, source="whole")
    assert len(run.series) == len(whole.series)
    # bridged to well within a count: the angle grid's phi is the lossless one's
    assert np.max(np.abs(run.series.phi_rad - whole.series.phi_rad)) < 2 * np.pi / 4096
    assert not any("missing" in n for n in run.notes)


def test_a_stall_of_the_stream_cuts_the_run_where_it_began(recording):
    t = recording.time_s
    stall = np.flatnonzero((t > 3.0) & (t < 3.3))  # 0.3 s of frames lost
    rec = _without(recording, stall)
    gap = first_harmful_gap(rec)
    assert gap is not None and gap.t_start_s == pytest.approx(3.0, abs=1e-3)
    assert gap.error_rad > gap.limit_rad == pytest.approx(2 * np.pi / 4096)
    run = prepare_run(rec, CFG, source="stalled")
    assert run.end_s == pytest.approx(3.0, abs=1e-3)
    assert run.series.t_s[run.series.n_reached - 1] <= 3.0 + 1e-9
    assert any("missing from t = 3.0" in n and "analysed up to the gap" in n for n in run.notes)


def test_a_stall_in_the_first_second_is_refused_with_the_file_and_the_time(recording):
    t = recording.time_s
    rec = _without(recording, np.flatnonzero((t > 0.5) & (t < 0.8)))
    with pytest.raises(RigError, match=r"missing from t = 0\.5.*record it again") as err:
        prepare_run(rec, CFG, source="early.h5")
    assert err.value.path is not None and "early.h5" in str(err.value.path) and err.value.field == "time_s"


def test_a_profile_read_from_the_samples_of_a_run_at_rest_starts_from_0_V():
    """The drive starts with a run that starts at rest: with an armature time constant in the model, the
    simulation of the imported run is the simulation of the recorded one (before: the current started settled at
    the first sample's voltage, a torque impulse the rig never had)."""
    from model.integrate import simulate
    from model.voltage import VoltageProfile

    params = paper_params().with_effect("motor-inductance", tau_e=0.02)
    rec = simulate_recording(params, VoltageProfile.steps((0.0, 1.5), (-7.0, -10.0)), 3.0, rate_hz=1000.0)
    stored = prepare_run(rec, CFG, source="stored")
    read = prepare_run(replace(rec, meta=replace(rec.meta, voltage_profile="")), CFG, source="read")
    assert read.profile_rule.startswith("voltage_V samples") and read.profile.before_V == 0.0
    a, b = (simulate(**r.job(params, (0.0, 3.0), rtol=1e-9, atol=1e-9)) for r in (stored, read))
    # the step at 1.5 s is a ramp over one sample interval in the one read from the samples
    assert np.max(np.abs(a.phi - b.phi)) < 2 * np.pi / 4096
