"""The motor's input voltage u(t) in V: steps, ramps, sequences, any tabulated profile.

A profile is piecewise linear through knots ``(t_s[i], u_V[i])``, right-continuous,
``before_V`` before the first knot and held at the last value after the last knot.
Two knots at the same time make a jump, so a sequence of steps is exact. The
compiled right-hand side evaluates it with :func:`voltage_at`; the integrator
stops at each knot so that no step straddles a kink.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
from numba import njit

from model.errors import RigError
from model.files import read_toml

__all__ = ["VoltageProfile", "as_profile", "load_profile", "voltage_at", "segment"]


@dataclass(frozen=True)
class VoltageProfile:
    """u(t) in V through knots (t_s in s, u_V in V); see the module docstring."""

    t_s: tuple[float, ...]
    u_V: tuple[float, ...]
    before_V: float = 0.0

    def __post_init__(self):
        t = tuple(float(x) for x in self.t_s)
        u = tuple(float(x) for x in self.u_V)
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "u_V", u)
        object.__setattr__(self, "before_V", float(self.before_V))
        if len(t) == 0 or len(t) != len(u):
            raise RigError("a voltage profile needs as many times as voltages, at least one", field="t_s")
        if not all(math.isfinite(x) for x in t + u + (self.before_V,)):
            raise RigError("times and voltages must be finite numbers", field="u_V")
        if any(b < a for a, b in zip(t, t[1:])):
            raise RigError("knot times must not decrease", field="t_s")

    @classmethod
    def step(cls, u0_V: float, t0_s: float = 0.0) -> "VoltageProfile":
        """u = 0 before t0, u0 from t0 on (the paper's u(t) = u0 1(t))."""
        return cls((t0_s,), (u0_V,), 0.0)

    @classmethod
    def ramp(cls, u_start_V: float, u_end_V: float, t_start_s: float, t_end_s: float) -> "VoltageProfile":
        """A step to u_start at t_start, a linear ramp to u_end at t_end, then held."""
        if t_end_s <= t_start_s:
            raise RigError("a ramp must end after it starts", field="t_end_s")
        return cls((t_start_s, t_end_s), (u_start_V, u_end_V), 0.0)

    @classmethod
    def steps(cls, times_s: Sequence[float], volts_V: Sequence[float]) -> "VoltageProfile":
        """A sequence of steps: u = volts_V[i] from times_s[i] until times_s[i+1]."""
        if len(times_s) != len(volts_V) or not len(times_s):
            raise RigError("steps need as many times as voltages", field="times_s")
        t, u = [float(times_s[0])], [float(volts_V[0])]
        for ti, ui in zip(times_s[1:], volts_V[1:]):
            t += [float(ti), float(ti)]
            u += [u[-1], float(ui)]
        return cls(tuple(t), tuple(u), 0.0)

    @classmethod
    def from_callable(cls, f: Callable[[float], float], t_span: tuple[float, float], dt_s: float = 1e-3):
        """Tabulate any u(t) on a grid of dt_s (piecewise-linear between the samples)."""
        t = np.arange(t_span[0], t_span[1] + dt_s / 2, dt_s)
        return cls(tuple(t), tuple(float(f(x)) for x in t), float(f(t_span[0])))

    @classmethod
    def from_mapping(cls, data: Mapping, path: object = None) -> "VoltageProfile":
        """A profile from a TOML table: kind = "step" | "ramp" | "steps" | "table"."""
        kind = data.get("kind")
        try:
            if kind == "step":
                return cls.step(float(data["u0_V"]), float(data.get("t0_s", 0.0)))
            if kind == "ramp":
                return cls.ramp(float(data["u_start_V"]), float(data["u_end_V"]),
                                float(data["t_start_s"]), float(data["t_end_s"]))
            if kind == "steps":
                return cls.steps([float(x) for x in data["t_s"]], [float(x) for x in data["u_V"]])
            if kind == "table":
                return cls(tuple(data["t_s"]), tuple(data["u_V"]), float(data.get("before_V", 0.0)))
        except KeyError as exc:
            raise RigError(f"a '{kind}' profile needs this key", path=path, field=str(exc.args[0])) from None
        except (TypeError, ValueError) as exc:
            raise RigError(f"bad value in a '{kind}' profile ({exc})", path=path) from None
        except RigError as exc:
            raise RigError(exc.reason, path=path, field=exc.field) from None
        raise RigError("must be one of 'step', 'ramp', 'steps', 'table'", path=path, field="kind")

    def to_json(self) -> str:
        """The profile as JSON text (for a recording's metadata)."""
        return json.dumps({"kind": "table", "t_s": list(self.t_s), "u_V": list(self.u_V),
                           "before_V": self.before_V})

    @classmethod
    def from_json(cls, text: str) -> "VoltageProfile":
        return cls.from_mapping(json.loads(text))

    def __call__(self, t_s):
        """u in V at time(s) t_s."""
        t = np.asarray(t_s, dtype=float)
        out = np.empty(t.shape)
        kt, ku = self.arrays()
        flat = out.reshape(-1)
        for i, x in enumerate(t.reshape(-1)):
            flat[i] = voltage_at(float(x), kt, ku, self.before_V)
        return out if out.ndim else float(out)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The knots as float64 arrays, for the compiled code."""
        return np.array(self.t_s, dtype=np.float64), np.array(self.u_V, dtype=np.float64)

    @property
    def min_V(self) -> float:
        return min(self.u_V + (self.before_V,))

    @property
    def max_V(self) -> float:
        return max(self.u_V + (self.before_V,))

    def max_slew_V_per_s(self) -> float:
        """The steepest ramp in V/s (inf for a jump, counting the first step from before_V)."""
        slew = 0.0 if self.u_V[0] == self.before_V else math.inf
        for (t0, u0), (t1, u1) in zip(zip(self.t_s, self.u_V), zip(self.t_s[1:], self.u_V[1:])):
            if u1 != u0:
                slew = max(slew, math.inf if t1 == t0 else abs(u1 - u0) / (t1 - t0))
        return slew


def as_profile(u) -> VoltageProfile:
    """A VoltageProfile from a float (a step at t = 0, in V) or a profile."""
    if isinstance(u, VoltageProfile):
        return u
    if isinstance(u, (int, float, np.floating, np.integer)) and not isinstance(u, bool):
        return VoltageProfile.step(float(u))
    raise RigError(f"u must be a voltage in V or a VoltageProfile, got {type(u).__name__}", field="u")


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def voltage_at(t, knot_t, knot_u, before):
    """u(t) in V of a piecewise-linear, right-continuous profile (see the module docstring)."""
    n = knot_t.shape[0]
    if t >= knot_t[n - 1]:
        return knot_u[n - 1]
    if t < knot_t[0]:
        return before
    lo, hi = 0, n - 1  # invariant: knot_t[lo] <= t < knot_t[hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if knot_t[mid] <= t:
            lo = mid
        else:
            hi = mid
    return knot_u[lo] + (knot_u[hi] - knot_u[lo]) * (t - knot_t[lo]) / (knot_t[hi] - knot_t[lo])


@njit(cache=True, nogil=True, error_model="numpy")
def segment(t, knot_t, knot_u, before):
    """u(t) in V and its slope du/dt in V/s on the linear piece that starts at t."""
    n = knot_t.shape[0]
    if t >= knot_t[n - 1] or t < knot_t[0]:
        return voltage_at(t, knot_t, knot_u, before), 0.0
    lo = n - 2
    while knot_t[lo] > t:
        lo -= 1
    while lo + 1 < n - 1 and knot_t[lo + 1] <= t:
        lo += 1
    slope = (knot_u[lo + 1] - knot_u[lo]) / (knot_t[lo + 1] - knot_t[lo])
    return knot_u[lo] + slope * (t - knot_t[lo]), slope


def load_profile(path) -> VoltageProfile:
    """A voltage profile from a TOML file (``kind = "step" | "ramp" | "steps" | "table"``, see examples/profiles/)."""
    data = read_toml(path, "profile file")
    return VoltageProfile.from_mapping(data.get("profile", data), path=path)
