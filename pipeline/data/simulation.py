"""Simulations as recordings: the model's output written the way the rig records a run.

A simulated run and a measured one must be interchangeable downstream (the
filter, the fit, the chaos tools, the diagnosis all read a
``pipeline.data.recording.Recording``), so simulations go through here to become
recordings: same series, same metadata, and optionally the same encoder
quantisation as the rig.
"""
from __future__ import annotations

import math

import numpy as np

from model.effects import measured_state
from model.integrate import PAPER_RATE_HZ, SimResult, simulate
from model.params import Params, params_to_toml
from model.voltage import VoltageProfile, as_profile
from pipeline.data.recording import EncoderResolution, InitialConditions, Recording, RecordingMeta


def quantise(angle_rad: np.ndarray, counts_per_rev: int) -> np.ndarray:
    """Encoder counts (int64) for an angle: floor(angle / (2 pi) * counts_per_rev), as an incremental encoder.

    :func:`reading` turns them back into the angle at the middle of the count.
    """
    return np.floor(np.asarray(angle_rad) * (counts_per_rev / (2 * math.pi))).astype(np.int64)


def reading(counts: np.ndarray, counts_per_rev: int) -> np.ndarray:
    """The angle in rad an encoder count stands for: the middle of the count (unbiased)."""
    return (counts + 0.5) * (2 * math.pi / counts_per_rev)


def recording_from_simulation(res: SimResult, encoder: EncoderResolution | None = None, *,
                              hide_model: bool = False) -> Recording:
    """The simulation as a recording; with ``encoder``, theta and phi quantised to its counts.

    The metadata carry the voltage profile (JSON), the initial state as the
    encoders read it and, unless ``hide_model``, the parameter set (TOML). With ``hide_model`` the recording looks like one from the rig:
    no parameters, and the initial state as the encoders read it (the first
    sample's angles, the velocities the run was started with), so that a
    diagnosis tried on it learns nothing but what the data say.
    """
    theta, phi = res.theta, res.phi
    counts = {}
    if encoder is not None:
        ct = quantise(theta, encoder.theta_counts_per_rev)
        cp = quantise(phi, encoder.phi_counts_per_rev)
        theta = reading(ct, encoder.theta_counts_per_rev)
        phi = reading(cp, encoder.phi_counts_per_rev)
        counts = dict(theta_counts=ct, phi_counts=cp)
    # meta.initial is the state as the encoders read it (docs/format.md): with the model hidden,
    # the first (quantised) sample at the speeds the run started with, as an acquisition knows it
    if hide_model:
        initial = InitialConditions(float(theta[0]), float(phi[0]), float(res.y0[2]), float(res.y0[3]))
    else:
        initial = InitialConditions(*(float(v) for v in measured_state(res.params, res.y0[:4])))
    meta = RecordingMeta(
        source="simulated",
        sample_rate_hz=res.rate_hz,
        voltage_profile=res.profile.to_json(),
        initial=initial,
        encoder=encoder,
        params="" if hide_model else params_to_toml(res.params),
    )
    return Recording(time_s=res.t, theta_rad=theta, phi_rad=phi, voltage_V=res.voltage, meta=meta, **counts)


def simulate_recording(params: Params, u: float | VoltageProfile, duration_s: float, *, y0=None,
                       rate_hz: float = PAPER_RATE_HZ, encoder: EncoderResolution | None = None,
                       progress=None, hide_model: bool = False) -> Recording:
    """Simulate ``duration_s`` seconds from t = 0 (u in V or a profile; y0 in rad, rad/s) as a recording."""
    res = simulate(params, as_profile(u), y0=y0, t_span=(0.0, float(duration_s)), rate_hz=rate_hz,
                   progress=progress)
    if not res.success:
        from model.errors import RigError

        raise RigError(f"the simulation {res.message} at t = {res.t_final:.3f} s", field="params")
    return recording_from_simulation(res, encoder, hide_model=hide_model)
