"""Nelder-Mead with bootstrap restarting (S. N. Wood, Biometrics 57 (2001) 240), as in Sect. 3.

The algorithm of the paper, for an objective F(p, y) over N runs y:

0. from p_0, a local search on the full data gives p^_0 (800 iterations);
then for k = 1..K:
1. draw a bootstrap resample y*_k of the runs (N draws with replacement) and,
   from p^_{k-1}, a short local search on F(p, y*_k) gives p*_k (200 iterations);
2. from p*_k, a local search on the full data gives p_k (800 iterations);
3. keep the better: p^_k = p_k if F(p_k, y) < F(p^_{k-1}, y), else p^_{k-1}.

The resample is handed to the objective as multiplicities (how often each run
was drawn), so ``f(x, m)`` is F_O with weights m (:func:`pipeline.fit.objective.combine`).
Everything here is generic: ``f`` works in a scaled space
(:mod:`pipeline.fit.space`) and knows nothing of the pendulum.

Reproducible and resumable: the resample of round k depends only on (seed, k),
and after step 0 and after each round the whole state is written atomically
to a JSON checkpoint, from which a stopped fit continues with the same result
as an uninterrupted one.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.optimize import Bounds, minimize

from model.errors import RigError
from model.files import write_text

CHECKPOINT_KIND = "pendulum-rig bootstrap-restart checkpoint"
CHECKPOINT_VERSION = 1


# ---------------------------------------------------------------------------
# settings and results


@dataclass(frozen=True)
class RestartSettings:
    """The knobs of one bootstrap-restarted fit (defaults: the paper's)."""

    n_rounds: int = 20           # K, bootstrap rounds after step 0
    maxiter_full: int = 800      # Nelder-Mead iterations of steps 0 and 2 (full data)
    maxiter_boot: int = 200      # iterations of step 1 (bootstrap resample)
    seed: int = 0                # the resample of round k is drawn from (seed, k)
    simplex_step: float = 0.05   # edge of each initial simplex in x: 5 % for log parameters, as fminsearch
    xatol: float = 1e-4          # stop a local search when the simplex is this small in x ...
    fatol: float = 1e-4          # ... and its values agree to this (fminsearch's TolX, TolFun)

    def __post_init__(self):
        for name in ("n_rounds", "maxiter_full", "maxiter_boot", "seed"):
            value = getattr(self, name)
            if not (isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 0):
                raise RigError(f"must be a non-negative integer, got {value!r}", field=name)
            object.__setattr__(self, name, int(value))  # plain int, for the JSON checkpoint
        for name in ("simplex_step", "xatol", "fatol"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.number)) and value > 0.0 and math.isfinite(value)):
                raise RigError(f"must be a positive number, got {value!r}", field=name)
            object.__setattr__(self, name, float(value))


@dataclass(frozen=True, eq=False)
class Round:
    """One bootstrap round k >= 1 (steps 1-3)."""

    k: int
    multiplicities: tuple[int, ...]   # how often each run was drawn into y*_k
    x_boot: np.ndarray                # p*_k: step 1's result, fitted to the resample
    f_boot: float                     # F(p*_k, y*_k)
    x: np.ndarray                     # p_k: step 2's result on the full data
    f: float                          # F(p_k, y), the value Fig. 3 plots against k
    accepted: bool                    # step 3: p_k became the best
    f_best: float                     # F(p^_k, y) after the round
    nfev: int                         # objective evaluations in the round
    seconds: float                    # wall time of the round, s


@dataclass(frozen=True)
class Progress:
    """What the progress callback is told after step 0 (round 0) and after each round."""

    round: int
    n_rounds: int
    f_best: float
    elapsed_s: float      # wall time of the fit so far, over all sessions, s
    eta_s: float          # estimated time left, s (mean round time times rounds left)


@dataclass(frozen=True, eq=False)
class RestartResult:
    """The outcome: the best point and the whole history."""

    x: np.ndarray                  # p^_K in the scaled space
    f: float                       # F(p^_K, y)
    x_step0: np.ndarray            # p^_0
    f_step0: float
    nfev_step0: int
    seconds_step0: float
    rounds: tuple[Round, ...]
    settings: RestartSettings

    @property
    def nfev(self) -> int:
        """Objective evaluations in total."""
        return self.nfev_step0 + sum(r.nfev for r in self.rounds)

    @property
    def history(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(k, F(p_k, y), best F after round k) for k = 0..K; k = 0 is step 0 (Fig. 3)."""
        k = np.arange(len(self.rounds) + 1)
        f = np.array([self.f_step0] + [r.f for r in self.rounds])
        best = np.array([self.f_step0] + [r.f_best for r in self.rounds])
        return k, f, best

    @property
    def x_boot(self) -> np.ndarray:
        """p*_k of every round, shape (K, n): the fits to bootstrap resamples, for their spread."""
        return np.array([r.x_boot for r in self.rounds]).reshape(len(self.rounds), -1)

    @property
    def x_rounds(self) -> np.ndarray:
        """p_k of every round, shape (K, n): the local minima of the full data the rounds found."""
        return np.array([r.x for r in self.rounds]).reshape(len(self.rounds), -1)


# ---------------------------------------------------------------------------
# the algorithm


Objective = Callable[[np.ndarray, np.ndarray], float]


def resample(seed: int, k: int, n_runs: int) -> np.ndarray:
    """Multiplicities of the bootstrap resample of round k: n_runs draws with replacement."""
    rng = np.random.default_rng([int(seed), int(k)])
    return np.bincount(rng.integers(0, n_runs, size=n_runs), minlength=n_runs)


def initial_simplex(x, step: float, lower, upper) -> np.ndarray:
    """x and one vertex a step along each axis, turned inwards where a bound is near."""
    x = np.asarray(x, dtype=float)
    n = x.size
    sim = np.tile(x, (n + 1, 1))
    for i in range(n):
        room_up, room_down = upper[i] - x[i], x[i] - lower[i]
        if room_up >= step:
            d = step
        elif room_down >= step:
            d = -step
        else:  # a box narrower than the step: go the roomier way, to the bound
            d = room_up if room_up >= room_down else -room_down
        sim[i + 1, i] += d
    return sim


def _local_search(f, m, x_start, maxiter, settings, lower, upper):
    """Nelder-Mead from x_start on f(., m); returns (x, F, nfev)."""
    m = np.array(m, dtype=np.int64)
    m.setflags(write=False)

    def fm(x):
        value = float(f(x, m))
        return value if not math.isnan(value) else math.inf  # NaN would break the simplex ordering

    bounded = np.isfinite(lower).any() or np.isfinite(upper).any()
    res = minimize(fm, x_start, method="Nelder-Mead",
                   bounds=Bounds(lower, upper) if bounded else None,
                   options=dict(maxiter=maxiter, xatol=settings.xatol, fatol=settings.fatol,
                                initial_simplex=initial_simplex(x_start, settings.simplex_step, lower, upper)))
    return np.asarray(res.x, dtype=float), float(res.fun), int(res.nfev)


def bootstrap_restart(f: Objective, x0, n_runs: int, settings: RestartSettings = RestartSettings(), *,
                      bounds: tuple[np.ndarray, np.ndarray] | None = None,
                      checkpoint: str | os.PathLike | None = None, resume: bool = False,
                      force: bool = False, callback: Callable[[Progress], None] | None = None,
                      fingerprint: str = "") -> RestartResult:
    """Minimise f(x, multiplicities) over x by Nelder-Mead with bootstrap restarting.

    - ``f(x, m)``: the objective at the scaled point x with run i counted m[i]
      times (m is an int array of length n_runs; all ones for the full data).
      A NaN value counts as +inf.
    - ``x0``: the start p_0 in the scaled space; ``bounds``: (lower, upper) in x
      (``pipeline.fit.space.scaled_bounds``), kept by clipping.
    - ``checkpoint``: a JSON file written after step 0 and after every round.
      If it exists: ``resume=True`` continues from it (it must come from the
      same x0, bounds, number of runs and settings; ``n_rounds`` may grow),
      ``force=True`` starts afresh over it, otherwise a RigError.
    - ``callback(Progress)``: after the checkpoint of step 0 and of each round.
      It may raise (say, KeyboardInterrupt) to stop the fit; resume it later.
    - ``fingerprint``: identifies what ``f`` computes (say, a hash of its data
      and settings); a checkpoint with another fingerprint is not resumed.
    """
    x0 = np.asarray(x0, dtype=float).ravel()
    n = x0.size
    if n_runs < 1:
        raise ValueError(f"n_runs must be at least 1, got {n_runs}")
    lower, upper = ((np.full(n, -math.inf), np.full(n, math.inf)) if bounds is None
                    else (np.asarray(bounds[0], float).ravel(), np.asarray(bounds[1], float).ravel()))
    if lower.shape != (n,) or upper.shape != (n,) or not (lower < upper).all():
        raise ValueError("bounds must be two arrays of x0's length with lower < upper")
    if not ((lower <= x0) & (x0 <= upper)).all():
        raise ValueError(f"x0 {x0} is outside the bounds")

    path = None if checkpoint is None else Path(checkpoint)
    if path is not None and not path.parent.is_dir():
        raise RigError("the checkpoint's directory does not exist", path=path)
    identity = dict(n_runs=int(n_runs), x0=x0.tolist(), lower=lower.tolist(), upper=upper.tolist(),
                    settings={k: v for k, v in asdict(settings).items() if k != "n_rounds"})
    if fingerprint:
        identity["fingerprint"] = str(fingerprint)
    state = None
    if path is not None and path.exists():
        if resume:
            state = _load_checkpoint(path, identity)
        elif not force:
            raise RigError("a checkpoint of an earlier fit is here: resume it, or start over with force",
                           path=path)

    full = np.ones(n_runs, dtype=np.int64)
    if state is None:
        t_start = time.perf_counter()
        x_best, f_best, nfev0 = _local_search(f, full, x0, settings.maxiter_full, settings, lower, upper)
        state = dict(step0=dict(x=x_best.tolist(), f=f_best, nfev=nfev0,
                                seconds=time.perf_counter() - t_start), rounds=[])
        _save_checkpoint(path, identity, state)
        _report(callback, state, settings)

    x_best = np.array(state["step0"]["x"])
    f_best = state["step0"]["f"]
    for r in state["rounds"]:
        if r["accepted"]:
            x_best, f_best = np.array(r["x"]), r["f"]

    for k in range(len(state["rounds"]) + 1, settings.n_rounds + 1):
        t_start = time.perf_counter()
        m = resample(settings.seed, k, n_runs)
        x_boot, f_boot, nfev1 = _local_search(f, m, x_best, settings.maxiter_boot, settings, lower, upper)
        x_k, f_k, nfev2 = _local_search(f, full, x_boot, settings.maxiter_full, settings, lower, upper)
        accepted = f_k < f_best
        if accepted:
            x_best, f_best = x_k, f_k
        state["rounds"].append(dict(k=k, multiplicities=m.tolist(), x_boot=x_boot.tolist(), f_boot=f_boot,
                                    x=x_k.tolist(), f=f_k, accepted=bool(accepted), f_best=f_best,
                                    nfev=nfev1 + nfev2, seconds=time.perf_counter() - t_start))
        _save_checkpoint(path, identity, state)
        _report(callback, state, settings)

    return _result(state, settings)


def _report(callback, state, settings):
    if callback is None:
        return
    rounds = state["rounds"][: settings.n_rounds]
    elapsed = state["step0"]["seconds"] + sum(r["seconds"] for r in rounds)
    left = settings.n_rounds - len(rounds)
    per_round = (sum(r["seconds"] for r in rounds) / len(rounds) if rounds
                 else 1.25 * state["step0"]["seconds"])  # before any round: 200 + 800 iterations vs 800
    f_best = rounds[-1]["f_best"] if rounds else state["step0"]["f"]
    callback(Progress(round=len(rounds), n_rounds=settings.n_rounds, f_best=f_best,
                      elapsed_s=elapsed, eta_s=per_round * left))


def _result(state, settings) -> RestartResult:
    step0 = state["step0"]
    rounds = tuple(Round(k=r["k"], multiplicities=tuple(r["multiplicities"]), x_boot=np.array(r["x_boot"]),
                         f_boot=r["f_boot"], x=np.array(r["x"]), f=r["f"], accepted=r["accepted"],
                         f_best=r["f_best"], nfev=r["nfev"], seconds=r["seconds"])
                   for r in state["rounds"][: settings.n_rounds])
    x, f = np.array(step0["x"]), step0["f"]
    for r in rounds:
        if r.accepted:
            x, f = r.x, r.f
    return RestartResult(x=x, f=f, x_step0=np.array(step0["x"]), f_step0=step0["f"],
                         nfev_step0=step0["nfev"], seconds_step0=step0["seconds"], rounds=rounds,
                         settings=settings)


# ---------------------------------------------------------------------------
# the checkpoint: JSON (Python's json writes floats so that they read back exactly)


def _save_checkpoint(path: Path | None, identity: dict, state: dict) -> None:
    if path is None:
        return
    doc = dict(kind=CHECKPOINT_KIND, version=CHECKPOINT_VERSION, **identity, **state)
    write_text(path, json.dumps(doc), force=True)  # atomic: a reader sees the old checkpoint or the new one


def _load_checkpoint(path: Path, identity: dict) -> dict:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise RigError(f"cannot read the checkpoint: {exc}", path=path) from None
    if not isinstance(doc, dict) or doc.get("kind") != CHECKPOINT_KIND:
        raise RigError("not a bootstrap-restart checkpoint", path=path, field="kind")
    if doc.get("version") != CHECKPOINT_VERSION:
        raise RigError(f"checkpoint version {doc.get('version')!r}, this code reads {CHECKPOINT_VERSION}",
                       path=path, field="version")
    for key, expected in identity.items():
        if key == "settings":
            for name, value in expected.items():
                if doc.get("settings", {}).get(name) != value:
                    raise RigError(f"the checkpoint was made with {name} = "
                                   f"{doc.get('settings', {}).get(name)!r}, this fit has {value!r}; "
                                   "resume with the same settings or start over with force",
                                   path=path, field=f"settings.{name}")
        elif key == "fingerprint" and doc.get(key) != expected:
            raise RigError("the checkpoint belongs to a fit of other data or with other settings; "
                           "resume with the same inputs or start over with force", path=path, field=key)
        elif doc.get(key) != expected:
            raise RigError(f"the checkpoint belongs to a fit with another {key}; "
                           "resume with the same start or start over with force", path=path, field=key)
    try:
        return dict(step0=doc["step0"], rounds=list(doc["rounds"]))
    except KeyError as exc:
        raise RigError(f"checkpoint lacks {exc}", path=path) from None
