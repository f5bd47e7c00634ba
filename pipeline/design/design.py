"""The next run: the profile that best tells competing models apart, or best pins target parameters.

- :func:`design_discrimination`: competing models (the diagnosis's tied
  candidates, and the model without either as a rival only) fitted to the
  runs so far; the profile that maximises the smallest separation between
  any truth and any rival after the rival's refit, in units of the noise
  (``criteria.separation``).
- :func:`design_precision`: one model; the profile that minimises the sum of
  the targets' squared relative standard errors after the run (A-optimal on
  relative errors, ``criteria.precision``).

Both search the families of ``families.FAMILIES`` within the rig's limits
(``profile_search.search``), and compare the result with a reference run: one more
step at the mean voltage of the runs so far, of the same duration.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np

from model.errors import RigError
from model.params import Params
from model.voltage import VoltageProfile
from pipeline.data.runs import Run
from pipeline.design.criteria import (Model, OldInformation, Precision, Separation, old_information, precision,
                                      separation)
from pipeline.design.families import FAMILIES, Family, Limits, slew_limited
from pipeline.design.prediction import NoiseModel, noise_model, predict
from pipeline.design.profile_search import FAILED, SearchResult, search
from pipeline.fit.config import FitConfig

__all__ = ["Design", "design_discrimination", "design_long_enough", "design_precision", "reference_profile",
           "design_json", "pooled_need", "decisive_z", "profile_toml", "competitors_from_report", "undetermined",
           "predictable_duration", "barely_determined"]


@dataclass(frozen=True, eq=False)
class Design:
    """A proposed run and what it is predicted to give, beside the reference run's."""

    goal: str                              # "discriminate" or "determine"
    family: str
    description: str
    profile: VoltageProfile
    duration_s: float
    score: float                           # the criterion (larger is better)
    reference_description: str
    reference_score: float
    separations: tuple[Separation, ...] = ()          # discriminate: every ordered (truth, rival) pair
    reference_separations: tuple[Separation, ...] = ()
    precision: Precision | None = None                # determine
    reference_precision: Precision | None = None
    search: SearchResult | None = None
    predictions: dict = field(default_factory=dict)   # model name -> Prediction under the proposed profile
    noise: NoiseModel | None = None
    seconds: float = 0.0
    notes: tuple[str, ...] = ()                       # what the numbers cannot be trusted for


def decisive_z(seps: Sequence[Separation]) -> float:
    """The discrimination criterion: the smallest, over ordered (truth, rival) pairs, of the diagnosis's
    held-out z on the predicted run (``Separation.z_paired``); FAILED if any pair has under four revolutions.

    Not the likelihood-ratio separation ``z``: on the benchmark of docs/design.md, a designed run with z 9 to
    1180 resolved 3 of 12 cases, one random step 4 of 12; the diagnosis decides by its held-out test, which
    saturates for a large smooth excess and needs whole revolutions, and the design now maximises that.
    """
    zs = [s.z_paired for s in seps]
    return FAILED if not zs or not all(math.isfinite(z) for z in zs) else min(zs)


def reference_profile(runs: Sequence[Run], limits: Limits) -> tuple[VoltageProfile, str]:
    """One more step at the mean of the runs' final voltages (V), clipped to the limits: the plain next run."""
    finals = [r.profile.u_V[-1] for r in runs if abs(r.profile.u_V[-1]) > 0]
    u = float(np.mean(finals)) if finals else limits.volts(0.5)
    u = min(max(u, limits.u_min_V), limits.u_max_V)
    return slew_limited([0.0], [u], limits.slew_V_per_s), f"a step to {u:.2f} V (the runs' mean)"


def _families(names: Sequence[str] | None) -> list[Family]:
    if not names:
        return list(FAMILIES)
    from pipeline.design.families import family_by_name

    return [family_by_name(n) for n in names]


def _separations(profile: VoltageProfile, infos: Sequence[OldInformation], limits: Limits, config: FitConfig,
                 noise: NoiseModel) -> tuple[tuple[Separation, ...] | None, dict]:
    preds = {}
    for info in infos:
        p = predict(info.model.params, profile, limits.duration_s, config, noise,
                    command_jitter_s=limits.command_jitter_s)
        if p is None:
            return None, {}
        preds[info.model.name] = p
    out = []
    for truth in (i for i in infos if i.model.truth):
        for rival in infos:
            if rival is truth:
                continue
            s = separation(preds[truth.model.name], truth.model.name, rival, config)
            if s is None:
                return None, {}
            out.append(s)
    return tuple(out), preds


def design_discrimination(runs: Sequence[Run], models: Sequence[Model], config: FitConfig, limits: Limits, *,
                          families: Sequence[str] | None = None, budget: int = 20,
                          progress: Callable[[str], None] | None = None) -> Design:
    """The profile that best separates every ``models``' truth from every other model (each fitted to ``runs``;
    a model with ``truth=False`` is a rival only)."""
    if sum(m.truth for m in models) < 2:
        raise RigError("discriminating needs two models at least", field="--report")
    t0 = time.perf_counter()
    say = progress or (lambda text: None)
    say(f"the noise of {runs[0].source or 'the first run'}, and what the runs so far fix of each model")
    noise = noise_model(runs[0], config, models[0].params)
    infos = [old_information(runs, m) for m in models]

    def score(profile):
        seps, _ = _separations(profile, infos, limits, config, noise)
        return FAILED if seps is None else decisive_z(seps)

    ref_profile, ref_words = reference_profile(runs, limits)
    ref_seps, _ = _separations(ref_profile, infos, limits, config, noise)
    ref_score = decisive_z(ref_seps) if ref_seps else math.nan
    say(f"reference ({ref_words}): smallest held-out z = {ref_score:.3g}")
    found = search(score, _families(families), limits, budget, say)
    seps, preds = _separations(found.profile, infos, limits, config, noise)
    duration, notes = predictable_duration(preds, limits.duration_s)
    for note in notes:
        say(f"note: {note}")
    return Design("discriminate", found.family.name, found.family.describe(np.array(found.z), limits),
                  found.profile, duration, found.score, ref_words, ref_score, separations=seps or (),
                  reference_separations=ref_seps or (), search=found, predictions=preds, noise=noise,
                  seconds=time.perf_counter() - t0, notes=notes)


def predictable_duration(predictions: dict, duration_s: float) -> tuple[float, tuple[str, ...]]:
    """How long to record the proposed run (s), and a note if that is shorter than ``duration_s``: as long as
    commands a few ms late leave every model's prediction unchanged (``Prediction.late_s``, to 0.1 s below).

    Past that the recording is motion that no model driven by the recorded commands can follow, and a fit over the
    run takes it in all the same (seen: a designed ramp recorded 5.4 s past it, which the true model fitted over
    100 times worse than the noise, and air drag named 67 % too large). Motion that is only sensitive to its
    start is recorded on: the diagnosis cuts a run where it turns chaotic (``validation.cut_where_parted``), and
    where it only drifts the fit still follows it.
    """
    late = min((p.late_s for p in predictions.values()), default=math.inf)
    if not late < duration_s:
        return duration_s, ()
    cut = max(math.floor(10.0 * late) / 10.0, 0.1)
    return cut, (f"record {cut:g} s, not {duration_s:g} s: past that, commands a few ms late would move the "
                 "motion by more than two encoder counts, and no model driven by the recorded commands could "
                 "follow it",)


def _precision_score(p: Precision | None) -> float:
    if p is None:
        return FAILED
    rel = p.relative_after
    return -float(np.log10(np.sum(rel ** 2))) if np.all(np.isfinite(rel)) else FAILED


def design_long_enough(runs: Sequence[Run], models: Sequence[Model], config: FitConfig, limits: Limits,
                       z_crit: float, *, max_s: float = 60.0, budget: int = 20, families: Sequence[str] | None = None,
                       progress: Callable[[str], None] | None = None) -> tuple[Design, float, float]:
    """:func:`design_discrimination` at ``limits.duration_s``, and again at the length :func:`pooled_need` asks
    for (whole seconds, at most ``max_s``) if the first falls short: what a user following rig design's advice
    does. Returns the design (its ``duration_s`` the length to record) and the first design's (need z, need s)."""
    say = progress or (lambda text: None)
    design = design_discrimination(runs, models, config, limits, families=families, budget=budget, progress=say)
    need, need_s = pooled_need(design.score, len(runs), z_crit, design.duration_s)
    if design.score < need and need_s <= max_s:
        longer = float(math.ceil(need_s))
        say(f"at {design.duration_s:g} s it reaches z = {design.score:.3g}; pooled with {len(runs)} runs the "
            f"diagnosis needs about {need:.3g}: designed again for {longer:g} s")
        design = design_discrimination(runs, models, config, replace(limits, duration_s=longer), families=families,
                                       budget=budget, progress=say)
    return design, need, need_s


def design_precision(runs: Sequence[Run], model: Model, targets: Sequence[str], config: FitConfig, limits: Limits,
                     *, families: Sequence[str] | None = None, budget: int = 20,
                     progress: Callable[[str], None] | None = None) -> Design:
    """The profile after which the targets' relative standard errors are smallest (A-optimal)."""
    t0 = time.perf_counter()
    say = progress or (lambda text: None)
    info = old_information(runs, model)
    unknown = [t for t in targets if t not in info.names]
    if unknown:
        raise RigError(f"not fitted: {', '.join(unknown)} (fitted: {', '.join(info.names)})", field="--target")
    noise = noise_model(runs[0], config, model.params)

    def evaluate(profile):
        pred = predict(model.params, profile, limits.duration_s, config, noise,
                       command_jitter_s=limits.command_jitter_s)
        return (None, None) if pred is None else (precision(pred, info, targets), pred)

    ref_profile, ref_words = reference_profile(runs, limits)
    ref, _ = evaluate(ref_profile)
    say(f"reference ({ref_words}): " + _se_words(ref))
    found = search(lambda prof: _precision_score(evaluate(prof)[0]), _families(families), limits, budget, say)
    best, pred = evaluate(found.profile)
    preds = {model.name: pred} if pred else {}
    duration, short = predictable_duration(preds, limits.duration_s)
    notes = tuple(at_bound(model, targets)) + tuple(barely_determined(best, model.config.rse_limit)) + short
    for note in notes:
        say(f"note: {note}")
    return Design("determine", found.family.name, found.family.describe(np.array(found.z), limits), found.profile,
                  duration, found.score, ref_words, _precision_score(ref), precision=best,
                  reference_precision=ref, search=found, predictions=preds,
                  noise=noise, seconds=time.perf_counter() - t0, notes=notes)


def at_bound(model: Model, names: Sequence[str], step: float = 0.1) -> list[str]:
    """A note for each of ``names`` that a change of ``step`` in its fit's scaled coordinate (0.1: 10 %)
    takes past a bound.

    There the estimate is held by the bound, not by the data, so a standard
    error from the curvature is not the half-width of an interval around it
    (which is one-sided), even where the curvature itself is right (I_b's, in
    SI units, is the same at its 1e-9 kg m^2 bound as at the paper's value:
    docs/design.md).
    """
    from pipeline.fit.space import scaled_bounds

    space = model.config.space(model.params)
    lo, hi = scaled_bounds(space.specs)  # x = 0 is the model's value
    out = []
    for spec, x_lo, x_hi in zip(space.specs, lo, hi):
        if spec.name in names and min(-x_lo, x_hi) < step:
            which, b = ("lower", spec.lower) if -x_lo < x_hi else ("upper", spec.upper)
            out.append(f"{spec.name} = {spec.initial:.4g} is at its {which} bound ({b:g}): its standard errors, now "
                       f"and predicted, are a linearisation at the bound and may be far off")
    return out


def barely_determined(p: Precision | None, rse_limit: float) -> list[str]:
    """A note for each target the runs so far do not determine (1.96 relative standard errors above ``rse_limit``,
    as :func:`undetermined`): its prediction is a linearisation along the fit's least determined direction. For
    I_b on the simulated rig (2026-12-24, 12 runs of the design demo) the standard error a refit over the runs and
    the recorded one then reported was 0.38 to 9.9 times the predicted."""
    if p is None:
        return []
    return [f"{n} is not determined by the runs so far (standard error {abs(b / v):.0%} of its value): its predicted "
            "standard error is a linearisation along the fit's least determined direction, which refits on the "
            "simulated rig have found 0.4 to 10 times off (docs/design.md)"
            for n, v, b in zip(p.names, p.values, p.se_before) if not v or 1.96 * abs(b / v) > rse_limit]


def undetermined(runs: Sequence[Run], model: Model) -> list[str]:
    """The fitted parameters the runs do not determine: 1.96 relative standard errors above ``rse_limit``."""
    info = old_information(runs, model)
    values = model.config.space(model.params).values_at(info.x)
    return [n for n, se, v in zip(info.names, info.se_si, values)
            if not v or 1.96 * abs(se / v) > model.config.rse_limit]


def _se_words(p: Precision | None) -> str:
    if p is None:
        return "the simulation fails"
    return "; ".join(f"{n}: {b:.3g} -> {a:.3g} ({a / abs(v):.2%} of its value)"
                     for n, v, b, a in zip(p.names, p.values, p.se_before, p.se_after))


# ------------------------------------------------------------------ output


def profile_toml(design: Design, header: str = "") -> str:
    """The proposed profile as a TOML file that ``rig acquire --profile`` takes (a table of knots, s and V)."""
    lines = [f"# {line}" for line in header.splitlines()] if header else []
    lines += [f"# {design.goal}: {design.description} ({design.family}), {design.duration_s:g} s",
              'kind = "table"',
              "t_s = [" + ", ".join(f"{t:.6g}" for t in design.profile.t_s) + "]   # s after the lead-in",
              "u_V = [" + ", ".join(f"{u:.6g}" for u in design.profile.u_V) + "]   # V at the motor",
              f"before_V = {design.profile.before_V:g}   # V"]
    return "\n".join(lines) + "\n"


def pooled_need(score: float, n_runs: int, z_crit: float, duration_s: float) -> tuple[float, float]:
    """(z the new run needs alone, duration in s at which the design's profile would reach it).

    The diagnosis pools its runs' held-out z by Stouffer's rule, so on
    ``n_runs`` + 1 runs one run adding to runs that add nothing must give
    z_crit sqrt(n_runs + 1) alone; a consistent difference's z grows as the
    square root of the revolutions, so the duration scales as (need /
    score)^2. Both are estimates: the old runs may add something, and a
    longer run of a profile is not the same profile.
    """
    need = z_crit * math.sqrt(n_runs + 1)
    if not (math.isfinite(score) and score > 0):
        return need, math.inf
    return need, duration_s * max(1.0, (need / score) ** 2)


def _sep_json(s: Separation) -> dict:
    return dict(truth=s.truth, rival=s.rival, raw_rad=s.raw, leftover_rad=s.leftover, noise_rad=s.noise, z=s.z,
                z_paired=s.z_paired)


def _prec_json(p: Precision | None) -> list | None:
    if p is None:
        return None
    return [dict(name=n, value=v, se_before=b, se_after=a, relative_before=abs(b / v), relative_after=abs(a / v))
            for n, v, b, a in zip(p.names, p.values, p.se_before, p.se_after)]


def design_json(design: Design) -> dict:
    """The numbers of a design (JSON-ready; units in the key names or stated)."""
    out = dict(goal=design.goal, family=design.family, description=design.description,
               duration_s=design.duration_s, score=design.score, reference=design.reference_description,
               reference_score=design.reference_score, seconds=round(design.seconds, 1),
               profile=dict(t_s=list(design.profile.t_s), u_V=list(design.profile.u_V)))
    if design.goal == "discriminate":
        out["score_means"] = ("the smallest, over (truth, rival) pairs, of the diagnosis's held-out z of the truth "
                              "over the refitted rival on the predicted noisy run (z_paired; z is the likelihood-"
                              "ratio separation, for reference)")
        out["separations"] = [_sep_json(s) for s in design.separations]
        out["reference_separations"] = [_sep_json(s) for s in design.reference_separations]
    else:
        out["score_means"] = "-log10 of the sum of the targets' squared relative standard errors after the run"
        out["targets"] = _prec_json(design.precision)
        out["reference_targets"] = _prec_json(design.reference_precision)
    # how much of the proposed run each model's prediction judges (null: all of it): past that, a start one count
    # away or commands a few ms late would move it (prediction.predict)
    out["predictable_s"] = {name: (p.horizon_s if math.isfinite(p.horizon_s) else None)
                            for name, p in design.predictions.items()}
    out["notes"] = list(design.notes)
    if design.search is not None:
        out["evaluations"] = len(design.search.tried)
        out["tried"] = [dict(family=t.family, z=list(t.z), score=t.score) for t in design.search.tried]
        out["families"] = {}
        for fam in FAMILIES:
            t = design.search.best_of(fam.name)
            if t is not None:
                out["families"][fam.name] = dict(score=t.score, z=list(t.z),
                                                 profiles_tried=sum(1 for x in design.search.tried
                                                                    if x.family == fam.name))
    return out


# ------------------------------------------------------------------ from a diagnosis


def competitors_from_report(report: dict, start: Params, config: FitConfig, source: str = "report") -> list[Model]:
    """The models a diagnosis's report could not tell apart, each as it was fitted, and the model without them.

    The last round's tied candidates (``ambiguous``); without a tie, its two
    candidates of largest held-out gain. Each is the round's base model (the
    causes named before it, with their fitted values, on ``start``) plus the
    candidate's effect at its fitted values. Last, that base model itself as a
    rival only (``truth=False``): a run on which the true candidate predicts
    no better than the model without it lowers the diagnosis's pooled z of
    that candidate, however well it tells the two candidates apart (seen: a
    run designed on the two alone left four-run diagnoses naming nothing).
    """
    from pipeline.fit.space import with_values

    rounds = report.get("rounds") or []
    if not rounds:
        raise RigError("the report has no rounds: is it a report.json of rig diagnose?", path=source,
                       field="rounds")
    last = rounds[-1]
    base = start
    names = report.get("baseline_params") or {}
    if names:
        base = with_values(base, list(names), list(names.values()))
    for cause in report.get("causes") or []:
        if cause["name"] in last.get("base_effects", []):
            base = base.with_effect(cause["name"], **cause["params"])
    cands = {c["name"]: c for c in last.get("candidates", [])}
    tied = [n for n in last.get("ambiguous", []) if n in cands]
    if len(tied) < 2:
        ranked = sorted((c for c in cands.values() if c.get("gain") is not None), key=lambda c: -c["gain"])
        tied = [c["name"] for c in ranked[:2]]
    if len(tied) < 2:
        raise RigError("fewer than two candidates with a held-out gain: nothing to tell apart", path=source,
                       field="rounds")
    cfg = config
    for effect in base.effects:
        cfg = cfg.with_effect(effect)
    null = "baseline" + (" with " + ", ".join(base.effects) if base.effects else "")
    return [*(Model(n, base.with_effect(n, **cands[n]["params"]), cfg.with_effect(n)) for n in tied),
            Model(null, base, cfg, truth=False)]
