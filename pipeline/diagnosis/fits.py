"""The diagnosis's least-squares fits: the baseline, or the baseline plus one candidate effect, to some runs.

On the shared driver (``pipeline.fit.least_squares.trust_region``, forward
differences), in the config's scaled space around each fit's start.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from model.effects import effect_by_name
from model.params import Params
from model.voltage import VoltageProfile
from pipeline.data.runs import PROFILE_FROM_SAMPLES, Run
from pipeline.fit.config import FitConfig
from pipeline.fit.least_squares import standard_errors, trust_region
from pipeline.fit.objective import Objective

__all__ = ["Fit", "fit_model", "clip_values", "CommandTiming", "command_timing_fit"]

FTOL = 1e-12   # the fits' ftol and xtol: they stop on their evaluation budget, not on a tolerance


@dataclass(frozen=True, eq=False)
class Fit:
    """A least-squares fit of a model (the baseline or the baseline plus one effect) to some runs."""

    effect: str | None
    params: Params
    f: float              # F_O on the runs it was fitted to
    names: tuple[str, ...]
    values: np.ndarray    # the fitted parameters, SI
    se: np.ndarray        # their standard errors, SI (residual autocorrelation taken into account)
    jacobians: int
    seconds: float


def clip_values(effect: str, values: dict) -> dict:
    out = {}
    for prm in effect_by_name(effect).params:
        v = float(values.get(prm.key, prm.default))
        if not math.isfinite(v):
            v = prm.default
        lo, hi = prm.lower, prm.upper
        if prm.scale == "log":
            v = min(max(v, lo * 1.01), hi / 1.01)
        else:
            v = min(max(v, lo + 0.01 * (hi - lo)), hi - 0.01 * (hi - lo))
        out[prm.key] = v
    return out




def fit_model(runs: Sequence[Run], config: FitConfig, start: Params, iterations: int, effect: str | None = None,
              workers: int | None = None, duration_s: float | None = None) -> Fit:
    """Least-squares fit of F_O = |r|^2 from ``start`` (at most ``iterations`` residual evaluations).

    The config's parameters (and the effect's, if given) are fitted in the
    config's scaled space around ``start``, on the first ``duration_s`` s of
    each run (None: whole runs). Each Jacobian is one batch of n + 1 residual
    vectors on all cores (forward differences), at the fit's integration
    tolerance (smooth enough: nearby parameter sets take nearly the same
    steps). The standard errors come from the last Jacobian with the
    residual's autocorrelation along each run taken into account
    (``pipeline.fit.least_squares.residual_covariance``).
    """
    t0 = time.perf_counter()
    cfg = config.with_effect(effect) if effect is not None else config
    objective = Objective(runs, cfg, start, duration_s, workers=workers)
    fit = trust_region(objective, objective.x0, max(2, int(iterations)), differences="forward", tol=FTOL)
    f = float(fit.residual @ fit.residual)
    _, se = standard_errors(objective, fit.x, fit.jacobian, fit.jacobian_r)
    return Fit(effect, objective.params_at(fit.x), f, cfg.names, objective.values_at(fit.x), se, fit.jacobians,
               time.perf_counter() - t0)


@dataclass(frozen=True, eq=False)
class CommandTiming:
    """The model refitted with the profiles read from the samples moved by ``shift_samples`` sample intervals."""

    fit: Fit
    runs: tuple[Run, ...]
    shift_samples: float     # +0.5: half a sample interval later


def command_timing_fit(runs: Sequence[Run], config: FitConfig, params: Params, iterations: int,
                       workers: int | None = None) -> CommandTiming | None:
    """The model refitted with each voltage profile read from the samples moved half a sample interval later,
    and earlier: the better of the two (None: no run's profile was read from its samples).

    A profile read from the ``voltage_V`` samples cannot say when within a
    sample interval the command changed: a jump becomes a ramp over the
    interval (``pipeline.data.runs.profile_from_samples``), half an interval
    off wherever the command in fact changed at a sample. A lag of that size
    looks like a short armature time constant (seen: motor-inductance named
    at tau_e = 1.4 ms on 1 kHz CSV runs whose steps were at the samples). A
    candidate must beat this fit too (docs/diagnose.md).
    """
    from_samples = [r.profile_rule.startswith(PROFILE_FROM_SAMPLES) for r in runs]
    if not any(from_samples):
        return None
    fits = []
    for sign in (1.0, -1.0):
        # the knots after the first sample: the drive's start is the run's start
        moved = [replace(r, profile=VoltageProfile(
            tuple(t + sign * 0.5 / r.rate_hz if t > r.t0_s else t for t in r.profile.t_s),
            r.profile.u_V, r.profile.before_V)) if s else r for r, s in zip(runs, from_samples)]
        fits.append(CommandTiming(fit_model(moved, config, params, iterations, workers=workers), tuple(moved),
                                  0.5 * sign))
    return min(fits, key=lambda c: c.fit.f)
