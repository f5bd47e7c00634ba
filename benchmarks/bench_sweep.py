"""Speed of the full Fig. 7 sweep: -12 V to -8 V in steps of 0.01 V, with 0-1 tests.

401 voltages, each with a transient of 300 s and 1000 crank revolutions kept
(sections only, rate_hz = 0), classified (period, 0-1 test K) at each step.
Timed in this one run:

- parallel: the sweep in segments on the local cores (threads; the default);
- sequential: the same sweep as one segment in the calling thread, the baseline;
- optionally (--processes) a process pool, (--dask) a local Dask cluster.

Prints the wall time, the CPU time (CPU / wall = cores obtained: the machine
is shared, so the load average is printed too), the simulated seconds per wall
second, and where the time goes (the simulator against the classifier).

    python benchmarks/bench_sweep.py [--out DIR] [--processes] [--dask] [--no-sequential]

With --out the parallel sweep is written to DIR (sweep-up.h5, sweep-up.csv).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.integrate import default_workers, simulate  # noqa: E402
from model.params import paper_params  # noqa: E402
from pipeline.dynamics.bifurcation import SweepSettings, sweep  # noqa: E402
from pipeline.dynamics.orbits import classify_steady_state  # noqa: E402

SETTINGS = SweepSettings(-12.0, -8.0, 0.01, transient_s=300.0, revolutions=1000)


def timed(label, fn):
    load0 = os.getloadavg()[0]
    c0, t0 = time.process_time(), time.perf_counter()
    result = fn()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    load1 = os.getloadavg()[0]
    sim = result.simulated_s
    own = sum(p.sections.t[-1] for p in result.points)   # transient + kept, per voltage
    print(f"{label:>11}: {wall:6.1f} s wall, {cpu:6.1f} s CPU ({cpu / wall:.2f} cores), "
          f"{sim:.3g} s simulated in all ({sim / wall:,.0f} per wall s; the sweep's own "
          f"{own:.3g} s: {own / wall:,.0f} per wall s), load average {load0:.1f} -> {load1:.1f}")
    print(f"{'':>13}{result.n_segments} segments, {len(result.joins)} joins "
          f"({sum(not j.agree for j in result.joins)} disagreed), "
          f"{len(result.coexisting)} coexistence records "
          f"({sum(c.confirmed for c in result.coexisting)} confirmed)")
    return result, wall, cpu


def breakdown(result, cpu):
    """CPU time of the classifier (rerun on the kept sections) against the whole."""
    t0 = time.process_time()
    for p in result.points:
        classify_steady_state(p.sections, seed=SETTINGS.seed)
    cls = time.process_time() - t0
    print(f"   classifier (0-1 test included): {cls:.1f} s CPU for {len(result.points)} voltages "
          f"({cls / cpu:.0%} of the sequential sweep); the simulator and the rest: "
          f"{cpu - cls:.1f} s ({(cpu - cls) / cpu:.0%})")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="write the parallel sweep here")
    ap.add_argument("--processes", action="store_true", help="also time a process pool")
    ap.add_argument("--dask", action="store_true", help="also time a local Dask cluster")
    ap.add_argument("--no-sequential", action="store_true", help="skip the sequential baseline")
    args = ap.parse_args()
    p = paper_params()
    simulate(p, -9.0, t_span=(0.0, 1.0), rate_hz=0)       # compile / load the cache first
    n = len(SETTINGS.grid())
    print(f"Fig. 7 sweep: {n} voltages from {SETTINGS.start_V:g} to {SETTINGS.stop_V:g} V, "
          f"{SETTINGS.transient_s:g} s transient and {SETTINGS.revolutions} revolutions each, "
          f"segments of {SETTINGS.segment_points} with {SETTINGS.overlap_points} warm-up steps; "
          f"{default_workers()} cores")
    par, t_par, _ = timed("parallel", lambda: sweep(p, SETTINGS))
    if args.out:
        from pipeline.dynamics.sweepfile import write_sweep, write_table_csv

        args.out.mkdir(parents=True, exist_ok=True)
        write_sweep(args.out / "sweep-up.h5", par, force=True)
        write_table_csv(args.out / "sweep-up.csv", par.table(), force=True)
    if args.processes:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(default_workers()) as ex:
            timed("processes", lambda: sweep(p, SETTINGS, executor=ex))
    if args.dask:
        import distributed

        with distributed.LocalCluster(n_workers=default_workers(), threads_per_worker=1,
                                      dashboard_address=None) as cluster, \
                distributed.Client(cluster) as client:
            timed("dask local", lambda: sweep(p, SETTINGS, executor=client.get_executor()))
    if not args.no_sequential:
        one = replace(SETTINGS, segment_points=None)
        seq, t_seq, cpu_seq = timed("sequential", lambda: sweep(p, one, workers=1))
        print(f"speed-up of the parallel sweep over the sequential one: {t_seq / t_par:.2f}x")
        differ = [f"{a.u0_V:g} V ({a.kind} {a.period or ''} / {b.kind} {b.period or ''})"
                  for a, b in zip(seq.points, par.points) if (a.kind, a.period) != (b.kind, b.period)]
        print(f"class and period agree at {n - len(differ)} of {n} voltages; sequential / "
              f"parallel differ at: {', '.join(differ) or 'none'}")
        breakdown(seq, cpu_seq)


if __name__ == "__main__":
    main()
