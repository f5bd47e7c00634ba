"""The fit config: the paper's choice, refused inputs naming file and key, effect parameters by name."""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from model.effects import effect_by_name
from model.errors import RigError
from model.params import NAMES, paper_params
from pipeline.fit.space import from_scaled, param_value, split_name, to_scaled, with_values
from pipeline.fit.config import PAPER_FIT_CONFIG, PAPER_HELD, FittedParam, load_fit_config, paper_fit_config

# Sect. 3 of the paper: the estimated vector p
PAPER_FITTED = {"K_M", "C_O", "M_O", "I_O", "I_b", "b1", "c_s", "T_S", "I", "r", "c_B", "M_B", "eps_s", "eps_B"}


def test_the_paper_choice():
    cfg = paper_fit_config()
    assert set(cfg.names) == PAPER_FITTED
    assert set(cfg.held) == {"m_b", "m_s", "m", "a", "b", "eps_O", "g"} == set(PAPER_HELD)
    assert set(cfg.names) | set(cfg.held) == set(NAMES)
    assert (cfg.w_phi, cfg.w_omega, cfg.T_f_s) == (1.0, 1.0, 0.1)
    assert [s.duration_s for s in cfg.stages] == [5.0, None]
    for s in cfg.stages:
        assert (s.restart.maxiter_full, s.restart.maxiter_boot, s.restart.n_rounds) == (800, 200, 20)
    assert all(p.scale == "log" for p in cfg.fitted)
    # the paper's values sit inside the bounds, so the paper's set is a valid start
    specs = cfg.specs(paper_params())
    assert all(s.lower < s.initial < s.upper for s in specs)


def write(tmp_path, text, name="fit.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def paper_text():
    return PAPER_FIT_CONFIG.read_text()


@pytest.mark.parametrize("edit, field", [
    (lambda t: t.replace('K_M   = { lower = 1e-3, upper = 1.0,  scale = "log" }', 'K_M = { upper = 1.0 }'),
     "params.fitted.K_M.lower"),
    (lambda t: t.replace('scale = "log" }   # N m/V', 'scale = "cubic" }   # N m/V'), "params.fitted.K_M.scale"),
    (lambda t: t.replace('w_phi    = 1.0', 'w_phi    = -1.0'), "objective.w_phi"),
    (lambda t: t.replace('w_phi    = 1.0', 'w_fi = 1.0'), "objective.w_fi"),
    (lambda t: t.replace('"eps_O", "g"]', '"eps_O"]'), "params"),
    (lambda t: t.replace('"eps_O", "g"]', '"eps_O", "g", "K_M"]'), "params.held"),
    (lambda t: t.replace('"eps_O", "g"]', '"eps_O", "g", "Q"]'), "params.held"),
    (lambda t: t.replace('n_rounds     = 20', 'n_rounds     = -2'), "restart.n_rounds"),
    (lambda t: t.replace('maxiter_full = 800', 'maxiter_full = 1.5'), "restart.maxiter_full"),
    (lambda t: t.replace('duration_s = 5.0', 'duration_s = 0'), "stage[0].duration_s"),
    (lambda t: t + '\n[params.fitted.effects.air-drag]\nc_a = { lower = 0.0, upper = 1.0 }\n',
     "params.fitted.effects.air-drag.c_a"),
    (lambda t: t.replace('eps_B = { lower', '"effects.no-such.x" = { lower = 1, upper = 2 }\neps_B = { lower'),
     "params.fitted.effects.no-such.x"),
    (lambda t: t.replace('I_b   = { lower = 1e-9, upper = 1e-2,', 'I_b   = { lower = 1e-2, upper = 1e-2,'),
     "params.fitted.I_b"),
])
def test_bad_configs_name_the_file_and_the_key(tmp_path, edit, field):
    path = write(tmp_path, edit(paper_text()))
    with pytest.raises(RigError) as err:
        load_fit_config(path)
    assert err.value.path == str(path)
    assert err.value.field == field, str(err.value)


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(RigError, match="not valid TOML") as err:
        load_fit_config(write(tmp_path, "[params\n"))
    assert err.value.path.endswith("fit.toml")
    with pytest.raises(RigError, match="no such fit config"):
        load_fit_config(tmp_path / "nope.toml")


def test_a_start_outside_the_bounds_names_the_parameter():
    cfg = paper_fit_config()
    with pytest.raises(RigError) as err:
        cfg.specs(paper_params().replace(K_M=2.0))  # above its upper bound 1 N m/V
    assert err.value.field == "fitted.K_M"


def test_effect_parameters_by_name():
    p = paper_params()
    assert split_name("effects.air-drag.c_a") == ("air-drag", "c_a")
    assert split_name("K_M") == (None, "K_M")
    for bad in ("effects.air-drag", "effects.air-drag.nope", "nope", "effects.nope.c_a"):
        with pytest.raises(RigError):
            split_name(bad)
    # an effect that is off reads as its neutral value; setting a parameter switches it on
    assert param_value(p, "effects.air-drag.c_a") == 0.0
    q = with_values(p, ["K_M", "effects.crank-imbalance.delta"], [0.031, 0.5])
    assert q.K_M == 0.031
    assert dict(q.effects["crank-imbalance"]) == {"m_e_e": effect_by_name("crank-imbalance").param("m_e_e").default,
                                                   "delta": 0.5}
    assert param_value(q, "effects.crank-imbalance.delta") == 0.5


def test_with_effect_adds_the_catalogue_bounds_and_scale():
    cfg = paper_fit_config().with_effect("crank-imbalance")
    added = cfg.fitted[-2:]
    eff = effect_by_name("crank-imbalance")
    assert [a.name for a in added] == ["effects.crank-imbalance.m_e_e", "effects.crank-imbalance.delta"]
    for a, e in zip(added, eff.params):
        assert (a.lower, a.upper, a.scale) == (e.lower, e.upper, e.scale)
    start = cfg.start(paper_params())   # switches the effect on at the catalogue defaults
    specs = cfg.specs(start)
    # delta starts at 0 (linear): a unit step is a twentieth of its range, so the simplex can move it
    assert specs[-1].initial == 0.0 and specs[-1].unit_step == pytest.approx(2 * math.pi / 20)
    x = to_scaled(specs, [s.initial for s in specs])
    assert not x.any()
    assert from_scaled(specs, x + 1.0)[-1] == pytest.approx(2 * math.pi / 20)
    m_e_e = eff.param("m_e_e").default
    assert from_scaled(specs, x + 1.0)[-2] == pytest.approx(m_e_e * math.e)  # log: a unit is a factor e


def test_effect_parameters_in_toml_both_spellings(tmp_path):
    nested = paper_text() + "\n[params.fitted.effects.air-drag]\nc_a = { upper = 1e-3 }\n"
    quoted = paper_text().replace('eps_B = { lower',
                                  '"effects.air-drag.c_a" = { upper = 1e-3 }\neps_B = { lower')
    a = load_fit_config(write(tmp_path, nested, "a.toml"))
    b = load_fit_config(write(tmp_path, quoted, "b.toml"))
    fa = {f.name: f for f in a.fitted}["effects.air-drag.c_a"]
    fb = {f.name: f for f in b.fitted}["effects.air-drag.c_a"]
    from model.effects import effect_by_name

    lower = effect_by_name("air-drag").param("c_a").lower
    assert fa == fb == FittedParam("effects.air-drag.c_a", lower, 1e-3, "log")  # lower from the catalogue


def test_the_shipped_file_parses_as_plain_toml_with_units_in_comments():
    text = paper_text()
    data = tomllib.loads(text)
    assert set(data) == {"params", "objective", "simulation", "restart", "stage", "polish", "sensitivity"}
    for line in text.splitlines():
        if "=" in line and not line.lstrip().startswith(("#", "held", "name")) and "[" not in line.split("=")[0]:
            assert "#" in line, f"no unit/comment on: {line}"
    assert Path(PAPER_FIT_CONFIG).name == "fit.toml"
