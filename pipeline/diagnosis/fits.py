"""The diagnosis's least-squares fits: the baseline, or the baseline plus one candidate effect, to some runs.

On the shared driver (``pipeline.fit.least_squares.trust_region``, forward
differences), in the config's scaled space around each fit's start.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from model.effects import effect_by_name
from model.params import Params
from pipeline.data.runs import Run
from pipeline.fit.config import FitConfig
from pipeline.fit.least_squares import standard_errors, trust_region
from pipeline.fit.objective import Objective

__all__ = ["Fit", "fit_model", "clip_values"]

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
