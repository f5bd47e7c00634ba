"""Time of a diagnosis of the paper's three 60 s runs, stage by stage (issue 14's "under 3 minutes").

The runs: the paper's model with one catalogue effect hidden (default
phi-offset, delta_phi = 0.02 rad), -10.8, -8 and -6.5 V steps, 4096-count
encoders with 1e-4 rad of white noise before the counter, as the slow
diagnosis tests make them. The diagnosis starts from the paper's values with
the whole catalogue and the discovery on (the defaults of `rig diagnose`).
Prints the wall time of each stage (`report.json` has the same under
`seconds`), the total, and what was named, so a faster diagnosis can be
checked to name the same.

    python benchmarks/bench_diagnose.py [--effect phi-offset] [--duration 60] [--workers N]
    python benchmarks/bench_diagnose.py --effect guide-tilt,air-drag      # two at once
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.effects import effect_by_name  # noqa: E402
from model.params import paper_params  # noqa: E402
from pipeline.data.recording import EncoderResolution  # noqa: E402
from pipeline.data.runs import prepare_run  # noqa: E402
from pipeline.data.simulation import simulate_recording  # noqa: E402
from pipeline.diagnosis.diagnose import DiagnoseSettings, diagnose  # noqa: E402
from pipeline.fit.config import paper_fit_config  # noqa: E402

U0 = (-10.8, -8.0, -6.5)
VALUES = {"phi-offset": dict(delta_phi=0.02), "guide-tilt": dict(alpha=0.005),
          "crank-imbalance": dict(m_e_e=5e-4, delta=1.0), "air-drag": dict(c_a=1e-5, r_a=0.1), "none": {}}


def runs_with(effect: str, duration_s: float, seed: int = 0):
    """The three runs with ``effect`` hidden ("none", one name, or names joined by commas: all at once)."""
    p = paper_params()
    for name in ([] if effect == "none" else effect.split(",")):
        p = p.with_effect(name, **VALUES[name])
    rng, q, cfg = np.random.default_rng(seed), 2 * math.pi / 4096, paper_fit_config()
    out = []
    for u in U0:
        rec = simulate_recording(p, u, duration_s, encoder=EncoderResolution(4096, 4096), hide_model=True)
        th = rec.theta_rad + 1e-4 * rng.standard_normal(len(rec))
        ph = rec.phi_rad + 1e-4 * rng.standard_normal(len(rec))
        rec = replace(rec, theta_rad=(np.floor(th / q) + 0.5) * q, phi_rad=(np.floor(ph / q) + 0.5) * q,
                      theta_counts=None, phi_counts=None)
        out.append(prepare_run(rec, cfg, source=f"{u:g} V"))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--effect", default="phi-offset",
                    help=f"what is hidden: none, or one or more (comma-separated) of {', '.join(sorted(VALUES)[:-1])}")
    ap.add_argument("--duration", type=float, default=60.0, help="s per run")
    ap.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    args = ap.parse_args()
    for name in ([] if args.effect == "none" else args.effect.split(",")):
        if name not in VALUES:
            ap.error(f"--effect: no magnitude here for {name!r}; known: {', '.join(sorted(VALUES))}")
        effect_by_name(name)
    runs = runs_with(args.effect, args.duration)
    load0, t0 = os.getloadavg()[0], time.perf_counter()
    d = diagnose(runs, paper_params(), paper_fit_config(), DiagnoseSettings(workers=args.workers))
    wall = time.perf_counter() - t0
    print(f"diagnosis of three {args.duration:g} s runs with {args.effect} hidden: {wall:.0f} s wall "
          f"({wall / 60:.1f} min), load average {load0:.1f} -> {os.getloadavg()[0]:.1f}")
    for stage, s in sorted(d.seconds.items(), key=lambda kv: -kv[1]):
        if stage != "total":
            print(f"  {stage:<36} {s:7.1f} s  {s / d.seconds['total']:5.1%}")
    named = ", ".join(f"{c.name} ({c.magnitude:.4g} +- {c.magnitude_se:.2g}, gain {c.gain_percent:.1f} %, z {c.z:.1f})"
                      for c in d.causes)
    print(f"hidden: {args.effect} ({', '.join(f'{k} = {v:g}' for n in args.effect.split(',') for k, v in VALUES.get(n, {}).items())})")
    print(f"named: {named or 'nothing'} (tie: {', '.join(d.ambiguous) or 'none'}); "
          f"discovery: {'accepted' if d.discovery and d.discovery.accepted else 'none accepted'}; "
          f"unexplained: {d.unexplained}")


if __name__ == "__main__":
    main()
