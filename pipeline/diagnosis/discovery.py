"""Terms outside the catalogue: what the best model still leaves, found as a few terms of a library.

When the extended model (the paper's with every cause named) still leaves a
residual well above the noise, no catalogue effect explains it. Then, in the
manner of sparse identification of nonlinear dynamics (SINDy):

1. the inverse-dynamics residual of that model on the measured motion
   (``model.signatures.model_residual``), for both coordinates, is regressed
   on the library ``model.effects.TERMS`` (harmonics of theta and phi,
   velocity laws, voltage products, friction along the guide; each column
   with its unit), each row weighted by its high-frequency noise;
2. the terms are selected by sequentially thresholded least squares with a
   statistical threshold: the least significant term is dropped until every
   one left has |coefficient / standard error| above the Bonferroni critical
   value of the family-wise level over the library; the standard errors are
   those of a block sandwich (blocks of a tenth of a second), since the
   Savitzky-Golay derivatives make neighbouring rows correlated;
3. the selected terms become the ``found-terms`` effect (their coefficients
   in the packed parameters, compiled like every effect), refitted through
   the ODE against F_O with the model's parameters, and validated on held-out
   runs by the rule every catalogue candidate meets (leave one run out, the
   revolution-by-revolution paired z above the critical value, a gain on
   most left-out runs).

The first two steps are :func:`select_terms` (cheap: no simulation); the
third is :func:`discover`.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from scipy import stats

from model.effects import N_TERMS, TERMS, Term, effect_by_name, term_columns
from model.params import Params
from model.signatures import Motion, baseline, model_residual
from pipeline.data.runs import Run
from pipeline.diagnosis.fits import Fit, fit_model
from pipeline.diagnosis.motion import hf_weight, measured_motion
from pipeline.diagnosis.noise import simulate_measured
from pipeline.diagnosis.validation import HeldOut, LeaveOneOut, leave_one_out, paired_z, run_gains
from pipeline.fit.config import FitConfig
from pipeline.fit.space import EFFECT_PREFIX

__all__ = ["FoundTerm", "TermSelection", "Discovery", "select_terms", "measured_twin", "start_with_terms", "discover",
           "judge", "withdraw_replaced", "EFFECT"]

EFFECT = "found-terms"
BLOCK_S = 0.1   # rows within this much time are taken as correlated (the derivative filter's reach), s


@dataclass(frozen=True)
class FoundTerm:
    """One selected term: its coefficient (unit of ``term.unit``) with its standard error."""

    term: Term
    coefficient: float
    se: float

    @property
    def z(self) -> float:
        return self.coefficient / self.se if self.se > 0 else math.inf

    def describe(self) -> str:
        """In words, e.g. "a torque of (1.20 +- 0.10)e-03 N m/V * u sin(theta) on the crank"."""
        exp = int(math.floor(math.log10(abs(self.coefficient)))) if self.coefficient else 0
        m, s = self.coefficient / 10 ** exp, self.se / 10 ** exp
        where = "on the crank" if self.term.row == "theta" else "on the pendulum"
        return f"a torque of ({m:.2f} +- {s:.2f})e{exp:+03d} {self.term.unit} * {self.term.factor} {where}"


@dataclass(frozen=True)
class TermSelection:
    """The sparse regression of the residual on the library (no simulation)."""

    terms: tuple[FoundTerm, ...]   # the selected terms, regression coefficients and standard errors
    z_critical: float              # |z| every selected term exceeds (Bonferroni over the library)
    explained: float               # share of the weighted residual sum of squares they explain


@dataclass(frozen=True, eq=False)
class Discovery:
    """What :func:`discover` found: the selection, its ODE refit and its held-out validation."""

    selection: TermSelection
    fit: Fit | None                 # the model with the found terms, fitted to all runs
    loo: LeaveOneOut | None
    terms: tuple[FoundTerm, ...]    # the refitted coefficients (standard errors from the fit)
    gain: float                     # relative held-out gain over the model without them
    z: float                        # its significance (revolution by revolution)
    run_gains: tuple[float, ...]
    fit_z: float                    # the fit's gain in F_O over the noise's own standard deviation
    z_critical: float
    accepted: bool                  # significant on held-out runs: the terms go into the extended model
    seconds: float
    verdict: str = ""               # why they were refused (empty when accepted or nothing was found)


def judge(z: float, fit_z: float, gain: float, gains, z_crit: float, rivals: Sequence[tuple[str, float]] = (),
          tie_z: float = 2.0) -> tuple[bool, str]:
    """Whether found terms join the model, and if not, why.

    As for a catalogue candidate: the fit gains more than z_crit noise standard
    deviations, the held-out improvement has z > z_crit and most left-out runs
    are predicted better. And, since terms come from the residual of these very
    runs and not from physics: the held-out F_O over all runs falls. Most runs
    better and the total worse is a law that fits some operating points and
    fails at another (seen: a saturating motor taken for 1 and u^3, total
    held-out F_O 300 times the model's).

    ``rivals``: (name, z of the terms' held-out improvement over it) for each
    catalogue candidate of a tie the search ended on. Terms no better than one
    of them by ``tie_z`` are the same tie in another form (seen: a crank
    imbalance tied with a tilted guide, and u cos(theta) found, which on step
    runs is a cos(theta) torque per run), so they are refused too: accepting
    them would name, as terms, what the data cannot tell apart.
    """
    if not fit_z > z_crit:
        return False, f"the refit gains only {fit_z:.1f} noise standard deviations (needs > {z_crit:.2f})"
    if not z > z_crit:
        return False, f"the held-out improvement has z = {z:.1f} (needs > {z_crit:.2f})"
    if not float(np.median(gains)) > 0:
        return False, "most left-out runs are predicted worse"
    if not gain > 0:
        return False, (f"the held-out F_O over all runs is {1 - gain:.3g} times the model's: the terms fit some "
                       "runs and fail on another")
    level = [(name, zr) for name, zr in rivals if not zr >= tie_z]
    if level:
        return False, ("they predict the held-out runs no better than " + " or ".join(
            f"{name} (z = {zr:.1f} over it, a tie below {tie_z:g})" for name, zr in level)
            + ": the same tie in another form")
    return True, ""


def _row_blocks(n: int, t: np.ndarray) -> np.ndarray:
    """Block labels of n consecutive samples at times t (s): BLOCK_S each."""
    return np.floor((t - t[0]) / BLOCK_S).astype(np.int64) if n else np.zeros(0, np.int64)


def _design(params: Params, motions: Sequence[Motion]):
    """Weighted residual y, library X and block labels, stacked over runs and both rows."""
    ys, xs, blocks = [], [], []
    theta = np.array([t.row == "theta" for t in TERMS])
    next_block = 0
    for mo in motions:
        r1, r2 = model_residual(params, mo)
        w1, w2 = hf_weight(r1), hf_weight(r2)
        cols = term_columns(baseline(params, mo))
        x1 = np.where(theta, cols, 0.0) * w1
        x2 = np.where(~theta, cols, 0.0) * w2
        b = _row_blocks(len(mo), mo.t)
        ys += [w1 * r1, w2 * r2]
        xs += [x1, x2]
        blocks += [next_block + b, next_block + b.max() + 1 + b]
        next_block += 2 * (int(b.max()) + 1)
    return np.concatenate(ys), np.vstack(xs), np.concatenate(blocks)


def _ols(X: np.ndarray, y: np.ndarray, blocks: np.ndarray):
    """Least-squares coefficients and their block-sandwich standard errors."""
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    e = y - X @ coef
    bread = np.linalg.pinv(X.T @ X)
    scores = np.zeros((int(blocks.max()) + 1, X.shape[1]))
    np.add.at(scores, blocks, X * e[:, None])
    meat = scores.T @ scores
    cov = bread @ meat @ bread
    return coef, np.sqrt(np.maximum(np.diag(cov), 0.0))


def _physical_ols(X, y, blocks, scale, active):
    coef, se = _ols(X[:, active] / scale[active], y, blocks)
    return coef / scale[active], se / scale[active]


def select_terms(params: Params, motions: Sequence[Motion], alpha: float = 1e-3,
                 reference: Sequence[Motion] = (), reference_params: Params | None = None) -> TermSelection:
    """The library's terms that the residual of ``params``'s model on ``motions`` supports (module docstring).

    alpha: the family-wise false-alarm rate over the library (each term is
    tested at alpha / N_TERMS, two-sided). reference: the same runs simulated
    with ``params`` and measured as the rig measures (``measured_twin``): the
    derivative filter leaves a residual of its own on any motion (on this
    rig's runs it looks like 7e-4 N m of sin(2 theta)), and a term counts only
    by what it adds over that. reference_params: the model the twins were
    simulated with (default ``params``); their residual is taken at it, so
    that the twins show the filter and not the difference between two models.
    """
    y, X, blocks = _design(params, motions)
    ref = _design(reference_params or params, reference) if reference else None
    z_crit = float(stats.norm.isf(alpha / (2 * N_TERMS)))
    scale = np.sqrt(np.sum(X * X, axis=0))
    active = list(np.flatnonzero(scale > 0))
    scale = np.where(scale > 0, scale, 1.0)
    coef = se = np.zeros(0)
    while active:
        coef, se = _physical_ols(X, y, blocks, scale, active)
        if ref is not None:
            c_ref, se_ref = _physical_ols(ref[1], ref[0], ref[2], scale, active)
            coef, se = coef - c_ref, np.hypot(se, se_ref)
        z = np.abs(coef) / np.where(se > 0, se, np.inf)
        worst = int(np.argmin(z))
        if z[worst] >= z_crit:
            break
        del active[worst]
    if not active:
        return TermSelection((), z_crit, 0.0)
    rss = float(y @ y)
    e = y - X[:, active] @ coef
    explained = 1.0 - float(e @ e) / rss if rss > 0 else 0.0
    return TermSelection(tuple(FoundTerm(TERMS[j], float(c), float(s)) for j, c, s in zip(active, coef, se)),
                         z_crit, explained)


def measured_twin(run: Run, config: FitConfig, params: Params, seed: int = 0) -> Run | None:
    """The run as the rig would have recorded ``params``'s model: simulated from the run's start and profile,
    measured by its encoders (``pipeline.diagnosis.noise.simulate_measured``); None if the simulation failed."""
    sm = simulate_measured(run, config, params, seed)
    if sm is None:
        return None
    res, th, ph, _, _ = sm
    rec = run.recording
    t = rec.time_s
    keep = t <= res.t[-1]
    rec = replace(rec, time_s=t[keep], theta_rad=np.interp(t[keep], res.t, th),
                  phi_rad=np.interp(t[keep], res.t, ph), voltage_V=rec.voltage_V[keep], theta_counts=None,
                  phi_counts=None)
    return replace(run, recording=rec)


def start_with_terms(params: Params, terms: Sequence[FoundTerm]) -> Params:
    """``params`` with the found-terms effect on: the given coefficients (clipped to their bounds), others 0."""
    effect = effect_by_name(EFFECT)
    values = {p.key: p.neutral for p in effect.params}
    values["scale"] = 1.0
    for ft in terms:
        prm = effect.param(ft.term.key)
        values[ft.term.key] = min(max(ft.coefficient, 0.99 * prm.lower), 0.99 * prm.upper)
    return params.with_effect(EFFECT, **values)


def _coef(fit: Fit, key: str) -> float:
    return float(fit.params.effects[EFFECT][key])


def _se(fit: Fit, key: str) -> float:
    return float(fit.se[fit.names.index(f"{EFFECT_PREFIX}{EFFECT}.{key}")])


def _significant_terms(runs: Sequence[Run], cfg: FitConfig, fit: Fit, keys: Sequence[str], z_crit: float,
                       iterations: int, workers: int | None) -> tuple[Fit, FitConfig, list[str]]:
    """The found terms of ``fit`` (config ``cfg``) whose coefficient is more than ``z_crit`` standard errors
    from zero, refitted alone if any fell out: (fit, its config, their keys); all of them if none is."""
    kept = [k for k in keys if abs(_coef(fit, k)) > z_crit * _se(fit, k)]
    if not kept or len(kept) == len(keys):
        return fit, cfg, list(keys)
    cfg = cfg.without_effect(EFFECT).with_effect(EFFECT, keys=kept)
    start = fit.params.with_effect(EFFECT, **{k: (v if k in kept or k == "scale" else 0.0)
                                              for k, v in fit.params.effects[EFFECT].items()})
    return fit_model(runs, cfg, start, iterations, workers=workers), cfg, kept


def discover(runs: Sequence[Run], config: FitConfig, model: Fit, model_loo: LeaveOneOut, noise_sd: float, *,
             alpha: float, iterations: int, fold_iterations: int, references: Sequence[Params] = (),
             stage_s: float = 5.0, stage_iterations: int = 50, derivative_window_s: float = 0.04,
             decimate: int = 4, workers: int | None = None, tied: Sequence[tuple[str, Sequence[HeldOut]]] = (),
             tie_z: float = 2.0) -> Discovery:
    """Select terms on the residual of ``model`` (fitted to ``runs`` with ``config``), refit them through the ODE
    and validate them on held-out runs against ``model_loo`` (the model's own leave-one-out).

    The refitted model may have absorbed part of the missing term in its
    parameters (its residual is then the term minus what they took), so the
    terms are also selected on the residual at each of ``references`` (the
    diagnosis's: the given start and the paper's values), and each selection
    is a start: fitted on the first ``stage_s`` seconds of the runs
    (``stage_iterations`` evaluations), the best then on the whole runs
    (``iterations``), as every catalogue candidate is. The selection is the
    one of the chosen start. noise_sd: standard deviation of the noise's F_O
    (the fit's gain is judged against it); alpha: the family-wise level of
    the selection and of the held-out test; fold_iterations: of each
    leave-one-out fit. tied: (name, held-out predictions) of the catalogue
    candidates of a tie the search ended on; the terms must beat each by
    ``tie_z`` (:func:`judge`).
    """
    t0 = time.perf_counter()
    motions, twins = [], []
    for r in runs:
        twin = measured_twin(r, config, model.params)
        if twin is None:
            continue
        motions.append(measured_motion(r, derivative_window_s, decimate))
        twins.append(measured_motion(twin, derivative_window_s, decimate))
    selections = [(model.params, select_terms(model.params, motions, alpha, reference=twins))]
    for ref in references:
        if ref != model.params:
            selections.append((ref, select_terms(ref, motions, alpha, reference=twins,
                                                 reference_params=model.params)))
    z_crit = float(stats.norm.isf(alpha))
    selections = [(p, sel) for p, sel in selections if sel.terms]
    if not selections:
        nothing = TermSelection((), float(stats.norm.isf(alpha / (2 * N_TERMS))), 0.0)
        return Discovery(nothing, None, None, (), 0.0, 0.0, (), 0.0, z_crit, False, time.perf_counter() - t0)
    short = []
    for p, sel in selections:
        cfg = config.with_effect(EFFECT, keys=[ft.term.key for ft in sel.terms])
        short.append((fit_model(runs, cfg, start_with_terms(p, sel.terms), stage_iterations, workers=workers,
                                duration_s=stage_s), sel, cfg))
    best, sel, cfg = min(short, key=lambda fsc: fsc[0].f)
    full = fit_model(runs, cfg, best.params, iterations, workers=workers)
    # a term the selection needed to stand in for what the refit had absorbed can be nothing once the
    # parameters are refitted with it: keep the terms significant in the ODE fit, and refit those
    full, cfg, keys = _significant_terms(runs, cfg, full, [ft.term.key for ft in sel.terms], sel.z_critical,
                                         iterations, workers)
    loo = leave_one_out(runs, cfg, full.params, fold_iterations, workers=workers)
    z, gain = paired_z(model_loo.held_out, loo.held_out)
    gains = run_gains(model_loo.held_out, loo.held_out)
    fit_z = (model.f - full.f) / noise_sd if noise_sd > 0 else math.inf
    rivals = [(name, paired_z(held, loo.held_out)[0]) for name, held in tied]
    accepted, verdict = judge(z, fit_z, gain, gains, z_crit, rivals, tie_z)
    refit = tuple(FoundTerm(next(t for t in TERMS if t.key == k), _coef(full, k), _se(full, k)) for k in keys)
    return Discovery(sel, full, loo, refit, gain, z, gains, fit_z, z_crit, accepted, time.perf_counter() - t0,
                     verdict)


def withdraw_replaced(runs: Sequence[Run], config: FitConfig, found: Discovery, causes: Sequence[str],
                      base_loo: LeaveOneOut, noise_sd: float, *, alpha: float, iterations: int,
                      fold_iterations: int, workers: int | None = None
                      ) -> tuple[tuple[str, ...], Discovery, tuple[str, ...]]:
    """The named causes that accepted terms take the place of, and the terms refitted without them.

    Stepwise selection in both directions, by the rules a cause was named by:
    a cause named before the terms were found may have been the nearest
    catalogue effect to a law outside the catalogue (an imbalance for a ripple
    u sin(theta), whose terms then hold sin(theta) and cos(theta) cancelling
    the imbalance). Each cause, the last first, is refitted away with the
    terms, and it is withdrawn if, beside the terms, it no longer passes the
    tests that named it: the fit on all runs gains more than z_crit (``alpha``
    over the causes) standard deviations of the noise's F_O (``noise_sd``)
    with it, and its held-out improvement over the model without it has
    z > z_crit with most left-out runs better. The terms left significant are
    then refitted and validated on held-out runs against ``base_loo`` (the
    paper's model's). ``config``: the fit of ``found``'s model, causes and
    terms. Returns the withdrawn causes, the discovery (unchanged if none) and
    a line for each cause tried, with its figures.
    """
    z_crit = float(stats.norm.isf(alpha / max(1, len(causes))))
    fit, cfg, loo, withdrawn, lines = found.fit, config, found.loo, [], []
    for cause in reversed(causes):
        cfg_without = cfg.without_effect(cause)
        start = fit.params.replace(effects={k: dict(v) for k, v in fit.params.effects.items() if k != cause})
        without = fit_model(runs, cfg_without, start, iterations, workers=workers)
        fit_z = (without.f - fit.f) / noise_sd
        if fit_z <= z_crit:
            lines.append(f"{cause} withdrawn: beside the terms it gains {fit_z:.1f} noise SD in the fit "
                         f"(needs > {z_crit:.2f})")
            withdrawn.append(cause)
            fit, cfg, loo = without, cfg_without, None
            continue
        if loo is None:
            loo = leave_one_out(runs, cfg, fit.params, fold_iterations, workers=workers)
        loo_without = leave_one_out(runs, cfg_without, without.params, fold_iterations, workers=workers)
        z, _ = paired_z(loo_without.held_out, loo.held_out)
        better = float(np.median(run_gains(loo_without.held_out, loo.held_out))) > 0
        if z > z_crit and better:
            lines.append(f"{cause} kept beside the terms: fit {fit_z:.1f} noise SD, held-out z = {z:.1f}")
            continue
        why = f"held-out z = {z:.1f} (needs > {z_crit:.2f})" if not z > z_crit else "most left-out runs worse"
        lines.append(f"{cause} withdrawn: beside the terms it gains {fit_z:.1f} noise SD in the fit, but on "
                     f"held-out runs {why}")
        withdrawn.append(cause)
        fit, cfg, loo = without, cfg_without, loo_without
    if not withdrawn:
        return (), found, tuple(lines)
    fit, cfg, kept = _significant_terms(runs, cfg, fit, [ft.term.key for ft in found.terms],
                                        found.selection.z_critical, iterations, workers)
    loo = leave_one_out(runs, cfg, fit.params, fold_iterations, workers=workers)
    z, gain = paired_z(base_loo.held_out, loo.held_out)
    terms = tuple(FoundTerm(next(t for t in TERMS if t.key == k), _coef(fit, k), _se(fit, k)) for k in kept)
    return tuple(withdrawn), replace(found, fit=fit, loo=loo, terms=terms, z=z, gain=gain,
                                     run_gains=run_gains(base_loo.held_out, loo.held_out)), tuple(lines)
