"""Cost of the compiled right-hand side alone, and of a minimal integrator around it.

What the simulator's time per evaluation is made of, in ns per call, on states
taken from a real run (60 s at -9 V, so the arctan arguments and the branches
behave as in a simulation). Each evaluation's input depends on the previous
result, as the stages of a Runge-Kutta step do, so the calls cannot overlap:

* the transcendental functions alone (sin, cos of theta and phi, sqrt, three
  arctan): the floor that no rearrangement of the arithmetic goes below;
* ``model.equations.accelerations`` with every effect off (the paper's model),
  and with a force effect on (crank-imbalance: the one branch taken);
* a switch-free copy of the paper's model written here (same arithmetic, no
  effect branches, no motor-torque branch): what the switches cost;
* a minimal allocation-free Dormand-Prince 5(4) loop (state in registers, no
  output, no sections, scipy's step control) over 60 s around
  ``accelerations``: what an integrator around this right-hand side can reach.

    python benchmarks/bench_rhs.py
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model import equations as eq  # noqa: E402
from model import layout as lay  # noqa: E402
from model.equations import accelerations  # noqa: E402
from model.integrate import DEFAULT_ATOL, DEFAULT_RTOL, PAPER_Y0, simulate  # noqa: E402
from model.layout import pack  # noqa: E402
from model.params import paper_params  # noqa: E402

U0 = -9.0


@njit(cache=True, nogil=True, error_model='numpy')
def chain_accelerations(states, u, p, repeats):
    acc = 0.0
    for _ in range(repeats):
        for i in range(states.shape[0]):
            # the tiny dependence on the previous result serialises the calls as in a step
            a2, a3, a4 = accelerations(states[i, 0] + 1e-300 * acc, states[i, 1], states[i, 2], states[i, 3],
                                       0.0, u, p)
            acc = a2 + a3 + a4
    return acc


@njit(cache=True, nogil=True, error_model='numpy')
def chain_libm(states, p, repeats):
    acc = 0.0
    for _ in range(repeats):
        for i in range(states.shape[0]):
            th = states[i, 0] + 1e-300 * acc
            ph = states[i, 1]
            s = math.sin(th)
            c = math.cos(th)
            G = math.sqrt(1.0 - p[lay.D_K2] * s * s)
            acc = (s + c + G + math.sin(ph) + math.cos(ph) + math.atan(p[lay.EPS_O] * states[i, 2])
                   + math.atan(p[lay.EPS_S] * s * states[i, 2]) + math.atan(p[lay.EPS_B] * states[i, 3]))
    return acc


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def paper_accelerations(th, ph, thd, phd, u, p):
    """The paper's Eq. 7 exactly as model.equations computes it, without the effects' branches."""
    s = math.sin(th)
    c = math.cos(th)
    sph = math.sin(ph)
    cph = math.cos(ph)
    m11, m12, m22, n11, n12, n21, G, F, F1, H, H1 = eq.inertia_terms(s, c, sph, cph, p)
    w1, w2 = eq.gravity(c, sph, p)
    r1, r2 = eq.resistance(thd, phd, F, p)
    drive = p[lay.K_M] * u - p[lay.C_O] * thd
    b1 = drive - n11 * thd * thd - n12 * phd * phd - w1 - r1
    b2 = -n21 * thd * thd - w2 - r2
    inv_det = 1.0 / (m11 * m22 - m12 * m12)
    return (m22 * b1 - m12 * b2) * inv_det, (m11 * b2 - m12 * b1) * inv_det


@njit(cache=True, nogil=True, error_model='numpy')
def chain_paper(states, u, p, repeats):
    acc = 0.0
    for _ in range(repeats):
        for i in range(states.shape[0]):
            a2, a3 = paper_accelerations(states[i, 0] + 1e-300 * acc, states[i, 1], states[i, 2], states[i, 3],
                                         u, p)
            acc = a2 + a3
    return acc


# Dormand-Prince 5(4), scipy's coefficients, written out.
_C2, _C3, _C4, _C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
_A21 = 1 / 5
_A31, _A32 = 3 / 40, 9 / 40
_A41, _A42, _A43 = 44 / 45, -56 / 15, 32 / 9
_A51, _A52, _A53, _A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
_A61, _A62, _A63, _A64, _A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
_B1, _B3, _B4, _B5, _B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
_E1, _E3, _E4, _E5, _E6, _E7 = -71 / 57600, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def _f(y0, y1, y2, y3, u, p):
    a2, a3, _ = accelerations(y0, y1, y2, y3, 0.0, u, p)
    return y2, y3, a2, a3


@njit(cache=True, nogil=True, error_model='numpy', inline='always')
def _lin(y, h, k1, k2, k3, k4, k5, k6, c1, c2, c3, c4, c5, c6):
    return y + h * (c1 * k1 + c2 * k2 + c3 * k3 + c4 * k4 + c5 * k5 + c6 * k6)


@njit(cache=True, nogil=True, error_model='numpy')
def minimal_rk45(y0, u, p, t1, rtol, atol, h):
    """Adaptive DP5(4) from 0 to t1 with the state in scalars; returns (nfev, nsteps, theta(t1))."""
    y = (y0[0], y0[1], y0[2], y0[3])
    k1 = _f(y[0], y[1], y[2], y[3], u, p)
    t = 0.0
    nfev = 1
    nsteps = 0
    sc_ang = atol + rtol * math.pi
    while t < t1:
        if t + h > t1:
            h = t1 - t
        yt = (y[0] + h * _A21 * k1[0], y[1] + h * _A21 * k1[1], y[2] + h * _A21 * k1[2], y[3] + h * _A21 * k1[3])
        k2 = _f(yt[0], yt[1], yt[2], yt[3], u, p)
        yt = (y[0] + h * (_A31 * k1[0] + _A32 * k2[0]), y[1] + h * (_A31 * k1[1] + _A32 * k2[1]),
              y[2] + h * (_A31 * k1[2] + _A32 * k2[2]), y[3] + h * (_A31 * k1[3] + _A32 * k2[3]))
        k3 = _f(yt[0], yt[1], yt[2], yt[3], u, p)
        yt = (y[0] + h * (_A41 * k1[0] + _A42 * k2[0] + _A43 * k3[0]),
              y[1] + h * (_A41 * k1[1] + _A42 * k2[1] + _A43 * k3[1]),
              y[2] + h * (_A41 * k1[2] + _A42 * k2[2] + _A43 * k3[2]),
              y[3] + h * (_A41 * k1[3] + _A42 * k2[3] + _A43 * k3[3]))
        k4 = _f(yt[0], yt[1], yt[2], yt[3], u, p)
        yt = (y[0] + h * (_A51 * k1[0] + _A52 * k2[0] + _A53 * k3[0] + _A54 * k4[0]),
              y[1] + h * (_A51 * k1[1] + _A52 * k2[1] + _A53 * k3[1] + _A54 * k4[1]),
              y[2] + h * (_A51 * k1[2] + _A52 * k2[2] + _A53 * k3[2] + _A54 * k4[2]),
              y[3] + h * (_A51 * k1[3] + _A52 * k2[3] + _A53 * k3[3] + _A54 * k4[3]))
        k5 = _f(yt[0], yt[1], yt[2], yt[3], u, p)
        yt = (_lin(y[0], h, k1[0], k2[0], k3[0], k4[0], k5[0], 0.0, _A61, _A62, _A63, _A64, _A65, 0.0),
              _lin(y[1], h, k1[1], k2[1], k3[1], k4[1], k5[1], 0.0, _A61, _A62, _A63, _A64, _A65, 0.0),
              _lin(y[2], h, k1[2], k2[2], k3[2], k4[2], k5[2], 0.0, _A61, _A62, _A63, _A64, _A65, 0.0),
              _lin(y[3], h, k1[3], k2[3], k3[3], k4[3], k5[3], 0.0, _A61, _A62, _A63, _A64, _A65, 0.0))
        k6 = _f(yt[0], yt[1], yt[2], yt[3], u, p)
        yn = (_lin(y[0], h, k1[0], k3[0], k4[0], k5[0], k6[0], 0.0, _B1, _B3, _B4, _B5, _B6, 0.0),
              _lin(y[1], h, k1[1], k3[1], k4[1], k5[1], k6[1], 0.0, _B1, _B3, _B4, _B5, _B6, 0.0),
              _lin(y[2], h, k1[2], k3[2], k4[2], k5[2], k6[2], 0.0, _B1, _B3, _B4, _B5, _B6, 0.0),
              _lin(y[3], h, k1[3], k3[3], k4[3], k5[3], k6[3], 0.0, _B1, _B3, _B4, _B5, _B6, 0.0))
        k7 = _f(yn[0], yn[1], yn[2], yn[3], u, p)
        nfev += 6
        err = 0.0
        for i in range(4):
            e = h * (_E1 * k1[i] + _E3 * k3[i] + _E4 * k4[i] + _E5 * k5[i] + _E6 * k6[i] + _E7 * k7[i])
            sc = sc_ang if i < 2 else atol + rtol * max(abs(y[i]), abs(yn[i]))
            err += (e / sc) ** 2
        err = math.sqrt(err / 4)
        if err < 1.0:
            t += h
            y = yn
            k1 = k7
            nsteps += 1
            h *= 10.0 if err == 0.0 else min(10.0, 0.9 * err ** -0.2)
        else:
            h *= max(0.2, 0.9 * err ** -0.2)
    return nfev, nsteps, y[0]


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return min(times), result


def main():
    p_params = paper_params()
    run = simulate(p_params, U0, t_span=(0, 60), rate_hz=500)
    states = np.ascontiguousarray(np.stack([run.theta, run.phi, run.theta_dot, run.phi_dot], axis=1))
    p = pack(p_params)[0]
    p_effect = pack(p_params.with_effect("crank-imbalance"))[0]
    reps = 20
    calls = reps * states.shape[0]
    print(f"one right-hand-side evaluation, {states.shape[0]} states of a 60 s run at {U0} V, each call's input "
          f"depending on the previous result (best of 7):")
    for name, fn in (("sin, cos, sqrt, 3 arctan only (the floor)", lambda: chain_libm(states, p, reps)),
                     ("accelerations, effects off", lambda: chain_accelerations(states, U0, p, reps)),
                     ("accelerations, crank-imbalance on", lambda: chain_accelerations(states, U0, p_effect, reps)),
                     ("switch-free copy of the paper's model", lambda: chain_paper(states, U0, p, reps))):
        fn()
        seconds, _ = best_of(fn, 7)
        print(f"  {name:42s} {seconds / calls * 1e9:6.1f} ns per call")
    y0 = np.array(PAPER_Y0)
    minimal_rk45(y0, U0, p, 0.1, DEFAULT_RTOL, DEFAULT_ATOL, 1e-4)
    seconds, (nfev, nsteps, th) = best_of(lambda: minimal_rk45(y0, U0, p, 60.0, DEFAULT_RTOL, DEFAULT_ATOL, 1e-4), 7)
    print(f"minimal allocation-free DP5(4) loop, 60 s, no output, no sections: {seconds * 1e3:.2f} ms, {nfev} "
          f"evaluations, {seconds / nfev * 1e9:.1f} ns per evaluation, {seconds / nsteps * 1e9:.0f} ns per step")


if __name__ == "__main__":
    main()
