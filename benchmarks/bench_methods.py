"""How many right-hand-side evaluations a higher-order Runge-Kutta pair would save on this model.

Issue 14's simulator ratio (200 x scipy's DOP853 at equal tolerance) asks for
about 0.42 of the evaluations scipy's DOP853 needs, at today's cost per
evaluation. This counts them, without compiling anything: Dormand-Prince 5(4)
(the simulator's default), Verner's "most efficient" 7(6) pair (10 stages) and
scipy's DOP853 and RK45, on the paper's model at u0 = -9 V for 60 s from the
paper's initial state, all with the plain Python right-hand side of
``benchmarks/python_model.py``, the same error norm as scipy (RMS of the error
over atol + rtol max(|y|, |y_new|)) and the same step controller (safety 0.9,
factors 0.2 to 10). Counts, not times, so a busy machine does not change them.

    python benchmarks/bench_methods.py [--rtol 3e-10,1e-8,1e-6]

Verner's coefficients: J. H. Verner, "Numerically optimal Runge-Kutta pairs
with interpolants", Numer. Algorithms 53 (2010) 383-396; the table
RKV76.IIa "efficient" from his page (people.math.sfu.ca/~jverner/), to 40 digits there.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.python_model import make_rhs  # noqa: E402
from model.integrate import PAPER_Y0  # noqa: E402
from model.params import paper_params  # noqa: E402

U0_V, T_S = -9.0, 60.0


def dormand_prince():
    """(A, b, b_hat, c, error order, first same as last) of Dormand-Prince 5(4)."""
    A = np.zeros((7, 7))
    A[1, 0] = 1 / 5
    A[2, :2] = [3 / 40, 9 / 40]
    A[3, :3] = [44 / 45, -56 / 15, 32 / 9]
    A[4, :4] = [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729]
    A[5, :5] = [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656]
    A[6, :6] = [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]
    b = np.append(A[6, :6], 0.0)
    b_hat = np.array([5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])
    return A, b, b_hat, np.array([0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1, 1]), 4, True


def verner76():
    """(A, b, b_hat, c, error order, first same as last) of Verner's efficient 7(6) pair, RKV76.IIa."""
    A = np.zeros((10, 10))
    c = np.array([0, 0.005, 0.10888888888888888889, 0.16333333333333333333, 0.4555, 0.60950944899783813171,
                  0.884, 0.925, 1, 1])
    A[1, 0] = 0.005
    A[2, :2] = [-1.0767901234567901235, 1.1856790123456790123]
    A[3, :3] = [0.040833333333333333333, 0, 0.1225]
    A[4, :4] = [0.63891392362557267805, 0, -2.4556726382236568097, 2.2722587145980841316]
    A[5, :5] = [-2.6615773750187571311, 0, 10.804513886456137696, -8.353914657396199412, 0.82048759495665697914]
    A[6, :6] = [6.0677414346967709927, 0, -24.711273635911085797, 20.42751793078889394, -1.9061579788166471506,
                1.0061722492420680148]
    A[7, :7] = [12.054670076253202995, 0, -49.754784950468989328, 41.142888638604676633, -4.4617601499740041856,
                2.0423348222391749598, -0.098348436654061073795]
    A[8, :8] = [10.138146522881807876, 0, -42.641136031717502146, 35.763840039922570071, -4.3480228403929076533,
                2.0098622683770358954, 0.34874904603382724060, -0.27143900510483128424]
    A[9, :9] = [-45.030072034298677124, 0, 187.32724376545888408, -154.02882369350186906, 18.564653063475362339,
                -7.1418096792950788549, 1.3088085781613786251, 0, 0]
    b = np.array([0.047155618486272221704, 0, 0, 0.25750564298434151896, 0.26216653977412620477,
                  0.15216092656738557403, 0.49399691700324842469, -0.29430311714032504416, 0.081317472324951100000, 0])
    b_hat = np.array([0.044608606606341176287, 0, 0, 0.26716403785713726805, 0.22010183001772930200,
                      0.21884317031431568310, 0.22898717054112028834, 0, 0, 0.020295184663356282228])
    return A, b, b_hat, c, 6, False


def integrate(f, method, rtol, atol, y0=PAPER_Y0, t1=T_S):
    """Adaptive integration with one pair: (evaluations, accepted steps, rejected steps, the step sizes in s)."""
    A, b, b_hat, c, q, fsal = method
    s = len(b)
    e = b - b_hat
    y, t, h = np.array(y0, float), 0.0, 1e-4
    K = np.zeros((s, len(y)))
    k0, nf, rejected, steps = np.array(f(t, y)), 1, 0, []
    while t < t1:
        h = min(h, t1 - t)
        K[0] = k0
        for i in range(1, s):
            K[i] = f(t + c[i] * h, y + h * (A[i, :i] @ K[:i]))
        nf += s - 1
        y_new = y + h * (b @ K)
        err = math.sqrt(np.mean((h * (e @ K) / (atol + rtol * np.maximum(abs(y), abs(y_new)))) ** 2))
        if err <= 1.0:
            t, y = t + h, y_new
            steps.append(h)
            if fsal:
                k0 = K[-1].copy()
            else:
                k0, nf = np.array(f(t, y)), nf + 1
        else:
            rejected += 1
        factor = 10.0 if err == 0 else 0.9 * err ** (-1.0 / (q + 1))
        h *= min(10.0, max(0.2, factor)) if err <= 1.0 else max(0.2, min(1.0, factor))
    return nf, len(steps), rejected, np.array(steps)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rtol", default="3e-10,1e-8,1e-6", help="tolerances (rtol = atol), comma-separated")
    args = ap.parse_args()
    from scipy.integrate import solve_ivp

    f = make_rhs(paper_params(), U0_V)
    print(f"60 s at {U0_V:g} V, the paper's model, right-hand-side evaluations at rtol = atol:")
    for tol in (float(x) for x in args.rtol.split(",")):
        rows = {}
        for name, method in (("Dormand-Prince 5(4)", dormand_prince()), ("Verner 7(6)", verner76())):
            nf, acc, rej, hs = integrate(f, method, tol, tol)
            rows[name] = nf
            stages = len(method[1]) - (1 if method[5] else 0)
            print(f"  {tol:7.0e}  {name:20s} {nf:7d} evaluations, {acc:6d} steps, {rej:5d} rejected "
                  f"(without any rejected: {acc * stages:7d}); step median {np.median(hs):.2e} s, "
                  f"smallest {hs.min():.2e} s")
        for name in ("DOP853", "RK45"):
            res = solve_ivp(f, (0.0, T_S), PAPER_Y0, method=name, rtol=tol, atol=tol)
            rows["scipy " + name] = res.nfev
            print(f"  {tol:7.0e}  scipy {name:14s} {res.nfev:7d} evaluations")
        v, d, s853 = rows["Verner 7(6)"], rows["Dormand-Prince 5(4)"], rows["scipy DOP853"]
        print(f"  {tol:7.0e}  Verner 7(6) / Dormand-Prince: {v / d:.2f}; against scipy DOP853: "
              f"Dormand-Prince {d / s853:.2f}, Verner {v / s853:.2f} (the 200 x target asks for about 0.42)")


if __name__ == "__main__":
    main()
