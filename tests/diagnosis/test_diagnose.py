"""The model diagnosis on runs with an effect hidden in them (short runs; tests_diagnose_slow.py: 60 s).

The runs are simulated with the effect switched on, quantised to a 4096-count
encoder with a little noise, and written as recordings that say nothing of the
model (``hide_model``): the diagnosis sees only what a rig's recording holds,
through the same code path as ``rig diagnose``.
"""
from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from model.errors import RigError
from model.params import load_params, paper_params
from pipeline.data.runs import prepare_run
from pipeline.diagnosis.diagnose import DiagnoseSettings, diagnose
from pipeline.diagnosis.motion import measured_motion, signature_scores
from pipeline.diagnosis.noise import remeasure
from pipeline.diagnosis.validation import HeldOut, paired_z
from pipeline.fit.config import paper_fit_config
from pipeline.data.recording import EncoderResolution, write_recording
from pipeline.data.signals import angle_series
from pipeline.data.simulation import simulate_recording
from rig.cli import app

P = paper_params()
CFG = paper_fit_config()
U0 = (-10.8, -8.0, -6.5)  # the paper's three identification runs


def hidden_runs(params, duration_s, noise_rad=1e-4, seed=0):
    """The paper's three runs on a rig with ``params``: 4096 counts, white noise before the counter."""
    rng = np.random.default_rng(seed)
    out = []
    for u in U0:
        rec = simulate_recording(params, u, duration_s, encoder=EncoderResolution(4096, 4096), hide_model=True)
        if noise_rad:
            q = 2 * math.pi / 4096
            th = rec.theta_rad + noise_rad * rng.standard_normal(len(rec))
            ph = rec.phi_rad + noise_rad * rng.standard_normal(len(rec))
            rec = replace(rec, theta_rad=(np.floor(th / q) + 0.5) * q, phi_rad=(np.floor(ph / q) + 0.5) * q,
                          theta_counts=None, phi_counts=None)
        assert rec.meta.params == ""  # nothing of the model in the file
        out.append(rec)
    return out


def write_runs(tmp_path, recs, tag):
    paths = []
    for u, rec in zip(U0, recs):
        path = tmp_path / f"{tag}{u}V.h5"
        write_recording(path, rec)
        paths.append(path)
    return paths


def test_signature_ranks_the_hidden_effect_first_on_the_true_baseline():
    recs = hidden_runs(P.with_effect("phi-offset", delta_phi=0.02), 6.0, noise_rad=0.0)
    runs = [prepare_run(r, CFG, source=str(u)) for r, u in zip(recs, U0)]
    scores = signature_scores(P, [measured_motion(r, 0.04, 4) for r in runs],
                              ["phi-offset", "guide-tilt", "crank-imbalance", "air-drag"])
    assert scores[0].effect == "phi-offset"
    assert scores[0].values["delta_phi"] == pytest.approx(0.02, rel=0.05)
    assert scores[0].explained > 3 * scores[1].explained  # guide-tilt shifts phi too, and comes second


def _held_out(point_f, step=0.01):
    exp = angle_series(np.arange(2000) / 100.0, -np.arange(2000) * 0.5, np.zeros(2000))
    return HeldOut(0, exp, exp, float(point_f.sum()), exp.length_rad, point_f)


def test_paired_z_sees_a_consistent_gain_and_not_noise():
    rng = np.random.default_rng(1)
    n = 99_000
    base = np.abs(rng.normal(1.0, 0.1, n)) * 1e-6
    better = base * 0.5
    z, gain = paired_z([_held_out(base)], [_held_out(better)])
    assert z > 20 and gain == pytest.approx(0.5)
    zs = [paired_z([_held_out(base)], [_held_out(np.abs(base + rng.normal(0, 2e-8, n)))])[0]
          for _ in range(20)]
    assert abs(np.mean(zs)) < 1.0 and np.std(zs) < 2.0  # a difference that is only noise: z ~ N(0, 1)


def test_paired_z_sees_a_model_better_in_every_revolution_while_the_other_drifts_off():
    """The model without an effect drifts from the recording, its residual growing a thousandfold over 14
    revolutions; the candidate's stays near the noise, lower in every revolution. The few largest differences
    must not set the scale (on raw differences this gave z ~ 2, docs/diagnose.md)."""
    rng = np.random.default_rng(3)
    exp = angle_series(np.arange(20_000) / 200.0, -np.arange(20_000) * 0.0046, np.zeros(20_000))
    n_rev = int(exp.length_rad / (2 * np.pi))
    per = len(exp) // n_rev
    growth = np.repeat(np.geomspace(5e-8, 5e-5, n_rev), per)
    grid = len(exp)
    base = np.abs(rng.normal(1.0, 0.3, grid)) * np.resize(growth, grid)
    better = np.abs(rng.normal(1.0, 0.3, grid)) * np.resize(np.repeat(np.geomspace(1e-8, 2e-7, n_rev), per), grid)

    def held(point):
        return HeldOut(0, exp, exp, float(point.sum()), exp.length_rad, point)

    assert n_rev >= 12
    z, gain = paired_z([held(base)], [held(better)])
    assert z > 3.5 and gain > 0.99, z   # above z_crit for four candidates; the raw differences gave 1.8
    # and a model no better than the other, drifting alike: no significance
    alike = np.abs(rng.normal(1.0, 0.3, grid)) * np.resize(growth, grid)
    assert abs(paired_z([held(base)], [held(alike)])[0]) < 3.0


def test_the_noise_floor_is_what_quantisation_does_to_the_model():
    recs = hidden_runs(P, 6.0, noise_rad=0.0)
    run = prepare_run(recs[1], CFG, source="-8V")
    rm = remeasure(run, CFG, P)
    exact = remeasure(prepare_run(simulate_recording(P, -8.0, 6.0), CFG, source="exact"), CFG, P)
    # the recording at the true parameters differs from the clean simulation as the re-measurement does
    resid = run.series.phi_rad - rm.clean.phi_rad
    assert np.sqrt(np.mean(resid ** 2)) == pytest.approx(rm.noise.phi_rad, rel=0.15)
    assert rm.noise.phi_rad == pytest.approx(2 * math.pi / 4096 / math.sqrt(12), rel=0.3)
    assert exact.noise.phi_rad < 1e-3 * rm.noise.phi_rad  # no encoder given, no noise found beyond it
    assert rm.extra_noise_rad == (0.0, 0.0)


@pytest.fixture(scope="module")
def tilt_case(tmp_path_factory):
    """A rig with its guide tilted by 0.01 rad, diagnosed through the CLI on 8 s runs.

    One round (``--max-causes 1``): the search for a second cause is the subject of the test of two effects.

    The start is off as an identification without the tilt leaves it (r and I_O took part of it up),
    so the refit, the paper's values as a second reference and the scan are all on the path.
    """
    from model.params import save_params

    tmp = tmp_path_factory.mktemp("tilt")
    paths = write_runs(tmp, hidden_runs(P.with_effect("guide-tilt", alpha=0.01), 8.0), "tilt")
    start = save_params(P.replace(r=1.1 * P.r, I_O=1.05 * P.I_O), tmp / "start.toml")
    result = CliRunner().invoke(app, ["diagnose", *map(str, paths), "--params", str(start),
                                      "--out", str(tmp / "diag"), "--refit", "2", "--max-causes", "1"])
    return tmp, paths, result


@pytest.mark.slow  # the whole catalogue on 8 s runs: four minutes on two cores (60 s runs: test_diagnose_slow.py)
def test_rig_diagnose_names_a_hidden_tilt_and_its_size(tilt_case):
    tmp, _, result = tilt_case
    assert result.exit_code == 0, result.output
    report = json.loads((tmp / "diag" / "report.json").read_text())
    assert report["cause"] == "guide-tilt"
    assert [c["name"] for c in report["causes"]] == ["guide-tilt"] and len(report["rounds"]) == 1
    assert report["causes"][0]["magnitude"] == report["magnitude"] and report["causes"][0]["gain_percent"] > 50
    cand = next(c for c in report["candidates"] if c["name"] == "guide-tilt")
    assert cand["magnitude"] == pytest.approx(0.01, rel=0.25)
    assert cand["params"]["alpha"] == cand["magnitude"]
    for key in ("candidates", "baseline_objective", "extended_objective", "gain_percent", "params_file",
                "unexplained"):
        assert key in report
    for c in report["candidates"]:
        assert {"name", "objective", "gain", "params", "magnitude"} <= set(c)
    assert report["extended_objective"] < report["baseline_objective"]
    assert report["gain_percent"] > 50
    assert report["unexplained"] is False
    ext = load_params(report["params_file"])
    assert ext.effects["guide-tilt"]["alpha"] == pytest.approx(0.01, rel=0.25)
    for fig in ("residuals", "signatures", "harmonics", "candidates", "models", "leftovers", "profiles"):
        assert (tmp / "diag" / f"{fig}.png").stat().st_size > 10_000
    assert "cause: guide-tilt" in result.output


def test_rig_diagnose_refuses_to_overwrite_and_bad_input(tmp_path):
    tmp = tmp_path
    paths = write_runs(tmp, hidden_runs(P, 3.0, noise_rad=0.0), "short")
    (tmp / "diag").mkdir()
    (tmp / "diag" / "report.json").write_text("{}\n")  # an earlier report
    runner = CliRunner()
    again = runner.invoke(app, ["diagnose", *map(str, paths), "--out", str(tmp / "diag")])
    assert again.exit_code == 2 and "exists" in again.output and "--force" in again.output
    one = runner.invoke(app, ["diagnose", str(paths[0]), "--out", str(tmp / "other")])
    assert one.exit_code == 2 and "at least two" in one.output
    bad = runner.invoke(app, ["diagnose", *map(str, paths), "--out", str(tmp / "other"), "--candidates", "gremlins"])
    assert bad.exit_code == 2 and "unknown effect" in bad.output
    assert not (tmp / "other" / "report.json").exists()


@pytest.mark.slow  # the whole catalogue on 8 s runs (60 s runs: test_diagnose_slow.py)
def test_no_hidden_effect_gives_no_cause():
    runs = [prepare_run(r, CFG, source=str(u)) for r, u in zip(hidden_runs(P, 8.0, seed=3), U0)]
    d = diagnose(runs, P, CFG, DiagnoseSettings(refit=2))
    assert d.cause is None and d.ambiguous == ()
    assert not d.unexplained
    assert d.extended == d.baseline.params
    for c in d.candidates:
        assert c.fit_z < d.z_critical or c.z < d.z_critical


@pytest.mark.slow  # two diagnoses of 8 s runs: three minutes on two cores
def test_phi_offset_and_guide_tilt_are_told_apart():
    """Both shift the pendulum's mean angle; only the tilt also pulls the slider along the guide."""
    for name, values in (("phi-offset", dict(delta_phi=0.01)), ("guide-tilt", dict(alpha=0.01))):
        runs = [prepare_run(r, CFG, source=str(u)) for r, u in zip(hidden_runs(P.with_effect(name, **values), 8.0), U0)]
        d = diagnose(runs, P, CFG, DiagnoseSettings(candidates=("phi-offset", "guide-tilt"), refit=2))
        assert d.cause == name, [(c.effect, c.z, c.gain) for c in d.candidates]
        assert d.candidate(name).magnitude == pytest.approx(0.01, rel=0.25)


def test_the_diagnosis_needs_two_runs_and_known_candidates():
    recs = hidden_runs(P, 3.0, noise_rad=0.0)
    run = prepare_run(recs[0], CFG, source="a")
    with pytest.raises(RigError, match="at least two"):
        diagnose([run], P, CFG)
    with pytest.raises(RigError, match="unknown effect"):
        diagnose([run, run], P, CFG, DiagnoseSettings(candidates=("gremlins",)))


def test_the_scan_grid_reaches_past_each_anchor_and_stays_in_bounds():
    from model.effects import effect_by_name
    from pipeline.diagnosis.screen import _headline_grid

    m = effect_by_name("crank-imbalance").param("m_e_e")
    grid = _headline_grid(m, [1e-5, m.default])
    assert grid == sorted(grid) and m.lower <= grid[0] and grid[-1] <= m.upper
    for anchor in (1e-5, m.default):  # a third below to ten times above each anchor
        assert min(grid) <= 0.3 * anchor * 1.001 and any(g >= 10 * anchor * 0.999 for g in grid)
    assert all(b > 1.2 * a for a, b in zip(grid, grid[1:]))  # near-duplicates merged
    tilt = effect_by_name("guide-tilt").param("alpha")
    signed = _headline_grid(tilt, [0.004])
    assert min(signed) < 0 < max(signed)  # a signed headline is tried with both signs


def test_rig_diagnose_reads_recordings_imported_from_csv(tmp_path):
    # another acquisition system's CSV: no stored profile or initial state, the voltage from its samples, no
    # encoder resolution (found in the data). One candidate: telling it from its near miss, the guide's tilt,
    # is test_diagnose_slow.py's
    from pipeline.data.recording import export_csv

    recs = hidden_runs(P.with_effect("phi-offset", delta_phi=0.03), 5.0)
    runner = CliRunner()
    imported = []
    for u, rec in zip(U0, recs):
        path = tmp_path / f"csv{u}V.h5"
        csv = path.with_suffix(".csv")
        export_csv(rec, csv)
        out = path.with_name(path.stem + "-imported.h5")
        assert runner.invoke(app, ["import", str(csv), str(out)]).exit_code == 0
        imported.append(out)
    result = runner.invoke(app, ["diagnose", *map(str, imported), "--out", str(tmp_path / "diag"),
                                 "--candidates", "phi-offset", "--max-causes", "1", "--json", "-"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)  # --json -: the report alone on standard output, the progress on stderr
    assert "cause: phi-offset" in result.stderr and not (tmp_path / "diag" / "report.json").exists()
    assert (tmp_path / "diag" / "extended.toml").exists()
    assert report["cause"] == "phi-offset"
    assert report["magnitude"] == pytest.approx(0.03, rel=0.25)


@pytest.mark.slow  # six minutes on a loaded 2-core machine
def test_two_hidden_effects_are_both_named_one_after_the_other():
    """A tilted guide and air drag at once: the tilt first, then, on the model with it, the drag.

    Two rounds at most here (that a round then names nothing and the search stops: the demo's test;
    three pairs with the stop, on longer runs: test_diagnose_slow.py).
    """
    hidden = P.with_effect("guide-tilt", alpha=0.01).with_effect("air-drag", c_a=2e-5, r_a=0.1)
    runs = [prepare_run(r, CFG, source=str(u)) for r, u in zip(hidden_runs(hidden, 6.0, seed=5), U0)]
    d = diagnose(runs, P, CFG, DiagnoseSettings(candidates=("phi-offset", "guide-tilt", "air-drag"), refit=2,
                                                max_causes=2))
    assert [c.name for c in d.causes] == ["guide-tilt", "air-drag"], [
        [(c.effect, round(c.z, 1), round(c.gain, 3)) for c in r.candidates] for r in d.rounds]
    tilt, drag = d.causes
    assert tilt.magnitude == pytest.approx(0.01, rel=0.25)
    assert drag.magnitude == pytest.approx(2e-5, rel=0.5)
    assert drag.gain_percent > 0 and drag.z > d.rounds[1].z_critical
    assert set(d.extended.effects) == {"guide-tilt", "air-drag"} and d.rounds[1].base_effects == ("guide-tilt",)
    assert not d.unexplained


def _candidate(effect, z, magnitude, se, run_gains=(0.5, 0.5, 0.5), f=1e-4, gain=0.5, fit_z=100.0):
    """A candidate as the decision sees it; fit_gain / fit_z = 1e-6, the noise's F_O standard deviation."""
    from pipeline.diagnosis.diagnose import Candidate
    from pipeline.diagnosis.fits import Fit
    from pipeline.diagnosis.motion import SignatureScore

    fit = Fit(effect, P, f, (), np.zeros(0), np.zeros(0), 1, 0.0)
    return Candidate(effect=effect, signature=SignatureScore(effect, 0.0, {}, ""), fit=fit, folds=(), held_out=(),
                     objective=1e-3, gain=gain, z=z, fit_gain=1e-6 * fit_z, fit_z=fit_z, magnitude=magnitude,
                     magnitude_se=se, fold_magnitudes=(), screen_gain=0.0, run_gains=run_gains)


def _three_held_out(level: float, n: int = 99_000) -> tuple[HeldOut, ...]:
    """Three left-out runs whose squared residual scatters around ``level`` at every grid point (the same
    scatter at every level: a lower level is better revolution by revolution)."""
    rng = np.random.default_rng(7)
    return tuple(_held_out(level * np.abs(rng.normal(1.0, 0.1, n)) * 1e-6) for _ in range(3))


def test_a_lead_that_rests_on_a_run_no_candidate_predicts_is_disputed_by_the_better_fit():
    """The case seen at 60 s with a tilt and air drag hidden: the imbalance more consistent on held-out runs
    (z 113.8 against 106.9), but -4045 % in total, and the tilt the better fit of all runs (docs/diagnose.md)."""
    from pipeline.diagnosis.diagnose import decide

    settings, names = DiagnoseSettings(), ["-10.8 V", "-8 V", "-6.5 V"]
    imb = replace(_candidate("crank-imbalance", 113.8, 8.8e-4, 1.2e-4, run_gains=(-41.6, 0.894, 0.954), gain=-40.4,
                             f=0.05, fit_z=212084.0), held_out=_three_held_out(0.9))
    # the tilt's F_O on all runs lower by the two fit_z's difference (noise sd 1e-6 in _candidate's units)
    tilt = replace(_candidate("guide-tilt", 106.9, 5.17e-3, 1.9e-5, run_gains=(-26.7, 0.877, 0.955), gain=-26.0,
                              f=0.05 - 1e-6 * (229330.0 - 212084.0), fit_z=229330.0),
                   held_out=_three_held_out(1.0))
    assert paired_z(tilt.held_out, imb.held_out)[0] > settings.tie_z  # no tie on held-out runs
    sd = 1e-6
    d = decide([tilt, imb], settings, names)
    assert d.cause is None and set(d.ambiguous) == {"crank-imbalance", "guide-tilt"}, d.notes
    assert any("-10.8 V predicted 4160 % worse" in n and "guide-tilt fit all runs better" in n for n in d.notes)
    # the same lead with a total held-out gain: the most consistent is named, as before
    d = decide([replace(tilt, gain=0.5), replace(imb, gain=0.6)], settings, names)
    assert d.cause == "crank-imbalance" and d.ambiguous == ()
    # a worse total, but no candidate fits better: named, with the note on the run it extrapolates to
    worse_fit = replace(tilt, fit=replace(tilt.fit, f=0.06))
    d = decide([worse_fit, imb], settings, names)
    assert d.cause == "crank-imbalance" and any("total held-out F_O is higher" in n for n in d.notes)
    # a better fit by less than tie_z noise standard deviations does not dispute
    close = replace(tilt, fit=replace(tilt.fit, f=imb.fit.f - 1.5 * sd))
    assert decide([close, imb], settings, names).cause == "crank-imbalance"


def test_a_lead_is_disputed_by_a_candidate_better_in_total_held_out_and_in_the_fit_even_if_less_consistent():
    """The case of rig demo --design on four runs: motor-inductance consistent (z 5.7, gain 37 %), the hidden
    pivot-stribeck better in total (76 %) and in the fit, but inconsistent (z 1.2: two left-out runs worse)."""
    from pipeline.diagnosis.diagnose import decide

    settings, names = DiagnoseSettings(), ["-10.8 V", "-8 V", "-6.5 V", "designed"]
    ind = _candidate("motor-inductance", 5.7, 0.03, 0.005, run_gains=(0.3, 0.4, 0.35, 0.4), gain=0.37, f=1e-4)
    stribeck = _candidate("pivot-stribeck", 1.2, 3e-3, 1e-4, run_gains=(-0.2, 0.9, -0.1, 0.95), gain=0.76,
                          f=1e-4 - 50e-6, fit_z=150.0)
    d = decide([stribeck, ind], settings, names)
    assert d.cause is None and set(d.ambiguous) == {"motor-inductance", "pivot-stribeck"}, d.notes
    assert any("total held-out gain (37 %) is below theirs" in n for n in d.notes), d.notes
    # better in the fit but not in total on held-out runs: the consistent one is named
    assert decide([ind, replace(stribeck, gain=0.2)], settings, names).cause == "motor-inductance"
    # better in total but not in the fit: named too
    assert decide([replace(stribeck, fit=replace(stribeck.fit, f=1.1e-4)), ind], settings, names).cause == \
        "motor-inductance"
    # a rival the noise cannot tell from nothing on all runs does not dispute
    assert decide([replace(stribeck, fit_z=2.0), ind], settings, names).cause == "motor-inductance"


def test_the_larger_z_does_not_win_against_a_candidate_far_better_head_to_head():
    """Seen at 60 s with an imbalance hidden: the tilt gains 0.6 % in every revolution (z 24.0), the imbalance
    99.99 % (z 22.8); head to head the imbalance is far the better, so it is named, not tied with the tilt."""
    from pipeline.diagnosis.diagnose import decide

    settings, names = DiagnoseSettings(), ["-10.8 V", "-8 V", "-6.5 V"]
    tilt = replace(_candidate("guide-tilt", 24.0, 1e-3, 1e-5, gain=0.006, f=1e-4),
                   held_out=_three_held_out(0.994))
    imb = replace(_candidate("crank-imbalance", 22.8, 5e-4, 1e-6, gain=0.9999, f=1e-8, fit_z=1e5),
                  held_out=_three_held_out(1e-4))
    d = decide([imb, tilt], settings, names)
    assert d.cause == "crank-imbalance" and d.ambiguous == (), d.notes
    # alike head to head: still a tie, whichever has the larger z
    close = replace(imb, gain=0.006, held_out=_three_held_out(0.994), fit=tilt.fit)
    d = decide([close, tilt], settings, names)
    assert d.cause is None and set(d.ambiguous) == {"guide-tilt", "crank-imbalance"}, d.notes


def test_a_tie_is_settled_by_the_round_after_it_only_when_held_out_runs_and_fit_agree():
    """Seen at 60 s with a tilt and air drag hidden: the tilt and the imbalance tie; from the tilt the next round
    names the drag (F_O 2.8e-7), from the imbalance phi-offset (8.4e-5), and the first pair predicts the held-out
    runs better at z 10.8 (docs/diagnose.md)."""
    from pipeline.diagnosis.diagnose import Round, settle_tie

    settings, sd = DiagnoseSettings(), 1e-6

    def cand(effect, f, level):
        return replace(_candidate(effect, 10.0, 1.0, 0.1, f=f), held_out=_three_held_out(level))

    def rnd(cause, *cands, ambiguous=()):
        return Round((), 1.0, tuple(cands), cause, ambiguous, 3.4)

    tied = rnd(None, cand("guide-tilt", 7e-5, 1.0), cand("crank-imbalance", 7.1e-5, 0.9),
               ambiguous=("crank-imbalance", "guide-tilt"))
    after_tilt = rnd("air-drag", cand("air-drag", 2.8e-7, 0.01))
    after_imb = rnd("phi-offset", cand("phi-offset", 8.4e-5, 0.5))
    winner, note = settle_tie(tied, {"crank-imbalance": after_imb, "guide-tilt": after_tilt}, sd, settings)
    assert winner == "guide-tilt", note
    assert "guide-tilt then air-drag" in note and "crank-imbalance then phi-offset" in note
    # the better fit, but the held-out runs do not bear it out: the tie stands
    worse_held_out = rnd("air-drag", cand("air-drag", 2.8e-7, 0.6))
    assert settle_tie(tied, {"crank-imbalance": after_imb, "guide-tilt": worse_held_out}, sd, settings)[0] is None
    # better on held-out runs, but the fits on all runs are alike (within tie_z noise standard deviations)
    close_fit = rnd("air-drag", cand("air-drag", 8.4e-5 - 1.5 * sd, 0.01))
    assert settle_tie(tied, {"crank-imbalance": after_imb, "guide-tilt": close_fit}, sd, settings)[0] is None
    # the best branch named nothing after the tie: looking ahead has shown nothing new
    nothing = rnd(None, cand("air-drag", 7e-5, 1.0))
    after_imb_worse = rnd("phi-offset", cand("phi-offset", 9e-5, 1.5))
    assert settle_tie(tied, {"crank-imbalance": after_imb_worse, "guide-tilt": nothing}, sd, settings)[0] is None
    # the imbalance alone names nothing more, the tilt's branch names the imbalance next and fits no better:
    # the tilt needs the imbalance, not the other way round (seen at 60 s with the imbalance hidden)
    imb_alone = rnd(None, cand("phi-offset", 7.1e-5, 0.9))
    tilt_then_imb = rnd("crank-imbalance", cand("crank-imbalance", 7.1e-5 + 0.3 * sd, 0.9))
    winner, note = settle_tie(tied, {"crank-imbalance": imb_alone, "guide-tilt": tilt_then_imb}, sd, settings)
    assert winner == "crank-imbalance" and "which need it" in note, note
    # unless the pair beats it: on the fit, or on held-out runs
    tilt_then_imb_better = rnd("crank-imbalance", cand("crank-imbalance", 7.1e-5 - 5 * sd, 0.9))
    assert settle_tie(tied, {"crank-imbalance": imb_alone, "guide-tilt": tilt_then_imb_better}, sd, settings)[0] \
        is None
    tilt_then_imb_held = rnd("crank-imbalance", cand("crank-imbalance", 7.1e-5, 0.1))
    assert settle_tie(tied, {"crank-imbalance": imb_alone, "guide-tilt": tilt_then_imb_held}, sd, settings)[0] \
        is None


def test_a_cause_needs_a_size_the_fit_determines():
    from pipeline.diagnosis.diagnose import decide

    settings = DiagnoseSettings()
    names = ["a", "b", "c"]
    determined = decide([_candidate("air-drag", 10.0, 2e-5, 1e-7)], settings, names)
    assert determined.cause == "air-drag"
    # the case seen: a held-out gain with z above the critical value, a magnitude of 0.2 standard errors
    loose = decide([_candidate("air-drag", 4.3, 1.8e-8, 1e-7)], settings, names)
    assert loose.cause is None and loose.ambiguous == ()
    assert any("air-drag" in n and "not determined" in n for n in loose.notes)


def test_an_undetermined_best_candidate_withholds_the_name_and_does_not_break_its_tie():
    """Judged after the ties: the tie of three seen with a saturating motor (air drag best, undetermined) must
    stay a tie, not become the second best named alone."""
    from pipeline.diagnosis.diagnose import decide

    a = _candidate("air-drag", 60.0, 2.0e-6, 8.6e-7)
    b = _candidate("crank-imbalance", 52.0, 2.9e-4, 2.1e-5)
    same = decide([a, b], DiagnoseSettings(tie_z=1e9), ["a", "b", "c"])  # everything ties
    assert same.cause is None and set(same.ambiguous) == {"air-drag", "crank-imbalance"}


def test_a_run_that_parts_from_the_model_is_cut_where_its_motion_stops_being_predictable_or_left_out():
    """A run that settles at -6.5 V and then steps into the chaotic band parts from a model 0.01 % off in K_M
    some seconds after the step: it is cut where a twin of the model's motion one encoder count away has drifted
    GROWTH counts off, before the parting (the seconds of exponential growth are not compared). A run from rest
    into the chaotic band is unpredictable within a few revolutions, and one whose pendulum encoder slips by
    0.7 rad after 0.1 s parts at once: both left out, unless two runs would not remain."""
    from model.voltage import VoltageProfile
    from pipeline.data.noise import recording_steps
    from pipeline.diagnosis.validation import MIN_REVOLUTIONS, cut_where_parted, predict, predictable_seconds

    def run(u, seconds, slip_rad=0.0, name=None):
        rec = simulate_recording(P, u, seconds, encoder=EncoderResolution(4096, 4096), hide_model=True)
        rec = replace(rec, phi_rad=rec.phi_rad + np.where(rec.time_s > 0.1, slip_rad, 0.0), theta_counts=None,
                      phi_counts=None)
        return prepare_run(rec, CFG, source=name or f"{u} V")

    periodic, off = run(-6.5, 8.0), run(-8.0, 8.0, slip_rad=0.7)
    late = run(VoltageProfile.steps((0.0, 6.0), (-6.5, -9.6)), 25.0, name="step to -9.6 V")
    from_rest = run(-9.6, 20.0)
    model = P.replace(K_M=P.K_M * 1.0001)
    runs, notes = cut_where_parted([periodic, late, from_rest, off], model, CFG, 0.5)
    assert len(runs) == 2 and runs[0] is periodic, notes
    cut = runs[1]
    h = predict(late, 1, CFG, model)
    t_part = float(h.exp.t_s[np.flatnonzero(np.abs(h.exp.phi_rad - h.sim.phi_rad) > 0.5)[0]])
    horizon = predictable_seconds(late, CFG, model, h.sim, recording_steps(late.recording)[1])
    assert 6.0 < horizon < t_part - 0.5, (horizon, t_part)
    assert cut.series.t_s[-1] == pytest.approx(horizon, abs=0.01)
    assert cut.series.length_rad >= MIN_REVOLUTIONS * 2 * math.pi
    assert any("step to -9.6 V" in n and "predictable for" in n and "only the first" in n for n in notes), notes
    assert any(n.startswith("-9.6 V") and "left out" in n for n in notes), notes
    assert any(n.startswith("-8.0 V") and "left out" in n for n in notes), notes
    # with only two runs, the one that parts at once is kept whole, and the note says so
    runs, notes = cut_where_parted([periodic, off], model, CFG, 0.5)
    assert [r is s for r, s in zip(runs, (periodic, off))] == [True, True]
    assert any("kept whole" in n and "poor" in n for n in notes), notes


def test_the_summary_says_a_first_cause_was_withdrawn_for_the_terms_found():
    from types import SimpleNamespace

    from pipeline.diagnosis.diagnose import Round
    from pipeline.diagnosis.report import summary_lines

    d = SimpleNamespace(baseline=SimpleNamespace(f=1e-4), baseline_objective=1e-3, candidates=(), cause=None,
                        ambiguous=(), causes=(), z_critical=3.4, discovery=None, unexplained=False, notes=(),
                        rounds=(Round((), 1e-3, (), "crank-imbalance", (), 3.4), Round(("crank-imbalance",), 1e-4,
                                                                                      (), None, (), 3.5)))
    lines = summary_lines(d)
    assert any("crank-imbalance, named first, withdrawn" in line for line in lines), lines
    d.rounds = (Round((), 1e-3, (), None, (), 3.4),)
    assert any(line.startswith("no unmodelled effect found") for line in summary_lines(d))


def test_the_command_timing_alternative_moves_a_profile_read_from_samples_by_half_a_sample():
    """Steps at the samples, read back as ramps over the interval before: the fit with the profile half a sample
    later is the better one; a run with its stored profile has no such alternative."""
    from model.voltage import VoltageProfile
    from pipeline.diagnosis.fits import command_timing_fit, fit_model

    rec = simulate_recording(P, VoltageProfile.steps((0.0, 1.0, 2.0), (-7.0, -10.0, -8.0)), 3.0, rate_hz=500.0)
    read = prepare_run(replace(rec, meta=replace(rec.meta, voltage_profile="")), CFG, source="read")
    stored = prepare_run(rec, CFG, source="stored")
    assert command_timing_fit([stored], CFG, P, 4) is None
    as_read = fit_model([read], CFG, P, 4)
    timing = command_timing_fit([read], CFG, P, 4)
    (run,) = timing.runs
    assert timing.shift_samples == 0.5 and timing.fit.f < 0.01 * as_read.f, (timing.fit.f, as_read.f)
    assert run.profile.t_s[0] == 0.0 and run.profile.t_s[1:3] == pytest.approx((0.999, 1.001), abs=1e-9)


def test_the_noise_floor_of_a_model_slower_than_the_recording_does_not_fail():
    """A model whose crank turns slower reaches fewer of the recording's crank angles (NaN times beyond): its
    predictability horizon is still found (it raised on the NaN end time, seen on a 60 s run cut at its horizon)."""
    rec = simulate_recording(P, -8.0, 3.0, encoder=EncoderResolution(4096, 4096))
    run = prepare_run(rec, CFG, source="-8 V")
    rm = remeasure(run, CFG, P.replace(K_M=P.K_M * 0.8))
    assert rm is not None and not np.isfinite(rm.clean.t_s[-1])
    assert rm.predictable_s > 0.0


def test_the_profile_over_a_cause_magnitude_finds_a_fit_that_stopped_short_of_its_minimum():
    """Runs with an offset of phi hidden: the fit from the truth sits at the bottom of its profile; a fit held at a
    quarter of the offset (the valley a fit can stop in) is shown not to, and where the bottom lies."""
    from pipeline.diagnosis.diagnose import measure_noise
    from pipeline.diagnosis.fits import fit_model
    from pipeline.diagnosis.profile import magnitude_profile

    truth = P.with_effect("phi-offset", delta_phi=0.02)
    runs = [prepare_run(r, CFG, source=str(u)) for r, u in zip(hidden_runs(truth, 3.0), U0)]
    sd = measure_noise(runs, CFG, truth).objective_sd
    good = fit_model(runs, CFG, truth, 6, effect="phi-offset")
    prof = magnitude_profile(runs, CFG, good, "phi-offset", sd, 6, 2.0)
    assert prof.at_minimum and prof.deficit <= 2.0, (prof.magnitudes, prof.f, prof.fit_f, sd)
    assert len(prof.magnitudes) == 5 and prof.fit_magnitude in prof.magnitudes
    assert min(prof.f) == pytest.approx(prof.fit_f, rel=1e-3)
    # a fit whose offset did not move from a quarter of the truth (the rest fitted)
    short = fit_model(runs, CFG, P.with_effect("phi-offset", delta_phi=0.005), 6)
    prof = magnitude_profile(runs, CFG, replace(short, effect="phi-offset"), "phi-offset", sd, 6, 2.0)
    assert not prof.at_minimum and prof.best_magnitude == pytest.approx(0.01), (prof.magnitudes, prof.f)
    assert "did not reach its own minimum" in prof.describe()
    # the lowest point's parameters, from which the diagnosis refits the cause with everything free
    assert prof.best_params.effects["phi-offset"]["delta_phi"] == pytest.approx(0.01)
    again = fit_model(runs, CFG, prof.best_params, 6, effect="phi-offset")
    assert again.f < min(prof.f) and again.params.effects["phi-offset"]["delta_phi"] == pytest.approx(0.02, rel=0.1)


def test_a_run_through_the_chaotic_band_is_cut_at_its_horizon_even_where_it_does_not_part():
    """A voltage swept sinusoidally through the chaotic band (null data): the model's twin one count away diverges
    past the run's predictability horizon, and the run is cut there although it never parts by the limit; the
    -10.8 V step, whose twin drifts 2 counts off after 9.8 s but stays within a few, is kept whole."""
    from model.voltage import VoltageProfile
    from pipeline.diagnosis.validation import cut_where_parted

    sine = VoltageProfile.from_callable(lambda t: -8.5 + 2.0 * math.sin(2 * math.pi * 0.1 * t), (0.0, 20.0), 0.01)
    runs = []
    for name, prof in (("sine", sine), ("-10.8 V", VoltageProfile.step(-10.8))):
        rec = simulate_recording(P, prof, 20.0, rate_hz=500.0, encoder=EncoderResolution(4096, 4096),
                                 hide_model=True)
        runs.append(prepare_run(replace(rec, meta=replace(rec.meta, voltage_profile="")), CFG, source=name))
    cut, notes = cut_where_parted(runs, P, CFG, limit_rad=10.0)
    assert len(cut) == 2 and len(notes) == 1 and notes[0].startswith("sine: the model's motion is predictable"), notes
    assert "chaotic" in notes[0]
    assert 5.0 < cut[0].series.t_s[-1] < 12.0 and cut[1].series is runs[1].series


def test_held_out_runs_are_compared_up_to_the_horizon_of_the_motion():
    """The -10.8 V step's twin one count away drifts 2 counts off after 9.8 s (cut_where_parted keeps the run
    whole): held-out predictions of it end there, where a fold's small parameter errors start to grow as that
    difference does; the -6.5 V run has no horizon. A prediction compared up to an earlier end is compared with
    another on their common part alone."""
    from pipeline.diagnosis.validation import predictable_ends, run_gains

    runs = []
    for u in (-10.8, -6.5):
        rec = simulate_recording(P, u, 20.0, encoder=EncoderResolution(4096, 4096), hide_model=True)
        runs.append(prepare_run(rec, CFG, source=f"{u} V"))
    ends, notes = predictable_ends(runs, CFG, P)
    assert 5.0 < ends[0] < 15.0 and ends[1] is None, ends
    assert notes[0].startswith("-10.8 V: held-out predictions of it are compared over its first") and notes[1] is None
    exp = runs[0].series
    n = int(np.searchsorted(exp.t_s, ends[0], side="right"))
    # a candidate better than the model up to the horizon, and 100 times worse after it
    rng = np.random.default_rng(5)
    base = np.abs(rng.normal(1.0, 0.3, len(exp))) * 1e-6
    cand = base * np.where(np.arange(len(exp)) < n, 0.5, 100.0)
    whole = [HeldOut(0, exp, exp, float(p.sum()), exp.length_rad, p) for p in (base, cand)]
    assert paired_z([whole[0]], [whole[1]])[1] < -10
    cut = [h.until(ends[0]) for h in whole]
    assert len(cut[0].point_f) == n and cut[0].exp.t_s[-1] <= ends[0] < exp.t_s[n]
    z, gain = paired_z([whole[0]], [cut[1]])   # one side cut: the other is compared on the same part
    assert (z, gain) == paired_z(cut[:1], cut[1:]) and gain == pytest.approx(0.5) and z > 3
    assert run_gains([cut[0]], [whole[1]]) == (pytest.approx(0.5),)
    assert whole[0].until(None) is whole[0] and whole[0].until(exp.t_s[-1] + 1.0) is whole[0]


def test_the_diagnosis_on_two_cores_is_the_one_on_one():
    """A diagnosis does not depend on the cores it ran on: the simulations of a batch on two threads or one."""
    runs = [prepare_run(r, CFG, source=str(u)) for r, u in zip(
        hidden_runs(P.with_effect("phi-offset", delta_phi=0.05), 3.0, seed=5), U0)]
    settings = DiagnoseSettings(candidates=("phi-offset", "guide-tilt"), refit=2)
    one, two = (diagnose(runs, P, CFG, replace(settings, workers=w)) for w in (1, 2))
    assert one.cause == two.cause
    for a, b in zip(one.rounds, two.rounds):
        assert [(c.effect, c.fit.f, c.z, c.magnitude, c.fold_magnitudes) for c in a.candidates] == [
            (c.effect, c.fit.f, c.z, c.magnitude, c.fold_magnitudes) for c in b.candidates]
    assert [(s.effect, s.f) for s in one.screens] == [(s.effect, s.f) for s in two.screens]
    assert [c.profile.f for c in one.causes] == [c.profile.f for c in two.causes]
    assert len(one.rounds) == len(two.rounds) and one.extended_objective == two.extended_objective
