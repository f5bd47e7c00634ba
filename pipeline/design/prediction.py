"""What a model predicts the rig will record under a profile not yet run, noise included.

The prediction goes through the same path as a recording: the model's motion
read by the encoders (quantised at mid-count, after the white read noise the
recorded runs show), then :func:`pipeline.data.runs.prepare_run` (filter,
angle grid of Eq. 8). So a designed run is judged with the numbers the
diagnosis will use on it once recorded.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from model.errors import RigError
from model.params import Params
from model.voltage import VoltageProfile
from pipeline.data.noise import measure, recording_steps
from pipeline.data.runs import Run, on_grid, prepare_run
from pipeline.data.signals import AngleSeries
from pipeline.data.simulation import simulate_recording
from pipeline.design.families import COMMAND_JITTER_S
from pipeline.diagnosis.noise import remeasure
from pipeline.diagnosis.validation import GROWTH, predictable_seconds, twin_apart
from pipeline.fit.config import FitConfig

__all__ = ["NoiseModel", "noise_model", "Prediction", "predict", "predictable_seconds", "late_command_seconds",
           "PAPER_START", "GROWTH"]

PAPER_START = (-math.pi / 2, 0.0, 0.0, 0.0)
"""The runs' start: crank at -pi/2 rad, pendulum hanging, at rest (rad, rad, rad/s, rad/s)."""



@dataclass(frozen=True)
class NoiseModel:
    """How the rig reads angles: encoder steps (rad, None: not quantised) after white noise (rad)."""

    theta_step_rad: float | None
    phi_step_rad: float | None
    theta_sigma_rad: float
    phi_sigma_rad: float
    rate_hz: float

    def read(self, theta_rad, phi_rad, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The angles as the encoders would record them."""
        rng = np.random.default_rng(seed)
        return (measure(theta_rad, self.theta_step_rad, self.theta_sigma_rad, rng),
                measure(phi_rad, self.phi_step_rad, self.phi_sigma_rad, rng))


def noise_model(run: Run, config: FitConfig, params: Params) -> NoiseModel:
    """The noise of a recorded run: its encoder steps and the white noise that matches it under ``params``."""
    rm = remeasure(run, config, params)
    if rm is None:
        raise RigError("the model's simulation of this run fails: cannot measure its noise", path=run.source,
                       field="params")
    steps = recording_steps(run.recording)
    return NoiseModel(steps[0], steps[1], rm.extra_noise_rad[0], rm.extra_noise_rad[1], run.rate_hz)


@dataclass(frozen=True, eq=False)
class Prediction:
    """A model's run under a profile: the clean motion as a run, and its noisy reading on the same angle grid."""

    run: Run                 # the clean motion, prepared as a recording is (the rivals are fitted against it)
    measured: AngleSeries    # the same motion read through the noise model, on run.series's grid
    noisy_run: Run           # the noisy reading prepared as a recording: what the rig would give
    horizon_s: float         # how long the motion stays predictable (inf: all of it); the series end there
    late_s: float = math.inf  # how long commands a few ms late leave it unchanged (inf: all of it), s

    @property
    def clean(self) -> AngleSeries:
        return self.run.series


def late_command_seconds(run: Run, config: FitConfig, params: Params, count_rad: float | None, jitter_s: float,
                         seed: int = 0) -> float:
    """How long (s) the model's motion on the run's angle grid stays within GROWTH encoder counts (``count_rad``)
    of the same motion with each change of the voltage up to ``jitter_s`` late (drawn uniformly, ``seed``);
    inf: the whole run.

    The recording gives the times the commands were sent, not when the motor
    got them, and the lateness varies from one command to the next. Where
    the voltage keeps changing under a swinging pendulum, or changes again
    in a sensitive regime, a few ms of it move phi by far more than the
    noise: seen, a sine sweep of -4 to -11 V that the true model, driven by
    the recorded commands, fitted 5000 times worse than when driven by the
    voltages applied (docs/design.md). A profile delayed as a whole from
    rest only shifts the motion in time, which the angle grid does not see.
    """
    if not jitter_s > 0:
        return math.inf
    prof = run.profile
    times, where = np.unique(np.asarray(prof.t_s), return_inverse=True)   # a step's two knots move together
    late = np.maximum.accumulate(times + np.random.default_rng(seed).uniform(0.0, jitter_s, times.size))
    jittered = VoltageProfile(tuple(late[where]), prof.u_V, prof.before_V)
    return twin_apart(run, config, params, run.series, count_rad, u=jittered)[0]


def predict(params: Params, profile: VoltageProfile, duration_s: float, config: FitConfig, noise: NoiseModel, *,
            seed: int = 0, source: str = "designed", command_jitter_s: float = COMMAND_JITTER_S) -> Prediction | None:
    """What the rig would record under ``profile`` for ``duration_s`` s if ``params`` were the truth.

    Starts at :data:`PAPER_START`. None if the simulation fails or the crank
    turns less than two revolutions (too little to compare). The prediction
    ends at its horizon: where a start one count away, or commands up to
    ``command_jitter_s`` s late, move it by GROWTH counts.
    """
    try:
        rec = simulate_recording(params, profile, duration_s, y0=PAPER_START, rate_hz=noise.rate_hz,
                                 hide_model=True)
        run = prepare_run(rec, config, source=source)
    except (RigError, ValueError):
        return None
    if run.series.length_rad < 4 * math.pi:
        return None
    th, ph = noise.read(rec.theta_rad, rec.phi_rad, seed)
    try:
        noisy = prepare_run(replace(rec, theta_rad=th, phi_rad=ph), config, source=source)
    except (RigError, ValueError):
        return None
    measured = on_grid(run, run.series, rec.time_s, th, ph, config)
    # beyond the horizon a parameter change the size of its standard error no longer changes the run in
    # proportion, so neither a separation nor a Fisher information computed along it would hold
    late = late_command_seconds(run, config, params, noise.phi_step_rad, command_jitter_s)
    horizon = min(predictable_seconds(run, config, params, run.series, noise.phi_step_rad), late)
    if horizon < duration_s:
        try:
            cut = run.series.first_seconds(horizon)
            run = replace(run, series=cut)
            measured = measured.prefix(len(cut))
            noisy = replace(noisy, series=noisy.series.first_seconds(horizon))
        except RigError:
            return None
        if cut.length_rad < 4 * math.pi:
            return None
    return Prediction(run, measured, noisy, horizon, late)
