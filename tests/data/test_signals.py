"""The G_f filter and the angle-domain series, against analytic and naive references."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import linalg, signal

from model.errors import RigError
from pipeline.data.signals import (
    AngleSeries,
    angle_series,
    filter_coefficients,
    filter_speed,
    uniform_grid,
)

RATE_HZ = 3124.0
T_F = 0.1


def step_response(tau, T=T_F):
    """omega_f for a unit step in crank speed at tau = 0 (theta a unit ramp), from rest."""
    tau = np.asarray(tau, dtype=float)
    out = 1.0 - np.exp(-tau / T) * (1.0 + tau / T)
    return np.where(tau > 0.0, out, 0.0)


def naive_filter(t, theta, T=T_F, omega0=0.0):
    """omega_f(t_n) by superposing analytic step responses, one per linear segment (O(n^2))."""
    v = np.diff(theta) / np.diff(t)
    out = np.empty_like(t)
    for n, tn in enumerate(t):
        # a speed of omega0 before t[0], then v_k on [t_k, t_k+1]
        out[n] = omega0 * (1.0 - step_response(tn - t[0], T)) + np.sum(
            v * (step_response(tn - t[:-1], T) - step_response(tn - t[1:], T)))
    return out


def naive_resample(t, theta, phi, omega, step, theta0, direction, n_points):
    """First arrival at each grid angle by brute force: a Python loop over grid points."""
    s = direction * (theta - theta0)
    out = []
    for j in range(n_points):
        sg = j * step
        hit = np.flatnonzero(s >= sg)
        if hit.size == 0:
            out.append((np.nan, phi[-1], omega[-1]))
            continue
        k = hit[0]
        if k == 0:
            out.append((t[0], phi[0], omega[0]))
            continue
        w = (sg - s[k - 1]) / (s[k] - s[k - 1])
        out.append(tuple(x[k - 1] + w * (x[k] - x[k - 1]) for x in (t, phi, omega)))
    return np.array(out).T


# --- the filter -------------------------------------------------------------


def test_coefficients_are_the_exact_zoh_map():
    """e, a e, g1, g2 against the matrix exponential of the augmented system (Van Loan)."""
    dt = 1.0 / RATE_HZ
    A = np.array([[-1.0 / T_F, 0.0], [1.0 / T_F, -1.0 / T_F]])
    B = np.array([[1.0 / T_F], [0.0]])
    M = linalg.expm(np.block([[A, B], [np.zeros((1, 3))]]) * dt)
    Phi, Gamma = M[:2, :2], M[:2, 2]
    e, ae, g1, g2 = filter_coefficients(dt, T_F)
    np.testing.assert_allclose([Phi[0, 0], Phi[1, 1], Phi[1, 0], Phi[0, 1]], [e, e, ae, 0.0],
                               rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(Gamma, [g1, g2], rtol=1e-10)


def test_ramp_in_theta_gives_the_analytic_step_in_speed():
    """theta at rest, then a ramp of 9 rad/s from a grid time: omega_f = w (1 - e^-x (1 + x))."""
    t = np.arange(0.0, 2.0, 1.0 / RATE_HZ)
    t_on = t[500]
    w = -9.0
    theta = -np.pi / 2 + w * np.clip(t - t_on, 0.0, None)
    omega = filter_speed(theta, 1.0 / RATE_HZ, T_F)
    np.testing.assert_allclose(omega, w * step_response(t - t_on), rtol=0, atol=1e-11)
    assert omega[-1] == pytest.approx(w, abs=1e-5)  # settled to the crank speed after 18 T_f


def test_settled_initial_state_keeps_a_constant_speed():
    t = np.arange(0.0, 1.0, 1.0 / RATE_HZ)
    omega = filter_speed(3.0 + 7.5 * t, 1.0 / RATE_HZ, T_F, omega0_rad_s=7.5)
    np.testing.assert_allclose(omega, 7.5, rtol=1e-13)


def test_parabola_converges_at_second_order_to_the_continuous_response():
    """theta = c t^2 / 2: omega_f = c (t - 2T + (2T + t) e^{-t/T}) for the smooth input.

    The sampled parabola is only piecewise linear, so the error is the filtered
    sawtooth between the chords and the parabola: about c h^2 / (6 e T), and it
    must fall fourfold when h halves.
    """
    c = 4.0
    errors = []
    for rate in (500.0, 1000.0):
        h = 1.0 / rate
        t = np.arange(0.0, 1.5, h)
        omega = filter_speed(0.5 * c * t**2, h, T_F)
        exact = c * (t - 2 * T_F + (2 * T_F + t) * np.exp(-t / T_F))
        err = np.abs(omega - exact).max()
        assert err < c * h**2 / T_F
        errors.append(err)
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=0.05)


def test_random_piecewise_linear_input_matches_superposed_step_responses():
    rng = np.random.default_rng(1)
    t = np.arange(400) / RATE_HZ
    theta = np.cumsum(rng.normal(0.0, 0.01, t.size))
    for omega0 in (0.0, -3.0):
        omega = filter_speed(theta, 1.0 / RATE_HZ, T_F, omega0_rad_s=omega0)
        np.testing.assert_allclose(omega, naive_filter(t, theta, omega0=omega0), rtol=0, atol=1e-10)


def test_matches_scipy_lsim_with_first_order_hold():
    """lsim interpolates its input linearly, so it solves the same problem (from rest)."""
    t = np.arange(0.0, 5.0, 1.0 / RATE_HZ)
    theta = -np.pi / 2 - (9.0 * t - 2.0 * (1 - np.exp(-t))) + 0.3 * np.sin(7.6 * t) * t
    # zero state of lsim's realisation is "at rest" only for zero input: feed theta - theta[0]
    _, y, _ = signal.lsim(([1.0, 0.0], [T_F**2, 2 * T_F, 1.0]), theta - theta[0], t)
    omega = filter_speed(theta, 1.0 / RATE_HZ, T_F)
    np.testing.assert_allclose(omega, y, rtol=0, atol=1e-9 * np.abs(y).max())


def test_non_uniform_time_is_interpolated_onto_a_uniform_grid():
    rng = np.random.default_rng(2)
    n = 3000
    t = np.arange(n) / RATE_HZ + rng.uniform(-0.3, 0.3, n) / RATE_HZ
    t[0] = 0.0
    w = 8.0
    theta, phi = w * t, np.sin(t)
    t0, dt, theta_u, phi_u = uniform_grid(t, theta, phi)
    grid = t0 + dt * np.arange(theta_u.size)
    assert dt == pytest.approx((t[-1] - t[0]) / (n - 1))
    assert grid[-1] <= t[-1] + 1e-12
    np.testing.assert_allclose(theta_u, w * grid, atol=1e-12)  # linear stays exact
    omega = filter_speed(theta_u, dt, T_F)
    np.testing.assert_allclose(omega, w * step_response(grid), atol=1e-10)
    # an explicit rate gives that spacing
    _, dt2, theta2, _ = uniform_grid(t, theta, phi, rate_hz=1000.0)
    assert dt2 == pytest.approx(1e-3) and theta2.size == int((t[-1] - t[0]) * 1000) + 1


def test_uniform_time_passes_through_untouched():
    t = 0.5 + np.arange(1000) / RATE_HZ
    theta, phi = np.linspace(0, 3, 1000), np.zeros(1000)
    t0, dt, theta_u, phi_u = uniform_grid(t, theta, phi)
    assert t0 == 0.5 and dt == pytest.approx(1 / RATE_HZ, rel=1e-12)
    assert theta_u is theta


@pytest.mark.parametrize("bad, field", [
    (dict(t=np.r_[0.0, 0.1, 0.1, 0.3]), "t"),
    (dict(t=np.r_[0.0, 0.2, 0.1, 0.3]), "t"),
    (dict(t=np.r_[0.0, np.nan, 0.2, 0.3]), "t"),
    (dict(phi=np.r_[0.0, np.nan, 0.0, 0.0]), "phi"),
    (dict(theta=np.r_[0.0, 1.0, 2.0]), "theta"),
    (dict(t=np.r_[0.0]), "t"),
])
def test_bad_series_are_refused_naming_file_and_field(bad, field):
    args = dict(t=np.r_[0.0, 0.1, 0.2, 0.3], theta=np.r_[0.0, 1.0, 2.0, 3.0], phi=np.zeros(4))
    args.update(bad)
    with pytest.raises(RigError) as err:
        angle_series(args["t"], args["theta"], args["phi"], source="run1.h5")
    assert err.value.field == field and err.value.path == "run1.h5"
    assert "run1.h5" in str(err.value)


# --- the angle grid ---------------------------------------------------------


def test_monotone_forward_run_samples_phi_at_the_grid_angles():
    w, step = 9.0, 0.01
    t = np.arange(0.0, 3.0, 1.0 / RATE_HZ)
    theta, phi = 1.0 + w * t, np.sin(2.0 * t)
    s = angle_series(t, theta, phi, step_rad=step)
    assert s.direction == 1 and s.theta0_rad == 1.0 and s.n_reached == len(s)
    assert len(s) == int(np.floor(w * t[-1] / step + 1e-9)) + 1
    np.testing.assert_allclose(s.theta_rad, 1.0 + s.travelled_rad)
    np.testing.assert_allclose(s.t_s, s.travelled_rad / w, atol=1e-12)
    # linear interpolation of phi between samples: error <= dt^2/8 max|phi''|
    np.testing.assert_allclose(s.phi_rad, np.sin(2.0 * s.t_s), atol=4.0 / (8 * RATE_HZ**2))
    np.testing.assert_allclose(s.omega_f_rad_s, w * step_response(s.t_s), atol=1e-3)
    assert s.length_rad == pytest.approx(step * (len(s) - 1))


def test_backward_run_maps_to_travelled_angle():
    w, step = 9.0, 0.02
    t = np.arange(0.0, 3.0, 1.0 / RATE_HZ)
    fwd = angle_series(t, -np.pi / 2 + w * t, np.sin(2.0 * t), step_rad=step)
    bwd = angle_series(t, -np.pi / 2 - w * t, np.sin(2.0 * t), step_rad=step)
    assert bwd.direction == -1 and len(bwd) == len(fwd)
    np.testing.assert_allclose(bwd.theta_rad, -np.pi / 2 - bwd.travelled_rad)
    np.testing.assert_allclose(bwd.t_s, fwd.t_s, atol=1e-12)
    np.testing.assert_allclose(bwd.phi_rad, fwd.phi_rad, atol=1e-12)
    np.testing.assert_allclose(bwd.omega_f_rad_s, -fwd.omega_f_rad_s, atol=1e-9)  # speed keeps its sign
    assert bwd.omega_f_rad_s[-1] < -8.9


@pytest.mark.parametrize("direction", [1, -1])
def test_jittery_start_and_backswings_follow_the_first_arrival_rule(direction):
    """A crank that rocks at the start and swings back now and then, with encoder quantisation."""
    rng = np.random.default_rng(3 + direction)
    t = np.arange(0.0, 4.0, 1.0 / RATE_HZ)
    s_true = 3.0 * t - 2.5 * np.sin(4.0 * t) * np.exp(-t) + 0.4 * np.sin(11.0 * t)  # not monotone
    counts = 2 * np.pi / 4096
    theta = np.round((-np.pi / 2 + direction * s_true + rng.normal(0, 1e-3, t.size)) / counts) * counts
    phi = 0.3 * np.sin(7.6 * t)
    step = 0.01
    s = angle_series(t, theta, phi, step_rad=step)
    assert s.direction == direction
    omega = filter_speed(theta, 1.0 / RATE_HZ, T_F)
    ref = naive_resample(t, theta, phi, omega, step, theta[0], direction, len(s))
    np.testing.assert_allclose(s.t_s, ref[0], atol=1e-12)
    np.testing.assert_allclose(s.phi_rad, ref[1], atol=1e-12)
    np.testing.assert_allclose(s.omega_f_rad_s, ref[2], atol=1e-9)
    assert np.all(np.diff(s.t_s) >= 0)  # first arrivals come in order


def test_simulation_on_a_recordings_grid_holds_what_it_never_reached():
    t = np.arange(0.0, 1.0, 1.0 / RATE_HZ)
    theta = -np.pi / 2 - 2.0 * t  # reaches 2 rad of the 3 rad grid
    phi = 0.1 * t
    s = angle_series(t, theta, phi, step_rad=0.01, direction=-1, theta0_rad=-np.pi / 2, n_points=301)
    assert len(s) == 301 and s.n_reached == int(np.floor(2.0 * t[-1] / 0.01 + 1e-9)) + 1
    assert np.isnan(s.t_s[s.n_reached:]).all() and not np.isnan(s.t_s[: s.n_reached]).any()
    np.testing.assert_allclose(s.phi_rad[s.n_reached:], phi[-1])
    # going the wrong way: nothing reached beyond the start, all held, no error
    s2 = angle_series(t, theta, phi, step_rad=0.01, direction=1, theta0_rad=-np.pi / 2, n_points=50)
    assert s2.n_reached == 1 and np.allclose(s2.phi_rad[1:], phi[-1])


def test_a_start_ahead_of_theta0_counts_those_angles_as_reached_at_once():
    t = np.arange(0.0, 1.0, 1.0 / RATE_HZ)
    s = angle_series(t, 0.05 + 5.0 * t, np.cos(t), step_rad=0.01, theta0_rad=0.0)
    assert (s.t_s[:6] == 0.0).all() and s.t_s[6] > 0.0
    assert s.theta_rad[0] == 0.0


@pytest.mark.parametrize("theta, direction", [
    (np.full(2000, -np.pi / 2), None),                       # never moves
    (-np.pi / 2 + 0.004 * np.sin(np.arange(2000) / 50.0), None),  # jitters below one step
    (-np.pi / 2 - 0.01 * np.arange(2000), 1),                # moves, but only the other way
])
def test_a_run_that_does_not_move_is_refused(theta, direction):
    t = np.arange(theta.size) / RATE_HZ
    with pytest.raises(RigError, match="never moves a full grid step") as err:
        angle_series(t, theta, np.zeros_like(t), step_rad=0.01, direction=direction, source="run2.h5")
    assert err.value.field == "theta" and err.value.path == "run2.h5"


def test_first_seconds_is_the_series_of_the_run_stopped_there():
    t = np.arange(0.0, 12.0, 1.0 / RATE_HZ)
    theta = -np.pi / 2 - (9.0 * t - 2.7 * (1 - np.exp(-t / 0.3))) + 0.05 * np.sin(7.6 * t)
    phi = 0.4 * np.sin(7.6 * t) * (1 - np.exp(-t))
    full = angle_series(t, theta, phi)
    k = int(round(5.0 * RATE_HZ))
    short = angle_series(t[: k + 1], theta[: k + 1], phi[: k + 1])
    cut = full.first_seconds(t[k])
    assert isinstance(cut, AngleSeries) and len(cut) == len(short)
    for name in ("theta_rad", "t_s", "phi_rad", "omega_f_rad_s"):
        np.testing.assert_array_equal(getattr(cut, name), getattr(short, name))
    with pytest.raises(RigError, match="first 0.0001 s"):
        full.first_seconds(1e-4, source="run3.h5")


def test_time_running_backwards_is_refused():
    with pytest.raises(RigError, match="increasing") as err:
        angle_series(np.r_[0.3, 0.2, 0.1], np.r_[0.0, 1.0, 2.0], np.zeros(3), source="run1.h5")
    assert err.value.field == "t"
