"""The catalogue of physical effects that the paper's model leaves out.

Each effect is one :class:`Effect`: its parameters with units, bounds and a
typical magnitude, the physical story, and its terms in the equations of motion
(the compiled functions below). An effect is switched on in a parameter set
(``Params.with_effect("air-drag", c_a=5e-6)`` or an ``[effects.air-drag]``
table in TOML) and then the simulator, the simulated rig, the comparison, the
sweep and the diagnosis all use it, because they all go through
``model.equations.accelerations``. Derivations, magnitudes and what the
paper's parameters absorb: ``docs/effects.md``. Regression columns for the
diagnosis: ``model.signatures`` (``Effect.signature``).

Effects enter the equations in one of three ways, so that none of them copies
the model:

* an extra generalised force (Q_theta, Q_phi) added to the right-hand side of
  the paper's Eq. 7 (:func:`effect_forces`): air drag, crank imbalance,
  Stribeck friction, guide tilt, load-dependent slider friction (whose force
  depends on the accelerations, so it also returns its coupling to them);
* an extra state with its own equation (:func:`motor_torque`): inductance;
* a measurement term applied to what the encoders report: phi and theta
  offsets (:func:`measured_state`, :func:`physical_state`).

All of them vanish when their effect is off, and the force effects sit behind
one branch, so the paper's model pays nothing for the catalogue.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np
from numba import njit

from model.errors import RigError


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
class Effect:
    """A physical effect: name, one-line summary, the story with its equation, parameters."""

    name: str
    summary: str
    story: str
    params: tuple[EffectParam, ...]
    headline: str            # the key of its one headline magnitude
    states: int = 0          # extra states it adds to the integrator
    measurement: bool = False  # acts on what the encoders report, not on the motion

    def param(self, key: str) -> EffectParam:
        for p in self.params:
            if p.key == key:
                return p
        raise KeyError(key)

    def signature(self, params, motion):
        """Its regression columns on measured motion (``model.signatures.signature``)."""
        from model.signatures import signature

        return signature(self.name, params, motion)


CATALOGUE: tuple[Effect, ...] = (
    Effect(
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
        states=1,
    ),
    Effect(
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
    ),
    Effect(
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
    ),
    Effect(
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
    ),
    Effect(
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
    ),
    Effect(
        name="phi-offset",
        summary="the pendulum encoder's zero is off by delta_phi (a measurement effect)",
        story=(
            "The encoder reports phi + delta_phi: no force, but every phi the rig records is shifted, and a "
            "run started hanging at rest reads delta_phi at t = 0 (plus alpha if the guide is tilted). "
            "Typical 0.01-0.1 rad when the zero is set by eye."),
        params=(EffectParam("delta_phi", "rad", "offset of the pendulum encoder's zero", 0.03, -0.5, 0.5,
                            "linear", 0.0),),
        headline="delta_phi",
        measurement=True,
    ),
    Effect(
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
        measurement=True,
    ),
    Effect(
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
    ),
)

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


# Slots of the effect parameters in the packed parameter vector, after the
# paper's symbols (model.equations.pack). Module-level ints are compile-time
# constants for numba.
EFFECT_KEYS: tuple[str, ...] = tuple(p.key for e in CATALOGUE for p in e.params)
_BASE = 21  # len(model.params.NAMES); checked in model.equations
SLOT = {key: _BASE + i for i, key in enumerate(EFFECT_KEYS)}
TAU_E = SLOT["tau_e"]
C_A = SLOT["c_a"]
R_A = SLOT["r_a"]
M_E_E = SLOT["m_e_e"]
DELTA = SLOT["delta"]
M_ST = SLOT["M_st"]
V_ST = SLOT["v_st"]
ALPHA = SLOT["alpha"]
DELTA_PHI = SLOT["delta_phi"]
DELTA_THETA = SLOT["delta_theta"]
MU_N = SLOT["mu_N"]
ANY_FORCE = _BASE + len(EFFECT_KEYS)  # 1.0 when any force effect is on, so one branch skips them all
N_PACKED = ANY_FORCE + 1

# Indices of the paper's symbols this module needs (order of model.params.NAMES).
_M_B, _M_S, _M, _A, _B, _B1, _I_B = 0, 1, 2, 3, 4, 5, 7
_R, _K_M, _C_O, _C_S, _T_S, _EPS_S, _EPS_B, _G = 9, 10, 11, 14, 15, 18, 19, 20

TWO_OVER_PI = 2.0 / math.pi


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def slider_normal(s, c, sph, cph, thd, phd, G, F, F1, H, H1, f_x, p):
    """The guide's normal force on the slider minus its static value, N - N_0 (N), in parts.

    N - N_0 = X0 + X_theta theta_ddot + X_phi phi_ddot, for a horizontal force
    f_x (N) of the guide on the slider (its friction); also returns tan beta of
    the rod. From the vertical balance of slider and pendulum and the rod's
    moment balance about the crank pin A (docs/effects.md); at rest N = N_0 =
    (m_s + m + m_b b1/b) g for every crank angle.
    """
    a = p[_A]
    b = p[_B]
    b1 = p[_B1]
    m = p[_M]
    mb = p[_M_B]
    r = p[_R]
    k = a / b
    tb = k * s * G                       # tan beta, sin beta = (a/b) sin theta
    th2 = thd * thd
    # accelerations of the slider, the rod's centre and the pendulum's centre, as
    # (coefficient of theta_ddot, of phi_ddot, the rest)
    xb_t, xb_0 = -a * F, -(H / m) * th2  # H = a m dF/dtheta
    c2x_t, c2x_0 = -a * F1, -(H1 / mb) * th2
    e = a * (1.0 - b1 / b)
    c2y_t, c2y_0 = e * c, -e * s * th2
    c4x_p, c4x_0 = r * cph, xb_0 - r * sph * phd * phd
    c4y_p, c4y_0 = r * sph, r * cph * phd * phd
    bdd_t, bdd_0 = k * G * c, k * (G * G * G * k * k * s * c * c - G * s) * th2   # beta_ddot
    rod = mb * b1 / b
    ib = p[_I_B] * G / b                 # I_b / (b cos beta)
    x_t = rod * (c2y_t + tb * c2x_t) - ib * bdd_t + tb * (p[_M_S] + m) * xb_t
    x_p = m * c4y_p + tb * m * c4x_p
    x_0 = (m * c4y_0 + rod * (c2y_0 + tb * c2x_0) - ib * bdd_0
           + tb * (p[_M_S] * xb_0 + m * c4x_0 - f_x))
    return x_0, x_t, x_p, tb


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def effect_forces(th, ph, thd, phd, s, c, sph, cph, G, F, F1, H, H1, w1, p):
    """Extra generalised forces of the switched-on force effects.

    Returns (q1, q2, k1, k2): Q_theta = q1 + k1 theta_ddot + k2 phi_ddot and
    Q_phi = q2, in N m (k1, k2 in kg m^2). Only the load-dependent slider
    friction depends on the accelerations. s, c are sin and cos of theta, sph,
    cph of phi; G, F, F1, H, H1 the paper's Eq. 3 factors and w1 its gravity
    torque on theta, so that the terms reuse them.
    """
    q1 = 0.0
    q2 = 0.0
    k1 = 0.0
    k2 = 0.0
    g = p[_G]
    a = p[_A]
    al = p[ALPHA]
    # air-drag: -k |v| v at the centre of drag P, v = slider speed + swing
    c_a = p[C_A]
    if c_a != 0.0:
        ra = p[R_A]
        vx = -a * F * thd + ra * cph * phd
        vy = ra * sph * phd
        kv = c_a / (ra * ra * ra) * math.sqrt(vx * vx + vy * vy)
        q1 += kv * vx * a * F            # F_x dP_x/dtheta with dP_x/dtheta = -a F
        q2 -= kv * ra * (vx * cph + vy * sph)
    # crank-imbalance: potential m_e_e g sin(theta + delta - alpha) in the (tilted) gravity
    mee = p[M_E_E]
    if mee != 0.0:
        q1 -= mee * g * math.cos(th + p[DELTA] - al)
    # pivot-stribeck
    mst = p[M_ST]
    if mst != 0.0:
        x = phd / p[V_ST]
        q2 -= mst * TWO_OVER_PI * math.atan(p[_EPS_B] * phd) * math.exp(-x * x)
    # guide-tilt: the tilted potential's gradient minus the level one's (already in w)
    if al != 0.0:
        w1_tilt = math.cos(al) * w1 + math.sin(al) * g * a * (F * (p[_M_S] + p[_M]) + F1 * p[_M_B])
        q1 -= w1_tilt - w1
        q2 -= p[_M] * g * p[_R] * (math.sin(ph - al) - sph)
    # slider-load-friction: mu_N (N - N_0) against the slider's motion, N from the accelerations
    mu = p[MU_N]
    if mu != 0.0:
        xbd = -a * F * thd
        sig = TWO_OVER_PI * math.atan(p[_EPS_S] * xbd)     # smoothed sign of the slider's speed
        f_paper = -(p[_C_S] * xbd + p[_T_S] * sig)          # the paper's friction force on the slider
        x0, xt, xp, tb = slider_normal(s, c, sph, cph, thd, phd, G, F, F1, H, H1, f_paper, p)
        # the extra friction enters N through the rod (tan beta): N - N_0 = X / (1 - mu sig tan beta)
        kk = a * F * mu * sig / (1.0 - mu * sig * tb)
        q1 += kk * x0
        k1 += kk * xt
        k2 += kk * xp
    return q1, q2, k1, k2


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def motor_torque(u, thd, torque, p):
    """Motor torque on the disk minus the back-EMF (N m), and d(torque)/dt (N m/s).

    Without inductance this is the paper's folded form K_M u - C_O theta_dot and
    the derivative is 0. With tau_e > 0 the torque is a state (``torque``, N m)
    obeying tau_e dM/dt = K_M u - C_O theta_dot - M.
    """
    tau = p[TAU_E]
    drive = p[_K_M] * u - p[_C_O] * thd
    if tau > 0.0:
        return torque, (drive - torque) / tau
    return drive, 0.0


def _offsets(params) -> tuple[float, float]:
    """(delta_theta, delta_phi) in rad of the switched-on measurement effects (0 when off)."""
    e = params.effects
    return (float(e["theta-offset"]["delta_theta"]) if "theta-offset" in e else 0.0,
            float(e["phi-offset"]["delta_phi"]) if "phi-offset" in e else 0.0)


def measured_state(params, y) -> np.ndarray:
    """What the encoders report for the physical state y (theta, phi, ... in rad, rad/s).

    Adds delta_theta and delta_phi of the theta- and phi-offset effects to the
    angles; velocities and extra states pass unchanged.
    """
    out = np.array(y, dtype=np.float64)
    dth, dph = _offsets(params)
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
    dth, dph = _offsets(params)
    out[0] -= dth
    out[1] -= dph
    return out


def rest_angle(params) -> float:
    """The pendulum's physical rest angle (rad): alpha of the guide tilt, 0 on a level rig."""
    tilt = params.effects.get("guide-tilt")
    return float(tilt["alpha"]) if tilt is not None else 0.0


def extra_states(effects: Mapping[str, Mapping[str, float]]) -> int:
    """How many states the switched-on effects add to the four of the paper's model."""
    return sum(_BY_NAME[n].states for n in effects if _active(n, effects[n]))


def _active(name: str, values: Mapping[str, float]) -> bool:
    effect = _BY_NAME[name]
    head = effect.param(effect.headline)
    return values[head.key] != head.neutral
