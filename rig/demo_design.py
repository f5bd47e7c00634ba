"""``rig demo --design``: the loop of experiment design closed on the simulated rig.

Part 1, telling two explanations apart: an effect hidden at a magnitude where
three runs at one voltage (a lab that repeated its step) leave it open against
its near miss (docs/effects.md); the three runs through the simulated rig's
serial devices, the diagnosis (restricted to the pair, to keep the demo to
minutes) says which, or that it cannot tell; ``rig design`` proposes a fourth
run, the simulated rig records it, and the diagnosis on four runs names the
cause.

Part 2, pinning a parameter: the run after which I_b (the rod's inertia, which
the paper's runs leave undetermined) has the smallest standard error, its
prediction, then the run recorded and the standard error a fit over the four
runs really gives.

One HTML page shows each step.
"""
from __future__ import annotations

import html
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from model.errors import RigError
from model.files import refuse_existing, write_text
from model.params import paper_params
from model.voltage import VoltageProfile
from rig.demo import _img, _table, shipped_rig_config

MAX_DESIGNED_S = 60.0  # the longest designed run the demo records, s (rig design's default budget)
# (hidden effect, its values, the near miss it is set against) and the three first runs: a Stribeck peak of about a
# quarter of the paper's pivot friction M_B, which three 12 s steps to -8 V through the serial rig left open (fit
# gain z 1.3-1.4 against 3.3) and a designed fourth run settled in every trial of 2026-12-24 (docs/design.md). With
# the paper's three voltages the demo's three runs named a peak of 3e-3 N m at once and left nothing to design for:
# repeats of one regime are where the next run matters
DESIGN_CASE = ("pivot-stribeck", dict(M_st=6e-4, v_st=1.0), "motor-inductance")
FIRST_U0_V = (-8.0, -8.0, -8.0)


@dataclass
class DesignDemoResult:
    """What ``rig demo --design`` found: the causes before and after the proposed run, and the I_b errors."""

    hidden: str
    rival: str
    first_u0_V: tuple       # the three first runs' step voltages, V
    cause_before: str | None
    ambiguous_before: list
    scores_before: str      # each candidate's fit gain z and held-out z on three runs, against z_crit
    cause_after: str | None
    ambiguous_after: list
    held_out_z: float     # the design's criterion on the proposed run (smallest over the pair)
    reference_z: float
    se_I_b: dict           # "before", "predicted", "recorded" (kg m^2)
    I_b: dict              # "before", "after" (the refit's values) and "true" (the simulated rig's), kg m^2
    page: Path
    seconds: dict

    @property
    def I_b_off_se(self) -> float:
        """How far the refitted I_b lies from the simulated rig's, in the refit's standard errors."""
        return abs(self.I_b["after"] - self.I_b["true"]) / self.se_I_b["recorded"]

    @property
    def right(self) -> bool:
        return self.cause_after == self.hidden


def run_design_demo(out, *, duration_s: float = 20.0, speed: float = 2.0, budget: int = 8, force: bool = False,
                    case=DESIGN_CASE, first_u0_V=FIRST_U0_V, say: Callable[[str], None] = print) -> DesignDemoResult:
    """Run both parts into directory ``out`` (see the module docstring).

    ``case``: (hidden effect, its values in the catalogue's SI units, its near
    miss); ``first_u0_V``: the step voltages of the three first runs, V.
    """
    from pipeline.data.figures import save_figure
    from pipeline.data.runs import load_runs
    from pipeline.design import (Limits, Model, competitors_from_report, design_long_enough, design_precision,
                                 profile_toml)
    from pipeline.design.plots import plot_design
    from pipeline.diagnosis.diagnose import DiagnoseSettings, diagnose
    from pipeline.diagnosis.fits import fit_model
    from pipeline.diagnosis.report import summary_lines, write_report
    from pipeline.fit.config import paper_fit_config
    from rig.acquire import acquire_sim
    from rig.config import load_rig_config

    out = Path(out)
    page = out / "index.html"
    refuse_existing(page, force, "the page of an earlier demo ")
    out.mkdir(parents=True, exist_ok=True)
    effect, values, rival = case
    truth = paper_params().with_effect(effect, **values)
    cfg = load_rig_config(shipped_rig_config())
    config = paper_fit_config()
    limits = Limits(cfg.supply.u_min_V, cfg.supply.u_max_V, cfg.supply.slew_V_per_s, duration_s, -1.0)
    clock: dict[str, float] = {}

    def record(profile, path, seconds=duration_s):
        result, _ = acquire_sim(cfg, profile, seconds, path, params=truth, speed=speed, force=True)
        if result.status != "complete":
            raise RigError(f"the simulated acquisition ended {result.status}: {result.message}", path=path)
        say(f"    {path.name}: {result.n_samples} samples, {result.stats.lost_frames} frames lost")
        return path

    say(f"1/5 a simulated rig with {effect} hidden at {values}; three runs through its serial devices "
        f"(steps to {', '.join(f'{u:g}' for u in first_u0_V)} V, {duration_s:g} s each at {speed:g} x real time)")
    t = time.perf_counter()
    paths = [record(VoltageProfile.step(u), out / f"run{k + 1}{u:+.1f}V.h5") for k, u in enumerate(first_u0_V)]
    clock["three runs"] = time.perf_counter() - t

    say(f"2/5 diagnosis on three runs (candidates: {effect}, {rival})")
    t = time.perf_counter()
    settings = DiagnoseSettings(candidates=(effect, rival), refit=2, max_causes=1)
    runs = load_runs(paths, config)
    first = diagnose(runs, paper_params(), config, settings, progress=lambda s: say(f"    {s}"))
    report1 = write_report(first, out / "diagnosis-3", force=True)
    for line in summary_lines(first):
        say(f"    {line}")
    clock["diagnosis, three runs"] = time.perf_counter() - t

    say("3/5 rig design: the fourth run that tells them apart")
    t = time.perf_counter()
    models = competitors_from_report(report1, paper_params(), config)
    design, _, _ = design_long_enough(runs, models, config, limits, first.z_critical, max_s=MAX_DESIGNED_S,
                                      budget=budget, progress=lambda s: say(f"    {s}"))
    write_text(out / "next.toml", profile_toml(design, "rig demo --design, part 1"), force=True)
    save_figure(plot_design(design), out / "design.png", force=True)
    say(f"    proposed: {design.description}; smallest held-out z = {design.score:.3g} "
        f"(reference {design.reference_description}: {design.reference_score:.3g})")
    clock["design"] = time.perf_counter() - t

    say("4/5 the proposed run recorded, and the diagnosis on four runs")
    t = time.perf_counter()
    fourth = record(design.profile, out / "run-designed.h5", design.duration_s)
    runs4 = load_runs(paths + [fourth], config)
    second = diagnose(runs4, paper_params(), config, settings, progress=lambda s: say(f"    {s}"))
    write_report(second, out / "diagnosis-4", force=True)
    for line in summary_lines(second):
        say(f"    {line}")
    clock["fourth run and diagnosis"] = time.perf_counter() - t

    say("5/5 a run for I_b: predicted standard error, then recorded")
    t = time.perf_counter()
    model = Model("paper + " + (second.cause or effect), second.extended, config)
    pin = design_precision(runs, model, ["I_b"], config, limits, budget=budget, progress=lambda s: say(f"    {s}"))
    save_figure(plot_design(pin), out / "design-I_b.png", force=True)
    write_text(out / "next-I_b.toml", profile_toml(pin, "rig demo --design, part 2"), force=True)
    pinned = record(pin.profile, out / "run-I_b.h5", pin.duration_s)
    # as a user would: the model refitted to the four runs, and the standard error of that fit
    refit = fit_model(load_runs(paths + [pinned], config), config, model.params, iterations=15)
    k = list(refit.names).index("I_b")
    se = dict(before=pin.precision.se_before[0], predicted=pin.precision.se_after[0], recorded=float(refit.se[k]))
    i_b = dict(before=pin.precision.values[0], after=float(refit.values[k]), true=truth.I_b)
    clock["run for I_b"] = time.perf_counter() - t

    scores = "; ".join(f"{c.effect} fit gain z {c.fit_z:.1f}, held-out z {c.z:.1f}" for c in first.candidates)
    result = DesignDemoResult(effect, rival, tuple(first_u0_V), first.cause, list(first.ambiguous),
                              f"{scores} (a name needs both above {first.z_critical:.2f})", second.cause,
                              list(second.ambiguous), design.score, design.reference_score, se, i_b, page, clock)
    say(f"    I_b standard error: {se['before']:.3g} now, {se['predicted']:.3g} predicted, {se['recorded']:.3g} "
        f"with the run recorded and the model refitted (kg m^2; I_b = {i_b['before']:.4g} before, "
        f"{i_b['after']:.4g} after, the simulated rig's {i_b['true']:.4g}: "
        f"{result.I_b_off_se:.1f} standard errors off)")
    write_text(page, _page(result, values, design, pin, duration_s, speed), force)
    say(f"    {page}")
    return result


def _verdict(cause, ambiguous) -> str:
    if cause:
        return f"names {cause}"
    return f"cannot tell {' from '.join(ambiguous)}" if ambiguous else "names nothing"


def _page(r: DesignDemoResult, values, design, pin, duration_s, speed) -> str:
    css = ("body{font-family:sans-serif;max-width:1150px;margin:2em auto;line-height:1.4}img{max-width:100%}"
           "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:2px 8px}"
           "th{background:#eee}.ok{color:#070}.bad{color:#a00}")
    sep_rows = [(f"{s.truth} true, {s.rival} refitted", f"{s.z_paired:.3g}", f"{s.z:.3g}") for s in design.separations]
    ok = "ok" if r.right else "bad"
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>pendulum-rig: the next run</title>",
        f"<style>{css}</style></head><body><h1>pendulum-rig: the next run, designed and recorded</h1>",
        f"<p>A simulated rig with <b>{html.escape(r.hidden)}</b> hidden ({html.escape(str(values))}), run like the real "
        f"one through its serial devices: {duration_s:g} s runs at {speed:g} x real time. The diagnosis here "
        f"weighs two candidates only, {html.escape(r.hidden)} and its near miss {html.escape(r.rival)} "
        "(docs/effects.md), to keep the demo to minutes.</p>",
        f"<h2>1. Three runs: steps to {html.escape(', '.join(f'{u:g}' for u in r.first_u0_V))} V</h2>",
        f"<p>On three runs the diagnosis {html.escape(_verdict(r.cause_before, r.ambiguous_before))}: "
        f"{html.escape(r.scores_before)}.</p>",
        _img("diagnosis-3/candidates.png", "candidates on three runs"),
        "<h2>2. The fourth run, designed</h2>",
        f"<p><code>rig design</code> proposes <b>{html.escape(design.description)}</b>: after each rival refits "
        f"its parameters (at the cost the three runs charge for moving them), the diagnosis's own held-out test "
        f"would tell the two apart on this run at z = {r.held_out_z:.3g} (the smaller of the two ways round), "
        f"against {r.reference_z:.3g} for {html.escape(design.reference_description)}.</p>",
        _table(sep_rows, ["pair", "held-out z (the criterion)", "separation z (likelihood ratio)"]),
        _img("design.png", "the proposed profile, the models' predictions (the two candidates and the model "
             "without either), the separations"),
        "<h2>3. Recorded, and diagnosed again</h2>",
        f"<p>On four runs the diagnosis <span class='{ok}'><b>{html.escape(_verdict(r.cause_after, r.ambiguous_after))}"
        f"</b> ({'right' if r.right else 'wrong'})</span>.</p>",
        _img("diagnosis-4/candidates.png", "candidates on four runs"),
        "<h2>4. A run to pin I_b</h2>",
        f"<p>The rod's inertia I_b = {pin.precision.values[0]:.4g} kg m^2. Proposed for it: "
        f"<b>{html.escape(pin.description)}</b>.</p>",
        *(f"<p><b>Note:</b> {html.escape(n)}.</p>" for n in pin.notes),
        _table([("the three runs", f"{r.se_I_b['before']:.3g}"), ("predicted with the proposed run", f"{r.se_I_b['predicted']:.3g}"),
                ("with the run recorded, the model refitted to the four runs", f"{r.se_I_b['recorded']:.3g}")],
               ["I_b standard error", "kg m^2"]),
        f"<p>The refit's value: I_b = {r.I_b['after']:.4g} kg m^2; the simulated rig's is {r.I_b['true']:.4g}, "
        f"{r.I_b_off_se:.1f} standard errors away. A small standard "
        "error says the value is precise, not that it is right: what the model still lacks, or the timing of "
        "the rig's commands, can hold it elsewhere (docs/design.md).</p>",
        _img("design-I_b.png", "the proposed profile and the standard errors before and after"),
        _table([(k, f"{v:.0f} s") for k, v in r.seconds.items()], ["step", "time"]),
        "</body></html>",
    ]
    return "\n".join(parts) + "\n"


__all__ = ["run_design_demo", "DesignDemoResult", "DESIGN_CASE"]
