"""The measurement's noise floor: a model's simulation seen through the rig's encoders once more.

- :func:`remeasure`: the simulation clean and re-measured (quantised, with
  noise matched to the recording): their difference is the noise floor of
  the run's residual;
- :func:`noise_objective`: F_O of that noise alone and its scatter, the floor
  of any fit;
- :func:`leftover`: the systematic part of a model's residual against it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from model.params import Params
from pipeline.data.noise import measure, recording_steps, white_noise_sigma
from pipeline.data.runs import Run, on_grid
from pipeline.data.signals import AngleSeries
from pipeline.diagnosis.residuals import NoiseLevel
from pipeline.diagnosis.validation import predictable_seconds, revolution_sums
from pipeline.fit.config import FitConfig
from pipeline.fit.least_squares import integrated_autocorrelation
from pipeline.fit.objective import point_residuals

__all__ = ["Remeasured", "remeasure", "noise_objective", "Leftover", "leftover", "WELL_ABOVE"]



def noise_objective(remeasured: Sequence, config: FitConfig) -> tuple[float, float]:
    """F_O of the measurement noise alone over the runs, and its standard deviation.

    The noise is a model's simulation re-measured minus clean (:func:`remeasure`);
    the standard deviation of its F_O comes from its scatter between crank
    revolutions (autocorrelation taken into account); a run shorter than four
    revolutions is cut into eight equal pieces instead (a scatter of fewer
    blocks is no estimate, and none would claim the noise's F_O exact). A fit
    that lowers F_O by less than a few of these has found nothing the noise
    could not give.
    """
    total, var, length = 0.0, 0.0, 0.0
    for rm in remeasured:
        if rm is None:
            continue
        a, b = rm.measured, rm.clean
        point = point_residuals(a, b, config.w_phi, config.w_omega)
        blocks = revolution_sums(point, a.step_rad)
        if len(blocks) < 4 and len(point) >= 64:
            blocks = np.array([p.sum() for p in np.array_split(point, 8)])
        total += float(np.sum(point))
        length += a.length_rad
        if len(blocks) >= 4:
            var += float(np.var(blocks, ddof=1)) * len(blocks) * integrated_autocorrelation(blocks)
    if length == 0:
        return math.nan, math.nan
    return total / length, math.sqrt(var) / length



@dataclass(frozen=True, eq=False)
class Remeasured:
    """A model's simulation of a run, seen clean and through the rig's measurement."""

    clean: AngleSeries
    measured: AngleSeries
    noise: NoiseLevel          # RMS of measured minus clean on the grid: the measurement's floor
    extra_noise_rad: tuple[float, float]  # white noise on theta, phi beyond the encoders' quantisation
    predictable_s: float = math.inf       # how long the model's own motion stays predictable (s from the start)


def simulate_measured(run: Run, config: FitConfig, params: Params, seed: int = 0):
    """The run simulated with ``params`` (the SimResult) and its angles measured as the recording's encoders
    would (quantised after white noise matched to the recording): (res, theta_rad, phi_rad, extra noise (rad,
    rad), steps (rad, rad)) on the simulation's samples, or None if the simulation failed."""
    from model.integrate import simulate

    e = run.series
    end = float(e.t_s[np.isfinite(e.t_s)][-1]) if np.isfinite(e.t_s).any() else run.end_s
    job = run.job(params, (run.t0_s, max(end, run.t0_s + 1.0 / run.rate_hz) + 0.05), rtol=config.rtol,
                  atol=config.atol)
    res = simulate(**job)
    if not res.success:
        return None
    rec = run.recording
    steps = recording_steps(rec)
    extra = [white_noise_sigma(r, x, step, seed=seed)
             for x, r, step in ((res.theta, rec.theta_rad, steps[0]), (res.phi, rec.phi_rad, steps[1]))]
    rng = np.random.default_rng(seed)
    return res, measure(res.theta, steps[0], extra[0], rng), measure(res.phi, steps[1], extra[1], rng), extra, steps


def remeasure(run: Run, config: FitConfig, params: Params, seed: int = 0) -> Remeasured | None:
    """Simulate the run with ``params`` and pass the motion through the rig's measurement once more.

    The measurement is the recording's encoders (quantised at mid-count, at the
    resolution the recording states or, for an import that states none, the
    step found in its values) after white noise matched to the recording: the
    re-measured simulation has the recording's fourth-difference power
    (:mod:`pipeline.data.noise`). Measured minus clean, through the same filter and
    angle grid, is the noise floor of this run's residual: it includes what the
    quantisation does through G_f and through the first-arrival rule (a
    smoothing of the recording cannot separate that low-frequency part from
    the motion).
    """
    e = run.series
    sm = simulate_measured(run, config, params, seed)
    if sm is None:
        return None
    res, th, ph, extra, steps = sm
    clean, measured = on_grid(run, e, res.t, res.theta, res.phi, config), on_grid(run, e, res.t, th, ph, config)
    noise = NoiseLevel(theta_rad=float(extra[0]), phi_rad=_rms(measured.phi_rad - clean.phi_rad),
                       omega_rad_s=_rms(measured.omega_f_rad_s - clean.omega_f_rad_s),
                       theta_step_rad=steps[0], phi_step_rad=steps[1])
    return Remeasured(clean, measured, noise, (float(extra[0]), float(extra[1])),
                      predictable_seconds(run, config, params, clean, steps[1]))


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@dataclass(frozen=True)
class Leftover:
    """The systematic part of a model's residual against the measurement noise (one run).

    noise: RMS of the model's own simulation re-measured minus clean
    (:func:`remeasure`); systematic: the residual's RMS with that noise taken
    out in quadrature. Both on the angle grid, through the same filter, over
    the first ``predictable_s`` of the run if the model's motion is chaotic.
    """

    run: str
    phi_systematic_rad: float
    phi_noise_rad: float
    omega_systematic_rad_s: float
    omega_noise_rad_s: float
    predictable_s: float | None = None   # judged only this far into the run (s): the model's motion is chaotic beyond

    @property
    def above_noise(self) -> bool:
        """The systematic residual is well above the noise: more than three times it (nine times its
        power), in phi or in omega_f. A fit that stopped in one of F_O's shallow local minima leaves
        up to about twice the noise (docs/diagnose.md)."""
        return (self.phi_systematic_rad > WELL_ABOVE * self.phi_noise_rad
                or self.omega_systematic_rad_s > WELL_ABOVE * self.omega_noise_rad_s)


WELL_ABOVE = 3.0


def leftover(name: str, exp: AngleSeries, rm: Remeasured | None, t0_s: float = 0.0) -> Leftover:
    """What a model still gets wrong in one run, beyond what the measurement alone explains.

    Judged over the part of the run the model can predict (``rm.predictable_s``
    after the run's start ``t0_s``, s): beyond it the motion is chaotic and no
    model follows it point by point. A wrong model's residual is above the
    noise well within it.
    """
    if rm is None:
        return Leftover(name, math.inf, math.nan, math.inf, math.nan)
    n = len(exp) if not math.isfinite(rm.predictable_s) else max(
        1, int(np.searchsorted(exp.t_s, t0_s + rm.predictable_s)))
    tot_phi = _rms((exp.phi_rad - rm.clean.phi_rad)[:n])
    tot_om = _rms((exp.omega_f_rad_s - rm.clean.omega_f_rad_s)[:n])
    return Leftover(name, math.sqrt(max(tot_phi ** 2 - rm.noise.phi_rad ** 2, 0.0)), rm.noise.phi_rad,
                    math.sqrt(max(tot_om ** 2 - rm.noise.omega_rad_s ** 2, 0.0)), rm.noise.omega_rad_s,
                    rm.predictable_s if n < len(exp) else None)
