"""The catalogue of physical effects that the paper's model leaves out, each declared once.

An effect is one :class:`Effect`, declared in one section of this module by
``declare(Effect(...))``: its parameters with units, bounds, scale and a
typical magnitude, the physical story, its term in the equations of motion
and its regression columns for the diagnosis. Everything else is built from
the declarations: the packed parameter vector (``model.layout``), the compiled
sum of the force terms (``model.equations.effect_forces``), validation and
TOML (``model.params``), the signatures (``model.signatures``). An effect is
switched on in a parameter set (``Params.with_effect("air-drag", c_a=5e-6)``
or an ``[effects.air-drag]`` table in TOML); the simulator, the simulated rig,
the comparison, the sweep and the diagnosis then all use it. Derivations,
magnitudes and the steps to add one: ``docs/effects.md``.

Effects enter the equations in one of three ways, so that none of them copies
the model:

* an extra generalised force (``force``): air drag, crank imbalance, Stribeck
  friction, guide tilt, load-dependent slider friction;
* an extra state with its own equation (:func:`motor_torque`): inductance;
* a measurement term on what the encoders report: phi and theta offsets
  (:func:`measured_state`, :func:`physical_state`).

A force term is a small compiled function that returns
``(q_theta, q_phi, k_theta, k_phi)``: Q_theta = q_theta + k_theta theta'' +
k_phi phi'' and Q_phi = q_phi, in N m (the k in kg m^2; only the slider's
load-dependent friction depends on the accelerations). Its argument names say
what it reads, and ``model.equations`` passes them by name: the state and the
paper's Eq. 3 factors at hand in the right-hand side (:data:`STATE_ARGS`),
the paper's symbols (``model.params.NAMES``) and any effect's keys. So this
module knows nothing of the packed layout. The term is evaluated only while
the effect's headline differs from its neutral value.

Regression columns (``columns``) take a :class:`Baseline`, the paper's model
along a measured motion, and return (q_theta, q_phi) per unit of the
headline: one column, one per value of a shape parameter (``grid``), or a set
used together (``components``); ``model.signatures`` turns them into a
``Signature``.

This module imports nothing of the rest of ``model`` but its errors, so that
``model.params`` can validate against the catalogue.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
from numba import njit

from model.errors import RigError

__all__ = ["EffectParam", "Components", "Baseline", "Effect", "CATALOGUE", "CANDIDATES", "Term", "TERMS", "N_TERMS",
           "term_values", "term_columns", "STATE_ARGS", "effect_by_name",
           "validate_effects", "extra_states", "slider_normal", "motor_torque", "encoder_offsets",
           "measured_state", "physical_state", "rest_angle", "STRIBECK_V_ST_GRID", "AIR_DRAG_R_A_GRID",
           "THETA_STEP_RAD", "TWO_OVER_PI"]

TWO_OVER_PI = 2.0 / math.pi

STATE_ARGS: tuple[str, ...] = ("th", "ph", "thd", "phd", "s", "c", "sph", "cph", "G", "F", "F1", "H", "H1", "w1",
                               "u")
"""What a force term may read besides parameters: theta, phi (rad), their rates (rad/s), sin and cos of
theta (s, c) and of phi (sph, cph), the paper's Eq. 3 factors G, F, F1, H, H1, its gravity torque w1 (N m)
and the motor voltage u (V)."""

_JIT = dict(cache=True, nogil=True, error_model='numpy')


@dataclass(frozen=True)
class EffectParam:
    """One parameter of an effect: key, unit, meaning, typical value and fit bounds."""

    key: str
    unit: str
    doc: str
    default: float   # a typical magnitude on a rig like this one
    lower: float     # bounds for fitting and validation
    upper: float
    scale: str       # "log" for positive magnitudes, "linear" for signed values or angles
    neutral: float   # the value packed when the effect is off (the term vanishes or is never evaluated)


@dataclass(frozen=True)
class Components:
    """Columns used together: their names and the effect's parameters for their coefficients."""

    names: tuple[str, ...]
    to_values: Callable[[Sequence[float]], dict[str, float]]


@dataclass(frozen=True, eq=False)
class Baseline:
    """The paper's model along a measured motion: what an effect's columns are computed from.

    ``params`` is the baseline ``model.params.Params`` (its effects play no
    part), ``motion`` a ``model.signatures.Motion``; G, F, F1, H, H1 are the
    paper's Eq. 3 factors along ``motion.theta``; ``residual(motion)`` is the
    paper's residual (r_theta, r_phi) in N m at ``params``.
    """

    params: object
    motion: object
    G: np.ndarray
    F: np.ndarray
    F1: np.ndarray
    H: np.ndarray
    H1: np.ndarray
    residual: Callable


@dataclass(frozen=True)
class Effect:
    """A physical effect, declared once: parameters, story, term in the equations, regression columns.

    ``force``: its compiled generalised force (module docstring), None for a
    state or measurement effect. ``columns(baseline, grid)``: its regression
    columns (q_theta, q_phi) in N m per unit of the headline. A grid effect
    names its ``shape`` parameter and the default ``grid`` of its values; a
    ``components`` effect has several columns used together.
    """

    name: str
    summary: str
    story: str
    params: tuple[EffectParam, ...]
    headline: str            # the key of its one headline magnitude
    columns: Callable[[Baseline, tuple[float, ...]], tuple[np.ndarray, np.ndarray]]
    force: Callable | None = None
    states: int = 0          # extra states it adds to the integrator
    measurement: bool = False  # acts on what the encoders report, not on the motion
    shape: str | None = None
    grid: tuple[float, ...] = ()
    components: Components | None = None
    candidate: bool = True   # tried by the diagnosis as a cause (found-terms is not: discovery fills it)

    def __post_init__(self):
        keys = [p.key for p in self.params]
        if self.headline not in keys or (self.shape is not None and self.shape not in keys):
            raise ValueError(f"effect {self.name}: headline and shape must be among its keys {keys}")
        if self.force is not None and (self.states or self.measurement):
            raise ValueError(f"effect {self.name}: a force effect adds no state and measures nothing")
        if bool(self.grid) != (self.shape is not None):
            raise ValueError(f"effect {self.name}: a grid needs its shape parameter, and only a grid has one")

    def param(self, key: str) -> EffectParam:
        for p in self.params:
            if p.key == key:
                return p
        raise KeyError(key)


_DECLARED: list[Effect] = []


def declare(effect: Effect) -> Effect:
    """Add an effect to the catalogue (in declaration order, which is also the packed order)."""
    if any(e.name == effect.name for e in _DECLARED):
        raise ValueError(f"effect {effect.name} declared twice")
    _DECLARED.append(effect)
    return effect


def _zeros(base: Baseline) -> np.ndarray:
    return np.zeros(len(base.motion))


@njit(**_JIT, inline='always')
def slider_normal(s, c, sph, cph, thd, phd, G, F, F1, H, H1, f_x, a, b, b1, m, m_b, m_s, I_b, r):
    """The guide's normal force on the slider minus its static value, N - N_0 (N), in parts.

    N - N_0 = X0 + X_theta theta_ddot + X_phi phi_ddot, for a horizontal force
    f_x (N) of the guide on the slider (its friction); also returns tan beta of
    the rod. From the vertical balance of slider and pendulum and the rod's
    moment balance about the crank pin A (docs/effects.md); at rest N = N_0 =
    (m_s + m + m_b b1/b) g for every crank angle. The paper's symbols in SI.
    """
    k = a / b
    tb = k * s * G                       # tan beta, sin beta = (a/b) sin theta
    th2 = thd * thd
    # accelerations of the slider, the rod's centre and the pendulum's centre, as
    # (coefficient of theta_ddot, of phi_ddot, the rest)
    xb_t, xb_0 = -a * F, -(H / m) * th2  # H = a m dF/dtheta
    c2x_t, c2x_0 = -a * F1, -(H1 / m_b) * th2
    e = a * (1.0 - b1 / b)
    c2y_t, c2y_0 = e * c, -e * s * th2
    c4x_p, c4x_0 = r * cph, xb_0 - r * sph * phd * phd
    c4y_p, c4y_0 = r * sph, r * cph * phd * phd
    bdd_t, bdd_0 = k * G * c, k * (G * G * G * k * k * s * c * c - G * s) * th2   # beta_ddot
    rod = m_b * b1 / b
    ib = I_b * G / b                     # I_b / (b cos beta)
    x_t = rod * (c2y_t + tb * c2x_t) - ib * bdd_t + tb * (m_s + m) * xb_t
    x_p = m * c4y_p + tb * m * c4x_p
    x_0 = (m * c4y_0 + rod * (c2y_0 + tb * c2x_0) - ib * bdd_0
           + tb * (m_s * xb_0 + m * c4x_0 - f_x))
    return x_0, x_t, x_p, tb


# ---------------------------------------------------------------------------
# motor-inductance: an extra state


@njit(**_JIT, inline='always')
def motor_torque(u, thd, torque, K_M, C_O, tau_e):
    """Motor torque on the disk minus the back-EMF (N m), and d(torque)/dt (N m/s).

    Without inductance (tau_e = 0) this is the paper's folded form K_M u -
    C_O theta_dot and the derivative is 0. With tau_e > 0 (s) the torque is a
    state (``torque``, N m) obeying tau_e dM/dt = K_M u - C_O theta_dot - M.
    """
    drive = K_M * u - C_O * thd
    if tau_e > 0.0:
        return torque, (drive - torque) / tau_e
    return drive, 0.0


def _motor_inductance_columns(base, grid):
    # r = M - (K_M u - C_O theta') = -tau_e dM/dt ~ -tau_e d/dt (K_M u - C_O theta') to first order
    mo, v = base.motion, base.params
    du = np.gradient(mo.u, mo.t) if len(mo) > 1 else np.zeros(len(mo))
    return v.C_O * mo.theta_ddot - v.K_M * du, _zeros(base)


declare(Effect(
    name="motor-inductance",
    summary="armature inductance L > 0: the motor torque lags the voltage by tau_e = L/R",
    story=(
        "Eq. 5 with L > 0. Multiplying it by K_T i_g / R gives tau_e dM/dt = K_M u - C_O theta_dot - M "
        "for the torque M on the disk, an extra state. The paper folds the joint's viscous c_O into "
        "C_O together with the back-EMF; with inductance they separate, and all of C_O is taken as "
        "back-EMF (c_O is not identifiable from these runs). Small brushed gearmotors have L/R of "
        "0.1-2 ms; a long cable or a current-limited supply can make it look like 10 ms or more."),
    params=(EffectParam("tau_e", "s", "electrical time constant L/R", 1e-3, 5e-4, 0.2, "log", 0.0),),
    headline="tau_e",
    columns=_motor_inductance_columns,
    states=1,
))


# ---------------------------------------------------------------------------
# air-drag

AIR_DRAG_R_A_GRID = (0.03, 0.05, 0.1, 0.2, 0.4)
"""Default grid of centre-of-drag distances r_a for the air-drag columns, m."""


@njit(**_JIT, inline='always')
def _air_drag_force(thd, phd, sph, cph, F, a, c_a, r_a):
    # -k |v| v at the centre of drag P, v = slider speed + swing
    vx = -a * F * thd + r_a * cph * phd
    vy = r_a * sph * phd
    kv = c_a / (r_a * r_a * r_a) * math.sqrt(vx * vx + vy * vy)
    return kv * vx * a * F, -(kv * r_a * (vx * cph + vy * sph)), 0.0, 0.0  # F_x dP_x/dtheta, dP_x/dtheta = -a F


def _air_drag_columns(base, grid):
    mo, a, F = base.motion, base.params.a, base.F
    cph, sph = np.cos(mo.phi), np.sin(mo.phi)
    qt, qp = [], []
    for ra in grid:
        vx = -a * F * mo.theta_dot + ra * cph * mo.phi_dot
        vy = ra * sph * mo.phi_dot
        kv = np.hypot(vx, vy) / ra ** 3            # per unit c_a
        qt.append(kv * vx * a * F)
        qp.append(-kv * ra * (vx * cph + vy * sph))
    return np.column_stack(qt), np.column_stack(qp)


declare(Effect(
    name="air-drag",
    summary="quadratic air drag on the pendulum, c_a phi_dot |phi_dot| when the pivot stands still",
    story=(
        "Drag force -k |v| v on the pendulum at its centre of drag P, a distance r_a below the pivot, "
        "with v the velocity of P through the air: the slider's speed plus the swing. k = c_a / r_a^3, "
        "so that with the pivot at rest the torque is exactly -c_a phi_dot |phi_dot|; the pivot's "
        "motion (up to a |theta_dot| ~ 0.8 m/s, as fast as the swing) adds a torque on phi and loads "
        "the crank. c_a ~ rho C_d w L^4 / 8 for a bar of width w and length L about its end: "
        "1e-6 N m s^2 for a thin rod, 5e-6 for this rig's 0.27 m pendulum, 3e-5 for a paddle."),
    params=(
        EffectParam("c_a", "N m s^2", "quadratic drag coefficient of the swing (pivot at rest)", 5e-6, 1e-8,
                    1e-3, "log", 0.0),
        EffectParam("r_a", "m", "distance from the pivot to the pendulum's centre of drag", 0.1, 0.02, 0.5,
                    "log", 0.1),
    ),
    headline="c_a",
    force=_air_drag_force,
    columns=_air_drag_columns,
    shape="r_a",
    grid=AIR_DRAG_R_A_GRID,
))


# ---------------------------------------------------------------------------
# crank-imbalance


@njit(**_JIT, inline='always')
def _crank_imbalance_force(th, g, m_e_e, delta, alpha):
    # potential m_e_e g sin(theta + delta - alpha) in the (tilted) gravity
    return -(m_e_e * g * math.cos(th + delta - alpha)), 0.0, 0.0, 0.0


def _crank_imbalance_columns(base, grid):
    # -m_e_e g cos(theta + delta) = (m_e_e cos delta)(-g cos theta) + (m_e_e sin delta)(g sin theta)
    g, th = base.params.g, base.motion.theta
    qt = np.column_stack([-g * np.cos(th), g * np.sin(th)])
    return qt, np.zeros_like(qt)


def _imbalance_values(coef) -> dict[str, float]:
    a, b = (float(x) for x in coef)  # m_e_e cos(delta), m_e_e sin(delta)
    return {"m_e_e": math.hypot(a, b), "delta": math.atan2(b, a)}


declare(Effect(
    name="crank-imbalance",
    summary="the disk's centre of mass off its axis: a gravity torque m_e_e g cos(theta + delta)",
    story=(
        "An eccentric mass m_e at radius e on the disk (a set screw, the crank pin's boss) adds the "
        "potential m_e e g sin(theta + delta), so Q_theta = -m_e_e g cos(theta + delta), once per "
        "revolution. Its inertia m_e e^2 is absorbed in I_O. Typical 1e-4 to 2e-3 kg m."),
    params=(
        EffectParam("m_e_e", "kg m", "imbalance m_e * e of the disk", 5e-4, 1e-6, 0.05, "log", 0.0),
        EffectParam("delta", "rad", "angle of the imbalance against the crank pin", 0.0, -math.pi,
                    math.pi, "linear", 0.0),
    ),
    headline="m_e_e",
    force=_crank_imbalance_force,
    columns=_crank_imbalance_columns,
    components=Components(("m_e_e cos(delta)", "m_e_e sin(delta)"), _imbalance_values),
))


# ---------------------------------------------------------------------------
# pivot-stribeck

STRIBECK_V_ST_GRID = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
"""Default grid of Stribeck speeds v_st for the pivot-stribeck columns, rad/s."""


@njit(**_JIT, inline='always')
def _pivot_stribeck_force(phd, eps_B, M_st, v_st):
    x = phd / v_st
    return 0.0, -(M_st * TWO_OVER_PI * math.atan(eps_B * phd) * math.exp(-x * x)), 0.0, 0.0


def _pivot_stribeck_columns(base, grid):
    mo = base.motion
    sgn = TWO_OVER_PI * np.arctan(base.params.eps_B * mo.phi_dot)
    qp = np.column_stack([-sgn * np.exp(-(mo.phi_dot / v) ** 2) for v in grid])
    return np.zeros_like(qp), qp


declare(Effect(
    name="pivot-stribeck",
    summary="a Stribeck peak in the pivot friction at low phi_dot, fading over v_st",
    story=(
        "Real bearings stick harder at low speed than the paper's arctan law allows. On top of it: "
        "Q_phi = -M_st (2/pi) arctan(eps_B phi_dot) exp(-(phi_dot / v_st)^2): the same smoothed sign "
        "as the paper's pivot friction, an extra M_st at low speed that fades above v_st. Typical "
        "M_st of the order of M_B (1e-3 N m), v_st 0.2-2 rad/s."),
    params=(
        EffectParam("M_st", "N m", "extra friction torque at low pivot speed", 1e-3, 1e-6, 0.05, "log",
                    0.0),
        EffectParam("v_st", "rad/s", "Stribeck speed over which the extra torque fades", 1.0, 0.05, 20.0,
                    "log", 1.0),
    ),
    headline="M_st",
    force=_pivot_stribeck_force,
    columns=_pivot_stribeck_columns,
    shape="v_st",
    grid=STRIBECK_V_ST_GRID,
))


# ---------------------------------------------------------------------------
# guide-tilt


@njit(**_JIT, inline='always')
def _guide_tilt_force(ph, sph, F, F1, w1, a, g, m_b, m_s, m, r, alpha):
    # the tilted potential's gradient minus the level one's (already in w)
    w1_tilt = math.cos(alpha) * w1 + math.sin(alpha) * g * a * (F * (m_s + m) + F1 * m_b)
    return -(w1_tilt - w1), -(m * g * r * (math.sin(ph - alpha) - sph)), 0.0, 0.0


def _guide_tilt_columns(base, grid):
    # d/d alpha at alpha = 0 of minus the tilted potential's gradient
    v = base.params
    qt = -v.g * v.a * (base.F1 * v.m_b + base.F * (v.m_s + v.m))
    qp = v.m * v.g * v.r * np.cos(base.motion.phi)
    return qt, qp


declare(Effect(
    name="guide-tilt",
    summary="the rig's plane rotated by alpha: gravity along the guide, the pendulum hangs at phi = alpha",
    story=(
        "If the guide is not level, gravity is g (sin alpha, -cos alpha) in the rig's frame: it pulls "
        "the slider, rod and pendulum along the guide and the pendulum's rest angle becomes phi = "
        "alpha. The potential is sum_i m_i g (y_i cos alpha - x_i sin alpha) over the rod, the slider "
        "and the pendulum (the disk is centred at O). Positive alpha pulls towards +x (the slider's "
        "far end). A rig levelled by eye is off by 0.005-0.03 rad."),
    params=(EffectParam("alpha", "rad", "tilt of the guide against the horizontal", 0.01, -0.2, 0.2,
                        "linear", 0.0),),
    headline="alpha",
    force=_guide_tilt_force,
    columns=_guide_tilt_columns,
))


# ---------------------------------------------------------------------------
# phi-offset and theta-offset: measurement effects

THETA_STEP_RAD = 1e-6
"""Step of the central difference for the theta-offset column, rad (error ~1e-10 relative)."""


def _phi_offset_columns(base, grid):
    # d r / d phi: the coupling terms and the pendulum's gravity
    mo, v = base.motion, base.params
    sph, cph = np.sin(mo.phi), np.cos(mo.phi)
    amrF = v.a * v.m * v.r * base.F
    qt = amrF * (sph * mo.phi_ddot + cph * mo.phi_dot ** 2)
    qp = amrF * sph * mo.theta_ddot + v.r * base.H * sph * mo.theta_dot ** 2 + v.m * v.g * v.r * cph
    return qt, qp


declare(Effect(
    name="phi-offset",
    summary="the pendulum encoder's zero is off by delta_phi (a measurement effect)",
    story=(
        "The encoder reports phi + delta_phi: no force, but every phi the rig records is shifted, and a "
        "run started hanging at rest reads delta_phi at t = 0 (plus alpha if the guide is tilted). "
        "Typical 0.01-0.1 rad when the zero is set by eye."),
    params=(EffectParam("delta_phi", "rad", "offset of the pendulum encoder's zero", 0.03, -0.5, 0.5,
                        "linear", 0.0),),
    headline="delta_phi",
    columns=_phi_offset_columns,
    measurement=True,
))


def _theta_offset_columns(base, grid):
    # d r / d theta by a central difference: every term of Eq. 7 depends on theta
    h = THETA_STEP_RAD
    up = base.residual(base.motion.shifted(d_theta=h))
    down = base.residual(base.motion.shifted(d_theta=-h))
    return (up[0] - down[0]) / (2 * h), (up[1] - down[1]) / (2 * h)


declare(Effect(
    name="theta-offset",
    summary="the crank encoder's zero is off by delta_theta (a measurement effect)",
    story=(
        "The crank encoder reports theta + delta_theta: a crank pin at the bottom reads -pi/2 + "
        "delta_theta (or, if the acquisition sets the reading to -pi/2 at the start, the pin was at "
        "-pi/2 - delta_theta). No force, but the slider's stroke, the rod's gravity and every "
        "angle-domain comparison are shifted against the recorded crank angle. An offset slider-crank "
        "(the guide's line a distance e_s from O) moves the slider much the same way, |delta_theta| ~ "
        "e_s / b to leading order in a/b. Typical 0.005-0.05 rad when the pin is put at the bottom by "
        "eye."),
    params=(EffectParam("delta_theta", "rad", "offset of the crank encoder's zero", 0.02, -0.5, 0.5,
                        "linear", 0.0),),
    headline="delta_theta",
    columns=_theta_offset_columns,
    measurement=True,
))


# ---------------------------------------------------------------------------
# slider-load-friction


@njit(**_JIT, inline='always')
def _slider_load_friction_force(s, c, sph, cph, thd, phd, G, F, F1, H, H1, a, b, b1, m, m_b, m_s, I_b, r, c_s,
                                T_S, eps_s, mu_N):
    # mu_N (N - N_0) against the slider's motion, N from the accelerations
    xbd = -a * F * thd
    sig = TWO_OVER_PI * math.atan(eps_s * xbd)     # smoothed sign of the slider's speed
    f_paper = -(c_s * xbd + T_S * sig)              # the paper's friction force on the slider
    x0, xt, xp, tb = slider_normal(s, c, sph, cph, thd, phd, G, F, F1, H, H1, f_paper, a, b, b1, m, m_b, m_s,
                                   I_b, r)
    # the extra friction enters N through the rod (tan beta): N - N_0 = X / (1 - mu sig tan beta)
    kk = a * F * mu_N * sig / (1.0 - mu_N * sig * tb)
    return kk * x0, 0.0, kk * xt, kk * xp


@njit(**_JIT)
def _slider_load_kernel(th, ph, thd, phd, thdd, phdd, G, F, F1, H, H1, a, b, b1, m, m_b, m_s, I_b, r, c_s, T_S,
                        eps_s, out):
    for i in range(th.shape[0]):
        s = math.sin(th[i])
        c = math.cos(th[i])
        xbd = -a * F[i] * thd[i]
        sig = TWO_OVER_PI * math.atan(eps_s * xbd)
        f_paper = -(c_s * xbd + T_S * sig)
        x0, xt, xp, tb = slider_normal(s, c, math.sin(ph[i]), math.cos(ph[i]), thd[i], phd[i], G[i], F[i], F1[i],
                                       H[i], H1[i], f_paper, a, b, b1, m, m_b, m_s, I_b, r)
        out[i] = a * F[i] * sig * (x0 + xt * thdd[i] + xp * phdd[i])


def _slider_load_friction_columns(base, grid):
    # a F sig (N - N_0) with N from the measured accelerations and the paper's friction
    mo, v = base.motion, base.params
    q = np.empty(len(mo))
    _slider_load_kernel(mo.theta, mo.phi, mo.theta_dot, mo.phi_dot, mo.theta_ddot, mo.phi_ddot, base.G, base.F,
                        base.F1, base.H, base.H1, v.a, v.b, v.b1, v.m, v.m_b, v.m_s, v.I_b, v.r, v.c_s, v.T_S,
                        v.eps_s, q)
    return q, _zeros(base)


declare(Effect(
    name="slider-load-friction",
    summary="the slider's dry friction grows with its normal force: T_S + mu_N (N - N_0)",
    story=(
        "Coulomb friction is mu times the normal force, and the guide's normal force N on the slider "
        "is not constant: the pendulum's swing and the rod's inertia and gravity load it. The paper's "
        "T_S is the friction at the static load N_0 = (m_s + m + m_b b1/b) g (about 10 N); this adds "
        "mu_N (N - N_0), with N from the slider's and the rod's equations of motion, so it depends on "
        "the accelerations and is solved with them. mu_N = T_S / N_0 (0.066 with the paper's values) "
        "is a fully load-proportional plain guide, 0 a preloaded linear bearing."),
    params=(EffectParam("mu_N", "1", "friction coefficient of the slider's load-dependent part", 0.03, 1e-4,
                        0.3, "log", 0.0),),
    headline="mu_N",
    force=_slider_load_friction_force,
    columns=_slider_load_friction_columns,
))


# ---------------------------------------------------------------------------
# found-terms: what the diagnosis's term discovery finds outside the catalogue


@dataclass(frozen=True)
class Term:
    """A candidate term of the discovery library: a generalised force per unit of its coefficient.

    ``row``: "theta" (a torque on the crank) or "phi" (on the pendulum);
    ``factor``: the term in closed form; ``unit``: its coefficient's unit (the
    term's value times the coefficient is N m); ``size``: a typical magnitude
    of the coefficient on this rig (its fit bounds are +-1000 times it).
    """

    key: str
    row: str
    factor: str
    unit: str
    size: float


TERMS: tuple[Term, ...] = (
    Term("t_1", "theta", "1", "N m", 1e-3),
    Term("t_sin1", "theta", "sin(theta)", "N m", 1e-3),
    Term("t_cos1", "theta", "cos(theta)", "N m", 1e-3),
    Term("t_sin2", "theta", "sin(2 theta)", "N m", 1e-3),
    Term("t_cos2", "theta", "cos(2 theta)", "N m", 1e-3),
    Term("t_thd_abs", "theta", "theta_dot |theta_dot|", "N m s^2", 1e-5),
    Term("t_u_sin1", "theta", "u sin(theta)", "N m/V", 1e-4),
    Term("t_u_cos1", "theta", "u cos(theta)", "N m/V", 1e-4),
    Term("t_u3", "theta", "u^3", "N m/V^3", 1e-6),
    Term("t_xi_sgn", "theta", "a F sgn(x_dot) xi", "N", 1e-2),
    Term("t_xi2_sgn", "theta", "a F sgn(x_dot) xi^2", "N", 1e-2),
    Term("p_1", "phi", "1", "N m", 1e-4),
    Term("p_cos1", "phi", "cos(phi)", "N m", 1e-4),
    Term("p_sin2", "phi", "sin(2 phi)", "N m", 1e-4),
    Term("p_phd_abs", "phi", "phi_dot |phi_dot|", "N m s^2", 1e-6),
    Term("p_phd3", "phi", "phi_dot^3", "N m s^3", 1e-7),
    Term("p_thd", "phi", "theta_dot", "N m s", 1e-5),
)
"""The discovery library. xi = (x_s - b) / a is the slider's position from the middle of its stroke
(dimensionless, about -1 to 1), x_dot its speed and sgn(x_dot) = z / sqrt(1 + z^2), z = x_dot / X_DOT_SMOOTH_M_S,
a smoothed sign (algebraic, not the paper's arctan: within 0.5 % of +-1 at ten widths where the arctan
is 6 % short; a sharp friction along the guide was fitted 1.7 % large with the arctan, and the 1 % of its
torque left over was taken by other terms). a F sgn(x_dot) xi^k is the torque on the crank of a friction
force of 1 N xi^k against the slider's motion (a guide that drags more at one end). Terms the paper's fitted parameters
already are (u: K_M, theta_dot: C_O, phi_dot: c_B, sin(phi): m g r) are left out: a term must add what
the model cannot do by refitting. Seventeen, because the force term gets each coefficient as an
argument and CPython passes a call of more than 30 arguments as *args, which numba cannot inline."""

N_TERMS = len(TERMS)
X_DOT_SMOOTH_M_S = 0.01
"""Speed of the slider (m/s) below which the library's sgn(x_dot) is smoothed (a hundredth of its top speed)."""


@njit(**_JIT, inline='always')
def term_values(thd, phd, s, c, sph, cph, G, F, a, b, u):
    """Every term of :data:`TERMS` at one state, in that order (units: TERMS)."""
    z = (-a * F * thd) / X_DOT_SMOOTH_M_S
    sg = z / math.sqrt(1.0 + z * z)
    xi = c + (b / a) * (1.0 / G - 1.0)
    aFs = a * F * sg
    return (1.0, s, c, 2.0 * s * c, c * c - s * s, thd * abs(thd), u * s, u * c, u * u * u, aFs * xi, aFs * xi * xi,
            1.0, cph, 2.0 * sph * cph, phd * abs(phd), phd * phd * phd, thd)


# Not inlined: seventeen terms written into every stage of the integrator doubled its compile time (64 s
# to 121 s on this machine); a call with scalar arguments costs a few ns, and only while it is on.
@njit(**_JIT)
def _found_terms_force(thd, phd, s, c, sph, cph, G, F, a, b, u, scale, t_1, t_sin1, t_cos1, t_sin2, t_cos2,
                       t_thd_abs, t_u_sin1, t_u_cos1, t_u3, t_xi_sgn, t_xi2_sgn, p_1, p_cos1, p_sin2, p_phd_abs,
                       p_phd3, p_thd):
    v = term_values(thd, phd, s, c, sph, cph, G, F, a, b, u)
    q1 = (t_1 * v[0] + t_sin1 * v[1] + t_cos1 * v[2] + t_sin2 * v[3] + t_cos2 * v[4] + t_thd_abs * v[5]
          + t_u_sin1 * v[6] + t_u_cos1 * v[7] + t_u3 * v[8] + t_xi_sgn * v[9] + t_xi2_sgn * v[10])
    q2 = p_1 * v[11] + p_cos1 * v[12] + p_sin2 * v[13] + p_phd_abs * v[14] + p_phd3 * v[15] + p_thd * v[16]
    return scale * q1, scale * q2, 0.0, 0.0


@njit(**_JIT)
def _term_columns_kernel(th, ph, thd, phd, u, G, F, a, b, out):
    for i in range(th.shape[0]):
        v = term_values(thd[i], phd[i], math.sin(th[i]), math.cos(th[i]), math.sin(ph[i]), math.cos(ph[i]), G[i],
                        F[i], a, b, u[i])
        for j in range(len(v)):
            out[i, j] = v[j]


def term_columns(base: Baseline) -> np.ndarray:
    """Every term of :data:`TERMS` along the baseline's motion: an (n, N_TERMS) array (units: TERMS)."""
    mo, v = base.motion, base.params
    out = np.empty((len(mo), N_TERMS))
    _term_columns_kernel(mo.theta, mo.phi, mo.theta_dot, mo.phi_dot, mo.u, base.G, base.F, v.a, v.b, out)
    return out


def _found_terms_columns(base, grid):
    # per unit of the scale: the found terms as the parameter set has them (typical sizes if it has none)
    cols = term_columns(base)
    values = base.params.effects.get("found-terms", {t.key: t.size for t in TERMS})
    coef = np.array([float(values.get(t.key, 0.0)) for t in TERMS])
    theta = np.array([t.row == "theta" for t in TERMS])
    return cols[:, theta] @ coef[theta], cols[:, ~theta] @ coef[~theta]


declare(Effect(
    name="found-terms",
    summary="terms no catalogue effect has, found by the diagnosis's sparse regression (not a cause to try)",
    story=(
        "When the best catalogue model still leaves a systematic residual, the diagnosis regresses the "
        "inverse-dynamics residual on a library of physically typed terms (TERMS: harmonics of theta and "
        "phi, velocity laws, the voltage and its products, friction along the guide) and keeps the few "
        "that the data support (docs/diagnose.md). Their coefficients are this effect's parameters; "
        "scale multiplies them all (1 as found, 0 switches them off)."),
    params=(EffectParam("scale", "1", "factor on every found term (1 as found)", 1.0, 0.0, 10.0, "linear", 0.0),
            *(EffectParam(t.key, t.unit, f"coefficient of {t.factor} in the {t.row} torque", t.size,
                          -1000.0 * t.size, 1000.0 * t.size, "linear", 0.0) for t in TERMS)),
    headline="scale",
    force=_found_terms_force,
    columns=_found_terms_columns,
    candidate=False,
))


# ---------------------------------------------------------------------------
# the catalogue as a whole

CATALOGUE: tuple[Effect, ...] = tuple(_DECLARED)
"""Every effect, in declaration order (the order of the packed vector and of reports)."""

CANDIDATES: tuple[str, ...] = tuple(e.name for e in CATALOGUE if e.candidate)
"""The effects the diagnosis tries as causes (all but found-terms, which its discovery fills)."""

_BY_NAME = {e.name: e for e in CATALOGUE}


def effect_by_name(name: str) -> Effect:
    """The catalogue entry called ``name``; a RigError lists the known names otherwise."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise RigError(f"unknown effect (known: {', '.join(_BY_NAME)})", field=f"effects.{name}") from None


def validate_effects(effects: Mapping[str, Mapping[str, float]], path: object = None) -> None:
    """Refuse unknown effects, unknown or missing keys and values outside the bounds."""
    for name, values in effects.items():
        if name not in _BY_NAME:
            raise RigError(f"unknown effect (known: {', '.join(_BY_NAME)})", path=path, field=f"effects.{name}")
        effect = _BY_NAME[name]
        keys = {p.key for p in effect.params}
        for key in values:
            if key not in keys:
                raise RigError(f"unknown parameter of {name} (known: {', '.join(sorted(keys))})",
                               path=path, field=f"effects.{name}.{key}")
        for prm in effect.params:
            if prm.key not in values:
                raise RigError("missing parameter", path=path, field=f"effects.{name}.{prm.key}")
            v = values[prm.key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise RigError(f"must be a finite number in {prm.unit}, got {v!r}", path=path,
                               field=f"effects.{name}.{prm.key}")
            if not prm.lower <= v <= prm.upper:
                raise RigError(f"{v!r} {prm.unit} is outside [{prm.lower}, {prm.upper}] ({prm.doc})",
                               path=path, field=f"effects.{name}.{prm.key}")


def extra_states(effects: Mapping[str, Mapping[str, float]]) -> int:
    """How many states the switched-on effects add to the four of the paper's model."""
    return sum(_BY_NAME[n].states for n in effects if _active(n, effects[n]))


def _active(name: str, values: Mapping[str, float]) -> bool:
    effect = _BY_NAME[name]
    head = effect.param(effect.headline)
    return values[head.key] != head.neutral


def encoder_offsets(params) -> tuple[float, float]:
    """(delta_theta, delta_phi) in rad of the switched-on measurement effects of a Params (0 when off)."""
    e = params.effects
    return (float(e["theta-offset"]["delta_theta"]) if "theta-offset" in e else 0.0,
            float(e["phi-offset"]["delta_phi"]) if "phi-offset" in e else 0.0)


def measured_state(params, y) -> np.ndarray:
    """What the encoders report for the physical state y (theta, phi, ... in rad, rad/s).

    Adds delta_theta and delta_phi of the theta- and phi-offset effects to the
    angles; velocities and extra states pass unchanged.
    """
    out = np.array(y, dtype=np.float64)
    dth, dph = encoder_offsets(params)
    out[0] += dth
    out[1] += dph
    return out


def physical_state(params, y_measured) -> np.ndarray:
    """The physical state for a state the encoders reported (the inverse of :func:`measured_state`).

    Use it for a simulation's y0 taken from a recording's first sample: with a
    phi-offset on, a run started hanging at rest reads phi = delta_phi (+ alpha
    if tilted) at t = 0, and the physical phi_0 is that minus delta_phi.
    """
    out = np.array(y_measured, dtype=np.float64)
    dth, dph = encoder_offsets(params)
    out[0] -= dth
    out[1] -= dph
    return out


def rest_angle(params) -> float:
    """The pendulum's physical rest angle (rad): alpha of the guide tilt, 0 on a level rig."""
    tilt = params.effects.get("guide-tilt")
    return float(tilt["alpha"]) if tilt is not None else 0.0
