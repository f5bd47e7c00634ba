"""The whole story on the simulated rig: ``rig demo``.

A simulated rig with an effect of the catalogue hidden in it (chosen at
random, or named; several at once, or none), three acquisitions through its serial devices as in the
paper (u0 = -10.8, -8.0 and -6.5 V from rest), the identification of the
paper's model from them, the diagnosis, and one HTML page that shows each
step and, at the end, what was hidden.

To finish in a few minutes the demo is shorter than the paper: 20 s runs
instead of 60 s, the simulated rig at ten times real time, and two bootstrap
rounds of 150/50 Nelder-Mead iterations in each stage instead of 20 rounds of
800/200 (the least-squares polish then finishes the fit). Everything else is
the code path of ``rig acquire``, ``rig identify`` and ``rig diagnose``.
"""
from __future__ import annotations

import html
import json
import random
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

from model.effects import CANDIDATES, effect_by_name
from model.errors import RigError
from model.files import refuse_existing, write_text
from model.params import paper_params, save_params
from model.voltage import VoltageProfile

U0_V = (-10.8, -8.0, -6.5)  # the paper's identification runs (Sect. 3)

# Sizes at which each effect is plainly above what the refitted paper model
# absorbs on 20 s runs (docs/effects.md): a rig could show every one of them.
DEMO_EFFECTS: dict[str, dict[str, float]] = {
    "motor-inductance": dict(tau_e=0.03),
    "air-drag": dict(c_a=2e-5, r_a=0.1),
    "crank-imbalance": dict(m_e_e=6e-4, delta=0.8),
    "pivot-stribeck": dict(M_st=2e-3, v_st=0.8),
    "guide-tilt": dict(alpha=0.01),
    "phi-offset": dict(delta_phi=0.025),
    "theta-offset": dict(delta_theta=0.02),
    "slider-load-friction": dict(mu_N=0.04),
}
assert set(DEMO_EFFECTS) == set(CANDIDATES)


@dataclass
class DemoResult:
    """What the demo did: the hidden truth, the files it wrote, how long each step took (s)."""

    effects: list[str]      # hidden, in the order given (empty: none)
    truth: dict             # effect -> its parameters, SI
    recordings: list[Path]
    identified: Path
    diagnosis: dict
    page: Path
    seconds: dict = field(default_factory=dict)

    @property
    def right(self) -> bool:
        """The causes named are the effects hidden, no more and no fewer."""
        return self.outcome == "right"

    @property
    def outcome(self) -> str:
        """"right", "undecided" or "wrong": see :func:`outcome`."""
        return outcome([c["name"] for c in self.diagnosis["causes"]], self.diagnosis.get("ambiguous") or (),
                       self.effects)


def outcome(named, tied, hidden) -> str:
    """How the diagnosis did: "right" (the causes named are the hidden effects, no more and no fewer),
    "undecided" (no wrong cause named, and every hidden effect not named is among the candidates that tie:
    the data could not tell them apart, and it said so) or "wrong"."""
    named, hidden = set(named), set(hidden)
    if named == hidden:
        return "right"
    if named <= hidden and hidden - named <= set(tied):
        return "undecided"
    return "wrong"


def shipped_rig_config() -> Path:
    """The rig config template shipped with this installation (rig/rig.toml, package data)."""
    from rig.config_lookup import TEMPLATE

    return TEMPLATE


def run_demo(out, *, effect: str | None = None, seed: int | None = None, duration_s: float = 20.0,
             speed: float = 2.0, rounds: int = 2, max_causes: int | None = None,
             candidates: tuple[str, ...] | None = None, force: bool = False,
             say: Callable[[str], None] = print) -> DemoResult:
    """Run the demo into directory ``out`` (see the module docstring).

    ``effect``: the effect to hide, several separated by commas (``"guide-tilt,air-drag"``), ``"none"``
    for nothing, None for one at random. ``candidates``: the effects the diagnosis tries (None: all).
    """
    from pipeline.data.runs import load_runs
    from pipeline.diagnosis.diagnose import DiagnoseSettings, diagnose
    from pipeline.diagnosis.report import summary_lines, write_report
    from pipeline.fit.config import paper_fit_config
    from pipeline.fit.identify import identify, result_header
    from pipeline.fit.identify import write_report as write_fit_report
    from rig.acquire import acquire_sim
    from rig.config import load_rig_config

    out = Path(out)
    page = out / "index.html"
    refuse_existing(page, force, "the page of an earlier demo ")  # the demo writes it last: a finished demo
    rng = random.Random(seed)
    if effect is None:
        effect = rng.choice(sorted(DEMO_EFFECTS))
    hidden_names = [] if effect == "none" else [e.strip() for e in effect.split(",") if e.strip()]
    for name in hidden_names:
        effect_by_name(name)
        if name not in DEMO_EFFECTS:
            raise RigError(f"the demo hides one of {', '.join(DEMO_EFFECTS)}", field="--effect")
    if len(set(hidden_names)) != len(hidden_names):
        raise RigError(f"an effect is named twice in {effect!r}", field="--effect")
    for name in candidates or ():
        effect_by_name(name)  # before minutes of acquisition, not after
    out.mkdir(parents=True, exist_ok=True)  # and no directory for a demo refused
    truth = {name: dict(DEMO_EFFECTS[name]) for name in hidden_names}
    hidden = paper_params()
    for name, values in truth.items():
        hidden = hidden.with_effect(name, **values)
    # to keep the demo to minutes, its search stops after as many causes as it hid (rig diagnose goes on
    # until a round names none); the page says so
    max_causes = max(1, len(hidden_names)) if max_causes is None else max_causes
    clock = {}

    say(f"1/4 a simulated rig with an effect hidden in it; three runs through its serial devices "
        f"({duration_s:g} s each at {speed:g} x real time)")
    t = time.perf_counter()
    cfg = load_rig_config(shipped_rig_config())
    # The paper's input is a step. A slew-limited step is a staircase of a few commands, each of which
    # reaches the simulated motor a block (10-60 ms) after the host logged it: the recorded profile
    # would then differ from the applied one, while the latency of a single step is a pure delay,
    # which the angle domain does not see (docs/effects.md).
    cfg = replace(cfg, supply=replace(cfg.supply, slew_V_per_s=1e4))
    # The simulated devices are processes on this machine: on a busy one (seen: the test suite beside the demo
    # on two cores) the encoder can be starved of CPU for over the rig's 1 s, and the run ended "disconnected"
    # after minutes of demo. Their frames carry device ticks, so a late frame loses nothing: allow 10 s.
    cfg = replace(cfg, acquisition=replace(cfg.acquisition, stall_timeout_s=max(10.0, cfg.acquisition.stall_timeout_s)))
    recordings = []
    for u0 in U0_V:
        path = out / f"run{u0:+.1f}V.h5"
        result, _ = acquire_sim(cfg, VoltageProfile.step(u0), duration_s, path, params=hidden, speed=speed,
                                force=True)
        if result.status != "complete":
            raise RigError(f"the simulated acquisition ended {result.status}: {result.message}", path=path)
        say(f"    {path.name}: {result.n_samples} samples, {result.stats.frames} frames, "
            f"{result.stats.lost_frames} lost")
        recordings.append(path)
    clock["acquisition"] = time.perf_counter() - t

    say("2/4 identification of the paper's model (fewer bootstrap rounds than the paper)")
    t = time.perf_counter()
    config = paper_fit_config().with_restart(n_rounds=rounds, maxiter_full=150, maxiter_boot=50)
    runs = load_runs(recordings, config)
    fit = identify(runs, paper_params(), config,
                   progress=lambda p: say(f"    stage {p.stage}/{p.n_stages} round {p.progress.round}/"
                                          f"{p.progress.n_rounds}: F_O {p.progress.f_best:.4g}"))
    identified = save_params(fit.params, out / "identified.toml", header=result_header(fit), force=True)
    write_fit_report(fit, runs, out / "identification", force=True)
    clock["identification"] = time.perf_counter() - t

    say("3/4 diagnosis: what the model gets wrong, the cause, the gain")
    t = time.perf_counter()
    d = diagnose(runs, fit.params, config, DiagnoseSettings(candidates=candidates, max_causes=max_causes),
                 progress=lambda s: say(f"    {s}"))
    if len(d.causes) == max_causes:
        say(f"    (the demo's search stopped at {max_causes} cause{'s' if max_causes > 1 else ''}, as many as it hid; "
            "rig diagnose goes on until a round names none)")
    report = write_report(d, out / "diagnosis", force=True)
    for line in summary_lines(d):
        say(f"    {line}")
    clock["diagnosis"] = time.perf_counter() - t

    say("4/4 the report")
    write_text(out / "truth.json", json.dumps(dict(effects=truth), indent=2) + "\n", force=True)
    write_text(page, _page(truth, recordings, fit, report, clock, duration_s, speed, rounds), force)
    say(f"    {page}")
    return DemoResult(hidden_names, truth, recordings, identified, report, page, clock)


def _table(rows, head=None) -> str:
    out = ["<table>"]
    if head:
        out.append("<tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in head) + "</tr>")
    for r in rows:
        out.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>")
    return "\n".join(out + ["</table>"])


def _img(src: str, caption: str) -> str:
    return f'<figure><img src="{html.escape(src)}" alt="{html.escape(caption)}"><figcaption>{html.escape(caption)}' \
           f"</figcaption></figure>"


def _page(truth, recordings, fit, report, clock, duration_s, speed, rounds) -> str:
    verdict = outcome([c["name"] for c in report["causes"]], report.get("ambiguous") or (), truth)
    par_rows = [(n, f"{v0:.4g}", f"{v:.4g}", f"{100 * se:.2g} %", "not determined" if n in fit.undetermined else "")
                for n, v0, v, se in zip(fit.names, fit.initial, fit.values, fit.sensitivity.rse)]
    cand_rows = [(c["name"], f"{100 * c['signature_share']:.1f} %", f"{100 * (c['screen_gain'] or 0):.1f} %",
                  f"{c['fit_z']:.1f}" if c["fit_z"] is not None else "-",
                  f"{c['z']:.1f}" if c["z"] is not None else "-", f"{100 * c['gain']:.1f} %" if c["gain"] is not None else "-",
                  f"{c['magnitude_key']} = {c['magnitude']:.4g} +- {c['magnitude_se'] or float('nan'):.2g}")
                 for c in report["candidates"]]

    def described(name, values):
        return f"{name} with " + ", ".join(f"{k} = {v:g} {effect_by_name(name).param(k).unit}" for k, v in values.items())

    truth_text = "; ".join(described(n, v) for n, v in truth.items()) or "nothing: the rig was the paper's model"
    found = []
    for c in report["causes"]:
        text = f"{c['name']}, {c['magnitude_key']} = {c['magnitude']:.4g}"
        if c["name"] in truth:
            text += f" ({100 * (c['magnitude'] / truth[c['name']][c['magnitude_key']] - 1):+.1f} % from the truth)"
        found.append(text)
    if report["ambiguous"]:
        found.append("then a tie between " + " and ".join(report["ambiguous"]))
    found_text = "; ".join(found) or "no unmodelled effect"
    css = ("body{font-family:sans-serif;max-width:1150px;margin:2em auto;line-height:1.4}"
           "img{max-width:100%}table{border-collapse:collapse;margin:1em 0}"
           "td,th{border:1px solid #bbb;padding:2px 8px;text-align:right}th{background:#eee}"
           "figure{margin:1em 0}figcaption{color:#555;font-size:90%}.ok{color:#070}.bad{color:#a00}")
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>pendulum-rig demo</title>",
        f"<style>{css}</style></head><body>",
        "<h1>pendulum-rig: the model diagnosed on a simulated rig</h1>",
        f"<p>A simulated rig built on the paper's model, with physical effects of the catalogue hidden in it (or none), "
        f"was run three times through its serial devices like the real one ({', '.join(f'{u:g} V' for u in U0_V)}, "
        f"from rest). The recordings say nothing of the model. This page shows what the software made of them. "
        f"The demo is shorter than the paper: {duration_s:g} s runs (the paper: 60 s), the rig at {speed:g} x "
        f"real time, {rounds} bootstrap rounds per stage (the paper: 20).</p>",
        "<h2>1. The recordings</h2>",
        _table([(p.name,) for p in recordings], ["file (HDF5, docs/format.md)"]),
        "<h2>2. Identification of the paper's model</h2>",
        "<p>F_O of Eq. 8, Nelder-Mead with bootstrap restarting in two stages (first 5 s, then the whole runs), "
        f"then a least-squares polish. F_O at the fit: {fit.f:.4g}.</p>",
        _img("identification/fit.png", "Fig. 2: simulation over recording, phi and omega_f against theta"),
        _img("identification/restarts.png", "Fig. 3: F_O against the bootstrap restart"),
        _table(par_rows, ["parameter", "start (paper)", "fitted", "std. error", ""]),
        "<h2>3. Diagnosis</h2>",
        "<p>What the refitted paper model still gets wrong, against the measurement noise:</p>",
        _img("diagnosis/residuals.png", "residuals against the crank revolution"),
        _img("diagnosis/signatures.png", "mean residual over the crank phase and over phi"),
        _img("diagnosis/harmonics.png", "residual spectra in crank harmonics"),
        "<p>Every candidate of the catalogue ranked by its residual signature and by a short scan of its "
        "magnitude; the leading ones refitted and "
        "validated on runs left out of their fit. A cause must beat the noise on all runs and be confirmed on "
        f"the left-out runs, at z above {report['z_critical']:.2f} (family-wise false-alarm rate 1e-3).</p>",
        _img("diagnosis/candidates.png", "candidates: signature share and held-out significance"),
        _table(cand_rows, ["candidate", "signature share", "scan gain", "z (all runs)", "z (held out)", "held-out gain",
                           "fitted magnitude"]),
        _img("diagnosis/models.png", "the paper's model and the extended model against the data"),
        _img("diagnosis/leftovers.png", "what each model leaves, against the noise"),
        _img("diagnosis/profiles.png", "each cause's fit against the profile of F_O over its magnitude"),
        f"<p>Held-out F_O: {report['baseline_objective']:.4g} for the paper's model, "
        f"{report['extended_objective']:.4g} for the extended model ({abs(report['gain_percent']):.1f} % "
        f"{'lower' if report['gain_percent'] >= 0 else 'higher'}). "
        f"A residual well above the noise remains: {'yes' if report['unexplained'] else 'no'}. "
        "The extended parameter set is <code>diagnosis/extended.toml</code>, usable by every command.</p>",
        *(["<p>Notes of the diagnosis:</p><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in report["notes"])
            + "</ul>"] if report["notes"] else []),
        "<h2>4. What was hidden</h2>",
        f"<p>Hidden: <b>{html.escape(truth_text)}</b>.<br>Found: <b>{html.escape(found_text)}</b> "
        f"<span class='{'bad' if verdict == 'wrong' else 'ok'}'>({verdict})</span>.</p>",
        _table([(k, f"{v:.0f} s") for k, v in clock.items()], ["step", "time"]),
        "</body></html>",
    ]
    return "\n".join(parts) + "\n"
