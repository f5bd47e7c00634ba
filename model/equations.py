"""The paper's equations of motion (Eq. 7) and their right-hand side.

    M(q) q'' + N(q) q'^2 + w(q) + r_e(q, q') = f_e(t),     q = (theta, phi)

theta is the disk's angle (rad, unwrapped), phi the pendulum's (rad, 0 hanging
down). The closed forms are Eqs. 2-3 of the paper with one correction that a
Lagrange derivation reveals (docs/model.md): in n_11 the rod-inertia factor is
``1 - (a/b)^2 G^2 cos^2 theta``, not ``1 - (a/b)^2 cos^2 theta``.

All functions take the packed parameters of :func:`pack` so that the compiled
integrator can call them; the Python-facing :func:`matrices` returns M, N, w,
r_e for tests and diagnosis, and :func:`derivative` the right-hand side. The
integrator (model.integrate) calls :func:`accelerations`.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from model import effects as fx
from model.params import NAMES, Params

# Indices of the paper's symbols in the packed vector (order of model.params.NAMES).
M_B, M_S, M, A, B, B1, I_O, I_B, I_P, R, K_M, C_O, M_O, EPS_O, C_S, T_S, C_B, M_BF, EPS_S, EPS_B, GRAV = range(21)
assert NAMES[M_BF] == "M_B" and NAMES[I_P] == "I" and len(NAMES) == 21 == fx._BASE

TWO_OVER_PI = 2.0 / math.pi

# Combinations of parameters that the right-hand side needs, computed once in
# pack() and stored after the effects' slots: a division costs as much as the
# rest of a term, and these would otherwise be redone at every evaluation.
(D_K, D_K2, D_K3, D_KB1, D_K2KB1, D_ROD, D_MMS, D_AM, D_AMB, D_MSM, D_AMR, D_M22, D_W1, D_MGR, D_MO,
 D_TS, D_MB) = range(fx.N_PACKED, fx.N_PACKED + 17)
N_WITH_DERIVED = D_MB + 1


def _derived(v: dict) -> list[float]:
    a, b, b1, m, m_s, m_b = v["a"], v["b"], v["b1"], v["m"], v["m_s"], v["m_b"]
    k = a / b
    kb1 = a * b1 / (b * b)
    return [k, k * k, k ** 3, kb1, k * k * kb1, (b - b1) ** 2 * m_b, m + m_s, a * m, a * m_b, 1.0 + m_s / m,
            a * m * v["r"], v["I"] + m * v["r"] ** 2, k * (b - b1) * m_b * v["g"], m * v["g"] * v["r"],
            TWO_OVER_PI * v["M_O"], TWO_OVER_PI * v["T_S"], TWO_OVER_PI * v["M_B"]]


def pack(params: Params) -> tuple[tuple[float, ...], int]:
    """The parameters as one flat tuple of floats for the compiled code, and the number of states.

    A tuple, not an array: numba passes it by value, without the reference
    counting that an array argument costs on every call of the right-hand side.
    Effects that are off get their neutral value, so their terms vanish.
    """
    p = np.zeros(fx.N_PACKED)
    for i, name in enumerate(NAMES):
        p[i] = getattr(params, name)
    for effect in fx.CATALOGUE:
        values = params.effects.get(effect.name)
        for prm in effect.params:
            p[fx.SLOT[prm.key]] = prm.neutral if values is None else values[prm.key]
        if values is not None and effect.states == 0 and not effect.measurement:
            p[fx.ANY_FORCE] = 1.0
    packed = [float(x) for x in p] + _derived(params.values())
    return tuple(packed), 4 + fx.extra_states(params.effects)


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def kinematics(s, c, p):
    """The paper's Eq. 3 factors (G, F, F1, H, H1) at sin theta = s, cos theta = c."""
    k = p[D_K]
    kb1 = p[D_KB1]
    G = 1.0 / math.sqrt(1.0 - p[D_K2] * s * s)
    F = (1.0 + k * G * c) * s
    F1 = (1.0 + kb1 * G * c) * s
    s2 = 2.0 * s * c          # sin 2 theta
    c2 = c * c - s * s        # cos 2 theta
    G3s = G * G * G * s2 * s2
    H = p[D_AM] * (c + k * G * c2 + 0.25 * p[D_K3] * G3s)
    H1 = p[D_AMB] * (c + kb1 * G * c2 + 0.25 * p[D_K2KB1] * G3s)
    return G, F, F1, H, H1


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def inertia_terms(s, c, sph, cph, p):
    """m11, m12, m22, n11, n12, n21 of Eq. 2 (kg m^2) and the factors G, F, F1, H, H1 of Eq. 3.

    s, c are sin and cos of theta; sph, cph of phi (computed once by the caller).
    """
    G, F, F1, H, H1 = kinematics(s, c, p)
    a = p[A]
    k2 = p[D_K2]
    s2 = 2.0 * s * c
    rod = p[D_ROD]
    G2 = G * G
    m11 = p[I_O] + a * a * (F * F * p[D_MMS] + F1 * F1 * p[M_B]) + k2 * c * c * (rod + G2 * p[I_B])
    m12 = -p[D_AMR] * F * cph
    m22 = p[D_M22]
    # n11 = (1/2) d m11 / d theta. The paper prints (1 - k2 cos^2) in the last factor;
    # differentiating G^2 cos^2 gives (1 - k2 G^2 cos^2) (docs/model.md).
    n11 = (a * F * H * p[D_MSM] + a * F1 * H1
           - 0.5 * k2 * s2 * (rod + G2 * p[I_B] * (1.0 - k2 * G2 * c * c)))
    n12 = p[D_AMR] * F * sph
    n21 = -p[R] * H * cph
    return m11, m12, m22, n11, n12, n21, G, F, F1, H, H1


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def gravity(c, sph, p):
    """w(q) of Eq. 1 (N m) from cos theta = c and sin phi = sph."""
    return p[D_W1] * c, p[D_MGR] * sph


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def resistance(thd, phd, F, p):
    """r_e of Eq. 7 without the C_O theta_dot term (which the motor carries): N m each."""
    aF = p[A] * F
    r1 = (aF * aF * p[C_S] * thd + p[D_MO] * math.atan(p[EPS_O] * thd)
          + aF * p[D_TS] * math.atan(p[EPS_S] * aF * thd))
    r2 = p[C_B] * phd + p[D_MB] * math.atan(p[EPS_B] * phd)
    return r1, r2


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def accelerations(th, ph, thd, phd, torque, u, p):
    """theta'' and phi'' (rad/s^2) of Eq. 7, and d(torque)/dt (N m/s) for inductance.

    th, ph in rad; thd, phd in rad/s; u the input voltage in V; ``torque`` the
    motor-torque state in N m (ignored unless motor-inductance is on). Only
    scalars and the packed tuple go in, so the call is cheap.
    """
    s = math.sin(th)
    c = math.cos(th)
    sph = math.sin(ph)
    cph = math.cos(ph)
    m11, m12, m22, n11, n12, n21, G, F, F1, H, H1 = inertia_terms(s, c, sph, cph, p)
    w1, w2 = gravity(c, sph, p)
    r1, r2 = resistance(thd, phd, F, p)
    drive, dtorque = fx.motor_torque(u, thd, torque, p)
    b1 = drive - n11 * thd * thd - n12 * phd * phd - w1 - r1
    b2 = -n21 * thd * thd - w2 - r2
    if p[fx.ANY_FORCE] != 0.0:
        # Q_theta = q1 + k1 theta'' + k2 phi'': the acceleration terms move to the left,
        # so the theta row of the mass matrix becomes (m11 - k1, m12 - k2).
        q1, q2, k1, k2 = fx.effect_forces(th, ph, thd, phd, s, c, sph, cph, G, F, F1, H, H1, w1, p)
        b1 += q1
        b2 += q2
        m11e = m11 - k1
        m12e = m12 - k2
        inv_det = 1.0 / (m11e * m22 - m12e * m12)
        return (m22 * b1 - m12e * b2) * inv_det, (m11e * b2 - m12 * b1) * inv_det, dtorque
    inv_det = 1.0 / (m11 * m22 - m12 * m12)
    return (m22 * b1 - m12 * b2) * inv_det, (m11 * b2 - m12 * b1) * inv_det, dtorque


@njit(cache=True, nogil=True, error_model='numpy')
def energy(y, p):
    """Total mechanical energy T + V (J) of the paper's model (gravity level, no effects)."""
    th = y[0]
    ph = y[1]
    thd = y[2]
    phd = y[3]
    m11, m12, m22, n11, n12, n21, G, F, F1, H, H1 = inertia_terms(math.sin(th), math.cos(th), math.sin(ph),
                                                                  math.cos(ph), p)
    T = 0.5 * (m11 * thd * thd + 2.0 * m12 * thd * phd + m22 * phd * phd)
    V = (p[A] / p[B]) * (p[B] - p[B1]) * p[M_B] * p[GRAV] * math.sin(th) - p[M] * p[GRAV] * p[R] * math.cos(ph)
    return T + V


def matrices(params: Params, theta: float, phi: float, theta_dot: float = 0.0, phi_dot: float = 0.0):
    """M (2x2), N (2x2), w (2), r_e (2) of Eq. 7 at one state, as numpy arrays (SI units).

    r_e includes C_O theta_dot as the paper writes it.
    """
    p, _ = pack(params.without_effects())
    s, c, sph, cph = math.sin(theta), math.cos(theta), math.sin(phi), math.cos(phi)
    m11, m12, m22, n11, n12, n21, G, F, F1, H, H1 = inertia_terms(s, c, sph, cph, p)
    w1, w2 = gravity(c, sph, p)
    r1, r2 = resistance(theta_dot, phi_dot, F, p)
    Mq = np.array([[m11, m12], [m12, m22]])
    Nq = np.array([[n11, n12], [n21, 0.0]])
    return Mq, Nq, np.array([w1, w2]), np.array([r1 + p[C_O] * theta_dot, r2])


def derivative(params: Params, y, u: float = 0.0) -> np.ndarray:
    """dy/dt at one state for the input voltage u (V): a plain-Python entry to :func:`rhs`."""
    p, n = pack(params)
    y = np.asarray(y, dtype=float)
    torque = float(y[4]) if y.shape[0] > 4 else 0.0
    thdd, phdd, dtorque = accelerations(float(y[0]), float(y[1]), float(y[2]), float(y[3]), torque, float(u), p)
    return np.array([y[2], y[3], thdd, phdd, dtorque][:n])
