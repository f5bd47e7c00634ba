"""What the simulation gets wrong, in the angle domain, and how that compares with the noise.

The diagnosis (``pipeline/diagnosis/diagnose.py``) looks at the residuals of phi and
omega_f, recording minus simulation, on the crank-angle grid of Eq. 8, in
three ways that separate the physical effects:

- their mean as a function of the **crank phase** theta mod 2 pi (an effect
  tied to the mechanism: imbalance, tilt, friction that depends on where the
  slider is);
- their mean as a function of **phi** (an effect tied to the pendulum: drag,
  pivot friction, an encoder offset);
- their **spectrum in harmonics of the crank revolution** (cycles per
  revolution, from the uniform angle grid).

Each is set against the **measurement noise** estimated from the recording
itself (:func:`noise_level`), so that "large" means large against what the
encoders can resolve, not against a constant tuned by hand.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.errors import RigError
from pipeline.data.noise import noise_sigma, recording_steps
from pipeline.data.recording import Recording
from pipeline.data.signals import DEFAULT_T_F_S, AngleSeries, filter_speed

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class NoiseLevel:
    """RMS measurement noise of one recording: theta and phi in rad, omega_f in rad/s.

    Estimated from the power of the samples' fourth difference (a smooth
    signal's is far below one encoder count even at 500 Hz, white noise's has
    variance 70 sigma^2), floored at the encoder's quantisation step / sqrt(12);
    the step is the one the recording states or, if it states none, the one
    found in its values (:mod:`pipeline.data.noise`).
    ``omega_rad_s`` is the theta noise carried through G_f.
    """

    theta_rad: float
    phi_rad: float
    omega_rad_s: float
    theta_step_rad: float | None  # encoder resolution, when the recording says it
    phi_step_rad: float | None


def filter_noise_gain(dt_s: float, T_f_s: float = DEFAULT_T_F_S) -> float:
    """RMS of omega_f (rad/s) per rad RMS of white noise on theta samples taken every dt_s.

    Exact for the discrete filter: the square root of the sum of squares of its
    response to one unit sample.
    """
    n = int(60 * T_f_s / dt_s) + 10
    impulse = np.zeros(n)
    impulse[1] = 1.0
    h = filter_speed(impulse, dt_s, T_f_s)
    return float(np.sqrt(np.sum(h * h)))


def noise_level(rec: Recording, T_f_s: float = DEFAULT_T_F_S) -> NoiseLevel:
    """The measurement noise of a recording (see :class:`NoiseLevel`)."""
    steps = recording_steps(rec)
    sig = [noise_sigma(x, q) for x, q in ((rec.theta_rad, steps[0]), (rec.phi_rad, steps[1]))]
    dt = float(np.median(np.diff(rec.time_s)))
    return NoiseLevel(theta_rad=sig[0], phi_rad=sig[1], omega_rad_s=sig[0] * filter_noise_gain(dt, T_f_s),
                      theta_step_rad=steps[0], phi_step_rad=steps[1])


@dataclass(frozen=True)
class Binned:
    """A residual's mean in bins of a variable: centres, mean, standard error, count per bin."""

    centres: np.ndarray
    mean: np.ndarray
    sem: np.ndarray
    count: np.ndarray


def binned_mean(x: np.ndarray, y: np.ndarray, edges: np.ndarray) -> Binned:
    """Mean of y in bins of x (edges), with the standard error of each bin's mean."""
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    count = np.bincount(idx, minlength=len(edges) - 1).astype(float)
    total = np.bincount(idx, weights=y, minlength=len(edges) - 1)
    total2 = np.bincount(idx, weights=y * y, minlength=len(edges) - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / count
        var = np.maximum(total2 / count - mean ** 2, 0.0)
        sem = np.sqrt(var / np.maximum(count - 1, 1))
    return Binned(centres=0.5 * (edges[:-1] + edges[1:]), mean=mean, sem=sem, count=count)


@dataclass(frozen=True)
class Harmonics:
    """Amplitude spectrum of a residual on the crank-angle grid: order in cycles per revolution."""

    order: np.ndarray
    amplitude: np.ndarray


def crank_harmonics(residual: np.ndarray, step_rad: float, max_order: float = 20.0) -> Harmonics:
    """One-sided amplitude spectrum of a residual sampled every step_rad of crank angle.

    A residual A cos(k theta) shows as amplitude A at order k. A Hann window
    (amplitude-corrected) keeps the leakage of strong orders off their
    neighbours.
    """
    n = len(residual)
    w = np.hanning(n)
    spec = np.fft.rfft((residual - residual.mean()) * w)
    amp = 2.0 * np.abs(spec) / w.sum()
    order = np.fft.rfftfreq(n, d=step_rad / TWO_PI)
    keep = order <= max_order
    return Harmonics(order=order[keep], amplitude=amp[keep])


@dataclass(frozen=True)
class RunResiduals:
    """One run's residuals (recording minus simulation) on the common angle grid, and their signatures."""

    name: str
    theta_rad: np.ndarray
    phi_rad: np.ndarray          # the recording's phi at each grid angle
    phi_residual_rad: np.ndarray
    omega_residual_rad_s: np.ndarray
    by_crank_phase_phi: Binned
    by_crank_phase_omega: Binned
    by_phi_phi: Binned
    by_phi_omega: Binned
    harmonics_phi: Harmonics
    harmonics_omega: Harmonics
    rms_phi_rad: float
    rms_omega_rad_s: float
    mean_phi_rad: float
    noise: NoiseLevel

    @property
    def phi_to_noise(self) -> float:
        """RMS phi residual over the phi noise: 1 is a model as good as the encoders allow."""
        return self.rms_phi_rad / self.noise.phi_rad

    @property
    def omega_to_noise(self) -> float:
        return self.rms_omega_rad_s / self.noise.omega_rad_s


def run_residuals(name: str, exp: AngleSeries, sim: AngleSeries, noise: NoiseLevel,
                  skip_rad: float = 0.0, n_bins: int = 36) -> RunResiduals:
    """The residual signatures of one run; the first skip_rad of crank travel (the start) is left out."""
    start = int(round(skip_rad / exp.step_rad))
    sl = slice(start, min(len(exp), len(sim)))
    # one full turn after the start is the least that puts data in every crank-phase bin
    if sl.stop - start < int(round(TWO_PI / exp.step_rad)):
        raise RigError(f"the crank turns {exp.length_rad / TWO_PI:.1f} revolutions in the part of the run that is "
                       f"compared (the simulation reaches {len(sim) * exp.step_rad / TWO_PI:.1f}): residuals need "
                       f"one full turn after the first {skip_rad / TWO_PI:.0f}; give a longer run",
                       path=name, field="theta")
    theta = exp.theta_rad[sl]
    phi = exp.phi_rad[sl]
    r_phi = exp.phi_rad[sl] - sim.phi_rad[sl]
    r_om = exp.omega_f_rad_s[sl] - sim.omega_f_rad_s[sl]
    phase = np.mod(theta, TWO_PI)
    phase_edges = np.linspace(0.0, TWO_PI, n_bins + 1)
    wrapped = np.mod(phi + math.pi, TWO_PI) - math.pi
    phi_edges = np.linspace(-math.pi, math.pi, n_bins + 1)
    return RunResiduals(
        name=name, theta_rad=theta, phi_rad=phi, phi_residual_rad=r_phi, omega_residual_rad_s=r_om,
        by_crank_phase_phi=binned_mean(phase, r_phi, phase_edges),
        by_crank_phase_omega=binned_mean(phase, r_om, phase_edges),
        by_phi_phi=binned_mean(wrapped, r_phi, phi_edges),
        by_phi_omega=binned_mean(wrapped, r_om, phi_edges),
        harmonics_phi=crank_harmonics(r_phi, exp.step_rad),
        harmonics_omega=crank_harmonics(r_om, exp.step_rad),
        rms_phi_rad=float(np.sqrt(np.mean(r_phi ** 2))),
        rms_omega_rad_s=float(np.sqrt(np.mean(r_om ** 2))),
        mean_phi_rad=float(np.mean(r_phi)),
        noise=noise,
    )
