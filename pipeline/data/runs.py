"""Runs: a recording with everything its simulation needs, and its simulation on the recording's angle grid.

- :func:`prepare_run` / :func:`load_runs`: a recording with its voltage
  profile, its initial state, its time grid and its angle-domain series
  (filtered and resampled once);
- :func:`simulate_on_grids`: simulations of runs, each with its own profile
  and initial state, on its own time grid, through the same signal code as
  the recording, onto the recording's angle grid -- the one way the fit, the
  diagnosis and ``rig compare`` put a model next to a recording.

The settings come from a fit config (``pipeline.fit.FitConfig``); this module
reads only its signal and simulation attributes (``T_f_s``, ``step_rad``,
``margin``, ``max_steps_per_s``), so it does not import the fit.
Choices and their reasons: ``docs/identify.md``.
"""
from __future__ import annotations

import json
import math
import time
import tomllib
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from model.effects import physical_state
from model.errors import RigError
from model.integrate import map_threads, simulate
from model.params import Params
from model.voltage import VoltageProfile
from pipeline.data.initial import INITIAL_WINDOW_S, read_initial_state
from pipeline.data.noise import recording_steps
from pipeline.data.recording import Recording, read_recording
from pipeline.data.signals import AngleSeries, angle_series

__all__ = ["Run", "Gap", "first_harmful_gap", "prepare_run", "load_runs", "profile_from_samples", "parse_profile", "switch_off_time",
           "simulate_on_grids", "on_grid", "SimulationCounts", "PARALLEL_MIN_S"]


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


# ---------------------------------------------------------------------------
# the voltage profile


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


PROFILE_FROM_SAMPLES = "voltage_V samples"
"""The start of ``Run.profile_rule`` for a profile read from the samples (:func:`profile_from_samples`)."""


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


# ---------------------------------------------------------------------------
# preparing runs


_PROFILE_CHECK_POINTS = 2000  # samples at which a stored profile is checked against voltage_V
_GAP_SLOPE_SAMPLES = 8        # samples each side of a gap over which the slope is taken
_MIN_ANALYSED_S = 1.0         # s: a run cut shorter than this by a gap is refused


@dataclass(frozen=True)
class Gap:
    """Lost samples: from ``t_start_s`` to ``t_end_s`` (the samples either side), and the angle error
    (rad) that bridging it by linear interpolation makes, against the limit it was judged by."""

    t_start_s: float
    t_end_s: float
    error_rad: float
    limit_rad: float


def first_harmful_gap(rec: Recording) -> Gap | None:
    """The first gap in the samples that linear interpolation cannot bridge to within the encoder's step.

    Over a gap of g seconds an angle with acceleration a is bridged with an
    error of up to a g^2 / 8; the change of slope across the gap is about a g,
    so the error is estimated as g |slope after - slope before| / 8, each slope
    over ``_GAP_SLOPE_SAMPLES`` samples. A gap is harmful when that exceeds one
    encoder step (or 1e-4 rad for an angle not on a lattice): then the angle
    grid, the filtered speed and the measured accelerations would carry an
    error the measurement does not have. A few lost frames at the sampling
    rate are bridged far below a step; a stall of the stream is not.
    """
    t = rec.time_s
    n = len(t)
    if n < 4 * _GAP_SLOPE_SAMPLES:
        return None
    dt = np.diff(t)
    typical = float(np.median(dt))
    where = np.flatnonzero(dt > 1.5 * typical)
    if where.size == 0:
        return None
    limits = [s if s else 1e-4 for s in recording_steps(rec)]
    m = _GAP_SLOPE_SAMPLES
    for i in where:  # the gap is between samples i and i + 1
        a, b = max(0, i - m), min(n - 1, i + 1 + m)
        if i - a < 2 or b - (i + 1) < 2:
            continue  # at an end: nothing to bridge on that side, the end is cut by the grid
        g = float(dt[i])
        for x, limit in zip((rec.theta_rad, rec.phi_rad), limits):
            before = (x[i] - x[a]) / (t[i] - t[a])
            after = (x[b] - x[i + 1]) / (t[b] - t[i + 1])
            err = g * abs(after - before) / 8.0
            if err > limit:
                return Gap(float(t[i]), float(t[i + 1]), err, limit)
    return None


def _at_rest_where_the_encoders_held(rec: Recording, initial: tuple) -> tuple[tuple, list[str]]:
    """``initial`` with each angle the encoders show at rest (``read_initial_state``) but ``meta.initial`` gives a
    speed taken as at rest; and the names of the angles so mended.

    Acquired recordings only (``meta.stats``): a simulated one stores the state it was started from, which a
    slow start of a few mrad/s, below what the encoders show in the window, still is.
    """
    enc = rec.meta.encoder
    if enc is None or rec.meta.stats is None or len(rec) < 2:
        return initial, []
    read = read_initial_state(rec.time_s, rec.theta_rad, rec.phi_rad,
                              counts_per_rev=(enc.theta_counts_per_rev, enc.phi_counts_per_rev))
    state, mended = list(initial), []
    for k, name in enumerate(("theta", "phi")):   # state: (theta, phi, theta_dot, phi_dot)
        if getattr(read, f"{name}_dot_rad_s") == 0.0 and state[2 + k] != 0.0:
            state[k], state[2 + k] = getattr(read, f"{name}_rad"), 0.0
            mended.append(name)
    return tuple(state), mended


def prepare_run(rec: Recording, config, source: str = "") -> Run:
    """A recording with its voltage profile, initial state and angle series (see docs/identify.md).

    ``config``: a ``pipeline.fit.FitConfig`` (its ``T_f_s`` in s and ``step_rad`` in rad are used).

    - Profile: ``meta.voltage_profile`` if the recording has one (a simulated
      or acquired run), else the ``voltage_V`` samples as a table
      (:func:`profile_from_samples`; an imported CSV). Profile times are on the
      recording's clock.
    - Initial state: ``meta.initial`` if present, else the first samples at
      rest: theta and phi of sample 0, both speeds 0 (all of the paper's runs
      start from rest). A speed in ``meta.initial`` of an angle whose encoder
      held within one count over the first ``INITIAL_WINDOW_S`` is taken as 0,
      the angle the window's mean (``pipeline.data.initial``), with a note
      (acquired recordings; earlier acquisitions stored a line's slope
      there). A profile read from the samples of a run that starts at rest
      has 0 V before its first sample (the drive starts with the run).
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
        rule = f"{PROFILE_FROM_SAMPLES} ({len(profile.t_s)} knots)"
        if len(profile.t_s) > 1000:
            notes.append(f"the voltage changes at {len(profile.t_s)} samples: every one is a knot the "
                         "integrator stops at, which is slow; store the profile with the recording")
    if meta.initial is not None:
        ic = meta.initial
        initial = (ic.theta_rad, ic.phi_rad, ic.theta_dot_rad_s, ic.phi_dot_rad_s)
        irule = "meta.initial"
        initial, mended = _at_rest_where_the_encoders_held(rec, initial)
        if mended:
            irule = f"meta.initial, {' and '.join(mended)} read again at rest"
            notes.append(f"meta.initial gives {' and '.join(f'{n}_dot' for n in mended)} = "
                         + ", ".join(f"{getattr(ic, f'{n}_dot_rad_s'):.3g} rad/s" for n in mended)
                         + f", but the encoder did not move by more than one count over the first "
                         f"{INITIAL_WINDOW_S * 1e3:g} ms: taken as at rest (an acquisition before 2026-12-22 "
                         "fitted a line through a count's flicker)")
    else:
        initial = (float(rec.theta_rad[0]), float(rec.phi_rad[0]), 0.0, 0.0)
        irule = "first sample, at rest"
    if rule.startswith(PROFILE_FROM_SAMPLES) and initial[2] == 0.0 and profile.before_V != 0.0:
        # A crank at rest was not driven before the first sample: the drive starts with the run, as after
        # rig acquire's START (0 V before). Held at the first sample's voltage instead, the motor's current
        # would start settled at it, which matters with an inductance (tau_e) in the model.
        profile = replace(profile, before_V=0.0)
    if meta.status != "complete":
        notes.append(f"recording status is {meta.status!r}: the fit uses the {len(rec)} samples it has")
    gap = first_harmful_gap(rec)
    if gap is not None:
        lost = gap.t_end_s - gap.t_start_s
        if gap.t_start_s - float(rec.time_s[0]) < _MIN_ANALYSED_S:
            raise RigError(f"samples are missing from t = {gap.t_start_s:.4f} s to {gap.t_end_s:.4f} s "
                           f"({lost:.3g} s, bridged with an error of about {gap.error_rad:.2g} rad, more than "
                           f"an encoder step of {gap.limit_rad:.2g} rad), less than {_MIN_ANALYSED_S:g} s into "
                           "the run: too little before it to analyse; record it again (lost frames: rig info)",
                           path=source or None, field="time_s")
        keep = int(np.searchsorted(rec.time_s, gap.t_start_s, side="right"))
        rec = replace(rec, time_s=rec.time_s[:keep], theta_rad=rec.theta_rad[:keep], phi_rad=rec.phi_rad[:keep],
                      voltage_V=rec.voltage_V[:keep],
                      theta_counts=None if rec.theta_counts is None else rec.theta_counts[:keep],
                      phi_counts=None if rec.phi_counts is None else rec.phi_counts[:keep])
        notes.append(f"samples are missing from t = {gap.t_start_s:.4f} s to {gap.t_end_s:.4f} s ({lost:.3g} s, "
                     f"too long to bridge within an encoder step): the run is analysed up to the gap")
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


def load_runs(paths: Sequence, config) -> list[Run]:
    """Read and prepare recordings (HDF5) for the fit (``config``: a ``pipeline.fit.FitConfig``)."""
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
# a run's simulation on its recording's angle grid


PARALLEL_MIN_S = 10.0
"""s. Runs shorter than this are simulated one after another. With the process's thread pool, F_O of the
paper's three runs on two threads against one after another measured 0.91x at 0.5 s, 0.79x at 1 s, 1.01x at
2 s and 1.11-1.43x at 5 s, but the whole identification's first stage (5 s runs) took 221 s on threads
against 176-206 s serial in other runs of this shared machine: no clear gain, so the limit stays (docs/speed.md)."""

_PAD_FRACTION = 0.01   # of the grid's duration: the simulation's lead over the recording's last grid time
_PAD_S = 0.05          # s, and at least this


@dataclass
class SimulationCounts:
    """What simulating onto the grids cost."""

    simulations: int = 0        # runs simulated
    extensions: int = 0         # simulations continued because they lagged their recording
    failures: int = 0           # simulations that failed
    simulate_s: float = 0.0     # time in the simulator, s, summed over the threads
    signals_s: float = 0.0      # time in angle_series, s, summed over the threads


def grid_time(t0_s: float, t_s: float, rate_hz: float) -> float:
    """The first sample time t0 + i / rate at or after t, s."""
    return t0_s + math.ceil((t_s - t0_s) * rate_hz - 1e-9) / rate_hz


def stop_time(run: Run, grid: AngleSeries) -> float:
    """Until when a simulation onto ``grid`` runs, s: the time the recording reached its last grid angle,
    plus a little (at the fit the simulation is as often a hair behind the noisy recording as ahead of it)."""
    t_last = grid.t_s[-1]
    return grid_time(run.t0_s, t_last + _PAD_FRACTION * (t_last - run.t0_s) + _PAD_S, run.rate_hz)


def serial_if_short(runs: Sequence[Run], grids: Sequence[AngleSeries], workers: int | None) -> int | None:
    """``workers``, or 1 when it is None and every simulation is shorter than PARALLEL_MIN_S."""
    if workers is None and max(stop_time(r, g) - r.t0_s for r, g in zip(runs, grids)) < PARALLEL_MIN_S:
        return 1  # short runs: starting the threads costs more than they save
    return workers


def on_grid(run: Run, grid: AngleSeries, t_s, theta_rad, phi_rad, config) -> AngleSeries:
    """A simulated motion of ``run`` (times in s, angles in rad) through the recording's signal code,
    onto the recording's angle grid ``grid`` (its direction, theta_0 and number of points)."""
    return angle_series(t_s, theta_rad, phi_rad, T_f_s=config.T_f_s, step_rad=config.step_rad,
                        direction=grid.direction, theta0_rad=grid.theta0_rad, n_points=len(grid),
                        rate_hz=run.rate_hz, omega0_rad_s=run.initial[2])


def simulate_on_grids(requests: Sequence[tuple[Run, Params | None, AngleSeries]], config, *, rtol: float,
                      atol: float, workers: int | None = None,
                      counts: SimulationCounts | None = None) -> list[AngleSeries | None]:
    """Simulate each (run, params, grid) and put it onto the grid; all at once on all cores.

    ``grid`` is the recorded series the simulation is compared with (the
    whole run's ``run.series`` or a stage's part of it); None params or a
    failed simulation give None. A simulation that has not reached the grid's
    last angle by :func:`stop_time` is continued from its final state for up to
    ``config.margin`` of its length (the rest of the grid then holds its last
    sample, docs/signals.md). rtol, atol: the integrator's tolerances.
    ``counts``: added to.
    """
    counts = SimulationCounts() if counts is None else counts
    out: list[AngleSeries | None] = [None] * len(requests)
    t_stop = [stop_time(run, grid) for run, _, grid in requests]

    def simulate_one(k, t_span, y0=None, before=None):
        # simulated and put on its grid in one thread: both release the GIL
        run, params, grid = requests[k]
        t0 = time.perf_counter()
        res = simulate(**run.job(params, t_span, rtol=rtol, atol=atol, y0=y0,
                                 max_steps_per_s=config.max_steps_per_s))
        t1 = time.perf_counter()
        series = None
        if res.success:
            if before is None:
                series = on_grid(run, grid, res.t, res.theta, res.phi, config)
            else:  # a continuation of the simulation `before`
                series = on_grid(run, grid, np.concatenate([before.t, res.t[1:]]),
                                 np.concatenate([before.theta, res.theta[1:]]),
                                 np.concatenate([before.phi, res.phi[1:]]), config)
        return res, series, t1 - t0, time.perf_counter() - t1

    def batch(tasks):
        done = map_threads(lambda task: simulate_one(*task), tasks, workers)
        counts.simulations += len(tasks)
        counts.simulate_s += sum(d[2] for d in done)
        counts.signals_s += sum(d[3] for d in done)
        return done

    where = [k for k, (_, params, _) in enumerate(requests) if params is not None]
    short = []
    for k, (res, series, _, _) in zip(where, batch([(k, (requests[k][0].t0_s, t_stop[k])) for k in where])):
        if series is None:
            counts.failures += 1
            continue
        out[k] = series
        if series.n_reached < len(series) and config.margin > 0:
            short.append((k, res))
    if not short:
        return out
    tasks = []
    for k, res in short:
        run = requests[k][0]
        t_end = grid_time(run.t0_s, t_stop[k] + config.margin * (t_stop[k] - run.t0_s), run.rate_hz)
        tasks.append((k, (t_stop[k], t_end), res.y_final, res))
    counts.extensions += len(tasks)
    for (k, _), (_, series, _, _) in zip(short, batch(tasks)):
        if series is None:
            counts.failures += 1
        out[k] = series
    return out
