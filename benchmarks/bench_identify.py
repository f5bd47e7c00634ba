"""Speed of the identification: one F_O on the paper's three 60 s runs, and a whole identification.

1. One evaluation of F_O (three 60 s simulations, filter, angle grid, Eq. 8),
   serial (one worker) against parallel (all cores); a new parameter vector
   each time, so the cache never answers. Where its time goes: the
   simulations (and, of those, the dense output at the recording's 3.124 kHz,
   measured as a simulation without output samples), the signal processing,
   the rest.
2. The whole identification as the paper runs it: both stages (first 5 s,
   whole runs), 800/200 iterations, K = 20 rounds, 14 parameters from 30 %
   off, with the breakdown per stage. Budget: 5 minutes on this machine.

The machine is shared: the load average is printed before and after.

    python benchmarks/bench_identify.py            # both
    python benchmarks/bench_identify.py --no-fit   # only the evaluation
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.integrate import simulate  # noqa: E402
from model.params import paper_params  # noqa: E402
from pipeline.fit.config import paper_fit_config  # noqa: E402
from pipeline.data.runs import prepare_run  # noqa: E402
from pipeline.fit.identify import identify  # noqa: E402
from pipeline.fit.objective import Objective  # noqa: E402
from tests.identify_helpers import PAPER_U0_V, off_by, paper_runs  # noqa: E402

BUDGET_S = 300.0
REPEATS = 7


def load() -> str:
    return "load average {:.2f} {:.2f} {:.2f} on {} cores".format(*os.getloadavg(), os.cpu_count())


def best(f, repeats=REPEATS):
    times = []
    for i in range(repeats):
        t = time.perf_counter()
        f(i)
        times.append(time.perf_counter() - t)
    return min(times), float(np.median(times))


def evaluation(runs, cfg):
    p = paper_params()
    rng = np.random.default_rng(0)
    xs = [rng.normal(0.0, 1e-3, len(cfg.names)) for _ in range(2 * REPEATS + 2)]
    out = {}
    for label, workers in (("serial", 1), ("parallel", None)):
        obj = Objective(runs, cfg, p, None, workers=workers)
        obj(xs[-1])  # warm up
        obj.stats = type(obj.stats)()
        offset = 0 if workers == 1 else REPEATS
        out[label] = best(lambda i: obj(xs[offset + i]))
        s = obj.stats
        out[label + "_split"] = (s.simulate_s / s.calls, s.signals_s / s.calls, (s.total_s - s.simulate_s - s.signals_s) / s.calls)
    # the simulator's share spent on the dense output: the same three runs without output samples
    jobs = [r.job(p, (0.0, 60.65), rtol=cfg.rtol, atol=cfg.atol) for r in runs]
    with_out = best(lambda i: [simulate(**j) for j in jobs])[0]
    without = best(lambda i: [simulate(**dict(j, rate_hz=0.0)) for j in jobs])[0]
    return out, with_out, without


def main():
    fit = "--no-fit" not in sys.argv
    print(load())
    cfg = paper_fit_config()
    runs = [prepare_run(r, cfg, f"run{u}.h5") for r, u in zip(paper_runs(60.0), PAPER_U0_V)]
    out, with_out, without = evaluation(runs, cfg)
    short = [prepare_run(r, cfg, f"run{u}.h5") for r, u in zip(paper_runs(10.0), PAPER_U0_V)]
    rng = np.random.default_rng(1)
    xs = [rng.normal(0.0, 1e-3, len(cfg.names)) for _ in range(2 * 50)]
    for label, workers in (("serial", 1), ("threads", 2)):
        obj = Objective(short, cfg, paper_params(), 5.0, workers=workers)
        off = 0 if workers == 1 else 50
        t = time.perf_counter()
        for x in xs[off:off + 50]:
            obj(x)
        print(f"one F_O of the first stage (three 5 s runs), {label}: {(time.perf_counter() - t) / 50 * 1e3:.2f} ms")
    (s_min, s_med), (p_min, p_med) = out["serial"], out["parallel"]
    print(f"one F_O on three 60 s runs: serial {s_min * 1e3:.1f} ms (median {s_med * 1e3:.1f}), "
          f"parallel {p_min * 1e3:.1f} ms (median {p_med * 1e3:.1f}): ratio {s_min / p_min:.2f}x")
    sim, sig, rest = out["serial_split"]
    print(f"  serial   per evaluation: simulate {sim * 1e3:.1f} ms, signals {sig * 1e3:.1f} ms, rest {rest * 1e3:.2f} ms")
    sim, sig, _ = out["parallel_split"]
    print(f"  parallel per evaluation, summed over the threads (each run's signals overlap the other runs' "
          f"simulations): simulate {sim * 1e3:.1f} ms, signals {sig * 1e3:.1f} ms")
    print(f"  the three simulations one after another: {with_out * 1e3:.1f} ms with samples at 3124 Hz, "
          f"{without * 1e3:.1f} ms without: the dense output is {1 - without / with_out:.0%} of the simulator's time")
    if not fit:
        return
    truth = paper_params()
    print(load())
    t = time.perf_counter()
    result = identify(runs, off_by(truth, cfg.names, 0.3, seed=1), cfg)
    total = time.perf_counter() - t
    print(f"whole identification (two stages, 800/200 iterations, K = 20, 14 parameters): {total:.0f} s "
          f"= {total / 60:.1f} min, {total / BUDGET_S:.2f}x the 5 min budget")
    for s in result.stages:
        st = s.stats
        print(f"  {s.stage.name:12s} {st.total_s:6.0f} s: {st.calls} F_O, {st.simulations} simulations "
              f"({st.cache_hits} runs from the cache, {st.extensions} continued); summed over the threads: "
              f"simulate {st.simulate_s:.0f} s, signals {st.signals_s:.0f} s")
    polished = 0.0
    for s in result.stages:
        pol = s.polish
        polished += pol.seconds
        print(f"  polish of {s.stage.name!r}: {pol.seconds:.0f} s ({pol.iterations} Jacobians, {pol.evaluations} "
              f"residual vectors; F_O {pol.f_start:.5g} -> {pol.f:.5g}: {pol.message})")
    print(f"  sensitivity and the rest {total - polished - sum(s.stats.total_s for s in result.stages):.0f} s")
    print(f"  F_O = {result.f:.4g}; largest error of a determined parameter: "
          + max((f"{abs(v / getattr(truth, n) - 1):.2%} ({n})" for n, v in zip(result.names, result.values)
                 if n not in result.undetermined), key=lambda s: float(s.split('%')[0])))
    print(load())


if __name__ == "__main__":
    main()
