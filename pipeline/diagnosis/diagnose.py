"""Model diagnosis: what the simulation gets wrong, which effect is missing, and what adding it gains.

Given recorded runs and a start parameter set, :func:`diagnose`

1. **refits the paper's model** on the runs (a least-squares fit of F_O from
   the start values), so that a parameter that is merely off is never taken
   for a missing effect;
2. **shows the residuals** (``pipeline.diagnosis.residuals``): phi and omega_f against
   the crank angle, their means over the crank phase and over phi, their
   crank-harmonic spectra, and their size against the measurement noise
   estimated from the recordings themselves;
3. **ranks the candidate effects by their signature**: the paper's
   inverse-dynamics residual r = M q'' + N q'^2 + w + r_e - f_e on the
   measured motion is regressed on each effect's columns
   (``model.signatures``) after the columns of the baseline's own fitted
   parameters have been projected out, so an effect the baseline can mimic
   scores only what it explains beyond that;
4. **settles by held-out validation**: every candidate is refitted with the
   baseline (its parameters plus the effect's), and each run is predicted by
   a fit to the other runs (leave one run out); the gain on the held-out runs
   is tested, revolution by revolution, against its own scatter. A cause is
   named only when the gain is significant at a family-wise level over all
   candidates, and not when two candidates do equally well;
5. reports the extended model (the effect's parameters with uncertainty, a
   parameter file with it switched on), the held-out F_O before and after,
   the 0-1 test K of experiment and simulation, and whether a residual well
   above the noise remains (``unexplained``: how an effect outside the
   catalogue shows).

Every threshold comes from the data: the noise level of the recordings, the
scatter of the held-out gain between revolutions, a family-wise error rate
(docs/diagnose.md).

The steps live in their own modules: ``motion`` (measured motion and the
signature ranking), ``fits`` (the least-squares fits), ``noise`` (the noise
floor and what is left above it), ``screen`` (the scan of each candidate's
magnitude), ``profile`` (F_O over a named cause's magnitude), ``validation``
(held-out predictions and leave one out) and
``report``. This module holds the settings, the results and the order of the
steps.
"""
from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np
from scipy import stats

from model.effects import CANDIDATES, effect_by_name
from model.errors import RigError
from model.params import Params, paper_params
from pipeline.data.runs import Run
from pipeline.data.signals import AngleSeries
from pipeline.diagnosis.coverage import coverage_notes
from pipeline.diagnosis.discovery import EFFECT as FOUND_TERMS, Discovery, discover, withdraw_replaced
from pipeline.diagnosis.fits import Fit, clip_values, command_timing_fit, fit_model
from pipeline.diagnosis.motion import SignatureScore, measured_motion, signature_scores
from pipeline.diagnosis.profile import MagnitudeProfile, magnitude_profile
from pipeline.diagnosis.noise import Leftover, Remeasured, leftover, noise_objective, remeasure
from pipeline.diagnosis.residuals import NoiseLevel, RunResiduals, noise_level, run_residuals
from pipeline.diagnosis.screen import Screen, screen
from pipeline.diagnosis.validation import (HeldOut, LeaveOneOut, cut_where_parted, held_out_objective,
                                           leave_one_out, paired_z, predictable_ends, run_gains)
from pipeline.fit.config import FitConfig
from pipeline.fit.space import EFFECT_PREFIX

__all__ = ["DiagnoseSettings", "Diagnosis", "Candidate", "Cause", "Round", "diagnose"]

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class DiagnoseSettings:
    """How the diagnosis runs. The defaults are what ``rig diagnose`` uses."""

    candidates: tuple[str, ...] | None = None  # effect names to try (None: the whole catalogue)
    refit: int = 3                 # leading candidates by signature refitted and validated ...
    refit_screened: int = 2        # ... and by the scan of their magnitude
    fit_iterations: int = 25       # residual evaluations of each full-data least-squares fit
    fold_iterations: int = 10      # of each leave-one-out fit (they start next to their answer)
    stage_s: float = 5.0           # each start is first fitted on this much of each run, s
    stage_iterations: int = 50     # residual evaluations of each of those first fits
    full_starts: int = 2           # the best first fits that go on to a fit on the whole runs
    scan_s: float = 5.0            # length of each run in the scan of an effect's magnitude, s
    scan_iterations: int = 5       # residual evaluations of the fit from each point of that scan
    family_alpha: float = 1e-3     # family-wise false-alarm rate over all candidates
    max_causes: int = 3            # rounds of the search: causes named one after another at most
    look_ahead: bool = True        # a tie: one more round from each tied candidate, to see which pair explains
    tie_z: float = 2.0             # two candidates whose held-out difference is below this z are a tie
    derivative_window_s: float = 0.04   # Savitzky-Golay window for the measured accelerations, s
    decimate: int = 4              # every n-th sample in the signature regression
    parting_rad: float = 0.5       # a run whose phi residual exceeds this has parted from the model
    discover: bool = True          # look for terms outside the catalogue when a residual above the noise is left
    workers: int | None = None


@dataclass(frozen=True, eq=False)
class Candidate:
    """One candidate effect: its signature score, its fit and its held-out validation."""

    effect: str
    signature: SignatureScore
    fit: Fit
    folds: tuple[Fit, ...]
    held_out: tuple[HeldOut, ...]
    objective: float               # held-out F_O
    gain: float                    # relative held-out gain over the baseline
    z: float                       # its significance (revolution-by-revolution paired test)
    fit_gain: float                # F_O of the baseline (given the same chance) minus the candidate's, all runs
    fit_z: float                   # fit_gain over the standard deviation of the noise's own F_O
    magnitude: float               # the headline value of the full-data fit, SI
    magnitude_se: float            # its standard error (sensitivity at the fit), SI
    fold_magnitudes: tuple[float, ...]
    screen_gain: float             # what the best point of its scan gains on the scan window
    run_gains: tuple[float, ...]   # relative held-out gain on each left-out run

    @property
    def values(self) -> dict:
        return dict(self.fit.params.effects.get(self.effect, {}))


@dataclass(frozen=True)
class Cause:
    """A cause the diagnosis named, in the order found: its size at the fit of the model with every cause
    named up to it, and what it gained over the model before it on held-out runs."""

    name: str
    magnitude: float          # the effect's headline value, SI (docs/effects.md)
    magnitude_se: float       # its standard error, SI
    params: dict              # the effect's parameters, SI
    gain_percent: float       # held-out F_O: 100 (before - after) / before, %
    z: float                  # the significance of that gain (revolution by revolution)
    profile: MagnitudeProfile | None = None  # F_O over its magnitude: did the fit reach its own minimum?


@dataclass(frozen=True, eq=False)
class Round:
    """One round of the search: the candidates tried on the model with the causes named before it."""

    base_effects: tuple[str, ...]     # the causes already in the model
    base_objective: float             # its held-out F_O
    candidates: tuple[Candidate, ...]  # best held-out gain first
    cause: str | None
    ambiguous: tuple[str, ...]        # tied candidates (with a cause too: the tie the look-ahead settled)
    z_critical: float
    compared_until: tuple[float | None, ...] = ()   # per run: where its held-out comparison ends, s (None: whole)

    def candidate(self, name: str) -> Candidate:
        return next(c for c in self.candidates if c.effect == name)


@dataclass(frozen=True, eq=False)
class Diagnosis:
    """The outcome of :func:`diagnose` (see its docstring, and ``to_json``)."""

    sources: tuple[str, ...]
    baseline: Fit
    baseline_folds: tuple[Fit, ...]
    baseline_held_out: tuple[HeldOut, ...]
    baseline_objective: float
    residuals: tuple[RunResiduals, ...]      # of the baseline's full-data fit
    noise: tuple[NoiseLevel, ...]
    signatures: tuple[SignatureScore, ...]   # every candidate's signature score, best first
    screens: tuple[Screen, ...]              # every candidate's scan, in the order of the signatures
    candidates: tuple[Candidate, ...]        # the leading ones, refitted, in order of held-out gain
    noise_objective: float                   # F_O of the measurement noise alone (the floor of any fit)
    noise_objective_sd: float                # its standard deviation
    cause: str | None
    ambiguous: tuple[str, ...]               # candidates that tie in the round that ended the search
    z_critical: float
    extended: Params                         # the baseline fit with every cause switched on (= baseline if none)
    extended_objective: float                # its held-out F_O
    leftovers: tuple[Leftover, ...]          # of the extended model fitted to all runs
    baseline_leftovers: tuple[Leftover, ...]  # of the paper's model fitted to all runs
    unexplained: bool
    runs: tuple[Run, ...]                    # as compared (a run may be cut where it parts from the model)
    baseline_series: tuple[AngleSeries | None, ...]   # the fitted models' simulations on each run's grid
    extended_series: tuple[AngleSeries | None, ...]
    chaos: tuple[dict, ...]                  # per run: the 0-1 test K of recording, paper's model, extended model
    notes: tuple[str, ...]
    causes: tuple[Cause, ...] = ()           # every cause named, in the order found (cause is the first)
    rounds: tuple[Round, ...] = ()           # the rounds of the search (the first is the fields above)
    discovery: Discovery | None = None       # the search for terms outside the catalogue (None: not needed)
    seconds: dict = field(default_factory=dict)

    @property
    def gain_percent(self) -> float:
        if self.baseline_objective <= 0:
            return 0.0
        return 100.0 * (self.baseline_objective - self.extended_objective) / self.baseline_objective

    def candidate(self, name: str) -> Candidate:
        for c in self.candidates:
            if c.effect == name:
                return c
        raise KeyError(name)




# ---------------------------------------------------------------------------
# the steps


@dataclass(frozen=True, eq=False)
class Baseline:
    """The paper's model refitted to the runs, and the runs as compared."""

    fit: Fit
    runs: tuple[Run, ...]      # a run may be cut where it parts from the model
    notes: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class NoiseFloor:
    """The measurement's noise under the refitted baseline, and the baseline's residuals against it."""

    remeasured: tuple[Remeasured | None, ...]   # the baseline's simulation of each run, clean and re-measured
    noise: tuple[NoiseLevel, ...]
    residuals: tuple[RunResiduals, ...]
    objective: float        # F_O of the noise alone
    objective_sd: float     # its standard deviation


@dataclass(frozen=True, eq=False)
class Ranking:
    """Every candidate's signature on the refitted baseline and on each reference parameter set."""

    scores: tuple[SignatureScore, ...]          # on the refit, best first
    references: tuple[Params, ...]              # the given start (without effects), and the paper's values
    reference_scores: tuple[dict, ...]          # per reference: effect -> SignatureScore


@dataclass(frozen=True)
class Decision:
    """The cause named, or the tie, and the notes that explain the verdict."""

    cause: str | None
    ambiguous: tuple[str, ...]
    z_critical: float
    notes: tuple[str, ...]


def refit_baseline(runs: Sequence[Run], start: Params, config: FitConfig, settings: DiagnoseSettings) -> Baseline:
    """The paper's model fitted from ``start`` (its effects off): on the first ``stage_s``, then the whole runs;
    runs cut where they part from it for good, and then refitted."""
    workers = settings.workers
    first = fit_model(runs, config, start.without_effects(), settings.stage_iterations, workers=workers,
                      duration_s=settings.stage_s)
    fit = fit_model(runs, config, first.params, settings.fit_iterations, workers=workers)
    cut, notes = cut_where_parted(list(runs), fit.params, config, settings.parting_rad, workers)
    if notes:  # a run cut or left out
        fit = fit_model(cut, config, fit.params, settings.fit_iterations, workers=workers)
    return Baseline(fit, tuple(cut), tuple(notes))


def measure_noise(runs: Sequence[Run], config: FitConfig, params: Params) -> NoiseFloor:
    """Each run simulated with ``params`` and re-measured: the noise floor, and the residuals against it."""
    rm = tuple(remeasure(r, config, params) for r in runs)
    noise = tuple(m.noise if m is not None else noise_level(r.recording, config.T_f_s) for r, m in zip(runs, rm))
    res = tuple(run_residuals(r.source or f"run {i + 1}", r.series, m.clean, nl, skip_rad=TWO_PI)
                for i, (r, m, nl) in enumerate(zip(runs, rm, noise)) if m is not None)
    return NoiseFloor(rm, noise, res, *noise_objective(rm, config))


def rank(runs: Sequence[Run], start: Params, config: FitConfig, baseline: Params, candidates: Sequence[str],
         settings: DiagnoseSettings, keep: Sequence[str] = ()) -> Ranking:
    """Every candidate's signature in the measured motion, on the refitted ``baseline`` and on references.

    The refit may have absorbed part of an effect (an imbalance in line with
    the crank pin is a shift of b1), and so may the given parameters if they
    were identified without it: the signature on the given parameters and on
    the paper's values (the physical prior, in the fitted parameters only)
    shows more of it, and each is a further start. ``keep``: the effects
    already named (their parameters stay in every reference).
    """
    motions = [measured_motion(r, settings.derivative_window_s, settings.decimate) for r in runs]
    scores = signature_scores(baseline, motions, candidates)
    base_start = _only_effects(start, keep)
    references = [base_start]
    paper = base_start.replace(**{n: v for n, v in paper_params().values().items() if n in config.names})
    if paper != base_start:
        references.append(paper)
    ref_scores = tuple({s.effect: s for s in signature_scores(ref, motions, candidates)} for ref in references)
    return Ranking(tuple(scores), tuple(references), ref_scores)


def screen_all(runs: Sequence[Run], config: FitConfig, baseline: Params, ranking: Ranking,
               settings: DiagnoseSettings) -> dict[str, Screen]:
    """The scan of each candidate's magnitude on the first ``scan_s`` of the runs, against the baseline given
    the same fit there."""
    workers = settings.workers
    f_window = fit_model(runs, config, baseline, settings.scan_iterations, workers=workers,
                         duration_s=settings.scan_s).f
    return {sc.effect: screen(runs, config, baseline, sc.effect,
                              [sc.values, *(rs[sc.effect].values for rs in ranking.reference_scores)], settings.scan_s,
                              settings.scan_iterations, f_window, workers=workers) for sc in ranking.scores}


def leading_candidates(ranking: Ranking, screens: dict[str, Screen], settings: DiagnoseSettings
                       ) -> list[SignatureScore]:
    """The candidates refitted: the best by their signature on the refit and on each reference, and the best
    by the scan (which sees what the refit absorbed)."""
    scores = ranking.scores
    by_screen = sorted(scores, key=lambda sc: -screens[sc.effect].gain)
    by_ref = [max(rs.values(), key=lambda s: s.explained).effect for rs in ranking.reference_scores]
    leading = list(scores[: max(1, settings.refit)])
    for sc in [*(s for s in scores if s.effect in by_ref), *by_screen[: max(1, settings.refit_screened)]]:
        if sc not in leading:
            leading.append(sc)
    return leading


def evaluate_candidate(runs: Sequence[Run], config: FitConfig, sc: SignatureScore, baseline: Fit, ranking: Ranking,
                       scan: Screen, base_loo: LeaveOneOut, noise_sd: float,
                       settings: DiagnoseSettings, timing_f: float = math.inf) -> Candidate:
    """Fit the baseline plus one effect from several starts, validate it by leave one out, and give the baseline
    the same chance.

    Every start (the signature's suggestion on the refit and on each
    reference, and the scan's best points) is fitted on the first
    ``stage_s`` of the runs, the best ones then on the whole runs. A short
    window first, as the identification does: over the whole runs F_O has
    valleys where the baseline's parameters hold part of the effect, and a
    start from a baseline fitted without it lies in one of them (a tilt of the
    guide taken up by r and I_O, say). ``timing_f``: F_O of the baseline
    refitted with the profiles read from the samples moved by half a sample
    interval (``fits.command_timing_fit``), which the candidate must beat as well.
    """
    effect, workers = sc.effect, settings.workers
    starts = [baseline.params.with_effect(effect, **clip_values(effect, sc.values)),
              *(ref.with_effect(effect, **clip_values(effect, rs[effect].values))
                for ref, rs in zip(ranking.references, ranking.reference_scores)),
              *scan.starts]
    short = sorted((fit_model(runs, config, st, settings.stage_iterations, effect=effect, workers=workers,
                              duration_s=settings.stage_s) for st in starts), key=lambda f: f.f)
    full = min((fit_model(runs, config, s.params, settings.fit_iterations, effect=effect, workers=workers)
                for s in short[: max(1, settings.full_starts)]), key=lambda f: f.f)
    # The folds start from the full-data fit, as the baseline's folds start from the baseline's: the
    # held-out run has seen both starts alike (docs/diagnose.md).
    loo = leave_one_out(runs, config, full.params, settings.fold_iterations, effect=effect, workers=workers)
    z, gain = paired_z(base_loo.held_out, loo.held_out)
    # the baseline gets the same chance: refitted from the candidate's own baseline part, since
    # F_O has shallow local minima that a fit with one more parameter can step out of
    fair = fit_model(runs, config, _only_effects(full.params, [e for e in full.params.effects if e != effect]),
                     settings.fold_iterations, workers=workers)
    fit_gain = min(baseline.f, fair.f, timing_f) - full.f
    head = effect_by_name(effect).headline
    k_head = full.names.index(f"{EFFECT_PREFIX}{effect}.{head}")
    return Candidate(
        effect=effect, signature=sc, fit=full, folds=loo.folds, held_out=loo.held_out, objective=loo.objective,
        gain=gain, z=z, fit_gain=fit_gain, fit_z=fit_gain / noise_sd if noise_sd > 0 else math.inf,
        magnitude=float(full.params.effects[effect][head]), magnitude_se=float(full.se[k_head]),
        fold_magnitudes=tuple(float(f.params.effects[effect][head]) for f in loo.folds),
        screen_gain=scan.gain, run_gains=run_gains(base_loo.held_out, loo.held_out))


def decide(cands: Sequence[Candidate], settings: DiagnoseSettings, names: Sequence[str]) -> Decision:
    """The cause: the best candidate significant at the family-wise level, unless another ties with it.

    Significant against the noise (all runs) and confirmed on runs left out
    of the fit: consistently better revolution by revolution (z), better on
    most left-out runs; the best of those (ties aside) is named only with a
    magnitude the fit determines (its headline more than z_crit standard
    errors from zero). Not "lower total held-out F_O": with runs in
    different regimes one left-out run can be a regime the others do not
    cover, and its extrapolation error, not the effect, then decides the
    total (docs/diagnose.md); so the best is the significant candidate of
    largest z, or one that beats it head to head on the held-out runs
    (``_unbeaten``). But where that best one's total held-out F_O is worse than the
    model's, or another candidate does better on the held-out runs in total,
    a candidate significant against the noise that fits all runs better than
    it (by more than tie_z standard deviations of the noise's F_O) ties with
    it: the held-out runs and the fit disagree. ``cands``: best held-out gain
    first; ``names``: of the runs, for the notes.
    """
    z_crit = float(stats.norm.isf(settings.family_alpha / max(1, len(cands))))
    notes = []
    significant = [c for c in cands if c.fit_z > z_crit and c.z > z_crit and float(np.median(c.run_gains)) > 0]
    cause, ambiguous = None, ()
    if significant:
        # the most consistent gain, not the largest total: with a second effect in the data, or runs in
        # different regimes, one left-out run's extrapolation error can decide a total (docs/diagnose.md)
        best = _unbeaten(significant, settings.tie_z)
        ties = [other.effect for other in significant
                if other is not best and paired_z(other.held_out, best.held_out)[0] < settings.tie_z]
        # The most consistent gain is not named against a candidate that fits all runs better (by more than
        # tie_z of the noise's F_O) and also does better on the held-out runs in total, or when its own total is
        # worse than the model's (its lead then rests on runs it does not predict): the held-out runs and the fit
        # disagree. Seen: crank-imbalance named over a hidden tilt, both 26-41 times worse than the model on one
        # left-out run, the tilt the better fit; motor-inductance (37 %, z 5.7) named over a hidden Stribeck
        # peak (76 %, z 1.2) on four runs (docs/diagnose.md)
        disputed = [other.effect for other in cands
                    if other is not best and other.effect not in ties and other.fit_z > z_crit
                    and (best.gain < 0 or other.gain > best.gain)
                    and best.fit.f - other.fit.f > settings.tie_z * _noise_sd(best)]
        head = effect_by_name(best.effect).param(effect_by_name(best.effect).headline)
        if ties or disputed:
            ambiguous = (best.effect, *ties, *disputed)
        if ties:
            notes.append(f"{' and '.join((best.effect, *ties))} explain the held-out runs equally well (their "
                         f"difference is below z = {settings.tie_z:g}); the data cannot tell them apart, so no cause "
                         "is named")
        if disputed:
            worst = int(np.argmin(best.run_gains))
            total = (f"its total held-out F_O is worse than the model's ({names[worst]} predicted "
                     f"{-100 * best.run_gains[worst]:.0f} % worse)" if best.gain < 0 else
                     f"its total held-out gain ({100 * best.gain:.0f} %) is below theirs")
            notes.append(f"{best.effect} is the more consistent on held-out runs (z = {best.z:.1f}) but {total}, and "
                         f"{' and '.join(disputed)} fit all runs better (by more than {settings.tie_z:g} standard "
                         "deviations of the noise's F_O): the held-out runs and the fit disagree, so no cause is "
                         "named")
        if ambiguous:
            pass  # no cause; the notes above say why
        elif not abs(best.magnitude) > z_crit * best.magnitude_se:
            # a gain with a size indistinguishable from zero is the extra parameter bending the fit, not the
            # effect (seen: air drag of 1.8e-8 +- 1e-7 N m s^2 at z = 4.3 on a rig whose missing torque was
            # u sin(theta), docs/diagnose.md); judged after the ties, so it can only withhold a name
            notes.append(f"{best.effect} gains on held-out runs (z = {best.z:.1f}) but its size is not determined "
                         f"({head.key} = {best.magnitude:.3g} +- {best.magnitude_se:.2g} {head.unit}): not named")
        else:
            cause = best.effect
    for c in cands:
        if c.signature.explained > 0.1 and c.z <= z_crit:
            notes.append(f"{c.effect} explains {100 * c.signature.explained:.0f} % of the inverse-dynamics residual "
                         f"but gains nothing significant on held-out runs (z = {c.z:.1f}): the baseline's "
                         "parameters absorb it, or it is noise")
    chosen = next((c for c in cands if c.effect == cause), None)
    if chosen is not None and chosen.gain <= 0:
        worst = int(np.argmin(chosen.run_gains))
        better = sum(g > 0 for g in chosen.run_gains)
        notes.append(f"{cause} predicts {better} of {len(names)} left-out runs better (z = {chosen.z:.1f}), but the "
                     f"total held-out F_O is higher: {names[worst]} predicted from the other runs is "
                     f"{-100 * chosen.run_gains[worst]:.0f} % worse, a regime the other runs do not cover well "
                     f"enough to extrapolate the extended model's parameters to it")
    return Decision(cause, ambiguous, z_crit, tuple(notes))


def _unbeaten(significant: Sequence[Candidate], tie_z: float) -> Candidate:
    """The significant candidate of largest z, unless another predicts the held-out runs better than it head to
    head (paired z above ``tie_z``): then that one, and so on while one is beaten.

    z against the model says how consistently a candidate gains over the model,
    not by how much: a candidate that gains 0.6 % in every revolution can
    have the larger z than one that gains 99.99 % (seen at 60 s: a tilt at
    z 24.0 against the hidden imbalance at 22.8). Compared head to head, on
    the same revolutions, the second is far the better; taking the first
    would call them a tie at best.
    """
    best, seen = max(significant, key=lambda c: c.z), set()
    while best.effect not in seen:
        seen.add(best.effect)
        beats = [(paired_z(best.held_out, o.held_out)[0], o) for o in significant if o is not best]
        beats = [(z, o) for z, o in beats if z > tie_z and o.effect not in seen]
        if not beats:
            break
        best = max(beats, key=lambda zo: zo[0])[1]
    return best


def settle_tie(tied: Round, ahead: dict[str, Round], noise_sd: float, settings: DiagnoseSettings
               ) -> tuple[str | None, str]:
    """Which of a round's tied candidates the next round bears out, if any; and the note that says why.

    ``ahead``: for each tied candidate, the round run from the model with it.
    Each branch ends in a model: the tied candidate with the cause its next
    round names (or alone, if that round names none). With a second effect in
    the data, neither one-effect model is the rig and which of them predicts a
    left-out run better says nothing about which effect is there (seen: a
    tilt and an imbalance tied while air drag was missing, docs/diagnose.md);
    the two-effect models can say. A branch wins only if its next round named
    a cause and its model beats every other branch's on both counts the
    decision uses: held-out runs (paired z above tie_z) and the fit on all
    runs (F_O lower by more than tie_z standard deviations of the noise's
    F_O). Or, where one branch named nothing more and every other branch
    named it next, it alone is named unless a pair with it beats it on
    either count: the others then need it, and it does not need them (seen:
    an imbalance hidden, tied with a tilt; from the tilt the next round names
    the imbalance, and the pair fits no better). Otherwise the tie stands.
    """
    ends = {}
    for name, nxt in ahead.items():
        last = nxt.candidate(nxt.cause) if nxt.cause else tied.candidate(name)
        ends[name] = (last, f"{name} then {nxt.cause}" if nxt.cause else f"{name} alone")
    for name, nxt in ahead.items():
        others = [k for k in ahead if k != name]
        if nxt.cause is None and others and all(ahead[k].cause == name for k in others):
            alone = ends[name][0]
            zs = {k: paired_z(alone.held_out, ends[k][0].held_out)[0] for k in others}
            pairs = ", ".join(f"{ends[k][1]} (held-out z = {zs[k]:.1f}, F_O {ends[k][0].fit.f:.3g})" for k in others)
            if all(zs[k] <= settings.tie_z and alone.fit.f - ends[k][0].fit.f <= settings.tie_z * noise_sd
                   for k in others):
                return name, (f"{' and '.join(tied.ambiguous)} tie; one round ahead from each, {name} alone "
                              f"(F_O {alone.fit.f:.3g}) explains the runs as well as {pairs}, which need it: "
                              f"{name} named")
    best = min(ends, key=lambda k: ends[k][0].fit.f)
    b, label = ends[best]
    others = [k for k in ends if k != best]
    zs = {k: paired_z(ends[k][0].held_out, b.held_out)[0] for k in others}
    rivals = ", ".join(f"{ends[k][1]} (held-out z = {zs[k]:.1f}, F_O {ends[k][0].fit.f:.3g})" for k in others)
    if (ahead[best].cause is not None and all(zs[k] > settings.tie_z for k in others)
            and all(ends[k][0].fit.f - b.fit.f > settings.tie_z * noise_sd for k in others)):
        return best, (f"{' and '.join(tied.ambiguous)} tie; one round ahead from each, {label} explains the "
                      f"held-out runs and all runs better (F_O {b.fit.f:.3g}) than {rivals}: {best} named")
    return None, (f"{' and '.join(tied.ambiguous)} tie; one round ahead from each does not settle it: "
                  f"{label} (F_O {b.fit.f:.3g}) against {rivals}")


# ---------------------------------------------------------------------------
# the diagnosis


def search_round(runs: Sequence[Run], start: Params, config: FitConfig, model: Fit, model_loo: LeaveOneOut,
                 found: tuple[str, ...], candidates: Sequence[str], noise_sd: float, settings: DiagnoseSettings,
                 names: Sequence[str], say: Callable[[str], None], clock: dict, tag: str = ""
                 ) -> tuple[Round, Ranking, dict[str, Screen], tuple[str, ...]]:
    """One round of the search: every candidate on top of ``model`` (the paper's model with the causes
    ``found`` so far, fitted; ``config`` fits their parameters too), the same screen, fits and held-out rule.

    Returns the round, its signature ranking and screens, and the notes of its verdict.
    """
    say(f"{tag}ranking the candidates by their residual signature")
    with _timed(clock, f"{tag}signatures"):
        ranking = rank(runs, start, config, model.params, candidates, settings, keep=found)
    say(f"{tag}screening the {len(candidates)} candidates: a scan of each one's magnitude on the first "
        f"{settings.scan_s:g} s")
    with _timed(clock, f"{tag}screening"):
        screens = screen_all(runs, config, model.params, ranking, settings)
    leading = leading_candidates(ranking, screens, settings)
    with _timed(clock, f"{tag}command timing"):
        timing = command_timing_fit(runs, config, model.params, settings.fold_iterations, settings.workers)
    timing_f = timing.fit.f if timing is not None else math.inf
    cands = []
    for k, sc in enumerate(leading):
        say(f"{tag}candidate {k + 1}/{len(leading)}: {sc.effect}")
        with _timed(clock, f"{tag}candidate {sc.effect}"):
            cands.append(evaluate_candidate(runs, config, sc, model, ranking, screens[sc.effect], model_loo,
                                            noise_sd, settings, timing_f))
    # every held-out comparison of the round over the runs' predictable parts (validation.predictable_ends),
    # judged on the model that fits all runs best
    best_fit = min([model, *(c.fit for c in cands)], key=lambda f: f.f)
    ends, end_notes = predictable_ends(runs, config, best_fit.params, settings.workers)
    # never longer than an earlier round's (its model's predictions end there)
    before = [_compared_until(h, r) for h, r in zip(model_loo.held_out, runs)]
    ends = tuple(min((e for e in (end, b) if e is not None), default=None) for end, b in zip(ends, before))
    end_notes = [n for n, b in zip(end_notes, before) if n and b is None]
    model_loo = model_loo.until(ends)
    cands = [rejudge(c, model_loo.held_out, ends) for c in cands]
    cands.sort(key=lambda c: -c.gain)
    decision = decide(cands, settings, names)
    rnd = Round(found, model_loo.objective, tuple(cands), decision.cause, decision.ambiguous, decision.z_critical,
                ends)
    return rnd, ranking, screens, tuple(f"{tag}{n}" for n in (*end_notes, *decision.notes))


def _compared_until(held: HeldOut, run: Run) -> float | None:
    """Where ``held``'s comparison of ``run`` ends, s (None: the whole run)."""
    return float(held.exp.t_s[len(held.point_f) - 1]) if len(held.point_f) < len(run.series) else None


def rejudge(c: Candidate, base_held: Sequence[HeldOut], ends: Sequence[float | None]) -> Candidate:
    """The candidate's held-out verdict against ``base_held`` with each run compared up to its end in ``ends``
    (s; None: the whole run)."""
    held = tuple(h.until(e) for h, e in zip(c.held_out, ends))
    z, gain = paired_z(base_held, held)
    return replace(c, held_out=held, objective=held_out_objective(held), z=z, gain=gain,
                   run_gains=run_gains(base_held, held))


def diagnose(runs: Sequence[Run], start: Params, config: FitConfig, settings: DiagnoseSettings = DiagnoseSettings(),
             progress: Callable[[str], None] | None = None) -> Diagnosis:
    """Diagnose the model on the runs (see the module docstring); ``start`` is where the refit begins.

    Causes are named one after another: after each, the next round starts
    from the model extended by it and tries the remaining candidates with the
    same screen, fits and held-out rule, until a round names none (or
    ``settings.max_causes`` are named). Each round tests at the family-wise
    level ``settings.family_alpha`` over its candidates, and the search stops
    at the first round without a significant one; so on data with no missing
    effect the chance that anything is named is that of the first round, at
    most ``family_alpha``, and once every real cause is in the model, the
    chance of a further, spurious one is again at most ``family_alpha``
    (docs/diagnose.md).
    """
    say = progress or (lambda text: None)
    clock: dict[str, float] = {}
    t0 = time.perf_counter()
    candidates = _candidate_names(runs, settings)
    workers = settings.workers

    say("refitting the paper's model")
    with _timed(clock, "baseline fit", t0):
        base = refit_baseline(runs, start, config, settings)
    runs = list(base.runs)
    names = [r.source or f"run {i + 1}" for i, r in enumerate(runs)]
    with _timed(clock, "residuals"):
        floor = measure_noise(runs, config, base.fit.params)
    say("leave-one-out fits of the paper's model")
    with _timed(clock, "baseline folds"):
        base_loo = leave_one_out(runs, config, base.fit.params, settings.fold_iterations, workers=workers)

    rounds, causes, notes, first = [], [], list(coverage_notes(runs)), None
    model, model_loo, model_config, found = base.fit, base_loo, config, ()
    remaining = list(candidates)
    ahead = None   # a round already run by the look-ahead past a tie
    while remaining and len(causes) < max(1, settings.max_causes):
        tag = f"round {len(rounds) + 1}: " if rounds else ""
        if ahead is not None:
            (rnd, ranking, screens, round_notes), ahead = ahead, None
        else:
            rnd, ranking, screens, round_notes = search_round(
                runs, start if not rounds else model.params, model_config, model, model_loo, found, remaining,
                floor.objective_sd, settings, names, say, clock, tag)
        notes.extend(round_notes)
        first = first or (ranking, screens)
        references = ranking.references
        if (rnd.cause is None and rnd.ambiguous and settings.look_ahead
                and len(causes) + 1 < max(1, settings.max_causes)):
            say(f"{tag}{' and '.join(rnd.ambiguous)} tie: one round ahead from each")
            branches = {}
            for name in rnd.ambiguous:
                c = rnd.candidate(name)
                branches[name] = search_round(
                    runs, c.fit.params, model_config.with_effect(name), c.fit, LeaveOneOut(c.folds, c.held_out),
                    found + (name,), [e for e in remaining if e != name], floor.objective_sd, settings, names,
                    say, clock, f"round {len(rounds) + 2} (after {name}): ")
            winner, note = settle_tie(rnd, {k: b[0] for k, b in branches.items()}, floor.objective_sd, settings)
            notes.append(f"{tag}{note}")
            if winner is not None:
                rnd, ahead = replace(rnd, cause=winner), branches[winner]
        rounds.append(rnd)
        if rnd.cause is None:
            break
        chosen = rnd.candidate(rnd.cause)
        before = rnd.base_objective
        say(f"{tag}{chosen.effect}: the profile of F_O over its magnitude")
        with _timed(clock, f"{tag}profile {chosen.effect}"):
            prof = magnitude_profile(runs, model_config, chosen.fit, chosen.effect, floor.objective_sd,
                                     settings.fold_iterations, settings.tie_z, workers)
        if not prof.at_minimum:
            notes.append(f"{tag}{prof.describe()}")
            chosen = _refit_from_profile(runs, model_config, chosen, prof, settings, notes, tag)
            rnd = replace(rnd, candidates=tuple(chosen if c.effect == chosen.effect else c for c in rnd.candidates))
            rounds[-1] = rnd
        causes.append(Cause(chosen.effect, chosen.magnitude, chosen.magnitude_se, chosen.values,
                            100.0 * (before - chosen.objective) / before if before > 0 else 0.0, chosen.z, prof))
        say(f"{tag}named {chosen.effect}; the next round starts from the model with it")
        model, model_loo = chosen.fit, LeaveOneOut(chosen.folds, chosen.held_out)
        model_config, found = model_config.with_effect(chosen.effect), found + (chosen.effect,)
        remaining.remove(chosen.effect)

    # the baseline's held-out F_O over the parts of the runs the last round compared
    ends = rounds[-1].compared_until if rounds else ()
    base_loo = base_loo.until(ends) if ends else base_loo
    extended = model.params
    # what is left is judged on the extended model fitted to all runs: held-out predictions also carry
    # the error of extrapolating the parameters to a run of another regime, which is not a missing effect
    ext_rm = floor.remeasured if not causes else tuple(remeasure(r, config, extended) for r in runs)
    left = tuple(leftover(n, r.series, rm, r.t0_s) for n, r, rm in zip(names, runs, ext_rm))
    discovery = None
    if settings.discover and any(lo.above_noise for lo in left):
        say("a residual above the noise is left: looking for terms outside the catalogue")
        with _timed(clock, "discovery"):
            discovery = discover(runs, model_config, model, model_loo, floor.objective_sd,
                                 alpha=settings.family_alpha, iterations=settings.fit_iterations,
                                 fold_iterations=settings.fold_iterations, references=references,
                                 stage_s=settings.stage_s, stage_iterations=settings.stage_iterations,
                                 derivative_window_s=settings.derivative_window_s, decimate=settings.decimate,
                                 workers=workers, tie_z=settings.tie_z,
                                 tied=[(c.effect, c.held_out) for c in rounds[-1].candidates
                                       if c.effect in rounds[-1].ambiguous])
        if discovery.accepted and causes:
            withdrawn, discovery, stepped = withdraw_replaced(
                runs, model_config.with_effect(FOUND_TERMS, keys=[t.term.key for t in discovery.terms]), discovery,
                [c.name for c in causes], base_loo, floor.objective_sd, alpha=settings.family_alpha,
                iterations=settings.fit_iterations, fold_iterations=settings.fold_iterations, workers=workers)
            notes.extend(stepped)
            if withdrawn:
                causes = [c for c in causes if c.name not in withdrawn]
                notes.append("the terms found take the place of " + " and ".join(withdrawn) + " (the nearest "
                             "catalogue effect to a law outside the catalogue); their held-out gain is then over "
                             "the paper's model")
        if discovery.accepted:
            extended, model_loo = discovery.fit.params, discovery.loo
            ext_rm = tuple(remeasure(r, config, extended) for r in runs)
            left = tuple(leftover(n, r.series, rm, r.t0_s) for n, r, rm in zip(names, runs, ext_rm))
            notes.append("terms outside the catalogue: " + "; ".join(t.describe() for t in discovery.terms)
                         + f" (held-out gain {100 * discovery.gain:.1f} %, z = {discovery.z:.1f})")
        elif discovery.terms:
            notes.append("the residual suggests " + "; ".join(t.describe() for t in discovery.selection.terms)
                         + f", but refitted through the model they are refused: {discovery.verdict}")
        else:
            notes.append("no term of the library explains the residual left above the noise beyond what the "
                         "derivative filter leaves on the model's own motion")
    say("0-1 test of the recordings and both models")
    with _timed(clock, "0-1 tests"):
        chaos = tuple(_chaos(r, config, base.fit.params, extended) for r in runs)
    clock["total"] = time.perf_counter() - t0
    ranking, screens = first
    r0 = rounds[0]
    return Diagnosis(
        sources=tuple(names), baseline=base.fit, baseline_folds=base_loo.folds, baseline_held_out=base_loo.held_out,
        baseline_objective=base_loo.objective, residuals=floor.residuals, noise=floor.noise,
        signatures=ranking.scores, screens=tuple(screens[sc.effect] for sc in ranking.scores),
        candidates=r0.candidates, noise_objective=floor.objective, noise_objective_sd=floor.objective_sd,
        cause=causes[0].name if causes else None, ambiguous=rounds[-1].ambiguous, z_critical=r0.z_critical,
        extended=extended, extended_objective=(model_loo.until(ends) if ends else model_loo).objective, leftovers=left,
        baseline_leftovers=tuple(leftover(n, r.series, rm, r.t0_s)
                                 for n, r, rm in zip(names, runs, floor.remeasured)),
        unexplained=any(lo.above_noise for lo in left), runs=tuple(runs),
        baseline_series=tuple(rm.clean if rm else None for rm in floor.remeasured),
        extended_series=tuple(rm.clean if rm else None for rm in ext_rm), chaos=chaos,
        notes=base.notes + tuple(notes), causes=tuple(causes), rounds=tuple(rounds), discovery=discovery,
        seconds=clock)


def _refit_from_profile(runs: Sequence[Run], config: FitConfig, chosen: Candidate, prof: MagnitudeProfile,
                        settings: DiagnoseSettings, notes: list, tag: str) -> Candidate:
    """The named cause refitted from the lowest point of its profile, every parameter free; kept if it ends lower.

    Its held-out validation stays the one that named it: what changes is the
    size reported and the model the next round starts from.
    """
    if prof.best_params is None:
        return chosen
    refit = fit_model(runs, config, prof.best_params, settings.fit_iterations, effect=chosen.effect,
                      workers=settings.workers)
    if not refit.f < chosen.fit.f:
        return chosen
    head = effect_by_name(chosen.effect).headline
    k = refit.names.index(f"{EFFECT_PREFIX}{chosen.effect}.{head}")
    magnitude = float(refit.params.effects[chosen.effect][head])
    notes.append(f"{tag}{chosen.effect} refitted from there: {head} = {magnitude:.4g} (was {chosen.magnitude:.4g}), "
                 f"F_O {refit.f:.4g} on all runs (was {chosen.fit.f:.4g})")
    gain, sd = chosen.fit_gain + chosen.fit.f - refit.f, _noise_sd(chosen)
    return replace(chosen, fit=refit, magnitude=magnitude, magnitude_se=float(refit.se[k]), fit_gain=gain,
                   fit_z=gain / sd if math.isfinite(sd) and sd > 0 else chosen.fit_z)


def _noise_sd(c: Candidate) -> float:
    """The standard deviation of the noise's F_O that the candidate's fit_z is in units of (inf: unknown)."""
    return c.fit_gain / c.fit_z if c.fit_z > 0 and math.isfinite(c.fit_z) else math.inf


def _only_effects(params: Params, keep: Sequence[str]) -> Params:
    """``params`` with every effect but those in ``keep`` switched off."""
    return params.replace(effects={k: dict(v) for k, v in params.effects.items() if k in keep})


def _candidate_names(runs: Sequence[Run], settings: DiagnoseSettings) -> tuple[str, ...]:
    """The effects to try; RigError for fewer than two runs or an unknown effect."""
    if len(runs) < 2:
        raise RigError("the diagnosis validates on runs left out of the fit: give at least two recordings",
                       field="runs")
    candidates = tuple(settings.candidates) if settings.candidates else CANDIDATES
    for c in candidates:
        effect_by_name(c)
    return candidates


@contextmanager
def _timed(clock: dict, key: str, since: float | None = None):
    """Add the wall time of the block (or since ``since``) to clock[key], s."""
    t = time.perf_counter() if since is None else since
    yield
    clock[key] = time.perf_counter() - t


def _chaos(run: Run, config: FitConfig, base: Params, ext: Params) -> dict:
    """The 0-1 test K of the recording and of both models' simulations of it (pipeline.dynamics.compare's rule)."""
    from pipeline.dynamics.compare import compare

    duration = run.end_s - run.t0_s
    transient = min(20.0, 0.3 * duration)
    out = {"run": run.source}
    try:
        cb = compare(run, base, config, transient_s=transient)
        out.update(K_recording=cb.recording.K, K_paper_model=cb.simulation.K,
                   warnings=sorted(set(cb.recording.K_warnings) | set(cb.simulation.K_warnings)))
        out["K_extended_model"] = (cb.simulation.K if ext is base else
                                   compare(run, ext, config, transient_s=transient).simulation.K)
    except RigError as exc:
        out.update(K_recording=math.nan, K_paper_model=math.nan, K_extended_model=math.nan, warnings=[exc.reason])
    return out


