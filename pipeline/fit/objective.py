"""The objective F_O of Eq. 8: simulated against recorded runs, in the crank-angle domain.

Two levels: the F_O of given series (:func:`run_integral`, :func:`combine`,
:func:`objective_of_series`, and :func:`trapezoid_weights`, the quadrature
weights every per-point residual uses), and :class:`Objective`, F_O of runs
as a function of the scaled parameter vector and the bootstrap
multiplicities: the callable the fit minimises.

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

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np
from numba import njit

from model.errors import RigError
from model.params import Params, params_to_toml
from pipeline.data.runs import Run, SimulationCounts, serial_if_short, simulate_on_grids
from pipeline.data.signals import AngleSeries
from pipeline.fit.config import FitConfig

__all__ = ["ObjectiveValue", "trapezoid_weights", "point_residuals", "run_integral", "combine",
           "objective_of_series", "Objective", "EvalStats"]


@dataclass(frozen=True, eq=False)
class ObjectiveValue:
    """F_O with its per-run parts."""

    value: float                 # F_O; dimensionless with w_phi in rad^-2 and w_omega in s^2 rad^-2
    integrals_rad: np.ndarray    # I_i per run, rad (the integrand is dimensionless)
    lengths_rad: np.ndarray      # L_i = |theta_fi - theta_0| per run, rad
    multiplicities: np.ndarray   # m_i per run


def trapezoid_weights(series: AngleSeries) -> np.ndarray:
    """The trapezoid rule's weight of each grid point of ``series``, rad: the step, half of it at both ends.

    (:func:`run_integral` sums with the same rule in compiled code.)
    """
    w = np.full(len(series), series.step_rad)
    w[0] = w[-1] = 0.5 * series.step_rad
    return w


def point_residuals(a: AngleSeries, b: AngleSeries, w_phi: float = 1.0, w_omega: float = 1.0) -> np.ndarray:
    """w_phi (phi_a - phi_b)^2 + w_omega (omega_a - omega_b)^2 at each grid point, trapezoid-weighted (rad).

    Their sum is I_i of Eq. 8 for a simulation ``a`` against a recording ``b`` on the same grid.
    """
    d = w_phi * (a.phi_rad - b.phi_rad) ** 2 + w_omega * (a.omega_f_rad_s - b.omega_f_rad_s) ** 2
    return trapezoid_weights(b) * d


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


def objective_of_series(sims: Sequence[AngleSeries], exps: Sequence[AngleSeries], w_phi: float = 1.0,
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


# ---------------------------------------------------------------------------
# F_O over runs, as a function of the scaled parameters


@dataclass
class EvalStats:
    """Where an objective's time went."""

    calls: int = 0              # F_O evaluations asked for
    simulations: int = 0        # runs simulated (cache misses)
    extensions: int = 0         # simulations continued because they lagged their recording
    failures: int = 0           # simulations that failed (F_O = inf)
    cache_hits: int = 0         # per-run integrals served from the cache
    simulate_s: float = 0.0     # wall time in simulate_batch, s
    signals_s: float = 0.0      # wall time in angle_series and the integrals, s
    total_s: float = 0.0        # wall time in the objective altogether, s

    def add(self, counts: SimulationCounts) -> None:
        """Count a batch of simulations in."""
        self.simulations += counts.simulations
        self.extensions += counts.extensions
        self.failures += counts.failures
        self.simulate_s += counts.simulate_s
        self.signals_s += counts.signals_s


class Objective:
    """F_O(x, m) of Eq. 8 over the runs, for one stage of the fit.

    x is the scaled parameter vector of ``config.space(init)``
    (:class:`pipeline.fit.space.ParameterSpace`); m the multiplicity of each
    run (1 each for the full data). Only runs with m > 0 are simulated,
    per-run integrals I_i(x) are cached, the runs missing from the cache are
    simulated together on all cores (one after another for runs shorter than
    ``pipeline.data.runs.PARALLEL_MIN_S``, unless ``workers`` is given; a batch
    of residual vectors, a Jacobian's, always on all cores), and a
    simulation that fails (or a parameter vector the model refuses) makes
    F_O = inf. ``duration_s``: the stage's first seconds of each run (None:
    whole runs); rtol, atol: the integrator's tolerances (default the config's
    fit tolerances).
    """

    def __init__(self, runs: Sequence[Run], config: FitConfig, init: Params, duration_s: float | None = None, *,
                 rtol: float | None = None, atol: float | None = None, workers: int | None = None):
        self.runs = list(runs)
        self.config = config
        self.space = config.space(init)
        self.init = self.space.init
        self.names = self.space.names
        self.specs = list(self.space.specs)
        self.duration_s = duration_s
        self.rtol = config.rtol if rtol is None else rtol
        self.atol = config.atol if atol is None else atol
        self.exps = [r.series_for(duration_s) for r in self.runs]
        self.workers = serial_if_short(self.runs, self.exps, workers)
        self.batch_workers = workers  # a Jacobian's n + 1 vectors: enough simulations to share out
        self.lengths = np.array([e.length_rad for e in self.exps])
        self._cache: dict[tuple[bytes, int], float] = {}
        self.stats = EvalStats()

    # -- parameters: the space's

    @property
    def x0(self) -> np.ndarray:
        """The scaled start vector (0: the start parameter set)."""
        return self.space.x0

    @property
    def bounds(self):
        return self.space.bounds

    def values_at(self, x) -> np.ndarray:
        """The fitted parameters' values (SI) at the scaled point x."""
        return self.space.values_at(x)

    def params_at(self, x) -> Params:
        """The whole parameter set at the scaled point x (RigError if the model refuses it)."""
        return self.space.params_at(x)

    def scaled(self, params: Params) -> np.ndarray:
        """The scaled point of a parameter set."""
        return self.space.scaled(params)

    def _params_or_none(self, x) -> Params | None:
        try:
            return self.params_at(x)
        except RigError:
            return None  # a vector the model refuses scores like a failed simulation

    # -- simulation

    def simulate_series(self, requests: Sequence[tuple[Params | None, int]]) -> list[AngleSeries | None]:
        """Simulated series of (params, run index) pairs on the stage's grids, all at once; None where it failed
        (``pipeline.data.runs.simulate_on_grids``)."""
        counts = SimulationCounts()
        workers = self.workers if len(requests) <= len(self.runs) else self.batch_workers
        out = simulate_on_grids([(self.runs[i], params, self.exps[i]) for params, i in requests], self.config,
                                rtol=self.rtol, atol=self.atol, workers=workers, counts=counts)
        self.stats.add(counts)
        return out

    # -- F_O

    def integrals(self, x, m=None) -> np.ndarray:
        """I_i(x) of each run with m_i > 0 (rad; inf: the simulation failed); 0 for the others."""
        t_start = time.perf_counter()
        x = np.ascontiguousarray(x, dtype=float)
        m = np.ones(len(self.runs), dtype=int) if m is None else np.asarray(m)
        key = x.tobytes()
        out = np.zeros(len(self.runs))
        todo = []
        for i, mi in enumerate(m):
            if mi > 0:
                hit = self._cache.get((key, i))
                if hit is None:
                    todo.append(i)
                else:
                    out[i] = hit
                    self.stats.cache_hits += 1
        if todo:
            params = self._params_or_none(x)
            sims = self.simulate_series([(params, i) for i in todo])
            t0 = time.perf_counter()
            for i, s in zip(todo, sims):
                value = math.inf if s is None else run_integral(s, self.exps[i], self.config.w_phi,
                                                                  self.config.w_omega)
                self._cache[(key, i)] = out[i] = value
            self.stats.signals_s += time.perf_counter() - t0
        self.stats.total_s += time.perf_counter() - t_start
        return out

    def __call__(self, x, m=None) -> float:
        """F_O at the scaled point x for run multiplicities m (default: the full data)."""
        self.stats.calls += 1
        m = np.ones(len(self.runs), dtype=int) if m is None else np.asarray(m)
        integrals = self.integrals(x, m)
        if not np.isfinite(integrals[m > 0]).all():
            return math.inf
        return combine(integrals, self.lengths, m)

    # -- residuals

    def residual_layout(self) -> list[tuple[int, str, slice]]:
        """(run index, "phi" or "omega_f", slice) of each block of :meth:`residual_vectors`."""
        out, start = [], 0
        for i, e in enumerate(self.exps):
            for channel in ("phi", "omega_f"):
                out.append((i, channel, slice(start, start + len(e))))
                start += len(e)
        return out

    @property
    def n_residuals(self) -> int:
        """Length of a residual vector."""
        return 2 * sum(len(e) for e in self.exps)

    def residual_vectors(self, xs: Sequence) -> list[np.ndarray | None]:
        """The weighted residual vector r(x) with F_O(x) = |r|^2 for each x (None if a simulation failed).

        r holds, run after run, sqrt(w_phi c_j / sum L) (phi_s - phi_e) on the
        grid and then sqrt(w_omega c_j / sum L) (omega_fs - omega_fe), c_j the
        trapezoid weights; all runs count once.
        """
        total = float(self.lengths.sum())
        weights = [np.sqrt(trapezoid_weights(e) / total) for e in self.exps]
        requests = []
        for x in xs:
            params = self._params_or_none(x)
            requests += [(params, i) for i in range(len(self.runs))]
        sims = self.simulate_series(requests)
        out = []
        n = len(self.runs)
        sw_phi, sw_om = math.sqrt(self.config.w_phi), math.sqrt(self.config.w_omega)
        for k in range(len(xs)):
            parts = sims[k * n:(k + 1) * n]
            if any(s is None for s in parts):
                out.append(None)
                continue
            blocks = []
            for s, e, w in zip(parts, self.exps, weights):
                blocks.append(sw_phi * w * (s.phi_rad - e.phi_rad))
                blocks.append(sw_om * w * (s.omega_f_rad_s - e.omega_f_rad_s))
            out.append(np.concatenate(blocks))
        return out

    def fingerprint(self) -> str:
        """A hash of everything F_O depends on: the recordings, the config, the start values, the stage."""
        h = hashlib.sha256()
        for r in self.runs:
            for a in (r.recording.time_s, r.recording.theta_rad, r.recording.phi_rad):
                h.update(np.ascontiguousarray(a).tobytes())
            h.update(r.profile.to_json().encode())
            h.update(repr(r.initial).encode())
        cfg = asdict(self.config)
        cfg.pop("source", None)
        h.update(json.dumps(cfg, sort_keys=True, default=str).encode())
        h.update(params_to_toml(self.init).encode())
        h.update(repr((self.duration_s, self.rtol, self.atol)).encode())
        return h.hexdigest()
