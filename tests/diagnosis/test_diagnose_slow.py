"""Every effect of the catalogue hidden in the paper's three 60 s runs, diagnosed at full length.

Slow (run with ``pytest -m slow``): each case is the user's path on three
60 s runs, ``rig identify`` of the paper's model (two bootstrap rounds of
150/50 iterations per stage, as in ``rig demo``, then the polish) and
``rig diagnose --params`` from the identified set. The magnitudes are ones a
real rig could show and lie above what the refitted baseline absorbs
(docs/effects.md); the runs are quantised to a 4096-count encoder with a
little white noise before the counter. The tests know the answer only to
check it: the recordings carry no parameters.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from model.params import paper_params
from rig.cli import app
from test_diagnose import hidden_runs, write_runs

pytestmark = pytest.mark.slow

P = paper_params()

CASES = [
    ("motor-inductance", dict(tau_e=0.03)),
    ("air-drag", dict(c_a=1e-5, r_a=0.1)),
    ("crank-imbalance", dict(m_e_e=5e-4, delta=1.0)),
    ("pivot-stribeck", dict(M_st=2e-3, v_st=0.8)),
    ("guide-tilt", dict(alpha=0.005)),
    ("phi-offset", dict(delta_phi=0.02)),
    ("theta-offset", dict(delta_theta=0.015)),
    ("slider-load-friction", dict(mu_N=0.04)),
]


FIT_TOML = Path(__file__).resolve().parents[2] / "pipeline" / "fit" / "fit.toml"


def _quick_fit_config(tmp_path):
    text = FIT_TOML.read_text()
    for key, value in (("n_rounds", 2), ("maxiter_full", 150), ("maxiter_boot", 50)):
        text = re.sub(rf"^{key}\s*=\s*\d+", f"{key} = {value}", text, flags=re.M)
    path = tmp_path / "fit-quick.toml"
    path.write_text(text)
    return path


def _diagnose(tmp_path, params, tag, *extra):
    paths = write_runs(tmp_path, hidden_runs(params, 60.0, seed=sum(map(ord, tag))), tag)
    fitted = tmp_path / f"fit-{tag}.toml"
    runner = CliRunner()
    result = runner.invoke(app, ["identify", *map(str, paths), "--fit", str(_quick_fit_config(tmp_path)),
                                 "--out", str(fitted)])
    assert result.exit_code == 0, result.output
    out = tmp_path / f"diag-{tag}"
    result = runner.invoke(app, ["diagnose", *map(str, paths), "--params", str(fitted), "--out", str(out), *extra])
    assert result.exit_code == 0, result.output
    print(result.output)
    return json.loads((out / "report.json").read_text())


@pytest.mark.parametrize("name, values", CASES, ids=[c[0] for c in CASES])
def test_each_hidden_effect_is_named_with_its_magnitude(tmp_path, name, values):
    report = _diagnose(tmp_path, P.with_effect(name, **values), name)
    assert report["cause"] == name, [(c["name"], c["z"], c["fit_z"], c["gain"]) for c in report["candidates"]]
    head = next(c for c in report["candidates"] if c["name"] == name)
    truth = values[head["magnitude_key"]]
    assert head["magnitude"] == pytest.approx(truth, rel=0.25)
    # better on most left-out runs (the total can be worse where one left-out run is a regime the
    # others do not cover: docs/diagnose.md)
    assert sorted(head["run_gains"])[len(head["run_gains"]) // 2] > 0
    print(f"{name}: magnitude {head['magnitude']:.4g} (truth {truth:g}), held-out gain {report['gain_percent']:.1f} %, "
          f"{report['seconds']['total']:.0f} s")


def test_no_hidden_effect_gives_no_cause_at_full_length(tmp_path):
    report = _diagnose(tmp_path, P, "none")
    assert report["cause"] is None
    assert report["unexplained"] is False


@pytest.mark.parametrize("name, values", [("phi-offset", dict(delta_phi=0.01)), ("guide-tilt", dict(alpha=0.01))])
def test_the_near_miss_pair_is_told_apart_at_full_length(tmp_path, name, values):
    report = _diagnose(tmp_path, P.with_effect(name, **values), f"near-{name}")
    assert report["cause"] == name


PAIRS = [
    (("guide-tilt", dict(alpha=0.01)), ("air-drag", dict(c_a=2e-5, r_a=0.1))),
    (("phi-offset", dict(delta_phi=0.02)), ("pivot-stribeck", dict(M_st=2e-3, v_st=0.8))),
    (("theta-offset", dict(delta_theta=0.015)), ("slider-load-friction", dict(mu_N=0.04))),
]


@pytest.mark.parametrize("pair", PAIRS, ids=["+".join(e for e, _ in p) for p in PAIRS])
def test_two_hidden_effects_are_both_named_and_the_search_stops(pair):
    """Two effects at once, 20 s runs, the pair among six candidates: both named, then a round that names none."""
    from pipeline.data.runs import prepare_run
    from pipeline.diagnosis.diagnose import DiagnoseSettings, diagnose
    from pipeline.fit.config import paper_fit_config
    from test_diagnose import U0

    cfg = paper_fit_config()
    hidden = P
    for name, values in pair:
        hidden = hidden.with_effect(name, **values)
    runs = [prepare_run(r, cfg, source=str(u)) for r, u in zip(hidden_runs(hidden, 20.0, seed=11), U0)]
    names = {name for name, _ in pair}
    others = [e for e in ("phi-offset", "guide-tilt", "air-drag", "pivot-stribeck", "theta-offset",
                          "slider-load-friction", "crank-imbalance") if e not in names][:4]
    d = diagnose(runs, P, cfg, DiagnoseSettings(candidates=(*names, *others), refit=2))
    found = {c.name: c for c in d.causes}
    assert set(found) == names, [[(c.effect, round(c.z, 1)) for c in r.candidates] for r in d.rounds]
    for name, values in pair:
        head = next(iter(values))
        assert found[name].magnitude == pytest.approx(values[head], rel=0.3)
    assert d.rounds[-1].cause is None and len(d.rounds) == 3
    assert not d.unexplained


def test_a_tilt_with_air_drag_at_60_s_names_both_and_no_wrong_cause():
    """The tilt and the drag of benchmarks/bench_diagnose.py at 60 s, the whole catalogue: both named, nothing else.

    Seen with the benchmark's runs before the dispute rule (docs/diagnose.md): crank-imbalance named first
    (z 113.8, total held-out gain -4044 %), then phi-offset, then air-drag; the hidden tilt (z 106.9, -2597 %)
    never. With the dispute rule: crank-imbalance and guide-tilt ambiguous, nothing named. With the look-ahead
    past the tie: guide-tilt then air drag (measured 2026-12-22, 13 min beside another slow test).
    """
    from pipeline.data.runs import prepare_run
    from pipeline.diagnosis.diagnose import DiagnoseSettings, diagnose
    from pipeline.fit.config import paper_fit_config
    from test_diagnose import U0

    cfg = paper_fit_config()
    hidden = P.with_effect("guide-tilt", alpha=0.005).with_effect("air-drag", c_a=1e-5, r_a=0.1)
    runs = [prepare_run(r, cfg, source=str(u)) for r, u in zip(hidden_runs(hidden, 60.0, seed=0), U0)]
    d = diagnose(runs, P, cfg, DiagnoseSettings(discover=False))
    named = [c.name for c in d.causes]
    print("named:", named, [[(c.effect, round(c.z, 1), round(c.gain, 2)) for c in r.candidates] for r in d.rounds])
    assert set(named) == {"guide-tilt", "air-drag"}, (named, d.ambiguous, d.notes)
    found = {c.name: c for c in d.causes}
    assert found["guide-tilt"].magnitude == pytest.approx(0.005, rel=0.1)
    assert found["air-drag"].magnitude == pytest.approx(1e-5, rel=0.1)
