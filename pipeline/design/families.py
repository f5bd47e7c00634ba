"""The voltage profiles a person can run and read, as families with a few parameters each.

Each family maps a point of the unit cube [0, 1]^k to a profile within the
rig's limits (voltage range, slew rate) and the duration budget. Every
profile starts at 0 V and reaches its first level at the slew rate, as the
acquisition applies it (``rig.acquire`` slews every change), so that what is
predicted is what the rig will do. The voltages keep the sign of the runs
already recorded (the crank turns the same way) and their magnitude at least
``Limits.u_floor_V``, below which the crank may stall on its dry friction.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from model.errors import RigError
from model.voltage import VoltageProfile

__all__ = ["Limits", "Family", "FAMILIES", "family_by_name", "slew_limited", "COMMAND_JITTER_S"]


COMMAND_JITTER_S = 0.005
"""How much later than recorded a voltage command may reach the motor, s (each command's lateness between 0 and
this): the simulated rig's commands reached it 1-3 ms after their recorded times at real time and 2-8 ms at 2 x on a
busy machine (docs/acquisition.md); a rig on hardware adds its link and its supply."""


@dataclass(frozen=True)
class Limits:
    """What the rig allows a run: voltage range (V), slew rate (V/s), the duration budget (s); and how late its
    commands may reach the motor (s): a prediction ends where that would move it (``prediction.predict``)."""

    u_min_V: float = -12.0
    u_max_V: float = 12.0
    slew_V_per_s: float = 4.0
    duration_s: float = 60.0
    sign: float = -1.0          # the sign of the voltages (the runs' so far)
    u_floor_V: float = 3.0      # the smallest magnitude tried, V
    command_jitter_s: float = COMMAND_JITTER_S

    def __post_init__(self):
        if not self.u_min_V < self.u_max_V:
            raise RigError(f"u_min_V = {self.u_min_V:g} V is not below u_max_V = {self.u_max_V:g} V",
                           field="supply.u_min_V")
        if not (self.slew_V_per_s > 0 and self.duration_s > 0):
            raise RigError("the slew rate and the duration must be > 0", field="--duration")
        if not self.command_jitter_s >= 0:
            raise RigError(f"must be >= 0 s, got {self.command_jitter_s!r}", field="--late-ms")
        if self.sign not in (-1.0, 1.0):
            raise RigError(f"must be -1 or +1, got {self.sign!r}", field="sign")
        if not self.u_floor_V < self.u_top_V:
            raise RigError(f"the limits leave no voltage of at least {self.u_floor_V:g} V in magnitude with "
                           f"sign {self.sign:+g}", field="supply.u_min_V" if self.sign < 0 else "supply.u_max_V")

    @property
    def u_top_V(self) -> float:
        """The largest magnitude allowed in the runs' direction, V."""
        return -self.u_min_V if self.sign < 0 else self.u_max_V

    def volts(self, z: float) -> float:
        """The voltage (V) at z in [0, 1]: u_floor_V .. u_top_V in magnitude, with the runs' sign."""
        z = min(max(float(z), 0.0), 1.0)
        return self.sign * (self.u_floor_V + z * (self.u_top_V - self.u_floor_V))


def slew_limited(t_s: Sequence[float], u_V: Sequence[float], slew_V_per_s: float) -> VoltageProfile:
    """The profile through knots (t, u) from 0 V, each change at most slew_V_per_s (V/s).

    A jump becomes a ramp at the slew rate; a segment steeper than it is
    stretched, and everything after it moves later by as much. Voltages are
    rounded to 1 mV toward 0 V (the supply is sent mV; toward zero keeps the
    limits): a change of 1e-12 V would be a ramp too short for its slope to be
    computed in floating point.
    """
    out_t, out_u = [0.0], [0.0]
    shift = 0.0
    for t, u in zip(t_s, u_V):
        t, u = float(t) + shift, math.trunc(round(float(u) * 1e3, 6)) / 1e3
        earliest = out_t[-1] + abs(float(u) - out_u[-1]) / slew_V_per_s
        if t < earliest:
            shift += earliest - t
            t = earliest
        if t == out_t[-1] and u == out_u[-1]:
            continue
        out_t.append(t)
        out_u.append(u)
    return VoltageProfile(tuple(out_t), tuple(out_u), 0.0)


@dataclass(frozen=True)
class Family:
    """A family of profiles: ``build(z, limits)`` for z in [0, 1]^dim, and words for a point."""

    name: str
    dim: int
    build: Callable[[np.ndarray, Limits], VoltageProfile]
    describe: Callable[[np.ndarray, Limits], str]
    starts: tuple[tuple[float, ...], ...]   # where the search starts (unit cube)


def _step(z, lim):
    return slew_limited([0.0], [lim.volts(z[0])], lim.slew_V_per_s)


def _two_levels(z, lim):
    t_switch = (0.3 + 0.4 * z[2]) * lim.duration_s
    u1, u2 = lim.volts(z[0]), lim.volts(z[1])
    return slew_limited([0.0, t_switch, t_switch], [u1, u1, u2], lim.slew_V_per_s)


def _ramp(z, lim):
    u1, u2 = lim.volts(z[0]), lim.volts(z[1])
    ramp_s = max(abs(u2 - u1) / lim.slew_V_per_s, 0.5 * lim.duration_s)  # a ramp to read: half the run at least
    return slew_limited([0.0, 0.25 * lim.duration_s, 0.25 * lim.duration_s + ramp_s], [u1, u1, u2],
                        lim.slew_V_per_s)


def _levels(z, lim):
    n = len(z)
    t, u = [], []
    for k in range(n):
        t += [k * lim.duration_s / n, (k + 1) * lim.duration_s / n]
        u += [lim.volts(z[k])] * 2
    return slew_limited(t[:-1], u[:-1], lim.slew_V_per_s)


def _sine(z, lim):
    """u_mean + A sin(2 pi f t) from 5 s on (after the start-up), A within the limits and the slew rate."""
    mean = lim.volts(0.15 + 0.7 * z[0])
    f_hz = 0.05 * 20.0 ** z[2]                          # 0.05 .. 1 Hz, log-uniform
    room = min(abs(mean) - lim.u_floor_V, lim.u_top_V - abs(mean))
    amp = min(z[1] * room, lim.slew_V_per_s / (2 * math.pi * f_hz))
    t = np.arange(5.0, lim.duration_s, 1.0 / (16.0 * f_hz))    # 16 knots a period: the integrator stops at each
    u = mean + amp * np.sin(2 * math.pi * f_hz * (t - 5.0))
    return slew_limited(np.r_[0.0, t], np.r_[mean, u], lim.slew_V_per_s)


def _v(lim, z):
    return f"{lim.volts(z):.2f} V"


FAMILIES: tuple[Family, ...] = (
    Family("step", 1, _step, lambda z, lim: f"a step to {_v(lim, z[0])}", ((0.2,), (0.5,), (0.8,))),
    Family("two-levels", 3, _two_levels,
           lambda z, lim: f"{_v(lim, z[0])}, then {_v(lim, z[1])} from t = {(0.3 + 0.4 * z[2]) * lim.duration_s:.1f} s",
           ((0.9, 0.2, 0.5), (0.2, 0.9, 0.5), (0.6, 0.1, 0.3))),
    Family("ramp", 2, _ramp, lambda z, lim: f"{_v(lim, z[0])}, then a ramp to {_v(lim, z[1])}",
           ((0.1, 0.9), (0.9, 0.1))),
    Family("levels", 4, _levels, lambda z, lim: "levels " + ", ".join(_v(lim, x) for x in z) + " (equal times)",
           ((0.9, 0.5, 0.1, 0.7), (0.1, 0.5, 0.9, 0.3))),
    Family("sine", 3, _sine,
           lambda z, lim: (f"{_v(lim, 0.15 + 0.7 * z[0])} modulated by up to {z[1]:.0%} of the room at "
                           f"{0.05 * 20.0 ** z[2]:.3g} Hz"),
           ((0.5, 0.8, 0.3), (0.5, 0.8, 0.7))),
)


def family_by_name(name: str) -> Family:
    """The family called ``name`` (RigError naming the known ones)."""
    for fam in FAMILIES:
        if fam.name == name:
            return fam
    raise RigError(f"unknown profile family {name!r} (known: {', '.join(f.name for f in FAMILIES)})",
                   field="--families")
