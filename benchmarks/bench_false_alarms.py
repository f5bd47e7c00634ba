"""The diagnosis's false-alarm rate on null data, against the rate it promises.

N data sets of the paper's three runs simulated with the paper's model (no
effect hidden), each with its own noise seed: 4096-count encoders after white
read noise of 1e-4 rad, as the diagnosis tests make them, and with the
encoders' count boundaries at a random place (a zero offset drawn uniformly
within one count for each angle and run: a real encoder's zero is arbitrary).
Without that draw the data sets differ only where 1e-4 rad of noise flips a
count of 1.5e-3 rad, and the diagnosis gave the same z to two decimals on
every seed: one data set twenty times, not twenty. Each is diagnosed
with the default settings; a false alarm is any cause named. The procedure
promises at most ``family_alpha`` = 1e-3 (docs/diagnose.md, "The false-alarm
rate of the whole procedure"); the output gives the observed count, the exact
(Clopper-Pearson) 95 % upper bound of the rate, how often ``unexplained`` was
true, and the time per data set.

Twenty sets cannot show a rate of 1e-3, so it also checks what the promise
rests on: if the held-out test is right, the held-out z of a candidate refitted
on null data has at most a standard normal variable's tail (a candidate that
only fits noise predicts left-out runs no better). Pooled over all sets and
candidates, the share above the one-sided 5 % and 1 % points is compared with
the binomial it would follow if it were exactly normal (the p-value of seeing
that many or more); a tail heavier than normal would mean the Bonferroni bound
of z_crit does not hold by the z alone.

    python benchmarks/bench_false_alarms.py                 # 20 sets, 5 s runs, 4 candidates
    python benchmarks/bench_false_alarms.py --sets 40 --duration 8 --all
    python benchmarks/bench_false_alarms.py --white           # no counter: white noise of the same RMS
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
import math  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from pipeline.data.simulation import simulate_recording  # noqa: E402
from tests.diagnosis.test_diagnose import CFG, P, U0  # noqa: E402

Q = 2 * math.pi / 4096


def null_runs(duration_s: float, seed: int, white: bool = False):
    """The paper's three runs of the paper's model: white noise of 1e-4 rad, counts at a random zero.

    ``white``: no counter, white noise of the same RMS instead (sqrt(Q^2 / 12 + 1e-8) rad): a reading whose
    error does not repeat from one revolution to the next."""
    rng = np.random.default_rng(seed)
    out = []
    for u in U0:
        rec = simulate_recording(P, u, duration_s, hide_model=True)
        if white:
            sd = math.sqrt(Q * Q / 12 + 1e-8)
            out.append(replace(rec, theta_rad=rec.theta_rad + sd * rng.standard_normal(len(rec)),
                               phi_rad=rec.phi_rad + sd * rng.standard_normal(len(rec)),
                               theta_counts=None, phi_counts=None))
            continue
        zero_th, zero_ph = rng.uniform(0.0, Q, 2)
        th = (np.floor((rec.theta_rad + zero_th + 1e-4 * rng.standard_normal(len(rec))) / Q) + 0.5) * Q - zero_th
        ph = (np.floor((rec.phi_rad + zero_ph + 1e-4 * rng.standard_normal(len(rec))) / Q) + 0.5) * Q - zero_ph
        out.append(replace(rec, theta_rad=th, phi_rad=ph))
    return out

SUBSET = ("phi-offset", "guide-tilt", "air-drag", "pivot-stribeck")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=int, default=20, help="null data sets (noise seeds)")
    ap.add_argument("--duration", type=float, default=5.0, help="length of each run, s")
    ap.add_argument("--all", action="store_true", help="the whole catalogue as candidates (default: four)")
    ap.add_argument("--white", action="store_true",
                    help="white noise of the same RMS instead of the counter (an error that does not repeat)")
    args = ap.parse_args()
    settings = DiagnoseSettings(candidates=None if args.all else SUBSET, refit=2)
    alarms, unexplained, seconds, zs, fit_zs, z_crits = [], 0, [], [], [], []
    for seed in range(args.sets):
        runs = [prepare_run(r, CFG, source=f"{u}V") for r, u in zip(null_runs(args.duration, 100 + seed, args.white), U0)]
        t = time.perf_counter()
        d = diagnose(runs, P, CFG, settings)
        seconds.append(time.perf_counter() - t)
        named = [c.name for c in d.causes]
        if named:
            alarms.append((seed, named))
        unexplained += d.unexplained
        zs += [c.z for c in d.candidates if math.isfinite(c.z)]
        fit_zs += [c.fit_z for c in d.candidates if math.isfinite(c.z)]
        z_crits.append(d.z_critical)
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
    m = len(zs)
    if m:
        print(f"the candidates' held-out z on null data ({m} over {n} sets): mean {np.mean(zs):.2f}, sd "
              f"{np.std(zs):.2f}, largest {max(zs):.2f}")
        for q in (0.05, 0.01):
            zq = stats.norm.isf(q)
            above = sum(z > zq for z in zs)
            p = stats.binom.sf(above - 1, m, q)
            print(f"  above {zq:.3f} (one-sided {q:.0%} of a standard normal): {above} of {m} "
                  f"(expected {q * m:.1f} if exactly normal; P(as many or more) = {p:.3g})")
        zc = min(z_crits)
        print(f"  their fit z (gain in F_O on all runs over the noise's F_O sd): median {np.median(fit_zs):.2f}, "
              f"largest {max(fit_zs):.2f}; above {zc:.2f} (the smallest z_crit of the sets): "
              f"{sum(f > zc for f in fit_zs)} of {m}; both z and fit z above 1.645: "
              f"{sum(a > 1.645 and b > 1.645 for a, b in zip(zs, fit_zs))} of {m}")


if __name__ == "__main__":
    main()
