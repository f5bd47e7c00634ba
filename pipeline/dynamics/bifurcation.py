"""Quasi-static sweeps of the supply voltage u0 (paper Fig. 7) and two-parameter maps.

A sweep steps u0 from one value to the next and continues the state: at each
step the last state of the previous step is the initial state, a transient is
discarded, and the section points of the next revolutions give the class, the
period and K (:mod:`pipeline.dynamics.steady`, :func:`pipeline.dynamics.orbits.classify_steady_state`).
Sweeping up and down shows hysteresis.

A quasi-static sweep is sequential by nature. To run it on several cores it
is cut into segments of ``segment_points`` voltages; each segment but the
first starts ``overlap_points`` steps early, from the initial state, and
continues quasi-statically through those warm-up steps, which are the last
voltages of the segment before. Where the two meet, the overlap points must
lie on the same attractor (:func:`pipeline.dynamics.orbits.same_attractor`): then the
segment continues the same branch the sequential sweep would. Where they do
not, both states run ``confirm_s`` longer (one may still be settling); if
they still differ, two attractors coexist there: the sweep reports it
(:attr:`Sweep.coexisting`) and, with ``repair``, reruns the segment from the
previous segment's last state, which is exactly what the sequential sweep
does. Every other disagreement met on the way (an earlier warm-up step, the
first pass of a rerun segment, which followed the other branch) is reported
too; it is confirmed the same way with ``confirm_all``.

The cut depends only on the settings, never on the number of workers, so any
executor gives the same result to the last bit: the local cores (threads: the
simulator releases the GIL), a process pool, or a Dask cluster through
``distributed.Client.get_executor()``. Anything with ``submit`` returning a
``concurrent.futures.Future`` will do.
"""
from __future__ import annotations

import math
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field, replace
from functools import partial

import numpy as np

from model.errors import RigError
from model.integrate import DEFAULT_ATOL, DEFAULT_RTOL, Sections, default_workers
from model.params import NAMES, SYMBOLS, Params, params_from_mapping
from pipeline.dynamics.orbits import (MIN_SECTIONS, SteadyState, classify_steady_state, require_seconds,
                                      same_attractor)
from pipeline.dynamics.steady import REVOLUTIONS, SWEEP_TRANSIENT_S, mean_crank_speed, settle

# From the paper's state at rest, -9.5 V needs ~1000 s to come within 1e-6 rad
# of its period-4 orbit (docs/reproduction.md); a neighbouring steady state is
# much nearer.
START_TRANSIENT_S = 1000.0
# Two runs that disagree at one voltage both continue this much longer before
# the disagreement counts as two attractors: a torus or a chaotic set reached
# from far away can take thousands of seconds to settle (docs/reproduction.md).
CONFIRM_S = 2000.0


@dataclass(frozen=True)
class SweepSettings:
    """What a quasi-static sweep does. Voltages in V, times in s.

    The sweep runs from ``start_V`` to ``stop_V`` (up if stop > start) in steps
    of ``step_V``. ``y0`` is the state at the first voltage and at the start of
    each segment's warm-up: (theta, phi, theta_dot, phi_dot) in rad and rad/s,
    None for the paper's initial state. A run that starts from ``y0`` (the
    first voltage, and the first warm-up step of each segment) discards
    ``start_transient_s`` instead of ``transient_s``: from rest the motion
    settles more slowly than from a neighbouring steady state.
    ``segment_points=None`` runs the whole sweep as one segment (the plain
    sequential sweep). Where two runs at one voltage disagree at a join, both
    continue ``confirm_s`` more seconds before the disagreement counts (0: at
    once); the disagreements that decide nothing (earlier warm-up steps, the
    first pass of a rerun segment) are confirmed the same way only with
    ``confirm_all``, since each costs two runs.
    """

    start_V: float
    stop_V: float
    step_V: float
    transient_s: float = SWEEP_TRANSIENT_S
    revolutions: int = REVOLUTIONS
    start_transient_s: float = START_TRANSIENT_S
    segment_points: int | None = 30
    overlap_points: int = 3
    repair: bool = True
    confirm_s: float = CONFIRM_S
    confirm_all: bool = False
    y0: tuple | None = None
    seed: int = 0
    n_max: int = 16
    rtol: float = DEFAULT_RTOL
    atol: float = DEFAULT_ATOL

    def __post_init__(self):
        for name in ("start_V", "stop_V", "step_V", "transient_s", "start_transient_s", "confirm_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise RigError(f"must be a finite number, got {v!r}", field=name)
        if self.step_V <= 0:
            raise RigError(f"must be positive (the direction comes from start and stop), got "
                           f"{self.step_V!r} V", field="step_V")
        for name in ("transient_s", "start_transient_s", "confirm_s"):
            require_seconds(getattr(self, name), name)
        if int(self.revolutions) < MIN_SECTIONS:
            raise RigError(f"must be at least {MIN_SECTIONS} (each voltage is classified from its section "
                           f"points), got {self.revolutions!r}", field="revolutions")
        if self.segment_points is not None and int(self.segment_points) < 1:
            raise RigError(f"must be at least 1 (or None: one segment), got "
                           f"{self.segment_points!r}", field="segment_points")
        if int(self.overlap_points) < 1:
            raise RigError(f"must be at least 1: the joins are checked on the overlap, got "
                           f"{self.overlap_points!r}", field="overlap_points")
        n = abs(self.stop_V - self.start_V) / self.step_V
        if n > 1e6:
            raise RigError(f"{n:.3g} steps; refusing more than a million", field="step_V")

    @property
    def direction(self) -> str:
        return "up" if self.stop_V >= self.start_V else "down"

    def grid(self) -> np.ndarray:
        """The voltages in sweep order, V (the last one at or before stop_V)."""
        n = int(math.floor(abs(self.stop_V - self.start_V) / self.step_V + 1e-9)) + 1
        sign = 1.0 if self.stop_V >= self.start_V else -1.0
        # rounded so that -12 + 37 * 0.01 prints and compares as -11.63
        return np.round(self.start_V + sign * self.step_V * np.arange(n), 10)


@dataclass(frozen=True)
class SweepPoint:
    """The steady state at one voltage of a sweep."""

    u0_V: float
    kind: str                       # "periodic", "quasi-periodic" or "chaotic"
    period: int | None              # crank revolutions, when periodic
    K: float                        # 0-1 test on the section phi (nan for period 1)
    confidence: float
    reason: str
    theta_dot_mean_rad_s: float     # mean crank speed over the kept revolutions
    sections: Sections              # the kept section points
    state: SteadyState = field(repr=False)
    segment: int = 0
    warmup: bool = False            # a warm-up step of its segment
    y_final: tuple = field(default=(), repr=False)   # state at the end of this voltage's run


@dataclass(frozen=True)
class Join:
    """Where a segment takes over from the one before: at its last warm-up voltage."""

    segment: int
    u0_V: float
    agree: bool
    repaired: bool                  # the segment was rerun from the previous one's state
    detail: str


@dataclass(frozen=True)
class Coexistence:
    """A voltage where two attractors were found: the sweep's, and another one."""

    u0_V: float
    kind: str                       # of the other attractor
    period: int | None
    K: float
    detail: str                     # how it was reached and how it differs
    # both settled periodic, or still different after both ran confirm_s more (a
    # transient slower than that, near a bifurcation, can still pass as confirmed)
    confirmed: bool = False


@dataclass(frozen=True)
class Sweep:
    """A quasi-static sweep: one point per voltage in sweep order, the joins, what coexists."""

    settings: SweepSettings
    params: Params = field(repr=False)
    points: list[SweepPoint] = field(repr=False)
    joins: list[Join]
    coexisting: list[Coexistence]
    n_segments: int
    simulated_s: float              # all simulated time, warm-ups and reruns included
    wall_s: float
    label: str = ""

    @property
    def direction(self) -> str:
        return self.settings.direction

    @property
    def u0_V(self) -> np.ndarray:
        return np.array([p.u0_V for p in self.points])

    @property
    def K(self) -> np.ndarray:
        return np.array([p.K for p in self.points])

    @property
    def kinds(self) -> list[str]:
        return [p.kind for p in self.points]

    @property
    def periods(self) -> list[int | None]:
        return [p.period for p in self.points]

    @property
    def section_u0_V(self) -> np.ndarray:
        """The voltage of each section point, V (for the diagram)."""
        return np.concatenate([np.full(len(p.sections), p.u0_V) for p in self.points])

    @property
    def section_phi_rad(self) -> np.ndarray:
        """phi of each section point, rad, as simulated (unwrapped)."""
        return np.concatenate([p.sections.phi for p in self.points])

    def table(self):
        """A pandas DataFrame, one row per voltage in sweep order.

        Columns: u0_V, theta_dot_mean_rad_s, class, period (Int64, empty when
        not periodic), K, confidence, n_sections, segment, reason.
        """
        import pandas as pd

        return pd.DataFrame({
            "u0_V": self.u0_V,
            "theta_dot_mean_rad_s": [p.theta_dot_mean_rad_s for p in self.points],
            "class": self.kinds,
            "period": pd.array(self.periods, dtype="Int64"),
            "K": self.K,
            "confidence": [p.confidence for p in self.points],
            "n_sections": [len(p.sections) for p in self.points],
            "segment": [p.segment for p in self.points],
            "reason": [p.reason for p in self.points],
        })


# ---------------------------------------------------------------- the plan
#
# What to run is decided first, from the settings alone: each sweep ("line")
# is cut into segments. The executor below runs a plan and checks its joins;
# the plan never depends on the executor or the number of workers.

def params_mapping(params: Params) -> dict:
    """A Params as a plain mapping (Params itself does not pickle; workers rebuild it)."""
    return {**params.values(), "effects": {k: dict(v) for k, v in params.effects.items()}}


@dataclass(frozen=True)
class _Segment:
    """One piece of work, plain data so that any executor can ship it."""

    line: int
    index: int
    params: dict
    u0_V: tuple
    n_warm: int
    y0: tuple | None
    from_start: bool                # y0 is the settings' initial state, not a continuation
    transient_s: float
    start_transient_s: float
    revolutions: int
    seed: int
    n_max: int
    rtol: float
    atol: float


def _plan(line: int, params: Params, s: SweepSettings) -> list[_Segment]:
    """The segments of sweep number ``line``, in sweep order, each but the first with its warm-up."""
    grid = s.grid()
    size = len(grid) if s.segment_points is None else int(s.segment_points)
    mapping = params_mapping(params)
    y0 = None if s.y0 is None else tuple(float(v) for v in s.y0)
    out = []
    for index, a in enumerate(range(0, len(grid), size)):
        b = min(a + size, len(grid))
        w = 0 if a == 0 else min(int(s.overlap_points), a)
        out.append(_Segment(line, index, mapping, tuple(float(u) for u in grid[a - w:b]), w, y0, True,
                            float(s.transient_s), float(s.start_transient_s), int(s.revolutions), int(s.seed), int(s.n_max),
                            float(s.rtol), float(s.atol)))
    return out


# ------------------------------------------------ the work, on any worker

@dataclass(frozen=True)
class _SegmentResult:
    line: int
    index: int
    points: list
    y_final: tuple
    simulated_s: float


def _run_segment(task: _Segment, on_point=None) -> _SegmentResult:
    """Run the voltages of one segment in order, each from the state the last one left."""
    params = params_from_mapping(task.params)
    y = task.y0
    points, simulated = [], 0.0
    for j, u0 in enumerate(task.u0_V):
        transient = task.start_transient_s if (j == 0 and task.from_start) else task.transient_s
        s = settle(params, u0, y, transient_s=transient, revolutions=task.revolutions,
                   rtol=task.rtol, atol=task.atol)
        state = classify_steady_state(s.sections, seed=task.seed, n_max=task.n_max)
        points.append(SweepPoint(float(u0), state.kind, state.period, float(state.K),
                                 float(state.confidence), state.reason,
                                 mean_crank_speed(s.sections), s.sections, state,
                                 task.index, j < task.n_warm, tuple(float(v) for v in s.y_final)))
        y = points[-1].y_final
        simulated += s.t_final_s
        if on_point is not None:
            on_point()
    return _SegmentResult(task.line, task.index, points, y, simulated)


@dataclass(frozen=True)
class _Confirm:
    """Continue two states at one voltage and compare again (plain data, for any executor)."""

    params: dict
    u0_V: float
    y_a: tuple
    y_b: tuple
    extra_s: float
    revolutions: int
    seed: int
    n_max: int
    rtol: float
    atol: float


def _run_confirm(task: _Confirm, on_point=None):
    """(same, why, simulated s): both states run ``extra_s`` s more, then compared."""
    params = params_from_mapping(task.params)
    runs = []
    for y in (task.y_a, task.y_b):
        s = settle(params, task.u0_V, y, transient_s=task.extra_s, revolutions=task.revolutions,
                   rtol=task.rtol, atol=task.atol)
        runs.append((s, classify_steady_state(s.sections, seed=task.seed, n_max=task.n_max)))
        if on_point is not None:
            on_point()
    (sa, ca), (sb, cb) = runs
    ok, why = same_attractor(sa.sections, sb.sections, ca, cb)
    return ok, why, sa.t_final_s + sb.t_final_s


# ----------------------------------------------------------- the joins

def _compare_overlap(prev: _SegmentResult, cur: _SegmentResult):
    """Pairs (previous segment's point, warm-up point) at the warm-up voltages, with the verdict."""
    own = {p.u0_V: p for p in prev.points if not p.warmup}
    out = []
    for w in (p for p in cur.points if p.warmup):
        ref = own[w.u0_V]
        ok, why = same_attractor(ref.sections, w.sections, ref.state, w.state)
        out.append((ref, w, ok, why))
    return out


# A periodic orbit the classifier calls settled (confidence at least this; a
# settling one gets half) does not change with more time: two such orbits of
# different periods, or apart, need no confirming run.
SETTLED_CONFIDENCE = 0.9
BOTH_SETTLED = "; both settled periodic orbits"


def _settled_periodic(a: SweepPoint, b: SweepPoint) -> bool:
    return all(p.kind == "periodic" and p.confidence >= SETTLED_CONFIDENCE for p in (a, b))


def _needs_confirming(s: SweepSettings, a: SweepPoint, b: SweepPoint) -> bool:
    return s.confirm_s > 0 and not _settled_periodic(a, b)


# ------------------------------------------------------------ the executor
#
# Event-driven: a join is checked as soon as both its segments are back, so a
# confirming run or a rerun overlaps the segments still running. The state is
# explicit: one _Line per sweep, one _Run for all of them; each kind of work
# out on the executor is a small record with its own handler.

class _Inline(Executor):
    """Runs each task at once in the calling thread (the sequential case)."""

    def submit(self, fn, /, *args, **kwargs):
        f = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # handed to the caller through the future, as a pool does
            f.set_exception(exc)
        return f


class _Progress:
    """Counts finished voltages (warm-ups and reruns included) for a progress callback."""

    def __init__(self, callback, total):
        self.callback, self.total, self.done = callback, total, 0
        self.lock = threading.Lock()

    def add_total(self, n):
        with self.lock:
            self.total += n

    def point(self, n=1):
        with self.lock:
            self.done += n
            done, total = self.done, self.total
        if self.callback is not None:
            self.callback(done, total)


@dataclass(frozen=True)
class _FirstPass:
    """A planned segment, warm-up from the initial state included."""

    line: int
    index: int


@dataclass(frozen=True)
class _Rerun:
    """A segment rerun from the previous segment's last state (a repaired join)."""

    line: int
    index: int


@dataclass(frozen=True)
class _JoinCheck:
    """The two states at a disagreeing join (segment ``index``), both run confirm_s longer."""

    line: int
    index: int
    ref: SweepPoint                 # the previous segment's point
    warm: SweepPoint                # this segment's last warm-up point
    why: str


@dataclass(frozen=True)
class _CandidateCheck:
    """A disagreement that decides nothing, both states run confirm_s longer (confirm_all)."""

    line: int
    ref: SweepPoint
    other: SweepPoint
    how: str
    why: str


@dataclass
class _Line:
    """One sweep being run: its plan and what has come back so far."""

    params: Params
    settings: SweepSettings
    label: str
    plan: list[_Segment]
    results: dict[int, _SegmentResult] = field(default_factory=dict)     # by index; the rerun once back
    first_pass: dict[int, _SegmentResult] = field(default_factory=dict)
    simulated_s: list[float] = field(default_factory=list)
    joins: list[Join] = field(default_factory=list)
    coexisting: list[Coexistence] = field(default_factory=list)
    next_join: int = 1              # the segment whose join is checked next
    waiting: bool = False           # a confirming run or a rerun for that join is out


@dataclass
class _Run:
    """All sweeps on one executor, and the work that is out."""

    lines: list[_Line]
    executor: Executor
    in_process: bool                # workers share our memory: progress per voltage, else per task
    progress: _Progress
    inflight: dict = field(default_factory=dict)     # Future -> _FirstPass, _Rerun, _JoinCheck, ...


def _count_done(progress: _Progress, n_points: int, future: Future) -> None:
    if not future.cancelled() and future.exception() is None:
        progress.point(n_points)


def _submit(run: _Run, fn, task, n_points: int, work) -> None:
    """Send ``fn(task)`` to the executor as ``work``; its ``n_points`` voltages count as progress."""
    if run.in_process:
        f = run.executor.submit(fn, task, run.progress.point)
    else:
        f = run.executor.submit(fn, task)
        f.add_done_callback(partial(_count_done, run.progress, n_points))
    run.inflight[f] = work


def _submit_confirm(run: _Run, work, u0_V: float, y_a: tuple, y_b: tuple) -> None:
    line = run.lines[work.line]
    s = line.settings
    run.progress.add_total(2)
    _submit(run, _run_confirm, _Confirm(line.plan[0].params, u0_V, y_a, y_b, float(s.confirm_s),
                                        int(s.revolutions), int(s.seed), int(s.n_max),
                                        float(s.rtol), float(s.atol)), 2, work)


def _candidate(run: _Run, line_no: int, ref: SweepPoint, other: SweepPoint, how: str, why: str) -> None:
    """A disagreement that decides nothing: reported, and confirmed with confirm_all."""
    line = run.lines[line_no]
    if line.settings.confirm_all and _needs_confirming(line.settings, ref, other):
        _submit_confirm(run, _CandidateCheck(line_no, ref, other, how, why), ref.u0_V, ref.y_final, other.y_final)
    else:
        settled = _settled_periodic(ref, other)
        line.coexisting.append(Coexistence(other.u0_V, other.kind, other.period, other.K,
                                           f"{how}: {why}" + (BOTH_SETTLED if settled else ""), settled))


def _join_fails(run: _Run, line_no: int, i: int, warm: SweepPoint, why: str, confirmed: bool) -> None:
    """The join at segment ``i`` does not hold: report it, and rerun the segment (repair)."""
    line = run.lines[line_no]
    line.coexisting.append(Coexistence(warm.u0_V, warm.kind, warm.period, warm.K,
                                       f"segment {i}'s warm-up from the initial state: {why}", confirmed))
    line.joins.append(Join(i, warm.u0_V, False, line.settings.repair, why))
    if not line.settings.repair:
        line.next_join += 1
        return
    task = line.plan[i]
    rerun = replace(task, u0_V=task.u0_V[task.n_warm:], n_warm=0, y0=line.results[i - 1].y_final,
                    from_start=False)
    run.progress.add_total(len(rerun.u0_V))
    _submit(run, _run_segment, rerun, len(rerun.u0_V), _Rerun(line_no, i))
    line.waiting = True


def _check_joins(run: _Run, line_no: int) -> None:
    """Check the joins of one line, in order, as far as the results back allow."""
    line = run.lines[line_no]
    while not line.waiting and line.next_join < len(line.plan):
        i = line.next_join
        if i - 1 not in line.results or i not in line.results:
            return
        pairs = _compare_overlap(line.results[i - 1], line.results[i])
        for ref, warm, ok, why in pairs[:-1]:
            if not ok:
                _candidate(run, line_no, ref, warm, f"segment {i}'s warm-up from the initial state", why)
        ref, warm, ok, why = pairs[-1]
        if ok:
            line.joins.append(Join(i, warm.u0_V, True, False, why))
            line.next_join += 1
        elif _needs_confirming(line.settings, ref, warm):
            _submit_confirm(run, _JoinCheck(line_no, i, ref, warm, why), warm.u0_V, ref.y_final, warm.y_final)
            line.waiting = True
        else:
            settled = _settled_periodic(ref, warm)
            _join_fails(run, line_no, i, warm, why + (BOTH_SETTLED if settled else ""), settled)


def _first_pass_done(run: _Run, work: _FirstPass, result: _SegmentResult) -> None:
    line = run.lines[work.line]
    line.results[work.index] = line.first_pass[work.index] = result
    line.simulated_s.append(result.simulated_s)
    _check_joins(run, work.line)


def _rerun_done(run: _Run, work: _Rerun, result: _SegmentResult) -> None:
    line = run.lines[work.line]
    line.simulated_s.append(result.simulated_s)
    # the first pass of this segment followed another branch: what differs coexists
    old = {p.u0_V: p for p in line.first_pass[work.index].points if not p.warmup}
    for p in result.points:
        q = old[p.u0_V]
        ok, why = same_attractor(p.sections, q.sections, p.state, q.state)
        if not ok:
            _candidate(run, work.line, p, q, f"segment {work.index} from its own warm-up", why)
    line.results[work.index] = result
    line.next_join = work.index + 1
    line.waiting = False
    _check_joins(run, work.line)


def _join_checked(run: _Run, work: _JoinCheck, value) -> None:
    line = run.lines[work.line]
    same, why, simulated = value
    line.simulated_s.append(simulated)
    line.waiting = False
    t = line.settings.confirm_s
    if same:
        line.joins.append(Join(work.index, work.warm.u0_V, True, False,
                               f"{work.why}; after a further {t:g} s: {why}"))
        line.next_join += 1
    else:
        _join_fails(run, work.line, work.index, work.warm,
                    f"{work.why}; still after a further {t:g} s: {why}", True)
    _check_joins(run, work.line)


def _candidate_checked(run: _Run, work: _CandidateCheck, value) -> None:
    line = run.lines[work.line]
    same, why, simulated = value
    line.simulated_s.append(simulated)
    t, o = line.settings.confirm_s, work.other
    line.coexisting.append(Coexistence(
        o.u0_V, o.kind, o.period, o.K,
        f"{work.how}: {work.why}; {'the same' if same else 'still'} after a further {t:g} s: {why}",
        not same))


# Each kind of work and its handler, in the order work that comes back together is handled.
_HANDLERS = {_FirstPass: _first_pass_done, _Rerun: _rerun_done, _JoinCheck: _join_checked,
             _CandidateCheck: _candidate_checked}


def _rank(work) -> tuple:
    """A fixed order for work that comes back together (segments first, by line and index)."""
    return list(_HANDLERS).index(type(work)), work.line, getattr(work, "index", 0)


def _choose_executor(executor: Executor | None, workers: int | None, n_tasks: int):
    """(executor to use, the pool we made and must shut down, or None)."""
    if executor is not None:
        return executor, None
    n = workers or default_workers()
    if n <= 1 or n_tasks <= 1:
        return _Inline(), None
    pool = ThreadPoolExecutor(max_workers=min(n, n_tasks))
    return pool, pool


def _drive(run: _Run) -> None:
    """Submit every planned segment, then handle the work as it comes back until none is out."""
    try:
        for line in run.lines:
            for t in line.plan:
                _submit(run, _run_segment, t, len(t.u0_V), _FirstPass(t.line, t.index))
        while run.inflight:
            done, _ = wait(list(run.inflight), return_when=FIRST_COMPLETED)
            for f in sorted(done, key=lambda f: _rank(run.inflight[f])):
                work = run.inflight.pop(f)
                _HANDLERS[type(work)](run, work, f.result())
    except BaseException:
        for f in run.inflight:
            f.cancel()
        raise


def _finished_sweep(line: _Line, wall_s: float) -> Sweep:
    """The sweep of one line once its work is done: the points outside warm-ups, in sweep order."""
    points = [p for i in range(len(line.plan)) for p in line.results[i].points if not p.warmup]
    sign = 1.0 if line.settings.direction == "up" else -1.0
    # coexistence records in sweep order; the detail breaks ties, so the order is fixed
    coexisting = sorted(line.coexisting, key=lambda c: (sign * c.u0_V, c.detail))
    return Sweep(line.settings, line.params, points, line.joins, coexisting, len(line.plan),
                 math.fsum(line.simulated_s), wall_s, line.label)


def _execute(lines, executor=None, workers=None, progress=None):
    """Run the sweeps ``lines`` (list of (Params, SweepSettings, label)) on one executor.

    Returns (sweeps, all simulated time in s, wall time in s). The outcome
    does not depend on the order in which work comes back.
    """
    t_start = time.perf_counter()
    state = [_Line(p, s, label, _plan(i, p, s)) for i, (p, s, label) in enumerate(lines)]
    n_tasks = sum(len(line.plan) for line in state)
    executor, own_pool = _choose_executor(executor, workers, n_tasks)
    total = sum(len(t.u0_V) for line in state for t in line.plan)
    run = _Run(state, executor, isinstance(executor, (_Inline, ThreadPoolExecutor)), _Progress(progress, total))
    try:
        _drive(run)
    finally:
        if own_pool is not None:
            own_pool.shutdown(cancel_futures=True)
    wall = time.perf_counter() - t_start
    sweeps = [_finished_sweep(line, wall) for line in run.lines]
    return sweeps, math.fsum(math.fsum(line.simulated_s) for line in run.lines), wall


def sweep(params: Params, settings: SweepSettings, *, executor: Executor | None = None,
          workers: int | None = None, progress=None) -> Sweep:
    """A quasi-static sweep of u0 (see :class:`SweepSettings`), in parallel over segments.

    executor: any ``concurrent.futures.Executor`` (a Dask cluster's
    ``Client.get_executor()``, a process pool); default: threads on the local
    cores (``workers`` of them, default all), or the calling thread for one
    segment. progress: called as ``progress(done, total)`` with the voltages
    finished and to do (warm-ups and reruns included).

    Note: the simulated time in :attr:`Sweep.simulated_s` covers warm-ups and
    reruns; the sweep's own share is ``len(points) * (transient + kept)``.
    """
    (result,), _, _ = _execute([(params, settings, "")], executor, workers, progress)
    return result


def sweep_both(params: Params, settings: SweepSettings, **kwargs) -> tuple[Sweep, Sweep]:
    """The sweep up and the sweep down over the same range, on one executor (hysteresis)."""
    lo, hi = sorted((settings.start_V, settings.stop_V))
    up = replace(settings, start_V=lo, stop_V=hi)
    down = replace(settings, start_V=hi, stop_V=lo)
    (a, b), _, _ = _execute([(params, up, "up"), (params, down, "down")], **kwargs)
    return a, b


# ----------------------------------------------------------- parameter maps

@dataclass(frozen=True)
class ParameterMap:
    """u0 swept quasi-statically for each value of a second parameter."""

    name: str                       # a parameter of model.params (e.g. "r", "M_B")
    unit: str
    values: np.ndarray              # the second parameter, in ``unit``
    sweeps: list[Sweep] = field(repr=False)
    simulated_s: float
    wall_s: float

    @property
    def u0_V(self) -> np.ndarray:
        return self.sweeps[0].u0_V

    @property
    def K(self) -> np.ndarray:
        """K, shape (len(values), len(u0_V))."""
        return np.array([s.K for s in self.sweeps])

    @property
    def kinds(self) -> list[list[str]]:
        return [s.kinds for s in self.sweeps]

    @property
    def periods(self) -> np.ndarray:
        """Period (0 when not periodic), shape (len(values), len(u0_V))."""
        return np.array([[p or 0 for p in s.periods] for s in self.sweeps])

    def table(self):
        """Long form: one row per (value, u0): the sweep's columns and the parameter's."""
        import pandas as pd

        frames = []
        for v, s in zip(self.values, self.sweeps):
            t = s.table()
            t.insert(0, self.name, v)
            frames.append(t)
        return pd.concat(frames, ignore_index=True)


def parameter_map(params: Params, name: str, values, settings: SweepSettings, *,
                  executor: Executor | None = None, workers: int | None = None,
                  progress=None) -> ParameterMap:
    """For each value of parameter ``name`` (SI unit of model.params.SYMBOLS), a
    quasi-static sweep of u0 with ``settings``; all segments of all sweeps go
    to one executor together."""
    if name not in NAMES:
        raise RigError(f"unknown parameter (known: {', '.join(NAMES)})", field=name)
    vals = np.asarray(values, dtype=float).reshape(-1)
    if vals.size == 0:
        raise RigError("no values given", field=name)
    unit = SYMBOLS[name].unit
    lines = [(params.replace(**{name: float(v)}), settings, f"{name} = {v:g} {unit}") for v in vals]
    sweeps, sim, wall = _execute(lines, executor, workers, progress)
    return ParameterMap(name, unit, vals, sweeps, sim, wall)
