"""Residual signatures in the angle domain and the noise level estimated from a recording."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.data.recording import EncoderResolution, Recording, RecordingMeta
from pipeline.diagnosis.residuals import (binned_mean, crank_harmonics, filter_noise_gain, noise_level,
                                run_residuals)
from pipeline.data.signals import angle_series


def _recording(theta, phi, t, encoder=None):
    return Recording(time_s=t, theta_rad=theta, phi_rad=phi, voltage_V=np.full_like(t, -9.0),
                     meta=RecordingMeta(source="import", sample_rate_hz=1 / (t[1] - t[0]), encoder=encoder))


def test_filter_noise_gain_matches_the_continuous_limit():
    # White noise of variance s^2 on samples every dt, differentiated and passed
    # through 1/(T s + 1)^2: output variance s^2 dt / (4 T^3) for dt << T.
    dt, T = 1 / 3124, 0.1
    assert filter_noise_gain(dt, T) == pytest.approx(math.sqrt(dt / (4 * T ** 3)), rel=0.05)


def test_noise_level_finds_white_noise_on_a_smooth_motion():
    rng = np.random.default_rng(1)
    t = np.arange(0, 20, 1 / 3124)
    theta = -8.0 * t + 0.3 * np.sin(11 * t)
    phi = 0.8 * np.sin(7.6 * t) + 0.2 * np.sin(23 * t)
    sig = 2e-3
    rec = _recording(theta + sig * rng.standard_normal(t.size), phi + sig * rng.standard_normal(t.size), t)
    nl = noise_level(rec)
    assert nl.phi_rad == pytest.approx(sig, rel=0.05)
    assert nl.theta_rad == pytest.approx(sig, rel=0.05)
    assert nl.omega_rad_s == pytest.approx(sig * math.sqrt((1 / 3124) / (4 * 0.1 ** 3)), rel=0.08)


def test_noise_level_is_at_least_the_quantisation_of_the_encoder():
    t = np.arange(0, 10, 1 / 3124)
    q = 2 * math.pi / 4096
    phi = np.floor(0.01 * np.sin(0.5 * t) / q) * q  # hovers over a few counts
    theta = np.floor((-8.0 * t) / q) * q
    rec = _recording(theta, phi, t, EncoderResolution(4096, 4096))
    nl = noise_level(rec)
    assert nl.phi_rad >= q / math.sqrt(12) * 0.999
    assert nl.phi_step_rad == pytest.approx(q)


def test_crank_harmonics_reads_amplitudes_at_their_orders():
    step = 0.01
    theta = np.arange(0, 200 * 2 * math.pi, step)
    r = 0.01 * np.cos(2 * theta + 0.3) + 0.004 * np.sin(5 * theta) + 0.002 * np.cos(0.5 * theta)
    h = crank_harmonics(r, step)
    for order, amp in ((2, 0.01), (5, 0.004), (0.5, 0.002)):
        i = np.argmin(np.abs(h.order - order))
        assert h.amplitude[i] == pytest.approx(amp, rel=0.02)
    quiet = (np.abs(h.order - 2) > 0.1) & (np.abs(h.order - 5) > 0.1) & (np.abs(h.order - 0.5) > 0.1)
    assert h.amplitude[quiet].max() < 1e-4


def test_binned_mean_recovers_a_function_of_the_crank_phase():
    rng = np.random.default_rng(2)
    x = rng.uniform(0, 2 * math.pi, 200_000)
    y = np.sin(x) + 0.1 * rng.standard_normal(x.size)
    b = binned_mean(x, y, np.linspace(0, 2 * math.pi, 37))
    # the bin mean of sin over a 10-degree bin is sin(centre) * sinc(half width)
    half = math.pi / 36
    np.testing.assert_allclose(b.mean, np.sin(b.centres) * math.sin(half) / half, atol=4 * b.sem.max())
    assert b.sem.max() < 0.003 and b.count.sum() == x.size


def test_run_residuals_of_a_known_discrepancy():
    t = np.arange(0, 30, 1 / 3124)
    theta = -9.0 * t
    phi_true = 0.7 * np.sin(7.0 * t)
    offset = 0.03
    exp = angle_series(t, theta, phi_true + offset + 0.002 * np.cos(3 * theta))
    sim = angle_series(t, theta, phi_true, direction=exp.direction, theta0_rad=exp.theta0_rad, n_points=len(exp))
    nl = noise_level(_recording(theta, phi_true + offset, t))
    res = run_residuals("run", exp, sim, nl, skip_rad=2 * math.pi)
    assert res.mean_phi_rad == pytest.approx(offset, abs=1e-4)
    i3 = np.argmin(np.abs(res.harmonics_phi.order - 3))
    assert res.harmonics_phi.amplitude[i3] == pytest.approx(0.002, rel=0.05)
    np.testing.assert_allclose(res.by_crank_phase_phi.mean, offset + 0.002 * np.cos(3 * res.by_crank_phase_phi.centres),
                               atol=3e-4)
    assert np.all(np.abs(res.omega_residual_rad_s) < 1e-9)


def test_run_residuals_needs_one_full_turn_after_the_start():
    from model.errors import RigError
    step = 2 * math.pi / 3124
    for turns, ok in ((1.9, False), (2.05, True)):
        theta = -np.arange(0, turns * 2 * math.pi, step)
        t = -theta / 9.0
        phi = 0.5 * np.sin(7.0 * t)
        exp = angle_series(t, theta, phi)
        sim = angle_series(t, theta, phi, direction=exp.direction, theta0_rad=exp.theta0_rad, n_points=len(exp))
        nl = noise_level(_recording(theta, phi, t))
        if ok:
            res = run_residuals("run", exp, sim, nl, skip_rad=2 * math.pi)
            assert np.all(res.by_crank_phase_phi.count > 0)
        else:
            with pytest.raises(RigError, match="one full turn after the first 1"):
                run_residuals("run", exp, sim, nl, skip_rad=2 * math.pi)


def test_what_is_left_is_judged_over_the_part_of_a_chaotic_run_the_model_can_predict():
    """A chaotic run: the model matches the recording to the noise for 5 s, its own motion's horizon, then the
    two part for good, as they must."""
    from dataclasses import replace

    from pipeline.diagnosis.noise import Remeasured, leftover
    from pipeline.diagnosis.residuals import NoiseLevel

    rng = np.random.default_rng(3)
    t = np.arange(0.0, 10.0, 1e-3)
    theta = -2.0 * math.pi * t
    phi_model = 0.8 * np.sin(3.0 * t)
    parted = np.where(t < 5.0, 0.0, 1e-3 * np.exp(4.0 * (t - 5.0)))   # grows from the noise, as chaos does
    noise = 1e-3
    model = angle_series(t, theta, phi_model)
    recording = angle_series(t, theta, phi_model + parted + noise * rng.standard_normal(t.size))
    level = NoiseLevel(theta_rad=0.0, phi_rad=noise, omega_rad_s=1.0, theta_step_rad=0.0, phi_step_rad=0.0)
    predictable = Remeasured(model, model, level, (0.0, 0.0))
    assert leftover("chaotic", recording, predictable).above_noise   # judged over the whole run
    chaotic = replace(predictable, predictable_s=5.0)
    judged = leftover("chaotic", recording, chaotic)
    assert not judged.above_noise and judged.predictable_s == 5.0, judged
    # a model wrong from the start is still seen as wrong within its horizon
    wrong = leftover("wrong", angle_series(t, theta, phi_model + 0.02 * np.sin(t) + parted), chaotic)
    assert wrong.above_noise and wrong.phi_systematic_rad > 5 * noise


def test_a_chaotic_motion_is_predictable_for_a_while_and_a_periodic_one_for_the_whole_run():
    """The twin one encoder count apart: at -9.6 V (the chaotic band of Fig. 7) it parts within the run; at -6.5 V
    (a periodic orbit) never."""
    from model.params import paper_params
    from model.voltage import VoltageProfile
    from pipeline.data.runs import prepare_run
    from pipeline.data.simulation import simulate_recording
    from pipeline.diagnosis.noise import remeasure
    from pipeline.fit.config import paper_fit_config

    P, cfg = paper_params(), paper_fit_config()
    horizons = {}
    for u in (-9.6, -6.5):
        rec = simulate_recording(P, VoltageProfile.step(u), 30.0, rate_hz=1000.0,
                                 encoder=EncoderResolution(4096, 4096), hide_model=True)
        run = prepare_run(rec, cfg, source=f"{u} V")
        horizons[u] = remeasure(run, cfg, P).predictable_s
    assert 1.0 < horizons[-9.6] < 30.0, horizons
    assert horizons[-6.5] == math.inf, horizons
