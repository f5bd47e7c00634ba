"""pendulum-rig from Python, top to bottom: simulate, record, identify, test for chaos, diagnose.

Run it from the repository root::

    python examples/from_python.py              # writes into a new temporary directory
    python examples/from_python.py out/         # or into out/ (made if missing)

It writes only into that directory: three recordings (HDF5), the identified
parameter set (TOML) and three figures (PNG), and prints where. Everything is
short (6 s runs, a few fit iterations) so that it finishes in a minute or two;
the paper's own identification (60 s runs, 800 iterations) is ``rig identify``
with ``pipeline/fit/fit.toml`` (docs/identify.md). docs/python.md explains each step.
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
from dataclasses import replace
from pathlib import Path


from model import CATALOGUE, RigError, effect_by_name, paper_params, save_params, simulate
from pipeline.data import (EncoderResolution, prepare_run, read_recording, save_figure, simulate_recording,
                           write_recording)
from pipeline.diagnosis import DiagnoseSettings, plot_residuals, summary_lines
from pipeline.diagnosis.diagnose import diagnose   # the function, from its module of the same name
from pipeline.dynamics import phi_on_circle, plot_pq, subsample, zero_one_test
from pipeline.fit import fit_series, param_unit, paper_fit_config, plot_fit
from pipeline.fit.identify import identify         # likewise

RUNS_V = (-10.8, -8.0, -6.5)    # the paper's three identification runs (Sect. 3), V
RUN_S = 6.0                     # length of each recording, s (the paper's: 60 s; on 4 s the diagnosis
                                # has too few crank revolutions to name the effect)
ENCODER = EncoderResolution(4096, 4096)   # counts per revolution of the crank and pendulum encoders
HIDDEN = ("guide-tilt", {"alpha": 0.01})  # the effect our simulated rig has and the paper's model lacks: rad
FITTED = ("K_M", "C_O", "r")    # the parameters this short example identifies (the paper fits 14)


def main(out: Path, force: bool = False) -> None:
    out.mkdir(parents=True, exist_ok=True)
    paper = paper_params()

    # 1. The paper's model: a 5 s step to -10.8 V from the paper's initial state (pendulum at rest).
    res = simulate(paper, -10.8, t_span=(0.0, 5.0))
    crank_hz = abs(res.theta[-1] - res.theta[0]) / (2 * math.pi) / (res.t[-1] - res.t[0])
    print(f"simulated {res.t[-1]:.1f} s at -10.8 V: {len(res.t)} samples, crank {crank_hz:.2f} rev/s, "
          f"pendulum within {res.phi.min():+.3f} .. {res.phi.max():+.3f} rad")

    # 2. A rig that differs from the paper's model: one effect of the catalogue switched on.
    print(f"the catalogue has {len(CATALOGUE)} effects: {', '.join(e.name for e in CATALOGUE)}")
    effect, values = HIDDEN
    rig = paper.with_effect(effect, **values)
    print(f"hidden in the simulated rig: {effect} ({effect_by_name(effect).summary}), "
          + ", ".join(f"{k} = {v} {effect_by_name(effect).param(k).unit}" for k, v in values.items()))

    # 3. Three recordings as the rig makes them: encoder counts, and no trace of the model in the file.
    paths = []
    for u0 in RUNS_V:
        rec = simulate_recording(rig, u0, RUN_S, encoder=ENCODER, hide_model=True)
        paths.append(write_recording(out / f"run{u0:+.1f}V.h5", rec, force=force))
    recordings = [read_recording(p) for p in paths]
    rec = recordings[0]
    print(f"wrote and read back {len(paths)} recordings, e.g. {paths[0].name}: {len(rec)} samples at "
          f"{rec.meta.sample_rate_hz:.0f} Hz, source {rec.meta.source!r}")

    # 4. Identify K_M, C_O and r on them with the paper's model, from a start 10 % off, with a short fit.
    base = paper_fit_config()
    config = replace(base, fitted=tuple(f for f in base.fitted if f.name in FITTED),
                     held=base.held + tuple(f.name for f in base.fitted if f.name not in FITTED),
                     stages=(replace(base.stages[0], duration_s=1.0), base.stages[1]))
    config = config.with_restart(n_rounds=2, maxiter_full=25, maxiter_boot=10)
    runs = [prepare_run(r, config, source=p.name) for r, p in zip(recordings, paths)]
    start = paper.replace(K_M=1.1 * paper.K_M, C_O=0.9 * paper.C_O, r=1.1 * paper.r)
    result = identify(runs, start, config)
    print(f"identified in {result.seconds:.0f} s: F_O = {result.f:.4g}")
    for name, value in zip(result.names, result.values):
        print(f"  {name:4s} = {value:.5g} {param_unit(name):8s} (paper {getattr(paper, name):.5g})")
    fitted_toml = save_params(result.params, out / "fitted.toml", force=force)

    # 5. The 0-1 test on a chaotic steady state: -9 V, 20 s of transient dropped, phi every 0.25 s.
    chaotic = simulate(paper, -9.0, t_span=(0.0, 300.0), rate_hz=100.0)
    steady = chaotic.t > 20.0
    _, phi_sampled = subsample(chaotic.t[steady], phi_on_circle(chaotic.phi[steady]), 0.25)
    z = zero_one_test(phi_sampled)
    print(f"0-1 test at -9 V: K = {z.K:.3f} on {z.n_samples} samples (near 1: chaos, near 0: regular)")

    # 6. Diagnose: which effect of the catalogue the recordings show that the paper's model lacks.
    # Two candidates (both shift the pendulum's mean angle; only the tilt pulls the slider along the guide)
    # and fewer, shorter fits than ``rig diagnose`` makes (its defaults: DiagnoseSettings()).
    settings = DiagnoseSettings(candidates=("phi-offset", "guide-tilt"), refit=2, refit_screened=1,
                                stage_s=3.0, stage_iterations=20, fit_iterations=15, full_starts=1, scan_s=3.0)
    diagnosis = diagnose(runs, result.params, config, settings)
    print("diagnosis:")
    for line in summary_lines(diagnosis):
        print("  " + line)

    # 7. Figures: each plot function returns a Figure and writes nothing; we write them.
    written = [
        save_figure(plot_fit(fit_series(runs, result.params, config), [p.name for p in paths]),
                    out / "fit.png", force=force),
        save_figure(plot_residuals(diagnosis), out / "residuals.png", force=force),
    ]
    fig = plot_pq(z, title="0-1 test at -9 V")   # in a notebook, ``fig`` on its own line shows it
    fig.axes[0].set_title("(p, q) walk at c = 1 rad: it diffuses", fontsize="small")
    written.append(save_figure(fig, out / "pq.png", force=force))  # fig.savefig(path) works too

    print("wrote:")
    for path in [*paths, fitted_toml, *written]:
        print(f"  {path}")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", type=Path, help="output directory (default: a new temporary directory)")
    ap.add_argument("--force", action="store_true", help="overwrite files of an earlier run in OUT")
    args = ap.parse_args(argv)
    if args.out is None:
        args.out = Path(tempfile.mkdtemp(prefix="pendulum-rig-example-"))
    return args


if __name__ == "__main__":
    args = parse_args()
    try:
        main(args.out, args.force)
    except RigError as exc:        # a problem the user can fix: one line, no traceback
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
