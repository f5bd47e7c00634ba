"""What an identification fits and how: the fit config (``configs/fit.toml``).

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

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Mapping

from model.effects import effect_by_name
from model.errors import RigError
from model.params import NAMES, SYMBOLS, Params
from pipeline.fit.bootstrap_restart import RestartSettings
from pipeline.fit.space import EFFECT_PREFIX, ParameterSpace, ParamSpec, param_value, split_name
PAPER_HELD = ("m_b", "m_s", "m", "a", "b", "eps_O", "g")
"""Symbols the paper measured or assumed and held during its fit (Sect. 3); T_f is held too (an objective setting)."""

PAPER_FIT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "fit.toml"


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

    def with_effect(self, effect: str) -> "FitConfig":
        """The same fit with every parameter of ``effect`` fitted too (catalogue bounds and scale)."""
        eff = effect_by_name(effect)
        extra = tuple(FittedParam(f"{EFFECT_PREFIX}{effect}.{p.key}", p.lower, p.upper, p.scale)
                      for p in eff.params if f"{EFFECT_PREFIX}{effect}.{p.key}" not in self.names)
        return replace(self, fitted=self.fitted + extra)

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
    """The paper's choice (``configs/fit.toml``): 14 fitted, 7 held, two stages, 800/200 iterations, K = 20."""
    return load_fit_config(PAPER_FIT_CONFIG)


def load_fit_config(path) -> FitConfig:
    """Read a fit config; every error names the file and the key."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise RigError("no such fit config", path=path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RigError(f"cannot read: {exc}", path=path) from None
    except tomllib.TOMLDecodeError as exc:
        raise RigError(f"not valid TOML ({exc})", path=path) from None
    return fit_config_from_mapping(data, path)


def fit_config_from_mapping(data: Mapping, path=None) -> FitConfig:
    """A FitConfig from a parsed TOML mapping (see configs/fit.toml for the layout)."""
    src = "" if path is None else str(path)

    def bad(key, reason):
        raise RigError(reason, path=path, field=key)

    _known(data, {"params", "objective", "simulation", "restart", "stage", "sensitivity", "polish"}, "", bad)
    params = _table(data, "params", bad, required=True)
    _known(params, {"held", "fitted"}, "params.", bad)
    held = params.get("held", [])
    if not isinstance(held, list) or not all(isinstance(h, str) for h in held):
        bad("params.held", "must be a list of parameter names")
    for h in held:
        if h not in SYMBOLS:
            bad("params.held", f"{h!r} is not a symbol of the paper (known: {', '.join(NAMES)})")
    fitted_table = _table(params, "fitted", bad, required=True, prefix="params.")
    fitted = []
    for name, spec in _flatten_fitted(fitted_table):
        key = f"params.fitted.{name}"
        try:
            effect, sym = split_name(name)
        except RigError as exc:
            bad(key, exc.reason)
        if not isinstance(spec, Mapping):
            bad(key, "must be a table {lower = ..., upper = ..., scale = ...}")
        _known(spec, {"lower", "upper", "scale", "typical"}, key + ".", bad)
        if effect is None:
            for req in ("lower", "upper"):
                if req not in spec:
                    bad(f"{key}.{req}", f"missing: the bounds of {sym} in {SYMBOLS[sym].unit}")
            default = dict(scale="log")
        else:
            ep = effect_by_name(effect).param(sym)
            default = dict(lower=ep.lower, upper=ep.upper, scale=ep.scale)
        values = {**default, **spec}
        lower = _number(values["lower"], f"{key}.lower", bad)
        upper = _number(values["upper"], f"{key}.upper", bad)
        if values["scale"] not in ("log", "linear"):
            bad(f"{key}.scale", f"must be \"log\" or \"linear\", got {values['scale']!r}")
        typical = None if values.get("typical") is None else _number(values["typical"], f"{key}.typical", bad)
        if not lower < upper:
            bad(key, f"lower bound {lower} must be below upper bound {upper} (hold the parameter instead)")
        if values["scale"] == "log" and not lower >= 0.0:
            bad(f"{key}.lower", f"a log-scaled parameter is positive; lower bound {lower} < 0")
        if effect is not None:
            ep = effect_by_name(effect).param(sym)
            if lower < ep.lower or upper > ep.upper:
                bad(key, f"bounds [{lower}, {upper}] reach outside what the model accepts for it "
                         f"[{ep.lower}, {ep.upper}] {ep.unit}")
        elif SYMBOLS[sym].rule == "positive" and lower <= 0.0 and values["scale"] == "linear":
            bad(f"{key}.lower", f"{sym} must be positive; its lower bound must be > 0")
        fitted.append(FittedParam(name, lower, upper, values["scale"], typical))
    names = [f.name for f in fitted]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        bad("params.fitted", f"fitted twice: {', '.join(sorted(dup))}")
    both = sorted(set(names) & set(held))
    if both:
        bad("params.held", f"{both[0]} is both fitted and held")
    missing = [n for n in NAMES if n not in names and n not in held]
    if missing:
        bad("params", f"{missing[0]} is neither fitted nor held: list every symbol of the paper in one of "
                      "params.held or params.fitted")
    if not fitted:
        bad("params.fitted", "nothing to fit")

    obj = _table(data, "objective", bad)
    _known(obj, {"w_phi", "w_omega", "T_f_s", "step_rad"}, "objective.", bad)
    sim = _table(data, "simulation", bad)
    _known(sim, {"rtol", "atol", "margin", "max_steps_per_s"}, "simulation.", bad)
    sens = _table(data, "sensitivity", bad)
    _known(sens, {"rtol", "step", "rse_limit"}, "sensitivity.", bad)
    pol = _table(data, "polish", bad)
    _known(pol, {"max_evaluations"}, "polish.", bad)
    polish_n = pol.get("max_evaluations", 100)
    if isinstance(polish_n, bool) or not isinstance(polish_n, int) or polish_n < 0:
        bad("polish.max_evaluations", f"must be a non-negative integer, got {polish_n!r}")
    restart = _table(data, "restart", bad)
    base_restart = _restart(restart, RestartSettings(), "restart.", bad)

    stages_raw = data.get("stage", [{"name": "whole run"}])
    if not isinstance(stages_raw, list) or not stages_raw or not all(isinstance(s, Mapping) for s in stages_raw):
        bad("stage", "must be one or more [[stage]] tables")
    stages = []
    for i, s in enumerate(stages_raw):
        key = f"stage[{i}]"
        _known(s, {"name", "duration_s", "n_rounds", "maxiter_full", "maxiter_boot", "seed"}, key + ".", bad)
        name = s.get("name", f"stage {i + 1}")
        if not isinstance(name, str):
            bad(f"{key}.name", "must be text")
        duration = s.get("duration_s")
        if duration is not None:
            duration = _positive(duration, f"{key}.duration_s", bad)
        stages.append(Stage(name, duration, _restart(s, base_restart, key + ".", bad)))
    for a, b in zip(stages, stages[1:]):
        if a.duration_s is None:
            bad("stage", f"stage {a.name!r} already uses the whole runs; it must be the last")
        if b.duration_s is not None and b.duration_s < a.duration_s:
            bad("stage", "stages must not get shorter")

    def pos(table, key, prefix, default):
        return _positive(table.get(key, default), prefix + key, bad)

    margin = _number(sim.get("margin", 0.2), "simulation.margin", bad)
    if margin < 0:
        bad("simulation.margin", f"must be >= 0, got {margin}")
    return FitConfig(
        fitted=tuple(fitted), held=tuple(held), stages=tuple(stages),
        w_phi=pos(obj, "w_phi", "objective.", 1.0), w_omega=pos(obj, "w_omega", "objective.", 1.0),
        T_f_s=pos(obj, "T_f_s", "objective.", 0.1), step_rad=pos(obj, "step_rad", "objective.", 0.01),
        rtol=pos(sim, "rtol", "simulation.", 1e-8), atol=pos(sim, "atol", "simulation.", 1e-8), margin=margin,
        max_steps_per_s=pos(sim, "max_steps_per_s", "simulation.", 5000.0),
        sens_rtol=pos(sens, "rtol", "sensitivity.", 1e-10), sens_step=pos(sens, "step", "sensitivity.", 1e-3),
        rse_limit=pos(sens, "rse_limit", "sensitivity.", 0.1), polish_evaluations=polish_n, source=src)


def _flatten_fitted(table: Mapping):
    """(name, spec) pairs; ``[params.fitted.effects.air-drag.c_a]`` and a quoted
    ``"effects.air-drag.c_a"`` key both name the effect parameter."""
    for name, spec in table.items():
        if name == "effects" and isinstance(spec, Mapping):
            for effect, params in spec.items():
                if not isinstance(params, Mapping):
                    raise RigError("must be a table of the effect's parameters", field=f"params.fitted.effects.{effect}")
                for key, sub in params.items():
                    yield f"{EFFECT_PREFIX}{effect}.{key}", sub
        else:
            yield name, spec


def _table(data, key, bad, required=False, prefix=""):
    if key not in data:
        if required:
            bad(prefix + key, "missing table")
        return {}
    value = data[key]
    if not isinstance(value, Mapping):
        bad(prefix + key, "must be a table")
    return value


def _known(table, keys, prefix, bad):
    for k in table:
        if k not in keys:
            bad(prefix + k, f"unknown key (known: {', '.join(sorted(keys))})")


def _number(value, key, bad) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        bad(key, f"must be a finite number, got {value!r}")
    return float(value)


def _positive(value, key, bad) -> float:
    v = _number(value, key, bad)
    if not v > 0:
        bad(key, f"must be positive, got {value!r}")
    return v


def _restart(table, base: RestartSettings, prefix, bad) -> RestartSettings:
    keys = {"n_rounds", "maxiter_full", "maxiter_boot", "seed", "simplex_step", "xatol", "fatol"}
    changes = {k: table[k] for k in keys if k in table}
    if prefix == "restart.":
        _known(table, keys, prefix, bad)
    try:
        return replace(base, **changes)
    except RigError as exc:
        bad(prefix + (exc.field or ""), exc.reason)


__all__ = ["FitConfig", "FittedParam", "Stage", "PAPER_HELD", "load_fit_config", "paper_fit_config",
           "fit_config_from_mapping"]
