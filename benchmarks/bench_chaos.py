"""Speed of the 0-1 test: FFT mean square displacement against the naive double sum.

    python benchmarks/bench_chaos.py

N = 100,000 samples of the chaotic logistic map (r = 3.97), 100 values of c,
n_cut = N/10.  The baseline is the double sum of Eq. 10 with the inner sum
over j vectorised in numpy (the form of the authors' reference code,
z1test.m): one pass over ~N values for each of the n_cut lags and each c.
It takes minutes for 100 c, so it is timed on a few c and extrapolated
linearly (its cost is the same for every c); the output says so.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.dynamics.chaos import C_MAX, C_MIN, mean_square_displacement, zero_one_test  # noqa: E402

N, N_C, N_NAIVE = 100_000, 100, 3


def logistic(r, n, x0=0.3, burn=1000):
    x = x0
    out = np.empty(n + burn)
    for i in range(n + burn):
        x = r * x * (1 - x)
        out[i] = x
    return out[burn:]


def naive_msd(x, c, n_cut):
    j = np.arange(1, len(x) + 1)
    p = np.cumsum(x * np.cos(j * c))
    q = np.cumsum(x * np.sin(j * c))
    n_all = len(x)
    return np.array([np.mean((p[n:] - p[:n_all - n]) ** 2 + (q[n:] - q[:n_all - n]) ** 2)
                     for n in range(1, n_cut + 1)])


def main():
    x = logistic(3.97, N)
    n_cut = N // 10
    c = np.random.default_rng(0).uniform(C_MIN, C_MAX, N_C)

    t0 = time.perf_counter()
    fast = mean_square_displacement(x, c, n_cut)
    t_fast = time.perf_counter() - t0

    t0 = time.perf_counter()
    res = zero_one_test(x, n_c=N_C, seed=0)
    t_test = time.perf_counter() - t0

    t0 = time.perf_counter()
    ref = [naive_msd(x, ci, n_cut) for ci in c[:N_NAIVE]]
    t_naive_few = time.perf_counter() - t0
    t_naive = t_naive_few * N_C / N_NAIVE

    err = max(np.max(np.abs(f - r)) / np.max(np.abs(r)) for f, r in zip(fast, ref))
    print(f"N = {N}, n_cut = {n_cut}, {N_C} values of c")
    print(f"FFT  M_c(n), all {N_C} c:        {t_fast:8.2f} s")
    print(f"full zero_one_test (K = {res.K:.4f}): {t_test:8.2f} s")
    print(f"naive double sum, {N_NAIVE} c measured: {t_naive_few:8.2f} s "
          f"-> {t_naive:.1f} s for {N_C} c (extrapolated linearly)")
    print(f"max |FFT - naive| / max |naive| over the {N_NAIVE} c: {err:.1e}")
    print(f"speed ratio naive / FFT: {t_naive / t_fast:.0f}x")


if __name__ == "__main__":
    main()
