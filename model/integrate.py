"""The compiled simulator: Dormand-Prince with dense output and Poincare sections.

One entry point, :func:`simulate`, in the style of ``scipy.integrate.solve_ivp``;
:func:`simulate_batch` runs many at once on all cores (the compiled kernel
releases the GIL, so plain threads scale). Two methods, both with scipy's
coefficients, error norms and step control: ``"RK45"``, Dormand-Prince 5(4)
with its free 4th-order continuous extension (the default: on this system it
reaches 1e-6 rad over 60 s with the fewest evaluations), and ``"DOP853"``,
Hairer's 8(5,3) with its 7th-order extension (for tight tolerances).

Error control judges angles on the circle: the scale of theta and phi is
``atol + rtol * pi`` (absolute), not relative to the unwrapped angle, which
grows by 2 pi every revolution and would loosen the tolerance as the run goes
on. Velocities and extra states use ``atol + rtol * |y|`` as scipy does.
"""
from __future__ import annotations

import functools
import itertools
import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.integrate._ivp import dop853_coefficients as _dop
from scipy.integrate._ivp.rk import RK45 as _RK45

from model.effects import rest_angle
from model.equations import accelerations
from model.errors import RigError
from model.layout import DELTA_PHI, DELTA_THETA, pack
from model.params import Params
from model.voltage import VoltageProfile, as_profile, segment, voltage_at

__all__ = ["simulate", "simulate_batch", "map_threads", "initial_state", "default_workers", "SimResult", "Sections",
           "PAPER_Y0", "PAPER_RATE_HZ", "DEFAULT_METHOD", "DEFAULT_RTOL", "DEFAULT_ATOL", "METHODS"]

# The paper's initial conditions (Sect. 3): theta_0 = -pi/2 rad (printed as
# "rad/s", a slip of units), phi_0 = 0 rad, both at rest.
PAPER_Y0 = (-math.pi / 2, 0.0, 0.0, 0.0)
PAPER_RATE_HZ = 3124.0   # the rig's sampling rate, 3.124 kHz
DEFAULT_METHOD = "RK45"
DEFAULT_RTOL = 3e-10
DEFAULT_ATOL = 3e-10

# DOP853 (method 1): scipy's coefficients.
_A = np.ascontiguousarray(_dop.A, dtype=np.float64)
_B = np.ascontiguousarray(_dop.B, dtype=np.float64)
_C = np.ascontiguousarray(_dop.C, dtype=np.float64)
_E3 = np.ascontiguousarray(_dop.E3, dtype=np.float64)
_E5 = np.ascontiguousarray(_dop.E5, dtype=np.float64)
_D = np.ascontiguousarray(_dop.D, dtype=np.float64)
_NS = 12       # stages of the step (row 12 of K is f at the new point)
_NSX = 16      # stages with the three extra ones of the dense output
# Dormand-Prince 5(4) (method 0): scipy's RK45 coefficients, 4th-order dense output for free.
_A45 = np.ascontiguousarray(_RK45.A, dtype=np.float64)
_B45 = np.ascontiguousarray(_RK45.B, dtype=np.float64)
_C45 = np.ascontiguousarray(_RK45.C, dtype=np.float64)
_E45 = np.ascontiguousarray(_RK45.E, dtype=np.float64)
_P45 = np.ascontiguousarray(_RK45.P, dtype=np.float64)
_NS45 = 6      # stages (row 6 of K is f at the new point)
RK45, DOP853 = 0, 1
METHODS = {"RK45": RK45, "DOP853": DOP853}
_ERROR_ORDER = (4, 7)  # of the embedded error estimates; the step exponent is -1/(order+1)
_SAFETY = 0.9
_MIN_FACTOR = 0.2
_MAX_FACTOR = 10.0
TWO_PI = 2.0 * math.pi

STATUS_OK = 0
STATUS_TOO_MANY_STEPS = 1
STATUS_STEP_TOO_SMALL = 2
STATUS_NOT_FINITE = 3
_MESSAGES = {
    STATUS_OK: "the end of the time span was reached",
    STATUS_TOO_MANY_STEPS: "stopped: the step limit was reached",
    STATUS_STEP_TOO_SMALL: "stopped: the step size fell below its floor (stiff or singular)",
    STATUS_NOT_FINITE: "stopped: the state became infinite or NaN",
}


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def _scale(y, y_new, i, rtol, atol):
    if i < 2:
        return atol + rtol * math.pi
    return atol + rtol * max(abs(y[i]), abs(y_new[i]))


# In the hot path every function that receives arrays is inlined, and the
# physics (model.equations.accelerations, inlined too) takes only scalars and a
# tuple: a numba call with array arguments costs reference-count traffic, and a
# call with a tuple copies it, each several times the price of a term of physics.
@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def _eval(y, p, u, K, s):
    """Row s of K := dy/dt at state y and input voltage u (V)."""
    n = y.shape[0]
    a2, a3, a4 = accelerations(y[0], y[1], y[2], y[3], y[4] if n > 4 else 0.0, u, p)
    K[s, 0] = y[2]
    K[s, 1] = y[3]
    K[s, 2] = a2
    K[s, 3] = a3
    if n > 4:
        K[s, 4] = a4


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def _stage(A, C, s, t, y, h, p, ua, du, ta, K, ytmp, n):
    """Row s of K: the slope at y + h sum_j A[s, j] K[j], t + C[s] h."""
    for i in range(n):
        acc = 0.0
        for j in range(s):
            acc += A[s, j] * K[j, i]
        ytmp[i] = y[i] + h * acc
    _eval(ytmp, p, ua + du * (t + C[s] * h - ta), K, s)


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def _step(method, t, y, h, p, ua, du, ta, K, ytmp, y_new, rtol, atol, n):
    """One step of size h from (t, y) with y'(t) in K[0]; fills K, y_new; returns the error norm.

    method and n are compile-time constants of the kernel (see :func:`_kernel`). The
    stages stay one loop around one inlined right-hand side: written out, each
    stage would inline its own copy and numba's compile time and memory grow
    past minutes and gigabytes.
    """
    ns = _NS45 if method == RK45 else _NS
    A = _A45 if method == RK45 else _A
    C = _C45 if method == RK45 else _C
    Bw = _B45 if method == RK45 else _B
    for s in range(1, ns + 1):
        if s < ns:
            _stage(A, C, s, t, y, h, p, ua, du, ta, K, ytmp, n)
        else:  # the new point; its slope is row ns of K (first same as last)
            for i in range(n):
                acc = 0.0
                for j in range(ns):
                    acc += Bw[j] * K[j, i]
                y_new[i] = y[i] + h * acc
                ytmp[i] = y_new[i]
            _eval(ytmp, p, ua + du * (t + h - ta), K, ns)
    if method == RK45:
        acc = 0.0
        for i in range(n):
            e = 0.0
            for j in range(ns + 1):
                e += _E45[j] * K[j, i]
            acc += (h * e / _scale(y, y_new, i, rtol, atol)) ** 2
        return math.sqrt(acc / n)
    e5 = 0.0
    e3 = 0.0
    for i in range(n):
        a5 = 0.0
        a3 = 0.0
        for j in range(ns + 1):
            a5 += _E5[j] * K[j, i]
            a3 += _E3[j] * K[j, i]
        sc = _scale(y, y_new, i, rtol, atol)
        e5 += (a5 / sc) ** 2
        e3 += (a3 / sc) ** 2
    if e5 == 0.0 and e3 == 0.0:
        return 0.0
    return abs(h) * e5 / math.sqrt((e5 + 0.01 * e3) * n)


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def _dense(method, t, y, y_new, h, p, ua, du, ta, K, ytmp, Fd, n):
    """The coefficients Fd of the continuous extension over the last step; returns the extra evaluations.

    RK45: Fd[r] = h (K^T P)[:, r], the power-basis coefficients of x^(r+1).
    DOP853: Fd[0..6] as scipy's Dop853DenseOutput, after three extra stages.
    """
    if method == RK45:
        for i in range(n):
            for r in range(4):
                acc = 0.0
                for j in range(_NS45 + 1):
                    acc += _P45[j, r] * K[j, i]
                Fd[r, i] = h * acc
        return 0
    for s in range(_NS + 1, _NSX):
        _stage(_A, _C, s, t, y, h, p, ua, du, ta, K, ytmp, n)
    for i in range(n):
        dlt = y_new[i] - y[i]
        Fd[0, i] = dlt
        Fd[1, i] = h * K[0, i] - dlt
        Fd[2, i] = 2.0 * dlt - h * (K[_NS, i] + K[0, i])
        for r in range(4):
            acc = 0.0
            for j in range(_NSX):
                acc += _D[r, j] * K[j, i]
            Fd[3 + r, i] = h * acc
    return _NSX - _NS - 1


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def _poly(method, f0, f1, f2, f3, f4, f5, f6, x):
    """The dense output's increment over y_old at fraction x, from one component's coefficients."""
    if method == RK45:
        return x * (f0 + x * (f1 + x * (f2 + x * f3)))
    w = 1.0 - x
    return x * (f0 + w * (f1 + x * (f2 + w * (f3 + x * (f4 + w * (f5 + x * f6))))))


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def _interp(method, Fd, y, x, i):
    """Component i of the dense output at fraction x of the step."""
    return y[i] + _poly(method, Fd[0, i], Fd[1, i], Fd[2, i], Fd[3, i], Fd[4, i], Fd[5, i], Fd[6, i], x)


@njit(cache=True, nogil=True, error_model='numpy')
def _norm(v, y, rtol, atol):
    n = y.shape[0]
    acc = 0.0
    for i in range(n):
        acc += (v[i] / _scale(y, y, i, rtol, atol)) ** 2
    return math.sqrt(acc / n)


@njit(cache=True, nogil=True, error_model='numpy')
def _initial_step(order, t, y, p, ua, du, ta, rtol, atol, ytmp, K):
    """Hairer's starting step (as scipy's select_initial_step); f = y'(t) is in K[0]."""
    n = y.shape[0]
    d0 = _norm(y, y, rtol, atol)
    d1 = _norm(K[0], y, rtol, atol)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    for i in range(n):
        ytmp[i] = y[i] + h0 * K[0, i]
    _eval(ytmp, p, ua + du * (t + h0 - ta), K, 1)
    for i in range(n):
        ytmp[i] = K[1, i] - K[0, i]
    d2 = _norm(ytmp, y, rtol, atol) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / (order + 1))
    return min(100.0 * h0, h1)


@njit(cache=True, nogil=True, error_model='numpy')
def _crossing(method, Fd, y, target, x_lo, x_hi):
    """The fraction x in [x_lo, x_hi] where theta's dense output equals target (Illinois method)."""
    g_lo = _interp(method, Fd, y, x_lo, 0) - target
    g_hi = _interp(method, Fd, y, x_hi, 0) - target
    side = 0
    x = x_lo
    for _ in range(100):
        if g_hi == g_lo:
            break
        x = x_hi - g_hi * (x_hi - x_lo) / (g_hi - g_lo)
        gx = _interp(method, Fd, y, x, 0) - target
        if gx == 0.0 or abs(x_hi - x_lo) < 1e-15:
            break
        if (gx > 0.0) == (g_hi > 0.0):
            x_hi = x
            g_hi = gx
            if side == -1:
                g_lo *= 0.5
            side = -1
        else:
            x_lo = x
            g_lo = gx
            if side == 1:
                g_hi *= 0.5
            side = 1
    return x


@njit(cache=True, nogil=True, error_model='numpy')
def _grow(ev, n_ev):
    bigger = np.empty((2 * ev.shape[0] + 16, ev.shape[1]))
    bigger[:n_ev] = ev[:n_ev]
    return bigger


# The integrator compiled once per method and number of states (4, or 5 with
# motor-inductance). Each variant passes its method, state count, stage count
# and step exponent as global constants, not items of a tuple: numba prunes the
# branches of the other method only for a constant it can see (the 4-state
# RK45 variant's cold compile: 95 s with both methods, 85 s with its own, on
# this 2-core machine). Top-level functions,
# not closures made by a factory: numba's disk cache of closures returning
# arrays fails on reload.
_EXP45 = -1.0 / (_ERROR_ORDER[RK45] + 1)
_EXP853 = -1.0 / (_ERROR_ORDER[DOP853] + 1)


@njit(cache=True, nogil=True, error_model='numpy')
def _solve_rk45_4(p, kt, ku, ub, y0, t0, t1, rtol, atol, h_first, n_out, dt_out, want_events, ev_cap, max_steps,
                  n_comp):
    return _solve(RK45, 4, _NS45, _EXP45, p, kt, ku, ub, y0, t0, t1, rtol, atol, h_first, n_out, dt_out,
                  want_events, ev_cap, max_steps, n_comp)


@njit(cache=True, nogil=True, error_model='numpy')
def _solve_rk45_5(p, kt, ku, ub, y0, t0, t1, rtol, atol, h_first, n_out, dt_out, want_events, ev_cap, max_steps,
                  n_comp):
    return _solve(RK45, 5, _NS45, _EXP45, p, kt, ku, ub, y0, t0, t1, rtol, atol, h_first, n_out, dt_out,
                  want_events, ev_cap, max_steps, n_comp)


@njit(cache=True, nogil=True, error_model='numpy')
def _solve_dop853_4(p, kt, ku, ub, y0, t0, t1, rtol, atol, h_first, n_out, dt_out, want_events, ev_cap, max_steps,
                    n_comp):
    return _solve(DOP853, 4, _NS, _EXP853, p, kt, ku, ub, y0, t0, t1, rtol, atol, h_first, n_out, dt_out,
                  want_events, ev_cap, max_steps, n_comp)


@njit(cache=True, nogil=True, error_model='numpy')
def _solve_dop853_5(p, kt, ku, ub, y0, t0, t1, rtol, atol, h_first, n_out, dt_out, want_events, ev_cap, max_steps,
                    n_comp):
    return _solve(DOP853, 5, _NS, _EXP853, p, kt, ku, ub, y0, t0, t1, rtol, atol, h_first, n_out, dt_out,
                  want_events, ev_cap, max_steps, n_comp)


_KERNELS = {(RK45, 4): _solve_rk45_4, (RK45, 5): _solve_rk45_5, (DOP853, 4): _solve_dop853_4,
            (DOP853, 5): _solve_dop853_5}


def _kernel(method: int, n: int):
    """The compiled integrator for one method and n states: returns the first n_comp components on the
    grid t0 + i dt_out, the events and the counters."""
    try:
        return _KERNELS[(method, n)]
    except KeyError:
        raise RigError(f"the simulator is compiled for 4 or 5 states, not {n}", field="effects") from None


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def _solve(method, n, ns, exponent, p, kt, ku, ub, y0, t0, t1, rtol, atol, h_first, n_out, dt_out, want_events,
           ev_cap, max_steps, n_comp):
    y = y0.copy()
    y_new = np.empty(n)
    ytmp = np.empty(n)
    K = np.empty((_NSX, n))
    Fd = np.zeros((7, n))
    out = np.empty((n_comp, n_out))  # component-major: out[0] is theta, contiguous
    ev = np.empty((ev_cap, 2 + n))
    n_ev = 0
    nfev = 0
    nsteps = 0
    nrej = 0
    status = STATUS_OK
    step_h = 0.0
    io = 0
    if n_out > 0:
        for i in range(n_comp):
            out[i, 0] = y[i]
        io = 1
    t = t0
    h_abs = h_first
    # Sections are where the crank encoder reads 2 pi k: the physical theta is
    # 2 pi k - delta_theta when the theta-offset effect is on.
    th_off = p[DELTA_THETA]
    # Integrate knot to knot, so that no step straddles a kink or jump of u(t).
    seg_end = t0
    k_knot = 0
    while k_knot < kt.shape[0] and kt[k_knot] <= t0:
        k_knot += 1
    while t < t1 and status == STATUS_OK:
        if k_knot < kt.shape[0] and kt[k_knot] < t1:
            seg_end = kt[k_knot]
            k_knot += 1
            while k_knot < kt.shape[0] and kt[k_knot] <= seg_end:
                k_knot += 1
        else:
            seg_end = t1
        # u is linear inside a segment: u = ua + du (t - ta)
        ta = t
        ua, du = segment(t, kt, ku, ub)
        _eval(y, p, ua, K, 0)
        nfev += 1
        if h_abs <= 0.0:
            h_abs = _initial_step(_ERROR_ORDER[method], t, y, p, ua, du, ta, rtol, atol, ytmp, K)
            nfev += 1
        while t < seg_end:
            if nsteps >= max_steps:
                status = STATUS_TOO_MANY_STEPS
                break
            min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
            rejected = False
            while True:
                if h_abs < min_step:
                    status = STATUS_STEP_TOO_SMALL
                    break
                h = h_abs
                t_new = t + h
                if t_new >= seg_end or seg_end - t_new < min_step:
                    t_new = seg_end
                h = t_new - t
                err = _step(method, t, y, h, p, ua, du, ta, K, ytmp, y_new, rtol, atol, n)
                nfev += ns
                if err < 1.0:
                    if err == 0.0:
                        factor = _MAX_FACTOR
                    else:
                        factor = min(_MAX_FACTOR, _SAFETY * err ** exponent)
                    if rejected:
                        factor = min(1.0, factor)
                    step_h = h
                    h_abs = h * factor
                    break
                if not (err == err):  # NaN from a blown-up state
                    h_abs *= _MIN_FACTOR
                else:
                    h_abs *= max(_MIN_FACTOR, _SAFETY * err ** exponent)
                rejected = True
                nrej += 1
            if status != STATUS_OK:
                break
            finite = True
            for i in range(n):
                if not math.isfinite(y_new[i]):
                    finite = False
            if not finite:
                status = STATUS_NOT_FINITE
                break
            nsteps += 1
            # Poincare section: theta crossing a multiple of 2 pi, either direction.
            ka = math.floor((y[0] + th_off) / TWO_PI)
            kb = math.floor((y_new[0] + th_off) / TWO_PI)
            crossed = want_events and ka != kb
            if crossed or (io < n_out and t0 + io * dt_out <= t_new):
                nfev += _dense(method, t, y, y_new, step_h, p, ua, du, ta, K, ytmp, Fd, n)
            if crossed:
                up = kb > ka
                kk = ka + 1 if up else ka
                x_prev = 0.0
                while (up and kk <= kb) or ((not up) and kk > kb):
                    x = _crossing(method, Fd, y, TWO_PI * kk - th_off, x_prev, 1.0)
                    x_prev = x
                    if n_ev == ev.shape[0]:
                        ev = _grow(ev, n_ev)
                    ev[n_ev, 0] = t + x * step_h
                    ev[n_ev, 1] = kk
                    for i in range(n):
                        ev[n_ev, 2 + i] = _interp(method, Fd, y, x, i)
                    ev[n_ev, 2] = TWO_PI * kk
                    n_ev += 1
                    kk = kk + 1 if up else kk - 1
            # Output samples on the uniform grid inside this step, one component at a
            # time with the polynomial's coefficients in registers.
            io_end = io
            while io_end < n_out and t0 + io_end * dt_out <= t_new:
                io_end += 1
            if io_end > io:
                inv_h = 1.0 / step_h
                for i in range(n_comp):
                    f0 = Fd[0, i]
                    f1 = Fd[1, i]
                    f2 = Fd[2, i]
                    f3 = Fd[3, i]
                    f4 = Fd[4, i]
                    f5 = Fd[5, i]
                    f6 = Fd[6, i]
                    yi = y[i]
                    for j in range(io, io_end):
                        x = (t0 + j * dt_out - t) * inv_h
                        out[i, j] = yi + _poly(method, f0, f1, f2, f3, f4, f5, f6, x)
                io = io_end
            t = t_new
            for i in range(n):
                y[i] = y_new[i]
                K[0, i] = K[ns, i]  # first same as last
    # Grid points that rounding put a hair past t1 take the final state.
    while status == STATUS_OK and io < n_out:
        for i in range(n_comp):
            out[i, io] = y[i]
        io += 1
    return out[:, :io], ev[:n_ev], y, t, nfev, nsteps, nrej, status, h_abs


@dataclass(frozen=True)
class Sections:
    """Poincare section points: the states where theta crosses 2 pi k (k in ``k``).

    theta and phi are what the encoders report (rad, unwrapped; measurement
    effects included), so theta is exactly 2 pi k; the speeds are physical.
    """

    t: np.ndarray
    k: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    theta_dot: np.ndarray
    phi_dot: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class SimResult:
    """The result of :func:`simulate`, with named fields in SI units.

    ``theta``, ``phi`` (rad, unwrapped; as the encoders report them, so with
    the theta- or phi-offset effect switched on they include the offset), ``theta_dot``,
    ``phi_dot`` (rad/s) and ``voltage`` (V) are sampled at ``t`` (s).
    ``extra`` holds added states (the motor torque in N m for inductance),
    one column each. ``y_final`` is the physical state at ``t_final``: pass it
    as ``y0`` to continue.
    """

    t: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    theta_dot: np.ndarray
    phi_dot: np.ndarray
    extra: np.ndarray
    sections: Sections
    y_final: np.ndarray
    t_final: float
    nfev: int
    nsteps: int
    nreject: int
    status: int
    message: str
    params: Params = field(repr=False)
    profile: VoltageProfile = field(repr=False)
    y0: np.ndarray = field(repr=False)
    rtol: float = DEFAULT_RTOL
    atol: float = DEFAULT_ATOL
    rate_hz: float = PAPER_RATE_HZ

    @property
    def success(self) -> bool:
        return self.status == STATUS_OK

    @functools.cached_property
    def voltage(self) -> np.ndarray:
        """The motor voltage u (V) at each sample time ``t``.

        Worked out when first asked for: a fit's thousands of simulations never
        ask, and it cost them some 4 % of a simulation with output.
        """
        kt, ku = self.profile.arrays()
        return _voltages(self.t, kt, ku, self.profile.before_V)


def initial_state(params: Params, y0=None, u_before_V: float = 0.0) -> np.ndarray:
    """The full physical state vector for ``y0`` (theta, phi in rad, theta_dot, phi_dot in rad/s).

    None gives the paper's initial conditions: the crank pin at the bottom
    (theta = -pi/2 rad), the pendulum hanging at rest (phi = 0, or alpha on a
    tilted guide), all still. y0 is physical; for a state read from a recording
    convert it first with ``model.effects.physical_state``. With the
    motor-inductance effect, a 4-value y0 gets the torque the voltage just
    before the start (``u_before_V``, V) drives at theta_dot: the electrical
    transient has settled (0 for a run from rest at 0 V); 5 values set it.
    """
    n = pack(params)[1]
    if y0 is None:
        y0 = (PAPER_Y0[0], rest_angle(params), 0.0, 0.0)
    y = np.asarray(y0, dtype=np.float64).reshape(-1)
    if y.shape[0] not in (4, n) or not np.all(np.isfinite(y)):
        raise RigError(f"must be 4 finite values (theta, phi in rad, theta_dot, phi_dot in rad/s), got {y0!r}",
                       field="y0")
    if y.shape[0] == n:
        return y.copy()
    extra = np.zeros(n - 4)
    if n > 4:  # the motor torque of motor-inductance, settled: K_M u - C_O theta_dot
        extra[0] = params.K_M * float(u_before_V) - params.C_O * y[2]
    return np.concatenate([y, extra])


def simulate(params: Params, u=0.0, y0=None, t_span=(0.0, 60.0), rate_hz: float = PAPER_RATE_HZ,
             rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL, sections: bool = True,
             max_steps: int = 50_000_000, progress=None, method: str = DEFAULT_METHOD,
             velocities: bool = True) -> SimResult:
    """Simulate the rig: Eq. 7 with the switched-on effects, driven by u(t).

    params  -- the parameter set (``model.params.paper_params()`` for the paper's)
    u       -- input voltage: a float in V (a step at t = 0) or a VoltageProfile
    y0      -- initial physical (theta, phi, theta_dot, phi_dot) in rad and rad/s; None: the
               paper's (see :func:`initial_state`)
    t_span  -- (t0, t1) in s
    rate_hz -- output sampling rate in Hz (3.124 kHz, the rig's); 0 gives no samples,
               only the sections and the final state (fast, for transients)
    rtol, atol -- tolerances (angles are judged absolutely, see the module docstring)
    sections -- record the Poincare points where theta crosses a multiple of 2 pi
    progress -- optional callable taking the fraction done (0-1); the run is then made in
                50 pieces that continue each other (same grid, step size carried over)
    method  -- "RK45" (Dormand-Prince 5(4), the default) or "DOP853" (8(5,3))
    velocities -- sample theta_dot, phi_dot and the extra states too; False samples the
                angles only (what an encoder records; the fit's objective needs no more), and
                leaves those fields empty: interpolating the output is a third of a run's cost
    """
    if method not in METHODS:
        raise RigError(f"must be one of {', '.join(METHODS)}, got {method!r}", field="method")
    code = METHODS[method]
    profile = as_profile(u)
    p, n = pack(params)
    t0, t1 = float(t_span[0]), float(t_span[1])
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise RigError(f"must be (t0, t1) with t1 > t0, got {t_span!r}", field="t_span")
    y = initial_state(params, y0, u_before_V=float(profile(np.nextafter(t0, -math.inf))) if n > 4 else 0.0)
    if not (rate_hz >= 0 and math.isfinite(rate_hz)):
        raise RigError(f"must be >= 0 Hz, got {rate_hz!r}", field="rate_hz")
    if not (rtol > 0 and atol > 0):
        raise RigError("tolerances must be positive", field="rtol")
    if rate_hz > 0:
        n_out = int(math.floor((t1 - t0) * rate_hz + 1e-9)) + 1
        dt_out = 1.0 / rate_hz
    else:
        n_out, dt_out = 0, 1.0
    kt, ku = profile.arrays()
    pieces = 1 if progress is None else 50
    # piece boundaries on the output grid, so that the pieces' samples join
    if n_out:
        idx = np.unique(np.linspace(0, n_out - 1, pieces + 1).round().astype(int))
        bounds = [(t0 + i * dt_out, t0 + j * dt_out, j - i + 1) for i, j in zip(idx[:-1], idx[1:])]
        bounds[-1] = (bounds[-1][0], t1, bounds[-1][2])
    else:
        edges = np.linspace(t0, t1, pieces + 1)
        bounds = [(a, b, 0) for a, b in zip(edges[:-1], edges[1:])]
    solve = _kernel(code, n)
    outs, evs = [], []
    nfev = nsteps = nrej = 0
    status, h, y_fin, t_fin = STATUS_OK, 0.0, y, t0
    for k, (a, b, m) in enumerate(bounds):
        out, ev, y_fin, t_fin, nf, ns, nr, status, h = solve(
            p, kt, ku, profile.before_V, y_fin.copy(), a, b, float(rtol), float(atol), h, m, dt_out,
            bool(sections), 64, int(max_steps) - nsteps, n if velocities else 2)
        outs.append(out if k == 0 else out[:, 1:])
        evs.append(ev)
        nfev, nsteps, nrej = nfev + nf, nsteps + ns, nrej + nr
        if progress is not None:
            progress((b - t0) / (t1 - t0))
        if status != STATUS_OK:
            break
    out = outs[0] if len(outs) == 1 else np.concatenate(outs, axis=1)
    ev = evs[0] if len(evs) == 1 else np.concatenate(evs, axis=0)
    t = t0 + np.arange(out.shape[1]) * dt_out
    dphi = p[DELTA_PHI]
    dth = p[DELTA_THETA]
    sec = Sections(t=ev[:, 0].copy(), k=ev[:, 1].astype(np.int64), theta=ev[:, 2].copy(),
                   phi=ev[:, 3] + dphi, theta_dot=ev[:, 4].copy(), phi_dot=ev[:, 5].copy())
    empty = np.empty(0)
    return SimResult(
        t=t, theta=out[0] + dth if dth else out[0], phi=out[1] + dphi if dphi else out[1],
        theta_dot=out[2] if velocities else empty, phi_dot=out[3] if velocities else empty,
        extra=out[4:] if velocities else np.empty((n - 4, 0)),
        sections=sec, y_final=y_fin, t_final=float(t_fin), nfev=int(nfev),
        nsteps=int(nsteps), nreject=int(nrej), status=int(status), message=_MESSAGES[int(status)],
        params=params, profile=profile, y0=y, rtol=rtol, atol=atol, rate_hz=rate_hz)


@njit(cache=True, nogil=True, error_model='numpy')
def _voltages_kernel(t, kt, ku, ub, out):
    for i in range(t.shape[0]):
        out[i] = voltage_at(t[i], kt, ku, ub)


def _voltages(t, kt, ku, ub):
    out = np.empty(t.shape[0])
    _voltages_kernel(t, kt, ku, ub, out)
    return out


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()
_IN_MAP = threading.local()


def _pool() -> ThreadPoolExecutor:
    # one pool for the process: starting threads for each call cost more than
    # a short simulation (2 ms against 2.6 ms for F_O on three 0.5 s runs)
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=max(1, default_workers() - 1),
                                       thread_name_prefix="pendulum-rig")
        return _POOL


def map_threads(fn, items, workers: int | None = None) -> list:
    """``[fn(item) for item in items]`` on ``workers`` threads (default: all cores), in order.

    For work that releases the GIL (the compiled kernels here and in
    pipeline.data.signals): the threads share the parameter sets and arrays,
    nothing is copied between processes. The calling thread takes a share; the
    others come from one pool kept for the process, and a call made from inside
    a share runs in that thread, so nesting cannot deadlock the pool.
    """
    items = list(items)
    n = min(workers or default_workers(), len(items), default_workers())
    if n <= 1 or getattr(_IN_MAP, "active", False):
        return [fn(item) for item in items]
    results = [None] * len(items)
    take = itertools.count()  # next() is atomic under the GIL: each item goes to one thread
    failed = threading.Event()  # an error or Ctrl-C in one share: the others take no new item

    def share():
        _IN_MAP.active = True
        try:
            i = next(take)
            while i < len(items) and not failed.is_set():
                results[i] = fn(items[i])
                i = next(take)
        except BaseException:
            failed.set()
            raise
        finally:
            _IN_MAP.active = False

    others = [_pool().submit(share) for _ in range(n - 1)]
    try:
        share()
    finally:
        for f in others:
            f.result()  # waits for every share, and raises what one raised
    return results


def simulate_batch(jobs, workers: int | None = None) -> list[SimResult]:
    """Run many simulations at once on all cores; ``jobs`` are dicts of :func:`simulate`'s arguments.

    The compiled kernel releases the GIL, so threads run in parallel without
    copying parameter sets between processes. Results come back in job order.
    """
    return map_threads(lambda job: simulate(**job), jobs, workers)
