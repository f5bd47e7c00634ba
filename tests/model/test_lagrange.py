"""An independent check of Eqs. 1-3: M, N and w derived by Lagrange's equations with sympy.

The geometry is built from scratch (crank pin A on a circle about O, slider B1
on the horizontal guide through O, rod AB1, pendulum hanging from B1), the
kinetic and potential energies written down, and Lagrange's equations derived
symbolically. The closed forms in model.equations must agree at random states.
"""
from __future__ import annotations

import numpy as np
import pytest

sp = pytest.importorskip("sympy")

from model.equations import matrices  # noqa: E402
from model.params import paper_params  # noqa: E402


@pytest.fixture(scope="module")
def lagrange():
    th, ph, thd, phd, thdd, phdd = sp.symbols("theta phi thetadot phidot thetaddot phiddot", real=True)
    m_b, m_s, m, a, b, b1, I_O, I_b, I, r, g = sp.symbols("m_b m_s m a b b1 I_O I_b I r g", positive=True)
    t = sp.Symbol("t")
    q = [sp.Function("theta")(t), sp.Function("phi")(t)]
    # Positions (x along the guide, y up); the crank pin A turns on a circle of radius a about O.
    A = sp.Matrix([a * sp.cos(q[0]), a * sp.sin(q[0])])
    xB = a * sp.cos(q[0]) + sp.sqrt(b ** 2 - a ** 2 * sp.sin(q[0]) ** 2)
    B1 = sp.Matrix([xB, 0])
    C2 = A + b1 / b * (B1 - A)
    beta = sp.asin(a * sp.sin(q[0]) / b)  # the rod's angle against the guide
    C4 = sp.Matrix([xB + r * sp.sin(q[1]), -r * sp.cos(q[1])])
    v = lambda P: P.diff(t)  # noqa: E731
    T = (I_O * q[0].diff(t) ** 2 / 2
         + m_b * v(C2).dot(v(C2)) / 2 + I_b * beta.diff(t) ** 2 / 2
         + m_s * xB.diff(t) ** 2 / 2
         + m * v(C4).dot(v(C4)) / 2 + I * q[1].diff(t) ** 2 / 2)
    V = m_b * g * C2[1] + m * g * C4[1]
    L = T - V
    eqs = [sp.diff(L.diff(qi.diff(t)), t) - L.diff(qi) for qi in q]
    subs = {q[0].diff(t, 2): thdd, q[1].diff(t, 2): phdd, q[0].diff(t): thd, q[1].diff(t): phd,
            q[0]: th, q[1]: ph}
    eqs = [e.subs(subs) for e in eqs]
    Mq = sp.Matrix([[e.diff(acc) for acc in (thdd, phdd)] for e in eqs])
    w = [e.subs({thdd: 0, phdd: 0, thd: 0, phd: 0}) for e in eqs]
    velocity = [e.subs({thdd: 0, phdd: 0}) - wi for e, wi in zip(eqs, w)]
    syms = (th, ph, thd, phd, m_b, m_s, m, a, b, b1, I_O, I_b, I, r, g)
    f = sp.lambdify(syms, [Mq, w, velocity], "numpy")
    return f


def _args(p, theta, phi, thd, phd):
    v = p.values()
    return (theta, phi, thd, phd, v["m_b"], v["m_s"], v["m"], v["a"], v["b"], v["b1"], v["I_O"], v["I_b"],
            v["I"], v["r"], v["g"])


def test_closed_forms_match_the_lagrange_derivation(lagrange):
    rng = np.random.default_rng(7)
    p0 = paper_params()
    for _ in range(300):
        # Random states and, to stress every term, random parameter sets too
        # (I_b exaggerated so that the rod-inertia terms are not drowned).
        p = p0.replace(a=rng.uniform(0.03, 0.12), b=rng.uniform(0.15, 0.4), b1=rng.uniform(0.0, 0.15),
                       I_b=rng.uniform(1e-6, 5e-3), m_b=rng.uniform(0.02, 0.5), r=rng.uniform(0.02, 0.2))
        th, ph = rng.uniform(-10, 10, 2)
        thd, phd = rng.uniform(-15, 15, 2)
        Mq, w, vel = lagrange(*_args(p, th, ph, thd, phd))
        Mc, Nc, wc, _ = matrices(p, th, ph, thd, phd)
        np.testing.assert_allclose(Mc, np.array(Mq, dtype=float), rtol=1e-11, atol=1e-15)
        np.testing.assert_allclose(wc, np.array(w, dtype=float), rtol=1e-11, atol=1e-14)
        # The velocity terms are N q'^2: no theta_dot*phi_dot cross term survives.
        np.testing.assert_allclose(Nc @ np.array([thd ** 2, phd ** 2]), np.array(vel, dtype=float),
                                   rtol=1e-9, atol=1e-12)


def _printed_n11(p, theta):
    """n_11 exactly as Eq. 2 of the paper prints it (with (1 - a^2/b^2 cos^2 theta))."""
    v = p.values()
    a, b, b1, m, m_s, m_b, I_b = v["a"], v["b"], v["b1"], v["m"], v["m_s"], v["m_b"], v["I_b"]
    s, c = np.sin(theta), np.cos(theta)
    G = 1 / np.sqrt(1 - (a / b) ** 2 * s ** 2)
    F = (1 + a / b * G * c) * s
    F1 = (1 + a * b1 / b ** 2 * G * c) * s
    H = a * m * (c + a / b * G * np.cos(2 * theta) + 0.25 * (a / b) ** 3 * G ** 3 * np.sin(2 * theta) ** 2)
    H1 = a * m_b * (c + a * b1 / b ** 2 * G * np.cos(2 * theta)
                    + 0.25 * a ** 3 * b1 / b ** 4 * G ** 3 * np.sin(2 * theta) ** 2)
    return (a * F * H * (1 + m_s / m) + a * F1 * H1
            - a ** 2 / (2 * b ** 2) * np.sin(2 * theta) * ((b - b1) ** 2 * m_b + G ** 2 * I_b * (1 - a ** 2 / b ** 2
                                                                                               * c ** 2)))


def test_the_printed_n11_is_off_and_by_how_much(lagrange):
    """Eq. 2 prints (1 - a^2/b^2 cos^2) where the derivation gives (1 - a^2/b^2 G^2 cos^2).

    docs/model.md quotes the size found here: with the paper's values the
    difference is about 1e-7 of n_11, far below anything the rig can see, but
    with a heavy rod it is plain.
    """
    p = paper_params().replace(I_b=5e-3)
    thetas = np.linspace(0.1, 3.0, 40)
    derived = np.array([float(lagrange(*_args(p, th, 0.3, 1.0, 0.0))[2][0]) for th in thetas])
    printed = _printed_n11(p, thetas)
    mine = np.array([matrices(p, th, 0.3, 1.0, 0.0)[1][0, 0] for th in thetas])
    np.testing.assert_allclose(mine, derived, rtol=1e-10, atol=1e-16)
    # With a heavy rod the printed form is off by more than 1e-5 of n_11's range.
    assert np.max(np.abs(printed - derived)) > 1e-5 * np.max(np.abs(derived))
