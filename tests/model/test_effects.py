"""The catalogue's effects against independent derivations.

Conservative effects (crank imbalance, guide tilt): the extra potential is
written here from the bodies' positions in a rotated gravity field, and the
code's generalised forces must be minus its gradient; energy including it is
conserved. Dissipative ones (air drag, Stribeck): their power is never
positive and their torque has the formula typed here. Inductance: the
analytic first-order torque, the limit tau_e -> 0 and an independent 5-state
solve_ivp. Offsets: only what the encoders report changes. The slider's
normal force: a Lagrange multiplier derived with sympy.
"""
from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from benchmarks.python_model import make_rhs
from model.effects import (CATALOGUE, STATE_ARGS, measured_state, physical_state, rest_angle, slider_normal)
from model.equations import EFFECT_FORCES_SOURCE, derivative, energy, gravity, inertia_terms, matrices
from model.integrate import PAPER_Y0, initial_state, simulate
from model.layout import pack
from model.params import load_params, paper_params, save_params
from model.signatures import Motion, generalised_forces, motion_from_result

sp = pytest.importorskip("sympy")

P = paper_params()
FREE = P.replace(C_O=0.0, M_O=0.0, c_s=0.0, T_S=0.0, c_B=0.0, M_B=0.0)
RNG_STATES = 60


def random_motion(rng, n, speed=12.0):
    """n random states and accelerations (SI), as a Motion at u = 0."""
    th, ph = rng.uniform(-7, 7, (2, n))
    thd, phd = rng.uniform(-speed, speed, (2, n))
    thdd, phdd = rng.uniform(-80, 80, (2, n))
    return Motion(np.zeros(n), th, ph, thd, phd, thdd, phdd, np.zeros(n))


# ---------------------------------------------------------------------------
# the independent geometry (sympy)

@pytest.fixture(scope="module")
def geometry():
    th, ph, al, de, mee = sp.symbols("theta phi alpha delta m_e_e", real=True)
    m_b, m_s, m, a, b, b1, r, g = sp.symbols("m_b m_s m a b b1 r g", positive=True)
    A = sp.Matrix([a * sp.cos(th), a * sp.sin(th)])
    xB = a * sp.cos(th) + sp.sqrt(b ** 2 - a ** 2 * sp.sin(th) ** 2)
    B1 = sp.Matrix([xB, 0])
    C2 = A + b1 / b * (B1 - A)
    C4 = sp.Matrix([xB + r * sp.sin(ph), -r * sp.cos(ph)])
    E = sp.Matrix([sp.cos(th + de), sp.sin(th + de)])  # direction of the imbalance from O
    gvec = g * sp.Matrix([sp.sin(al), -sp.cos(al)])   # gravity in the rig's frame, tilted by alpha
    V_tilted = -(m_b * gvec.dot(C2) + m_s * gvec.dot(B1) + m * gvec.dot(C4) + mee * gvec.dot(E))
    V_paper = m_b * g * C2[1] + m * g * C4[1]          # level, no imbalance: the paper's w(q)
    V_extra = sp.simplify(V_tilted - V_paper)
    syms = (th, ph, al, de, mee, m_b, m_s, m, a, b, b1, r, g)
    return dict(
        V_extra=sp.lambdify(syms, V_extra, "numpy"),
        Q=sp.lambdify(syms, [-V_extra.diff(th), -V_extra.diff(ph)], "numpy"),
        dV_dphi=sp.lambdify(syms, [V_tilted.diff(ph), V_tilted.diff(ph, 2)], "numpy"),
    )


def _geo_args(p, theta, phi, alpha, delta, mee):
    v = p.values()
    return (theta, phi, alpha, delta, mee, v["m_b"], v["m_s"], v["m"], v["a"], v["b"], v["b1"], v["r"], v["g"])


def _tilt_imbalance(p, alpha, mee, delta):
    q = p
    if alpha:
        q = q.with_effect("guide-tilt", alpha=alpha)
    if mee:
        q = q.with_effect("crank-imbalance", m_e_e=mee, delta=delta)
    return q


@pytest.mark.parametrize("alpha, mee, delta", [(0.05, 0.0, 0.0), (-0.15, 0.0, 0.0), (0.0, 2e-3, 0.0),
                                               (0.0, 4e-3, -2.1), (0.08, 3e-3, 0.9)])
def test_conservative_forces_are_minus_the_gradient_of_the_extra_potential(geometry, alpha, mee, delta):
    rng = np.random.default_rng(11)
    q = _tilt_imbalance(P, alpha, mee, delta)
    mo = random_motion(rng, RNG_STATES)
    Qt, Qp = generalised_forces(q, mo)
    ref = np.array(geometry["Q"](*_geo_args(P, mo.theta, mo.phi, alpha, delta, mee)), dtype=float)
    scale = 9.81 * (P.m_s + P.m) * P.a * abs(alpha) + 9.81 * mee + P.m * 9.81 * P.r * abs(alpha)
    np.testing.assert_allclose(Qt, np.broadcast_to(ref[0], Qt.shape), rtol=1e-10, atol=1e-13 * scale)
    np.testing.assert_allclose(Qp, np.broadcast_to(ref[1], Qp.shape), rtol=1e-10, atol=1e-13 * scale)
    # and the simulator's right-hand side carries exactly these forces: M (q''_eff - q''_paper) = Q
    for i in range(5):
        y = [mo.theta[i], mo.phi[i], mo.theta_dot[i], mo.phi_dot[i]]
        Mq = matrices(P, y[0], y[1])[0]
        dq = derivative(q, y, -8.0)[2:4] - derivative(P, y, -8.0)[2:4]
        np.testing.assert_allclose(Mq @ dq, [ref[0][i], ref[1][i]], rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("alpha, mee, delta", [(0.1, 0.0, 0.0), (0.0, 1e-2, 0.7), (-0.12, 8e-3, 2.5)])
def test_energy_with_the_extra_potential_is_conserved_without_resistance(geometry, alpha, mee, delta):
    q = _tilt_imbalance(FREE, alpha, mee, delta)
    y0 = (0.3, 0.5, 9.0, -4.0)
    # tight enough that the integrator cannot hide a 1e-9 drift of the model's energy
    r = simulate(q, u=0.0, y0=y0, t_span=(0.0, 10.0), rate_hz=500.0, rtol=1e-12, atol=1e-12)
    p, _ = pack(FREE)
    E = np.array([energy(np.array(s), p) for s in zip(r.theta, r.phi, r.theta_dot, r.phi_dot)])
    V_extra = geometry["V_extra"](*_geo_args(FREE, r.theta, r.phi, alpha, delta, mee))
    E += V_extra
    assert np.ptp(V_extra) > 1e-3 * np.abs(E).max()  # the extra potential matters in this motion
    assert abs(r.theta[-1] - r.theta[0]) > 4 * math.pi  # the crank turns over, through every angle
    assert np.max(np.abs(E - E[0])) / np.abs(E).max() < 1e-9


@pytest.mark.parametrize("alpha", [0.02, -0.1])
def test_the_tilted_pendulum_rests_at_phi_equal_alpha(geometry, alpha):
    # the independent potential: stationary and a minimum in phi at alpha, for any crank angle
    for theta in (-1.5, 0.0, 2.0):
        d1, d2 = geometry["dV_dphi"](*_geo_args(P, theta, alpha, alpha, 0.0, 0.0))
        assert abs(d1) < 1e-15 and d2 > 0
    # the simulator: the crank held by a huge inertia, the pendulum let go from phi = 0 settles at alpha
    q = P.replace(I_O=1e5, c_B=2e-3).with_effect("guide-tilt", alpha=alpha)
    r = simulate(q, u=0.0, y0=(-math.pi / 2, 0.0, 0.0, 0.0), t_span=(0.0, 30.0), rate_hz=10.0)
    assert abs(r.phi[-1] - alpha) < 1e-6 and abs(r.phi_dot[-1]) < 1e-6
    assert np.max(np.abs(r.phi - alpha)) > 0.5 * abs(alpha)  # it did swing
    # and a run started "hanging at rest" starts there and stays put
    assert rest_angle(q) == alpha
    r = simulate(q, u=0.0, t_span=(0.0, 5.0), rate_hz=10.0)
    assert r.phi[0] == alpha and np.max(np.abs(r.phi - alpha)) < 1e-7


# ---------------------------------------------------------------------------
# dissipative effects

def test_air_drag_torque_with_the_pivot_at_rest_is_c_a_phidot_abs_phidot():
    q = P.with_effect("air-drag", c_a=2e-5, r_a=0.12)
    w = np.array([-8.0, -1.0, 0.0, 0.5, 3.0])
    n = len(w)
    mo = Motion(np.zeros(n), np.full(n, 0.4), np.linspace(-2, 2, n), np.zeros(n), w, np.zeros(n), np.zeros(n),
                np.zeros(n))
    Qt, Qp = generalised_forces(q, mo)
    np.testing.assert_allclose(Qp, -2e-5 * w * np.abs(w), rtol=1e-12, atol=1e-18)
    # its horizontal part, -(c_a / r_a) phi_dot |phi_dot| cos phi, pushes the slider and so the crank
    th = mo.theta
    F = np.sin(th) * (1 + P.a / P.b * np.cos(th) / np.sqrt(1 - (P.a / P.b * np.sin(th)) ** 2))
    np.testing.assert_allclose(Qt, -(2e-5 / 0.12) * w * np.abs(w) * np.cos(mo.phi) * -P.a * F, rtol=1e-12,
                               atol=1e-18)


def _drag_reference(p, c_a, r_a, th, ph, thd, phd):
    """Q = J^T F for F = -(c_a / r_a^3) |v| v at P = (x_B + r_a sin phi, -r_a cos phi), J by differences."""
    a, b = p.a, p.b

    def P_of(t, f):
        xB = a * np.cos(t) + np.sqrt(b ** 2 - a ** 2 * np.sin(t) ** 2)
        return np.array([xB + r_a * np.sin(f), -r_a * np.cos(f)])

    h = 1e-6
    J = np.column_stack([(P_of(th + h, ph) - P_of(th - h, ph)) / (2 * h),
                         (P_of(th, ph + h) - P_of(th, ph - h)) / (2 * h)])
    v = J @ np.array([thd, phd])
    F = -(c_a / r_a ** 3) * np.linalg.norm(v) * v
    return J.T @ F


def test_air_drag_acts_on_the_pendulum_through_the_air_it_meets_and_never_adds_energy():
    rng = np.random.default_rng(5)
    c_a, r_a = 3e-5, 0.08
    q = P.with_effect("air-drag", c_a=c_a, r_a=r_a)
    mo = random_motion(rng, RNG_STATES)
    Qt, Qp = generalised_forces(q, mo)
    for i in range(RNG_STATES):
        ref = _drag_reference(P, c_a, r_a, mo.theta[i], mo.phi[i], mo.theta_dot[i], mo.phi_dot[i])
        np.testing.assert_allclose([Qt[i], Qp[i]], ref, rtol=1e-7, atol=1e-12)
    power = Qt * mo.theta_dot + Qp * mo.phi_dot
    assert np.all(power <= 0.0) and power.min() < 0
    # the pivot's motion alone drags the pendulum: phi_dot = 0 still gives a torque
    still = Motion(np.zeros(1), [1.0], [0.3], [-9.0], [0.0], [0.0], [0.0], [0.0])
    assert abs(generalised_forces(q, still)[1][0]) > 1e-5


def test_stribeck_torque_has_the_documented_shape_and_dissipates():
    M_st, v_st = 2e-3, 0.7
    q = P.with_effect("pivot-stribeck", M_st=M_st, v_st=v_st)
    w = np.array([-3.0, -0.5, -0.05, 0.0, 0.2, 1.0, 4.0])
    n = len(w)
    mo = Motion(np.zeros(n), np.zeros(n), np.zeros(n), np.full(n, -9.0), w, np.zeros(n), np.zeros(n), np.zeros(n))
    Qt, Qp = generalised_forces(q, mo)
    expected = -M_st * (2 / math.pi) * np.arctan(P.eps_B * w) * np.exp(-(w / v_st) ** 2)
    np.testing.assert_allclose(Qp, expected, rtol=1e-12, atol=1e-20)
    np.testing.assert_array_equal(Qt, 0.0)
    rng = np.random.default_rng(2)
    mo = random_motion(rng, 500, speed=3.0)
    Qt, Qp = generalised_forces(q, mo)
    assert np.all(Qp * mo.phi_dot <= 0.0)


# ---------------------------------------------------------------------------
# motor inductance

def test_blocked_crank_torque_rises_as_first_order_lag():
    tau, u0 = 5e-3, -10.0
    q = P.replace(I_O=1e5).with_effect("motor-inductance", tau_e=tau)
    r = simulate(q, u=u0, t_span=(0.0, 0.04), rate_hz=5000.0)
    expected = P.K_M * u0 * (1 - np.exp(-r.t / tau))
    assert r.extra.shape == (1, len(r.t))
    np.testing.assert_allclose(r.extra[0], expected, rtol=0, atol=1e-6 * abs(P.K_M * u0))


def test_tau_e_to_zero_gives_the_papers_model_at_first_order():
    base = simulate(P, u=-10.8, t_span=(0.0, 2.0), rate_hz=200.0)
    errs = []
    for tau in (2e-3, 1e-3, 5e-4):
        r = simulate(P.with_effect("motor-inductance", tau_e=tau), u=-10.8, t_span=(0.0, 2.0), rate_hz=200.0)
        errs.append(max(np.max(np.abs(r.theta - base.theta)), np.max(np.abs(r.phi - base.phi))))
    assert errs[0] < 0.05
    for big, small in zip(errs, errs[1:]):
        assert 1.6 < big / small < 2.5  # halving tau_e halves the difference


def test_inductance_matches_an_independent_five_state_integration():
    tau, u0 = 8e-3, -8.0
    # Eq. 7 is affine in the torque on the disk: take the plain-Python transcription with
    # K_M = 1 and C_O = 0 at u = 0 and u = 1 and combine; the torque obeys Eq. 5 with L > 0.
    unit = P.replace(K_M=1.0, C_O=0.0)
    f0, f1 = make_rhs(unit, 0.0), make_rhs(unit, 1.0)

    def f(t, y):
        a0 = np.array(f0(t, y[:4]))
        a1 = np.array(f1(t, y[:4]))
        acc = a0 + y[4] * (a1 - a0)
        dM = (P.K_M * u0 - P.C_O * y[2] - y[4]) / tau
        return [*acc, dM]

    T = 3.0
    ref = solve_ivp(f, (0.0, T), [*PAPER_Y0, 0.0], method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True)
    r = simulate(P.with_effect("motor-inductance", tau_e=tau), u=u0, t_span=(0.0, T), rate_hz=500.0)
    y = ref.sol(r.t)
    assert np.max(np.abs(r.theta - y[0])) < 1e-6
    assert np.max(np.abs(r.phi - y[1])) < 1e-6
    assert np.max(np.abs(r.extra[0] - y[4])) < 1e-6
    # and it differs from the paper's model by far more than that
    base = simulate(P, u=u0, t_span=(0.0, T), rate_hz=500.0)
    assert np.max(np.abs(base.phi - y[1])) > 1e-3


def test_inductance_starts_from_the_settled_torque_of_the_voltage_before():
    q = P.with_effect("motor-inductance", tau_e=2e-3)
    assert initial_state(q, None)[4] == 0.0                 # the paper's run: at rest, no current
    y = initial_state(q, (0.0, 0.1, -9.0, 1.0), u_before_V=-10.8)
    assert y[4] == pytest.approx(P.K_M * -10.8 - P.C_O * -9.0)
    assert initial_state(q, (0.0, 0.1, -9.0, 1.0, 0.123))[4] == 0.123
    # continuing a run from its 4 physical values barely disturbs it (the torque had settled)
    whole = simulate(q, u=-10.8, t_span=(0.0, 4.0), rate_hz=0.0)
    first = simulate(q, u=-10.8, t_span=(0.0, 2.0), rate_hz=0.0)
    rest = simulate(q, u=-10.8, y0=first.y_final[:4], t_span=(2.0, 4.0), rate_hz=0.0)
    assert abs(rest.y_final[1] - whole.y_final[1]) < 1e-3


# ---------------------------------------------------------------------------
# measurement effects

@pytest.mark.parametrize("name, key, index", [("phi-offset", "delta_phi", 1), ("theta-offset", "delta_theta", 0)])
def test_an_encoder_offset_changes_only_what_is_reported(name, key, index):
    d = 0.037
    q = P.with_effect(name, **{key: d})
    a = simulate(P, u=-10.8, t_span=(0.0, 10.0), rate_hz=100.0)
    b = simulate(q, u=-10.8, t_span=(0.0, 10.0), rate_hz=100.0)
    shift = np.array([0.0, 0.0])
    shift[index] = d
    np.testing.assert_array_equal(b.theta, a.theta + shift[0])
    np.testing.assert_array_equal(b.phi, a.phi + shift[1])
    np.testing.assert_array_equal(b.theta_dot, a.theta_dot)
    np.testing.assert_array_equal(b.y_final, a.y_final)        # the physical state
    np.testing.assert_array_equal(b.y0, a.y0)
    # a run started hanging at rest reads the offset at t = 0
    assert b.theta[0] == PAPER_Y0[0] + shift[0] and b.phi[0] == shift[1]
    # the recorded first sample converts back to the physical start
    first = [b.theta[0], b.phi[0], b.theta_dot[0], b.phi_dot[0]]
    np.testing.assert_allclose(physical_state(q, first), PAPER_Y0, atol=1e-15)
    np.testing.assert_allclose(measured_state(q, physical_state(q, first)), first, atol=1e-15)


def test_sections_are_where_the_crank_encoder_reads_2pi_k():
    d = 0.3
    q = P.with_effect("theta-offset", delta_theta=d).with_effect("phi-offset", delta_phi=-0.05)
    b = simulate(q, u=-10.8, t_span=(0.0, 8.0))
    fine = simulate(P, u=-10.8, t_span=(0.0, 8.0), rate_hz=50_000.0, sections=False)
    sec = b.sections
    assert len(sec) > 5
    np.testing.assert_array_equal(sec.theta, 2 * np.pi * sec.k)
    for t, k, phi in zip(sec.t, sec.k, sec.phi):
        # the physical crank crosses 2 pi k - delta_theta: find it on a fine grid of the paper's run
        g = fine.theta + d - 2 * np.pi * k
        j = np.flatnonzero(np.sign(g[:-1]) != np.sign(g[1:]))[0]
        t_cross = fine.t[j] - g[j] * (fine.t[j + 1] - fine.t[j]) / (g[j + 1] - g[j])
        assert abs(t - t_cross) < 1e-8
        assert abs(phi - (np.interp(t_cross, fine.t, fine.phi) - 0.05)) < 1e-7


def test_tilt_and_phi_offset_together_start_at_the_rest_reading():
    q = P.with_effect("guide-tilt", alpha=0.02).with_effect("phi-offset", delta_phi=0.03)
    r = simulate(q, u=-8.0, t_span=(0.0, 0.1), rate_hz=100.0)
    assert r.phi[0] == pytest.approx(0.05, abs=1e-15) and r.y0[1] == 0.02


# ---------------------------------------------------------------------------
# the slider's normal force and the load-dependent friction

@pytest.fixture(scope="module")
def normal_force():
    """N = d/dt dL/ds' - dL/ds - f dx_B/ds at s = 0: the guide's reaction as a Lagrange multiplier.

    s is a vertical displacement of the slider (and the pendulum's pivot with it)
    that the guide forbids; f the horizontal force of the guide on the slider.
    """
    t = sp.Symbol("t")
    m_b, m_s, m, a, b, b1, I_O, I_b, I, r, g = sp.symbols("m_b m_s m a b b1 I_O I_b I r g", positive=True)
    th, ph, s = (sp.Function(n)(t) for n in ("theta", "phi", "s"))
    xB = a * sp.cos(th) + sp.sqrt(b ** 2 - (a * sp.sin(th) - s) ** 2)
    A = sp.Matrix([a * sp.cos(th), a * sp.sin(th)])
    B1 = sp.Matrix([xB, s])
    C2 = A + b1 / b * (B1 - A)
    psi = sp.asin((s - a * sp.sin(th)) / b)           # the rod's angle
    C4 = sp.Matrix([xB + r * sp.sin(ph), s - r * sp.cos(ph)])
    v = lambda P_: P_.diff(t)  # noqa: E731
    T = (I_O * th.diff(t) ** 2 / 2 + m_b * v(C2).dot(v(C2)) / 2 + I_b * psi.diff(t) ** 2 / 2
         + m_s * v(B1).dot(v(B1)) / 2 + m * v(C4).dot(v(C4)) / 2 + I * ph.diff(t) ** 2 / 2)
    V = g * (m_b * C2[1] + m_s * B1[1] + m * C4[1])
    L = T - V
    Es = (L.diff(s.diff(t))).diff(t) - L.diff(s)
    dxB_ds = xB.diff(s)
    sym = sp.symbols("th ph thd phd thdd phdd", real=True)
    subs = {s.diff(t, 2): 0, s.diff(t): 0}
    Es = Es.subs(subs).subs(s, 0)
    rep = {th.diff(t, 2): sym[4], ph.diff(t, 2): sym[5], th.diff(t): sym[2], ph.diff(t): sym[3]}
    Es = Es.subs(rep).subs({th: sym[0], ph: sym[1]})
    dxB_ds = dxB_ds.subs(s, 0).subs({th: sym[0]})
    args = (*sym, m_b, m_s, m, a, b, b1, I_b, r, g)
    return sp.lambdify(args, [Es, dxB_ds], "numpy")


def _slider_args(p, th, ph, thd, phd, thdd, phdd):
    v = p.values()
    return (th, ph, thd, phd, thdd, phdd, v["m_b"], v["m_s"], v["m"], v["a"], v["b"], v["b1"], v["I_b"], v["r"],
            v["g"])


def _code_normal_minus_static(p, th, ph, thd, phd, thdd, phdd, f_x):
    pk, _ = pack(p)
    s, c, sph, cph = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
    out = inertia_terms(s, c, sph, cph, pk)
    G, F, F1, H, H1 = out[6:]
    x0, xt, xp, tb = slider_normal(s, c, sph, cph, thd, phd, G, F, F1, H, H1, f_x, p.a, p.b, p.b1, p.m, p.m_b,
                                   p.m_s, p.I_b, p.r)
    return x0 + xt * thdd + xp * phdd


def test_the_slider_normal_force_matches_a_lagrange_multiplier(normal_force):
    rng = np.random.default_rng(17)
    for _ in range(60):
        p = P.replace(I_b=rng.uniform(1e-6, 3e-3), b1=rng.uniform(0.0, 0.25), m_b=rng.uniform(0.02, 0.4),
                      r=rng.uniform(0.02, 0.15))
        th, ph = rng.uniform(-7, 7, 2)
        thd, phd = rng.uniform(-12, 12, 2)
        thdd, phdd = rng.uniform(-80, 80, 2)
        f_x = rng.uniform(-2, 2)
        Es, dxds = normal_force(*_slider_args(p, th, ph, thd, phd, thdd, phdd))
        N_ref = Es - f_x * dxds
        N0 = (p.m_s + p.m + p.m_b * p.b1 / p.b) * p.g
        N_code = N0 + _code_normal_minus_static(p, th, ph, thd, phd, thdd, phdd, f_x)
        assert N_code == pytest.approx(N_ref, rel=1e-9, abs=1e-9)
    # at rest the guide carries N_0 at every crank angle
    for th in np.linspace(-3, 3, 7):
        Es, dxds = normal_force(*_slider_args(P, th, 0.0, 0.0, 0.0, 0.0, 0.0))
        assert Es == pytest.approx((P.m_s + P.m + P.m_b * P.b1 / P.b) * P.g, rel=1e-12)


def test_load_dependent_friction_solves_the_equations_with_its_own_normal_force(normal_force):
    """M q'' + N q'^2 + w + r_e - f_e = (a F mu sig (N - N_0), 0) with N of the accelerations it causes."""
    mu = 0.05
    q = P.with_effect("slider-load-friction", mu_N=mu)
    rng = np.random.default_rng(23)
    N0 = (P.m_s + P.m + P.m_b * P.b1 / P.b) * P.g
    for _ in range(40):
        th, ph = rng.uniform(-7, 7, 2)
        thd, phd = rng.uniform(-12, 12, 2)
        u = rng.uniform(-11, 0)
        thdd, phdd = derivative(q, [th, ph, thd, phd], u)[2:4]
        F = math.sin(th) * (1 + P.a / P.b * math.cos(th) / math.sqrt(1 - (P.a / P.b * math.sin(th)) ** 2))
        xbd = -P.a * F * thd
        sig = 2 / math.pi * math.atan(P.eps_s * xbd)
        f_paper = -(P.c_s * xbd + P.T_S * sig)
        Es, dxds = normal_force(*_slider_args(P, th, ph, thd, phd, thdd, phdd))
        # N = Es - f dx_B/ds with f = f_paper - mu (N - N_0) sig: linear in N
        dN = (Es - N0 - f_paper * dxds) / (1 - mu * sig * dxds)
        Mq, Nq, w, re = matrices(P, th, ph, thd, phd)
        lhs = Mq @ [thdd, phdd] + Nq @ [thd ** 2, phd ** 2] + w + re - [P.K_M * u, 0.0]
        np.testing.assert_allclose(lhs, [P.a * F * mu * sig * dN, 0.0], rtol=1e-9, atol=1e-12)


def test_the_slider_stays_on_its_guide_so_load_proportional_friction_dissipates(normal_force):
    """Along the paper's runs N > 0, so with mu_N = T_S / N_0 the dry friction mu_N N never adds energy."""
    N0 = (P.m_s + P.m + P.m_b * P.b1 / P.b) * P.g
    mu = P.T_S / N0
    q = P.with_effect("slider-load-friction", mu_N=mu)
    for u0 in (-10.8, -6.5):
        mo = motion_from_result(simulate(q, u=u0, t_span=(0.0, 10.0), rate_hz=500.0))
        th, thd = mo.theta, mo.theta_dot
        F = np.sin(th) * (1 + P.a / P.b * np.cos(th) / np.sqrt(1 - (P.a / P.b * np.sin(th)) ** 2))
        sig = 2 / np.pi * np.arctan(P.eps_s * -P.a * F * thd)     # smoothed sign of the slider's speed
        f_paper = -(P.c_s * -P.a * F * thd + P.T_S * sig)
        Es, dxds = normal_force(*_slider_args(P, th, mo.phi, thd, mo.phi_dot, mo.theta_ddot, mo.phi_ddot))
        N = N0 + (Es - N0 - f_paper * dxds) / (1 - mu * sig * dxds)
        assert N.min() > 0.5 * N0 and np.ptp(N) > 0.03 * N0   # loaded and unloaded, never lifted
        Qt, _ = generalised_forces(q, mo)
        dry = P.a * F * P.T_S * sig + Qt                        # the paper's dry friction plus the effect
        np.testing.assert_allclose(dry, P.a * F * sig * mu * N, rtol=1e-7, atol=1e-9)
        assert np.all(dry * thd <= 0.0)


# ---------------------------------------------------------------------------
# the catalogue as a whole

def test_every_effect_is_documented_bounded_and_off_when_neutral(tmp_path):
    y = [0.4, 0.3, -9.0, 2.0]
    for e in CATALOGUE:
        keys = [p.key for p in e.params]
        assert e.headline in keys and e.story and e.summary
        for prm in e.params:
            assert prm.lower <= prm.default <= prm.upper and prm.unit and prm.doc
            assert prm.scale in ("log", "linear")
            assert prm.lower > 0 or prm.scale == "linear"
        on = P.with_effect(e.name)
        neutral = P.with_effect(e.name, **{e.headline: e.param(e.headline).neutral}) \
            if e.param(e.headline).lower <= e.param(e.headline).neutral else None
        if e.measurement:
            assert not np.array_equal(measured_state(on, y), y)
        elif e.states:
            assert len(derivative(on, y, -9.0)) == 4 + e.states
        else:
            assert not np.allclose(derivative(on, y, -9.0), derivative(P, y, -9.0), rtol=1e-9, atol=0)
        if neutral is not None:
            np.testing.assert_array_equal(derivative(neutral, y, -9.0), derivative(P, y, -9.0))
    every = P
    for e in CATALOGUE:
        every = every.with_effect(e.name)
    assert load_params(save_params(every, tmp_path / "all.toml")) == every
    assert simulate(every, u=-9.0, t_span=(0.0, 2.0), rate_hz=0.0).success


def test_each_force_term_gets_its_arguments_by_name():
    """The assembled sum (model.equations.effect_forces) equals each term called in Python with its arguments
    looked up by name: the state, the paper's symbols, the effects' keys (imbalance and tilt together)."""
    rng = np.random.default_rng(5)
    mo = random_motion(rng, 20)
    forces = [e for e in CATALOGUE if e.force is not None]
    assert all(f"# {e.name}" in EFFECT_FORCES_SOURCE for e in forces)
    assert {e.name for e in CATALOGUE if e.force is None} == {e.name for e in CATALOGUE if e.states or e.measurement}
    for e in forces:
        q = P.with_effect(e.name)
        if e.name == "crank-imbalance":
            q = q.with_effect("guide-tilt", alpha=0.05)
        on = [f for f in forces if f.name in q.effects]
        Qt, Qp = generalised_forces(q, mo)
        pk, _ = pack(q)
        known = {p.key: p.neutral for x in CATALOGUE for p in x.params}
        known.update({k: v for vals in q.effects.values() for k, v in vals.items()}, **q.values())
        for i in range(len(mo)):
            th, ph = mo.theta[i], mo.phi[i]
            s, c, sph, cph = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
            G, F, F1, H, H1 = inertia_terms(s, c, sph, cph, pk)[6:]
            state = dict(th=th, ph=ph, thd=mo.theta_dot[i], phd=mo.phi_dot[i], s=s, c=c, sph=sph, cph=cph, G=G,
                         F=F, F1=F1, H=H, H1=H1, w1=gravity(c, sph, pk)[0], u=mo.u[i])
            assert set(state) == set(STATE_ARGS)
            args = {**known, **state}
            terms = [f.force.py_func(**{n: args[n] for n in inspect.signature(f.force.py_func).parameters})
                     for f in on]
            q1, q2, k1, k2 = (sum(t[j] for t in terms) for j in range(4))
            assert Qt[i] == pytest.approx(q1 + k1 * mo.theta_ddot[i] + k2 * mo.phi_ddot[i], rel=1e-12, abs=1e-15)
            assert Qp[i] == pytest.approx(q2, rel=1e-12, abs=1e-15)
