"""The filtered crank speed omega_f and the angle-domain series of Sect. 3.

Both the recording and the simulation go through the same two steps:

1. :func:`filter_speed` -- theta(t), linearly interpolated on a uniform time
   grid, through G_f(s) = s / (T_f s + 1)^2, discretised exactly for a
   piecewise-linear theta (derivation in ``docs/signals.md``);
2. the angle grid -- phi and omega_f as functions of the crank angle
   on a uniform grid of travelled angle, each grid angle taking the first time
   the crank reaches it (the running-extreme rule, ``docs/signals.md``).

:func:`angle_series` does both in one pass and is what callers use;
:func:`filter_speed` alone gives omega_f(t).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from model.errors import RigError

DEFAULT_T_F_S = 0.1
"""The paper's filter time constant T_f, s."""

DEFAULT_STEP_RAD = 0.01
"""Default angle-grid spacing, rad.

At the paper's 3.124 kHz and a crank speed of about 10 rad/s the samples are
3.2e-3 rad apart, so 0.01 rad keeps about one grid point per three samples (a
finer grid only interpolates); one pendulum swing (about 7.6 rad/s) spans about
800 grid points, so the trapezoid rule's error on the grid is below 1e-3 of F_O
even for the harmonics of a slow run (docs/signals.md).
"""

_UNIFORM_RTOL = 1e-6  # relative spread of dt below which a time axis counts as uniform


# ---------------------------------------------------------------------------
# uniform time grid


def _as_1d(name: str, values, n: int | None, source) -> np.ndarray:
    arr = np.ascontiguousarray(values, dtype=np.float64)
    if arr.ndim != 1:
        raise RigError(f"must be a 1-D series, got shape {arr.shape}", path=source, field=name)
    if n is not None and arr.shape[0] != n:
        raise RigError(f"has {arr.shape[0]} samples, the time axis has {n}", path=source, field=name)
    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise RigError(f"sample {bad} is not finite ({arr[bad]})", path=source, field=name)
    return arr


@njit(cache=True, nogil=True)
def _count_off_band(t, lo, hi):
    """How many steps t[k+1] - t[k] fall outside [lo, hi] (NaN counts as outside)."""
    n_off = 0
    for k in range(t.shape[0] - 1):
        d = t[k + 1] - t[k]
        n_off += not ((d >= lo) & (d <= hi))  # branch-free, so it vectorises
    return n_off


def uniform_grid(t_s, theta_rad, phi_rad, *, rate_hz: float | None = None, source=None):
    """theta and phi sampled at times ``t_s`` (s), linearly interpolated on a uniform time grid.

    Returns ``(t0_s, dt_s, theta_rad, phi_rad)``. The grid starts at
    ``t_s[0]`` with spacing ``1 / rate_hz`` (default: the mean sample spacing)
    and ends at or before ``t_s[-1]``. A time axis that is already uniform (each
    step within a relative 1e-6 of the mean) at that rate is passed through
    untouched, so a simulation's output costs only the check.
    """
    t = np.ascontiguousarray(t_s, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] < 2:
        raise RigError(f"needs a 1-D series of at least 2 samples, got shape {t.shape}",
                       path=source, field="t")
    n = t.shape[0]
    theta = _as_1d("theta", theta_rad, n, source)
    phi = _as_1d("phi", phi_rad, n, source)
    dt_mean = (t[-1] - t[0]) / (n - 1)
    if not dt_mean > 0.0:  # also NaN
        raise RigError(f"time stamps must be finite and increasing ({t[0]} s ... {t[-1]} s)",
                       path=source, field="t")
    dt = dt_mean if rate_hz is None else 1.0 / float(rate_hz)
    if not (dt > 0.0 and np.isfinite(dt)):
        raise RigError(f"must be a positive rate, got {rate_hz}", path=source, field="rate_hz")
    if (abs(dt - dt_mean) <= _UNIFORM_RTOL * dt_mean
            and _count_off_band(t, dt_mean * (1 - _UNIFORM_RTOL), dt_mean * (1 + _UNIFORM_RTOL)) == 0):
        return float(t[0]), float(dt_mean), theta, phi
    # not uniform: check properly, then interpolate
    t = _as_1d("t", t, None, source)
    steps = np.diff(t)
    if not steps.min() > 0.0:
        bad = int(np.argmin(steps))
        raise RigError(f"time stamps must be strictly increasing (sample {bad + 1}: "
                       f"{t[bad]} s -> {t[bad + 1]} s)", path=source, field="t")
    n_grid = int(np.floor((t[-1] - t[0]) / dt * (1.0 + 1e-12))) + 1
    if n_grid < 2:
        raise RigError(f"the record ({t[-1] - t[0]} s) is shorter than one grid step ({dt} s)",
                       path=source, field="t")
    grid = t[0] + dt * np.arange(n_grid)
    return float(t[0]), float(dt), np.interp(grid, t, theta), np.interp(grid, t, phi)


# ---------------------------------------------------------------------------
# the filter G_f(s) = s / (T_f s + 1)^2


def filter_coefficients(dt_s: float, T_f_s: float = DEFAULT_T_F_S) -> tuple[float, float, float, float]:
    """The exact one-step map of the filter state for a constant input slope over dt_s.

    State x = (x1, x2): x1' = (v - x1)/T_f, x2' = (x1 - x2)/T_f, omega_f = x2,
    v = dtheta/dt. Over one step with v constant (theta linear) the exact map is
    ``x1 <- e x1 + g1 v``, ``x2 <- e x2 + a e x1 + g2 v`` with a = dt/T_f,
    e = exp(-a), g1 = 1 - e, g2 = 1 - e (1 + a). Returns (e, a e, g1, g2).
    """
    if not (dt_s > 0.0 and T_f_s > 0.0):
        raise ValueError(f"dt_s and T_f_s must be positive, got {dt_s}, {T_f_s}")
    a = dt_s / T_f_s
    e = np.exp(-a)
    g1 = -np.expm1(-a)
    g2 = g1 - a * e  # = 1 - e(1 + a) without the cancellation of 1 - ...
    return float(e), float(a * e), float(g1), float(g2)


# contract: let a*b + c become one fused multiply-add (more accurate, and it halves
# the latency of the recursion, which is what bounds these loops)
@njit(cache=True, fastmath={"contract"}, inline="always")
def _filter_step(x1, x2, v, e, ae, g1, g2):
    """One exact step of the filter state for the input slope v (rad/s) over the step."""
    return e * x1 + g1 * v, e * x2 + (ae * x1 + g2 * v)  # the bracket is off the critical path


@njit(cache=True, nogil=True, fastmath={"contract"})
def _filter_loop(theta, inv_dt, e, ae, g1, g2, omega0, out):
    x1 = omega0
    x2 = omega0
    out[0] = x2
    for k in range(theta.shape[0] - 1):
        x1, x2 = _filter_step(x1, x2, (theta[k + 1] - theta[k]) * inv_dt, e, ae, g1, g2)
        out[k + 1] = x2


def filter_speed(theta_rad, dt_s: float, T_f_s: float = DEFAULT_T_F_S,
                 omega0_rad_s: float = 0.0) -> np.ndarray:
    """The filtered crank speed omega_f (rad/s) of theta (rad) sampled uniformly every dt_s (s).

    theta is taken as linear between samples and passed through
    G_f(s) = s / (T_f s + 1)^2 exactly (no discretisation error for such an
    input). The filter starts settled at the constant crank speed
    ``omega0_rad_s``: 0 (at rest) matches runs that start from rest, like all
    of the paper's, and is the right choice for a recording too, where the
    first slope of a quantised encoder is mostly noise. omega_f[0] = omega0.
    """
    theta = np.ascontiguousarray(theta_rad, dtype=np.float64)
    if theta.ndim != 1 or theta.shape[0] < 1:
        raise ValueError("theta_rad must be a non-empty 1-D array")
    e, ae, g1, g2 = filter_coefficients(dt_s, T_f_s)
    out = np.empty_like(theta)
    _filter_loop(theta, 1.0 / dt_s, e, ae, g1, g2, float(omega0_rad_s), out)
    return out


# ---------------------------------------------------------------------------
# angle-domain resampling


@dataclass(frozen=True, eq=False)
class AngleSeries:
    """phi and omega_f as functions of the crank angle, on a uniform grid.

    Grid point j is the crank angle ``theta0_rad + direction * j * step_rad``;
    ``travelled_rad = j * step_rad`` is the angle travelled in the turning
    direction. ``t_s`` is the time the crank first reached each grid angle
    (NaN where it never did, see ``n_reached``).
    """

    theta_rad: np.ndarray       # grid angles, rad
    t_s: np.ndarray             # first time each grid angle is reached, s (NaN: not reached)
    phi_rad: np.ndarray         # pendulum angle at that time, rad
    omega_f_rad_s: np.ndarray   # filtered crank speed at that time, rad/s (negative when turning backwards)
    step_rad: float             # grid spacing, rad
    theta0_rad: float           # theta_0 of Eq. 8, rad
    direction: int              # +1: theta increases, -1: theta decreases (negative u0)
    n_reached: int              # grid points the crank actually reached; the rest hold the last sample

    def __len__(self) -> int:
        return self.theta_rad.shape[0]

    @property
    def travelled_rad(self) -> np.ndarray:
        """Angle travelled from theta0 in the turning direction at each grid point, rad."""
        return self.step_rad * np.arange(len(self))

    @property
    def length_rad(self) -> float:
        """|theta_f - theta_0| of Eq. 8: the span of the grid, rad."""
        return self.step_rad * (len(self) - 1)

    def prefix(self, n_points: int) -> "AngleSeries":
        """The first n_points grid points (n_points >= 2)."""
        if not 2 <= n_points <= len(self):
            raise ValueError(f"n_points must be in [2, {len(self)}], got {n_points}")
        return replace(self, theta_rad=self.theta_rad[:n_points], t_s=self.t_s[:n_points],
                       phi_rad=self.phi_rad[:n_points], omega_f_rad_s=self.omega_f_rad_s[:n_points],
                       n_reached=min(self.n_reached, n_points))

    def first_seconds(self, t_end_s: float, source=None) -> "AngleSeries":
        """The grid angles reached within the first t_end_s seconds (the paper's 5 s first stage).

        t_end_s is on the recording's clock (the paper's runs start at t = 0).
        With the first-arrival rule and the causal filter this is exactly the
        series of the same recording stopped at the sample time t_end_s:
        truncating and resampling commute.
        """
        n = int(np.searchsorted(self.t_s[: self.n_reached], t_end_s, side="right"))
        if n < 2:
            raise RigError(f"the crank moves less than one grid step ({self.step_rad} rad) "
                           f"in the first {t_end_s} s", path=source, field="theta")
        return self.prefix(n)


@njit(cache=True, nogil=True, fastmath={"contract"})
def _angle_loop(t0, dt, theta, phi, e, ae, g1, g2, omega0, theta0, direction, step,
                out_t, out_phi, out_om):
    """Filter theta and fill the angle grid by the first-arrival rule in one pass.

    Travelled angle s = direction * (theta - theta0); grid point j is s = j * step.
    Returns how many grid points the crank reached.
    """
    n_grid = out_t.shape[0]
    n = theta.shape[0]
    inv_dt = 1.0 / dt
    x1 = omega0
    x2 = omega0
    j = 0
    s_prev = direction * (theta[0] - theta0)
    # grid angles at or behind the start position count as reached at t0
    while j < n_grid and j * step <= s_prev:
        out_t[j] = t0
        out_phi[j] = phi[0]
        out_om[j] = x2
        j += 1
    s_max = s_prev
    for k in range(1, n):
        om_prev = x2
        x1, x2 = _filter_step(x1, x2, (theta[k] - theta[k - 1]) * inv_dt, e, ae, g1, g2)
        s = direction * (theta[k] - theta0)
        if s > s_max:
            # grid angles in (s_max, s] are first reached on the segment k-1 -> k,
            # which starts at s_prev <= s_max and so crosses each of them once
            while j < n_grid and j * step <= s:
                w = (j * step - s_prev) / (s - s_prev)
                out_t[j] = t0 + (k - 1 + w) * dt
                out_phi[j] = phi[k - 1] + w * (phi[k] - phi[k - 1])
                out_om[j] = om_prev + w * (x2 - om_prev)
                j += 1
            s_max = s
            if j >= n_grid:
                break
        s_prev = s
    n_reached = j
    if n_reached < n_grid:  # the crank never got there: hold the last sample
        out_t[n_reached:] = np.nan
        out_phi[n_reached:] = phi[n - 1]
        out_om[n_reached:] = x2
    return n_reached


def angle_series(t_s, theta_rad, phi_rad, *, T_f_s: float = DEFAULT_T_F_S,
                 step_rad: float = DEFAULT_STEP_RAD, direction: int | None = None,
                 theta0_rad: float | None = None, n_points: int | None = None,
                 rate_hz: float | None = None, omega0_rad_s: float = 0.0,
                 source=None) -> AngleSeries:
    """A run (times in s, theta and phi in rad) as the angle-domain series Eq. 8 compares.

    The one path for a recording and a simulation alike: theta and phi on a
    uniform time grid (:func:`uniform_grid`), theta through the filter (as
    :func:`filter_speed`, from the settled speed ``omega0_rad_s``), then phi
    and omega_f on a grid of crank angle with spacing ``step_rad``:

    - ``direction``: +1 or -1, the turning direction; default the sign of the
      net displacement theta[-1] - theta[0]. A simulation compared with a
      recording takes the recording's direction.
    - ``theta0_rad``: theta_0 of Eq. 8, the start of the grid; default theta[0].
    - Each grid angle takes the first time the crank reaches it (linear
      interpolation between samples), so a crank that jitters at the start or
      swings back later contributes only its forward-most progress.
    - ``n_points``: None covers the angles reached, and a run that moves less
      than one grid step is refused. Given (a simulation on a recording's
      grid), the grid has exactly n_points points and those never reached hold
      the last sample, which keeps F_O finite and continuous in the parameters.

    ``source`` (a file name) only labels errors.
    """
    t0, dt, theta, phi = uniform_grid(t_s, theta_rad, phi_rad, rate_hz=rate_hz, source=source)
    if not (step_rad > 0.0 and np.isfinite(step_rad)):
        raise RigError(f"must be a positive number of rad, got {step_rad}", path=source, field="step_rad")
    theta0 = float(theta[0]) if theta0_rad is None else float(theta0_rad)
    if direction is None:
        direction = 1 if theta[-1] >= theta[0] else -1
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction}")
    if n_points is None:
        reach = (theta.max() - theta0) if direction > 0 else (theta0 - theta.min())
        n_points = int(np.floor(reach / step_rad)) + 1 if reach >= 0 else 0
        if n_points < 2:
            raise RigError(f"the crank angle never moves a full grid step ({step_rad} rad) "
                           f"{'forwards' if direction > 0 else 'backwards'} from {theta0} rad "
                           f"(its furthest travel is {reach:.3g} rad); nothing to compare",
                           path=source, field="theta")
    elif n_points < 2:
        raise ValueError(f"n_points must be at least 2, got {n_points}")
    e, ae, g1, g2 = filter_coefficients(dt, T_f_s)
    out_t = np.empty(n_points)
    out_phi = np.empty(n_points)
    out_om = np.empty(n_points)
    n_reached = _angle_loop(t0, dt, theta, phi, e, ae, g1, g2, float(omega0_rad_s), theta0,
                            float(direction), float(step_rad), out_t, out_phi, out_om)
    grid = theta0 + direction * step_rad * np.arange(n_points)
    return AngleSeries(theta_rad=grid, t_s=out_t, phi_rad=out_phi, omega_f_rad_s=out_om,
                       step_rad=float(step_rad), theta0_rad=theta0, direction=int(direction),
                       n_reached=int(n_reached))


def wrap_angle(angle_rad, center_rad: float = 0.0):
    """Angle on the circle, in (center - pi, center + pi] rad.

    Use it for phi before the test: when the pendulum turns over, an
    unwrapped phi drifts by multiples of 2 pi and the drift alone makes
    ``M_c`` grow, which reads as chaos.
    """
    a = np.asarray(angle_rad, dtype=float)
    return center_rad + np.pi - np.mod(center_rad + np.pi - a, 2 * np.pi)
