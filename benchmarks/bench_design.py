"""Designed run against a random one: how often one more run resolves a tie between two explanations.

Each case hides one effect of a near-miss pair (docs/effects.md Sect. 4: pairs
whose angle-domain remainders look alike) at a magnitude one to three times its
conservative detection threshold at 4096 counts (Sect. 5), in the paper's three
runs (steps to -10.8, -8.0, -6.5 V from rest), read at 4096 counts after white
noise of 1e-4 rad. The diagnosis, restricted to the pair, decides:

- if it names a cause, the case is resolved on three runs and is left out (the
  cases are the unresolved ones by the diagnosis's own rule, not chosen);
- if it ties them or names neither (an effect near its threshold),
  ``design_discrimination`` proposes a run to tell the two apart, which is
  "recorded" (the truth simulated under it, read the same way) and the
  diagnosis runs again on four runs; so does a fourth run that is one more
  step at a voltage drawn uniformly within the limits, of the same length.

It prints one line per case and the share resolved correctly by each, and
writes every case to ``--out`` (JSON lines) as it goes, so a stopped run keeps
what it did. Usage::

    python benchmarks/bench_design.py [--duration 20] [--fourth-duration 24|need] [--cases 11] [--out bench_design.jsonl]
    python benchmarks/bench_design.py --u0=-8,-8,-8 ...   # three repeats in one regime
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.effects import effect_by_name  # noqa: E402
from model.params import paper_params  # noqa: E402
from model.voltage import VoltageProfile  # noqa: E402
from pipeline.data.runs import prepare_run  # noqa: E402
from pipeline.data.simulation import simulate_recording  # noqa: E402
from pipeline.design import Limits, competitors_from_report, design_long_enough, slew_limited  # noqa: E402
from pipeline.design.prediction import PAPER_START  # noqa: E402
from pipeline.diagnosis.diagnose import DiagnoseSettings, diagnose  # noqa: E402
from pipeline.diagnosis.report import report_json  # noqa: E402
from pipeline.fit.config import paper_fit_config  # noqa: E402

P = paper_params()
CFG = paper_fit_config()
U0 = (-10.8, -8.0, -6.5)
Q = 2 * math.pi / 4096
SIGMA_RAD = 1e-4
MAX_NEED_S = 60.0  # the longest fourth run --fourth-duration need records, s

# (hidden effect, its values, the rival): 1-3 x the conservative 4096-count threshold of docs/effects.md,
# then half of it
CASES = [
    ("air-drag", dict(c_a=2e-6, r_a=0.1), "pivot-stribeck"),
    ("crank-imbalance", dict(m_e_e=5e-5, delta=math.pi / 2), "guide-tilt"),
    ("guide-tilt", dict(alpha=7e-4), "crank-imbalance"),
    ("pivot-stribeck", dict(M_st=3e-3, v_st=1.0), "motor-inductance"),
    ("phi-offset", dict(delta_phi=2.5e-3), "guide-tilt"),
    ("air-drag", dict(c_a=4e-6, r_a=0.1), "pivot-stribeck"),
    ("crank-imbalance", dict(m_e_e=1e-4, delta=math.pi / 2), "guide-tilt"),
    ("pivot-stribeck", dict(M_st=6e-3, v_st=1.0), "air-drag"),
    ("guide-tilt", dict(alpha=1.5e-3), "phi-offset"),
    ("motor-inductance", dict(tau_e=1e-2), "pivot-stribeck"),
    ("motor-inductance", dict(tau_e=5e-3), "pivot-stribeck"),
    # half the conservative threshold: where three runs may name nothing
    ("air-drag", dict(c_a=9e-7, r_a=0.1), "pivot-stribeck"),
    ("guide-tilt", dict(alpha=3e-4), "crank-imbalance"),
    ("pivot-stribeck", dict(M_st=1.5e-3, v_st=1.0), "motor-inductance"),
    ("phi-offset", dict(delta_phi=7e-4), "guide-tilt"),
]


def read(rec, rng):
    th = (np.floor((rec.theta_rad + SIGMA_RAD * rng.standard_normal(len(rec))) / Q) + 0.5) * Q
    ph = (np.floor((rec.phi_rad + SIGMA_RAD * rng.standard_normal(len(rec))) / Q) + 0.5) * Q
    return replace(rec, theta_rad=th, phi_rad=ph)


def record(truth, profile, duration_s, rng, name):
    rec = simulate_recording(truth, profile, duration_s, y0=PAPER_START, hide_model=True)
    return prepare_run(read(rec, rng), CFG, source=name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=20.0, help="length of each run, s")
    ap.add_argument("--cases", type=int, default=len(CASES))
    ap.add_argument("--start", type=int, default=0, help="the first case (to go on after a stop)")
    ap.add_argument("--scale", type=float, default=1.0, help="every hidden headline magnitude times this")
    ap.add_argument("--budget", type=int, default=10, help="profiles per family in the design")
    ap.add_argument("--fourth-duration", default=None,
                    help="length of the fourth run, designed and random alike, s (default: --duration); or "
                         "'need': designed at --duration, then again at the length rig design says the pooled "
                         "diagnosis needs (at most 60 s), the random step as long")
    ap.add_argument("--u0", default=",".join(map(str, U0)),
                    help="the three runs' step voltages, V, comma-separated (default the paper's); e.g. -8,-8,-8 "
                         "for three repeats in one regime")
    ap.add_argument("--out", type=Path, default=Path("bench_design.jsonl"))
    args = ap.parse_args(argv)
    u0 = tuple(float(u) for u in args.u0.split(","))
    by_need = args.fourth_duration == "need"
    fourth_s = args.duration if by_need or args.fourth_duration is None else float(args.fourth_duration)
    # its "recorded" runs are simulated under the exact profile: no command comes late
    limits = Limits(-12.0, 12.0, 4.0, fourth_s, -1.0, command_jitter_s=0.0)
    tally = dict(cases=0, designed=0, random=0, designed_wrong=0, random_wrong=0)
    with args.out.open("a", encoding="utf-8") as log:
        for k, (effect, values, rival) in list(enumerate(CASES))[args.start: args.cases]:
            t0 = time.perf_counter()
            rng = np.random.default_rng(100 + k)
            head = effect_by_name(effect).headline
            values = {**values, head: values[head] * args.scale}
            truth = P.with_effect(effect, **values)
            runs = [record(truth, VoltageProfile.step(u), args.duration, rng, f"run {i + 1}, {u} V")
                    for i, u in enumerate(u0)]
            settings = DiagnoseSettings(candidates=(effect, rival), refit=2, max_causes=1)
            first = diagnose(runs, P, CFG, settings)
            row = dict(hidden=effect, values=values, rival=rival, u0_V=u0, first_cause=first.cause,
                       first_ambiguous=list(first.ambiguous))
            if first.cause is not None:
                row["note"] = "named on three runs: left out"
                print(f"{effect} {values} vs {rival}: {first.cause} on three runs (resolved)", flush=True)
            else:
                tally["cases"] += 1
                models = competitors_from_report(report_json(first, None), P, CFG)
                families = ("step", "two-levels", "ramp", "levels")
                d, need_z, need_s = design_long_enough(runs, models, CFG, limits, first.z_critical,
                                                       max_s=MAX_NEED_S if by_need else 0.0, budget=args.budget,
                                                       families=families)
                this_s = d.duration_s
                u_random = float(rng.uniform(-12.0, -limits.u_floor_V))
                fourth = {"designed": d.profile, "random": slew_limited([0.0], [u_random], limits.slew_V_per_s)}
                for name, prof in fourth.items():
                    new = record(truth, prof, this_s, rng, name)
                    again = diagnose(runs + [new], P, CFG, settings)
                    row[f"{name}_cause"] = again.cause
                    row[f"{name}_ambiguous"] = list(again.ambiguous)
                    # each candidate's pooled held-out z and fit z over the model without it, against z_crit
                    row[f"{name}_z"] = {c.effect: [round(c.z, 2), round(c.fit_z, 1)] for c in again.candidates}
                    row["z_critical"] = round(again.z_critical, 2)
                    right = again.cause == effect
                    tally[name] += int(right)
                    tally[f"{name}_wrong"] += int(again.cause not in (None, effect))
                row["first_z"] = {c.effect: [round(c.z, 2), round(c.fit_z, 1)] for c in first.candidates}
                row["design_pairs"] = {f"{s.truth} true, {s.rival} refitted": round(s.z_paired, 2)
                                       for s in d.separations}
                row.update(design=d.description, design_z=d.score, reference_z=d.reference_score, fourth_s=this_s,
                           pooled_need_z=need_z, pooled_need_s=need_s,
                           random_V=u_random, design_seconds=round(d.seconds, 1))
                state = "tie" if first.ambiguous else "nothing named"
                print(f"{effect} {values} vs {rival}: {state}; designed ({d.description}, z {d.score:.3g}, "
                      f"the pooled need {need_z:.3g}: about {need_s:.0f} s; recorded {this_s:g} s) -> "
                      f"{row['designed_cause']}; random step {u_random:.2f} V -> {row['random_cause']}", flush=True)
            row["seconds"] = round(time.perf_counter() - t0, 1)
            log.write(json.dumps(row) + "\n")
            log.flush()
    n = tally["cases"]
    if n:
        print(f"unresolved cases: {n}; resolved right by the designed run: {tally['designed']}/{n}, by a random "
              f"step: {tally['random']}/{n}; ratio {tally['designed'] / max(tally['random'], 1):.2f}; wrong causes "
              f"named: designed {tally['designed_wrong']}, random {tally['random_wrong']}")
    else:
        print("every case was resolved on three runs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
