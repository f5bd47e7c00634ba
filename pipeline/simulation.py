"""Simulations as recordings: the model's output written the way the rig records a run.

A simulated run and a measured one must be interchangeable downstream (the
filter, the fit, the chaos tools, the diagnosis all read a
``pipeline.recording.Recording``), so simulations go through here to become
recordings: same series, same metadata, and optionally the same encoder
quantisation as the rig.
"""
from __future__ import annotations

import math

import numpy as np

from model.integrate import PAPER_RATE_HZ, SimResult, simulate
from model.params import Params, params_to_toml
from model.voltage import VoltageProfile, as_profile
from pipeline.recording import EncoderResolution, InitialConditions, Recording, RecordingMeta


def quantise(angle_rad: np.ndarray, counts_per_rev: int) -> np.ndarray:
    """Encoder counts (int64) for an angle: floor(angle / (2 pi) * counts_per_rev), as an incremental encoder."""
    return np.floor(np.asarray(angle_rad) * (counts_per_rev / (2 * math.pi))).astype(np.int64)


def recording_from_simulation(res: SimResult, encoder: EncoderResolution | None = None) -> Recording:
    """The simulation as a recording; with ``encoder``, theta and phi quantised to its counts.

    The metadata carry the parameter set (TOML), the voltage profile (JSON) and
    the physical initial state given to the simulator.
    """
    theta, phi = res.theta, res.phi
    counts = {}
    if encoder is not None:
        ct = quantise(theta, encoder.theta_counts_per_rev)
        cp = quantise(phi, encoder.phi_counts_per_rev)
        theta = ct * (2 * math.pi / encoder.theta_counts_per_rev)
        phi = cp * (2 * math.pi / encoder.phi_counts_per_rev)
        counts = dict(theta_counts=ct, phi_counts=cp)
    meta = RecordingMeta(
        source="simulated",
        sample_rate_hz=res.rate_hz,
        voltage_profile=res.profile.to_json(),
        initial=InitialConditions(*(float(v) for v in res.y0[:4])),
        encoder=encoder,
        params=params_to_toml(res.params),
    )
    return Recording(time_s=res.t, theta_rad=theta, phi_rad=phi, voltage_V=res.voltage, meta=meta, **counts)


def simulate_recording(params: Params, u: float | VoltageProfile, duration_s: float, *, y0=None,
                       rate_hz: float = PAPER_RATE_HZ, encoder: EncoderResolution | None = None,
                       progress=None) -> Recording:
    """Simulate ``duration_s`` seconds from t = 0 (u in V or a profile; y0 in rad, rad/s) as a recording."""
    res = simulate(params, as_profile(u), y0=y0, t_span=(0.0, float(duration_s)), rate_hz=rate_hz,
                   progress=progress)
    if not res.success:
        from model.errors import RigError

        raise RigError(f"the simulation {res.message} at t = {res.t_final:.3f} s", field="params")
    return recording_from_simulation(res, encoder)
