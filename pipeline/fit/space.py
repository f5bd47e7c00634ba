"""The parameter space of a fit: parameter names, the scaled vector x the optimisers move, and back.

A fitted quantity is named either by a symbol of the paper (``K_M``, see
``model.params.SYMBOLS``) or by an effect's parameter,
``effects.<effect>.<key>`` (``effects.air-drag.c_a``, see
``model.effects.CATALOGUE``). :func:`param_value` and :func:`with_values` read
and set a parameter set by such names.

Each fitted parameter has bounds (in its own SI unit) and a scale
(:class:`ParamSpec`): the optimisers (Nelder-Mead with bootstrap restarting,
the trust-region least squares) work in the scaled vector x, which is 0 at
the start and where a unit step is a relative change. :class:`ParameterSpace`
is one fit's space: the start parameter set, the names and their specs, and
every conversion between x and parameters -- values, whole parameter sets,
bounds and standard errors -- in one place (as lmfit's Minimizer owns its
parameter transform).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from model.effects import effect_by_name
from model.errors import RigError
from model.params import NAMES, SYMBOLS, Params

__all__ = ["EFFECT_PREFIX", "split_name", "param_unit", "param_value", "with_values", "ParamSpec", "to_scaled",
           "from_scaled", "scaled_bounds", "ParameterSpace"]

EFFECT_PREFIX = "effects."


# ---------------------------------------------------------------------------
# parameter names


def split_name(name: str) -> tuple[str | None, str]:
    """(effect, key) of ``effects.<effect>.<key>``, or (None, symbol) for a symbol of the paper.

    Raises RigError for a name that is neither.
    """
    if name.startswith(EFFECT_PREFIX):
        rest = name[len(EFFECT_PREFIX):]
        effect, dot, key = rest.rpartition(".")
        if not dot or not effect:
            raise RigError("an effect's parameter is named effects.<effect>.<key>", field=name)
        eff = effect_by_name(effect)
        try:
            eff.param(key)
        except KeyError:
            raise RigError(f"unknown parameter of {effect} (known: {', '.join(p.key for p in eff.params)})",
                           field=name) from None
        return effect, key
    if name not in SYMBOLS:
        raise RigError(f"unknown parameter (known: {', '.join(NAMES)}, or effects.<effect>.<key>)", field=name)
    return None, name


def param_unit(name: str) -> str:
    """The SI unit of a named parameter."""
    effect, key = split_name(name)
    return SYMBOLS[key].unit if effect is None else effect_by_name(effect).param(key).unit


def param_value(params: Params, name: str) -> float:
    """The value of a named parameter; an effect that is off gives its neutral value."""
    effect, key = split_name(name)
    if effect is None:
        return float(getattr(params, key))
    if effect not in params.effects:
        return float(effect_by_name(effect).param(key).neutral)
    return float(params.effects[effect][key])


def with_values(params: Params, names: Sequence[str], values: Sequence[float]) -> Params:
    """A copy of ``params`` with the named parameters set (SI units).

    Setting an effect's parameter switches that effect on, its other
    parameters keeping their values (or the catalogue defaults if it was off).
    The result is validated like any parameter set (RigError if the model
    refuses it).
    """
    base: dict[str, float] = {}
    effects: dict[str, dict[str, float]] = {}
    for name, value in zip(names, values, strict=True):
        effect, key = split_name(name)
        if effect is None:
            base[key] = float(value)
        else:
            effects.setdefault(effect, {})[key] = float(value)
    out = params.replace(**base) if base else params
    for effect, vals in effects.items():
        out = out.with_effect(effect, **vals)
    return out


# ---------------------------------------------------------------------------
# the scaled space


@dataclass(frozen=True)
class ParamSpec:
    """One fitted parameter: its start, bounds (in its own SI unit) and how it is scaled.

    - ``scale="log"`` (positive parameters): x = ln(p / initial), so a step of
      0.05 in x is a 5 % change, whatever the parameter's magnitude;
    - ``scale="linear"``: x = (p - initial) / typical, ``typical`` defaulting
      to |initial|, so x is again a relative change.
    Either way x = 0 at the initial value. A log-scaled parameter's lower
    bound defaults to 0 (no bound in x). Bounds are kept by clipping in x
    (scipy's bounded Nelder-Mead), not by a transform: the landscape inside
    the box is left as it is and a parameter can sit exactly on its bound.
    """

    name: str
    initial: float
    lower: float = -math.inf
    upper: float = math.inf
    scale: str = "log"
    typical: float | None = None

    def __post_init__(self):
        def bad(reason):
            raise RigError(reason, field=self.name or "name")

        if not self.name:
            bad("a fitted parameter needs a name")
        if self.scale == "log" and self.lower == -math.inf:
            object.__setattr__(self, "lower", 0.0)  # a log-scaled parameter is positive anyway
        if not math.isfinite(self.initial):
            bad(f"initial value must be finite, got {self.initial}")
        if self.scale == "log":
            if not self.initial > 0.0 or self.lower < 0.0:
                bad(f"a log-scaled parameter must be positive (initial {self.initial}, "
                    f"lower bound {self.lower}); use scale = \"linear\" for one that is not")
            if self.typical is not None:
                bad("'typical' applies to linear scaling only")
        elif self.scale == "linear":
            typical = abs(self.initial) if self.typical is None else self.typical
            if not (typical > 0.0 and math.isfinite(typical)):
                bad("a linear parameter starting at 0 needs a positive 'typical' size")
        else:
            bad(f"scale must be \"log\" or \"linear\", got {self.scale!r}")
        if not self.lower < self.upper:
            bad(f"lower bound {self.lower} must be below upper bound {self.upper} "
                "(hold the parameter instead of fitting it)")
        if not self.lower <= self.initial <= self.upper:
            bad(f"initial value {self.initial} is outside its bounds [{self.lower}, {self.upper}]")

    @property
    def unit_step(self) -> float:
        """The size in p of a unit step in x (linear scale only)."""
        return abs(self.initial) if self.typical is None else float(self.typical)


def to_scaled(specs: Sequence[ParamSpec], values) -> np.ndarray:
    """Parameter values (SI) to the scaled vector x."""
    values = np.asarray(values, dtype=float)
    if values.shape != (len(specs),):
        raise ValueError(f"expected {len(specs)} values, got shape {values.shape}")
    out = np.empty(len(specs))
    for i, (spec, v) in enumerate(zip(specs, values)):
        if spec.scale == "log":
            if not v > 0.0:
                raise ValueError(f"{spec.name}: log-scaled value must be positive, got {v}")
            out[i] = math.log(v / spec.initial)
        else:
            out[i] = (v - spec.initial) / spec.unit_step
    return out


def from_scaled(specs: Sequence[ParamSpec], x) -> np.ndarray:
    """The scaled vector x back to parameter values (SI), clipped to the bounds against round-off."""
    x = np.asarray(x, dtype=float)
    if x.shape != (len(specs),):
        raise ValueError(f"expected {len(specs)} scaled values, got shape {x.shape}")
    out = np.empty(len(specs))
    for i, (spec, xi) in enumerate(zip(specs, x)):
        v = spec.initial * math.exp(xi) if spec.scale == "log" else spec.initial + xi * spec.unit_step
        out[i] = min(max(v, spec.lower), spec.upper)
    return out


def scaled_bounds(specs: Sequence[ParamSpec]) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) bounds in x; infinite where the parameter is unbounded."""
    lo = np.empty(len(specs))
    hi = np.empty(len(specs))
    for i, spec in enumerate(specs):
        if spec.scale == "log":
            lo[i] = math.log(spec.lower / spec.initial) if spec.lower > 0.0 else -math.inf
            hi[i] = math.log(spec.upper / spec.initial) if math.isfinite(spec.upper) else math.inf
        else:
            lo[i] = (spec.lower - spec.initial) / spec.unit_step
            hi[i] = (spec.upper - spec.initial) / spec.unit_step
    return lo, hi


# ---------------------------------------------------------------------------
# one fit's space


@dataclass(frozen=True, eq=False)
class ParameterSpace:
    """The scaled space of one fit: ``names`` fitted around the start ``init``, each scaled by its spec.

    x = 0 is ``init``; every parameter not named keeps its value in ``init``.
    """

    init: Params
    names: tuple[str, ...]
    specs: tuple[ParamSpec, ...]

    @property
    def x0(self) -> np.ndarray:
        """The scaled start vector (0: the start parameter set)."""
        return np.zeros(len(self.specs))

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) in x."""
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

    def standard_errors(self, x, cov) -> tuple[np.ndarray, np.ndarray]:
        """(standard error of each x, of each parameter in SI) from the covariance of x at the point x.

        A unit of x is a relative change of a log-scaled parameter and a
        ``unit_step`` of a linear one; a variance that is not finite gives an
        infinite standard error.
        """
        d = np.diag(np.asarray(cov, dtype=float))
        se_x = np.sqrt(np.where(np.isfinite(d), np.maximum(d, 0.0), np.inf))
        values = self.values_at(x)
        se = np.array([v * s if spec.scale == "log" else spec.unit_step * s
                       for v, s, spec in zip(values, se_x, self.specs)])
        return se_x, se
