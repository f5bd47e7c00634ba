"""Speed of the compiled simulator against scipy's solve_ivp with a plain Python RHS.

60 s of motion at u0 = -9 V (chaotic), the default tolerance, output at the
rig's 3.124 kHz, all in this one run: the compiled RK45 (the default) and
DOP853 against scipy's DOP853 (the issue's baseline) and RK45 at the same
tolerance. Prints the ratios, the evaluation counts and the time per
evaluation, step and output sample, each against the simulator as it was
before the speed work (a frozen copy, benchmarks/baseline/integrate_before.py)
measured in the same run; compile time and the cached start of a new process
are measured apart, in subprocesses.

    python benchmarks/bench_simulator.py            # everything (several minutes)
    python benchmarks/bench_simulator.py --quick    # the targets only
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.baseline import integrate_before as before  # noqa: E402
from benchmarks.python_model import make_rhs  # noqa: E402
from model.integrate import (DEFAULT_ATOL, DEFAULT_METHOD, DEFAULT_RTOL, PAPER_RATE_HZ, PAPER_Y0,  # noqa: E402
                             simulate)
from model.params import paper_params  # noqa: E402

U0 = -9.0
T = 60.0
FIRST_CALL = ("import time; t = time.perf_counter(); from model.params import paper_params; "
              "from model.integrate import simulate; simulate(paper_params(), -9.0, t_span=(0, 1)); "
              "print(time.perf_counter() - t)")


def start_time(cache_dir: str) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", FIRST_CALL], env=env, capture_output=True, text=True,
                         check=True, cwd=ROOT)
    return float(out.stdout.strip())


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return min(times), result


def interleaved(fns, repeats):
    """Best time of each callable, run in turns so that a busy machine slows all of them alike."""
    best = {name: (math.inf, None) for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t = time.perf_counter()
            result = fn()
            seconds = time.perf_counter() - t
            if seconds < best[name][0]:
                best[name] = (seconds, result)
    return best


def main():
    quick = "--quick" in sys.argv
    if not quick:
        with tempfile.TemporaryDirectory() as cache:
            cold = start_time(cache)
            warm = start_time(cache)
        print(f"start of a new process, import + first simulation: {cold:.2f} s compiling, {warm:.2f} s from "
              f"numba's cache")

    p = paper_params()
    from scipy.integrate import solve_ivp

    f = make_rhs(p, U0)
    t_eval = np.arange(0, T, 1 / PAPER_RATE_HZ)
    span = (0, T)
    runs = {}
    for label, sim in (("before", before.simulate), ("after", simulate)):
        for method in ("RK45", "DOP853"):
            sim(p, U0, t_span=(0, 1), method=method)
            runs[f"{label} {method}"] = lambda sim=sim, m=method: sim(p, U0, t_span=span, method=m)
            runs[f"{label} {method}, angles only"] = (
                lambda sim=sim, m=method: sim(p, U0, t_span=span, method=m, velocities=False))
            runs[f"{label} {method}, no output"] = lambda sim=sim, m=method: sim(p, U0, t_span=span, method=m,
                                                                                 rate_hz=0)
    rows = interleaved(runs, 5 if quick else 20)
    scipy_runs = {"scipy DOP853": lambda: solve_ivp(f, span, PAPER_Y0, method="DOP853", rtol=DEFAULT_RTOL,
                                                    atol=DEFAULT_ATOL, t_eval=t_eval),
                  "scipy DOP853, no output": lambda: solve_ivp(f, span, PAPER_Y0, method="DOP853",
                                                               rtol=DEFAULT_RTOL, atol=DEFAULT_ATOL)}
    if not quick:
        scipy_runs["scipy RK45"] = lambda: solve_ivp(f, span, PAPER_Y0, method="RK45", rtol=DEFAULT_RTOL,
                                                     atol=DEFAULT_ATOL, t_eval=t_eval)
    rows.update(interleaved(scipy_runs, 1 if quick else 2))
    print(f"60 s at u0 = {U0} V, rtol = atol = {DEFAULT_RTOL:g} for all, output at {PAPER_RATE_HZ:g} Hz "
          f"({len(t_eval)} samples); scipy with a plain Python right-hand side; 'before' is "
          f"benchmarks/baseline/integrate_before.py (the simulator before the speed work), same run")
    for name, (seconds, res) in rows.items():
        unit, scale = ("us", 1e6) if name.startswith("scipy") else ("ns", 1e9)
        print(f"  {name:32s} {seconds * 1e3:8.2f} ms  {res.nfev:7d} evaluations  "
              f"{seconds / res.nfev * scale:6.1f} {unit} per evaluation")
    ref_out = rows["scipy DOP853"][0]
    ref_none = rows["scipy DOP853, no output"][0]
    m = DEFAULT_METHOD
    n_samples = len(t_eval)
    print(f"targets (the default method, {m}; 'x' is scipy DOP853's time over ours at equal tolerance):")
    for label in ("before", "after"):
        out, r_out = rows[f"{label} {m}"]
        ang, _ = rows[f"{label} {m}, angles only"]
        none, r_none = rows[f"{label} {m}, no output"]
        print(f"  {label:6s}  no output {ref_none / none:5.0f}x (target >= 200x)   "
              f"output at {PAPER_RATE_HZ / 1e3:.3f} kHz {ref_out / out:5.0f}x (target >= 150x)   "
              f"{none / r_none.nfev * 1e9:5.1f} ns per evaluation (target <= 90)")
        print(f"  {label:6s}  {none / r_none.nsteps * 1e9:5.0f} ns per step ({r_none.nsteps} steps)   "
              f"{(out - none) / n_samples * 1e9:5.1f} ns per output sample (4 components), "
              f"{(ang - none) / n_samples * 1e9:5.1f} angles only")
    if not quick:
        for label in ("before", "after"):
            for method in ("RK45", "DOP853"):
                ratio = rows[f"scipy {method}"][0] / rows[f"{label} {method}"][0]
                print(f"  {label:6s}  {method:6s} against scipy {method}, with output: {ratio:5.0f}x")
    if not quick:
        effects_cost(p)


def effects_cost(p):
    """Each effect of the catalogue switched on alone (its typical magnitude), then all at once.

    The runs differ in their trajectories, so the time per evaluation is the
    figure to compare with the paper's model; an effect that is off must leave
    the paper's model at its own cost.
    """
    from model.effects import CATALOGUE

    t_base, rb = best_of(lambda: simulate(p, U0, t_span=(0, T), rate_hz=0), 10)
    per_eval = t_base / rb.nfev
    print(f"effects at their typical magnitude, 60 s at u0 = {U0} V, no output (best of 10; paper's model "
          f"{per_eval * 1e9:.0f} ns per evaluation):")
    cases = [(e.name, p.with_effect(e.name)) for e in CATALOGUE]
    every = p
    for e in CATALOGUE:
        every = every.with_effect(e.name)
    cases.append(("all of them", every))
    for name, q in cases:
        simulate(q, U0, t_span=(0, 0.1), rate_hz=0)
        t_e, re_ = best_of(lambda: simulate(q, U0, t_span=(0, T), rate_hz=0), 10)
        print(f"  {name:22s} {t_e * 1e3:8.2f} ms  {re_.nfev:8d} evaluations  {t_e / re_.nfev * 1e9:6.0f} ns "
              f"per evaluation ({t_e / re_.nfev / per_eval:4.2f}x)")


if __name__ == "__main__":
    main()
