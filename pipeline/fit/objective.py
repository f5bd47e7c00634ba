"""The objective F_O of Eq. 8: simulated against recorded runs, in the crank-angle domain.

    F_O = sum_i m_i I_i / sum_i m_i L_i,
    I_i = integral over [theta_0, theta_fi] of
          w_phi (phi_si - phi_ei)^2 + w_omega (omega_fsi - omega_fei)^2  d theta,
    L_i = |theta_fi - theta_0|,

with m_i the multiplicity of run i (1 for the data as recorded; a bootstrap
resample of the runs counts each run as often as it was drawn, 0 to 3 times
for three runs). The integral is the trapezoid rule on the common angle grid
of :class:`pipeline.data.signals.AngleSeries`. theta_fi is the last grid angle the
recording reached: the simulation is put on the recording's grid (``n_points``
of :func:`pipeline.data.signals.angle_series`), so a simulation that falls short is
scored, not rewarded with a shorter integral (see ``docs/signals.md``).

For the paper's first stage (the first 5 s of each run) cut the recordings with
``AngleSeries.first_seconds(5.0)`` and put the simulations on those grids.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numba import njit

from pipeline.data.signals import AngleSeries


@dataclass(frozen=True, eq=False)
class ObjectiveValue:
    """F_O with its per-run parts."""

    value: float                 # F_O; dimensionless with w_phi in rad^-2 and w_omega in s^2 rad^-2
    integrals_rad: np.ndarray    # I_i per run, rad (the integrand is dimensionless)
    lengths_rad: np.ndarray      # L_i = |theta_fi - theta_0| per run, rad
    multiplicities: np.ndarray   # m_i per run


@njit(cache=True, inline="always")
def _residual(phi_s, phi_e, om_s, om_e, w_phi, w_omega, j):
    dp = phi_s[j] - phi_e[j]
    do = om_s[j] - om_e[j]
    return w_phi * dp * dp + w_omega * do * do


@njit(cache=True)
def _weighted_trapezoid(phi_s, phi_e, om_s, om_e, w_phi, w_omega, step):
    n = phi_s.shape[0]
    total = 0.0
    for j in range(n):
        total += _residual(phi_s, phi_e, om_s, om_e, w_phi, w_omega, j)
    ends = (_residual(phi_s, phi_e, om_s, om_e, w_phi, w_omega, 0)
            + _residual(phi_s, phi_e, om_s, om_e, w_phi, w_omega, n - 1))
    return (total - 0.5 * ends) * step


def run_integral(sim: AngleSeries, exp: AngleSeries, w_phi: float = 1.0, w_omega: float = 1.0) -> float:
    """I_i of Eq. 8 for one run (rad): the weighted squared residual integrated over the grid.

    w_phi in rad^-2, w_omega in s^2 rad^-2 (the paper uses 1 and 1). Both
    series must be on the same grid: same theta_0, step, direction, length.
    """
    if (len(sim) != len(exp) or sim.step_rad != exp.step_rad or sim.direction != exp.direction
            or abs(sim.theta0_rad - exp.theta0_rad) > 1e-9):
        raise ValueError(
            "simulated and recorded series are on different grids: "
            f"{len(sim)} vs {len(exp)} points, step {sim.step_rad} vs {exp.step_rad} rad, "
            f"direction {sim.direction} vs {exp.direction}, theta0 {sim.theta0_rad} vs {exp.theta0_rad} rad; "
            "put the simulation on the recording's grid (angle_series(..., theta0_rad=, direction=, n_points=))")
    return float(_weighted_trapezoid(sim.phi_rad, exp.phi_rad, sim.omega_f_rad_s, exp.omega_f_rad_s,
                                     float(w_phi), float(w_omega), exp.step_rad))


def combine(integrals_rad, lengths_rad, multiplicities=None) -> float:
    """F_O = sum m_i I_i / sum m_i L_i from per-run parts.

    Per-run parts do not depend on the multiplicities, so a caller that caches
    them per parameter vector gets F_O of every bootstrap resample for free.
    """
    integrals = np.asarray(integrals_rad, dtype=float)
    lengths = np.asarray(lengths_rad, dtype=float)
    m = np.ones_like(lengths) if multiplicities is None else np.asarray(multiplicities, dtype=float)
    if not integrals.shape == lengths.shape == m.shape or integrals.ndim != 1:
        raise ValueError(f"one integral, length and multiplicity per run: got shapes "
                         f"{integrals.shape}, {lengths.shape}, {m.shape}")
    if (m < 0).any():
        raise ValueError(f"multiplicities must be >= 0, got {m}")
    denominator = float(m @ lengths)
    if not denominator > 0.0:
        raise ValueError("the runs drawn cover no angle (sum of m_i L_i is 0)")
    return float(m @ integrals) / denominator


def objective(sims: Sequence[AngleSeries], exps: Sequence[AngleSeries], w_phi: float = 1.0,
              w_omega: float = 1.0, multiplicities=None) -> ObjectiveValue:
    """F_O of Eq. 8 over N runs: sims[i] simulated and exps[i] recorded on the same grid.

    w_phi in rad^-2, w_omega in s^2 rad^-2; multiplicities: m_i per run (default all 1).
    """
    if len(sims) != len(exps) or len(exps) == 0:
        raise ValueError(f"need one simulation per recording, got {len(sims)} and {len(exps)}")
    integrals = np.array([run_integral(s, e, w_phi, w_omega) for s, e in zip(sims, exps)])
    lengths = np.array([e.length_rad for e in exps])
    m = np.ones(len(exps)) if multiplicities is None else np.asarray(multiplicities, dtype=float)
    return ObjectiveValue(value=combine(integrals, lengths, m), integrals_rad=integrals,
                          lengths_rad=lengths, multiplicities=m)
