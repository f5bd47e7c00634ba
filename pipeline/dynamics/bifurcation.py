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

import numpy as np

from model.errors import RigError
from model.integrate import DEFAULT_ATOL, DEFAULT_RTOL, Sections, default_workers
from model.params import NAMES, SYMBOLS, Params, params_from_mapping
from pipeline.dynamics.orbits import SteadyState, classify_steady_state, same_attractor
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
            if getattr(self, name) < 0:
                raise RigError(f"must be >= 0 s, got {getattr(self, name)!r}", field=name)
        if int(self.revolutions) < 8:
            raise RigError(f"must be at least 8, got {self.revolutions!r}", field="revolutions")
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


# ---------------------------------------------------------------- the work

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


def _plan(line: int, params: Params, s: SweepSettings) -> list[_Segment]:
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


def _compare_overlap(prev: _SegmentResult, cur: _SegmentResult):
    """Pairs (previous segment's point, warm-up point) at the warm-up voltages, with the verdict."""
    own = {p.u0_V: p for p in prev.points if not p.warmup}
    out = []
    for w in (p for p in cur.points if p.warmup):
        ref = own[w.u0_V]
        ok, why = same_attractor(ref.sections, w.sections, ref.state, w.state)
        out.append((ref, w, ok, why))
    return out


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


# A periodic orbit the classifier calls settled (confidence at least this; a
# settling one gets half) does not change with more time: two such orbits of
# different periods, or apart, need no confirming run.
SETTLED_CONFIDENCE = 0.9


def _settled_periodic(a: SweepPoint, b: SweepPoint) -> bool:
    return all(p.kind == "periodic" and p.confidence >= SETTLED_CONFIDENCE for p in (a, b))


def _execute(lines, executor=None, workers=None, progress=None):
    """Run the sweeps ``lines`` (list of (Params, SweepSettings, label)) on one executor.

    Event-driven: a join is checked as soon as both its segments are back, so
    a confirming run or a rerun overlaps the segments still running. The
    outcome does not depend on the order in which work comes back.
    """
    t_start = time.perf_counter()
    plans = [_plan(i, p, s) for i, (p, s, _) in enumerate(lines)]
    tasks = [t for plan in plans for t in plan]
    counter = _Progress(progress, sum(len(t.u0_V) for t in tasks))
    own_pool = None
    if executor is None:
        n = workers or default_workers()
        if n <= 1 or len(tasks) <= 1:
            executor = _Inline()
        else:
            executor = own_pool = ThreadPoolExecutor(max_workers=min(n, len(tasks)))
    # per-voltage progress where the worker shares our memory; else per task
    in_process = isinstance(executor, (_Inline, ThreadPoolExecutor))

    inflight = {}         # future -> (what it is, its context)
    results, first_pass = {}, {}
    simulated = {i: [] for i in range(len(lines))}
    joins = {i: [] for i in range(len(lines))}
    coexisting = {i: [] for i in range(len(lines))}
    next_join = {i: 1 for i in range(len(lines))}
    waiting = {i: False for i in range(len(lines))}   # a confirm or rerun of this line's join is out

    def submit(fn, task, n_points, what, context):
        if in_process:
            f = executor.submit(fn, task, counter.point)
        else:
            f = executor.submit(fn, task)
            f.add_done_callback(lambda _f: None if _f.exception() else counter.point(n_points))
        inflight[f] = (what, context)

    def confirm(line, u0, ya, yb, what, context):
        s = lines[line][1]
        counter.add_total(2)
        submit(_run_confirm, _Confirm(plans[line][0].params, u0, ya, yb, float(s.confirm_s),
                                      int(s.revolutions), int(s.seed), int(s.n_max),
                                      float(s.rtol), float(s.atol)), 2, what, context)

    def needs_confirming(line, a, b):
        return lines[line][1].confirm_s > 0 and not _settled_periodic(a, b)

    def candidate(line, ref, other, how, why):
        """A disagreement that decides nothing: reported, and confirmed with confirm_all."""
        if lines[line][1].confirm_all and needs_confirming(line, ref, other):
            confirm(line, ref.u0_V, ref.y_final, other.y_final, "candidate",
                    (line, ref, other, how, why))
        else:
            settled = _settled_periodic(ref, other)
            coexisting[line].append(Coexistence(
                other.u0_V, other.kind, other.period, other.K,
                f"{how}: {why}" + ("; both settled periodic orbits" if settled else ""), settled))

    def disagree(line, i, ref, w, why, confirmed):
        """The join at segment i does not hold: report, and rerun the segment (repair)."""
        s = lines[line][1]
        coexisting[line].append(Coexistence(w.u0_V, w.kind, w.period, w.K,
                                            f"segment {i}'s warm-up from the initial state: {why}",
                                            confirmed))
        joins[line].append(Join(i, w.u0_V, False, s.repair, why))
        if not s.repair:
            next_join[line] += 1
            return
        task = plans[line][i]
        rerun = replace(task, u0_V=task.u0_V[task.n_warm:], n_warm=0,
                        y0=results[(line, i - 1)].y_final, from_start=False)
        counter.add_total(len(rerun.u0_V))
        submit(_run_segment, rerun, len(rerun.u0_V), "rerun", (line, i))
        waiting[line] = True

    def advance(line):
        """Check the joins of this line, in order, as far as the results allow."""
        plan = plans[line]
        while not waiting[line] and next_join[line] < len(plan):
            i = next_join[line]
            if (line, i - 1) not in results or (line, i) not in results:
                return
            pairs = _compare_overlap(results[(line, i - 1)], results[(line, i)])
            for ref, w, ok, why in pairs[:-1]:
                if not ok:
                    candidate(line, ref, w, f"segment {i}'s warm-up from the initial state", why)
            ref, w, ok, why = pairs[-1]
            if ok:
                joins[line].append(Join(i, w.u0_V, True, False, why))
                next_join[line] += 1
            elif needs_confirming(line, ref, w):
                confirm(line, w.u0_V, ref.y_final, w.y_final, "join", (line, i, ref, w, why))
                waiting[line] = True
            else:
                settled = _settled_periodic(ref, w)
                disagree(line, i, ref, w, why + ("; both settled periodic orbits" if settled else ""),
                         settled)

    def handle(what, context, value):
        if what == "segment":
            results[context] = first_pass[context] = value
            simulated[value.line].append(value.simulated_s)
            advance(value.line)
        elif what == "join":
            line, i, ref, w, why = context
            same, why2, sim = value
            simulated[line].append(sim)
            waiting[line] = False
            t = lines[line][1].confirm_s
            if same:
                joins[line].append(Join(i, w.u0_V, True, False,
                                        f"{why}; after a further {t:g} s: {why2}"))
                next_join[line] += 1
            else:
                disagree(line, i, ref, w, f"{why}; still after a further {t:g} s: {why2}", True)
            advance(line)
        elif what == "rerun":
            line, i = context
            simulated[line].append(value.simulated_s)
            # the first pass of this segment followed another branch: what differs coexists
            old = {p.u0_V: p for p in first_pass[context].points if not p.warmup}
            for p in value.points:
                q = old[p.u0_V]
                ok, why = same_attractor(p.sections, q.sections, p.state, q.state)
                if not ok:
                    candidate(line, p, q, f"segment {i} from its own warm-up", why)
            results[context] = value
            next_join[line] = i + 1
            waiting[line] = False
            advance(line)
        else:   # a candidate confirmed or not
            line, ref, other, how, why = context
            same, why2, sim = value
            simulated[line].append(sim)
            t = lines[line][1].confirm_s
            coexisting[line].append(Coexistence(
                other.u0_V, other.kind, other.period, other.K,
                f"{how}: {why}; {'the same' if same else 'still'} after a further {t:g} s: {why2}",
                not same))

    try:
        for t in tasks:
            submit(_run_segment, t, len(t.u0_V), "segment", (t.line, t.index))
        while inflight:
            done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
            for f in sorted(done, key=lambda f: _rank(inflight[f])):
                what, context = inflight.pop(f)
                handle(what, context, f.result())
    except BaseException:
        for f in inflight:
            f.cancel()
        raise
    finally:
        if own_pool is not None:
            own_pool.shutdown(cancel_futures=True)
    wall = time.perf_counter() - t_start
    sweeps = []
    for line, (params, s, label) in enumerate(lines):
        pts = [p for i in range(len(plans[line])) for p in results[(line, i)].points if not p.warmup]
        coex = sorted(coexisting[line], key=_order(s))
        sweeps.append(Sweep(s, params, pts, joins[line], coex, len(plans[line]),
                            math.fsum(simulated[line]), wall, label))
    return sweeps, math.fsum(math.fsum(v) for v in simulated.values()), wall


def _rank(item):
    """A fixed order for work that comes back together (segments first, by line and index)."""
    what, context = item
    order = ("segment", "rerun", "join", "candidate").index(what)
    return (order, context[0], context[1] if isinstance(context[1], int) else 0)


def _order(s: SweepSettings):
    """Coexistence records in sweep order (the detail breaks ties, so the order is fixed)."""
    sign = 1.0 if s.direction == "up" else -1.0
    return lambda c: (sign * c.u0_V, c.detail)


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
