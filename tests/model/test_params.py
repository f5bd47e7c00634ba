"""The parameter set: the paper's values, TOML in and out, and every refused input."""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from model.errors import RigError
from model.params import (NAMES, PAPER_VALUES, SYMBOLS, load_params, paper_params, params_to_toml,
                          save_params)

ROOT = Path(__file__).resolve().parents[2]


def test_paper_file_holds_the_papers_values_with_units():
    # Sect. 3 of the paper, typed in here from the text, not from the code.
    printed = dict(m_b=0.057, m_s=0.777, m=0.226, a=0.080, b=0.300, eps_O=1e3, g=9.81, K_M=3.066e-2,
                   C_O=3.003e-2, M_O=1.937e-2, I_O=5.252e-3, I_b=2.373e-6, b1=8.801e-2, c_s=2.171e-1,
                   T_S=6.583e-1, I=1.426e-3, r=5.417e-2, c_B=2.486e-4, M_B=2.162e-3, eps_s=27.68, eps_B=3.193)
    p = load_params(ROOT / "model/paper.toml")
    assert p.values() == printed
    assert p == paper_params()
    text = (ROOT / "model/paper.toml").read_text()
    for name in NAMES:
        line = next(ln for ln in text.splitlines() if ln.split("=")[0].strip() == name)
        assert f"# {SYMBOLS[name].unit}" in line, f"{name} has no unit in paper.toml"


def test_toml_round_trip_with_effects(tmp_path):
    p = paper_params().replace(K_M=0.031).with_effect("air-drag", c_a=3.5e-5).with_effect(
        "crank-imbalance", m_e_e=4e-4, delta=-0.7)
    path = save_params(p, tmp_path / "p.toml", header="a test set")
    q = load_params(path)
    assert q == p
    assert q.effects["crank-imbalance"]["delta"] == -0.7


def _write(tmp_path, text):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


def _paper_text(**changes):
    values = dict(PAPER_VALUES, **changes)
    return "".join(f"{k} = {v!r}\n" for k, v in values.items() if v is not None)


@pytest.mark.parametrize("changes, field, words", [
    (dict(m=0.0), "m", "positive"),
    (dict(m_s=-0.1), "m_s", "positive"),
    (dict(r=0.0), "r", "positive"),
    (dict(b=-0.3), "b", "positive"),
    (dict(a=0.35), "a", "shorter"),
    (dict(c_B=-1e-4), "c_B", "negative"),
    (dict(b1=0.5), "b1", "beyond"),
    (dict(I_O=math.inf), "I_O", "finite"),
])
def test_refused_values_name_the_key(tmp_path, changes, field, words):
    path = _write(tmp_path, _paper_text(**changes))
    with pytest.raises(RigError) as exc:
        load_params(path)
    assert exc.value.field == field
    assert str(path) in str(exc.value) and field in str(exc.value) and words in str(exc.value)


def test_unknown_key_is_refused(tmp_path):
    path = _write(tmp_path, _paper_text() + "K_m = 0.03\n")
    with pytest.raises(RigError, match="K_m.*unknown"):
        load_params(path)


def test_missing_key_is_refused(tmp_path):
    path = _write(tmp_path, _paper_text(eps_B=None))
    with pytest.raises(RigError, match="eps_B.*missing"):
        load_params(path)


def test_non_number_is_refused(tmp_path):
    path = _write(tmp_path, _paper_text().replace("g = 9.81", 'g = "9.81"'))
    with pytest.raises(RigError, match="g: must be a number"):
        load_params(path)


@pytest.mark.parametrize("table, words", [
    ("[effects.wind]\nspeed = 1.0\n", "unknown effect"),
    ("[effects.air-drag]\nc_b = 1e-5\n", "unknown parameter of air-drag"),
    ("[effects.crank-imbalance]\nm_e_e = 1e-4\n", "effects.crank-imbalance.delta: missing"),
    ("[effects.guide-tilt]\nalpha = 1.5\n", "outside"),
])
def test_bad_effect_tables_are_refused(tmp_path, table, words):
    path = _write(tmp_path, _paper_text() + table)
    with pytest.raises(RigError, match=words):
        load_params(path)


def test_bad_toml_and_missing_file(tmp_path):
    with pytest.raises(RigError, match="not valid TOML"):
        load_params(_write(tmp_path, "m_b = = 1\n"))
    with pytest.raises(RigError, match="no such parameter file"):
        load_params(tmp_path / "nothing.toml")


def test_save_refuses_to_overwrite_without_force(tmp_path):
    path = save_params(paper_params(), tmp_path / "p.toml")
    with pytest.raises(RigError, match="exists"):
        save_params(paper_params().replace(m=0.3), path, force=False)
    assert load_params(path) == paper_params()
    assert [f.name for f in tmp_path.iterdir()] == ["p.toml"]


def test_toml_text_parses_back_exactly():
    p = paper_params().replace(I_b=1.234567890123e-6)
    import tomllib
    data = tomllib.loads(params_to_toml(p))
    assert data["I_b"] == 1.234567890123e-6


def test_a_parameter_set_with_an_effect_survives_pickling():
    # process pools and checkpoints pickle parameter sets
    import pickle

    p = paper_params().with_effect("guide-tilt", alpha=0.01).replace(K_M=0.031)
    q = pickle.loads(pickle.dumps(p))
    assert q == p and q.effects["guide-tilt"]["alpha"] == 0.01 and q.K_M == 0.031
    with pytest.raises(TypeError):
        q.effects["guide-tilt"]["alpha"] = 0.0  # still read-only
