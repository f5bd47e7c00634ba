"""Held-out validation: a model's prediction of a run it was not fitted to, and whether one model beats another.

- :func:`predict`: a run simulated with a parameter set, against its recording;
- :func:`leave_one_out`: each run predicted by a fit to the other runs (the
  baseline's and every candidate's folds alike);
- :func:`paired_z`, :func:`run_gains`, :func:`held_out_objective`: the
  comparison of two models' held-out predictions, revolution by revolution;
- :func:`cut_where_parted`: a run cut where the model and the recording part
  for good (chaotic motion cannot be compared point by point beyond that).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from model.errors import RigError
from model.params import Params
from pipeline.data.runs import Run, simulate_on_grids
from pipeline.data.signals import AngleSeries
from pipeline.diagnosis.fits import Fit, fit_model
from pipeline.fit.config import FitConfig
from pipeline.fit.least_squares import integrated_autocorrelation
from pipeline.fit.objective import point_residuals

__all__ = ["HeldOut", "predict", "revolution_sums", "paired_z", "run_gains", "held_out_objective",
           "LeaveOneOut", "leave_one_out", "cut_where_parted", "MIN_REVOLUTIONS"]

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True, eq=False)
class HeldOut:
    """A model's prediction of one run it was not fitted to, on the run's angle grid."""

    run: int
    sim: AngleSeries | None     # None: the simulation failed
    exp: AngleSeries
    integral: float             # the run's part of F_O's numerator (rad), inf if the simulation failed
    length: float               # |theta_f - theta_0| of the run, rad
    point_f: np.ndarray         # w_phi dphi^2 + w_omega domega^2 at each grid point (trapezoid-weighted, rad)


def predict(run: Run, index: int, config: FitConfig, params: Params, workers: int | None = None) -> HeldOut:
    """Simulate ``run`` with ``params`` (sensitivity tolerance) and compare it with the recording (angle domain)."""
    exp = run.series
    (sim,) = simulate_on_grids([(run, params, exp)], config, rtol=config.sens_rtol, atol=config.sens_rtol,
                               workers=workers)
    if sim is None:
        return HeldOut(index, None, exp, math.inf, exp.length_rad, np.full(len(exp), math.inf))
    point = point_residuals(sim, exp, config.w_phi, config.w_omega)
    return HeldOut(index, sim, exp, float(point.sum()), exp.length_rad, point)


def revolution_sums(point: np.ndarray, step_rad: float) -> np.ndarray:
    """Sums of a per-grid-point quantity over whole crank revolutions (grid step ``step_rad``, rad)."""
    n = max(1, int(round(TWO_PI / step_rad)))
    m = len(point) // n
    return point[: m * n].reshape(m, n).sum(axis=1)


def paired_z(a: Sequence[HeldOut], b: Sequence[HeldOut]) -> tuple[float, float]:
    """z of the held-out improvement of b over a, and b's relative gain in held-out F_O.

    In each held-out run, d_k = a's minus b's squared residual summed over
    crank revolution k; the run's z is mean(d) over its standard error, the
    error inflated by the integrated autocorrelation time of d; the runs'
    z are combined by Stouffer's rule, so that one run with large residuals
    does not drown the others.
    """
    fa = sum(h.integral for h in a)
    fb = sum(h.integral for h in b)
    gain = (fa - fb) / fa if (fa > 0 and math.isfinite(fa)) else 0.0
    zs = []
    for ha, hb in zip(a, b):
        if not (math.isfinite(ha.integral) and math.isfinite(hb.integral)):
            if math.isfinite(ha.integral) != math.isfinite(hb.integral):
                return (-math.inf, -math.inf) if math.isfinite(ha.integral) else (math.inf, 1.0)
            continue
        d = revolution_sums(ha.point_f, ha.exp.step_rad) - revolution_sums(hb.point_f, hb.exp.step_rad)
        if len(d) < 4:
            continue
        tau = integrated_autocorrelation(d)
        sd = float(np.std(d, ddof=1))
        if sd == 0.0:
            continue
        zs.append(float(d.mean()) / (sd * math.sqrt(tau / len(d))))
    if not zs:
        return 0.0, gain
    return float(sum(zs) / math.sqrt(len(zs))), gain


def run_gains(a: Sequence[HeldOut], b: Sequence[HeldOut]) -> tuple[float, ...]:
    """b's relative gain in held-out F_O over a, run by run (-inf where b's simulation failed)."""
    out = []
    for ha, hb in zip(a, b):
        if not math.isfinite(hb.integral):
            out.append(-math.inf)
        elif ha.integral > 0 and math.isfinite(ha.integral):
            out.append((ha.integral - hb.integral) / ha.integral)
        else:
            out.append(0.0)
    return tuple(out)



def held_out_objective(preds: Sequence[HeldOut]) -> float:
    """F_O over held-out predictions: sum of their integrals over sum of their lengths."""
    return float(sum(h.integral for h in preds) / sum(h.length for h in preds))


@dataclass(frozen=True, eq=False)
class LeaveOneOut:
    """Each run predicted by a model fitted to the other runs."""

    folds: tuple[Fit, ...]          # fold i: the fit without run i
    held_out: tuple[HeldOut, ...]   # run i predicted by fold i

    @property
    def objective(self) -> float:
        """Held-out F_O over all runs."""
        return held_out_objective(self.held_out)


def leave_one_out(runs: Sequence[Run], config: FitConfig, start: Params, iterations: int, effect: str | None = None,
                  workers: int | None = None) -> LeaveOneOut:
    """Fit the model (the baseline, or with ``effect``) to all runs but one, from ``start``, and predict that one;
    for each run in turn. ``iterations``: residual evaluations of each fold's fit."""
    folds, held_out = [], []
    for i in range(len(runs)):
        others = [r for k, r in enumerate(runs) if k != i]
        fold = fit_model(others, config, start, iterations, effect=effect, workers=workers)
        folds.append(fold)
        held_out.append(predict(runs[i], i, config, fold.params, workers))
    return LeaveOneOut(tuple(folds), tuple(held_out))


MIN_REVOLUTIONS = 4
"""The fewest crank revolutions a run's compared part may have (fewer: the paired test cannot use it)."""


def cut_where_parted(runs: Sequence[Run], params: Params, config: FitConfig, limit_rad: float,
                     workers: int | None = None) -> tuple[list[Run], list[str]]:
    """Cut each run where the model (``params``) and the recording part for good (|phi residual| > limit_rad,
    rad; a chaotic run), with a note for each run cut or left out.

    A run whose part before that holds fewer than MIN_REVOLUTIONS crank
    revolutions is left out (kept whole, its unpredictable rest would
    dominate every fit's F_O and no model could match it), unless that would
    leave fewer than two runs: then it is kept whole, and the note says its
    comparison is poor.
    """
    out, notes = [], []
    for i, run in enumerate(runs):
        h = predict(run, i, config, params, workers)
        if h.sim is None:
            out.append(run)
            continue
        r = np.abs(h.exp.phi_rad - h.sim.phi_rad)
        over = np.flatnonzero(r > limit_rad)
        if not (over.size and over[0] < len(r) - 1):
            out.append(run)
            continue
        t_cut = float(h.exp.t_s[int(over[0])])
        try:
            part = run.series.first_seconds(t_cut, source=run.source)
        except RigError:  # parted before the crank has moved a grid step
            part = None
        seconds = f"{t_cut - run.t0_s:.2f} s"
        if part is not None and part.length_rad >= MIN_REVOLUTIONS * TWO_PI:
            out.append(replace(run, series=part))
            notes.append(f"{run.source}: the simulation and the recording part after {seconds} "
                         f"(|phi residual| > {limit_rad} rad): chaotic or not yet settled motion cannot be compared "
                         "point by point beyond that, so only that first part is used")
        else:
            out.append(None)
            turns = 0.0 if part is None else part.length_rad / TWO_PI
            notes.append(f"{run.source}: the simulation and the recording part after {seconds}, within "
                         f"{turns:.1f} crank revolutions (fewer than {MIN_REVOLUTIONS}): "
                         "chaotic or not yet settled motion that no model can follow point by point, so the run is "
                         "left out")
    if sum(r is not None for r in out) < 2:
        notes = [n.replace("so the run is left out", "but it is kept whole, for too few runs would remain: its "
                           "comparison is poor") for n in notes]
        return [r if r is not None else runs[i] for i, r in enumerate(out)], notes
    return [r for r in out if r is not None], notes
