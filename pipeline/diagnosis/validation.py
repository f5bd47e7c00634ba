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
from scipy import stats

from model.errors import RigError
from model.params import Params
from pipeline.data.noise import recording_steps
from pipeline.data.runs import Run, on_grid, simulate_on_grids
from pipeline.data.signals import AngleSeries
from pipeline.diagnosis.fits import Fit, fit_model
from pipeline.fit.config import FitConfig
from pipeline.fit.least_squares import integrated_autocorrelation
from pipeline.fit.objective import point_residuals

__all__ = ["HeldOut", "predict", "revolution_sums", "paired_z", "log_loss_z", "run_gains", "held_out_objective",
           "LeaveOneOut", "leave_one_out", "cut_where_parted", "twin_apart", "MIN_REVOLUTIONS",
           "predictable_seconds", "GROWTH", "predictable_ends"]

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

    def until(self, t_end_s: float | None) -> "HeldOut":
        """The comparison over the grid points recorded up to ``t_end_s`` (s, on the recording's clock;
        None: all of it)."""
        if t_end_s is None:
            return self
        n = int(np.searchsorted(self.exp.t_s[: len(self.point_f)], t_end_s, side="right"))
        if n >= len(self.point_f) or n < 2:
            return self
        exp = self.exp.prefix(n)
        if self.sim is None:
            return replace(self, exp=exp, length=exp.length_rad, point_f=self.point_f[:n])
        point = self.point_f[:n]
        return HeldOut(self.run, self.sim.prefix(min(n, len(self.sim))), exp, float(point.sum()), exp.length_rad, point)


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

    In each held-out run, d_k = log(a_k / b_k), where a_k and b_k are the
    models' squared residuals summed over crank revolution k: the test is
    of the log loss differential (Diebold and Mariano's, on log losses).
    Not of a_k - b_k: a model that is wrong drifts from the recording, its
    residual grows from one revolution to the next, and the few largest
    differences then make the scatter so large that a model better in every
    revolution scores z ~ 2 (seen: 14 of 14 revolutions 4 to 300 times
    lower, z = 2.2). The run's t is mean(d) over its standard error, the
    error inflated by the integrated autocorrelation time tau of d, turned
    into z through Student's t with n / tau - 1 degrees of freedom (a few
    revolutions do not give a normal t); the runs' z are combined by
    Stouffer's rule, so that one run with large residuals does not drown
    the others.
    """
    a, b = zip(*(_common(ha, hb) for ha, hb in zip(a, b))) if len(a) else ((), ())
    fa = sum(h.integral for h in a)
    fb = sum(h.integral for h in b)
    gain = (fa - fb) / fa if (fa > 0 and math.isfinite(fa)) else 0.0
    zs = []
    for ha, hb in zip(a, b):
        if not (math.isfinite(ha.integral) and math.isfinite(hb.integral)):
            if math.isfinite(ha.integral) != math.isfinite(hb.integral):
                return (-math.inf, -math.inf) if math.isfinite(ha.integral) else (math.inf, 1.0)
            continue
        z = log_loss_z(ha.point_f, hb.point_f, ha.exp.step_rad)
        if z is not None:
            zs.append(z)
    if not zs:
        return 0.0, gain
    return float(sum(zs) / math.sqrt(len(zs))), gain


def log_loss_z(point_a: np.ndarray, point_b: np.ndarray, step_rad: float) -> float | None:
    """One run's z of b's improvement over a (:func:`paired_z`'s test), from each model's squared residual at
    each grid point (step ``step_rad``, rad); None if the run has fewer than MIN_REVOLUTIONS whole revolutions."""
    sa = revolution_sums(point_a, step_rad)
    sb = revolution_sums(point_b, step_rad)
    if min(len(sa), len(sb)) < MIN_REVOLUTIONS:
        return None
    tiny = np.finfo(float).tiny
    return _one_sided_z(np.log(np.maximum(sa, tiny)) - np.log(np.maximum(sb, tiny)))


def _one_sided_z(d: np.ndarray) -> float:
    """The normal z with the one-sided p-value of mean(d) > 0: Student's t on the autocorrelated series d."""
    mean, sd = float(d.mean()), float(np.std(d, ddof=1))
    if sd == 0.0:
        return 0.0 if mean == 0.0 else math.copysign(math.inf, mean)
    tau = integrated_autocorrelation(d)
    t = mean / (sd * math.sqrt(tau / len(d)))
    dof = max(len(d) / tau - 1.0, 1.0)
    logp = float(stats.t.logsf(abs(t), dof))   # through log p, so that a large t keeps its size where p underflows
    z = float(stats.norm.isf(math.exp(logp))) if logp > -700.0 else math.sqrt(-2.0 * logp)
    return math.copysign(z, t)


def _common(a: HeldOut, b: HeldOut) -> tuple[HeldOut, HeldOut]:
    """Two predictions of a run over the part both are compared on (one may end earlier: :meth:`HeldOut.until`)."""
    n = min(len(a.point_f), len(b.point_f))
    if len(a.point_f) > n:
        a = a.until(float(a.exp.t_s[n - 1]))
    if len(b.point_f) > n:
        b = b.until(float(b.exp.t_s[n - 1]))
    return a, b


def run_gains(a: Sequence[HeldOut], b: Sequence[HeldOut]) -> tuple[float, ...]:
    """b's relative gain in held-out F_O over a, run by run (-inf where b's simulation failed), each run over
    the part both are compared on."""
    out = []
    for ha, hb in (_common(ha, hb) for ha, hb in zip(a, b)):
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

    def until(self, ends_s: Sequence[float | None]) -> "LeaveOneOut":
        """Each run's prediction compared up to its end in ``ends_s`` (s, None: the whole run)."""
        return LeaveOneOut(self.folds, tuple(h.until(e) for h, e in zip(self.held_out, ends_s)))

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


GROWTH = 2.0
"""How far a difference of one encoder count in the start may grow before the motion counts as unpredictable."""


UNQUANTISED_COUNT_RAD = 1e-3
"""The "count" a twin is moved by and measured in when the recording is not quantised, rad."""


def twin_drift(run: Run, config: FitConfig, params: Params, clean: AngleSeries, count_rad: float
               ) -> tuple[float, float]:
    """How long (s) the model's simulation of the run (``clean``, on its grid) and a twin started one encoder count
    (``count_rad``) away in phi stay within GROWTH counts of each other (inf: the whole run), and how far apart
    they get over the run, in counts."""
    y0 = list(run.y0(params))
    y0[1] += count_rad or UNQUANTISED_COUNT_RAD
    return twin_apart(run, config, params, clean, count_rad, y0=tuple(y0))


def twin_apart(run: Run, config: FitConfig, params: Params, clean: AngleSeries, count_rad: float | None, **change
               ) -> tuple[float, float]:
    """How long (s) the model's simulation of the run (``clean``, on its grid) and a twin simulated with ``change``
    to its job (``y0``, ``u``: see ``Run.job``) stay within GROWTH counts (``count_rad``; None or 0: UNQUANTISED_COUNT_RAD) of
    each other on the grid (inf: the whole run), and how far apart they get, in counts."""
    from model.integrate import simulate

    # where the simulation reached the grid (a slower model reaches fewer crank angles: NaN times beyond)
    end = float(clean.t_s[clean.n_reached - 1]) if clean.n_reached else run.end_s
    twin = simulate(**{**run.job(params, (run.t0_s, end + 0.05), rtol=config.rtol, atol=config.atol), **change})
    if not twin.success:
        return 0.0, math.inf
    tw = on_grid(run, clean, twin.t, twin.theta, twin.phi, config)
    n = min(clean.n_reached, tw.n_reached)
    sep = np.abs(tw.phi_rad[:n] - clean.phi_rad[:n]) / (count_rad or UNQUANTISED_COUNT_RAD)
    apart = np.flatnonzero(sep > GROWTH)
    horizon = math.inf if apart.size == 0 else float(clean.t_s[apart[0]] - run.t0_s)
    return horizon, float(np.max(sep)) if n else 0.0


def predictable_seconds(run: Run, config: FitConfig, params: Params, clean: AngleSeries, count_rad: float) -> float:
    """How long (s) the model's simulation of the run (``clean``, on its grid) and a twin started one encoder count
    (``count_rad``) away in phi stay within GROWTH counts of each other; inf: the whole run.

    Beyond it the motion is sensitive to its start (chaos, or a transient near
    a bifurcation): no model, right or wrong, can follow the recording point
    by point, and a residual there says nothing about a missing effect.
    """
    return twin_drift(run, config, params, clean, count_rad)[0]


MIN_REVOLUTIONS = 4
"""The fewest crank revolutions a run's compared part may have (fewer: the paired test cannot use it)."""

CHAOTIC_DRIFT = 10.0 * GROWTH
"""A twin (one count away) that ends more than this many counts from the model's motion has diverged, not drifted:
the run is chaotic past its horizon. Measured on the paper's model: a periodic run's twin drifts up to 5 counts
(-10.8 V, 60 s; 12 with air drag), a transient's 9 (-10 V); through the chaotic band 44 to 13,000."""


def cut_where_parted(runs: Sequence[Run], params: Params, config: FitConfig, limit_rad: float,
                     workers: int | None = None) -> tuple[list[Run], list[str]]:
    """Cut each run where the model (``params``) and the recording part for good (|phi residual| > limit_rad,
    rad; a chaotic run), with a note for each run cut or left out.

    A run that passes through a chaotic band without parting (the fit bends
    to follow it: seen with a voltage swept sinusoidally through the band,
    on null data, where air drag was then named) is cut too, at its
    predictability horizon, where the model's own twin diverges (more than
    CHAOTIC_DRIFT counts apart by the end): a property of the model's
    dynamics, not of how well it fits. A run whose twin only drifts (the
    paper's -10.8 V step: 2 counts after 9.8 s, 5 by 60 s) is kept whole.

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
        parts = bool(over.size and over[0] < len(r) - 1)
        # Where the model parts for good, its motion is sensitive to its start: the part worth comparing ends
        # where a twin started one encoder count away has drifted GROWTH counts off (even the true model,
        # started from the recorded state, is no closer), not where the divergence has reached limit_rad: the
        # seconds of exponential growth before that would dominate every fit's F_O.
        (clean,) = simulate_on_grids([(run, params, run.series)], config, rtol=config.rtol, atol=config.atol,
                                     workers=workers)
        horizon, drift = ((math.inf, 0.0) if clean is None else
                          twin_drift(run, config, params, clean, recording_steps(run.recording)[1]))
        horizon += run.t0_s
        if parts:
            t_part = float(h.exp.t_s[int(over[0])])
            t_cut = min(t_part, horizon)
            why = (f"{run.source}: the simulation and the recording part after {t_part - run.t0_s:.2f} s "
                   f"(|phi residual| > {limit_rad} rad)")
            if horizon < t_part:
                why += (f", and the model's motion is predictable for {horizon - run.t0_s:.2f} s (a start one "
                        f"encoder count away drifts {GROWTH:g} counts off by then)")
        elif drift > CHAOTIC_DRIFT:
            t_cut = horizon
            why = (f"{run.source}: the model's motion is predictable for {horizon - run.t0_s:.2f} s (a start one "
                   f"encoder count away drifts {GROWTH:g} counts off by then, and {drift:.0f} by the end)")
        else:
            out.append(run)
            continue
        part = _first_part(run, t_cut)
        if part is not None and part.length_rad >= MIN_REVOLUTIONS * TWO_PI:
            out.append(replace(run, series=part))
            notes.append(f"{why}: chaotic or not yet settled motion cannot be compared point by point beyond that, "
                         f"so only the first {t_cut - run.t0_s:.2f} s are used")
        else:
            out.append(None)
            turns = 0.0 if part is None else part.length_rad / TWO_PI
            notes.append(f"{why}, within {turns:.1f} crank revolutions (fewer than {MIN_REVOLUTIONS}): chaotic or "
                         "not yet settled motion that no model can follow point by point, so the run is left out")
    if sum(r is not None for r in out) < 2:
        notes = [n.replace("so the run is left out", "but it is kept whole, for too few runs would remain: its "
                           "comparison is poor") for n in notes]
        return [r if r is not None else runs[i] for i, r in enumerate(out)], notes
    return [r for r in out if r is not None], notes


def _first_part(run: Run, t_end_s: float) -> AngleSeries | None:
    """The run's recorded series up to ``t_end_s`` (s); None if the crank has not moved a grid step by then."""
    try:
        return run.series.first_seconds(t_end_s, source=run.source)
    except RigError:
        return None


def predictable_ends(runs: Sequence[Run], config: FitConfig, params: Params, workers: int | None = None
                     ) -> tuple[tuple[float | None, ...], tuple[str | None, ...]]:
    """Where each run's held-out comparison ends (s on its clock; None: the whole run): the predictability
    horizon of the model ``params`` on it; and for each run so shortened a note (None for the others).

    Beyond the horizon of a run, where a start one encoder count away drifts
    more than GROWTH counts off, an error in the start (a CSV import is taken
    to start at rest) or in a fold's parameters grows as that difference
    does, and a prediction's error measures that growth more than the
    model's structure. Seen: on recordings whose start was 0.05 rad/s off, a
    hidden pivot Stribeck peak refitted on the -8 and -6.5 V runs predicted
    the -10.8 V run 7.5 times worse than the baseline's fold, and the other
    two 18 and 77 % better; over the first 6.5 s the two folds are alike
    (docs/diagnose.md). ``params`` should be the model that fits all runs
    best, the nearest to the true motion's sensitivity (the baseline's
    horizon there was 12.4 s).
    A run whose part before the horizon holds fewer than MIN_REVOLUTIONS crank
    revolutions is compared whole. The fits use the whole runs.
    """
    ends, notes = [], []
    grids = simulate_on_grids([(r, params, r.series) for r in runs], config, rtol=config.rtol, atol=config.atol,
                              workers=workers)
    for run, clean in zip(runs, grids):
        horizon = (math.inf if clean is None else
                   twin_drift(run, config, params, clean, recording_steps(run.recording)[1])[0])
        end = run.t0_s + horizon
        if not math.isfinite(horizon) or end >= float(run.series.t_s[run.series.n_reached - 1]):
            ends.append(None)
            notes.append(None)
            continue
        part = _first_part(run, end)
        if part is None or part.length_rad < MIN_REVOLUTIONS * TWO_PI:
            ends.append(None)
            notes.append(None)
            continue
        ends.append(end)
        notes.append(f"{run.source}: held-out predictions of it are compared over its first {horizon:.2f} s, where "
                     f"the best-fitting model's motion is predictable (a start one encoder count away drifts "
                     f"{GROWTH:g} counts off by then; beyond that, small errors in a fold's parameters grow as that "
                     "difference does)")
    return tuple(ends), tuple(notes)
