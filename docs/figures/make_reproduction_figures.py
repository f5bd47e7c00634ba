"""Figures and tables of docs/reproduction.md: the paper's Fig. 4, 5 and 7 recomputed.

    python docs/figures/make_reproduction_figures.py [--force] [--sweeps DIR]

1. Fig. 4 and 5: the nine voltages of Fig. 4 from the paper's initial state,
   classified after transients of 300, 1000, 3000 and 10,000 s (1000
   revolutions kept each time); portraits and spectra after 10,000 s.
2. Fig. 7: the quasi-static sweeps up and down, -12 V to -8 V in steps of
   0.01 V with the default settings (300 s transient, 1000 revolutions);
   read from DIR/sweep-up.h5 and DIR/sweep-down.h5 if they exist, else
   computed and written there (DIR defaults to ./runs/fig7). The tables
   compare them with the intervals of Sect. 4.2.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from model.params import paper_params  # noqa: E402
from pipeline.dynamics.bifurcation import SweepSettings, sweep_both  # noqa: E402
from pipeline.data.figures import save_figure  # noqa: E402
from pipeline.dynamics.plots import (plot_bifurcation, plot_class_strips,  # noqa: E402
                            plot_orbit_grid)
from pipeline.dynamics.steady import steady_orbit  # noqa: E402
from pipeline.dynamics.sweepfile import read_sweep, write_sweep, write_table_csv  # noqa: E402

OUT = ROOT / "docs" / "figures"
# Sect. 4.1 of the paper: the voltage and what Fig. 4 shows there
FIG4 = [(-11.75, "period 5"), (-11.55, "period 1"), (-11.25, "quasi-periodic"),
        (-10.5, "period 3"), (-10.2, "quasi-periodic"), (-9.75, "period 11"),
        (-9.5, "period 4"), (-9.0, "chaotic"), (-8.25, "period 1")]
TRANSIENTS_S = (300.0, 1000.0, 3000.0, 10000.0)
SAMPLE_S = 400.0     # at 3124 Hz for the portraits and spectra: Welch resolution 0.024 Hz
# Sect. 4.2 of the paper: the intervals of Fig. 7 (open intervals, V)
REGULAR = [(-12.0, -9.85), (-9.5, -9.14), (-8.37, -8.0)]
CHAOTIC = [(-9.86, -9.51), (-9.13, -8.38)]
QUASI = [(-11.50, -11.05), (-10.55, -10.05)]
REFERENCE = ([(a, b, "regular") for a, b in REGULAR] + [(a, b, "chaotic") for a, b in CHAOTIC]
             + [(a, b, "quasi-periodic") for a, b in QUASI])


def verdict(kind, period):
    return f"period {period}" if kind == "periodic" else kind


def fig4(force):
    p = paper_params()
    print("| u0 [V] | paper (Fig. 4) | " + " | ".join(f"after {t:g} s" for t in TRANSIENTS_S) + " |")
    print("|---|---|" + "---|" * len(TRANSIENTS_S))
    finals = []
    for u0, paper in FIG4:
        cells = []
        for t in TRANSIENTS_S:
            o = steady_orbit(p, u0, None, transient_s=t, revolutions=1000,
                             sample_s=SAMPLE_S if t == TRANSIENTS_S[-1] else 0.0)
            K = "K undefined" if not np.isfinite(o.K) else f"K = {o.K:.2f}"
            settling = (" (settling)" if "settling" in o.state.reason else
                        f" (confidence {o.state.confidence:.2f})" if o.state.confidence < 0.9 else "")
            cells.append(f"{verdict(o.kind, o.period)}{settling}, {K}")
        finals.append(o)
        print(f"| {u0:g} | {paper} | " + " | ".join(cells) + " |")
    titles = [f"u0 = {u0:g} V: {verdict(o.kind, o.period)}" for (u0, _), o in zip(FIG4, finals)]
    save_figure(plot_orbit_grid(finals, titles=titles,
                                title="Phase portraits and Poincare points after 10,000 s from the paper's "
                                      "initial state (cf. Fig. 4)"), OUT / "repro_fig4_portraits.png", force)
    save_figure(plot_orbit_grid(finals, what="spectrum", titles=titles,
                                title=f"Welch spectra of phi, {SAMPLE_S:g} s at 3124 Hz after 10,000 s (cf. Fig. 5)"),
                OUT / "repro_fig5_spectra.png", force)
    return finals


def sweeps(directory: Path, force):
    up_path, down_path = directory / "sweep-up.h5", directory / "sweep-down.h5"
    if up_path.exists() and down_path.exists():
        up, down = read_sweep(up_path), read_sweep(down_path)
    else:
        directory.mkdir(parents=True, exist_ok=True)
        up, down = sweep_both(paper_params(), SweepSettings(-12.0, -8.0, 0.01),
                              progress=lambda d, n: print(f"\r{d}/{n}", end="", file=sys.stderr))
        write_sweep(up_path, up, force=True)
        write_sweep(down_path, down, force=True)
    for sw in (up, down):
        write_table_csv(OUT / f"repro_fig7_sweep-{sw.direction}.csv", sw.table(), force=True)
    save_figure(plot_bifurcation([up, down], title="Quasi-static sweeps of u0, 300 s transient and 1000 "
                                                   "revolutions per step (cf. Fig. 7)"),
                OUT / "repro_fig7_bifurcation.png", force)
    save_figure(plot_class_strips([up, down], reference=REFERENCE,
                                  title="The class at each voltage against the intervals of Sect. 4.2"),
                OUT / "repro_fig7_classes.png", force)
    return up, down


def runs(sw):
    """Maximal runs of one verdict along a sweep, in increasing u0: (low, high, verdict)."""
    order = np.argsort(sw.u0_V)
    out = []
    for i in order:
        p = sw.points[i]
        v = verdict(p.kind, p.period)
        if out and out[-1][2] == v:
            out[-1][1] = p.u0_V
        else:
            out.append([p.u0_V, p.u0_V, v])
    return out


def interval_table(up, down):
    def inside(sw, a, b):
        return [p for p in sw.points if a < p.u0_V < b]

    print("\n| paper interval | class | up: share of that class | down: share |")
    print("|---|---|---|---|")
    for a, b, kind in REFERENCE:
        cells = []
        for sw in (up, down):
            pts = inside(sw, a, b)
            ok = [p for p in pts if (p.kind != "chaotic" if kind == "regular" else p.kind == kind)]
            cells.append(f"{len(ok)}/{len(pts)}")
        print(f"| ({a:g}, {b:g}) | {kind} | " + " | ".join(cells) + " |")
    for sw in (up, down):
        print(f"\nruns of one verdict, sweep {sw.direction}:")
        for lo, hi, v in runs(sw):
            print(f"  {lo:7.2f} .. {hi:7.2f}  {v}")
        print(f"coexistence records ({sw.direction}):")
        for c in sw.coexisting:
            print(f"  {c.u0_V:7.2f} {verdict(c.kind, c.period):15s} confirmed={c.confirmed}  "
                  f"{c.detail[:160]}")
        print("joins:", [(j.u0_V, j.agree, j.repaired) for j in sw.joins])
        for kind in ("periodic", "quasi-periodic", "chaotic"):
            K = np.array([p.K for p in sw.points if p.kind == kind])
            K = K[np.isfinite(K)]
            if K.size:
                print(f"  K for {kind}: n = {K.size}, median {np.median(K):.3f}, "
                      f"range {K.min():.3f} .. {K.max():.3f}")


def main():
    force = "--force" in sys.argv
    directory = ROOT / "runs" / "fig7"
    if "--sweeps" in sys.argv:
        directory = Path(sys.argv[sys.argv.index("--sweeps") + 1])
    fig4(force)
    up, down = sweeps(directory, force)
    interval_table(up, down)
    print("\nFig. 4 voltages in the sweeps:")
    for u0, paper in FIG4:
        a = [p for p in up.points if p.u0_V == u0][0]
        b = [p for p in down.points if p.u0_V == u0][0]
        print(f"  {u0:g} V: paper {paper}; up {verdict(a.kind, a.period)}; "
              f"down {verdict(b.kind, b.period)}")
    print(f"\nsweeps: {up.wall_s:.0f} s wall for both, {up.simulated_s + down.simulated_s:.3g} s simulated")


if __name__ == "__main__":
    main()
