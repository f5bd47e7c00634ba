"""The catalogue of physical effects that the paper's model leaves out.

Each effect is one :class:`Effect`: its parameters with units, bounds and a
typical magnitude, the physical story, and its terms in the equations of motion
(the compiled functions below). An effect is switched on in a parameter set
(``Params.with_effect("air-drag", c_a=2e-5)`` or an ``[effects.air-drag]``
table in TOML) and then the simulator, the simulated rig, the comparison, the
sweep and the diagnosis all use it, because they all go through
``model.equations.rhs``.

Effects enter the right-hand side in one of three ways, so that none of them
copies the model:

* an extra generalised force (Q_theta, Q_phi) added to the paper's Eq. 7
  (:func:`effect_forces`): air drag, crank imbalance, Stribeck friction, tilt;
* an extra state with its own equation (:func:`motor_torque`): inductance;
* a measurement term applied to what the encoders report: phi offset.

All of them are zero (or neutral) when their effect is off, so a single compiled
right-hand side serves every combination.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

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
    neutral: float   # the value that makes the term vanish (what "off" packs)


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


CATALOGUE: tuple[Effect, ...] = (
    Effect(
        name="motor-inductance",
        summary="armature inductance L > 0: the motor torque lags the voltage by tau_e = L/R",
        story=(
            "Eq. 5 with L > 0. Multiplying by K_T i_g / R gives tau_e dM/dt = K_M u - C_O theta_dot - M "
            "for the torque M on the disk, an extra state. The paper folds the joint's viscous c_O into "
            "C_O together with the back-EMF; with inductance they separate, and we take all of C_O as "
            "back-EMF (c_O is not identifiable from these runs). Small gearmotors have L/R of 0.1-5 ms; "
            "a long cable or a current-limited supply can make it look like 10 ms or more."),
        params=(EffectParam("tau_e", "s", "electrical time constant L/R", 5e-3, 1e-4, 0.2, "log", 0.0),),
        headline="tau_e",
        states=1,
    ),
    Effect(
        name="air-drag",
        summary="aerodynamic drag on the pendulum, a torque c_a phi_dot |phi_dot|",
        story=(
            "Quadratic drag of the swinging pendulum: Q_phi = -c_a phi_dot |phi_dot| with "
            "c_a ~ rho C_d A R^3 / 2 for a blade of area A at radius R. A bare rod gives 1e-6 N m s^2, "
            "a paddle-like bob 1e-5 to 1e-4 N m s^2."),
        params=(EffectParam("c_a", "N m s^2", "quadratic drag coefficient of the pendulum", 2e-5, 1e-7, 1e-2,
                            "log", 0.0),),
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
            EffectParam("M_st", "N m", "extra friction torque at low pivot speed", 1.5e-3, 1e-6, 0.05, "log",
                        0.0),
            EffectParam("v_st", "rad/s", "Stribeck speed over which the extra torque fades", 1.0, 0.02, 20.0,
                        "log", 1.0),
        ),
        headline="M_st",
    ),
    Effect(
        name="guide-tilt",
        summary="the rig's plane rotated by alpha: gravity along the guide, the pendulum hangs at phi = alpha",
        story=(
            "If the guide is not level, gravity g(sin alpha, -cos alpha) in the rig's frame pulls the slider "
            "(and everything on it) along the guide and tilts the pendulum's rest angle: the potential "
            "becomes sum m g (y cos alpha - x sin alpha). Positive alpha pulls towards +x (the slider's "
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
            "run started 'hanging at rest' reads delta_phi at t = 0. Typical 0.01-0.1 rad when the zero is "
            "set by eye."),
        params=(EffectParam("delta_phi", "rad", "offset of the pendulum encoder's zero", 0.03, -0.5, 0.5,
                            "linear", 0.0),),
        headline="delta_phi",
        measurement=True,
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
M_E_E = SLOT["m_e_e"]
DELTA = SLOT["delta"]
M_ST = SLOT["M_st"]
V_ST = SLOT["v_st"]
ALPHA = SLOT["alpha"]
DELTA_PHI = SLOT["delta_phi"]
ANY_FORCE = _BASE + len(EFFECT_KEYS)  # 1.0 when any force effect is on, so one branch skips them all
N_PACKED = ANY_FORCE + 1

# Indices of the paper's symbols this module needs (order of model.params.NAMES).
_M_B, _M_S, _M, _A, _B, _B1 = 0, 1, 2, 3, 4, 5
_R, _K_M, _C_O, _EPS_B, _G = 9, 10, 11, 19, 20

TWO_OVER_PI = 2.0 / math.pi


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def effect_forces(th, ph, thd, phd, F, F1, w1, p):
    """Extra generalised forces (Q_theta in N m, Q_phi in N m) of the switched-on effects.

    ``F``, ``F1`` are the paper's Eq. 3 kinematic factors at theta and ``w1``
    the paper's gravity torque on theta, so that the tilt term reuses them.
    """
    q1 = 0.0
    q2 = 0.0
    g = p[_G]
    # air-drag
    c_a = p[C_A]
    if c_a != 0.0:
        q2 -= c_a * phd * abs(phd)
    # crank-imbalance
    mee = p[M_E_E]
    if mee != 0.0:
        q1 -= mee * g * math.cos(th + p[DELTA])
    # pivot-stribeck
    mst = p[M_ST]
    if mst != 0.0:
        x = phd / p[V_ST]
        q2 -= mst * TWO_OVER_PI * math.atan(p[_EPS_B] * phd) * math.exp(-x * x)
    # guide-tilt: the tilted potential's gradient minus the level one's (already in w)
    al = p[ALPHA]
    if al != 0.0:
        a = p[_A]
        w1_tilt = math.cos(al) * w1 + math.sin(al) * g * a * (F * (p[_M_S] + p[_M]) + F1 * p[_M_B])
        q1 -= w1_tilt - w1
        mgr = p[_M] * g * p[_R]
        q2 -= mgr * (math.sin(ph - al) - math.sin(ph))
    return q1, q2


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


@njit(cache=True, nogil=True, error_model='numpy')
def measured_phi(phi, p):
    """What the pendulum encoder reports for the physical angle phi (rad)."""
    return phi + p[DELTA_PHI]


def extra_states(effects: Mapping[str, Mapping[str, float]]) -> int:
    """How many states the switched-on effects add to the four of the paper's model."""
    return sum(_BY_NAME[n].states for n in effects if _active(n, effects[n]))


def _active(name: str, values: Mapping[str, float]) -> bool:
    effect = _BY_NAME[name]
    head = effect.param(effect.headline)
    return values[head.key] != head.neutral
