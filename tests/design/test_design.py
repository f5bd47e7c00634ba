"""Experiment design: profiles within the limits, the criteria on cases whose answer is known, the CLI."""
from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from model.params import paper_params
from model.voltage import load_profile
from pipeline.data.recording import write_recording
from pipeline.data.runs import prepare_run
from pipeline.data.simulation import simulate_recording
from pipeline.design import (FAMILIES, Limits, Model, design_precision, old_information, predict, separation,
                             slew_limited)
from pipeline.design.criteria import Separation, absorbed_leftover, precision
from pipeline.design.prediction import noise_model
from pipeline.fit.config import paper_fit_config
from rig.cli import app

P = paper_params()
CFG = paper_fit_config()
U0 = (-10.8, -8.0, -6.5)
Q = 2 * math.pi / 4096


def noisy_runs(params, duration_s, seed=0, sigma_rad=1e-4):
    """The paper's three runs from ``params``: white noise of sigma_rad, then 4096 counts, as a rig reads."""
    rng = np.random.default_rng(seed)
    out = []
    for u in U0:
        rec = simulate_recording(params, u, duration_s, hide_model=True)
        th = (np.floor((rec.theta_rad + sigma_rad * rng.standard_normal(len(rec))) / Q) + 0.5) * Q
        ph = (np.floor((rec.phi_rad + sigma_rad * rng.standard_normal(len(rec))) / Q) + 0.5) * Q
        out.append(replace(rec, theta_rad=th, phi_rad=ph))
    return out


@pytest.fixture(scope="module")
def runs():
    return [prepare_run(r, CFG, source=f"{u}V") for r, u in zip(noisy_runs(P, 8.0), U0)]


# ------------------------------------------------------------------ profiles


@settings(max_examples=60, deadline=None)
@given(family=st.sampled_from(FAMILIES), data=st.data(),
       lim=st.builds(Limits, u_min_V=st.floats(-15, -4), u_max_V=st.floats(4, 15), slew_V_per_s=st.floats(0.5, 50),
                     duration_s=st.floats(5, 120), sign=st.sampled_from([-1.0, 1.0])))
def test_every_profile_of_every_family_keeps_the_limits(family, data, lim):
    z = np.array(data.draw(st.lists(st.floats(0, 1), min_size=family.dim, max_size=family.dim)))
    prof = family.build(z, lim)
    assert prof.t_s[0] == 0.0 and prof.u_V[0] == 0.0 and prof.before_V == 0.0  # from rest at 0 V
    assert lim.u_min_V - 1e-9 <= prof.min_V and prof.max_V <= lim.u_max_V + 1e-9
    assert prof.max_slew_V_per_s() <= lim.slew_V_per_s * (1 + 1e-6)
    u = np.array(prof.u_V[1:])
    assert np.all(np.sign(u[u != 0]) == lim.sign)  # the crank turns the runs' way
    assert np.all(np.abs(u) >= lim.u_floor_V - 1e-9)
    assert family.describe(z, lim)


def test_a_jump_becomes_a_ramp_at_the_slew_rate_and_later_knots_move_by_as_much():
    prof = slew_limited([0.0, 5.0, 5.0], [-8.0, -8.0, -4.0], 4.0)
    assert prof.t_s == (0.0, 2.0, 7.0, 8.0) and prof.u_V == (0.0, -8.0, -8.0, -4.0)


def test_a_designed_profile_is_what_rig_acquire_reads(tmp_path, runs):
    from pipeline.design import design_json, profile_toml

    lim = Limits(slew_V_per_s=4.0, duration_s=8.0)
    d = design_precision(runs, Model("paper", P, CFG), ["I_b"], CFG, lim, families=["step"], budget=3)
    (tmp_path / "next.toml").write_text(profile_toml(d, "header line"))
    assert load_profile(tmp_path / "next.toml") == d.profile
    js = design_json(d)
    assert js["targets"][0]["name"] == "I_b" and len(js["families"]["step"]["z"]) == 1


# ------------------------------------------------------------------ criteria


def test_the_refit_absorbs_what_its_parameters_can_reach_at_the_old_runs_cost():
    rng = np.random.default_rng(1)
    J = rng.standard_normal((200, 3))
    inside = J @ np.array([0.3, -1.0, 2.0])
    outside = rng.standard_normal(200)
    outside -= J @ np.linalg.lstsq(J, outside, rcond=None)[0]
    free = np.zeros((3, 3))
    assert absorbed_leftover(J, inside, free) == pytest.approx(0.0, abs=1e-9)
    assert absorbed_leftover(J, inside + outside, free) == pytest.approx(outside @ outside, rel=1e-9)
    # old runs that pin the parameters hard leave the rival nothing to absorb
    assert absorbed_leftover(J, inside, 1e12 * np.eye(3)) == pytest.approx(inside @ inside, rel=1e-6)


def test_a_rival_that_differs_only_in_a_fitted_parameter_refits_it_away(runs):
    # B is A with K_M 2 % off: B's own refit (K_M is fitted) takes most of the difference up; C lacks an
    # effect A has and has no parameter for it, so C cannot
    truth = Model("truth", P, CFG)
    noise = noise_model(runs[0], CFG, P)
    exact = dict(command_jitter_s=0.0)   # what the models tell apart, not what a rig's late commands leave of it
    pred = predict(P, slew_limited([0.0], [-9.0], 4.0), 8.0, CFG, noise, **exact)
    assert pred is not None and pred.clean.length_rad > 20
    # a rival left free to refit (no cost from old runs: a zero Jacobian there) absorbs what it can reach
    near = old_information(runs, Model("K_M off", P.replace(K_M=1.02 * P.K_M), CFG))
    near = replace(near, jacobian=np.zeros_like(near.jacobian))
    same = separation(pred, "truth", old_information(runs, truth), CFG)
    moved = separation(pred, "truth", near, CFG)
    assert same.raw < 1e-4 * moved.raw and abs(same.z) < 3  # itself: apart by the integrators' tolerances; z: noise
    assert moved.leftover < 0.05 * moved.raw and math.isfinite(moved.z)
    lacking = P.with_effect("guide-tilt", alpha=0.02)
    pred_tilt = predict(lacking, slew_limited([0.0], [-9.0], 4.0), 8.0, CFG, noise, **exact)
    far = separation(pred_tilt, "tilted", old_information(runs, truth), CFG)
    assert far.leftover > 0.3 * far.raw and far.z > 10
    # the criterion: the diagnosis's held-out test on a predicted run of some revolutions (3.4 in 8 s here:
    # too few for it; at -9 V the motion turns chaotic: -10.8 V) tells the tilt from its absence, and the truth from itself not
    assert math.isnan(same.z_paired) and pred.clean.length_rad < 8 * math.pi
    longer = dict(profile=slew_limited([0.0], [-10.8], 4.0), duration_s=20.0, config=CFG, noise=noise, **exact)
    same = separation(predict(P, **longer), "truth", old_information(runs, truth), CFG)
    far = separation(predict(lacking, **longer), "tilted", old_information(runs, truth), CFG)
    assert far.z_paired > 3.09 and abs(same.z_paired) < 3.09, (far.z_paired, same.z_paired)


def test_a_run_that_late_commands_would_move_ends_at_its_horizon(runs):
    # the recording gives when each command was sent, not when it acted: a sine sweep under a swinging
    # pendulum moves by far more than two counts with commands up to 5 ms late (seen on the simulated rig:
    # the true model fitted such a run 5000 x worse than the noise), a step from rest does not (late as a
    # whole, the motion is only shifted in time, which the angle grid does not see)
    from pipeline.design.families import family_by_name
    from pipeline.design.prediction import late_command_seconds

    noise = noise_model(runs[0], CFG, P)
    lim = Limits(-12.0, 12.0, 20.0, 20.0)
    sine = family_by_name("sine").build(np.array([0.5, 0.8, 0.55]), lim)   # -7.5 V +- 80 % of the room, 0.26 Hz
    step = slew_limited([0.0], [-6.5], 20.0)
    for prof, finite in ((sine, True), (step, False)):
        exact = predict(P, prof, 20.0, CFG, noise, command_jitter_s=0.0)
        late = predict(P, prof, 20.0, CFG, noise, command_jitter_s=0.005)
        assert exact is not None and late is not None
        assert math.isinf(exact.horizon_s)
        assert math.isfinite(late.horizon_s) == finite, (prof, late.horizon_s)
        h = late_command_seconds(exact.run, CFG, P, noise.phi_step_rad, 0.005)
        assert math.isfinite(h) == finite and (not finite or 0 < h < 20.0)
        assert late.late_s == h
        if finite:   # the prediction ends there
            assert late.clean.t_s[len(late.clean) - 1] <= h + 0.1
        assert math.isinf(late_command_seconds(exact.run, CFG, P, noise.phi_step_rad, 0.0))


def test_a_proposed_run_is_recorded_only_as_long_as_every_prediction_holds():
    from types import SimpleNamespace as NS

    from pipeline.design.design import predictable_duration

    assert predictable_duration({"a": NS(horizon_s=5.0, late_s=math.inf)}, 30.0) == (30.0, ())  # only sensitive
    assert predictable_duration({}, 30.0) == (30.0, ())
    cut, notes = predictable_duration({"a": NS(horizon_s=3.0, late_s=math.inf), "b": NS(horizon_s=21.68,
                                                                                      late_s=21.68)}, 30.0)
    assert cut == 21.6 and len(notes) == 1 and "record 21.6 s, not 30 s" in notes[0]
    assert predictable_duration({"a": NS(horizon_s=40.0, late_s=40.0)}, 30.0) == (30.0, ())


def test_a_target_the_runs_do_not_determine_gets_a_note():
    from pipeline.design.criteria import Precision
    from pipeline.design.design import barely_determined

    p = Precision(("I_b", "K_M"), (2.4e-6, 0.03), (1.1e-5, 3e-4), (1.1e-6, 2e-4))
    notes = barely_determined(p, 0.5)                 # K_M: 1 %, determined
    assert len(notes) == 1 and notes[0].startswith("I_b is not determined") and "458%" in notes[0]
    assert len(barely_determined(p, 1e-3)) == 2 and barely_determined(None, 0.5) == []


def test_a_run_the_diagnosis_cannot_test_scores_as_failed():
    # under four crank revolutions the held-out test has nothing to say, whatever the leftover
    from pipeline.design.criteria import paired_excess_z
    from pipeline.design.design import decisive_z
    from pipeline.design.profile_search import FAILED

    step = 2 * math.pi / 64
    rng = np.random.default_rng(0)
    noise = 1e-3 * rng.standard_normal(2 * 64 * 3)          # three revolutions, phi then omega_f
    assert math.isnan(paired_excess_z(np.full(noise.size, 1.0), noise, step))
    noise = 1e-3 * rng.standard_normal(2 * 64 * 12)         # twelve revolutions
    assert paired_excess_z(np.full(noise.size, 1e-2), noise, step) > 3.09
    assert abs(paired_excess_z(np.zeros(noise.size), noise, step)) < 3.09
    sep = lambda z: Separation("a", "b", 1.0, 1.0, 1.0, 100.0, z)  # noqa: E731
    assert decisive_z([sep(5.0), sep(2.0)]) == 2.0
    assert decisive_z([sep(5.0), sep(math.nan)]) == FAILED


def test_the_predicted_standard_error_is_the_one_the_recorded_run_gives(runs):
    # the proposed run, then "recorded" (the truth simulated under it, read with new noise): the standard
    # errors of a fit over the four runs at the truth, against the prediction made before recording it
    model = Model("paper", P, CFG)
    info = old_information(runs, model)
    noise = noise_model(runs[0], CFG, P)
    profile = slew_limited([0.0, 4.0, 4.0], [-11.0, -11.0, -5.0], 4.0)
    pred = predict(P, profile, 8.0, CFG, noise, seed=11, command_jitter_s=0.0)  # recorded below with exact commands
    targets = ["I_b", "K_M", "r"]
    predicted = precision(pred, info, targets)
    rec = simulate_recording(P, profile, 8.0, y0=(-math.pi / 2, 0.0, 0.0, 0.0), hide_model=True)
    rng = np.random.default_rng(99)
    th = (np.floor((rec.theta_rad + 1e-4 * rng.standard_normal(len(rec))) / Q) + 0.5) * Q
    ph = (np.floor((rec.phi_rad + 1e-4 * rng.standard_normal(len(rec))) / Q) + 0.5) * Q
    recorded = prepare_run(replace(rec, theta_rad=th, phi_rad=ph), CFG, source="recorded")
    if math.isfinite(pred.horizon_s):
        recorded = replace(recorded, series=recorded.series.first_seconds(pred.horizon_s))
    actual = old_information(list(runs) + [recorded], model)
    for k, name in enumerate(targets):
        got = actual.se_si[list(actual.names).index(name)]
        assert predicted.se_after[k] == pytest.approx(got, rel=0.5), name
        assert predicted.se_before[k] == info.se_si[list(info.names).index(name)]


# ------------------------------------------------------------------ the command


def test_rig_design_proposes_a_run_for_a_parameter_and_refuses_bad_input(tmp_path):
    paths = []
    for u, rec in zip(U0, noisy_runs(P, 6.0, seed=4)):
        paths.append(write_recording(tmp_path / f"r{u}.h5", rec))
    out = tmp_path / "next.toml"
    args = ["design", *map(str, paths), "--target", "I_b", "--duration", "6", "--families", "step",
            "--budget", "3", "--out", str(out)]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "I_b = " in r.output and "with the proposed run" in r.output
    prof = load_profile(out)
    d = json.loads(out.with_suffix(".json").read_text())
    assert list(prof.t_s) == pytest.approx(d["profile"]["t_s"]) and d["goal"] == "determine"
    assert out.with_suffix(".png").stat().st_size > 10_000
    assert d["software"]["pendulum_rig"]
    again = CliRunner().invoke(app, args)
    assert again.exit_code == 2 and "exists" in again.output
    # without --target: what the runs leave undetermined (the paper's runs: the rod's inertia)
    auto = CliRunner().invoke(app, ["design", *map(str, paths), "--duration", "6", "--families", "step",
                                    "--budget", "3", "--out", str(tmp_path / "auto.toml"), "--json", "-"])
    assert auto.exit_code == 0, auto.output
    line = next(ln for ln in auto.stderr.splitlines() if ln.startswith("not determined by the runs:"))
    assert "I_b" in line and json.loads(auto.stdout)["targets"][0]["name"] in line
    both = CliRunner().invoke(app, [*args[:-2], "--out", str(tmp_path / "b.toml"), "--report", str(out)])
    assert both.exit_code == 2 and "not both" in both.output
    (tmp_path / "bad.json").write_text("{not json")
    bad = CliRunner().invoke(app, ["design", *map(str, paths), "--report", str(tmp_path / "bad.json"),
                                   "--out", str(tmp_path / "c.toml")])
    assert bad.exit_code == 2 and "bad.json" in bad.output and "JSON" in bad.output
    assert not (tmp_path / "c.toml").exists()


def test_rig_design_tells_two_candidates_apart_from_a_report_and_says_what_the_pooled_diagnosis_needs(tmp_path):
    # the smallest report rig design reads: the last round's tie and each candidate's fitted values
    paths = [write_recording(tmp_path / f"r{u}.h5", rec) for u, rec in zip(U0, noisy_runs(P, 6.0, seed=5))]
    report = {"rounds": [{"base_effects": [], "ambiguous": ["air-drag", "pivot-stribeck"], "z_critical": 3.4,
                          "candidates": [{"name": "air-drag", "gain": 0.1, "params": {"c_a": 2e-6, "r_a": 0.1}},
                                         {"name": "pivot-stribeck", "gain": 0.1,
                                          "params": {"M_st": 2e-3, "v_st": 1.0}}]}]}
    (tmp_path / "report.json").write_text(json.dumps(report))
    out = tmp_path / "next.toml"
    r = CliRunner().invoke(app, ["design", *map(str, paths), "--report", str(tmp_path / "report.json"),
                                 "--duration", "6", "--families", "step", "--budget", "3", "--out", str(out)])
    assert r.exit_code == 0, r.output
    d = json.loads(out.with_suffix(".json").read_text())
    # each candidate against the other and against the model without either, which is never the truth
    assert d["goal"] == "discriminate" and sorted((s["truth"], s["rival"]) for s in d["separations"]) == [
        ("air-drag", "baseline"), ("air-drag", "pivot-stribeck"), ("pivot-stribeck", "air-drag"),
        ("pivot-stribeck", "baseline")]
    assert "each must also beat baseline" in r.output
    assert d["score"] == pytest.approx(min(s["z_paired"] for s in d["separations"]))
    assert d["pooled_need_z"] == pytest.approx(3.4 * 2.0)   # four runs pooled by Stouffer's rule
    if d["score"] < d["pooled_need_z"]:
        assert "expect it not to settle" in r.output
        assert d["pooled_need_duration_s"] == pytest.approx(6.0 * (6.8 / d["score"]) ** 2, rel=1e-6)


def test_the_pooled_need_scales_with_the_runs_and_the_duration_with_its_square():
    from pipeline.design import pooled_need

    assert pooled_need(10.0, 3, 3.0, 8.0) == pytest.approx((6.0, 8.0))      # enough already: the same duration
    assert pooled_need(3.0, 3, 3.0, 8.0) == pytest.approx((6.0, 32.0))      # half the z: four times the seconds
    assert pooled_need(float("nan"), 8, 3.0, 8.0) == (9.0, math.inf)


def test_a_parameter_at_its_bound_gets_a_note_that_its_standard_error_says_little():
    from pipeline.design.design import at_bound

    config = paper_fit_config()
    at_floor = Model("paper", paper_params().replace(I_b=1.05e-9), config)  # the fit's lower bound: 1e-9
    (note,) = at_bound(at_floor, ["I_b"])
    assert note.startswith("I_b = 1.05e-09 is at its lower bound (1e-09)")
    assert at_bound(Model("paper", paper_params(), config), ["I_b"]) == []
    assert at_bound(at_floor, ["K_M"]) == [], "only the targets asked for"
