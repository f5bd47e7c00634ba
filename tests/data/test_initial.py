"""The rig's state at a recording's first sample, as the encoders read it (pipeline.data.initial)."""
from dataclasses import replace

import numpy as np
import pytest

from model.params import paper_params
from model.voltage import VoltageProfile
from pipeline.data.initial import read_initial_state
from pipeline.data.recording import AcquisitionStats, EncoderResolution, InitialConditions
from pipeline.data.runs import prepare_run
from pipeline.data.simulation import simulate_recording
from pipeline.fit.config import paper_fit_config

RATE = 3124.0
Q = 2 * np.pi / 4096


def test_the_initial_state_is_a_line_unless_the_encoder_held_within_a_count():
    t = np.arange(100) / RATE
    ic = read_initial_state(t, 0.3 - 2.0 * t, -0.1 + 0.5 * t)
    assert (ic.theta_rad, ic.phi_rad) == (0.3, -0.1)
    assert ic.theta_dot_rad_s == pytest.approx(-2.0, rel=1e-9) and ic.phi_dot_rad_s == pytest.approx(0.5, rel=1e-9)
    assert read_initial_state(t[:1], t[:1], t[:1]) is None
    # at rest on a count boundary, phi's reading flips by one count within the window and theta's holds: the line
    # through that flip (0.05 rad/s) is the encoder's, not a motion
    t = np.arange(int(0.02 * RATE) + 1) / RATE
    phi = np.where(t < 0.006, -0.5 * Q, 0.5 * Q)
    loose = read_initial_state(t, np.full(len(t), 1.5 * Q), phi)
    assert abs(loose.phi_dot_rad_s) > 0.02   # without the resolution, what a line says
    ic = read_initial_state(t, np.full(len(t), 1.5 * Q), phi, counts_per_rev=(4096, 4096))
    assert (ic.theta_dot_rad_s, ic.phi_dot_rad_s) == (0.0, 0.0)
    assert ic.theta_rad == pytest.approx(1.5 * Q) and abs(ic.phi_rad) < 0.5 * Q
    moving = read_initial_state(t, 0.3 - 2.0 * t, phi + 0.5 * t, counts_per_rev=(4096, 4096))   # a turning crank
    assert moving.theta_dot_rad_s == pytest.approx(-2.0) and moving.theta_rad == 0.3


def test_a_recording_whose_stored_start_moves_where_its_encoders_held_is_read_at_rest():
    """What acquisitions before 2026-12-22 stored: a line through a count's flicker, 0.054 rad/s at rest."""
    cfg = paper_fit_config()
    lead_in = VoltageProfile.steps([0.0, 0.1], [0.0, -10.8])   # as rig acquire: at rest at 0 V, then the step
    rec = simulate_recording(paper_params(), lead_in, 1.0, encoder=EncoderResolution(4096, 4096), hide_model=True)
    assert rec.meta.initial.theta_dot_rad_s == rec.meta.initial.phi_dot_rad_s == 0.0
    assert prepare_run(rec, cfg).initial_rule == "meta.initial"   # a start at rest is left as stored
    ic = rec.meta.initial
    flicker = InitialConditions(ic.theta_rad, ic.phi_rad, -0.054, 0.054)
    simulated = replace(rec, meta=replace(rec.meta, initial=flicker))
    assert prepare_run(simulated, cfg).initial[2:] == (-0.054, 0.054)   # a simulation's start is its own
    old = replace(rec, meta=replace(rec.meta, source="hardware", initial=flicker,
                                    stats=AcquisitionStats(frames=len(rec), crc_failures=0, lost_frames=0, gaps=0)))
    run = prepare_run(old, cfg)
    assert run.initial[2:] == (0.0, 0.0)
    assert run.initial_rule == "meta.initial, theta and phi read again at rest"
    assert any("did not move by more than one count" in n for n in run.notes)
    # the window's mean of what the encoder read: within a count of where the rig was (-pi/2 and 0, on boundaries)
    assert abs(run.initial[0] + np.pi / 2) <= Q and abs(run.initial[1]) <= Q
    # a stored speed the encoders did show is kept: a recording that starts with the crank turning
    turning = simulate_recording(paper_params(), -10.8, 1.0, encoder=EncoderResolution(4096, 4096), hide_model=True,
                                 y0=(-np.pi / 2, 0.0, -9.0, 0.0))
    turning = replace(turning, meta=replace(turning.meta, source="hardware", stats=old.meta.stats))
    kept = prepare_run(turning, cfg)
    assert kept.initial_rule == "meta.initial" and kept.initial[2] == turning.meta.initial.theta_dot_rad_s
