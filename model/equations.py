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
    return tuple(float(x) for x in p), 4 + fx.extra_states(params.effects)


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def kinematics(s, c, p):
    """The paper's Eq. 3 factors (G, F, F1, H, H1) at sin theta = s, cos theta = c."""
    a = p[A]
    b = p[B]
    k = a / b
    G = 1.0 / math.sqrt(1.0 - k * k * s * s)
    kb1 = a * p[B1] / (b * b)
    F = (1.0 + k * G * c) * s
    F1 = (1.0 + kb1 * G * c) * s
    s2 = 2.0 * s * c          # sin 2 theta
    c2 = c * c - s * s        # cos 2 theta
    G3s = G * G * G * s2 * s2
    H = a * p[M] * (c + k * G * c2 + 0.25 * k * k * k * G3s)
    H1 = a * p[M_B] * (c + kb1 * G * c2 + 0.25 * k * k * kb1 * G3s)
    return G, F, F1, H, H1


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def inertia_terms(s, c, sph, cph, p):
    """m11, m12, m22, n11, n12, n21 of Eq. 2 (kg m^2) and the factors G, F, F1, H, H1 of Eq. 3.

    s, c are sin and cos of theta; sph, cph of phi (computed once by the caller).
    """
    G, F, F1, H, H1 = kinematics(s, c, p)
    a = p[A]
    b = p[B]
    m = p[M]
    r = p[R]
    k2 = (a / b) ** 2
    s2 = 2.0 * s * c
    rod = (b - p[B1]) ** 2 * p[M_B]
    G2 = G * G
    m11 = p[I_O] + a * a * (F * F * (m + p[M_S]) + F1 * F1 * p[M_B]) + k2 * c * c * (rod + G2 * p[I_B])
    m12 = -a * m * r * F * cph
    m22 = p[I_P] + m * r * r
    # n11 = (1/2) d m11 / d theta. The paper prints (1 - k2 cos^2) in the last factor;
    # differentiating G^2 cos^2 gives (1 - k2 G^2 cos^2) (docs/model.md).
    n11 = (a * F * H * (1.0 + p[M_S] / m) + a * F1 * H1
           - 0.5 * k2 * s2 * (rod + G2 * p[I_B] * (1.0 - k2 * G2 * c * c)))
    n12 = a * m * r * F * sph
    n21 = -r * H * cph
    return m11, m12, m22, n11, n12, n21, G, F, F1, H, H1


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def gravity(c, sph, p):
    """w(q) of Eq. 1 (N m) from cos theta = c and sin phi = sph."""
    w1 = (p[A] / p[B]) * (p[B] - p[B1]) * p[M_B] * p[GRAV] * c
    w2 = p[M] * p[GRAV] * p[R] * sph
    return w1, w2


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def resistance(thd, phd, F, p):
    """r_e of Eq. 7 without the C_O theta_dot term (which the motor carries): N m each."""
    aF = p[A] * F
    r1 = (aF * aF * p[C_S] * thd + TWO_OVER_PI * p[M_O] * math.atan(p[EPS_O] * thd)
          + TWO_OVER_PI * aF * p[T_S] * math.atan(p[EPS_S] * aF * thd))
    r2 = p[C_B] * phd + TWO_OVER_PI * p[M_BF] * math.atan(p[EPS_B] * phd)
    return r1, r2


@njit(cache=True, nogil=True, error_model='numpy')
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
        det = m11e * m22 - m12e * m12
        return (m22 * b1 - m12e * b2) / det, (m11e * b2 - m12 * b1) / det, dtorque
    det = m11 * m22 - m12 * m12
    return (m22 * b1 - m12 * b2) / det, (m11 * b2 - m12 * b1) / det, dtorque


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
