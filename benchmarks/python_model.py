"""The paper's right-hand side written in plain Python (math module, no numba, no numpy).

It is the baseline the simulator is measured against in ``bench_simulator.py``
and a second, independently typed transcription of Eqs. 2-7 that the tests
compare with the compiled one. It covers the paper's model only (no effects).
"""
from __future__ import annotations

import math


def make_rhs(params, u0_V: float):
    """f(t, y) of Eq. 7 for a step u(t) = u0_V, for scipy's solve_ivp."""
    P = params.values()
    m_b, m_s, m, a, b, b1 = P["m_b"], P["m_s"], P["m"], P["a"], P["b"], P["b1"]
    I_O, I_b, I, r, g = P["I_O"], P["I_b"], P["I"], P["r"], P["g"]
    K_M, C_O, M_O, eps_O = P["K_M"], P["C_O"], P["M_O"], P["eps_O"]
    c_s, T_S, eps_s, c_B, M_B, eps_B = P["c_s"], P["T_S"], P["eps_s"], P["c_B"], P["M_B"], P["eps_B"]

    def f(t, y):
        th, ph, thd, phd = y[0], y[1], y[2], y[3]
        u = u0_V if t >= 0 else 0.0
        s, c = math.sin(th), math.cos(th)
        G = 1.0 / math.sqrt(1.0 - (a / b) ** 2 * s ** 2)
        F = (1 + a / b * G * c) * s
        F1 = (1 + a * b1 / b ** 2 * G * c) * s
        H = a * m * (c + a / b * G * math.cos(2 * th) + 0.25 * (a / b) ** 3 * G ** 3 * math.sin(2 * th) ** 2)
        H1 = a * m_b * (c + a * b1 / b ** 2 * G * math.cos(2 * th)
                        + 0.25 * a ** 3 * b1 / b ** 4 * G ** 3 * math.sin(2 * th) ** 2)
        m11 = (I_O + a ** 2 * (F ** 2 * (m + m_s) + F1 ** 2 * m_b)
               + a ** 2 / b ** 2 * c ** 2 * ((b - b1) ** 2 * m_b + G ** 2 * I_b))
        m12 = -a * m * r * F * math.cos(ph)
        m22 = I + m * r ** 2
        n11 = (a * F * H * (1 + m_s / m) + a * F1 * H1
               - a ** 2 / (2 * b ** 2) * math.sin(2 * th)
               * ((b - b1) ** 2 * m_b + G ** 2 * I_b * (1 - a ** 2 / b ** 2 * G ** 2 * c ** 2)))
        n12 = a * m * r * F * math.sin(ph)
        n21 = -r * H * math.cos(ph)
        w1 = a / b * (b - b1) * m_b * g * c
        w2 = m * g * r * math.sin(ph)
        re1 = ((C_O + a ** 2 * F ** 2 * c_s) * thd + 2 / math.pi * M_O * math.atan(eps_O * thd)
               + 2 / math.pi * a * F * T_S * math.atan(eps_s * a * F * thd))
        re2 = c_B * phd + 2 / math.pi * M_B * math.atan(eps_B * phd)
        rhs1 = K_M * u - n11 * thd ** 2 - n12 * phd ** 2 - w1 - re1
        rhs2 = -n21 * thd ** 2 - w2 - re2
        det = m11 * m22 - m12 * m12
        return [thd, phd, (m22 * rhs1 - m12 * rhs2) / det, (m11 * rhs2 - m12 * rhs1) / det]

    return f
