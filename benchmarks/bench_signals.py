"""Speed of the signal chain inside F_O: the filter, the angle grid, the integral.

    python benchmarks/bench_signals.py

One 60 s run at 3.124 kHz (187 440 samples), a crank at about -9 rad/s with a
swinging pendulum. Each figure is the best of several repeats; the ratio is
against a plain numpy/scipy implementation of the same step, timed in the same
run: scipy.signal.lfilter for the filter, np.maximum.accumulate + searchsorted
+ fancy indexing for the first-arrival grid, np.trapezoid for the integral.
"""
from __future__ import annotations

import sys
import timeit
from pathlib import Path

import numpy as np
from scipy import signal

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.fit.objective import objective_of_series  # noqa: E402
from pipeline.data.signals import DEFAULT_STEP_RAD, DEFAULT_T_F_S, angle_series, filter_coefficients, filter_speed  # noqa: E402

RATE_HZ = 3124.0


def best_ms(fn, number=10, repeat=7):
    fn()  # compile / warm up
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e3


def numpy_filter(theta, dt, T_f):
    """The same exact discretisation run by scipy.signal.lfilter on the speed samples."""
    e, ae, g1, g2 = filter_coefficients(dt, T_f)
    A = np.array([[e, 0.0], [ae, e]])
    B = np.array([[g1], [g2]])
    b, a = signal.ss2tf(A, B, np.array([[0.0, 1.0]]), np.array([[0.0]]))
    # H(z) = C (zI - A)^-1 B has a one-step delay: y_k needs v_0..v_k-1, so pad v at the end
    return signal.lfilter(b[0], a, np.append(np.diff(theta) / dt, 0.0))


def numpy_angle_series(t, theta, phi, T_f, step):
    omega = numpy_filter(theta, t[1] - t[0], T_f)
    direction = 1.0 if theta[-1] >= theta[0] else -1.0
    s = direction * (theta - theta[0])
    reach = np.maximum.accumulate(s)
    grid = step * np.arange(int(reach[-1] // step) + 1)
    k = np.maximum(np.searchsorted(reach, grid, side="left"), 1)
    w = (grid - s[k - 1]) / (s[k] - s[k - 1])
    w[grid <= s[0]] = 0.0
    return (t[k - 1] + w * (t[k] - t[k - 1]), phi[k - 1] + w * (phi[k] - phi[k - 1]),
            omega[k - 1] + w * (omega[k] - omega[k - 1]))


def main():
    t = np.arange(0.0, 60.0, 1.0 / RATE_HZ)
    theta = -np.pi / 2 - (9.0 * t - 2.7 * (1 - np.exp(-t / 0.3))) + 0.05 * np.sin(7.6 * t)
    phi = 0.6 * np.sin(7.6 * t) * (1 - np.exp(-t))
    n = t.size
    per100k = 1e5 / n
    dt = 1.0 / RATE_HZ

    ours = best_ms(lambda: filter_speed(theta, dt, DEFAULT_T_F_S))
    base = best_ms(lambda: numpy_filter(theta, dt, DEFAULT_T_F_S))
    assert np.allclose(filter_speed(theta, dt), numpy_filter(theta, dt, DEFAULT_T_F_S), atol=1e-9)
    print(f"filter_speed        {ours:7.3f} ms  ({ours * per100k:.3f} ms per 100k samples)   "
          f"lfilter {base:7.3f} ms   ratio {base / ours:5.1f}x")

    ours = best_ms(lambda: angle_series(t, theta, phi))
    base = best_ms(lambda: numpy_angle_series(t, theta, phi, DEFAULT_T_F_S, DEFAULT_STEP_RAD))
    s = angle_series(t, theta, phi)
    ref = numpy_angle_series(t, theta, phi, DEFAULT_T_F_S, DEFAULT_STEP_RAD)
    assert np.allclose(s.phi_rad, ref[1], atol=1e-12) and np.allclose(s.omega_f_rad_s, ref[2], atol=1e-9)
    print(f"angle_series        {ours:7.3f} ms  ({ours * per100k:.3f} ms per 100k samples)   "
          f"numpy   {base:7.3f} ms   ratio {base / ours:5.1f}x   ({len(s)} grid points)")

    sims = [angle_series(t, theta * 1.001, phi * 0.95, theta0_rad=s.theta0_rad, direction=s.direction,
                         n_points=len(s)) for _ in range(3)]
    exps = [s, s, s]
    ours = best_ms(lambda: objective_of_series(sims, exps))

    def numpy_objective():
        num = sum(np.trapezoid((a.phi_rad - b.phi_rad) ** 2 + (a.omega_f_rad_s - b.omega_f_rad_s) ** 2,
                               dx=b.step_rad) for a, b in zip(sims, exps))
        return num / sum(b.length_rad for b in exps)

    base = best_ms(numpy_objective)
    assert np.isclose(objective_of_series(sims, exps).value, numpy_objective(), rtol=1e-12)
    print(f"objective (3 runs)  {ours:7.3f} ms                                 "
          f"numpy   {base:7.3f} ms   ratio {base / ours:5.1f}x")


if __name__ == "__main__":
    main()
