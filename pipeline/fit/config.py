"""What an identification fits and how: the fit config (``pipeline/fit/fit.toml``).

Fitted quantities are named as in :mod:`pipeline.fit.space` (a symbol of the
paper or ``effects.<effect>.<key>``), so a fit of the paper's model and a
refit with a candidate effect switched on (the model diagnosis) are the same
code: :meth:`FitConfig.with_effect` adds an effect's parameters with the
catalogue's bounds and scale.

Each fitted parameter has bounds (in its own SI unit) and a scale: ``log`` for
positive quantities (the fit moves ln(p / p_init), a relative change),
``linear`` for signed ones (it moves (p - p_init) / typical). The scaled space
itself is :class:`pipeline.fit.space.ParameterSpace` (:meth:`FitConfig.space`).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from importlib.resources import files
from pathlib import Path
from typing import Mapping, Sequence

from model.effects import effect_by_name
from model.errors import RigError
from model.files import FINITE, NON_NEGATIVE, POSITIVE, REQUIRED, Table, read_toml
from model.params import NAMES, SYMBOLS, Params
from pipeline.fit.bootstrap_restart import RestartSettings
from pipeline.fit.space import EFFECT_PREFIX, ParameterSpace, ParamSpec, param_value, split_name
PAPER_HELD = ("m_b", "m_s", "m", "a", "b", "eps_O", "g")
"""Symbols the paper measured or assumed and held during its fit (Sect. 3); T_f is held too (an objective setting)."""

PAPER_FIT_CONFIG = Path(str(files("pipeline.fit").joinpath("fit.toml")))
"""The paper's fit config, shipped as package data beside this module (pyproject.toml, package-data)."""


# ---------------------------------------------------------------------------
# the config


@dataclass(frozen=True)
class FittedParam:
    """One fitted parameter: bounds in its SI unit and its scale in the fit.

    ``typical`` (linear scale only) is the size of a unit step in the scaled
    space; default |initial value|, or for an effect whose start is 0 a
    twentieth of its bound range.
    """

    name: str
    lower: float
    upper: float
    scale: str = "log"
    typical: float | None = None

    def spec(self, initial: float) -> ParamSpec:
        """The scaled-space description, starting at ``initial`` (SI)."""
        typical = self.typical
        if self.scale == "linear" and typical is None and initial == 0.0:
            typical = (self.upper - self.lower) / 20.0
        try:
            return ParamSpec(self.name, float(initial), self.lower, self.upper, self.scale, typical)
        except RigError as exc:
            raise RigError(exc.reason, field=self.name) from None


@dataclass(frozen=True)
class Stage:
    """One stage of the fit: the runs cut to their first ``duration_s`` seconds (None: whole runs)."""

    name: str
    duration_s: float | None
    restart: RestartSettings


@dataclass(frozen=True)
class FitConfig:
    """Everything an identification needs besides the recordings and the start values."""

    fitted: tuple[FittedParam, ...]
    held: tuple[str, ...]            # symbols of the paper kept at their start values
    stages: tuple[Stage, ...]
    w_phi: float = 1.0               # rad^-2, weight of the phi residual in Eq. 8
    w_omega: float = 1.0             # s^2 rad^-2, weight of the omega_f residual
    T_f_s: float = 0.1               # s, time constant of G_f (held)
    step_rad: float = 0.01           # rad, spacing of the angle grid
    rtol: float = 1e-8               # integrator tolerances during the fit
    atol: float = 1e-8
    margin: float = 0.2              # a simulation lagging the recording may run this fraction longer
    max_steps_per_s: float = 5000.0  # integrator steps per simulated second before a run counts as failed
    sens_rtol: float = 1e-10         # integrator tolerances of the sensitivity analysis
    sens_step: float = 1e-3          # finite-difference step in the scaled space
    rse_limit: float = 0.1           # a parameter is "not determined" if its 95 % interval exceeds +-this, relative
    polish_evaluations: int = 100    # trial points of the least-squares polish after the last stage (0: off)
    source: str = field(default="", compare=False)  # the file it came from, for messages

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.fitted)

    def with_effect(self, effect: str, keys: Sequence[str] | None = None) -> "FitConfig":
        """The same fit with the parameters of ``effect`` fitted too (catalogue bounds and scale): all of
        them, or those in ``keys``."""
        eff = effect_by_name(effect)
        extra = tuple(FittedParam(f"{EFFECT_PREFIX}{effect}.{p.key}", p.lower, p.upper, p.scale)
                      for p in eff.params if f"{EFFECT_PREFIX}{effect}.{p.key}" not in self.names
                      and (keys is None or p.key in keys))
        return replace(self, fitted=self.fitted + extra)

    def without_effect(self, effect: str) -> "FitConfig":
        """The same fit with the parameters of ``effect`` no longer fitted."""
        prefix = f"{EFFECT_PREFIX}{effect}."
        return replace(self, fitted=tuple(p for p in self.fitted if not p.name.startswith(prefix)))

    def with_restart(self, **changes) -> "FitConfig":
        """The same fit with the restart settings of every stage changed (n_rounds=, seed=, ...)."""
        return replace(self, stages=tuple(replace(s, restart=replace(s.restart, **changes)) for s in self.stages))

    def start(self, init: Params) -> Params:
        """``init`` with every effect that has a fitted parameter switched on (catalogue defaults if it was off)."""
        out = init
        for p in self.fitted:
            effect, _ = split_name(p.name)
            if effect is not None and effect not in out.effects:
                out = out.with_effect(effect)
        return out

    def specs(self, init: Params) -> list[ParamSpec]:
        """The scaled space around the start values in ``init``."""
        out = []
        for p in self.fitted:
            try:
                out.append(p.spec(param_value(init, p.name)))
            except RigError as exc:
                raise RigError(f"{exc.reason} (start value from the initial parameter set)",
                               path=self.source or None, field=f"fitted.{p.name}") from None
        return out

    def space(self, init: Params) -> ParameterSpace:
        """The scaled space of this fit around ``init`` (with the fitted effects switched on, :meth:`start`)."""
        init = self.start(init)
        return ParameterSpace(init, self.names, tuple(self.specs(init)))


# ---------------------------------------------------------------------------
# reading TOML


def paper_fit_config() -> FitConfig:
    """The paper's choice (``pipeline/fit/fit.toml``): 14 fitted, 7 held, two stages, 800/200 iterations, K = 20."""
    return load_fit_config(PAPER_FIT_CONFIG)


def load_fit_config(path) -> FitConfig:
    """Read a fit config; every error names the file and the key."""
    return fit_config_from_mapping(read_toml(path, "fit config"), path)


_ROOT_TABLES = ("params", "objective", "simulation", "restart", "stage", "sensitivity", "polish")
_BOUND_KEYS = ("lower", "upper", "scale", "typical")
_RESTART_KEYS = ("n_rounds", "maxiter_full", "maxiter_boot", "seed", "simplex_step", "xatol", "fatol")
_STAGE_KEYS = ("name", "duration_s", "n_rounds", "maxiter_full", "maxiter_boot", "seed")
_SCALE = (lambda v: v in ("log", "linear"), 'must be "log" or "linear"')


def fit_config_from_mapping(data: Mapping, path=None) -> FitConfig:
    """A FitConfig from a parsed TOML mapping (see pipeline/fit/fit.toml for the layout)."""
    root = Table(dict(data), path=path).only(_ROOT_TABLES, what="table")
    params = root.table("params", ("held", "fitted"))
    held = params.get("held", list, [])
    for h in held:
        if not isinstance(h, str):
            raise params.error("held", f"must be a list of parameter names, got {h!r}")
        if h not in SYMBOLS:
            raise params.error("held", f"{h!r} is not a symbol of the paper (known: {', '.join(NAMES)})")
    fitted = [_fitted_param(*entry) for entry in _fitted_specs(params.table("fitted"))]
    names = [f.name for f in fitted]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise params.error("fitted", f"fitted twice: {', '.join(dup)}")
    both = sorted(set(names) & set(held))
    if both:
        raise params.error("held", f"{both[0]} is both fitted and held")
    missing = [n for n in NAMES if n not in names and n not in held]
    if missing:
        raise root.error("params", f"{missing[0]} is neither fitted nor held: list every symbol of the paper in "
                                   "one of params.held or params.fitted")
    if not fitted:
        raise params.error("fitted", "nothing to fit")

    obj = root.table("objective", ("w_phi", "w_omega", "T_f_s", "step_rad"), required=False)
    sim = root.table("simulation", ("rtol", "atol", "margin", "max_steps_per_s"), required=False)
    sens = root.table("sensitivity", ("rtol", "step", "rse_limit"), required=False)
    pol = root.table("polish", ("max_evaluations",), required=False)
    base_restart = _restart(root.table("restart", _RESTART_KEYS, required=False), RestartSettings())
    stage_tables = root.tables("stage", _STAGE_KEYS, required=False) or [Table({"name": "whole run"}, "stage[0]", path)]
    stages = [Stage(t.get("name", str, f"stage {i + 1}"), t.get("duration_s", float, None, check=POSITIVE),
                    _restart(t, base_restart)) for i, t in enumerate(stage_tables)]
    for a, b in zip(stages, stages[1:]):
        if a.duration_s is None:
            raise root.error("stage", f"stage {a.name!r} already uses the whole runs; it must be the last")
        if b.duration_s is not None and b.duration_s < a.duration_s:
            raise root.error("stage", "stages must not get shorter")

    return FitConfig(
        fitted=tuple(fitted), held=tuple(held), stages=tuple(stages),
        w_phi=obj.get("w_phi", float, 1.0, check=POSITIVE), w_omega=obj.get("w_omega", float, 1.0, check=POSITIVE),
        T_f_s=obj.get("T_f_s", float, 0.1, check=POSITIVE), step_rad=obj.get("step_rad", float, 0.01, check=POSITIVE),
        rtol=sim.get("rtol", float, 1e-8, check=POSITIVE), atol=sim.get("atol", float, 1e-8, check=POSITIVE),
        margin=sim.get("margin", float, 0.2, check=NON_NEGATIVE),
        max_steps_per_s=sim.get("max_steps_per_s", float, 5000.0, check=POSITIVE),
        sens_rtol=sens.get("rtol", float, 1e-10, check=POSITIVE),
        sens_step=sens.get("step", float, 1e-3, check=POSITIVE),
        rse_limit=sens.get("rse_limit", float, 0.1, check=POSITIVE),
        polish_evaluations=pol.get("max_evaluations", int, 100, check=NON_NEGATIVE),
        source="" if path is None else str(path))


def _fitted_specs(fitted: Table) -> list[tuple[str, Table, str]]:
    """(name, table, key) of each entry of ``[params.fitted]``: its spec is ``table``'s ``key``.

    ``[params.fitted.effects.air-drag]`` ``c_a = ...`` and a quoted ``"effects.air-drag.c_a" = ...``
    both name the effect parameter ``effects.air-drag.c_a`` (and both have that dotted field).
    """
    out = []
    for key in fitted.keys():
        if key == "effects" and isinstance(fitted.data[key], Mapping):
            effects = fitted.table("effects")
            for effect in effects.keys():
                owner = effects.table(effect)
                out += [(f"{EFFECT_PREFIX}{effect}.{k}", owner, k) for k in owner.keys()]
        else:
            out.append((key, fitted, key))
    return out


def _fitted_param(name: str, owner: Table, key: str) -> FittedParam:
    """The bounds of one fitted parameter, ``owner``'s ``key``; an effect's default to the catalogue's."""
    try:
        effect, sym = split_name(name)
    except RigError as exc:
        raise owner.error(key, exc.reason) from None
    spec = owner.table(key, _BOUND_KEYS)
    if effect is None:
        ep = None
        for req in ("lower", "upper"):
            if req not in spec:
                raise spec.error(req, f"missing: the bounds of {sym} in {SYMBOLS[sym].unit}")
        defaults = (REQUIRED, REQUIRED, "log")
    else:
        ep = effect_by_name(effect).param(sym)
        defaults = (ep.lower, ep.upper, ep.scale)
    lower = spec.get("lower", float, defaults[0], check=FINITE)
    upper = spec.get("upper", float, defaults[1], check=FINITE)
    scale = spec.get("scale", str, defaults[2], check=_SCALE)
    typical = spec.get("typical", float, None, check=FINITE)
    if not lower < upper:
        raise owner.error(key, f"lower bound {lower} must be below upper bound {upper} (hold the parameter instead)")
    if scale == "log" and not lower >= 0.0:
        raise spec.error("lower", f"a log-scaled parameter is positive; lower bound {lower} < 0")
    if ep is not None and (lower < ep.lower or upper > ep.upper):
        raise owner.error(key, f"bounds [{lower}, {upper}] reach outside what the model accepts for it "
                               f"[{ep.lower}, {ep.upper}] {ep.unit}")
    if ep is None and SYMBOLS[sym].rule == "positive" and lower <= 0.0 and scale == "linear":
        raise spec.error("lower", f"{sym} must be positive; its lower bound must be > 0")
    return FittedParam(name, lower, upper, scale, typical)


def _restart(t: Table, base: RestartSettings) -> RestartSettings:
    """``base`` with the restart settings given in table ``t`` (``[restart]`` or a ``[[stage]]``)."""
    try:
        return replace(base, **{k: t.data[k] for k in _RESTART_KEYS if k in t})
    except RigError as exc:
        raise t.error(exc.field or "", exc.reason) from None


__all__ = ["FitConfig", "FittedParam", "Stage", "PAPER_HELD", "load_fit_config", "paper_fit_config",
           "fit_config_from_mapping"]
