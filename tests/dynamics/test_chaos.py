"""The 0-1 test against its naive form and against cases known from the literature."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from model.errors import RigError
from pipeline.dynamics.chaos import (mean_square_displacement, phi_on_circle, subsample,
                            translation_variables, wrap_angle, zero_one_test)


# ------------------------------------------------------------- references

def naive_msd_loops(x, c, n_cut):
    """M_c(n) from Eq. 10 with plain Python loops: the literal definition."""
    N = len(x)
    p = [0.0] * (N + 1)
    q = [0.0] * (N + 1)
    for j in range(1, N + 1):
        p[j] = p[j - 1] + x[j - 1] * math.cos(j * c)
        q[j] = q[j - 1] + x[j - 1] * math.sin(j * c)
    M = []
    for n in range(1, n_cut + 1):
        s = 0.0
        for j in range(1, N - n + 1):
            s += (p[j + n] - p[j]) ** 2 + (q[j + n] - q[j]) ** 2
        M.append(s / (N - n))
    return np.array(M)


def naive_msd(x, c, n_cut):
    """The same double sum, inner sum over j vectorised (as in Matthews' z1test.m)."""
    j = np.arange(1, len(x) + 1)
    p = np.cumsum(x * np.cos(j * c))
    q = np.cumsum(x * np.sin(j * c))
    N = len(x)
    return np.array([np.mean((p[n:] - p[:N - n]) ** 2 + (q[n:] - q[:N - n]) ** 2)
                     for n in range(1, n_cut + 1)])


def logistic(r, n, x0=0.3, burn=1000):
    x = x0
    for _ in range(burn):
        x = r * x * (1 - x)
    out = np.empty(n)
    for i in range(n):
        x = r * x * (1 - x)
        out[i] = x
    return out


def logistic_lyapunov(r, x):
    """Lyapunov exponent of the logistic map along an orbit: mean log|f'(x)|."""
    return float(np.mean(np.log(np.abs(r * (1 - 2 * x)))))


def lorenz_rhs(t, y, rho):
    return [10.0 * (y[1] - y[0]), y[0] * (rho - y[2]) - y[1], y[0] * y[1] - 8.0 / 3.0 * y[2]]


@pytest.fixture(scope="module")
def lorenz28():
    """The Lorenz (1963) flow at sigma=10, rho=28, beta=8/3, after a transient of 100."""
    sol = solve_ivp(lorenz_rhs, (0, 600), [1.0, 1.0, 1.0], args=(28.0,), method="DOP853",
                    rtol=1e-6, atol=1e-9, dense_output=True)
    return sol.sol


# ------------------------------------------------------- FFT against naive

def test_fft_msd_equals_the_literal_double_loop():
    rng = np.random.default_rng(3)
    x = 0.5 + rng.standard_normal(400)
    for c in (0.7, 1.9):
        ref = naive_msd_loops(list(x), c, 40)
        np.testing.assert_allclose(mean_square_displacement(x, c, 40), ref, rtol=1e-9, atol=0)


@pytest.mark.parametrize("series", ["periodic", "chaotic", "quasi-periodic", "noise+mean"])
def test_fft_msd_matches_naive_for_all_lags(series):
    n = np.arange(1, 10001)
    x = {"periodic": logistic(3.55, 10000),
         "chaotic": logistic(3.97, 10000),
         "quasi-periodic": np.cos(np.sqrt(2) * n) + np.cos(np.sqrt(3) * n),
         "noise+mean": 3.0 + np.random.default_rng(0).standard_normal(10000)}[series]
    cs = np.array([0.65, 1.0, 1.7, 2.5])
    fast = mean_square_displacement(x, cs, 1000)
    assert fast.shape == (4, 1000)
    for row, c in zip(fast, cs):
        ref = naive_msd(x, c, 1000)
        # relative to the scale of M_c: at lags where a periodic walk returns
        # almost exactly (M_c ~ 1e-9 of its maximum) both forms carry rounding
        # errors of eps * |z|^2, and an element-wise ratio would measure that
        assert np.max(np.abs(row - ref)) <= 1e-9 * np.max(np.abs(ref))


def test_translation_variables_are_eq9():
    x = np.random.default_rng(1).standard_normal(50)
    p, q = translation_variables(x, 1.0)
    j = np.arange(1, 51)
    assert p[-1] == pytest.approx(sum(x[i] * math.cos((i + 1) * 1.0) for i in range(50)))
    assert q[9] == pytest.approx(sum(x[i] * math.sin(j[i] * 1.0) for i in range(10)))


# --------------------------------------------------- cases from literature

def test_logistic_r355_is_regular():
    # r = 3.55 lies in the period-8 window of the logistic map, between the
    # period doublings at r = 3.5441 and 3.5644 (Strogatz, Nonlinear Dynamics
    # and Chaos, Sect. 10.2); Gottwald & Melbourne (SIAM J. Appl. Dyn. Syst. 8,
    # 2009) test K across r on this map.  Independent check of the fixture:
    # the Lyapunov exponent along the orbit is negative.
    x = logistic(3.55, 2000)
    assert logistic_lyapunov(3.55, x) < 0
    res = zero_one_test(x)
    assert abs(res.K) < 0.05
    assert res.warnings == []
    assert abs(zero_one_test(x, method="regression").K) < 0.05


def test_logistic_r397_is_chaotic():
    # r = 3.97: chaotic, with a positive Lyapunov exponent (Strogatz, Sect.
    # 10.5, Fig. 10.5.2); checked here along the orbit itself.
    x = logistic(3.97, 10000)
    assert logistic_lyapunov(3.97, x) > 0.2
    res = zero_one_test(x)
    assert res.K > 0.95
    assert res.warnings == []
    assert zero_one_test(x, method="regression").K > 0.9


def test_two_incommensurate_frequencies_are_regular():
    # Quasi-periodic x(n) = cos(sqrt2 n) + cos(sqrt3 n): p_c, q_c stay bounded
    # for every c off the two frequencies (Gottwald & Melbourne, Proc. R. Soc.
    # A 460, 2004; SIAM 2009), so K = 0.
    n = np.arange(1, 5001)
    res = zero_one_test(np.cos(np.sqrt(2) * n) + np.cos(np.sqrt(3) * n))
    assert abs(res.K) < 0.1


def test_lorenz_flow_sampled_coarsely_is_chaotic(lorenz28):
    # Lorenz (J. Atmos. Sci. 20, 1963) at rho = 28 is chaotic.  Sampled every
    # 0.25 time units (well below the oscillation period ~0.7, but not
    # oversampled by the reference check) the test gives K ~ 1.
    x = lorenz28(np.arange(100, 600, 0.25))[0]
    res = zero_one_test(x)
    assert res.K > 0.9
    assert not res.oversampled


def test_lorenz_successive_maxima_are_chaotic(lorenz28):
    # Lorenz's own discretisation (1963, Fig. 4): the successive maxima of z,
    # a Poincare-like sampling, as the section of this rig is.
    z = lorenz28(np.arange(100, 600, 0.005))[2]
    i = np.flatnonzero((z[1:-1] > z[:-2]) & (z[1:-1] >= z[2:])) + 1
    assert zero_one_test(z[i]).K > 0.9


def test_lorenz_oversampled_fails_and_says_so(lorenz28):
    # The trap Gottwald & Melbourne (2009) warn about: a flow sampled too
    # finely gives K ~ 0 even when chaotic.  The result must warn.
    x = lorenz28(np.arange(100, 200, 0.01))[0]
    res = zero_one_test(x)
    assert res.K < 0.5
    assert res.oversampled
    assert any("oversampled" in w and "coarsely" in w for w in res.warnings)


def test_lorenz_periodic_window_is_regular():
    # rho = 350: the Lorenz flow settles on a stable symmetric periodic orbit
    # (Sparrow, The Lorenz Equations, 1982, Ch. 7: stable for rho > ~313).
    sol = solve_ivp(lorenz_rhs, (0, 400), [1.0, 1.0, 1.0], args=(350.0,), method="DOP853",
                    rtol=1e-6, atol=1e-9, dense_output=True)
    res = zero_one_test(sol.sol(np.arange(100, 400, 0.1))[0])
    assert abs(res.K) < 0.1


# ------------------------------------------------------------ seed, result

def test_same_seed_same_result_other_seed_other_c():
    x = logistic(3.97, 3000)
    a, b = zero_one_test(x, seed=7), zero_one_test(x, seed=7)
    assert a.K == b.K
    np.testing.assert_array_equal(a.c, b.c)
    np.testing.assert_array_equal(a.K_c, b.K_c)
    other = zero_one_test(x, seed=8)
    assert not np.array_equal(other.c, a.c)
    assert abs(other.K - a.K) < 0.05


def test_result_carries_c_kc_and_pq():
    x = logistic(3.97, 2000)
    res = zero_one_test(x, n_c=37, c_pq=1.0)
    assert res.c.shape == res.K_c.shape == (37,)
    assert np.all((res.c > np.pi / 5) & (res.c < 4 * np.pi / 5))
    assert np.all(np.diff(res.c) >= 0)
    assert res.K == pytest.approx(np.median(res.K_c))
    assert res.n_cut == 200 and res.n_samples == 2000
    p, q = translation_variables(x, 1.0)
    np.testing.assert_array_equal(res.p, p)
    np.testing.assert_array_equal(res.q, q)
    fixed = zero_one_test(x, c=[1.1, 2.2])
    np.testing.assert_array_equal(fixed.c, [1.1, 2.2])


# ---------------------------------------------------------------- warnings

def test_constant_series_is_degenerate_not_a_number():
    res = zero_one_test(np.full(2000, 0.731))
    assert res.degenerate and not res.meaningful
    assert np.isnan(res.K) and np.all(np.isnan(res.K_c))
    assert any("degenerate" in w and "sample phi in time" in w for w in res.warnings)


def test_period1_section_series_at_encoder_resolution_is_degenerate():
    # a period-1 orbit seen once per revolution through a 4096-count encoder
    # with sub-count jitter: without the resolution it reads as noise (K ~ 1)
    step = 2 * np.pi / 4096
    rng = np.random.default_rng(2)
    x = np.round((0.4 + 0.3 * step * rng.standard_normal(2000)) / step) * step
    assert zero_one_test(x).K > 0.8        # the trap: noise looks chaotic
    res = zero_one_test(x, resolution=step)
    assert res.degenerate and np.isnan(res.K)


def test_too_short_warns():
    res = zero_one_test(logistic(3.97, 500))
    assert any(w.startswith("too short") for w in res.warnings)


def test_oversampled_sine_warns():
    n = np.arange(4000)
    res = zero_one_test(np.sin(2 * np.pi * n / 100))
    assert res.oversampled
    assert any("oversampled" in w for w in res.warnings)


def test_unwrapped_angle_drift_warns_and_wrapping_cures_it():
    # a chaotic angle that turns over now and then: unwrapped it drifts
    rng = np.random.default_rng(5)
    chaos = logistic(3.97, 4000) - 0.5
    turns = np.cumsum(rng.random(4000) < 0.01)
    phi = chaos + 2 * np.pi * turns
    res = zero_one_test(phi)
    assert any(w.startswith("drift") and "wrap_angle" in w for w in res.warnings)
    assert not any(w.startswith("drift") for w in zero_one_test(wrap_angle(phi)).warnings)


@pytest.mark.parametrize("bad, field", [
    (np.full(10, 1.0), "x"),
    (np.r_[np.ones(100), np.nan], "x"),
    (np.ones((10, 10)), "x"),
])
def test_bad_input_is_a_rig_error(bad, field):
    with pytest.raises(RigError) as e:
        zero_one_test(bad)
    assert e.value.field == field


def test_bad_method_is_a_rig_error():
    with pytest.raises(RigError, match="method"):
        zero_one_test(np.random.default_rng(0).random(100), method="slope")


# ----------------------------------------------------------------- helpers

def test_wrap_angle_lands_in_half_open_interval_and_keeps_the_angle():
    a = np.array([-3 * np.pi, -np.pi, -1.0, 0.0, np.pi, 7.5, 40 * np.pi + 0.1])
    w = wrap_angle(a)
    assert np.all((w > -np.pi) & (w <= np.pi))
    k = (a - w) / (2 * np.pi)
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)
    assert w[1] == pytest.approx(np.pi) and w[4] == pytest.approx(np.pi)
    w2 = wrap_angle(a, center_rad=2.0)
    assert np.all((w2 > 2.0 - np.pi) & (w2 <= 2.0 + np.pi))


def test_phi_on_circle_does_not_cut_an_orbit_near_the_top():
    phi = np.pi + 0.3 * np.sin(np.arange(200)) + 2 * np.pi * 3
    w = phi_on_circle(phi)
    assert np.ptp(w) == pytest.approx(np.ptp(phi), rel=1e-12)   # no 2 pi jumps
    assert np.ptp(wrap_angle(phi)) > 6                         # the +-pi cut splits it


def test_subsample_picks_samples_at_the_stated_step():
    t = np.arange(0, 10, 0.001)
    x = np.sin(t)
    ts, xs = subsample(t, x, 0.25)
    np.testing.assert_allclose(np.diff(ts), 0.25, rtol=1e-12)
    np.testing.assert_allclose(xs, np.sin(ts), atol=1e-6)
    np.testing.assert_allclose(xs[:4], x[[0, 250, 500, 750]], rtol=1e-12)
    with pytest.raises(RigError):
        subsample(t, x, -1)


def test_k_curves_are_the_test_on_prefixes_and_on_subsamples():
    from pipeline.dynamics.chaos import k_against_length, k_against_step
    x = logistic(3.97, 3000)
    K = k_against_length(x, [500, 3000], n_c=20)
    assert K[0] == zero_one_test(x[:500], n_c=20).K and K[1] == zero_one_test(x, n_c=20).K
    t = np.arange(3000) * 0.01
    K = k_against_step(t, x, [0.01, 0.02], n_c=20)
    assert K[0] == pytest.approx(zero_one_test(x, n_c=20).K, abs=1e-12)
    assert K[1] == pytest.approx(zero_one_test(x[::2], n_c=20).K, abs=1e-12)
