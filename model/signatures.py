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
(tilt, slider load, inductance, offsets): docs/effects.md. The columns
themselves are declared with each effect (``Effect.columns`` in
``model.effects``); this module evaluates the baseline they take and labels
them.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from model.effects import (AIR_DRAG_R_A_GRID, CATALOGUE, STRIBECK_V_ST_GRID, THETA_STEP_RAD, Baseline,
                           effect_by_name, encoder_offsets)
from model.equations import accelerations, effect_forces, gravity, inertia_terms, resistance
from model.layout import C_O, K_M, pack
from model.params import Params

__all__ = ["Motion", "Signature", "residual", "model_residual", "generalised_forces", "motion_from_result", "baseline", "signature",
           "all_signatures", "STRIBECK_V_ST_GRID", "AIR_DRAG_R_A_GRID", "THETA_STEP_RAD"]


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
            return effect.components.to_values(coef)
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


def model_residual(params: Params, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """The inverse-dynamics residual (N m) of ``params``'s model with its effects: what it leaves unexplained.

    The encoder offsets of ``params`` are taken off the measured angles and
    the generalised forces of its force effects off the paper's residual (an
    effect that adds a state, the motor's inductance, is not represented:
    its residual is the paper's).
    """
    if not params.effects:
        return residual(params, motion)
    dth, dph = encoder_offsets(params)
    if dth or dph:
        motion = replace(motion, theta=motion.theta - dth, phi=motion.phi - dph)
    r1, r2 = residual(params, motion)
    q1, q2 = generalised_forces(params, motion)
    return r1 - q1, r2 - q2


@njit(cache=True, nogil=True, error_model='numpy')
def _forces_kernel(th, ph, thd, phd, thdd, phdd, u, p, q1, q2):
    for i in range(th.shape[0]):
        s = math.sin(th[i])
        c = math.cos(th[i])
        sph = math.sin(ph[i])
        cph = math.cos(ph[i])
        m11, m12, m22, n11, n12, n21, G, F, F1, H, H1 = inertia_terms(s, c, sph, cph, p)
        w1, w2 = gravity(c, sph, p)
        a1, a2, k1, k2 = effect_forces(th[i], ph[i], thd[i], phd[i], s, c, sph, cph, G, F, F1, H, H1, w1, u[i], p)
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
                   motion.phi_ddot, motion.u, p, q1, q2)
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
    dth, dph = encoder_offsets(res.params)
    th = np.ascontiguousarray(res.theta - dth)
    ph = np.ascontiguousarray(res.phi - dph)
    torque = np.ascontiguousarray(res.extra[0]) if res.extra.shape[0] else np.zeros(len(res.t))
    thdd = np.empty(len(res.t))
    phdd = np.empty(len(res.t))
    _accelerations_kernel(th, ph, res.theta_dot, res.phi_dot, torque, res.voltage, p, thdd, phdd)
    return Motion(res.t, res.theta, res.phi, res.theta_dot, res.phi_dot, thdd, phdd, res.voltage)


# ---------------------------------------------------------------------------
# the columns: each effect's own (model.effects), on the baseline along the motion


@njit(cache=True, nogil=True, error_model='numpy')
def _kinematics_kernel(th, p, G, F, F1, H, H1):
    for i in range(th.shape[0]):
        out = inertia_terms(math.sin(th[i]), math.cos(th[i]), 0.0, 1.0, p)
        G[i], F[i], F1[i], H[i], H1[i] = out[6:]


def baseline(params: Params, motion: Motion) -> Baseline:
    """The paper's model at ``params`` (its effects ignored) along ``motion``: the input of the columns."""
    p, _ = pack(params.without_effects())
    n = len(motion)
    G, F, F1, H, H1 = (np.empty(n) for _ in range(5))
    _kinematics_kernel(motion.theta, p, G, F, F1, H, H1)
    return Baseline(params, motion, G, F, F1, H, H1, functools.partial(residual, params))


def signature(name: str, params: Params, motion: Motion, grid=None, base: Baseline | None = None) -> Signature:
    """The regression columns of effect ``name`` on ``motion``, at the baseline ``params``.

    ``grid``: the shape values for a grid effect (v_st in rad/s for
    pivot-stribeck, r_a in m for air-drag); None takes the effect's default.
    ``base``: the :func:`baseline` of ``params`` and ``motion`` if already at hand.
    """
    effect = effect_by_name(name)
    base = baseline(params, motion) if base is None else base
    shapes = (effect.grid if grid is None else tuple(grid)) if effect.shape else ()
    q_theta, q_phi = effect.columns(base, shapes)
    n = len(motion)
    q_theta, q_phi = np.reshape(q_theta, (n, -1)), np.reshape(q_phi, (n, -1))
    if effect.shape:
        head, shape = effect.headline, effect.param(effect.shape)
        names = tuple(f"{head} at {shape.key} = {v:g} {shape.unit}" for v in shapes)
        return Signature(name, names, q_theta, q_phi, "grid", shape.key, shapes)
    if effect.components:
        return Signature(name, effect.components.names, q_theta, q_phi, "components")
    return Signature(name, (effect.headline,), q_theta, q_phi, "single")


def all_signatures(params: Params, motion: Motion) -> list[Signature]:
    """Every catalogue effect's signature on ``motion``, in catalogue order."""
    base = baseline(params, motion)
    return [signature(e.name, params, motion, base=base) for e in CATALOGUE]
