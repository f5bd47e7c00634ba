"""Steady states: settle the simulated rig at one voltage, or take a recording, and classify it.

A steady state is judged from its Poincare points (theta crossing 2 pi k) after
a transient is discarded: :func:`settle` runs the simulator for the transient
and then for a given number of crank revolutions (sections only, no samples,
which is what a bifurcation sweep needs at each step); :func:`steady_orbit`
adds samples at the rig's rate for the phase portrait and the spectrum (paper
Fig. 4 and 5); :func:`recording_orbit` does the same for a recording. The
verdict is :func:`pipeline.dynamics.orbits.classify_steady_state`, whose K is the 0-1
test on the section series of phi on the circle (docs/chaos.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import savgol_coeffs, savgol_filter

from model.errors import RigError
from model.integrate import DEFAULT_ATOL, DEFAULT_RTOL, PAPER_RATE_HZ, Sections, simulate
from model.params import Params
from pipeline.dynamics.chaos import phi_on_circle
from pipeline.dynamics.orbits import (MIN_SECTIONS, SteadyState, Spectrum, classify_steady_state, poincare_points,
                             power_spectrum, require_seconds)
from pipeline.data.signals import uniform_grid
from pipeline.data.reports import write_json

TWO_PI = 2.0 * math.pi
SWEEP_TRANSIENT_S = 300.0    # per step of a quasi-static sweep (issue 3: at least 300 s)
ORBIT_TRANSIENT_S = 3000.0   # from rest: -9.5 V needs ~1000 s, -11.55 V more (docs/reproduction.md)
REVOLUTIONS = 1000           # section points kept: N = 1000 for the 0-1 test (docs/chaos.md)
# Derivative window for recordings: 10 ms spans ~31 samples at 3124 Hz, which
# averages an encoder step of 1.5e-3 rad down to ~0.03 rad/s of phi_dot noise,
# while the pendulum (~1.2 Hz, harmonics to ~20 Hz) barely changes over it.
DERIVATIVE_WINDOW_S = 0.01
# Below the break-away voltage the smoothed dry friction at O (arctan with
# eps_O = 1000 s/rad) still lets the crank creep, at mrad/s: not turning, for
# a steady state counted in revolutions (one per minute at this floor).
MIN_CRANK_SPEED_RAD_S = 0.1


@dataclass(frozen=True)
class Settled:
    """The section points of ``revolutions`` crank turns after a transient, and where the run ended."""

    sections: Sections       # exactly the kept revolutions (t in s from the step, angles in rad)
    y_final: np.ndarray      # state at the end of the run: feed it to the next step
    t_final_s: float         # simulated time, transient plus kept run, s (the step is at t = 0)
    nsteps: int


def _run(params, u0_V, y0, t0, t1, rtol, atol, rate_hz=0.0):
    res = simulate(params, u=u0_V, y0=y0, t_span=(t0, t1), rate_hz=rate_hz, rtol=rtol, atol=atol)
    if not res.success:
        raise RigError(f"the simulation at u0 = {u0_V:g} V {res.message} at t = {res.t_final:.3f} s",
                       field="u0")
    return res


def _concat_sections(parts) -> Sections:
    return Sections(**{f: np.concatenate([getattr(p, f) for p in parts])
                       for f in ("t", "k", "theta", "phi", "theta_dot", "phi_dot")})


def _take(sec: Sections, n: int) -> Sections:
    return Sections(**{f: getattr(sec, f)[:n] for f in ("t", "k", "theta", "phi", "theta_dot", "phi_dot")})


def _revolution_time(sec: Sections, y, u0_V, t_end_s) -> float:
    """Seconds per crank revolution: from the last sections if they are recent, else from the speed."""
    speed = abs(float(y[2]))
    if len(sec) >= 3:
        m = min(len(sec), 50)
        t_rev = float((sec.t[-1] - sec.t[-m]) / (m - 1))
        if t_end_s - sec.t[-1] <= 3 * t_rev:     # still turning at that rate
            return t_rev
    if speed < MIN_CRANK_SPEED_RAD_S:
        raise RigError(f"the crank does not turn at u0 = {u0_V:g} V (crank speed {speed:.2g} "
                       f"rad/s at t = {t_end_s:g} s)", field="u0")
    return TWO_PI / speed


def settle(params: Params, u0_V: float, y0=None, *, transient_s: float = SWEEP_TRANSIENT_S,
           revolutions: int = REVOLUTIONS, rtol: float = DEFAULT_RTOL,
           atol: float = DEFAULT_ATOL) -> Settled:
    """Run ``transient_s`` seconds at ``u0_V`` from ``y0`` (None: the paper's state), then keep
    the section points of the next ``revolutions`` crank revolutions.

    Sections only (``rate_hz=0``): the fast path of the simulator. The time
    origin is the voltage step, t = 0. Raises RigError if the crank does not turn.
    """
    require_seconds(transient_s, "transient_s")
    if int(revolutions) < MIN_SECTIONS:
        raise RigError(f"must be at least {MIN_SECTIONS} (classifying needs points), got {revolutions!r}",
                       field="revolutions")
    revolutions = int(revolutions)
    t, y, nsteps, t_rev = 0.0, y0, 0, None
    if transient_s > 0:
        res = _run(params, u0_V, y, 0.0, transient_s, rtol, atol)
        t, y, nsteps = transient_s, res.y_final, res.nsteps
        t_rev = _revolution_time(res.sections, y, u0_V, t)
    parts, have = [], 0
    while have < revolutions:
        # without a transient, a short first run tells the crank speed
        span = 5.0 if t_rev is None else (revolutions - have + 2) * t_rev * 1.02
        res = _run(params, u0_V, y, t, t + span, rtol, atol)
        t, y, nsteps = t + span, res.y_final, nsteps + res.nsteps
        if t_rev is not None and len(res.sections) == 0:
            raise RigError(f"the crank stopped turning at u0 = {u0_V:g} V (no section in "
                           f"{span:.3g} s)", field="u0")
        parts.append(res.sections)
        have += len(res.sections)
        if t_rev is None:
            t_rev = _revolution_time(res.sections, y, u0_V, t)
    sec = _take(_concat_sections(parts), revolutions)
    return Settled(sec, np.asarray(y, dtype=float), t, nsteps)


def mean_crank_speed(sections) -> float:
    """Mean crank speed over the section points, rad/s (negative: turning backwards).

    2 pi times the revolutions between the first and the last point over the time between them.
    """
    t = np.asarray(sections.t, dtype=float)
    k = np.asarray(sections.k)
    if t.size < 2 or t[-1] <= t[0]:
        return float("nan")
    return float(TWO_PI * (k[-1] - k[0]) / (t[-1] - t[0]))


@dataclass(frozen=True)
class SteadyOrbit:
    """A classified steady state with what Fig. 4 and 5 need.

    ``state`` is the classifier's verdict (kind, period, confidence, reason,
    K of the section series of phi on the circle). ``t_s``, ``phi_rad``,
    ``phi_dot_rad_s`` are samples of the steady state (for the phase
    portrait), ``spectrum`` the Welch spectrum of phi on the circle.
    """

    state: SteadyState
    theta_dot_mean_rad_s: float
    sections: object              # Sections of the kept revolutions
    t_s: np.ndarray
    phi_rad: np.ndarray
    phi_dot_rad_s: np.ndarray
    spectrum: Spectrum | None
    u0_V: float | None = None
    transient_s: float = 0.0
    source: str = ""              # "simulated" or the recording's path
    notes: list[str] = field(default_factory=list)

    @property
    def kind(self) -> str:
        return self.state.kind

    @property
    def period(self) -> int | None:
        return self.state.period

    @property
    def K(self) -> float:
        return self.state.K

    def summary(self) -> dict:
        """The JSON-ready result: class, period (int or None), K (None if undefined), and the rest."""
        K = self.state.K
        return {
            "class": self.state.kind,
            "period": None if self.state.period is None else int(self.state.period),
            "K": float(K) if np.isfinite(K) else None,
            "confidence": float(self.state.confidence),
            "reason": self.state.reason,
            "warnings": list(self.state.warnings) + list(self.notes),
            "theta_dot_mean_rad_s": self.theta_dot_mean_rad_s,
            "u0_V": self.u0_V,
            "transient_s": self.transient_s,
            "revolutions": len(self.sections.t),
            "source": self.source,
        }


def steady_orbit(params: Params, u0_V: float, y0=None, *, transient_s: float = ORBIT_TRANSIENT_S,
                 revolutions: int = REVOLUTIONS, sample_s: float = 100.0,
                 rate_hz: float = PAPER_RATE_HZ, seed: int = 0, n_max: int = 16,
                 rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL) -> SteadyOrbit:
    """The steady state at ``u0_V`` (V) from ``y0`` (None: the paper's initial state).

    ``transient_s`` s are discarded; the next ``revolutions`` crank revolutions
    give the section points, the class, the period and K; then ``sample_s`` s
    sampled at ``rate_hz`` give the phase portrait and the spectrum.
    """
    s = settle(params, u0_V, y0, transient_s=transient_s, revolutions=revolutions, rtol=rtol,
               atol=atol)
    spectrum = None
    t = phi = phid = np.empty(0)
    if sample_s > 0:
        res = _run(params, u0_V, s.y_final, s.t_final_s, s.t_final_s + sample_s, rtol, atol,
                   rate_hz=rate_hz)
        t, phi, phid = res.t, res.phi, res.phi_dot
        spectrum = power_spectrum(phi_on_circle(phi), rate_hz)
    state = classify_steady_state(s.sections, spectrum=spectrum, seed=seed, n_max=n_max)
    return SteadyOrbit(state, mean_crank_speed(s.sections), s.sections, t, phi, phid, spectrum,
                       u0_V=float(u0_V), transient_s=float(transient_s), source="simulated")


def recording_orbit(rec, *, transient_s: float = 0.0, seed: int = 0, n_max: int = 16,
                    source: str = "") -> SteadyOrbit:
    """Classify the steady state of a recording (``pipeline.data.recording.Recording``).

    The first ``transient_s`` s are dropped. Velocities are not recorded: phi_dot
    and theta_dot come from a Savitzky-Golay derivative (cubic, over
    ``DERIVATIVE_WINDOW_S``) on the recording's uniform grid; the section points
    are interpolated where theta crosses 2 pi k (``orbits.poincare_points``).
    The pendulum encoder's step is passed to the classifier as the resolution of phi.
    """
    t0, dt, theta, phi = uniform_grid(rec.time_s, rec.theta_rad, rec.phi_rad, source=source or None)
    t = t0 + dt * np.arange(theta.size)
    keep = t >= t[0] + transient_s
    if keep.sum() < 64:
        raise RigError(f"only {int(keep.sum())} samples after the {transient_s:g} s transient "
                       f"({t[-1] - t[0]:.3g} s recorded)", path=source or None, field="transient_s")
    t, theta, phi = t[keep], theta[keep], phi[keep]
    turns = abs(float(theta[-1] - theta[0])) / TWO_PI
    if turns < 1:
        # fewer than one crossing of theta = 2 pi k: no section point to classify
        raise RigError(f"the crank turns {turns:.2g} times in the {t[-1] - t[0]:.3g} s after the {transient_s:g} s "
                       f"transient; classifying needs at least {MIN_SECTIONS} turns (and a few hundred for confidence)",
                       path=source or None, field="theta_rad")
    window = max(5, int(round(DERIVATIVE_WINDOW_S / dt)) | 1)
    phid = savgol_filter(phi, window, 3, deriv=1, delta=dt)
    thd = savgol_filter(theta, window, 3, deriv=1, delta=dt)
    sec = poincare_points(t, theta, phi, phid, thd)
    if len(sec) < MIN_SECTIONS:
        raise RigError(f"the crank crosses theta = 2 pi k only {len(sec)} times after the "
                       f"transient; classifying needs at least {MIN_SECTIONS} (and a few hundred for "
                       "confidence)", path=source or None, field="theta_rad")
    enc = rec.meta.encoder
    resolution = TWO_PI / enc.phi_counts_per_rev if enc is not None else 0.0
    # what the derivative makes of one count: the step times the filter's gain
    # (the std of the error is this over sqrt(12), as for phi itself)
    gain = np.linalg.norm(savgol_coeffs(window, 3, deriv=1, delta=dt, use="dot"))
    rate = 1.0 / dt
    spectrum = power_spectrum(phi_on_circle(phi), rate)
    state = classify_steady_state(sec, spectrum=spectrum, resolution_rad=resolution,
                                  resolution_rad_s=resolution * gain, seed=seed, n_max=n_max)
    notes = []
    if len(sec) < REVOLUTIONS:
        notes.append(f"{len(sec)} crank revolutions in the recording after the transient; "
                     f"{REVOLUTIONS} give a reliable 0-1 test (docs/chaos.md)")
    volts = rec.voltage_V[keep]
    u0 = float(np.median(volts)) if volts.size else None
    return SteadyOrbit(state, mean_crank_speed(sec), sec, t, phi, phid, spectrum, u0_V=u0,
                       transient_s=float(transient_s), source=source or rec.meta.source, notes=notes)


def write_orbit_json(orbit: SteadyOrbit, path, *, force: bool = False):
    """Write :meth:`SteadyOrbit.summary` as JSON, atomically; refuses to overwrite without force."""
    return write_json(path, orbit.summary(), force, mkdir=False)
