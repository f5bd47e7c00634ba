"""F_O of Eq. 8 against closed-form integrals and a naive numpy reference."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.fit.objective import combine, objective_of_series, run_integral
from pipeline.data.signals import AngleSeries, angle_series


def series(phi, omega, step=0.01, theta0=-np.pi / 2, direction=-1):
    """An AngleSeries built directly from values on the grid."""
    n = len(phi)
    return AngleSeries(theta_rad=theta0 + direction * step * np.arange(n), t_s=np.arange(n) * 1e-3,
                       phi_rad=np.asarray(phi, float), omega_f_rad_s=np.asarray(omega, float),
                       step_rad=step, theta0_rad=theta0, direction=direction, n_reached=n)


def test_closed_form_integral_of_a_periodic_residual():
    """phi residual A sin(3 s), speed residual c: I = (w_phi A^2 / 2 + w_omega c^2) L over whole periods."""
    step, A, c, w_phi, w_om = 0.01, 0.2, 0.7, 2.0, 0.5
    L = 2 * np.pi  # three whole periods of sin(3 s)
    n = int(round(L / step)) + 1
    step = L / (n - 1)
    s = step * np.arange(n)
    sim = series(A * np.sin(3 * s), -8.0 + c + 0 * s, step)
    exp = series(0 * s, -8.0 + 0 * s, step)
    expected = (w_phi * A**2 / 2 + w_om * c**2) * L
    assert run_integral(sim, exp, w_phi, w_om) == pytest.approx(expected, rel=1e-12)
    assert run_integral(exp, exp, w_phi, w_om) == 0.0


def test_objective_matches_a_naive_trapezoid_over_runs_of_different_length():
    rng = np.random.default_rng(4)
    sims, exps = [], []
    for n in (501, 1200, 77):
        exps.append(series(rng.normal(size=n), rng.normal(size=n)))
        sims.append(series(rng.normal(size=n), rng.normal(size=n)))
    w_phi, w_om = 1.0, 0.25
    integrals = [np.trapezoid(w_phi * (s.phi_rad - e.phi_rad) ** 2
                              + w_om * (s.omega_f_rad_s - e.omega_f_rad_s) ** 2, dx=e.step_rad)
                 for s, e in zip(sims, exps)]
    lengths = [0.01 * (n - 1) for n in (501, 1200, 77)]
    res = objective_of_series(sims, exps, w_phi, w_om)
    np.testing.assert_allclose(res.integrals_rad, integrals, rtol=1e-12)
    np.testing.assert_allclose(res.lengths_rad, lengths, rtol=1e-12)
    assert res.value == pytest.approx(sum(integrals) / sum(lengths), rel=1e-12)
    np.testing.assert_array_equal(res.multiplicities, [1, 1, 1])


def test_multiplicities_are_a_resample_of_the_runs():
    rng = np.random.default_rng(5)
    exps = [series(rng.normal(size=n), rng.normal(size=n)) for n in (300, 400, 500)]
    sims = [series(rng.normal(size=len(e)), rng.normal(size=len(e))) for e in exps]
    drawn = [0, 0, 2]  # run 0 twice, run 2 once
    by_list = objective_of_series([sims[i] for i in drawn], [exps[i] for i in drawn]).value
    by_mult = objective_of_series(sims, exps, multiplicities=[2, 0, 1])
    assert by_mult.value == pytest.approx(by_list, rel=1e-12)
    assert combine(by_mult.integrals_rad, by_mult.lengths_rad, [2, 0, 1]) == by_mult.value
    with pytest.raises(ValueError):
        combine(by_mult.integrals_rad, by_mult.lengths_rad, [0, 0, 0])
    with pytest.raises(ValueError):
        combine(by_mult.integrals_rad, by_mult.lengths_rad, [1, -1, 1])


def test_weights_scale_their_terms():
    rng = np.random.default_rng(6)
    sim, exp = series(rng.normal(size=200), rng.normal(size=200)), series(np.zeros(200), np.zeros(200))
    only_phi = run_integral(sim, exp, 1.0, 0.0)
    only_om = run_integral(sim, exp, 0.0, 1.0)
    assert run_integral(sim, exp, 3.0, 0.5) == pytest.approx(3.0 * only_phi + 0.5 * only_om, rel=1e-12)


@pytest.mark.parametrize("change", [dict(n=199), dict(step=0.02), dict(theta0=0.0), dict(direction=1)])
def test_series_on_different_grids_are_refused(change):
    args = dict(step=0.01, theta0=-np.pi / 2, direction=-1)
    n = change.pop("n", 200)
    args.update(change)
    with pytest.raises(ValueError, match="different grids"):
        run_integral(series(np.zeros(n), np.zeros(n), **args), series(np.zeros(200), np.zeros(200)))


def test_first_stage_on_real_series_is_the_prefix_integral():
    """The first-5-s objective of a simulation put on the cut recording's grid."""
    rate = 3124.0
    t = np.arange(0.0, 12.0, 1.0 / rate)
    theta = -np.pi / 2 - (9.0 * t - 2.7 * (1 - np.exp(-t / 0.3)))
    exp = angle_series(t, theta, 0.4 * np.sin(7.6 * t) * (1 - np.exp(-t)))
    cut = exp.first_seconds(5.0)
    t_sim = t[t <= 5.5]  # a short simulation with some margin
    sim = angle_series(t_sim, -np.pi / 2 - 1.02 * (9.0 * t_sim - 2.7 * (1 - np.exp(-t_sim / 0.3))),
                       0.38 * np.sin(7.6 * t_sim) * (1 - np.exp(-t_sim)),
                       theta0_rad=cut.theta0_rad, direction=cut.direction, n_points=len(cut))
    assert sim.n_reached == len(cut)  # the margin covers the cut grid
    assert cut.t_s[-1] <= 5.0 < exp.t_s[len(cut)]
    res = objective_of_series([sim], [cut])
    naive = np.trapezoid((sim.phi_rad - cut.phi_rad) ** 2 + (sim.omega_f_rad_s - cut.omega_f_rad_s) ** 2,
                         dx=cut.step_rad) / cut.length_rad
    assert res.value == pytest.approx(naive, rel=1e-12) and res.value > 0


def test_a_simulation_that_stalls_early_scores_worse_not_better():
    """On the recording's grid a stalled crank is scored over the whole recorded range."""
    rate = 3124.0
    t = np.arange(0.0, 6.0, 1.0 / rate)
    theta = -np.pi / 2 - 9.0 * (t - 0.3 * (1 - np.exp(-t / 0.3)))
    phi = 0.4 * np.sin(7.6 * t) * (1 - np.exp(-t))
    exp = angle_series(t, theta, phi)
    values = []
    for t_stall in (5.0, 3.0, 1.0, 0.2):
        th = np.where(t < t_stall, theta, np.interp(t_stall, t, theta))  # the crank stops at t_stall
        sim = angle_series(t, th, phi, theta0_rad=exp.theta0_rad, direction=exp.direction, n_points=len(exp))
        assert sim.n_reached < len(exp)
        values.append(objective_of_series([sim], [exp]).value)
    assert values == sorted(values) and values[0] > 0.1  # the earlier the stall, the worse
