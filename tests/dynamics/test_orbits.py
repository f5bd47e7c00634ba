"""Poincare points, spectra and the steady-state classifier on signals of known kind."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.optimize import brentq

from model.errors import RigError
from pipeline.dynamics.chaos import wrap_angle
from pipeline.dynamics.orbits import (classify_steady_state, poincare_points, power_spectrum,
                             summarize_spectrum)

ENCODER_STEP = 2 * np.pi / 4096      # rad, one count of a 4096-count encoder
RATE = 3124.0                         # Hz, the paper's sampling rate


# ------------------------------------------------------------ Poincare points

def analytic_motion():
    """A crank turning backwards with a ripple, and a pendulum swinging."""
    w, a, W = -9.0, 0.4, 2.3
    theta = lambda t: w * t + a * np.sin(W * t)               # noqa: E731
    theta_dot = lambda t: w + a * W * np.cos(W * t)           # noqa: E731
    phi = lambda t: 0.5 * np.sin(3.0 * t) + 0.2 * np.cos(7.6 * t)        # noqa: E731
    phi_dot = lambda t: 1.5 * np.cos(3.0 * t) - 1.52 * np.sin(7.6 * t)   # noqa: E731
    return theta, theta_dot, phi, phi_dot


def exact_crossings(theta, t0, t_end):
    """Crossing times of theta through -2 pi k, found with brentq on the formula."""
    out = []
    for k in range(-1, -int(10 * t_end / (2 * np.pi)) - 2, -1):
        f = lambda t: theta(t) - 2 * np.pi * k            # noqa: E731
        grid = np.linspace(t0, t_end, int(t_end * 50) + 1)
        s = np.sign(f(grid))
        for i in np.flatnonzero(s[:-1] != s[1:]):
            out.append((brentq(f, grid[i], grid[i + 1], xtol=1e-14), k))
    return sorted(out)


def test_poincare_points_match_the_exact_crossings():
    theta, theta_dot, phi, phi_dot = analytic_motion()
    t = np.arange(0.05, 20, 1 / RATE)
    sec = poincare_points(t, theta(t), phi(t), phi_dot(t), theta_dot(t))
    ref = exact_crossings(theta, t[0], t[-1])
    t_ref = np.array([r[0] for r in ref])
    assert len(sec) == len(ref)
    np.testing.assert_array_equal(sec.k, [r[1] for r in ref])
    np.testing.assert_allclose(sec.theta, 2 * np.pi * sec.k)
    # cubic Hermite in both theta and phi: errors of order h^4 ~ 1e-14
    np.testing.assert_allclose(sec.t, t_ref, atol=1e-9)
    np.testing.assert_allclose(sec.phi, phi(t_ref), atol=1e-9)
    # rates are interpolated linearly: error h^2/8 * max|second derivative|
    h = 1 / RATE
    np.testing.assert_allclose(sec.phi_dot, phi_dot(t_ref), atol=h ** 2 / 8 * 90 + 1e-12)
    np.testing.assert_allclose(sec.theta_dot, theta_dot(t_ref), atol=h ** 2 / 8 * 2.2 + 1e-12)


def test_poincare_points_without_theta_dot_use_linear_crossings():
    theta, _, phi, phi_dot = analytic_motion()
    t = np.arange(0.05, 20, 1 / RATE)
    sec = poincare_points(t, theta(t), phi(t), phi_dot(t))
    t_ref = np.array([r[0] for r in exact_crossings(theta, t[0], t[-1])])
    h = 1 / RATE
    # linear theta: the time error is at most h^2/8 * |theta''| / |theta'|
    assert np.max(np.abs(sec.t - t_ref)) <= h ** 2 / 8 * 2.2 / 8.0
    assert np.max(np.abs(sec.phi - phi(t_ref))) <= 2.5 * h ** 2 / 8 * 2.2 / 8.0 + 1e-9


def test_crossings_count_in_both_directions():
    t = np.linspace(0, 10, 10001)
    theta = 2 * np.pi + 0.5 * np.sin(2 * np.pi * t + 0.3)     # rocks across 2 pi
    sec = poincare_points(t, theta, np.cos(t), -np.sin(t))
    assert len(sec) == 20
    assert np.all(sec.k == 1)
    np.testing.assert_allclose(sec.t, np.arange(1, 21) * 0.5 - 0.3 / (2 * np.pi), atol=1e-6)
    assert np.all(np.sign(sec.theta_dot) == np.tile([-1, 1], 10))


def test_several_crossings_between_two_samples():
    t = np.arange(0, 5, 1.0)
    theta = 40.0 * t                                   # 6.4 multiples of 2 pi per step
    sec = poincare_points(t, theta, np.zeros_like(t), np.zeros_like(t))
    k = np.arange(1, int(160 / (2 * np.pi)) + 1)
    np.testing.assert_array_equal(sec.k, k)
    np.testing.assert_allclose(sec.t, 2 * np.pi * k / 40.0, rtol=1e-12)


def test_poincare_points_of_a_crank_that_crosses_no_multiple_are_empty():
    # seen: `rig compare --transient 0.2` on a 1 s acquisition, the crank still inside its first turn
    t = np.linspace(0.0, 1.0, 200)
    theta = -np.pi / 2 - 3.0 * t   # from -pi/2 to -3.6 rad: no multiple of 2 pi crossed
    sec = poincare_points(t, theta, np.zeros_like(t), np.zeros_like(t))
    assert len(sec) == 0 and sec.theta.shape == (0,)
    # one crossing still found beside it
    sec = poincare_points(t, theta + 3.0, np.zeros_like(t), np.zeros_like(t))
    assert len(sec) == 1 and sec.theta[0] == 0.0


def test_poincare_points_name_the_bad_field():
    t = np.arange(10.0)
    with pytest.raises(RigError) as e:
        poincare_points(t, t, t[:5], t)
    assert e.value.field == "phi"
    with pytest.raises(RigError) as e:
        poincare_points(t[::-1], t, t, t)
    assert e.value.field == "t"


# ----------------------------------------------------------------- spectra

def test_spectrum_finds_the_harmonics_of_a_period_3_signal():
    t = np.arange(0, 200, 1 / RATE)
    fc = 1.5                                            # Hz, crank frequency
    x = (np.sin(2 * np.pi * fc / 3 * t) + 0.5 * np.sin(2 * np.pi * fc * t + 1)
         + 0.2 * np.sin(2 * np.pi * 2 * fc / 3 * t)
         + 1e-3 * np.random.default_rng(0).standard_normal(t.size))
    sp = power_spectrum(x, RATE)
    # Parseval: the PSD integrates to the variance
    assert np.trapezoid(sp.psd, sp.f_hz) == pytest.approx(x.var(), rel=0.02)
    s = summarize_spectrum(sp, fc)
    np.testing.assert_allclose(np.sort(s.peaks_hz), [0.5, 1.0, 1.5], atol=0.05 * sp.rate_hz / sp.nperseg)
    assert s.harmonic_n == 3
    assert s.broadband_fraction < 0.01


def test_white_noise_has_no_peaks_and_is_broadband():
    rng = np.random.default_rng(1)
    for _ in range(5):
        s = summarize_spectrum(power_spectrum(rng.standard_normal(50_000), 100.0), 1.0)
        assert s.peaks_hz.size == 0 and s.broadband_fraction == 1.0


# ------------------------------------------------------ synthetic section data

def period_n_sections(n, N=1000, noise_rad=ENCODER_STEP, seed=0, near_top=False):
    """Section points of a period-n orbit seen through a 4096-count encoder.

    Cluster centres random in (phi, phi_dot / |theta_dot|), at least 30 noise
    standard deviations apart; Gaussian noise of ``noise_rad`` then phi
    quantised to encoder counts; phi unwrapped with random turnovers.
    """
    rng = np.random.default_rng(seed)
    sep = 30 * max(noise_rad, ENCODER_STEP)
    while True:
        cphi = rng.uniform(-np.pi, np.pi, n)
        if near_top:
            cphi[0] = np.pi - 1e-4              # straddles the +-pi cut
        cv = rng.uniform(-0.5, 0.5, n)
        d = np.hypot(wrap_angle(cphi[:, None] - cphi[None, :]), cv[:, None] - cv[None, :])
        if n == 1 or d[~np.eye(n, dtype=bool)].min() > sep:
            break
    k = np.arange(N)
    phi = cphi[k % n] + noise_rad * rng.standard_normal(N)
    phi = np.round(phi / ENCODER_STEP) * ENCODER_STEP + 2 * np.pi * rng.integers(-2, 3, N)
    omega = 9.0
    v = cv[k % n] + noise_rad * rng.standard_normal(N)
    return SimpleNamespace(phi=phi, phi_dot=omega * v, theta_dot=-omega * np.ones(N))


def test_too_few_sections_for_the_0_1_test_are_a_clear_error_unless_K_is_given():
    # 8 to 29 points passed the old minimum of 8, then the 0-1 test inside refused them with a message about
    # "x" (seen: a sweep with --revolutions 10 stopped after its first segment)
    few = period_n_sections(1, N=20, seed=0)
    with pytest.raises(RigError, match="20 section points.*at least 30") as e:
        classify_steady_state(few)
    assert e.value.field == "sections"
    assert classify_steady_state(few, K=0.0).kind == "periodic"    # K from elsewhere: 8 points are enough
    with pytest.raises(RigError, match="at least 8"):
        classify_steady_state(period_n_sections(1, N=7, seed=0), K=0.0)


@pytest.mark.parametrize("n", range(1, 17))
def test_period_n_is_found_through_encoder_noise(n):
    for seed in range(3):
        s = classify_steady_state(period_n_sections(n, seed=seed, near_top=(seed == 1)))
        assert (s.kind, s.period) == ("periodic", n), s.reason
        # period 1 rests on a noise-likeness statistic that itself scatters
        # by 1/sqrt(N); periods >= 2 on clusters 30 noise std apart
        assert s.confidence > (0.8 if n == 1 else 0.9)
        assert s.noise_rad < 3 * ENCODER_STEP


@pytest.mark.parametrize("n", [1, 5, 11])
def test_exact_period_n(n):
    s = classify_steady_state(period_n_sections(n, noise_rad=0.0))
    # quantisation alone: the points repeat exactly, to the count
    assert (s.kind, s.period, s.confidence) == ("periodic", n, 1.0)


def test_period_1_section_series_does_not_report_a_k():
    s = classify_steady_state(period_n_sections(1, noise_rad=0.5 * ENCODER_STEP))
    assert s.period == 1 and np.isnan(s.K)


def test_period_above_n_max_is_noted():
    s = classify_steady_state(period_n_sections(20))
    assert s.period is None and "period 20" in s.reason
    s = classify_steady_state(period_n_sections(20), n_max=24)
    assert s.period == 20


def torus_sections(w, N=1000, offset=0.0, seed=0):
    """Section points of a quasi-periodic orbit: a rotation by w on a closed curve."""
    rng = np.random.default_rng(seed)
    a = 2 * np.pi * w * np.arange(N)
    phi = offset + 0.5 * np.cos(a) + 0.1 * np.sin(2 * a) + ENCODER_STEP * rng.standard_normal(N)
    v = 0.3 * np.sin(a) + ENCODER_STEP * rng.standard_normal(N)
    return SimpleNamespace(phi=phi, phi_dot=9.0 * v, theta_dot=9.0 * np.ones(N))


@pytest.mark.parametrize("w, offset", [((np.sqrt(5) - 1) / 2, 0.0), (np.sqrt(2) - 1, np.pi),
                                       (0.2720196, -2.9)])
def test_quasi_periodic_rotation(w, offset):
    # an irrational rotation (golden mean, silver mean, and e/10) on a closed
    # curve, some placed across the +-pi cut
    s = classify_steady_state(torus_sections(w, offset=offset))
    assert (s.kind, s.period) == ("quasi-periodic", None), s.reason
    assert s.confidence > 0.8


def test_torus_close_to_resonance_is_not_called_periodic():
    # w = 1/3 + 1e-4: the points creep along three arcs; over 1000 revolutions
    # they are clusters that drift, which the drift test sees
    s = classify_steady_state(torus_sections(1 / 3 + 1e-4))
    assert s.kind == "quasi-periodic" and "drift" in s.reason


def henon_sections(N=1000, noise=ENCODER_STEP, seed=0):
    # the Henon map at a = 1.4, b = 0.3 has a chaotic attractor (Henon,
    # Commun. Math. Phys. 50, 1976); used here as (phi, phi_dot) section points
    rng = np.random.default_rng(seed)
    x, y = 0.1 * rng.random(), 0.0
    pts = []
    for i in range(N + 200):
        x, y = 1 - 1.4 * x * x + y, 0.3 * x
        pts.append((x, y))
    p = 0.4 * np.array(pts[200:])
    return SimpleNamespace(phi=p[:, 0] + noise * rng.standard_normal(N),
                           phi_dot=9.0 * (p[:, 1] + noise * rng.standard_normal(N)),
                           theta_dot=9.0 * np.ones(N))


@pytest.mark.parametrize("seed", range(3))
def test_chaotic_section_points(seed):
    s = classify_steady_state(henon_sections(seed=seed))
    assert (s.kind, s.period) == ("chaotic", None), s.reason
    assert s.K > 0.9 and s.confidence > 0.8


def test_a_given_k_and_spectrum_enter_the_reason():
    t = np.arange(0, 100, 1 / 200.0)
    spec = power_spectrum(np.sin(2 * np.pi * 1.432 / 3 * t), 200.0)
    s = classify_steady_state(period_n_sections(3), K=0.01, spectrum=spec)
    assert s.period == 3 and s.K == 0.01
    assert "spectrum" in s.reason
    s = classify_steady_state(period_n_sections(3), K=0.97)
    assert s.period == 3 and "disagrees" in s.reason and s.confidence <= 0.5
    # a K computed here from a short section series of a long period is
    # resonance-prone: it is reported, it does not lower the confidence
    s = classify_steady_state(period_n_sections(16, seed=2))
    assert s.period == 16 and s.confidence > 0.9


def test_too_few_sections_is_a_rig_error():
    with pytest.raises(RigError):
        classify_steady_state(period_n_sections(1, N=5))


def settling_period3(lam, N=1000, seed=0):
    """A period-3 orbit approached along its stable direction, multiplier lam per revolution."""
    rng = np.random.default_rng(seed)
    k = np.arange(N)
    c = np.array([[0.3, 0.1], [-1.0, -0.2], [2.0, 0.3]])
    d = 1e-2 * rng.standard_normal((3, 2))
    pts = c[k % 3] + d[k % 3] * lam ** k[:, None]
    return SimpleNamespace(phi=pts[:, 0], phi_dot=9.0 * pts[:, 1], theta_dot=9.0 * np.ones(N))


def test_a_transient_dying_out_is_periodic_but_flagged():
    s = classify_steady_state(settling_period3(0.99))
    assert s.period == 3 and "settling" in s.reason and s.confidence <= 0.5


def test_a_very_slow_transient_is_not_claimed_with_confidence():
    # multiplier 0.9995 per revolution: over 1000 revolutions indistinguishable
    # from a slow drift along a torus; whatever the verdict, it must be unsure
    s = classify_steady_state(settling_period3(0.9995))
    assert s.confidence <= 0.5 and "longer transient" in s.reason


def spiral_sections(n, lam, N=1000, seed=0):
    """Section points spiralling into a period-n orbit (a weakly damped focus)."""
    rng = np.random.default_rng(seed)
    k = np.arange(N)
    centres = np.array([[0.2, 0.0], [-1.2, 0.3], [2.1, -0.3]])[:n]
    ang = 0.9 * k
    amp = 0.1 * lam ** k
    phi = centres[k % n, 0] + amp * np.cos(ang) + 1e-9 * rng.standard_normal(N)
    v = centres[k % n, 1] + amp * np.sin(ang)
    return SimpleNamespace(phi=phi, phi_dot=9.0 * v, theta_dot=-9.0 * np.ones(N))


@pytest.mark.parametrize("n", [1, 3])
def test_a_focus_spiralling_in_is_a_settling_period_not_a_torus(n):
    # multiplier 0.998 per revolution: the points circle the orbit point like
    # a torus, but the circles shrink (x0.26 over the record)
    s = classify_steady_state(spiral_sections(n, 0.998))
    assert (s.kind, s.period) == ("periodic", n) and "settling" in s.reason
    assert s.confidence <= 0.5


def kicked_period5(lam, N=1000, k0=80, seed=3):
    """A settled period-5 orbit kicked once, at return k0, by 3e-5 rad; the kick dies out
    as a damped rotation, by lam per period (the simulator at its default tolerance now
    and then makes such an error in one step: seen at -11.75 and -10.61 V)."""
    rng = np.random.default_rng(seed)
    k = np.arange(N)
    centres = np.array([[0.0, 0.8], [-1.6, 0.0], [0.5, 0.03], [-1.2, -0.4], [-0.1, -0.8]])
    periods = np.clip(k - k0, 0, None) / 5
    amp = np.where(k >= k0, 3e-5 * lam ** periods, 0.0)
    phi = centres[k % 5, 0] + amp * np.cos(0.5 * periods) + 1e-8 * rng.standard_normal(N)
    v = centres[k % 5, 1] + amp * np.sin(0.5 * periods) + 1e-8 * rng.standard_normal(N)
    return SimpleNamespace(phi=phi, phi_dot=9.0 * v, theta_dot=-9.0 * np.ones(N))


@pytest.mark.parametrize("lam", [0.7, 0.8])
def test_a_kicked_orbit_keeps_its_period(lam):
    """One burst of points off the orbit is a kick that died out, not a drift (0.7 was
    read as quasi-periodic) nor a longer period (0.8 was read as period 10)."""
    s = classify_steady_state(kicked_period5(lam))
    assert (s.kind, s.period) == ("periodic", 5), s.reason
    assert "kick dying out" in s.reason


def test_a_settling_multiple_is_reduced_to_the_period():
    """Grouped by 15 or 10, points that settle onto a period-5 orbit form clusters that
    coincide in sets: the period is the smallest divisor with groups as tight (judged on
    the last third); random points have no such divisor but 1."""
    from pipeline.dynamics.orbits import _smallest_equivalent_divisor

    rng = np.random.default_rng(0)
    N = 999
    k = np.arange(N)
    centres = np.array([[0.0, 0.8], [-1.6, 0.0], [0.5, 0.03], [-1.2, -0.4], [-0.1, -0.8]])
    amp = 0.3 * np.exp(-k / 60.0)
    ang = rng.uniform(0, 2 * np.pi, N)
    phi = centres[k % 5, 0] + amp * np.cos(ang) + 1e-9 * rng.standard_normal(N)
    v = centres[k % 5, 1] + amp * np.sin(ang)
    floor = np.array([1e-6, 1e-6])
    assert _smallest_equivalent_divisor(phi, v, 15, floor, 0.01) == 5
    assert _smallest_equivalent_divisor(phi, v, 10, floor, 0.01) == 5
    assert _smallest_equivalent_divisor(phi, v, 5, floor, 0.01) == 5
    noise = rng.uniform(-1, 1, (2, N))
    assert _smallest_equivalent_divisor(noise[0], noise[1], 14, floor, 0.01) == 1
