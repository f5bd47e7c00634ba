"""The diagnosis's report: JSON (keys documented in docs/diagnose.md), figures, the extended parameter set."""
from __future__ import annotations

import math
from pathlib import Path

from model.effects import effect_by_name
from model.files import refuse_existing, write_text
from model.params import params_to_toml
from pipeline.data.reports import is_stdout, write_json
from pipeline.diagnosis.diagnose import Candidate, Diagnosis
from pipeline.diagnosis.noise import Leftover

__all__ = ["report_json", "write_report", "summary_lines"]


def _finite(x):
    """A float for JSON: NaN and infinities become None."""
    x = float(x)
    return x if math.isfinite(x) else None


def report_json(d: Diagnosis, params_file: str | None) -> dict:
    """The diagnosis as JSON-ready data (keys documented in docs/diagnose.md)."""
    def cand(c: Candidate) -> dict:
        head = effect_by_name(c.effect).headline
        return dict(name=c.effect, objective=_finite(c.objective), gain=_finite(c.gain), z=_finite(c.z),
                    fit_gain=_finite(c.fit_gain), fit_z=_finite(c.fit_z),
                    params={k: float(v) for k, v in c.values.items()}, magnitude=float(c.magnitude),
                    magnitude_key=head, magnitude_se=_finite(c.magnitude_se),
                    magnitude_folds=[float(m) for m in c.fold_magnitudes],
                    signature_share=float(c.signature.explained), screen_gain=_finite(c.screen_gain),
                    run_gains=[_finite(g) for g in c.run_gains],
                    fit_objective=float(c.fit.f))

    def left(lo: Leftover) -> dict:
        return dict(run=lo.run, phi_systematic_rad=_finite(lo.phi_systematic_rad), phi_noise_rad=_finite(lo.phi_noise_rad),
                    omega_systematic_rad_s=_finite(lo.omega_systematic_rad_s),
                    omega_noise_rad_s=_finite(lo.omega_noise_rad_s), above_noise=lo.above_noise,
                    predictable_s=lo.predictable_s)

    def found(disc) -> dict | None:
        if disc is None:
            return None
        def term(ft):
            return dict(key=ft.term.key, row=ft.term.row, factor=ft.term.factor, unit=ft.term.unit,
                        coefficient=float(ft.coefficient), se=_finite(ft.se), text=ft.describe())
        return dict(accepted=disc.accepted, refused_because=disc.verdict or None,
                    terms=[term(t) for t in disc.terms],
                    suggested=[term(t) for t in disc.selection.terms],
                    selection_z_critical=float(disc.selection.z_critical),
                    residual_share=_finite(disc.selection.explained),
                    gain_percent=_finite(100 * disc.gain), z=_finite(disc.z), fit_z=_finite(disc.fit_z),
                    z_critical=float(disc.z_critical), run_gains=[_finite(g) for g in disc.run_gains])

    def profile(p) -> dict | None:
        if p is None:
            return None
        return dict(key=p.key, unit=p.unit, magnitudes=[float(v) for v in p.magnitudes],
                    objective=[_finite(f) for f in p.f], fit_objective=_finite(p.fit_f),
                    deficit_noise_sd=_finite(p.deficit), at_minimum=bool(p.at_minimum))

    chosen = next((c for c in d.candidates if c.effect == d.cause), None)
    return dict(
        cause=d.cause,
        causes=[dict(name=c.name, magnitude=float(c.magnitude), magnitude_key=effect_by_name(c.name).headline,
                     magnitude_se=_finite(c.magnitude_se), params={k: float(v) for k, v in c.params.items()},
                     gain_percent=_finite(c.gain_percent), z=_finite(c.z), profile=profile(c.profile))
                for c in d.causes],
        rounds=[dict(base_effects=list(r.base_effects), base_objective=_finite(r.base_objective), cause=r.cause,
                     ambiguous=list(r.ambiguous), z_critical=float(r.z_critical),
                     compared_until_s=[None if e is None else float(e) for e in r.compared_until],
                     candidates=[cand(c) for c in r.candidates]) for r in d.rounds],
        magnitude=None if chosen is None else float(chosen.magnitude),
        magnitude_se=None if chosen is None else _finite(chosen.magnitude_se),
        ambiguous=list(d.ambiguous),
        candidates=[cand(c) for c in d.candidates],
        signatures=[dict(name=s.effect, share=float(s.explained), suggested=s.values, column=s.column,
                         screen_gain=_finite(sc.gain)) for s, sc in zip(d.signatures, d.screens)],
        baseline_objective=_finite(d.baseline_objective),
        extended_objective=_finite(d.extended_objective),
        gain_percent=_finite(d.gain_percent),
        z_critical=float(d.z_critical),
        noise_objective=_finite(d.noise_objective), noise_objective_sd=_finite(d.noise_objective_sd),
        params_file=params_file,
        unexplained=bool(d.unexplained),
        discovered=found(d.discovery),
        leftovers=[left(lo) for lo in d.leftovers],
        baseline_leftovers=[left(lo) for lo in d.baseline_leftovers],
        chaos=[{k: (_finite(v) if isinstance(v, float) else v) for k, v in c.items()} for c in d.chaos],
        baseline_fit_objective=float(d.baseline.f),
        baseline_params={n: float(v) for n, v in zip(d.baseline.names, d.baseline.values)},
        sources=list(d.sources),
        notes=list(d.notes),
        seconds={k: round(float(v), 2) for k, v in d.seconds.items()},
    )


def write_report(d: Diagnosis, directory, *, json_path=None, force: bool = False) -> dict:
    """Write the figures, the extended parameter set and the JSON report into ``directory``.

    Returns the JSON data. Nothing is overwritten without ``force`` (every
    file is checked before the first is written); every file is written to a
    temporary name and renamed.
    """
    from pipeline.data.figures import save_figure
    from pipeline.diagnosis import plots as dp

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    params_path = out / "extended.toml"
    json_path = json_path if json_path is not None else out / "report.json"
    for p in [params_path] + ([] if is_stdout(json_path) else [json_path]) + [out / f"{n}.png" for n in ("residuals", "signatures", "harmonics",
                                                                    "candidates", "models", "leftovers", "profiles")]:
        refuse_existing(p, force)
    header = (f"Model diagnosis by pendulum-rig of {', '.join(Path(s).name for s in d.sources)}\n"
              + (f"causes: {', '.join(c.name for c in d.causes)} (held-out F_O {d.baseline_objective:.4g} -> "
                 f"{d.extended_objective:.4g}, {d.gain_percent:.1f} % lower)" if d.cause else
                 "no unmodelled effect named: this is the paper's model refitted to the runs"))
    if d.discovery is not None and d.discovery.accepted:
        header += "\nfound-terms (outside the catalogue): " + "; ".join(t.describe() for t in d.discovery.terms)
    write_text(params_path, params_to_toml(d.extended, header), force=True)
    save_figure(dp.plot_residuals(d), out / "residuals.png", force=True)
    save_figure(dp.plot_signatures(d), out / "signatures.png", force=True)
    save_figure(dp.plot_harmonics(d), out / "harmonics.png", force=True)
    save_figure(dp.plot_candidates(d), out / "candidates.png", force=True)
    save_figure(dp.plot_models(d, d.runs, d.baseline_series, d.extended_series), out / "models.png", force=True)
    save_figure(dp.plot_leftovers(d, d.baseline_leftovers), out / "leftovers.png", force=True)
    save_figure(dp.plot_profiles(d), out / "profiles.png", force=True)
    data = report_json(d, str(params_path))
    write_json(json_path, data, force=True)
    return data


def summary_lines(d: Diagnosis) -> list[str]:
    """A short human-readable account of the diagnosis."""
    lines = [f"paper's model refitted: F_O = {d.baseline.f:.4g} on all runs, {d.baseline_objective:.4g} held out"]
    for c in d.candidates:
        mark = "*" if c.effect == d.cause else ("=" if c.effect in d.ambiguous else " ")
        head = effect_by_name(c.effect).headline
        unit = effect_by_name(c.effect).param(head).unit
        lines.append(f" {mark} {c.effect:22s} fit gain z = {c.fit_z:8.1f}  held-out gain {100 * c.gain:+7.2f} % "
                     f"z = {c.z:7.1f}  {head} = {c.magnitude:.4g} +- {c.magnitude_se:.2g} {unit}")
    if d.cause:
        change = f"{d.gain_percent:.1f} % lower" if d.gain_percent >= 0 else f"{-d.gain_percent:.1f} % higher"
        lines.append(f"cause: {d.cause} (z > {d.z_critical:.2f} needed); held-out F_O {d.baseline_objective:.4g} -> "
                     f"{d.extended_objective:.4g} ({change})")
        for k, (c, r) in enumerate(zip(d.causes[1:], d.rounds[1:]), start=2):
            head = effect_by_name(c.name).headline
            lines.append(f"cause {k}: {c.name}, {head} = {c.magnitude:.4g} +- {c.magnitude_se:.2g} "
                         f"{effect_by_name(c.name).param(head).unit} (round {k}, on the model with "
                         f"{', '.join(r.base_effects)}: held-out gain {c.gain_percent:.1f} %, z = {c.z:.1f} > "
                         f"{r.z_critical:.2f})")
        last = d.rounds[-1]
        if last.cause is None:  # the search stopped at a round that named nothing
            lines.append(f"round {len(d.rounds)}: no further cause" + (
                f" ({' and '.join(last.ambiguous)} tie)" if last.ambiguous else
                f" (none improves the held-out runs at z > {last.z_critical:.2f})"))
    elif d.ambiguous:
        lines.append(f"no single cause: {' and '.join(d.ambiguous)} explain the data equally well")
    elif withdrawn := [r.cause for r in d.rounds if r.cause and r.cause not in {c.name for c in d.causes}]:
        lines.append(f"no catalogue cause: {' and '.join(withdrawn)}, named first, withdrawn (the terms found below "
                     "take its place)")
    else:
        lines.append(f"no unmodelled effect found (none improves the held-out runs at z > {d.z_critical:.2f})")
    disc = d.discovery
    if disc is not None and disc.accepted:
        lines.append(f"found outside the catalogue (held-out gain {100 * disc.gain:.1f} %, z = {disc.z:.1f} > "
                     f"{disc.z_critical:.2f}):")
        lines.extend(f"  {t.describe()}" for t in disc.terms)
    elif disc is not None and disc.verdict:
        lines.append(f"terms found outside the catalogue ({', '.join(t.term.key for t in disc.terms)}) were "
                     f"refused: {disc.verdict}")
    lines.append("what is left: " + ("a residual above the noise remains -- an effect outside the catalogue?"
                                     if d.unexplained else "the residual is at the noise level"))
    lines.extend(f"note: {n}" for n in d.notes)
    return lines
