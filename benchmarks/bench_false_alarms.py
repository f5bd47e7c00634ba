"""The diagnosis's false-alarm rate on null data, against the rate it promises.

N data sets of the paper's three runs simulated with the paper's model (no
effect hidden), each with its own noise seed: 4096-count encoders after white
read noise of 1e-4 rad, as the diagnosis tests make them. Each is diagnosed
with the default settings; a false alarm is any cause named. The procedure
promises at most ``family_alpha`` = 1e-3 (docs/diagnose.md, "The false-alarm
rate of the whole procedure"); the output gives the observed count, the exact
(Clopper-Pearson) 95 % upper bound of the rate, how often ``unexplained`` was
true, and the time per data set.

    python benchmarks/bench_false_alarms.py                 # 20 sets, 5 s runs, 4 candidates
    python benchmarks/bench_false_alarms.py --sets 40 --duration 8 --all
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scipy import stats  # noqa: E402

from pipeline.data.runs import prepare_run  # noqa: E402
from pipeline.diagnosis.diagnose import DiagnoseSettings, diagnose  # noqa: E402
from tests.diagnosis.test_diagnose import CFG, P, U0, hidden_runs  # noqa: E402

SUBSET = ("phi-offset", "guide-tilt", "air-drag", "pivot-stribeck")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=int, default=20, help="null data sets (noise seeds)")
    ap.add_argument("--duration", type=float, default=5.0, help="length of each run, s")
    ap.add_argument("--all", action="store_true", help="the whole catalogue as candidates (default: four)")
    args = ap.parse_args()
    settings = DiagnoseSettings(candidates=None if args.all else SUBSET, refit=2)
    alarms, unexplained, seconds = [], 0, []
    for seed in range(args.sets):
        runs = [prepare_run(r, CFG, source=f"{u}V") for r, u in zip(hidden_runs(P, args.duration, seed=100 + seed), U0)]
        t = time.perf_counter()
        d = diagnose(runs, P, CFG, settings)
        seconds.append(time.perf_counter() - t)
        named = [c.name for c in d.causes]
        if named:
            alarms.append((seed, named))
        unexplained += d.unexplained
        best = max(d.candidates, key=lambda c: c.z)
        print(f"seed {100 + seed}: named {named or 'nothing'}; ambiguous {list(d.ambiguous)}; largest z "
              f"{best.z:.2f} ({best.effect}, z_crit {d.z_critical:.2f}); unexplained {d.unexplained}; "
              f"{seconds[-1]:.0f} s", flush=True)
    n, k = args.sets, len(alarms)
    upper = stats.beta.ppf(0.95, k + 1, n - k) if k < n else 1.0
    print(f"\nfalse alarms: {k} of {n} null data sets ({args.duration:g} s runs, "
          f"{'whole catalogue' if args.all else ', '.join(SUBSET)}); promised rate <= {settings.family_alpha:g}; "
          f"observed {k / n:.3f}, 95 % upper bound {upper:.3f}")
    print(f"unexplained true on {unexplained} of {n}; {sum(seconds) / n:.0f} s per data set")


if __name__ == "__main__":
    main()
