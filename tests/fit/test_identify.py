"""pipeline.fit.identify: runs, the objective over recordings, the covariance, the fit's bookkeeping.

Expected values come from independent computations: the simulator called
directly and Eq. 8 summed with numpy, the definition of a bootstrap resample
as a list of runs, Monte Carlo for the covariance, the AR(1) formula for the
autocorrelation time.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from model.errors import RigError
from model.integrate import PAPER_Y0, simulate
from model.params import paper_params
from model.voltage import VoltageProfile
from pipeline.data.runs import parse_profile, prepare_run, profile_from_samples
from pipeline.fit.config import FittedParam, paper_fit_config
from pipeline.fit.identify import identify, polish
from pipeline.fit.least_squares import integrated_autocorrelation, residual_covariance
from pipeline.fit.objective import Objective
from pipeline.fit.space import with_values
from pipeline.data.recording import export_csv, import_csv
from pipeline.data.signals import angle_series
from tests.identify_helpers import PAPER_U0_V

CFG = paper_fit_config()


@pytest.fixture(scope="module")
def exact_runs(paper_recordings):
    """The paper's three runs, 3 s, exactly as simulated (no encoder)."""
    return [prepare_run(r, CFG, source=f"run{u}.h5") for r, u in zip(paper_recordings(3.0, counts=None), PAPER_U0_V)]


def naive_F_O(sims, exps, w_phi=1.0, w_omega=1.0):
    """Eq. 8 with numpy: sum of trapezoid integrals over the sum of the lengths."""
    num = sum(np.trapezoid(w_phi * (s.phi_rad - e.phi_rad) ** 2 + w_omega * (s.omega_f_rad_s - e.omega_f_rad_s) ** 2,
                           dx=e.step_rad) for s, e in zip(sims, exps))
    return num / sum(e.step_rad * (len(e) - 1) for e in exps)


def direct_series(params, u0, exp, t_end_s, rtol=1e-8):
    """A run simulated by hand (paper's initial state, a step u0) and put on the recording's grid."""
    r = simulate(params, u0, y0=PAPER_Y0, t_span=(0.0, t_end_s), rtol=rtol, atol=rtol)
    return angle_series(r.t, r.theta, r.phi, direction=exp.direction, theta0_rad=exp.theta0_rad,
                        n_points=len(exp))


# ---------------------------------------------------------------------------
# runs


def test_profile_from_samples_keeps_only_the_knots_and_reproduces_every_sample():
    t = np.arange(0, 2.0, 1 / 3124.0)
    truth = VoltageProfile((0.0, 0.7, 0.7, 1.2, 1.5), (-5.0, -5.0, -8.0, -8.0, -6.0), -5.0)
    u = truth(t)
    prof = profile_from_samples(t, u)
    assert len(prof.t_s) <= 8
    np.testing.assert_allclose(prof(t), u, atol=1e-12)
    assert prof.before_V == u[0]
    const = profile_from_samples(t, np.full(t.size, -9.0))
    assert const.u_V == (-9.0, -9.0) and const.before_V == -9.0


def test_parse_profile_reads_json_and_toml():
    step = VoltageProfile.step(-9.0)
    assert parse_profile(step.to_json()) == VoltageProfile((0.0,), (-9.0,), 0.0)
    assert parse_profile('[profile]\nkind = "step"\nu0_V = -8.5\n') == VoltageProfile.step(-8.5)
    assert parse_profile('kind = "ramp"\nu_start_V = -6\nu_end_V = -9\nt_start_s = 0\nt_end_s = 10\n') == \
        VoltageProfile.ramp(-6, -9, 0, 10)
    with pytest.raises(RigError) as err:
        parse_profile("{not json", source="x.h5")
    assert err.value.field == "voltage_profile" and err.value.path == "x.h5"
    with pytest.raises(RigError) as err:
        parse_profile('kind = "wobble"', source="x.h5")
    assert err.value.field == "voltage_profile.kind"


def test_an_imported_csv_gets_its_profile_from_the_samples_and_starts_at_rest(tmp_path, exact_runs):
    rec = exact_runs[1].recording
    export_csv(rec, tmp_path / "run.csv")
    imported = prepare_run(import_csv(tmp_path / "run.csv"), CFG, source="run.csv")
    assert exact_runs[1].profile_rule == "meta.voltage_profile"
    assert exact_runs[1].initial_rule == "meta.initial"
    assert imported.profile_rule.startswith("voltage_V samples")
    assert imported.initial_rule == "first sample, at rest"
    assert imported.initial == (rec.theta_rad[0], rec.phi_rad[0], 0.0, 0.0)
    # both rules reproduce the run: F_O at the true parameters is integration error only
    for run in (exact_runs[1], imported):
        obj = Objective([run], CFG, paper_params(), None)
        assert obj(obj.x0) < 1e-10  # integration error at the fit's 1e-8: ~2e-6 rad


def test_the_initial_state_read_by_the_encoders_is_corrected_for_fitted_offsets(exact_runs):
    # the initial state of a run, from meta.initial or the first sample, is what the encoders read
    # (docs/format.md): the physical start takes a fitted encoder offset off
    for run in (exact_runs[0], replace(exact_runs[0], initial_rule="first sample, at rest")):
        p = paper_params().with_effect("phi-offset", delta_phi=0.05).with_effect("theta-offset", delta_theta=-0.02)
        y0 = run.y0(p)
        assert y0[1] == pytest.approx(run.initial[1] - 0.05)
        assert y0[0] == pytest.approx(run.initial[0] + 0.02)
        assert run.y0(paper_params()) == run.initial


# ---------------------------------------------------------------------------
# the objective


def test_F_O_matches_the_simulator_called_directly_and_eq8_in_numpy(exact_runs):
    obj = Objective(exact_runs, CFG, paper_params(), None)
    p = paper_params().replace(K_M=paper_params().K_M * 1.02, r=paper_params().r * 0.97)
    x = obj.scaled(p)
    sims = [direct_series(p, u0, e, 3.5) for u0, e in zip(PAPER_U0_V, obj.exps)]
    assert obj(x) == pytest.approx(naive_F_O(sims, obj.exps), rel=1e-9)
    assert obj(x) > 1e-4   # the perturbation is seen


def test_a_bootstrap_resample_is_eq8_over_the_drawn_runs_and_simulates_only_those(exact_runs):
    obj = Objective(exact_runs, CFG, paper_params(), 2.0)
    x = obj.scaled(paper_params().replace(I_O=paper_params().I_O * 1.05))
    sims = [direct_series(obj.params_at(x), u0, e, 2.5) for u0, e in zip(PAPER_U0_V, obj.exps)]
    drawn = [0, 0, 2]  # multiplicities (2, 0, 1)
    before = obj.stats.simulations
    f = obj(x, np.array([2, 0, 1]))
    assert f == pytest.approx(naive_F_O([sims[i] for i in drawn], [obj.exps[i] for i in drawn]), rel=1e-9)
    assert obj.stats.simulations - before == 2
    # the full data at the same point simulate only the missing run; the same call again nothing
    obj(x)
    assert obj.stats.simulations - before == 3
    hits = obj.stats.cache_hits
    assert obj(x) == pytest.approx(naive_F_O(sims, obj.exps), rel=1e-9)
    assert obj.stats.simulations - before == 3 and obj.stats.cache_hits == hits + 3


def test_the_first_stage_compares_the_first_seconds(exact_runs):
    obj = Objective(exact_runs, CFG, paper_params(), 1.5)
    for run, e in zip(exact_runs, obj.exps):
        assert e.t_s[-1] <= 1.5 < run.series.t_s[len(e)]
        np.testing.assert_array_equal(e.phi_rad, run.series.phi_rad[:len(e)])


def test_failed_simulations_and_refused_parameters_give_inf(exact_runs):
    stiff = replace(CFG, max_steps_per_s=1.0)   # 103 steps for 3 s: the start from rest alone needs more
    obj = Objective(exact_runs, stiff, paper_params(), None)
    assert obj(obj.x0) == math.inf
    assert obj.stats.failures >= 1
    with pytest.raises(RigError, match="fails with the initial parameters") as err:
        identify(exact_runs, paper_params(), stiff)
    assert err.value.path in {r.source for r in exact_runs}
    # b1 allowed beyond the rod's length b: the model refuses such a vector, F_O is inf, nothing simulated
    wide = replace(CFG, fitted=tuple(FittedParam("b1", 1e-3, 0.5) if f.name == "b1" else f for f in CFG.fitted))
    obj = Objective(exact_runs, wide, paper_params(), None)
    x = obj.x0.copy()
    x[wide.names.index("b1")] = math.log(0.4 / paper_params().b1)
    assert obj(x) == math.inf and obj.stats.simulations == 0


def test_a_slow_simulation_is_continued_and_agrees_with_one_long_run(exact_runs):
    obj = Objective(exact_runs, CFG, paper_params(), None)
    p = paper_params().replace(K_M=paper_params().K_M * 0.97)  # slower: does not reach theta_f in time
    sims = obj.simulate_series([(p, i) for i in range(3)])
    assert obj.stats.extensions == 3
    for u0, e, s in zip(PAPER_U0_V, obj.exps, sims):
        assert s.n_reached == len(e)
        ref = direct_series(p, u0, e, 3.0 * 1.25)
        np.testing.assert_allclose(s.phi_rad, ref.phi_rad, atol=1e-6)
        np.testing.assert_allclose(s.omega_f_rad_s, ref.omega_f_rad_s, atol=1e-6)


def test_the_residual_vector_squares_to_F_O(exact_runs):
    obj = Objective(exact_runs, CFG, paper_params(), None)
    x = obj.scaled(paper_params().replace(c_B=paper_params().c_B * 1.3, K_M=paper_params().K_M * 1.01))
    (r,) = obj.residual_vectors([x])
    assert r @ r == pytest.approx(obj(x), rel=1e-12)
    assert sum(s.stop - s.start for _, _, s in obj.residual_layout()) == r.size


# ---------------------------------------------------------------------------
# covariance


def ar1(rng, n, a, sigma):
    e = rng.normal(0.0, sigma, n)
    out = np.empty(n)
    acc = 0.0
    for i in range(n):
        acc = a * acc + e[i]
        out[i] = acc
    return out


def test_integrated_autocorrelation_time_of_ar1():
    rng = np.random.default_rng(3)
    for a in (0.0, 0.5, 0.9):
        tau = integrated_autocorrelation(ar1(rng, 200_000, a, 1.0))
        assert tau == pytest.approx((1 + a) / (1 - a), rel=0.1)


def test_residual_covariance_matches_monte_carlo_with_correlated_noise():
    """Linear least squares with AR(1) noise in two blocks: predicted standard errors vs the actual spread."""
    rng = np.random.default_rng(7)
    n_b = 1500
    s = np.linspace(0, 1, n_b)
    J = np.vstack([np.column_stack([np.ones(n_b), s, np.sin(3 * s)]),
                   np.column_stack([0.5 * np.ones(n_b), np.cos(2 * s), s ** 2])])
    blocks = [slice(0, n_b), slice(n_b, 2 * n_b)]
    estimates, predicted = [], []
    for _ in range(300):
        noise = np.concatenate([ar1(rng, n_b, 0.8, 0.02), ar1(rng, n_b, 0.3, 0.05)])
        x_hat, *_ = np.linalg.lstsq(J, noise, rcond=None)
        r = noise - J @ x_hat
        cov, *_ = residual_covariance(J, r, blocks)
        estimates.append(x_hat)
        predicted.append(np.sqrt(np.diag(cov)))
    actual = np.std(estimates, axis=0)
    np.testing.assert_allclose(np.mean(predicted, axis=0), actual, rtol=0.2)
    # ignoring the correlation (tau = 1: the textbook sandwich) claims up to sqrt(9) = 3 times too much
    A_inv = np.linalg.inv(J.T @ J)
    B = sum(np.var(r[b]) * J[b].T @ J[b] for b in blocks)
    naive = np.sqrt(np.diag(A_inv @ B @ A_inv))
    assert (naive < 0.5 * actual).any()


def test_white_noise_gives_the_textbook_covariance_and_a_flat_direction_is_infinite():
    rng = np.random.default_rng(1)
    J = rng.normal(size=(4000, 3))
    r = rng.normal(0.0, 0.1, 4000)
    r -= J @ np.linalg.lstsq(J, r, rcond=None)[0]  # a residual at a least-squares minimum
    cov, *_ = residual_covariance(J, r, [slice(0, 4000)])
    textbook = (r @ r) / (4000 - 3) * np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(cov, textbook, rtol=0.15, atol=1e-12)
    J[:, 2] = 0.0   # a parameter the residual does not feel
    cov, svals, V, dir_se, _, _ = residual_covariance(J, r, [slice(0, 4000)])
    assert math.isinf(cov[2, 2]) and np.isfinite(cov[0, 0]) and math.isinf(dir_se[-1])


def test_the_polish_walks_back_to_the_parameters_of_an_exact_recording(exact_runs):
    """From 3 % off in six parameters, trust-region least squares on exact data finds the truth."""
    truth = paper_params()
    obj = Objective(exact_runs, CFG, truth, None, rtol=1e-10, atol=1e-10)
    start = with_values(truth, ["K_M", "C_O", "I_O", "r", "c_B", "M_O"],
                        [truth.K_M * 1.03, truth.C_O * 0.97, truth.I_O * 1.03, truth.r * 0.97, truth.c_B * 1.03,
                         truth.M_O * 0.97])
    result = polish(obj, obj.scaled(start), 30)
    assert result.accepted and result.f < 1e-3 * result.f_start
    values = obj.values_at(result.x)
    for name in ("K_M", "C_O", "I_O", "r"):
        k = CFG.names.index(name)
        assert values[k] == pytest.approx(getattr(truth, name), rel=1e-3), name
    # it never makes things worse: at the truth it keeps the start
    again = polish(obj, obj.x0, 3)
    assert again.f <= again.f_start


def test_a_run_is_analysed_up_to_the_final_switch_off():
    # rig acquire ends every run by setting 0 V; the rundown after it is left out, and a profile
    # that never switches off (a simulation) is analysed whole
    from pipeline.data.runs import prepare_run, switch_off_time
    from pipeline.data.simulation import simulate_recording

    P = paper_params()
    cfg = paper_fit_config()
    profile = VoltageProfile.steps([0.2, 3.0], [-8.0, 0.0])
    assert switch_off_time(profile) == 3.0
    assert switch_off_time(VoltageProfile.step(-8.0)) is None
    assert switch_off_time(VoltageProfile.steps([0.0, 1.0, 2.0], [-8.0, 0.0, -6.0])) is None  # 0 V, then on again
    run = prepare_run(simulate_recording(P, profile, 4.0), cfg)
    whole = prepare_run(simulate_recording(P, -8.0, 4.0), cfg)
    assert run.end_s == 3.0 and whole.end_s == pytest.approx(4.0, abs=1e-3)
    assert run.series.t_s[run.series.n_reached - 1] <= 3.0 < whole.series.t_s[whole.series.n_reached - 1]
    assert any("0 V for good" in n for n in run.notes)
