"""Residual signatures of the catalogue's effects: regression columns for the diagnosis.

The diagnosis computes the inverse-dynamics residual of the paper's model
(Eq. 7) from measured motion,

    r = M(q) q'' + N(q) q'^2 + w(q) + r_e(q, q') - f_e(t)        (:func:`residual`),

and regresses it on candidate terms, in the spirit of sparse regression
(SINDy). If the rig has an extra generalised force Q, then r = Q on the
rig's own motion; if the encoders are off by delta, r is the paper's
residual at shifted angles, delta dr/dq to first order. For every effect,
:func:`signature` gives those columns per unit of its headline magnitude:

    r_theta ~ headline * q_theta[:, j],   r_phi ~ headline * q_phi[:, j]

* ``kind = "single"``: one column (tilt, offsets, inductance, slider load);
* ``kind = "grid"``: one column per value of a shape parameter (Stribeck's
  v_st, air drag's r_a); the columns are alternatives, use one at a time;
* ``kind = "components"``: columns used together (the imbalance's cos/sin
  pair); :meth:`Signature.values` turns the coefficients into the effect's
  parameters.

The columns are evaluated at the baseline's parameters (the paper's symbols
of ``params``; its effects are ignored) and are exact for effects linear in
their headline (air drag, imbalance, Stribeck) and first order otherwise
(tilt, slider load, inductance, offsets): docs/effects.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from model import effects as fx
from model.effects import CATALOGUE, TWO_OVER_PI, effect_by_name, slider_normal
from model.equations import A, C_O, C_S, EPS_S, K_M, T_S, accelerations, gravity, inertia_terms, pack, resistance
from model.params import Params

STRIBECK_V_ST_GRID = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
"""Default grid of Stribeck speeds v_st for the pivot-stribeck columns, rad/s."""

AIR_DRAG_R_A_GRID = (0.03, 0.05, 0.1, 0.2, 0.4)
"""Default grid of centre-of-drag distances r_a for the air-drag columns, m."""

THETA_STEP_RAD = 1e-6
"""Step of the central difference for the theta-offset column, rad (error ~1e-10 relative)."""


@dataclass(frozen=True, eq=False)
class Motion:
    """Measured motion: what the encoders report and its derivatives, one sample per entry.

    t in s; theta, phi in rad (unwrapped, as recorded); their first and second
    derivatives in rad/s and rad/s^2; u the motor voltage in V.
    """

    t: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    theta_dot: np.ndarray
    phi_dot: np.ndarray
    theta_ddot: np.ndarray
    phi_ddot: np.ndarray
    u: np.ndarray

    def __post_init__(self):
        n = None
        for name in ("t", "theta", "phi", "theta_dot", "phi_dot", "theta_ddot", "phi_ddot", "u"):
            arr = np.ascontiguousarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if n is not None and arr.shape[0] != n:
                raise ValueError(f"Motion.{name} has {arr.shape[0]} samples, t has {n}")
            n = arr.shape[0]
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return self.t.shape[0]

    def shifted(self, d_theta: float = 0.0, d_phi: float = 0.0) -> "Motion":
        """The same motion with the angles shifted (rad), as an encoder offset would report it."""
        return Motion(self.t, self.theta + d_theta, self.phi + d_phi, self.theta_dot, self.phi_dot,
                      self.theta_ddot, self.phi_ddot, self.u)


@dataclass(frozen=True, eq=False)
class Signature:
    """An effect's regression columns (N m per unit of its headline) on a motion.

    ``q_theta`` and ``q_phi`` are (n_samples, n_columns); ``names`` label the
    columns; ``kind`` says how to use them (module docstring); for a grid,
    ``shape_key`` and ``shape_values`` give the shape parameter of each column.
    """

    effect: str
    names: tuple[str, ...]
    q_theta: np.ndarray
    q_phi: np.ndarray
    kind: str
    shape_key: str | None = None
    shape_values: tuple[float, ...] = ()

    @property
    def matrix(self) -> np.ndarray:
        """The columns with the theta rows over the phi rows, (2 n_samples, n_columns), N m."""
        return np.vstack([self.q_theta, self.q_phi])

    def values(self, coef, column: int = 0) -> dict[str, float]:
        """The effect's parameters (catalogue keys) for fitted coefficients.

        single: ``coef`` is the headline; grid: the headline for column
        ``column``; components: all coefficients at once.
        """
        effect = effect_by_name(self.effect)
        if self.kind == "components":
            a, b = (float(x) for x in coef)  # crank-imbalance: m_e_e cos(delta), m_e_e sin(delta)
            return {"m_e_e": math.hypot(a, b), "delta": math.atan2(b, a)}
        out = {effect.headline: float(coef)}
        if self.kind == "grid":
            out[self.shape_key] = float(self.shape_values[column])
        for prm in effect.params:
            out.setdefault(prm.key, prm.default)
        return out


# ---------------------------------------------------------------------------
# the paper's residual, the effects' forces, motion from a simulation


@njit(cache=True, nogil=True, error_model='numpy')
def _residual_kernel(th, ph, thd, phd, thdd, phdd, u, p, r1, r2):
    for i in range(th.shape[0]):
        s = math.sin(th[i])
        c = math.cos(th[i])
        sph = math.sin(ph[i])
        cph = math.cos(ph[i])
        m11, m12, m22, n11, n12, n21, G, F, F1, H, H1 = inertia_terms(s, c, sph, cph, p)
        w1, w2 = gravity(c, sph, p)
        e1, e2 = resistance(thd[i], phd[i], F, p)
        td2 = thd[i] * thd[i]
        r1[i] = (m11 * thdd[i] + m12 * phdd[i] + n11 * td2 + n12 * phd[i] * phd[i] + w1 + e1
                 + p[C_O] * thd[i] - p[K_M] * u[i])
        r2[i] = m12 * thdd[i] + m22 * phdd[i] + n21 * td2 + w2 + e2


def residual(params: Params, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """The paper's inverse-dynamics residual (r_theta, r_phi) in N m on measured motion.

    r = M q'' + N q'^2 + w + r_e - f_e of Eq. 7 with the paper's symbols of
    ``params`` (its effects are ignored): zero on motion the paper's model made.
    """
    p, _ = pack(params.without_effects())
    r1 = np.empty(len(motion))
    r2 = np.empty(len(motion))
    _residual_kernel(motion.theta, motion.phi, motion.theta_dot, motion.phi_dot, motion.theta_ddot,
                     motion.phi_ddot, motion.u, p, r1, r2)
    return r1, r2


@njit(cache=True, nogil=True, error_model='numpy')
def _forces_kernel(th, ph, thd, phd, thdd, phdd, p, q1, q2):
    for i in range(th.shape[0]):
        s = math.sin(th[i])
        c = math.cos(th[i])
        sph = math.sin(ph[i])
        cph = math.cos(ph[i])
        m11, m12, m22, n11, n12, n21, G, F, F1, H, H1 = inertia_terms(s, c, sph, cph, p)
        w1, w2 = gravity(c, sph, p)
        a1, a2, k1, k2 = fx.effect_forces(th[i], ph[i], thd[i], phd[i], s, c, sph, cph, G, F, F1, H, H1, w1, p)
        q1[i] = a1 + k1 * thdd[i] + k2 * phdd[i]
        q2[i] = a2


def generalised_forces(params: Params, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """(Q_theta, Q_phi) in N m of the force effects switched on in ``params``, on the physical motion.

    The angles of ``motion`` are taken as physical (measurement effects play
    no part); the accelerations enter the load-dependent slider friction.
    """
    p, _ = pack(params)
    q1 = np.empty(len(motion))
    q2 = np.empty(len(motion))
    _forces_kernel(motion.theta, motion.phi, motion.theta_dot, motion.phi_dot, motion.theta_ddot,
                   motion.phi_ddot, p, q1, q2)
    return q1, q2


@njit(cache=True, nogil=True, error_model='numpy')
def _accelerations_kernel(th, ph, thd, phd, torque, u, p, thdd, phdd):
    for i in range(th.shape[0]):
        a1, a2, _ = accelerations(th[i], ph[i], thd[i], phd[i], torque[i], u[i], p)
        thdd[i] = a1
        phdd[i] = a2


def motion_from_result(res) -> Motion:
    """The Motion a perfect rig would record for a simulation (``model.integrate.SimResult``).

    Angles as the encoders report them (measurement effects included), the
    accelerations from the model at the physical state.
    """
    p, _ = pack(res.params)
    dth, dph = fx._offsets(res.params)
    th = np.ascontiguousarray(res.theta - dth)
    ph = np.ascontiguousarray(res.phi - dph)
    torque = np.ascontiguousarray(res.extra[0]) if res.extra.shape[0] else np.zeros(len(res.t))
    thdd = np.empty(len(res.t))
    phdd = np.empty(len(res.t))
    _accelerations_kernel(th, ph, res.theta_dot, res.phi_dot, torque, res.voltage, p, thdd, phdd)
    return Motion(res.t, res.theta, res.phi, res.theta_dot, res.phi_dot, thdd, phdd, res.voltage)


# ---------------------------------------------------------------------------
# the columns, effect by effect


@njit(cache=True, nogil=True, error_model='numpy')
def _kinematics_kernel(th, p, F, F1, H):
    for i in range(th.shape[0]):
        s = math.sin(th[i])
        c = math.cos(th[i])
        out = inertia_terms(s, c, 0.0, 1.0, p)
        F[i] = out[7]
        F1[i] = out[8]
        H[i] = out[9]


def _kinematics(params: Params, theta: np.ndarray):
    p, _ = pack(params.without_effects())
    F = np.empty(theta.shape[0])
    F1 = np.empty(theta.shape[0])
    H = np.empty(theta.shape[0])
    _kinematics_kernel(theta, p, F, F1, H)
    return p, F, F1, H


def _one(effect, q_theta, q_phi, name=None) -> Signature:
    return Signature(effect, (name or effect_by_name(effect).headline,), q_theta[:, None], q_phi[:, None], "single")


def _motor_inductance(params, motion, grid=None):
    # r = M - (K_M u - C_O theta') = -tau_e dM/dt ~ -tau_e d/dt (K_M u - C_O theta') to first order
    du = np.gradient(motion.u, motion.t) if len(motion) > 1 else np.zeros(len(motion))
    q = params.C_O * motion.theta_ddot - params.K_M * du
    return _one("motor-inductance", q, np.zeros(len(motion)))


def _air_drag(params, motion, grid=None):
    grid = AIR_DRAG_R_A_GRID if grid is None else tuple(grid)
    p, F, _, _ = _kinematics(params, motion.theta)
    a = params.a
    cph, sph = np.cos(motion.phi), np.sin(motion.phi)
    qt, qp = [], []
    for ra in grid:
        vx = -a * F * motion.theta_dot + ra * cph * motion.phi_dot
        vy = ra * sph * motion.phi_dot
        kv = np.hypot(vx, vy) / ra ** 3            # per unit c_a
        qt.append(kv * vx * a * F)
        qp.append(-kv * ra * (vx * cph + vy * sph))
    return Signature("air-drag", tuple(f"c_a at r_a = {ra:g} m" for ra in grid), np.column_stack(qt),
                     np.column_stack(qp), "grid", "r_a", grid)


def _crank_imbalance(params, motion, grid=None):
    # -m_e_e g cos(theta + delta) = (m_e_e cos delta)(-g cos theta) + (m_e_e sin delta)(g sin theta)
    g = params.g
    qt = np.column_stack([-g * np.cos(motion.theta), g * np.sin(motion.theta)])
    return Signature("crank-imbalance", ("m_e_e cos(delta)", "m_e_e sin(delta)"), qt, np.zeros_like(qt),
                     "components")


def _pivot_stribeck(params, motion, grid=None):
    grid = STRIBECK_V_ST_GRID if grid is None else tuple(grid)
    sgn = TWO_OVER_PI * np.arctan(params.eps_B * motion.phi_dot)
    qp = np.column_stack([-sgn * np.exp(-(motion.phi_dot / v) ** 2) for v in grid])
    return Signature("pivot-stribeck", tuple(f"M_st at v_st = {v:g} rad/s" for v in grid), np.zeros_like(qp), qp,
                     "grid", "v_st", grid)


def _guide_tilt(params, motion, grid=None):
    # d/d alpha at alpha = 0 of minus the tilted potential's gradient
    _, F, F1, _ = _kinematics(params, motion.theta)
    v = params
    qt = -v.g * v.a * (F1 * v.m_b + F * (v.m_s + v.m))
    qp = v.m * v.g * v.r * np.cos(motion.phi)
    return _one("guide-tilt", qt, qp)


def _phi_offset(params, motion, grid=None):
    # d r / d phi: the coupling terms and the pendulum's gravity
    _, F, _, H = _kinematics(params, motion.theta)
    v = params
    sph, cph = np.sin(motion.phi), np.cos(motion.phi)
    amrF = v.a * v.m * v.r * F
    qt = amrF * (sph * motion.phi_ddot + cph * motion.phi_dot ** 2)
    qp = amrF * sph * motion.theta_ddot + v.r * H * sph * motion.theta_dot ** 2 + v.m * v.g * v.r * cph
    return _one("phi-offset", qt, qp)


def _theta_offset(params, motion, grid=None):
    # d r / d theta by a central difference: every term of Eq. 7 depends on theta
    h = THETA_STEP_RAD
    up = residual(params, motion.shifted(d_theta=h))
    down = residual(params, motion.shifted(d_theta=-h))
    return _one("theta-offset", (up[0] - down[0]) / (2 * h), (up[1] - down[1]) / (2 * h))


@njit(cache=True, nogil=True, error_model='numpy')
def _slider_load_kernel(th, ph, thd, phd, thdd, phdd, p, out):
    for i in range(th.shape[0]):
        s = math.sin(th[i])
        c = math.cos(th[i])
        sph = math.sin(ph[i])
        cph = math.cos(ph[i])
        m11, m12, m22, n11, n12, n21, G, F, F1, H, H1 = inertia_terms(s, c, sph, cph, p)
        xbd = -p[A] * F * thd[i]
        sig = TWO_OVER_PI * math.atan(p[EPS_S] * xbd)
        f_paper = -(p[C_S] * xbd + p[T_S] * sig)
        x0, xt, xp, tb = slider_normal(s, c, sph, cph, thd[i], phd[i], G, F, F1, H, H1, f_paper, p)
        out[i] = p[A] * F * sig * (x0 + xt * thdd[i] + xp * phdd[i])


def _slider_load_friction(params, motion, grid=None):
    # a F sig (N - N_0) with N from the measured accelerations and the paper's friction
    p, _ = pack(params.without_effects())
    q = np.empty(len(motion))
    _slider_load_kernel(motion.theta, motion.phi, motion.theta_dot, motion.phi_dot, motion.theta_ddot,
                        motion.phi_ddot, p, q)
    return _one("slider-load-friction", q, np.zeros(len(motion)))


SIGNATURES = {
    "motor-inductance": _motor_inductance,
    "air-drag": _air_drag,
    "crank-imbalance": _crank_imbalance,
    "pivot-stribeck": _pivot_stribeck,
    "guide-tilt": _guide_tilt,
    "phi-offset": _phi_offset,
    "theta-offset": _theta_offset,
    "slider-load-friction": _slider_load_friction,
}
assert set(SIGNATURES) == {e.name for e in CATALOGUE}


def signature(name: str, params: Params, motion: Motion, grid=None) -> Signature:
    """The regression columns of effect ``name`` on ``motion``, at the baseline ``params``.

    ``grid``: the shape values for a grid effect (v_st in rad/s for
    pivot-stribeck, r_a in m for air-drag); None takes the module's default.
    """
    effect_by_name(name)
    return SIGNATURES[name](params, motion, grid)


def all_signatures(params: Params, motion: Motion) -> list[Signature]:
    """Every catalogue effect's signature on ``motion``, in catalogue order."""
    return [signature(e.name, params, motion) for e in CATALOGUE]

