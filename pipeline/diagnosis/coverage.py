"""What a set of runs cannot tell apart, from their number and operating conditions alone.

Before any fit: the held-out rule predicts each run from the others, so with
two runs each prediction rests on one; and runs at one voltage see every
voltage-dependent torque at a single value of u, where u times a law of the
angles is that law times a constant. These are notes for the report, not
decisions: the diagnosis runs as usual, and ``rig design`` proposes the run
that would tell more.
"""
from __future__ import annotations

import tomllib
from typing import Sequence

import numpy as np

from pipeline.data.runs import Run

__all__ = ["voltage_span_V", "coverage_notes", "simulated_speed", "SAME_VOLTAGE_SHARE", "FAST_SIM_SPEED"]

# Runs whose voltages all lie within this share of the largest |u| they use are "at one voltage": a choice for
# a note (at 10 % an effect proportional to u changes by at most a tenth across the runs), not a test threshold.
SAME_VOLTAGE_SHARE = 0.10
# A run recorded on the simulated rig faster than this (device time per wall time) gets a note: the host's 1-2 ms
# between a frame and a command become that many times more of device time (docs/acquisition.md)
FAST_SIM_SPEED = 2.0


def voltage_span_V(run: Run, settle_s: float = 1.0) -> tuple[float, float]:
    """The smallest and largest |u| (V) the run's profile holds after its first ``settle_s`` seconds."""
    t = np.linspace(run.t0_s + min(settle_s, 0.5 * (run.end_s - run.t0_s)), run.end_s, 2001)
    u = np.abs(np.asarray(run.profile(t), dtype=float))
    return float(u.min()), float(u.max())


def coverage_notes(runs: Sequence[Run]) -> tuple[str, ...]:
    """Notes on what these runs cannot tell apart: fewer than three of them, or all at about one voltage."""
    notes = []
    if len(runs) < 3:
        notes.append(f"only {len(runs)} runs: each left-out run is predicted from {len(runs) - 1}, whose fit can "
                     "absorb in its own parameters a torque that is constant on one run (an imbalance, a tilted "
                     "guide, a saturating motor look alike there); three or more runs at different voltages, or "
                     "the run `rig design` proposes, tell more")
    spans = [voltage_span_V(r) for r in runs]
    lo, hi = min(s[0] for s in spans), max(s[1] for s in spans)
    if hi > 0 and hi - lo <= SAME_VOLTAGE_SHARE * hi:
        notes.append(f"every run holds |u| between {lo:.2f} and {hi:.2f} V: at one voltage a torque proportional "
                     "to u is that law times a constant, so u sin(theta) or u cos(theta) cannot be told from a "
                     "crank imbalance or a tilted guide, nor the motor's constants from a constant load; a run at "
                     "another voltage, a ramp or levels within a run (`rig design`) separate them")
    fast = [(r.source or f"run {i + 1}", v) for i, r in enumerate(runs)
            if (v := simulated_speed(r)) is not None and v > FAST_SIM_SPEED]
    if fast:
        which = ", ".join(f"{name} ({v:g} x)" for name, v in fast)
        notes.append(f"recorded on the simulated rig faster than real time: {which}; there the voltage reaches the "
                     "motor about 1-2 ms of host time times the speed after its recorded time, which a fit takes "
                     "for an armature lag: a motor-inductance found on these runs may be that (docs/acquisition.md)")
    return tuple(notes)


def simulated_speed(run: Run) -> float | None:
    """The simulated rig's speed (device time per wall time) a run was recorded at; None if not recorded so."""
    try:
        speed = tomllib.loads(run.recording.meta.config or "").get("run", {}).get("sim", {}).get("speed")
    except (tomllib.TOMLDecodeError, AttributeError):
        return None
    return float(speed) if isinstance(speed, (int, float)) else None
