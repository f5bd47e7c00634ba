"""The paper's equations of motion (Eq. 7) and their right-hand side.

    M(q) q'' + N(q) q'^2 + w(q) + r_e(q, q') = f_e(t),     q = (theta, phi)

theta is the disk's angle (rad, unwrapped), phi the pendulum's (rad, 0 hanging
down). The closed forms are Eqs. 2-3 of the paper with one correction that a
Lagrange derivation reveals (docs/model.md): in n_11 the rod-inertia factor is
``1 - (a/b)^2 G^2 cos^2 theta``, not ``1 - (a/b)^2 cos^2 theta``.

All functions take the packed parameters of ``model.layout.pack`` so that the
compiled integrator can call them; the Python-facing :func:`matrices` returns M, N, w,
r_e for tests and diagnosis, and :func:`derivative` the right-hand side. The
integrator (model.integrate) calls :func:`accelerations`.
"""
from __future__ import annotations

import inspect
import math

import numpy as np
from numba import njit

from model.effects import CATALOGUE, STATE_ARGS, Effect, motor_torque
from model.layout import (A, ANY_FORCE, B, B1, C_B, C_O, C_S, D_AM, D_AMB, D_AMR, D_K, D_K2, D_K2KB1, D_K3,
                          D_KB1, D_M22, D_MB, D_MGR, D_MO, D_MMS, D_MSM, D_ROD, D_TS, D_W1, EPS_B, EPS_O, EPS_S,
                          GRAV, I_B, I_O, K_M, M, M_B, R, SLOT, TAU_E, pack)
from model.params import Params

__all__ = ["arctan", "kinematics", "inertia_terms", "gravity", "resistance", "effect_forces", "accelerations", "energy",
           "matrices", "derivative"]


def _assemble_effect_forces(effects: tuple[Effect, ...]):
    """Compile the sum of the force effects' terms from their declarations (model.effects).

    Each term is called with its arguments by name: a state name of
    ``STATE_ARGS`` passes through, any other name is a slot of the packed
    vector. A term runs only while its headline differs from its neutral value.
    The source is kept in ``EFFECT_FORCES_SOURCE``.
    """
    lines = [f"def effect_forces({', '.join(STATE_ARGS)}, p):",
             "    q1 = 0.0", "    q2 = 0.0", "    k1 = 0.0", "    k2 = 0.0"]
    namespace = {}
    clash = sorted(set(STATE_ARGS) & set(SLOT))
    if clash:
        raise ValueError(f"parameters named like states of the right-hand side: {clash}")
    for e in effects:
        names = inspect.signature(e.force.py_func).parameters
        unknown = [n for n in names if n not in STATE_ARGS and n not in SLOT]
        if unknown:
            raise ValueError(f"force of {e.name} reads {unknown}: neither a state ({', '.join(STATE_ARGS)}) "
                             "nor a parameter")
        fn = "force_" + e.name.replace("-", "_")
        namespace[fn] = e.force
        args = ", ".join(n if n in STATE_ARGS else f"p[{SLOT[n]}]" for n in names)
        head = e.param(e.headline)
        lines += [f"    if p[{SLOT[head.key]}] != {float(head.neutral)!r}:  # {e.name}",
                  f"        f1, f2, f3, f4 = {fn}({args})",
                  "        q1 += f1", "        q2 += f2", "        k1 += f3", "        k2 += f4"]
    lines.append("    return q1, q2, k1, k2")
    source = "\n".join(lines) + "\n"
    exec(compile(source, "<model.equations.effect_forces>", "exec"), namespace)
    # not cached (generated code has no file); inlined into the cached callers
    return njit(nogil=True, error_model='numpy', inline='always')(namespace["effect_forces"]), source


effect_forces, EFFECT_FORCES_SOURCE = _assemble_effect_forces(tuple(e for e in CATALOGUE if e.force is not None))
effect_forces.__doc__ = """Extra generalised forces of the switched-on force effects.

Returns (q1, q2, k1, k2): Q_theta = q1 + k1 theta_ddot + k2 phi_ddot and
Q_phi = q2, in N m (k1, k2 in kg m^2). The arguments are the state and the
paper's Eq. 3 factors (``model.effects.STATE_ARGS``) and the packed vector.
"""


# arctan(x) after Cephes' atan.c (S. L. Moshier): the argument reduced to [0, 0.66] by tan(pi/4) and tan(3 pi/8),
# then a 4/5 rational in x^2. Within 1 ulp of glibc's atan, and inlined where glibc's is a call: the simulator
# takes 0.80-0.95 of its time with it (docs/speed.md).
_AT_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
         -1.228866684490136173410e2, -6.485021904942025371773e1)
_AT_Q = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
         4.853903996359136964868e2, 1.945506571482613964425e2)
_AT_MOREBITS = 6.123233995736765886130e-17
_AT_T3P8 = 2.41421356237309504880


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def arctan(x):
    """arctan(x) in rad, as ``math.atan`` to 1 ulp (NaN for NaN)."""
    ax = abs(x)
    if ax > _AT_T3P8:
        y, t, extra = 0.5 * math.pi, -1.0 / ax, _AT_MOREBITS
    elif ax <= 0.66:
        y, t, extra = 0.0, ax, 0.0
    else:
        y, t, extra = 0.25 * math.pi, (ax - 1.0) / (ax + 1.0), 0.5 * _AT_MOREBITS
    z = t * t
    num = (((_AT_P[0] * z + _AT_P[1]) * z + _AT_P[2]) * z + _AT_P[3]) * z + _AT_P[4]
    den = ((((z + _AT_Q[0]) * z + _AT_Q[1]) * z + _AT_Q[2]) * z + _AT_Q[3]) * z + _AT_Q[4]
    r = y + (t * z * num / den + t + extra)
    return r if x >= 0.0 else -r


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
    r1 = (aF * aF * p[C_S] * thd + p[D_MO] * arctan(p[EPS_O] * thd)
          + aF * p[D_TS] * arctan(p[EPS_S] * aF * thd))
    r2 = p[C_B] * phd + p[D_MB] * arctan(p[EPS_B] * phd)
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
    drive, dtorque = motor_torque(u, thd, torque, p[K_M], p[C_O], p[TAU_E])
    b1 = drive - n11 * thd * thd - n12 * phd * phd - w1 - r1
    b2 = -n21 * thd * thd - w2 - r2
    if p[ANY_FORCE] != 0.0:
        # Q_theta = q1 + k1 theta'' + k2 phi'': the acceleration terms move to the left,
        # so the theta row of the mass matrix becomes (m11 - k1, m12 - k2).
        q1, q2, k1, k2 = effect_forces(th, ph, thd, phd, s, c, sph, cph, G, F, F1, H, H1, w1, u, p)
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
