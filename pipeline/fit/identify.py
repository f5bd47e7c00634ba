"""Identification of the model's parameters from recorded runs (paper Sect. 3).

From N recordings and a start parameter set to the fitted parameter set, with
a measure of how well each parameter is known:

- :func:`prepare_run` / :func:`load_runs`: a recording with everything its
  simulation needs -- its voltage profile, its initial state, its time grid --
  and its angle-domain series (filtered and resampled once);
- :class:`Objective`: F_O of Eq. 8 over the runs as a function of the scaled
  parameter vector and the bootstrap multiplicities, the callable that
  :func:`pipeline.fit.bootstrap_restart.bootstrap_restart` minimises. Each run is
  simulated with its own profile and initial state, on its own time grid,
  through the same signal code as the recording; the runs are simulated in
  parallel; per-run integrals are cached, so a resample with repeated runs or
  a restart from a known point costs nothing;
- :func:`identify`: the stages of Sect. 3 (first 5 s, then the whole runs),
  each a bootstrap-restarted Nelder-Mead, with progress, checkpoints and
  resume; then :func:`sensitivity` at the result;
- :func:`sensitivity`: the Jacobian of the weighted residual vector with
  respect to the scaled parameters, its singular values, standard errors
  corrected for the residuals' autocorrelation, and the parameters the data
  cannot pin down.

Choices and their reasons: ``docs/identify.md``.
"""
from __future__ import annotations

import hashlib
import json
import math
import time
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from model.effects import physical_state
from model.errors import RigError
from model.integrate import simulate_batch
from model.params import Params, params_to_toml
from model.voltage import VoltageProfile
from pipeline.fit.bootstrap_restart import (Progress, RestartResult, bootstrap_restart, from_scaled, scaled_bounds,
                                        to_scaled)
from pipeline.fit.config import FitConfig, Stage, param_value, with_values
from pipeline.fit.objective import combine, run_integral
from pipeline.data.recording import Recording, read_recording
from pipeline.data.signals import AngleSeries, angle_series

# ---------------------------------------------------------------------------
# runs: a recording and what its simulation needs


@dataclass(frozen=True, eq=False)
class Run:
    """A recording prepared for the fit.

    ``initial`` is (theta in rad, phi in rad, theta_dot, phi_dot in rad/s) as
    the encoders read it, from ``meta.initial`` or the first sample; the
    physical start under a parameter set is :meth:`y0`.
    """

    source: str
    recording: Recording
    profile: VoltageProfile
    profile_rule: str            # where the profile came from
    initial: tuple[float, float, float, float]
    initial_rule: str            # "meta.initial" or "first sample, at rest"
    t0_s: float                  # first sample time, s; the simulation starts here
    rate_hz: float               # the recording's sampling rate; the simulation's output grid
    series: AngleSeries          # the recording in the angle domain (up to end_s)
    notes: tuple[str, ...] = ()
    switch_off_s: float | None = None   # when the profile went to 0 V for good (the acquisition's end), s

    @property
    def end_s(self) -> float:
        """Time of the last sample analysed, s: the last sample, or the final switch-off before it."""
        last = float(self.recording.time_s[-1])
        return last if self.switch_off_s is None else min(last, self.switch_off_s)

    def y0(self, params: Params) -> tuple[float, float, float, float]:
        """The physical initial state of the simulation under ``params``.

        ``initial`` is what the encoders read (docs/format.md), so an encoder
        offset of ``params`` is taken off: a run started hanging at rest reads
        phi = delta_phi with a phi-offset, and starts physically at 0.
        """
        return tuple(float(v) for v in physical_state(params, self.initial))

    def job(self, params: Params, t_span, *, rtol: float, atol: float, y0=None,
            max_steps_per_s: float = 5000.0, sections: bool = False) -> dict:
        """Keyword arguments of ``model.integrate.simulate`` for this run: its profile, initial state
        (or ``y0``, a full state to continue from) and output grid t0 + i / rate.

        Only the angles are sampled, as the encoders record them: everything
        the comparison with the recording needs is computed from theta and phi.
        """
        steps = int(max_steps_per_s * (t_span[1] - t_span[0])) + 100
        return dict(params=params, u=self.profile, y0=self.y0(params) if y0 is None else y0,
                    t_span=(float(t_span[0]), float(t_span[1])), rate_hz=self.rate_hz, rtol=rtol, atol=atol,
                    sections=sections, max_steps=steps, velocities=False)

    def series_for(self, duration_s: float | None) -> AngleSeries:
        """The recorded series of a stage: the angles reached in the first duration_s seconds (None: all)."""
        if duration_s is None:
            return self.series
        return self.series.first_seconds(self.t0_s + duration_s, source=self.source)


def switch_off_time(profile: VoltageProfile) -> float | None:
    """When the profile goes to 0 V and stays there after driving the motor (s), or None.

    An acquisition ends by setting 0 V (``rig acquire``'s shutdown): what
    follows is the rundown, and when the supply really switched is known only
    to within the host's latency (a block of the serial stream, 10-60 ms), a
    timing error that the angle domain does see while the crank slows down.
    """
    u = np.asarray(profile.u_V)
    nonzero = np.flatnonzero(u != 0.0)
    if u[-1] != 0.0 or nonzero.size == 0:
        return None
    return float(profile.t_s[nonzero[-1] + 1])


def profile_from_samples(time_s, voltage_V, rtol: float = 1e-9) -> VoltageProfile:
    """A piecewise-linear profile through the commanded-voltage samples, with as few knots as it takes.

    Knots are kept at the first and last sample and wherever the slope
    changes (a second difference larger than ``rtol`` times the largest
    |u|), so steps, ramps and sequences of them come out exact at every
    sample with a handful of knots. A jump between two samples becomes a ramp
    over that one sample interval (the samples cannot say when in it the
    command changed). A command that changes at every sample (a quantised
    ramp) keeps every sample as a knot: correct but slow to simulate.
    """
    t = np.asarray(time_s, dtype=float)
    u = np.asarray(voltage_V, dtype=float)
    tol = rtol * max(1.0, float(np.abs(u).max()))
    keep = np.zeros(u.size, dtype=bool)
    keep[0] = keep[-1] = True
    if u.size > 2:
        # second difference of the samples (uniform or not: slopes compared)
        slope = np.diff(u) / np.diff(t)
        dt = np.diff(t)
        bend = np.abs(np.diff(slope)) * np.minimum(dt[:-1], dt[1:]) > tol
        keep[1:-1] |= bend
    idx = np.flatnonzero(keep)
    return VoltageProfile(tuple(t[idx]), tuple(u[idx]), float(u[0]))


def parse_profile(text: str, source=None) -> VoltageProfile:
    """A recording's ``voltage_profile`` attribute (JSON or TOML, see docs/format.md) as a profile."""
    try:
        data = json.loads(text) if text.lstrip().startswith("{") else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        raise RigError(f"neither JSON nor TOML ({exc})", path=source, field="voltage_profile") from None
    if isinstance(data, dict) and isinstance(data.get("profile"), dict):
        data = data["profile"]
    try:
        return VoltageProfile.from_mapping(data)
    except RigError as exc:
        raise RigError(exc.reason, path=source, field=f"voltage_profile.{exc.field}" if exc.field
                       else "voltage_profile") from None


_PROFILE_CHECK_POINTS = 2000  # samples at which a stored profile is checked against voltage_V


def prepare_run(rec: Recording, config: FitConfig, source: str = "") -> Run:
    """A recording with its voltage profile, initial state and angle series (see docs/identify.md).

    - Profile: ``meta.voltage_profile`` if the recording has one (a simulated
      or acquired run), else the ``voltage_V`` samples as a table
      (:func:`profile_from_samples`; an imported CSV). Profile times are on the
      recording's clock.
    - Initial state: ``meta.initial`` if present, else the first samples at
      rest: theta and phi of sample 0, both speeds 0 (all of the paper's runs
      start from rest).
    - The filter of both the recording and its simulation starts settled at the
      initial crank speed (0 at rest), and the angle grid starts at the initial
      crank angle (theta_0 of Eq. 8).
    """
    meta = rec.meta
    notes = []
    if meta.voltage_profile.strip():
        profile = parse_profile(meta.voltage_profile, source)
        rule = "meta.voltage_profile"
        step = max(1, len(rec) // _PROFILE_CHECK_POINTS)
        t_check = rec.time_s[::step]
        off = np.abs(profile(t_check) - rec.voltage_V[::step])
        scale = max(1.0, float(np.abs(rec.voltage_V).max()))
        if off.max() > 0.01 * scale:
            notes.append(f"the stored voltage profile differs from the voltage_V samples by up to "
                         f"{off.max():.3g} V (at t = {t_check[int(off.argmax())]:.3f} s); the profile is used")
    else:
        profile = profile_from_samples(rec.time_s, rec.voltage_V)
        rule = f"voltage_V samples ({len(profile.t_s)} knots)"
        if len(profile.t_s) > 1000:
            notes.append(f"the voltage changes at {len(profile.t_s)} samples: every one is a knot the "
                         "integrator stops at, which is slow; store the profile with the recording")
    if meta.initial is not None:
        ic = meta.initial
        initial = (ic.theta_rad, ic.phi_rad, ic.theta_dot_rad_s, ic.phi_dot_rad_s)
        irule = "meta.initial"
    else:
        initial = (float(rec.theta_rad[0]), float(rec.phi_rad[0]), 0.0, 0.0)
        irule = "first sample, at rest"
    if meta.status != "complete":
        notes.append(f"recording status is {meta.status!r}: the fit uses the {len(rec)} samples it has")
    # theta_0 of Eq. 8 is the initial crank angle: the known one (meta.initial) rather than the first
    # encoder reading, which is off by up to a count of quantisation and noise
    series = angle_series(rec.time_s, rec.theta_rad, rec.phi_rad, T_f_s=config.T_f_s, step_rad=config.step_rad,
                          rate_hz=meta.sample_rate_hz, omega0_rad_s=initial[2], theta0_rad=initial[0],
                          source=source or None)
    off = switch_off_time(profile)
    if off is not None and off < float(rec.time_s[-1]):
        series = series.first_seconds(off, source=source or None)
        notes.append(f"the profile goes to 0 V for good at t = {off:.3f} s: the run is analysed up to there "
                     f"(the {float(rec.time_s[-1]) - off:.2f} s after it are the rundown)")
    else:
        off = None
    return Run(source=source, recording=rec, profile=profile, profile_rule=rule, initial=initial,
               initial_rule=irule, t0_s=float(rec.time_s[0]), rate_hz=meta.sample_rate_hz, series=series,
               notes=tuple(notes), switch_off_s=off)


def load_runs(paths: Sequence, config: FitConfig) -> list[Run]:
    """Read and prepare recordings (HDF5) for the fit."""
    if not paths:
        raise RigError("no recordings given", field="runs")
    runs = []
    for p in paths:
        try:
            runs.append(prepare_run(read_recording(p), config, source=str(p)))
        except RigError as exc:
            raise RigError(exc.reason, path=exc.path or p, field=exc.field) from None
    return runs


# ---------------------------------------------------------------------------
# the objective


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


PARALLEL_MIN_S = 10.0
"""s. Runs shorter than this are simulated one after another: measured on this 2-core machine (shared), an
F_O of the three 5 s runs takes 3.2 ms serial and 4.0-4.3 ms with threads (each simulation ~1 ms, a thread
pool's start and the contention cost more), while for the 60 s runs threads win (30 -> 16 ms idle,
36 -> 33 ms loaded)."""

_PAD_FRACTION = 0.01   # of the stage's length: the simulation's lead over the recording's last grid time
_PAD_S = 0.05          # s, and at least this


def _grid_time(t0: float, t: float, rate_hz: float) -> float:
    """The first sample time t0 + i / rate at or after t, s."""
    return t0 + math.ceil((t - t0) * rate_hz - 1e-9) / rate_hz


class Objective:
    """F_O(x, m) of Eq. 8 over the runs, for one stage of the fit.

    x is the scaled parameter vector of ``config.specs(init)`` (see
    pipeline.fit.bootstrap_restart); m the multiplicity of each run (1 each for
    the full data). Only runs with m > 0 are simulated, per-run integrals
    I_i(x) are cached, the runs missing from the cache are simulated together
    on all cores (one after another for runs shorter than PARALLEL_MIN_S, unless
    ``workers`` is given), and a simulation that fails (or a parameter vector the model
    refuses) makes F_O = inf.
    """

    def __init__(self, runs: Sequence[Run], config: FitConfig, init: Params, duration_s: float | None = None, *,
                 rtol: float | None = None, atol: float | None = None, workers: int | None = None):
        self.runs = list(runs)
        self.config = config
        self.init = config.start(init)
        self.names = config.names
        self.specs = config.specs(self.init)
        self.duration_s = duration_s
        self.rtol = config.rtol if rtol is None else rtol
        self.atol = config.atol if atol is None else atol
        self.workers = workers
        self.exps = [r.series_for(duration_s) for r in self.runs]
        # simulate until the time the recording reached its last grid angle, plus a little: at the fit the
        # simulation is as often a hair behind the (noisy) recording as ahead of it
        self.t_stop = [_grid_time(r.t0_s, e.t_s[-1] + _PAD_FRACTION * (e.t_s[-1] - r.t0_s) + _PAD_S, r.rate_hz)
                       for r, e in zip(self.runs, self.exps)]
        if workers is None and max(t - r.t0_s for t, r in zip(self.t_stop, self.runs)) < PARALLEL_MIN_S:
            self.workers = 1  # short runs: starting the threads costs more than they save
        self.lengths = np.array([e.length_rad for e in self.exps])
        self._cache: dict[tuple[bytes, int], float] = {}
        self.stats = EvalStats()

    # -- parameters

    @property
    def x0(self) -> np.ndarray:
        """The scaled start vector (0: the start parameter set)."""
        return np.zeros(len(self.specs))

    @property
    def bounds(self):
        return scaled_bounds(self.specs)

    def values_at(self, x) -> np.ndarray:
        """The fitted parameters' values (SI) at the scaled point x."""
        return from_scaled(self.specs, x)

    def params_at(self, x) -> Params:
        """The whole parameter set at the scaled point x (RigError if the model refuses it)."""
        return with_values(self.init, self.names, self.values_at(x))

    def scaled(self, params: Params) -> np.ndarray:
        """The scaled point of a parameter set."""
        return to_scaled(self.specs, [param_value(params, n) for n in self.names])

    # -- simulation

    def _job(self, i: int, params: Params, t_span, y0=None):
        return self.runs[i].job(params, t_span, rtol=self.rtol, atol=self.atol, y0=y0,
                                max_steps_per_s=self.config.max_steps_per_s)

    def _series(self, i: int, t, theta, phi) -> AngleSeries:
        e = self.exps[i]
        return angle_series(t, theta, phi, T_f_s=self.config.T_f_s, step_rad=self.config.step_rad,
                            direction=e.direction, theta0_rad=e.theta0_rad, n_points=len(e),
                            rate_hz=self.runs[i].rate_hz, omega0_rad_s=self.runs[i].initial[2])

    def simulate_series(self, requests: Sequence[tuple[Params | None, int]]) -> list[AngleSeries | None]:
        """Simulated series of (params, run index) pairs, all at once on all cores; None where it failed.

        A simulation that has not reached its recording's last grid angle by
        the end of the stage is continued from its final state for up to
        ``config.margin`` of the stage's length (the rest of the grid then
        holds its last sample, docs/signals.md).
        """
        out: list[AngleSeries | None] = [None] * len(requests)
        jobs, where = [], []
        for k, (params, i) in enumerate(requests):
            if params is not None:
                jobs.append(self._job(i, params, (self.runs[i].t0_s, self.t_stop[i])))
                where.append(k)
        results = self._batch(jobs)
        short = []
        t0 = time.perf_counter()
        for k, res in zip(where, results):
            i = requests[k][1]
            if not res.success:
                self.stats.failures += 1
                continue
            out[k] = self._series(i, res.t, res.theta, res.phi)
            if out[k].n_reached < len(out[k]) and self.config.margin > 0:
                short.append((k, res))
        self.stats.signals_s += time.perf_counter() - t0
        if not short:
            return out
        jobs = []
        for k, res in short:
            params, i = requests[k]
            run = self.runs[i]
            t_end = _grid_time(run.t0_s, self.t_stop[i] + self.config.margin * (self.t_stop[i] - run.t0_s), run.rate_hz)
            jobs.append(self._job(i, params, (self.t_stop[i], t_end), res.y_final))
        more = self._batch(jobs)
        self.stats.extensions += len(jobs)
        t0 = time.perf_counter()
        for (k, res), ext in zip(short, more):
            if not ext.success:
                self.stats.failures += 1
                out[k] = None
                continue
            out[k] = self._series(requests[k][1], np.concatenate([res.t, ext.t[1:]]),
                                  np.concatenate([res.theta, ext.theta[1:]]), np.concatenate([res.phi, ext.phi[1:]]))
        self.stats.signals_s += time.perf_counter() - t0
        return out

    def _batch(self, jobs):
        if not jobs:
            return []
        t0 = time.perf_counter()
        results = simulate_batch(jobs, self.workers)
        self.stats.simulate_s += time.perf_counter() - t0
        self.stats.simulations += len(jobs)
        return results

    def _params_or_none(self, x) -> Params | None:
        try:
            return self.params_at(x)
        except RigError:
            return None  # a vector the model refuses scores like a failed simulation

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
        """(run index, "phi" or "omega_f", slice) of each block of :meth:`residuals`."""
        out, start = [], 0
        for i, e in enumerate(self.exps):
            for channel in ("phi", "omega_f"):
                out.append((i, channel, slice(start, start + len(e))))
                start += len(e)
        return out

    def _weights(self) -> list[np.ndarray]:
        """Per run: sqrt of the trapezoid weight of each grid point over sum L_i, so F_O = |r|^2."""
        total = float(self.lengths.sum())
        out = []
        for e in self.exps:
            w = np.full(len(e), e.step_rad)
            w[0] = w[-1] = 0.5 * e.step_rad
            out.append(np.sqrt(w / total))
        return out

    def residual_vectors(self, xs: Sequence) -> list[np.ndarray | None]:
        """The weighted residual vector r(x) with F_O(x) = |r|^2 for each x (None if a simulation failed).

        r holds, run after run, sqrt(w_phi c_j / sum L) (phi_s - phi_e) on the
        grid and then sqrt(w_omega c_j / sum L) (omega_fs - omega_fe), c_j the
        trapezoid weights; all runs count once.
        """
        weights = self._weights()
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


# ---------------------------------------------------------------------------
# local sensitivity


@dataclass(frozen=True, eq=False)
class Sensitivity:
    """How well the data pin down each parameter, from the Jacobian at the fit.

    J = dr/dx, r the weighted residual vector (F_O = |r|^2), x the scaled
    parameters (a unit of x is a relative change for a log-scaled parameter).
    The covariance of x is the Gauss-Newton sandwich with each residual
    block's variance inflated by its integrated autocorrelation time ``tau``
    (grid points), i.e. counting N/tau independent residuals instead of N
    (docs/identify.md). ``rse`` is a parameter's standard error relative to
    its value; it is "not determined" when 1.96 se_scaled > ``rse_limit``
    (se_scaled = rse for a log-scaled parameter).
    """

    names: tuple[str, ...]
    values: np.ndarray            # SI, at the fit
    f: float                      # F_O at the fit (sensitivity tolerance)
    jacobian: np.ndarray          # (n_residuals, n_params)
    singular_values: np.ndarray   # of J, descending
    directions: np.ndarray        # (n_params, n_params), column k: right singular vector of singular value k
    direction_se: np.ndarray      # standard error of x along each direction
    covariance: np.ndarray        # of x
    se_scaled: np.ndarray         # standard error of each x
    se: np.ndarray                # standard error of each parameter, SI
    rse: np.ndarray               # se / |value|
    tau: np.ndarray               # integrated autocorrelation time of each residual block, grid points
    n_residuals: int
    n_effective: float            # sum over blocks of N_b / tau_b
    rse_limit: float

    @property
    def undetermined(self) -> tuple[str, ...]:
        """Parameters whose 95 % confidence half-width exceeds rse_limit of their scale.

        The scale is the value for a log-scaled parameter (se_scaled is then the
        relative standard error) and the typical size for a linear one, whose
        value may be 0 (an encoder offset of a fraction of a count is known
        well in rad even if not relative to itself).
        """
        return tuple(n for n, r in zip(self.names, self.se_scaled) if not 1.96 * r <= self.rse_limit)

    def weak_directions(self, top: int = 3) -> list[tuple[float, list[tuple[str, float]]]]:
        """Directions of x the data do not fix to within rse_limit: (se along it, [(name, component)])."""
        out = []
        for k in range(len(self.names)):
            if not 1.96 * self.direction_se[k] <= self.rse_limit:
                v = self.directions[:, k]
                order = np.argsort(-np.abs(v))[:top]
                out.append((float(self.direction_se[k]), [(self.names[j], float(v[j])) for j in order]))
        return out


def integrated_autocorrelation(r, c: float = 5.0) -> float:
    """Integrated autocorrelation time of a series, in samples: 1 + 2 sum_k rho(k).

    Summed up to the first lag M >= c * tau(M) (Sokal's adaptive window, as
    in emcee), which keeps the noise of the far tail out; at least 1.
    """
    r = np.asarray(r, dtype=float) - np.mean(r)
    n = r.size
    if n < 4 or not np.any(r):
        return 1.0
    size = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(r, size)
    acf = np.fft.irfft(f * np.conj(f), size)[:n]
    acf /= acf[0]
    taus = 2.0 * np.cumsum(acf) - 1.0
    window = np.arange(n) >= c * taus
    m = int(np.argmax(window)) if window.any() else n - 1
    return float(max(1.0, taus[m]))


def residual_covariance(J, r, blocks: Sequence[slice]):
    """Covariance of a least-squares fit x from its Jacobian J = dr/dx and residual r at the minimum.

    The residual is taken as noise, correlated along each block (a run's phi
    or omega_f on the grid): block b's variance |r_b|^2 / N_b is inflated by
    its integrated autocorrelation time tau_b, i.e. it counts N_b / tau_b
    independent residuals. The Gauss-Newton sandwich cov = A^-1 B A^-1, with
    A = J^T J and B = sum_b c_b J_b^T J_b, c_b = |r_b|^2 / N_b * tau_b (and a
    small-sample factor n_eff / (n_eff - n)), is formed from J = U S V^T as
    V S^-1 C S^-1 V^T with C = sum_b c_b U_b^T U_b: no normal equations, and a
    direction the residual does not feel at all (s = 0) gets an infinite
    variance instead of being dropped as a pseudo-inverse would.

    Returns (cov, singular values, V, standard error along each column of V,
    tau of each block, n_eff).
    """
    J = np.asarray(J, dtype=float)
    r = np.asarray(r, dtype=float)
    n = J.shape[1]
    taus = np.array([integrated_autocorrelation(r[b]) for b in blocks])
    U, svals, vt = np.linalg.svd(J, full_matrices=False)
    V = vt.T
    n_eff = float(sum(r[b].size / tau for b, tau in zip(blocks, taus)))
    dof = n_eff / max(n_eff - n, 1.0)
    C = np.zeros((n, n))
    for b, tau in zip(blocks, taus):
        rb, Ub = r[b], U[b]
        C += dof * (rb @ rb) / rb.size * tau * (Ub.T @ Ub)
    flat = ~(svals > 0)
    s_inv = np.where(flat, 0.0, 1.0 / np.where(flat, 1.0, svals))
    core = s_inv[:, None] * C * s_inv[None, :]
    cov = V @ core @ V.T
    if flat.any():  # every parameter with a component along a flat direction is unbounded
        touched = (np.abs(V[:, flat]) > 1e-12).any(axis=1)
        cov[touched, :] = cov[:, touched] = np.inf
    dir_se = np.where(flat, np.inf, np.sqrt(np.maximum(np.diag(core), 0.0)))
    return cov, svals, V, dir_se, taus, n_eff


def sensitivity(objective: Objective, x, rse_limit: float | None = None) -> Sensitivity:
    """The local sensitivity of the residual at the scaled point x (central differences).

    The step is ``config.sens_step`` in x, one-sided at a bound; the
    simulations use the objective's tolerances (build it with
    ``rtol=config.sens_rtol``), all 2n + 1 points in one batch on all cores.
    """
    cfg = objective.config
    x = np.asarray(x, dtype=float)
    n = x.size
    h = cfg.sens_step
    lo, hi = objective.bounds
    plus, minus = [], []
    for k in range(n):
        e = np.zeros(n)
        e[k] = h
        plus.append(np.minimum(x + e, hi) if x[k] + h <= hi[k] else x.copy())
        minus.append(np.maximum(x - e, lo) if x[k] - h >= lo[k] else x.copy())
    vectors = objective.residual_vectors([x] + plus + minus)
    r0 = vectors[0]
    if r0 is None:
        raise RigError("the simulation at the fitted parameters fails; no sensitivity", field="params")
    J = np.empty((r0.size, n))
    for k in range(n):
        rp, rm = vectors[1 + k], vectors[1 + n + k]
        dp, dm = plus[k][k] - x[k], x[k] - minus[k][k]
        if rp is None or rm is None or dp + dm == 0:
            raise RigError(f"the simulation fails next to the fit when {objective.names[k]} moves; "
                           "no sensitivity", field=objective.names[k])
        J[:, k] = (rp - rm) / (dp + dm)
    blocks = [sl for _, _, sl in objective.residual_layout()]
    cov, svals, V, dir_se, taus, n_eff = residual_covariance(J, r0, blocks)
    se_x = np.sqrt(np.maximum(np.diag(cov), 0.0))
    se_x = np.where(np.isinf(np.diag(cov)), np.inf, se_x)
    values = objective.values_at(x)
    se = np.empty(n)
    for k, spec in enumerate(objective.specs):
        se[k] = values[k] * se_x[k] if spec.scale == "log" else spec.unit_step * se_x[k]
    with np.errstate(divide="ignore", invalid="ignore"):
        rse = np.where(values != 0, se / np.abs(values), np.inf)
    return Sensitivity(names=objective.names, values=values, f=float(r0 @ r0), jacobian=J, singular_values=svals,
                       directions=V, direction_se=dir_se, covariance=cov, se_scaled=se_x, se=se, rse=rse,
                       tau=taus, n_residuals=int(r0.size), n_effective=float(n_eff),
                       rse_limit=cfg.rse_limit if rse_limit is None else rse_limit)


# ---------------------------------------------------------------------------
# polishing: Gauss-Newton on the residual after the paper's search


@dataclass(frozen=True, eq=False)
class Polish:
    """The trust-region least-squares polish at the end of a stage (not in the paper, docs/identify.md)."""

    x_start: np.ndarray
    f_start: float          # F_O where the paper's search ended (the polish's tolerance)
    x: np.ndarray
    f: float                # F_O after the polish
    accepted: bool          # the polish lowered F_O (else the search's result stands)
    iterations: int         # Jacobians computed
    evaluations: int        # residual vectors computed
    seconds: float
    message: str


_FAILED_RESIDUAL = 1e3  # stands for a residual where a simulation failed: the trust region steps back


def polish(objective: Objective, x, max_evaluations: int) -> Polish:
    """Minimise |r(x)|^2 = F_O from x by scipy's trust-region least squares (bounded, central-difference J).

    Nelder-Mead in 14 dimensions stops short of the minimum along weakly
    influential directions (dry frictions, smoothing slopes) within its
    iteration budget; near a least-squares minimum Gauss-Newton converges in a
    few steps. Each Jacobian is one batch of 2n residual vectors on all cores.
    Use an objective with the sensitivity tolerance (finite differences need a
    smooth residual).
    """
    from scipy.optimize import least_squares

    t_start = time.perf_counter()
    x = np.asarray(x, dtype=float)
    lo, hi = objective.bounds
    h = objective.config.sens_step
    n_res = [0]

    def fun(z):
        n_res[0] += 1
        (r,) = objective.residual_vectors([z])
        return r if r is not None else np.full(sum(s.stop - s.start for _, _, s in objective.residual_layout()),
                                               _FAILED_RESIDUAL)

    def jac(z):
        n = z.size
        pts = []
        steps = np.empty(n)
        for k in range(n):
            up, down = z.copy(), z.copy()
            up[k] = min(z[k] + h, hi[k])
            down[k] = max(z[k] - h, lo[k])
            steps[k] = up[k] - down[k]
            pts += [up, down]
        vecs = objective.residual_vectors(pts)
        n_res[0] += len(pts)
        if any(v is None for v in vecs):
            raise RigError("a simulation fails next to the polished point; keep the search's result", field="params")
        return np.column_stack([(vecs[2 * k] - vecs[2 * k + 1]) / steps[k] for k in range(n)])

    f_start = objective(x)
    try:
        inside = np.clip(x, np.nextafter(lo, np.inf), np.nextafter(hi, -np.inf))
        # x_scale="jac": steps measured in units of each parameter's influence, which evens out the
        # conditioning (the singular values span five decades); ftol and xtol 1e-8: a relative change
        # of 1e-8 in F_O or in the parameters is far below anything the data can tell
        res = least_squares(fun, inside, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                            max_nfev=max(1, int(max_evaluations)), ftol=1e-8, xtol=1e-8, gtol=1e-12)
        x_new, message, njev = np.asarray(res.x, float), str(res.message), int(res.njev or 0)
    except RigError as exc:
        x_new, message, njev = x, exc.reason, 0
    f_new = objective(x_new)
    accepted = bool(f_new < f_start)
    return Polish(x_start=x, f_start=float(f_start), x=x_new if accepted else x, f=float(min(f_new, f_start)),
                  accepted=accepted, iterations=njev, evaluations=n_res[0], seconds=time.perf_counter() - t_start,
                  message=message)


# ---------------------------------------------------------------------------
# the fit


@dataclass(frozen=True)
class FitProgress:
    """What the progress callback hears: the stage and the restart's Progress."""

    stage: int            # 1-based
    n_stages: int
    stage_name: str
    progress: Progress    # round, n_rounds, f_best, elapsed_s, eta_s (of this stage)


@dataclass(frozen=True, eq=False)
class StageResult:
    """One stage: its bootstrap-restarted fit and where the objective's time went."""

    stage: Stage
    restart: RestartResult
    params: Params           # at the end of the stage (after its polish, if any)
    values: np.ndarray       # the fitted parameters, SI, at the end of the stage
    stats: EvalStats
    polish: "Polish | None" = None   # the least-squares polish that ended the stage

    @property
    def history(self):
        """(k, F_O(p_k), best F_O after round k) for k = 0..K (Fig. 3)."""
        return self.restart.history


@dataclass(frozen=True, eq=False)
class IdentifyResult:
    """The outcome of :func:`identify`."""

    params: Params                # the fitted parameter set (save with model.params.save_params)
    f: float                      # F_O at the fit: whole runs, sensitivity tolerance
    names: tuple[str, ...]        # the fitted parameters
    initial: np.ndarray           # their start values, SI
    values: np.ndarray            # their fitted values, SI
    stages: tuple[StageResult, ...]
    spread: np.ndarray            # bootstrap spread of each parameter (std over rounds of p*_k), SI
    spread_rel: np.ndarray        # the same relative to the value
    sensitivity: Sensitivity
    polish: Polish | None         # the least-squares polish that ended the last stage (None: switched off)
    sources: tuple[str, ...]
    seconds: float                # wall time of this call, s
    config: FitConfig = field(repr=False)

    @property
    def undetermined(self) -> tuple[str, ...]:
        return self.sensitivity.undetermined


def checkpoint_paths(prefix, config: FitConfig) -> list[Path]:
    """The checkpoint file of each stage: ``<prefix>.stage1.json``, ..."""
    prefix = Path(prefix)
    return [prefix.with_name(f"{prefix.name}.stage{i + 1}.json") for i in range(len(config.stages))]


def identify(runs: Sequence[Run], init: Params, config: FitConfig, *, checkpoint=None, resume: bool = False,
             force: bool = False, progress: Callable[[FitProgress], None] | None = None,
             workers: int | None = None) -> IdentifyResult:
    """Fit the parameters of ``config`` to the runs, starting from ``init`` (Sect. 3 of the paper).

    Each stage of ``config`` (the paper's: the first 5 s, then the whole
    runs) is a Nelder-Mead with bootstrap restarting, started where the
    previous stage ended, in one scaled space around ``init``. Unless
    ``config.polish_evaluations`` is 0, each stage ends with a least-squares
    polish from where Nelder-Mead stopped (:func:`polish`, not in the
    paper). Then the sensitivity at the result (whole runs, tight tolerance).

    checkpoint: a path prefix; stage i writes ``<prefix>.stage<i>.json``
    after every round. ``resume=True`` continues from them (they must belong
    to the same runs, config and start); ``force=True`` starts afresh over
    them; otherwise existing checkpoints are refused.
    progress: called after step 0 and after every round of each stage.
    """
    t_start = time.perf_counter()
    init = config.start(init)
    paths = checkpoint_paths(checkpoint, config) if checkpoint is not None else [None] * len(config.stages)
    x = None
    stages = []
    objective = None
    for si, stage in enumerate(config.stages):
        objective = Objective(runs, config, init, stage.duration_s, workers=workers)
        if x is None:
            x = objective.x0
            _check_start(objective, x)
        heard = []
        callback = None
        if progress is not None:
            def callback(p, si=si, stage=stage):
                heard.append(p)
                progress(FitProgress(si + 1, len(config.stages), stage.name, p))
        res = bootstrap_restart(objective, x, len(runs), stage.restart, bounds=objective.bounds,
                                checkpoint=paths[si], resume=resume, force=force, callback=callback,
                                fingerprint=objective.fingerprint())
        if progress is not None and not heard:  # a stage read back whole from its checkpoint
            done = res.seconds_step0 + sum(r.seconds for r in res.rounds)
            progress(FitProgress(si + 1, len(config.stages), stage.name,
                                 Progress(len(res.rounds), stage.restart.n_rounds, res.f, done, 0.0)))
        x = res.x
        polished = None
        if config.polish_evaluations > 0:
            # every stage ends at its least-squares minimum, so the next one starts from there
            pol_obj = Objective(runs, config, init, stage.duration_s, rtol=config.sens_rtol, atol=config.sens_rtol,
                                workers=workers)
            polished = polish(pol_obj, x, config.polish_evaluations)
            x = polished.x
        stages.append(StageResult(stage, res, objective.params_at(x), objective.values_at(x), objective.stats,
                                  polished))
    last = stages[-1]
    sens_obj = Objective(runs, config, init, None, rtol=config.sens_rtol, atol=config.sens_rtol, workers=workers)
    sens = sensitivity(sens_obj, x)
    spread, spread_rel = _bootstrap_spread(objective, last.restart)
    return IdentifyResult(params=objective.params_at(x), f=sens.f, names=config.names,
                          initial=objective.values_at(objective.x0), values=objective.values_at(x),
                          stages=tuple(stages), spread=spread, spread_rel=spread_rel, sensitivity=sens,
                          polish=last.polish, sources=tuple(r.source for r in runs),
                          seconds=time.perf_counter() - t_start, config=config)


def _check_start(objective: Objective, x) -> None:
    """Refuse a start where a run cannot even be simulated: the fit would only see inf."""
    try:
        params = objective.params_at(x)
    except RigError as exc:
        raise RigError(f"the initial parameter set is refused by the model: {exc}", field=exc.field) from None
    sims = objective.simulate_series([(params, i) for i in range(len(objective.runs))])
    for run, s in zip(objective.runs, sims):
        if s is None:
            raise RigError("the simulation of this run fails with the initial parameters (it blows up or "
                           "needs too many steps); start from a parameter set closer to the rig",
                           path=run.source or None, field="init")


def _bootstrap_spread(objective: Objective, res: RestartResult):
    """Std over the rounds of the fits to bootstrap resamples p*_k, SI and relative to the value."""
    n = len(objective.names)
    if len(res.rounds) < 2:
        return np.full(n, np.nan), np.full(n, np.nan)
    values = np.array([objective.values_at(xb) for xb in res.x_boot])
    best = objective.values_at(res.x)
    spread = values.std(axis=0, ddof=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(best != 0, spread / np.abs(best), np.inf)
    return spread, rel


# ---------------------------------------------------------------------------
# reporting


def result_summary(result: IdentifyResult) -> dict:
    """The result as plain JSON-ready data (history, spread, sensitivity)."""
    sens = result.sensitivity
    params = []
    for k, name in enumerate(result.names):
        params.append(dict(name=name, initial=float(result.initial[k]), value=float(result.values[k]),
                           bootstrap_spread=float(result.spread[k]), bootstrap_spread_rel=float(result.spread_rel[k]),
                           se=float(sens.se[k]), rse=float(sens.rse[k]),
                           determined=name not in sens.undetermined))
    stages = []
    for s in result.stages:
        k, f, best = s.history
        stages.append(dict(name=s.stage.name, duration_s=s.stage.duration_s, k=k.tolist(), f=f.tolist(),
                           f_best=best.tolist(), accepted=[r.accepted for r in s.restart.rounds],
                           multiplicities=[list(r.multiplicities) for r in s.restart.rounds],
                           nfev=s.restart.nfev, seconds=s.stats.total_s, stats=asdict(s.stats)))
    pol = result.polish
    polish_doc = None if pol is None else dict(f_start=pol.f_start, f=pol.f, accepted=pol.accepted,
                                               iterations=pol.iterations, evaluations=pol.evaluations,
                                               seconds=pol.seconds, message=pol.message)
    return dict(
        sources=list(result.sources), f=result.f, seconds=result.seconds, parameters=params, stages=stages,
        polish=polish_doc,
        sensitivity=dict(f=sens.f, singular_values=sens.singular_values.tolist(), tau=sens.tau.tolist(),
                         n_residuals=sens.n_residuals, n_effective=sens.n_effective, rse_limit=sens.rse_limit,
                         undetermined=list(sens.undetermined),
                         weak_directions=[dict(se=se, components=comp) for se, comp in sens.weak_directions()]),
    )


def result_header(result: IdentifyResult) -> str:
    """A comment header for the fitted parameter file."""
    lines = [f"Identified by pendulum-rig from {', '.join(Path(s).name for s in result.sources)}",
             f"F_O = {result.f:.6g} ({result.config.stages[-1].name}); fitted: {', '.join(result.names)}"]
    if result.undetermined:
        lines.append(f"not determined by these data (95 % interval wider than +-{result.sensitivity.rse_limit:.0%}): "
                     f"{', '.join(result.undetermined)}")
    return "\n".join(lines)


__all__ = ["Run", "prepare_run", "load_runs", "profile_from_samples", "parse_profile", "Objective", "EvalStats",
           "Sensitivity", "sensitivity", "integrated_autocorrelation", "identify", "IdentifyResult", "StageResult",
           "FitProgress", "checkpoint_paths", "result_summary", "result_header"]


def fit_series(runs: Sequence[Run], params: Params, config: FitConfig) -> list[tuple[AngleSeries, AngleSeries]]:
    """(recorded, simulated) angle series of every whole run at ``params`` (sensitivity tolerance; Fig. 2)."""
    obj = Objective(runs, config, params, None, rtol=config.sens_rtol, atol=config.sens_rtol)
    sims = obj.simulate_series([(params, i) for i in range(len(runs))])
    for run, s in zip(runs, sims):
        if s is None:
            raise RigError("the simulation with the fitted parameters fails", path=run.source or None, field="params")
    return list(zip(obj.exps, sims))


def write_report(result: IdentifyResult, runs: Sequence[Run], directory, *, force: bool = False) -> list[Path]:
    """Fig. 2 (fit.png), Fig. 3 (restarts.png) and the numbers (identify.json) in ``directory``."""
    from model.files import write_text
    from pipeline.data.figures import save_figure
    from pipeline.fit.plots import plot_fit, plot_restart_history

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    json_path = d / "identify.json"
    if json_path.exists() and not force:
        raise RigError("exists; pass --force to overwrite", path=json_path)
    labels = [Path(r.source).stem or f"run {i + 1}" for i, r in enumerate(runs)]
    out = [save_figure(plot_fit(fit_series(runs, result.params, result.config), labels,
                                title=f"simulation (red) over recording (green), F_O = {result.f:.3g}"),
                       d / "fit.png", force),
           save_figure(plot_restart_history([(s.stage.name, *s.history) for s in result.stages]),
                       d / "restarts.png", force)]
    write_text(json_path, json.dumps(result_summary(result), indent=2) + "\n", force=True)
    return out + [json_path]
