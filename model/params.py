"""The parameter set of the paper's model, with units, validation and TOML in and out.

A :class:`Params` holds every symbol of the paper (Sect. 2-3) in SI units and,
optionally, the physical effects the paper leaves out (``model.effects``),
each switched on with its own parameters. Files look like::

    m_b = 0.057        # kg  mass of the connecting rod (link 2)
    ...
    [effects.air-drag]
    c_a = 2.0e-5       # N m s^2  aerodynamic drag coefficient of the pendulum

Every value carries its unit in the comment that :func:`save_params` writes.
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

from model.effects import effect_by_name, validate_effects
from model.errors import RigError
from model.files import read_toml, write_text

__all__ = ["Symbol", "SYMBOLS", "NAMES", "PAPER_VALUES", "Params", "validate", "paper_params",
           "params_from_mapping", "load_params", "params_to_toml", "save_params"]


@dataclass(frozen=True)
class Symbol:
    """One parameter of the paper's model: its unit, its meaning and its sign rule."""

    unit: str
    doc: str
    rule: str  # "positive", "nonnegative"


# The paper's symbols in the order of Sect. 2.2-3. The rule is what
# validation enforces: masses and lengths must be positive; resistances may be
# switched off (0) but never negative, since a negative damping pumps energy in.
SYMBOLS: dict[str, Symbol] = {
    "m_b": Symbol("kg", "mass of the connecting rod (link 2)", "positive"),
    "m_s": Symbol("kg", "mass of the slider (link 3)", "positive"),
    "m": Symbol("kg", "mass of the pendulum (link 4)", "positive"),
    "a": Symbol("m", "crank radius OA", "positive"),
    "b": Symbol("m", "connecting-rod length AB1", "positive"),
    "b1": Symbol("m", "distance AC2 from the crank pin to the rod's centre of mass", "positive"),
    "I_O": Symbol("kg m^2", "moment of inertia of the disk and everything reduced to theta, about O", "positive"),
    "I_b": Symbol("kg m^2", "moment of inertia of the connecting rod about its centre of mass C2", "nonnegative"),
    "I": Symbol("kg m^2", "moment of inertia of the pendulum about its centre of mass C4", "nonnegative"),
    "r": Symbol("m", "distance B2C4 from the pendulum pivot to its centre of mass", "positive"),
    "K_M": Symbol("N m/V", "motor torque constant reduced to the disk, K_T i_g / R", "positive"),
    "C_O": Symbol("N m s/rad", "back-EMF plus viscous damping at O, K_E K_T i_g^2 / R + c_O", "nonnegative"),
    "M_O": Symbol("N m", "dry-friction torque at joint O", "nonnegative"),
    "eps_O": Symbol("s/rad", "smoothing of the dry friction at O (arctan slope)", "positive"),
    "c_s": Symbol("N s/m", "viscous damping of the slider on its guide", "nonnegative"),
    "T_S": Symbol("N", "dry-friction force of the slider on its guide", "nonnegative"),
    "c_B": Symbol("N m s/rad", "viscous damping in the pendulum pivot B2", "nonnegative"),
    "M_B": Symbol("N m", "dry-friction torque in the pendulum pivot B2", "nonnegative"),
    "eps_s": Symbol("s/m", "smoothing of the slider's dry friction (arctan slope)", "positive"),
    "eps_B": Symbol("s/rad", "smoothing of the pivot's dry friction (arctan slope)", "positive"),
    "g": Symbol("m/s^2", "gravitational acceleration", "positive"),
}

NAMES: tuple[str, ...] = tuple(SYMBOLS)

# Sect. 3 of the paper: measured values (m_b, m_s, m, a, b), assumed ones
# (eps_O, g) and the identified ones. The paper prints c_s in "N s"; a viscous
# force per slider speed is N s/m (docs/model.md).
PAPER_VALUES: dict[str, float] = {
    "m_b": 0.057,
    "m_s": 0.777,
    "m": 0.226,
    "a": 0.080,
    "b": 0.300,
    "b1": 8.801e-2,
    "I_O": 5.252e-3,
    "I_b": 2.373e-6,
    "I": 1.426e-3,
    "r": 5.417e-2,
    "K_M": 3.066e-2,
    "C_O": 3.003e-2,
    "M_O": 1.937e-2,
    "eps_O": 1.0e3,
    "c_s": 2.171e-1,
    "T_S": 6.583e-1,
    "c_B": 2.486e-4,
    "M_B": 2.162e-3,
    "eps_s": 27.68,
    "eps_B": 3.193,
    "g": 9.81,
}


def _frozen(effects: Mapping[str, Mapping[str, float]]) -> Mapping[str, Mapping[str, float]]:
    return MappingProxyType({k: MappingProxyType(dict(v)) for k, v in effects.items()})


@dataclass(frozen=True)
class Params:
    """The model's parameters in SI units (see :data:`SYMBOLS` for each unit).

    ``effects`` maps an effect name of ``model.effects.CATALOGUE`` to its
    parameters; an effect that is absent is switched off.
    """

    m_b: float
    m_s: float
    m: float
    a: float
    b: float
    b1: float
    I_O: float
    I_b: float
    I: float
    r: float
    K_M: float
    C_O: float
    M_O: float
    eps_O: float
    c_s: float
    T_S: float
    c_B: float
    M_B: float
    eps_s: float
    eps_B: float
    g: float
    effects: Mapping[str, Mapping[str, float]] = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "effects", _frozen(self.effects))
        validate(self)

    def __reduce__(self):
        # the read-only views of ``effects`` do not pickle; plain dicts do, and __post_init__ freezes them again
        return (_rebuild, (self.values(), {k: dict(v) for k, v in self.effects.items()}))

    def replace(self, **changes) -> "Params":
        """A copy with some values changed: ``p.replace(K_M=0.03)``; effects by name too."""
        effects = {k: dict(v) for k, v in self.effects.items()}
        base = {}
        for key, value in changes.items():
            if key == "effects":
                effects = {k: dict(v) for k, v in value.items()}
            elif key in SYMBOLS:
                base[key] = value
            else:
                raise RigError(f"unknown parameter (known: {', '.join(NAMES)})", field=key)
        return dataclasses.replace(self, **base, effects=effects)

    def with_effect(self, name: str, **values: float) -> "Params":
        """A copy with effect ``name`` switched on (catalogue defaults for values not given)."""
        effect = effect_by_name(name)
        merged = {p.key: p.default for p in effect.params}
        merged.update(self.effects.get(name, {}))
        merged.update(values)
        effects = {k: dict(v) for k, v in self.effects.items()}
        effects[name] = merged
        return self.replace(effects=effects)

    def without_effects(self) -> "Params":
        """The paper's model: the same values with every extension switched off."""
        return self.replace(effects={})

    def values(self) -> dict[str, float]:
        """The paper's symbols as a plain dict (effects not included)."""
        return {name: getattr(self, name) for name in NAMES}


def _rebuild(values: dict, effects: dict) -> Params:
    return Params(**values, effects=effects)


def validate(p: Params, path: object = None) -> None:
    """Refuse values the model cannot take; the error names the key."""
    for name, sym in SYMBOLS.items():
        value = getattr(p, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise RigError(f"must be a number in {sym.unit}, got {value!r}", path=path, field=name)
        if not math.isfinite(value):
            raise RigError(f"must be finite, got {value!r}", path=path, field=name)
        if sym.rule == "positive" and value <= 0:
            raise RigError(f"must be positive ({sym.doc}), got {value!r} {sym.unit}", path=path, field=name)
        if sym.rule == "nonnegative" and value < 0:
            raise RigError(f"must not be negative ({sym.doc}), got {value!r} {sym.unit}", path=path, field=name)
    if p.a >= p.b:
        raise RigError(
            f"the crank radius a = {p.a} m must be shorter than the rod b = {p.b} m, "
            "or the slider-crank locks", path=path, field="a")
    if p.b1 > p.b:
        raise RigError(f"the rod's centre of mass b1 = {p.b1} m lies beyond its length b = {p.b} m",
                       path=path, field="b1")
    validate_effects(p.effects, path=path)


def paper_params() -> Params:
    """The paper's parameter set (Sect. 3), every extension off."""
    return Params(**PAPER_VALUES)


def params_from_mapping(data: Mapping, path: object = None) -> Params:
    """Build a Params from a parsed TOML mapping; unknown and missing keys are refused."""
    data = dict(data)
    effects = data.pop("effects", {})
    unknown = sorted(set(data) - set(NAMES))
    if unknown:
        raise RigError(f"unknown parameter (known: {', '.join(NAMES)}, and [effects.*] tables)",
                       path=path, field=unknown[0])
    missing = [n for n in NAMES if n not in data]
    if missing:
        raise RigError("missing parameter", path=path, field=missing[0])
    if not isinstance(effects, Mapping):
        raise RigError("must be a table of [effects.NAME] tables", path=path, field="effects")
    for name, values in effects.items():
        if not isinstance(values, Mapping):
            raise RigError("must be a table of the effect's parameters", path=path, field=f"effects.{name}")
    values = {}
    for n in NAMES:
        v = data[n]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise RigError(f"must be a number in {SYMBOLS[n].unit}, got {v!r}", path=path, field=n)
        values[n] = float(v)
    try:
        return Params(**values, effects={k: {kk: vv for kk, vv in v.items()} for k, v in effects.items()})
    except RigError as exc:
        if exc.path is None and path is not None:
            raise RigError(exc.reason, path=path, field=exc.field) from None
        raise


def load_params(path: str | os.PathLike) -> Params:
    """Read a parameter set from TOML; errors name the file and the key."""
    return params_from_mapping(read_toml(path, "parameter file"), path=path)


def _fmt(value: float) -> str:
    return repr(float(value))


def params_to_toml(p: Params, header: str = "") -> str:
    """The TOML text of a parameter set, with the unit and meaning of every value."""
    lines = []
    for line in header.splitlines():
        lines.append(f"# {line}".rstrip())
    if header:
        lines.append("")
    width = max(len(n) for n in NAMES)
    for name, sym in SYMBOLS.items():
        lines.append(f"{name.ljust(width)} = {_fmt(getattr(p, name)):<12} # {sym.unit}  {sym.doc}")
    for name, values in p.effects.items():
        effect = effect_by_name(name)
        lines.append("")
        lines.append(f"[effects.{name}]")
        lines.append(f"# {effect.summary}")
        for prm in effect.params:
            lines.append(f"{prm.key} = {_fmt(values[prm.key]):<12} # {prm.unit}  {prm.doc}")
    return "\n".join(lines) + "\n"


def save_params(p: Params, path: str | os.PathLike, header: str = "", *, force: bool = True) -> Path:
    """Write a parameter set as TOML, atomically; an existing file only if ``force``."""
    return write_text(path, params_to_toml(p, header), force)
