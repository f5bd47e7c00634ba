"""Figures of docs/chaos.md: K of the 0-1 test against the sampling step.

    python docs/figures/make_chaos_figures.py [--force]

Until the rig's simulator (model.integrate) is on this branch, the figure is
made for the Lorenz flow (sigma = 10, beta = 8/3; rho = 28 chaotic, rho = 350
periodic), integrated with scipy: each point is the 0-1 test on N = 5000
samples taken every `step` time units after a transient of 100.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from pipeline.chaos import zero_one_test  # noqa: E402
from pipeline.plots import plot_k_vs_step  # noqa: E402

N = 5000
STEPS = np.geomspace(0.005, 2.0, 18)


def lorenz(t, y, rho):
    return [10.0 * (y[1] - y[0]), y[0] * (rho - y[2]) - y[1], y[0] * y[1] - 8.0 / 3.0 * y[2]]


def k_against_step(rho):
    t_end = 100.0 + N * STEPS[-1]
    sol = solve_ivp(lorenz, (0, t_end), [1.0, 1.0, 1.0], args=(rho,), method="DOP853",
                    rtol=1e-8, atol=1e-10, dense_output=True)
    K, warned = [], []
    for step in STEPS:
        r = zero_one_test(sol.sol(100.0 + step * np.arange(N))[0])
        K.append(r.K)
        warned.append(r.oversampled)
        print(f"rho={rho:g} step={step:.4g}: K={r.K:.3f} oversampled={r.oversampled}")
    return np.array(K), np.array(warned)


def main(force=False):
    out = ROOT / "docs" / "figures"
    k28, w28 = k_against_step(28.0)
    k350, w350 = k_against_step(350.0)
    curves = {"Lorenz rho=28 (chaotic)": k28, "Lorenz rho=350 (periodic)": k350}
    flags = {"Lorenz rho=28 (chaotic)": w28, "Lorenz rho=350 (periodic)": w350}
    plot_k_vs_step(out / "chaos_k_vs_step_lorenz.png", STEPS, curves, flagged=flags,
                   xlabel="sampling step [Lorenz time units]",
                   title=f"0-1 test on x(t) sampled every step, N = {N}", force=force)


if __name__ == "__main__":
    main(force="--force" in sys.argv)
