"""The compiled simulator against scipy, energy conservation, sections, profiles and batches."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from benchmarks.python_model import make_rhs
from model.equations import accelerations, derivative, energy
from model.errors import RigError
from model.integrate import PAPER_Y0, default_workers, map_threads, simulate, simulate_batch
from model.layout import pack
from model.params import paper_params
from model.voltage import VoltageProfile

P = paper_params()


def scipy_reference(params, u_of_t, y0, t_span, rtol=1e-12, atol=1e-12, events=None, breaks=()):
    """solve_ivp(DOP853) at tight tolerance, integrated piecewise between the profile's breaks."""
    p, _ = pack(params)

    def f(t, y):
        a = accelerations(y[0], y[1], y[2], y[3], 0.0, u_of_t(t), p)
        return [y[2], y[3], a[0], a[1]]

    edges = [t_span[0], *[b for b in breaks if t_span[0] < b < t_span[1]], t_span[1]]
    sols, y = [], np.asarray(y0, float)
    for lo, hi in zip(edges[:-1], edges[1:]):
        # evaluate u just inside the piece so a jump at 'lo' is taken from the right
        s = solve_ivp(lambda t, y: f(max(t, lo + 1e-15), y), (lo, hi), y, method="DOP853", rtol=rtol,
                      atol=atol, dense_output=True, events=events)
        sols.append(s)
        y = s.y[:, -1]
    return sols


def evaluate(sols, t):
    out = np.empty((4, len(t)))
    for s in sols:
        m = (t >= s.t[0]) & (t <= s.t[-1])
        out[:, m] = s.sol(t[m])
    return out


def test_compiled_rhs_matches_a_plain_python_transcription():
    rng = np.random.default_rng(3)
    for _ in range(200):
        y = np.concatenate([rng.uniform(-20, 20, 2), rng.uniform(-15, 15, 2)])
        u = rng.uniform(-12, 12)
        np.testing.assert_allclose(derivative(P, y, u), make_rhs(P, u)(0.0, y), rtol=1e-12, atol=1e-12)


# DOP853 in the slow suite: its kernel's first compile costs one to two minutes on a fresh machine (CI)
@pytest.mark.parametrize("method, tol", [("RK45", 1e-12), pytest.param("DOP853", 1e-11, marks=pytest.mark.slow)])
def test_energy_is_conserved_without_resistance_or_drive(method, tol):
    # The model's check: the equations must conserve energy when nothing drives or
    # damps them, so the integrator runs tight enough not to hide a 1e-9 drift.
    free = P.replace(C_O=0.0, M_O=0.0, c_s=0.0, T_S=0.0, c_B=0.0, M_B=0.0)
    y0 = (0.3, 0.5, 9.0, -4.0)
    r = simulate(free, u=0.0, y0=y0, t_span=(0.0, 10.0), rate_hz=500.0, method=method, rtol=tol, atol=tol)
    p, _ = pack(free)
    E = np.array([energy(np.array(s), p) for s in zip(r.theta, r.phi, r.theta_dot, r.phi_dot)])
    kinetic0 = E[0] - energy(np.array([y0[0], y0[1], 0.0, 0.0]), p)
    assert kinetic0 > 0.1  # a real motion: the crank turns many times
    assert abs(r.theta[-1] - r.theta[0]) > 16 * math.pi
    assert np.max(np.abs(E - E[0])) / abs(E[0]) < 1e-9


@pytest.fixture(scope="module")
def periodic_reference():
    return scipy_reference(P, lambda t: -10.8, PAPER_Y0, (0.0, 60.0))


@pytest.mark.parametrize("options", [{}, pytest.param(dict(method="DOP853", rtol=1e-10, atol=1e-10),
                                                     marks=pytest.mark.slow)], ids=["default", "DOP853"])
def test_periodic_run_matches_scipy_dop853_to_1e6_rad_over_60s(periodic_reference, options):
    sols = periodic_reference
    r = simulate(P, u=-10.8, t_span=(0.0, 60.0), **options)
    ref = evaluate(sols, r.t)
    assert r.success and r.t[-1] == pytest.approx(60.0)
    assert len(r.t) == int(60 * 3124) + 1
    assert np.max(np.abs(r.theta - ref[0])) < 1e-6
    assert np.max(np.abs(r.phi - ref[1])) < 1e-6
    assert np.max(np.abs(r.theta_dot - ref[2])) < 1e-5


def test_chaotic_run_agrees_pointwise_for_2s_and_in_its_statistics_after():
    T = 200.0
    sols = scipy_reference(P, lambda t: -9.0, PAPER_Y0, (0.0, T), rtol=1e-11, atol=1e-11)
    r = simulate(P, u=-9.0, t_span=(0.0, T), rate_hz=100.0)
    ref = evaluate(sols, r.t)
    early = r.t <= 2.0
    assert np.max(np.abs(r.theta[early] - ref[0][early])) < 1e-6
    assert np.max(np.abs(r.phi[early] - ref[1][early])) < 1e-6
    # After the trajectories part, the attractor's statistics must still agree: the
    # mean crank speed to 1 %; the spread of phi_dot, which varies by +-10 % from one
    # 40 s window to the next in chaos (turnovers come in bursts), to 15 %.
    late = r.t > 20.0
    speed, speed_ref = np.mean(r.theta_dot[late]), np.mean(ref[2][late])
    assert speed == pytest.approx(speed_ref, rel=0.01)
    assert np.std(r.phi_dot[late]) == pytest.approx(np.std(ref[3][late]), rel=0.15)
    assert np.max(np.abs(r.phi[late] - ref[1][late])) > 0.1  # they did part: this is chaos


@pytest.mark.parametrize("u0", [-10.8, 10.8])
def test_sections_are_where_theta_crosses_2pi_k_in_either_direction(u0):
    ev = lambda t, y: math.remainder(y[0], 2 * math.pi)  # noqa: E731  (zero at theta = 2 pi k)
    r = simulate(P, u=u0, t_span=(0.0, 20.0))
    sols = scipy_reference(P, lambda t: u0, PAPER_Y0, (0.0, 20.0))
    ref = evaluate(sols, r.sections.t)
    sec = r.sections
    assert len(sec) > 20
    np.testing.assert_array_equal(sec.theta, 2 * np.pi * sec.k)
    np.testing.assert_allclose(ref[0], sec.theta, atol=1e-7)  # the reference passes 2 pi k there too
    np.testing.assert_allclose(ref[1], sec.phi, atol=1e-6)
    np.testing.assert_allclose(ref[3], sec.phi_dot, atol=1e-5)
    step = np.diff(sec.k)
    assert np.all(step == (1 if u0 > 0 else -1))
    # one section per revolution travelled
    travelled = abs(r.theta[-1] - r.theta[0]) / (2 * math.pi)
    assert abs(len(sec) - travelled) <= 1.0
    assert ev(0, [sec.theta[0]]) == 0.0


def test_voltage_steps_and_ramps_follow_the_profile():
    prof = VoltageProfile((0.0, 3.0, 3.0, 6.0, 9.0), (-8.0, -8.0, -11.0, -11.0, -6.5))
    r = simulate(P, u=prof, t_span=(0.0, 12.0))
    sols = scipy_reference(P, prof, PAPER_Y0, (0.0, 12.0), breaks=prof.t_s)
    ref = evaluate(sols, r.t)
    assert np.max(np.abs(r.theta - ref[0])) < 1e-6
    assert np.max(np.abs(r.phi - ref[1])) < 1e-6
    np.testing.assert_allclose(r.voltage, prof(r.t))
    assert r.voltage[r.t < 3.0].max() == -8.0 and r.voltage[(r.t >= 3.0) & (r.t < 6.0)].min() == -11.0
    assert prof(7.5) == pytest.approx(-11.0 + 4.5 * 1.5 / 3.0)


def test_no_output_gives_the_same_steps_and_final_state():
    a = simulate(P, u=-9.5, t_span=(0.0, 30.0))
    b = simulate(P, u=-9.5, t_span=(0.0, 30.0), rate_hz=0.0)
    assert len(b.t) == 0 and b.nsteps == a.nsteps
    np.testing.assert_array_equal(a.y_final, b.y_final)
    np.testing.assert_array_equal(a.sections.phi, b.sections.phi)
    assert a.theta[-1] == a.y_final[0]


def test_continuing_from_y_final_matches_one_long_run():
    whole = simulate(P, u=-10.8, t_span=(0.0, 40.0), rate_hz=0.0)
    first = simulate(P, u=-10.8, t_span=(0.0, 20.0), rate_hz=0.0)
    second = simulate(P, u=-10.8, y0=first.y_final, t_span=(20.0, 40.0), rate_hz=0.0)
    np.testing.assert_allclose(second.y_final, whole.y_final, atol=1e-6)
    assert second.sections.t[0] > 20.0


def test_batch_equals_serial_runs():
    jobs = [dict(params=P, u=u, t_span=(0.0, 5.0), rate_hz=200.0) for u in (-11.0, -10.0, -9.0, -8.0)]
    batch = simulate_batch(jobs, workers=2)
    for job, res in zip(jobs, batch):
        one = simulate(**job)
        np.testing.assert_array_equal(res.phi, one.phi)
        np.testing.assert_array_equal(res.sections.t, one.sections.t)


def test_map_threads_keeps_the_order_runs_nested_calls_and_passes_errors_on():
    import threading
    import time as _time
    seen = set()

    def slow_square(i):
        seen.add(threading.get_ident())
        _time.sleep(0.002 * (i % 3))  # uneven work, so the threads finish out of order
        return i * i

    assert map_threads(slow_square, range(40), workers=2) == [i * i for i in range(40)]
    assert len(seen) == min(2, default_workers())  # the calling thread and one from the pool
    # a map inside a map runs in its thread: with a pool of one, a nested submit would wait forever
    assert map_threads(lambda k: sum(map_threads(slow_square, range(k), workers=2)), range(6), workers=2) == [
        sum(i * i for i in range(k)) for k in range(6)]

    done = []

    def fails_on_7(i):
        if i == 7:
            raise ValueError("seven")
        _time.sleep(0.01)
        done.append(i)
        return i

    with pytest.raises(ValueError, match="seven"):
        map_threads(fails_on_7, range(200), workers=2)
    assert len(done) < 100  # after the error the other thread took no new item
    done.clear()
    assert map_threads(fails_on_7, range(5), workers=2) == list(range(5))  # the pool still works


@pytest.mark.parametrize("kwargs, field", [
    (dict(t_span=(5.0, 1.0)), "t_span"),
    (dict(y0=(0.0, 0.0, 0.0)), "y0"),
    (dict(y0=(0.0, np.nan, 0.0, 0.0)), "y0"),
    (dict(rate_hz=-1.0), "rate_hz"),
    (dict(u="fast"), "u"),
])
def test_bad_arguments_are_refused(kwargs, field):
    with pytest.raises(RigError) as exc:
        simulate(P, **{"u": -9.0, **kwargs})
    assert exc.value.field == field


def test_counts_and_result_fields():
    r = simulate(P, u=-9.0, t_span=(0.0, 2.0))
    assert r.nfev > 6 * r.nsteps > 0
    assert r.theta.shape == r.phi.shape == r.theta_dot.shape == r.phi_dot.shape == r.t.shape
    assert r.extra.shape == (0, len(r.t))
    assert r.y0.tolist() == list(PAPER_Y0)
    np.testing.assert_allclose(np.diff(r.t), 1 / 3124.0)


def test_a_run_in_pieces_with_progress_joins_seamlessly():
    seen = []
    whole = simulate(P, u=-10.8, t_span=(0.0, 20.0))
    pieces = simulate(P, u=-10.8, t_span=(0.0, 20.0), progress=seen.append)
    assert seen[-1] == 1.0 and len(seen) == 50 and seen == sorted(seen)
    np.testing.assert_array_equal(pieces.t, whole.t)
    # both are within the integrator's accuracy (1e-6 rad) of the truth
    assert np.max(np.abs(pieces.theta - whole.theta)) < 1e-6
    assert np.max(np.abs(pieces.phi - whole.phi)) < 1e-6
    np.testing.assert_array_equal(pieces.sections.k, whole.sections.k)


def test_angles_only_output_is_the_same_run():
    full = simulate(P, u=-8.0, t_span=(0.0, 5.0))
    angles = simulate(P, u=-8.0, t_span=(0.0, 5.0), velocities=False)
    np.testing.assert_array_equal(angles.theta, full.theta)
    np.testing.assert_array_equal(angles.phi, full.phi)
    np.testing.assert_array_equal(angles.y_final, full.y_final)
    assert angles.theta_dot.size == 0 and angles.phi_dot.size == 0
