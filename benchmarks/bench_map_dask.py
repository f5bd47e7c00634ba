"""Scale-out of `rig map` on Dask: a two-parameter map on a local cluster of 1 and of 2 workers.

The map is u0 against the crank radius r, smaller than the issue's 100 x 40
so that it takes minutes here (the defaults: 40 voltages x 4 values of r, a
100 s transient and 200 revolutions at each point), on:

- a local Dask cluster of 1 worker (one process, one thread): the baseline;
- a local Dask cluster of 2 workers (two processes, one thread each);
- the local cores (threads), the default of `rig map`, for comparison.

Each cluster is warmed up first (every worker process loads the compiled
simulator from the numba cache, then a two-point map), so the times are of the map
alone. Prints the wall time, the efficiency of 2 workers (T1 / (2 T2)), the
cost per task (a segment of voltages) and per point, that the three maps agree
bit for bit (the plan never depends on the executor), and what a cluster of
100 workers would give for the issue's 100 x 40 map from the measured
per-point cost (docs/reproduction.md has the reasoning).

    python benchmarks/bench_map_dask.py [--voltages 40] [--values 4] [--segment 10]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.integrate import simulate  # noqa: E402
from model.params import paper_params  # noqa: E402
from pipeline.dynamics.bifurcation import SweepSettings, parameter_map  # noqa: E402


def settings(n_voltages: int, segment: int, transient_s: float, revolutions: int) -> SweepSettings:
    step = 0.1
    # a segment's first warm-up step starts from rest: 3 transients there (rig map's default is 1000 s)
    return SweepSettings(-12.0, -12.0 + step * (n_voltages - 1), step, transient_s=transient_s,
                         start_transient_s=3 * transient_s, confirm_s=2 * transient_s,
                         revolutions=revolutions, segment_points=segment)


def timed_map(label, params, values, s, executor=None, workers=None):
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    m = parameter_map(params, "r", values, s, executor=executor, workers=workers)
    wall = time.perf_counter() - t0
    n_points = len(values) * len(m.u0_V)
    n_tasks = sum(sw.n_segments for sw in m.sweeps)
    print(f"{label:>16}: {wall:7.1f} s wall for {n_points} points in {n_tasks} segments "
          f"({wall / n_points * 1e3:.0f} ms a point, {m.simulated_s:.3g} s simulated), "
          f"load average {load0:.1f} -> {os.getloadavg()[0]:.1f}")
    return m, wall


def _load_simulator():
    """Load the compiled simulator from the numba cache in this (worker) process."""
    simulate(paper_params(), -9.0, t_span=(0.0, 1.0), rate_hz=0)


def same(a, b) -> bool:
    return all(np.array_equal(x.K, y.K, equal_nan=True) and x.kinds == y.kinds and x.periods == y.periods
               for x, y in zip(a.sweeps, b.sweeps))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--voltages", type=int, default=40, help="u0 values (0.1 V apart from -12 V)")
    ap.add_argument("--values", type=int, default=4, help="values of r")
    ap.add_argument("--segment", type=int, default=10, help="voltages per segment (a task)")
    ap.add_argument("--transient", type=float, default=100.0, help="s discarded at each voltage")
    ap.add_argument("--revolutions", type=int, default=200, help="crank revolutions kept at each voltage")
    args = ap.parse_args()
    import distributed

    p = paper_params()
    simulate(p, -9.0, t_span=(0.0, 1.0), rate_hz=0)        # compile / load the cache in this process
    r_values = p.r * np.linspace(0.95, 1.05, args.values)
    s = settings(args.voltages, args.segment, args.transient, args.revolutions)
    warm = settings(2, 1, 1.0, 30)
    print(f"map: {args.voltages} voltages x {args.values} values of r, segments of {args.segment} "
          f"voltages, {args.transient:g} s transient and {args.revolutions} revolutions a point")
    walls, maps = {}, {}
    for n in (1, 2):
        with distributed.LocalCluster(n_workers=n, threads_per_worker=1, dashboard_address=None,
                                      processes=True) as cluster, distributed.Client(cluster) as client:
            ex = client.get_executor()
            t0 = time.perf_counter()
            client.run(_load_simulator)                                 # on every worker, not just the first free
            parameter_map(p, "r", r_values[:n], warm, executor=ex)
            print(f"{'':>18}({n} worker{'s' * (n > 1)}: warm-up {time.perf_counter() - t0:.1f} s)")
            maps[n], walls[n] = timed_map(f"dask, {n} worker{'s' * (n > 1)}", p, r_values, s, executor=ex)
    maps["threads"], walls["threads"] = timed_map("local threads", p, r_values, s)
    eff = walls[1] / (2 * walls[2])
    print(f"efficiency of 2 workers over 1: {eff:.0%} (speed-up {walls[1] / walls[2]:.2f}x)")
    print(f"the three maps agree bit for bit: {same(maps[1], maps[2]) and same(maps[1], maps['threads'])}")
    # on paper: the 100 x 40 map at these settings, from the 1-worker cost of a task (a segment)
    per_task = walls[1] / sum(sw.n_segments for sw in maps[1].sweeps)
    tasks = 40 * math.ceil(100 / args.segment)
    print(f"measured: {per_task:.2f} s a task on 1 worker ({args.segment} voltages and their warm-up)")
    for workers in (1, 2, 100):
        waves = math.ceil(tasks / workers)
        print(f"on paper, 100 x 40 at these settings on {workers:>3} workers: {tasks} tasks, {waves} waves, "
              f"~{waves * per_task:,.0f} s wall (efficiency {tasks / (waves * workers):.0%} from the waves alone)")

if __name__ == "__main__":
    main()
