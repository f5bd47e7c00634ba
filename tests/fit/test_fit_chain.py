"""The building blocks together: angle_series -> objective -> bootstrap_restart on a toy rig.

The toy stands in for the simulator (which lives in model/): three step runs
at the paper's voltages, a crank that spins up with time constant tau to
K * u0 (backwards, u0 < 0) and a pendulum swinging at nu. The "recordings" are
the toy at the true parameters, with theta and phi quantised to a 4096-count
encoder and theta jittered. Sect. 3's two stages (a short first stage, then
the whole runs) recover the parameters from 30 % off; one stage on the whole
runs from the same start does not, because a pendulum frequency that far off
gives an F_O plateau without a slope.
"""
from __future__ import annotations

import numpy as np

from pipeline.fit.bootstrap_restart import RestartSettings, bootstrap_restart
from pipeline.fit.objective import objective_of_series
from pipeline.fit.space import ParamSpec, from_scaled, scaled_bounds
from pipeline.data.signals import angle_series

RATE_HZ = 3124.0
U0_V = (-10.8, -8.0, -6.5)
TRUE = np.array([0.9, 0.25, 7.6])  # K (rad/s per V), tau (s), nu (rad/s)
COUNT_RAD = 2 * np.pi / 4096


def toy_run(p, u0, t_end_s):
    K, tau, nu = p
    t = np.arange(0.0, t_end_s, 1.0 / RATE_HZ)
    theta = -np.pi / 2 + K * u0 * (t - tau * (1 - np.exp(-t / tau)))
    phi = 0.3 * np.sin(nu * t) * (1 - np.exp(-t / tau))
    return t, theta, phi


def recordings(t_end_s=5.0):
    rng = np.random.default_rng(0)
    out = []
    for u0 in U0_V:
        t, theta, phi = toy_run(TRUE, u0, t_end_s)
        theta = np.round((theta + rng.normal(0, 1e-3, t.size)) / COUNT_RAD) * COUNT_RAD
        phi = np.round(phi / COUNT_RAD) * COUNT_RAD
        out.append(angle_series(t, theta, phi, source=f"toy_{u0}V.h5"))
    return out


def objective_on(specs, exps, sim_s):
    """F_O(x, m): simulate only the runs drawn, each on its recording's grid."""
    def f(x, m):
        p = from_scaled(specs, x)
        sims = [angle_series(*toy_run(p, u0, sim_s), theta0_rad=e.theta0_rad, direction=e.direction,
                             n_points=len(e)) if mi > 0 else e
                for u0, e, mi in zip(U0_V, exps, m)]
        return objective_of_series(sims, exps, multiplicities=m).value
    return f


def test_two_stages_recover_the_toy_parameters_from_30_percent_off():
    exps = recordings()
    specs = [ParamSpec("K", TRUE[0] * 1.3), ParamSpec("tau", TRUE[1] * 0.7), ParamSpec("nu", TRUE[2] * 0.7)]
    bounds = scaled_bounds(specs)
    settings = RestartSettings(n_rounds=2)
    cut = [e.first_seconds(1.0) for e in exps]
    assert all(c.t_s[-1] <= 1.0 and len(c) < len(e) for c, e in zip(cut, exps))
    stage1 = bootstrap_restart(objective_on(specs, cut, 1.5), np.zeros(3), 3, settings, bounds=bounds)
    stage2 = bootstrap_restart(objective_on(specs, exps, 5.5), stage1.x, 3, settings, bounds=bounds)
    np.testing.assert_allclose(from_scaled(specs, stage2.x), TRUE, rtol=2e-3)
    # what is left is the encoder's quantisation: phi to 1.5e-3 rad, omega_f to ~1e-3 rad/s
    assert stage2.f < 1e-5

    one_stage = bootstrap_restart(objective_on(specs, exps, 5.5), np.zeros(3), 3, settings, bounds=bounds)
    assert abs(from_scaled(specs, one_stage.x)[2] / TRUE[2] - 1) > 0.05
    assert one_stage.f > 100 * stage2.f
