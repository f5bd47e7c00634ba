"""Figures of docs/chaos.md: K of the 0-1 test against the sampling step.

    python docs/figures/make_chaos_figures.py [--force]

1. The Lorenz flow (sigma = 10, beta = 8/3; rho = 28 chaotic, rho = 350
   periodic), integrated with scipy: each point is the 0-1 test on N = 5000
   samples taken every `step` time units after a transient of 100.
2. When the rig's simulator (model.integrate) is importable: the rig at
   u0 = -9 V (chaotic) and -10.5 V (period 3) from the paper's initial state,
   300 s of transient, then sin(phi) and phi on the circle sampled every
   `step` s, N = 2000; the K of 1000 section points is given in the legend.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from pipeline.data.figures import save_figure  # noqa: E402
from pipeline.dynamics.chaos import zero_one_test  # noqa: E402
from pipeline.dynamics.plots import plot_k_vs_step  # noqa: E402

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


RIG_STEPS = np.geomspace(0.001, 2.0, 16)      # s
RIG_N = 2000
RIG_TRANSIENT_S = 300.0


def rig_k_against_step(u0):
    """K against the step for sin(phi) and for phi on the circle; K of the section series."""
    from model.integrate import simulate
    from model.params import paper_params
    from pipeline.dynamics.chaos import phi_on_circle

    p = paper_params()
    y = simulate(p, u=u0, t_span=(0.0, RIG_TRANSIENT_S), rate_hz=0).y_final[:4]
    t0 = RIG_TRANSIENT_S
    out = {"sin phi": ([], []), "phi on the circle": ([], [])}
    for step in RIG_STEPS:
        r = simulate(p, u=u0, y0=y, t_span=(t0, t0 + step * (RIG_N - 1) * (1 + 1e-9)),
                     rate_hz=1.0 / step, sections=False)
        phi = r.phi[:RIG_N]
        for name, x in (("sin phi", np.sin(phi)), ("phi on the circle", phi_on_circle(phi))):
            z = zero_one_test(x)
            out[name][0].append(z.K)
            out[name][1].append(z.oversampled)
            print(f"u0={u0:g} V step={step:.4g} s {name}: K={z.K:.3f} "
                  f"oversampled={z.oversampled}")
    sec = simulate(p, u=u0, y0=y, t_span=(t0, t0 + 1500.0), rate_hz=0).sections
    k_sec = zero_one_test(phi_on_circle(sec.phi[:1000])).K
    print(f"u0={u0:g} V: K of {min(1000, len(sec))} section points = {k_sec:.3f}")
    return {k: (np.array(v[0]), np.array(v[1])) for k, v in out.items()}, k_sec


def rig_figure(out, force):
    curves, flags = {}, {}
    for u0, label in ((-9.0, "-9 V (chaotic)"), (-10.5, "-10.5 V (period 3)")):
        res, k_sec = rig_k_against_step(u0)
        for name, (k, w) in res.items():
            key = f"{label}, {name} (sections: K = {k_sec:.2f})"
            curves[key], flags[key] = k, w
    save_figure(plot_k_vs_step(RIG_STEPS, curves, flagged=flags,
                               title=f"0-1 test on phi(t) sampled every step, N = {RIG_N}, after "
                                     f"{RIG_TRANSIENT_S:g} s"), out / "chaos_k_vs_step_rig.png", force)


def main(force=False):
    out = ROOT / "docs" / "figures"
    k28, w28 = k_against_step(28.0)
    k350, w350 = k_against_step(350.0)
    curves = {"Lorenz rho=28 (chaotic)": k28, "Lorenz rho=350 (periodic)": k350}
    flags = {"Lorenz rho=28 (chaotic)": w28, "Lorenz rho=350 (periodic)": w350}
    save_figure(plot_k_vs_step(STEPS, curves, flagged=flags, xlabel="sampling step [Lorenz time units]",
                               title=f"0-1 test on x(t) sampled every step, N = {N}"),
                out / "chaos_k_vs_step_lorenz.png", force)
    try:
        import model.integrate  # noqa: F401
    except ImportError:
        print("model.integrate not available: the figure for the rig is still to come")
        return
    rig_figure(out, force)


if __name__ == "__main__":
    main(force="--force" in sys.argv)
