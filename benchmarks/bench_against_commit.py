"""Speed of this tree against an earlier commit, measured in the same run: simulator, F_O, sweep, diagnosis.

The earlier commit is checked out into a temporary git worktree; each job runs
in a fresh subprocess in one tree, then the other, alternating, ``--repeats``
times, and the best time of each is kept (the machine is shared: the best of
several is the least disturbed). Both trees use this interpreter and its
installed packages; each tree's own code comes first on ``sys.path``. Jobs
use only names that exist in both layouts (before and after the split of
``pipeline/`` into subpackages: the import falls back to the old module).

    python benchmarks/bench_against_commit.py 63aa9d2            # the commit before the restructuring
    python benchmarks/bench_against_commit.py 63aa9d2 --jobs simulator,objective --repeats 5

Prints one line per job: before, after, after/before.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PRELUDE = r"""
import importlib, time
def first(*names):
    for n in names:
        try:
            return importlib.import_module(n)
        except ImportError:
            pass
    raise ImportError(names)
from model.params import paper_params
from model.integrate import simulate
P = paper_params()
simulate(P, -9.0, t_span=(0, 0.5))  # compile (or load from numba's cache) outside the timing
"""

JOBS = {
    # 60 s at -9 V (chaotic), output at 3.124 kHz: the simulator alone
    "simulator": r"""
t = time.perf_counter()
for _ in range(5):
    simulate(P, -9.0, t_span=(0, 60))
print((time.perf_counter() - t) / 5)
""",
    # one F_O on the paper's three 20 s runs, a new parameter vector each time (no cache)
    "objective": r"""
import numpy as np, sys
sys.path.insert(0, ".")
from tests.identify_helpers import paper_runs, PAPER_U0_V
cfgm = first("pipeline.fit.config", "pipeline.fit_config")
runs_m = first("pipeline.data.runs", "pipeline.identify")
obj_m = first("pipeline.fit.objective", "pipeline.identify")
cfg = cfgm.paper_fit_config()
runs = [runs_m.prepare_run(r, cfg, f"run{u}.h5") for r, u in zip(paper_runs(20.0), PAPER_U0_V)]
o = obj_m.Objective(runs, cfg, P)
x = o.x0
o(x + 1e-3)
t = time.perf_counter()
for k in range(5):
    o(x + 1e-4 * (k + 2))
print((time.perf_counter() - t) / 5)
""",
    # a 41-point quasi-static sweep, 20 s transient and 100 revolutions per voltage, on all cores
    "sweep": r"""
b = first("pipeline.dynamics.bifurcation", "pipeline.bifurcation")
s = b.SweepSettings(start_V=-12.0, stop_V=-8.0, step_V=0.1, transient_s=20.0, revolutions=100)
t = time.perf_counter()
b.sweep(P, s)
print(time.perf_counter() - t)
""",
    # a short diagnosis: three 6 s runs with phi-offset hidden, two candidates, one round (as before)
    "diagnosis": r"""
import sys, math
sys.path.insert(0, ".")
from tests.identify_helpers import paper_runs, PAPER_U0_V
cfgm = first("pipeline.fit.config", "pipeline.fit_config")
runs_m = first("pipeline.data.runs", "pipeline.identify")
dm = first("pipeline.diagnosis.diagnose", "pipeline.diagnose")
cfg = cfgm.paper_fit_config()
recs = paper_runs(6.0, params=P.with_effect("phi-offset", delta_phi=0.02))
runs = [runs_m.prepare_run(r, cfg, f"run{u}.h5") for r, u in zip(recs, PAPER_U0_V)]
t = time.perf_counter()
one = {"max_causes": 1} if "max_causes" in dm.DiagnoseSettings.__dataclass_fields__ else {}  # the same work
dm.diagnose(runs, P, cfg, dm.DiagnoseSettings(candidates=("phi-offset", "guide-tilt"), refit=2, **one))
print(time.perf_counter() - t)
""",
    # issue 14's diagnosis: three 60 s runs with phi-offset hidden (benchmarks/bench_diagnose.py's), rig diagnose's
    # defaults (whole catalogue, rounds, discovery); only for commits that have bench_diagnose.py
    "diagnosis60": r"""
import sys
sys.path.insert(0, "benchmarks")
from bench_diagnose import runs_with
from pipeline.fit.config import paper_fit_config
from pipeline.diagnosis.diagnose import DiagnoseSettings, diagnose
runs = runs_with("phi-offset", 60.0)
t = time.perf_counter()
d = diagnose(runs, P, paper_fit_config(), DiagnoseSettings())
assert d.cause == "phi-offset", d.cause
print(time.perf_counter() - t)
""",
}


def run_job(tree: Path, job: str, cache: str) -> float:
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=cache)
    out = subprocess.run([sys.executable, "-c", PRELUDE + JOBS[job]], cwd=tree, env=env, capture_output=True,
                         text=True, timeout=1800)
    if out.returncode != 0:
        raise SystemExit(f"{job} failed in {tree}:\n{out.stderr[-2000:]}")
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("commit", help="the earlier commit (hash or ref)")
    ap.add_argument("--jobs", default=",".join(JOBS), help=f"comma-separated, of {', '.join(JOBS)}")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    jobs = [j.strip() for j in args.jobs.split(",") if j.strip()]
    unknown = [j for j in jobs if j not in JOBS]
    if unknown:
        raise SystemExit(f"unknown job {unknown[0]!r}; the jobs are {', '.join(JOBS)}")
    with tempfile.TemporaryDirectory(prefix="bench-before-") as tmp:
        before = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(before), args.commit],
                       check=True, capture_output=True)
        try:
            caches = {t: tempfile.mkdtemp(prefix="numba-", dir=tmp) for t in ("before", "after")}
            print(f"load average {os.getloadavg()[0]:.1f}; best of {args.repeats}; before = {args.commit}")
            for job in jobs:
                best = {"before": float("inf"), "after": float("inf")}
                for _ in range(args.repeats):
                    for name, tree in (("before", before), ("after", ROOT)):
                        best[name] = min(best[name], run_job(tree, job, caches[name]))
                print(f"{job:10s} before {best['before']:8.3f} s   after {best['after']:8.3f} s   "
                      f"after/before {best['after'] / best['before']:.3f}", flush=True)
            print(f"load average {os.getloadavg()[0]:.1f}")
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(before)],
                           capture_output=True)


if __name__ == "__main__":
    main()
