"""Speed of the compiled simulator against scipy's solve_ivp with a plain Python RHS.

60 s of motion at u0 = -9 V (chaotic), the default tolerance, output at the
rig's 3.124 kHz, all in this one run: the compiled RK45 (the default) and
DOP853 against scipy's DOP853 (the issue's baseline) and RK45 at the same
tolerance. Prints the ratios, the evaluation counts and the time per
evaluation; compile time and the cached start of a new process are measured
apart, in subprocesses.

    python benchmarks/bench_simulator.py
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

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


def main():
    with tempfile.TemporaryDirectory() as cache:
        cold = start_time(cache)
        warm = start_time(cache)
    print(f"start of a new process, import + first simulation: {cold:.2f} s compiling, {warm:.2f} s from "
          f"numba's cache")

    p = paper_params()
    from scipy.integrate import solve_ivp

    f = make_rhs(p, U0)
    t_eval = np.arange(0, T, 1 / PAPER_RATE_HZ)
    rows = {}
    for method in ("RK45", "DOP853"):
        simulate(p, U0, t_span=(0, 1), method=method)
        rows[f"compiled {method}"] = best_of(lambda: simulate(p, U0, t_span=(0, T), method=method), 20)
        rows[f"compiled {method}, no output"] = best_of(
            lambda: simulate(p, U0, t_span=(0, T), method=method, rate_hz=0), 20)
        rows[f"scipy {method}"] = best_of(
            lambda: solve_ivp(f, (0, T), PAPER_Y0, method=method, rtol=DEFAULT_RTOL, atol=DEFAULT_ATOL,
                              t_eval=t_eval), 2)
    print(f"60 s at u0 = {U0} V, rtol = atol = {DEFAULT_RTOL:g} for all, output at {PAPER_RATE_HZ:g} Hz "
          f"({len(t_eval)} samples); scipy with a plain Python right-hand side")
    for name, (seconds, res) in rows.items():
        unit, scale = ("us", 1e6) if name.startswith("scipy") else ("ns", 1e9)
        print(f"  {name:28s} {seconds * 1e3:8.2f} ms  {res.nfev:7d} evaluations  "
              f"{seconds / res.nfev * scale:6.1f} {unit} per evaluation")
    default = rows[f"compiled {DEFAULT_METHOD}"][0]
    print(f"speed ratio, the default ({DEFAULT_METHOD}) against scipy DOP853: "
          f"{rows['scipy DOP853'][0] / default:.0f}x ({T / default:.0f} simulated s per wall s)")
    for method in ("RK45", "DOP853"):
        print(f"speed ratio, same method ({method}): {rows[f'scipy {method}'][0] / rows[f'compiled {method}'][0]:.0f}x")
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
