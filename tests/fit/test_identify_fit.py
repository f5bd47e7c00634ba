"""The identification end to end: recovery of the paper's parameters from its three runs, resume, seeds.

Recovery (issue 5): the paper's three runs (u0 = -10.8, -8.0, -6.5 V from
theta_0 = -pi/2, phi_0 = 0, at rest) simulated with the paper's parameters,
seen through a 4096-count encoder with one count of noise on both angles; the
fit starts 30 % off. The parameters the data determine must come back to
within a few percent, and every one that does not must be flagged by the
sensitivity analysis. The fast version fits a subset on 4 s runs with two
rounds per stage; the slow one is the paper's whole identification (14
parameters, 60 s, 800/200 iterations, K = 20).
"""
from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np
import pytest

from model.errors import RigError
from model.params import paper_params
from pipeline.fit.config import paper_fit_config
from pipeline.data.runs import prepare_run
from pipeline.fit.identify import checkpoint_paths, identify
from pipeline.fit.objective import Objective
from tests.identify_helpers import PAPER_U0_V, off_by, paper_runs

DETERMINED_RTOL = 0.05   # "within a few percent"
FLAG_BEYOND = 0.10       # an error larger than this must be flagged (the sensitivity's own limit, rse_limit)


def config_fitting(names, first_s, **restart):
    """The paper's config with only ``names`` fitted (the rest held) and a first stage of first_s seconds."""
    base = paper_fit_config()
    fitted = tuple(f for f in base.fitted if f.name in names)
    held = base.held + tuple(f.name for f in base.fitted if f.name not in names)
    stages = (replace(base.stages[0], duration_s=first_s), base.stages[1])
    return replace(base, fitted=fitted, held=held, stages=stages).with_restart(**restart)


def runs_of(recordings, cfg):
    return [prepare_run(r, cfg, source=f"run{u}.h5") for r, u in zip(recordings, PAPER_U0_V)]


def check_recovery(result, truth):
    """Determined parameters within DETERMINED_RTOL; every error beyond FLAG_BEYOND flagged. Returns the errors."""
    errors = {n: result.values[k] / getattr(truth, n) - 1 for k, n in enumerate(result.names)}
    flagged = set(result.undetermined)
    for name, err in errors.items():
        if name not in flagged:
            assert abs(err) < DETERMINED_RTOL, f"{name} is called determined but is off by {err:+.2%}"
        if abs(err) > FLAG_BEYOND:
            assert name in flagged, f"{name} is off by {err:+.2%} and not flagged"
    return errors


def test_fast_recovery_of_a_subset_flags_the_rod_inertia():
    truth = paper_params()
    names = ["K_M", "C_O", "I_O", "I_b", "r", "c_B"]
    cfg = config_fitting(names, 2.0, n_rounds=2, maxiter_full=300, maxiter_boot=80)
    runs = runs_of(paper_runs(4.0), cfg)
    result = identify(runs, off_by(truth, names, 0.3, seed=1), cfg)
    check_recovery(result, truth)
    # I_b (2.4e-6 kg m^2) enters through (a/b)^2 G^2 I_b next to I_O = 5e-3 kg m^2: invisible
    assert result.undetermined == ("I_b",)
    assert len(result.stages) == 2 and all(len(s.restart.rounds) == 2 for s in result.stages)
    assert result.stages[1].history[0].tolist() == [0, 1, 2]
    sens = result.sensitivity
    assert sens.singular_values[-1] < 1e-3 * sens.singular_values[0]
    weak = sens.weak_directions()
    assert weak and weak[0][1][0][0] == "I_b"
    assert np.isfinite(result.spread).all()
    assert result.params.K_M == result.values[0]
    assert result.f < 2 * result.stages[1].restart.f_step0  # the whole-run fit did not get worse


@pytest.fixture(scope="module")
def tiny(paper_recordings):
    """Three 2 s runs and a fit of three parameters with few iterations: the bookkeeping, not the accuracy."""
    cfg = config_fitting(["K_M", "C_O", "r"], 1.0, n_rounds=2, maxiter_full=25, maxiter_boot=10)
    runs = runs_of(paper_recordings(2.0), cfg)
    return cfg, runs, off_by(paper_params(), cfg.names, 0.1)


def same(a, b):
    np.testing.assert_array_equal(a.values, b.values)
    for sa, sb in zip(a.stages, b.stages):
        for ha, hb in zip(sa.history, sb.history):
            np.testing.assert_array_equal(ha, hb)


def test_a_stopped_fit_resumes_to_the_same_result(tmp_path, tiny):
    cfg, runs, init = tiny
    whole = identify(runs, init, cfg, checkpoint=tmp_path / "a")
    assert all(p.exists() for p in checkpoint_paths(tmp_path / "a", cfg))

    def stop_in_stage_2(p):
        if p.stage == 2 and p.progress.round == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        identify(runs, init, cfg, checkpoint=tmp_path / "b", progress=stop_in_stage_2)
    seen = []
    resumed = identify(runs, init, cfg, checkpoint=tmp_path / "b", resume=True, progress=seen.append)
    same(whole, resumed)
    # stage 1 was complete and stage 2 had step 0 and round 1: only round 2 is computed again
    assert resumed.stages[0].stats.calls == 0
    assert [(p.stage, p.progress.round) for p in seen] == [(1, 2), (2, 2)]
    assert seen[0].progress.f_best == whole.stages[0].restart.f
    # a checkpoint is not overwritten by accident, nor resumed for other data
    with pytest.raises(RigError, match="resume it, or start over"):
        identify(runs, init, cfg, checkpoint=tmp_path / "b")
    other = runs_of(paper_runs(2.0, seed=5), cfg)
    with pytest.raises(RigError, match="other data") as err:
        identify(other, init, cfg, checkpoint=tmp_path / "b", resume=True)
    assert err.value.field == "fingerprint"
    doc = json.loads(checkpoint_paths(tmp_path / "b", cfg)[1].read_text())
    assert len(doc["rounds"]) == 2


def test_a_fixed_seed_gives_the_same_fit_and_another_seed_other_resamples(tiny):
    cfg, runs, init = tiny
    a = identify(runs, init, cfg)
    b = identify(runs, init, cfg)
    same(a, b)
    c = identify(runs, init, cfg.with_restart(seed=1))
    mult = lambda r: [rd.multiplicities for s in r.stages for rd in s.restart.rounds]  # noqa: E731
    assert mult(a) == mult(b) != mult(c)


@pytest.mark.slow
def test_the_paper_identification_recovers_what_the_data_determine(capsys, tmp_path):
    """Sect. 3 in full: 14 parameters, 60 s runs, two stages of 800/200 iterations and K = 20 rounds."""
    truth = paper_params()
    cfg = paper_fit_config()
    runs = runs_of(paper_runs(60.0), cfg)
    t0 = time.perf_counter()
    result = identify(runs, off_by(truth, cfg.names, 0.3, seed=1), cfg, checkpoint=tmp_path / "fit")
    seconds = time.perf_counter() - t0
    np.save(tmp_path / "x.npy", Objective(runs, cfg, off_by(truth, cfg.names, 0.3, seed=1), None).scaled(result.params))
    f_truth = Objective(runs, cfg, truth, None, rtol=cfg.sens_rtol, atol=cfg.sens_rtol)(np.zeros(len(cfg.names)))
    with capsys.disabled():
        pol = result.polish
        print(f"\nwhole identification: {seconds:.0f} s (stages {[round(s.stats.total_s) for s in result.stages]} s, "
              f"polish {pol.seconds:.0f} s); F_O = {result.f:.5g} (at the truth {f_truth:.5g}; after the "
              f"paper's search {pol.f_start:.5g}; polish: {pol.iterations} Jacobians, {pol.message})")
        for k, name in enumerate(result.names):
            err = result.values[k] / getattr(truth, name) - 1
            nm = result.stages[-1].restart.x[k]
            nm = result.stages[-1].polish.x_start[k] if result.stages[-1].polish else nm
            nm = np.exp(nm) * result.initial[k] / getattr(truth, name) - 1  # all 14 are log-scaled
            print(f"  {name:6s} error {err:+8.3%} (Nelder-Mead alone {nm:+8.3%})  std.err. "
                  f"{result.sensitivity.rse[k]:8.3%}  bootstrap {result.spread_rel[k]:7.3%}  "
                  f"{'not determined' if name in result.undetermined else ''}")
    check_recovery(result, truth)
    assert "I_b" in result.undetermined


def test_an_encoder_read_at_the_edge_of_its_counts_is_fitted_as_the_phi_offset_effect():
    """Counts read as count * step: phi is half a count low; the phi-offset effect, fitted, finds it."""
    import math

    from pipeline.data.recording import Recording

    half = 0.5 * 2 * math.pi / 4096
    recs = [Recording(r.time_s, r.theta_rad - half, r.phi_rad - half, r.voltage_V, r.meta, r.theta_counts,
                      r.phi_counts) for r in paper_runs(3.0)]
    cfg = config_fitting(["K_M", "r"], 1.5, n_rounds=1, maxiter_full=150, maxiter_boot=40)
    cfg = cfg.with_effect("phi-offset")
    assert cfg.names[-1] == "effects.phi-offset.delta_phi"
    result = identify(runs_of(recs, cfg), off_by(paper_params(), ["K_M", "r"], 0.2), cfg)
    delta = result.params.effects["phi-offset"]["delta_phi"]
    se = result.sensitivity.se[-1]
    assert abs(delta + half) < max(3 * se, 0.1 * half)
    assert result.undetermined == ()   # 0.77 mrad known to ~0.06 mrad: determined on its 0.03 rad scale
    assert abs(result.params.K_M / paper_params().K_M - 1) < 0.01
