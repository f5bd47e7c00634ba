"""A recording beside its simulation (``rig compare``): residuals where they mean something, statistics where not.

The run is simulated exactly as the fit simulates it (its own voltage
profile, initial state and time grid, ``pipeline.data.runs.Run``) and both go
through the same signal code. Compared:

- phi and omega_f against theta with their residuals, and F_O of this run
  (Eq. 8) -- meaningful point by point as long as the simulation tracks the
  recording;
- what an attractor shares, which stays meaningful when it does not: the 0-1
  test K, the spectrum, the distribution of Poincare points, the mean crank
  speed.

A chaotic run (the paper's experiment 3 at -8.51 V) cannot be compared point
by point beyond a few seconds, since any difference grows exponentially. The
rule (docs/identify.md): a run counts as chaotic when the model cannot
predict it over its length -- two simulations whose initial pendulum angles
differ by one encoder count (the least the initial state is uncertain by)
come apart by half the recorded phi's RMS amplitude before the run ends.
That measures directly whether a point-by-point comparison can mean
anything; the 0-1 test and the steady-state classifier are reported too, but
on the 40-60 Poincare points and ~130 samples of a 60 s run they are not
reliable enough to decide (docs/identify.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy import signal, stats

from model.errors import RigError
from model.integrate import simulate_batch
from model.params import Params
from pipeline.data.reports import write_json
from pipeline.data.runs import Run, on_grid
from pipeline.data.signals import AngleSeries, angle_series, uniform_grid
from pipeline.dynamics.chaos import subsample, wrap_angle, zero_one_test
from pipeline.dynamics.orbits import (Sections, SteadyState, classify_steady_state, poincare_points, power_spectrum,
                                      require_seconds, sections_needed)
from pipeline.fit.objective import run_integral  # F_O of Eq. 8

if TYPE_CHECKING:
    from pipeline.fit.config import FitConfig

PHI_DOT_WINDOW_S = 0.021
"""s. phi_dot of phase portraits and sections: the Savitzky-Golay derivative (cubic, this window) of phi,
recording and simulation alike. Zero phase, so the sections are not shifted; at the pendulum's 7.6 rad/s
its error is O((omega W)^4) ~ 1e-5, and it averages the encoder's steps over about 65 samples."""

K_STEP_PERIODS = (math.sqrt(5.0) - 1.0) / 4.0
"""The 0-1 test samples sin(phi) every (sqrt 5 - 1)/4 = 0.309 crank periods: within the quarter-to-one period
docs/chaos.md recommends, as many samples as that allows, and an irrational fraction of the period, so the
samples of an orbit locked to the crank never repeat (which would make the series degenerate)."""

SPECTRUM_BAND_HZ = 10.0   # Hz, band of the spectral distance (crank, pendulum and their first harmonics)
SHORT_S = 5.0             # s, the window of the short-term residuals (the fit's first stage)


@dataclass(frozen=True, eq=False)
class Side:
    """What is computed alike for the recording and for the simulation."""

    t_s: np.ndarray               # uniform time grid, s
    theta_rad: np.ndarray
    phi_rad: np.ndarray
    phi_dot_rad_s: np.ndarray     # G_f-filtered phi (T = PHI_DOT_T_F_S)
    series: AngleSeries           # phi, omega_f against theta (on the recording's grid)
    sections: Sections            # Poincare points after the transient
    K: float                      # 0-1 test of sin(phi) after the transient, sampled every K_STEP_PERIODS crank periods
    K_warnings: tuple[str, ...]
    spectrum: object              # pipeline.dynamics.orbits.Spectrum of sin(phi) after the transient
    mean_crank_speed_rad_s: float  # after the transient
    steady: SteadyState | None    # the classifier's verdict on the sections (None: too few points)


@dataclass(frozen=True, eq=False)
class Comparison:
    """The outcome of :func:`compare`. Residuals are simulation - recording."""

    source: str
    recording: Side
    simulation: Side
    transient_s: float
    F_O: float                    # Eq. 8 for this run alone, whole run
    rms_phi_rad: float            # RMS residuals on the angle grid, whole run
    rms_omega_rad_s: float
    short_s: float
    rms_phi_short_rad: float      # the same over the first short_s seconds
    rms_omega_short_rad_s: float
    horizon_s: float              # first time |phi residual| exceeds half the recorded phi's RMS swing (inf: never)
    predictability_s: float       # the same for two simulations one encoder count apart in phi_0 (inf: never)
    chaotic: bool                 # by the rule of the module docstring: predictability_s within the run
    spectral_distance_db: float   # RMS of 10 log10(PSD_sim / PSD_rec) up to SPECTRUM_BAND_HZ
    sections_ks_phi: float        # two-sample Kolmogorov-Smirnov statistic of the section phi (on the circle)
    sections_ks_phi_dot: float
    notes: tuple[str, ...] = field(default=())

    def table(self) -> list[tuple[str, str, str]]:
        """(quantity, recording, simulation) rows of the short table."""
        r, s = self.recording, self.simulation

        def k(side):
            return "nan" if not np.isfinite(side.K) else f"{side.K:.2f}"

        def kind(side):
            if side.steady is None:
                return "-"
            return side.steady.kind + (f" {side.steady.period}" if side.steady.period else "")

        return [
            ("0-1 test K (sin phi after the transient)", k(r), k(s)),
            ("steady state (Poincare points)", kind(r), kind(s)),
            ("mean crank speed after the transient [rad/s]", f"{r.mean_crank_speed_rad_s:.4f}",
             f"{s.mean_crank_speed_rad_s:.4f}"),
            ("Poincare points after the transient", str(len(r.sections)), str(len(s.sections))),
            ("section phi: circular mean [rad]", f"{_circ_mean(r.sections.phi):.4f}", f"{_circ_mean(s.sections.phi):.4f}"),
            ("section phi: spread (std) [rad]", f"{_circ_std(r.sections.phi):.4f}", f"{_circ_std(s.sections.phi):.4f}"),
        ]

    def summary(self) -> dict:
        """JSON-ready numbers."""
        def side(x: Side):
            return dict(K=x.K, K_warnings=list(x.K_warnings), mean_crank_speed_rad_s=x.mean_crank_speed_rad_s,
                        n_sections=len(x.sections),
                        steady_state=None if x.steady is None else dict(kind=x.steady.kind, period=x.steady.period,
                                                                          confidence=x.steady.confidence,
                                                                          reason=x.steady.reason))
        return dict(source=self.source, transient_s=self.transient_s, F_O=self.F_O, rms_phi_rad=self.rms_phi_rad,
                    rms_omega_rad_s=self.rms_omega_rad_s, short_s=self.short_s,
                    rms_phi_short_rad=self.rms_phi_short_rad, rms_omega_short_rad_s=self.rms_omega_short_rad_s,
                    horizon_s=self.horizon_s, predictability_s=self.predictability_s, chaotic=self.chaotic, spectral_distance_db=self.spectral_distance_db,
                    sections_ks_phi=self.sections_ks_phi, sections_ks_phi_dot=self.sections_ks_phi_dot,
                    recording=side(self.recording), simulation=side(self.simulation), notes=list(self.notes))


def phi_rate(phi_rad, dt_s: float) -> np.ndarray:
    """phi_dot (rad/s) of phi sampled every dt_s: the Savitzky-Golay derivative of PHI_DOT_WINDOW_S."""
    window = max(5, int(round(PHI_DOT_WINDOW_S / dt_s)) | 1)
    if phi_rad.size < window:
        return np.gradient(phi_rad, dt_s)
    return signal.savgol_filter(phi_rad, window, 3, deriv=1, delta=dt_s, mode="interp")


def _monotone(theta, direction: int) -> np.ndarray:
    """The crank's forward-most progress so far (the first-arrival rule of the angle grid, in time)."""
    return direction * np.maximum.accumulate(direction * theta)


def _side(t_s, theta, phi, run: Run, config: FitConfig, exp_series: AngleSeries | None, transient_s: float,
          k_step_s: float | None, resolution_rad: float, seed: int, nperseg: int | None = None) -> Side:
    t0, dt, theta_u, phi_u = uniform_grid(t_s, theta, phi, rate_hz=run.rate_hz)
    t = t0 + dt * np.arange(theta_u.size)
    ref = exp_series
    series = angle_series(t, theta_u, phi_u, T_f_s=config.T_f_s, step_rad=config.step_rad,
                          rate_hz=run.rate_hz, omega0_rad_s=run.initial[2],
                          **({} if ref is None else dict(direction=ref.direction, theta0_rad=ref.theta0_rad,
                                                         n_points=len(ref))))
    direction = series.direction
    phi_dot = phi_rate(phi_u, dt)
    keep = t >= t[0] + transient_s
    if keep.sum() < 16:
        raise RigError(f"the run is not longer than the transient ({transient_s} s): nothing left to compare",
                       path=run.source or None, field="transient_s")
    tk, thk, phk, pdk = t[keep], theta_u[keep], phi_u[keep], phi_dot[keep]
    speed = float((thk[-1] - thk[0]) / (tk[-1] - tk[0]))
    sections = poincare_points(tk, _monotone(thk, direction), phk, pdk)
    if k_step_s is None:
        k_step_s = K_STEP_PERIODS * 2 * math.pi / max(abs(speed), 1e-9)
    x = np.sin(phk)
    if (tk[-1] - tk[0]) / k_step_s >= 30:
        z = zero_one_test(subsample(tk, x, k_step_s)[1], seed=seed, resolution=resolution_rad)
        K, warn = z.K, tuple(z.warnings)
    else:
        K, warn = math.nan, (f"too short for the 0-1 test: fewer than 30 samples {k_step_s:.3g} s apart",)
    steady = None
    if len(sections) >= sections_needed(np.isfinite(K)):
        steady = classify_steady_state(sections, K=K if np.isfinite(K) else None,
                                       resolution_rad=resolution_rad, seed=seed)
    return Side(t_s=t, theta_rad=theta_u, phi_rad=phi_u, phi_dot_rad_s=phi_dot, series=series, sections=sections,
                K=float(K), K_warnings=warn, spectrum=power_spectrum(x, run.rate_hz, nperseg=nperseg),
                mean_crank_speed_rad_s=speed, steady=steady)


def compare(run: Run, params: Params, config: FitConfig, *, transient_s: float = 20.0, rtol: float = 1e-10,
            seed: int = 0) -> Comparison:
    """The simulation of ``run`` with ``params`` beside the recording (see the module docstring).

    transient_s: the statistics (K, spectra, sections, crank speed) use the
    time after it, s. rtol: the simulation's tolerances.
    """
    require_seconds(transient_s, "transient_s")
    rec = run.recording
    enc = rec.meta.encoder
    resolution = 0.0 if enc is None else 2 * math.pi / enc.phi_counts_per_rev
    # the simulation, and its twin with phi_0 one encoder count (or 1 mrad) larger, on two cores
    theta0, phi0, thd0, phd0 = run.y0(params)
    job = run.job(params, (run.t0_s, run.end_s), rtol=rtol, atol=rtol)
    res, twin = simulate_batch([job, dict(job, y0=(theta0, phi0 + (resolution or 1e-3), thd0, phd0))])
    if not res.success:
        raise RigError(f"the simulation {res.message} at t = {res.t_final:.3f} s", field="params")
    k_step = K_STEP_PERIODS * 2 * math.pi / max(abs(_speed_after(rec.time_s, rec.theta_rad, transient_s)), 1e-9)
    # the recording as analysed (up to the final switch-off, as the simulation), and both spectra at one
    # resolution, so that they can be divided bin by bin
    n = int(np.searchsorted(rec.time_s, run.end_s, side="right"))
    r = _side(rec.time_s[:n], rec.theta_rad[:n], rec.phi_rad[:n], run, config, None, transient_s, k_step,
              resolution, seed)
    s = _side(res.t, res.theta, res.phi, run, config, r.series, transient_s, k_step, 0.0, seed,
              nperseg=r.spectrum.nperseg)
    e, m = r.series, s.series
    dphi = m.phi_rad - e.phi_rad
    dom = m.omega_f_rad_s - e.omega_f_rad_s
    short = e.t_s <= run.t0_s + SHORT_S
    # "apart": by half the RMS swing of the recorded pendulum about its (circular) mean
    threshold = 0.5 * _circ_std(e.phi_rad)
    horizon = _first_time(e, np.abs(dphi) > threshold, run.t0_s)
    if twin.success:
        tw = on_grid(run, e, twin.t, twin.theta, twin.phi, config)
        predictability = _first_time(e, np.abs(tw.phi_rad - m.phi_rad) > threshold, run.t0_s)
    else:
        predictability = 0.0
    chaotic = predictability < run.end_s - run.t0_s
    band = (r.spectrum.f_hz > 0) & (r.spectrum.f_hz <= SPECTRUM_BAND_HZ)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = 10 * np.log10(s.spectrum.psd[band] / r.spectrum.psd[band])
    ratio = ratio[np.isfinite(ratio)]
    center = _circ_mean(r.sections.phi) if len(r.sections) else 0.0
    ks_phi = ks_dot = math.nan
    if len(r.sections) and len(s.sections):
        ks_phi = float(stats.ks_2samp(wrap_angle(r.sections.phi, center), wrap_angle(s.sections.phi, center)).statistic)
        ks_dot = float(stats.ks_2samp(r.sections.phi_dot, s.sections.phi_dot).statistic)
    notes = list(run.notes)
    if chaotic:
        tracks = "over the whole run" if math.isinf(horizon) else f"for {horizon:.3g} s"
        notes.append(f"chaotic run: simulations one encoder count apart separate after {predictability:.3g} s (the "
                     f"simulation tracks the recording {tracks}); beyond that, point-by-point residuals "
                     "and F_O measure the divergence of two chaotic trajectories, not the model. Compare K, the "
                     "spectra, the section points and the mean crank speed.")
    return Comparison(
        source=run.source, recording=r, simulation=s, transient_s=float(transient_s),
        F_O=run_integral(m, e, config.w_phi, config.w_omega) / e.length_rad,
        rms_phi_rad=float(np.sqrt(np.mean(dphi ** 2))), rms_omega_rad_s=float(np.sqrt(np.mean(dom ** 2))),
        short_s=SHORT_S, rms_phi_short_rad=float(np.sqrt(np.mean(dphi[short] ** 2))),
        rms_omega_short_rad_s=float(np.sqrt(np.mean(dom[short] ** 2))), horizon_s=horizon,
        predictability_s=predictability, chaotic=chaotic,
        spectral_distance_db=float(np.sqrt(np.mean(ratio ** 2))) if ratio.size else math.nan,
        sections_ks_phi=ks_phi, sections_ks_phi_dot=ks_dot, notes=tuple(notes))


def _circ_mean(phi) -> float:
    return float(np.angle(np.mean(np.exp(1j * np.asarray(phi))))) if np.size(phi) else math.nan


def _circ_std(phi) -> float:
    return float(np.std(wrap_angle(np.asarray(phi), _circ_mean(phi)))) if np.size(phi) else math.nan


def _first_time(series: AngleSeries, above, t0_s: float) -> float:
    """Time (from t0) of the first grid angle where ``above`` holds, s; inf if none."""
    idx = np.flatnonzero(above)
    return float(series.t_s[idx[0]] - t0_s) if idx.size else math.inf


def _speed_after(t, theta, transient_s):
    keep = t >= t[0] + transient_s
    if keep.sum() < 2:
        raise RigError(f"the run is not longer than the transient ({transient_s} s)", field="transient_s")
    return (theta[keep][-1] - theta[keep][0]) / (t[keep][-1] - t[keep][0])


def save_comparison(result: Comparison, path, *, force: bool = False) -> Path:
    """The comparison's numbers as JSON (atomic; no overwrite without force)."""
    return write_json(path, result.summary(), force=force)


def plot_comparison(result: Comparison) -> dict:
    """The comparison's figures, by file name: residuals, phase portraits, spectra, section points.

    Returns ``{"<run>_residuals.png": Figure, ...}``, five of them; nothing is
    written (:func:`pipeline.data.figures.save_figures` writes them into a directory).
    """
    from pipeline.fit.plots import plot_fit, plot_section_points, plot_spectra
    from pipeline.dynamics.plots import plot_phase_portrait

    name = Path(result.source).stem or "run"
    r, s = result.recording, result.simulation
    out = {f"{name}_residuals.png": plot_fit(
        [(r.series, s.series)], [name],
        title="chaotic: point by point only the first seconds mean something" if result.chaotic else None)}
    for label, side in (("recording", r), ("simulation", s)):
        keep = side.t_s >= side.t_s[0] + result.transient_s
        out[f"{name}_phase_{label}.png"] = plot_phase_portrait(
            side.phi_rad[keep], side.phi_dot_rad_s[keep], sections=side.sections,
            title=f"{name}: {label} after {result.transient_s:g} s")
    out[f"{name}_spectra.png"] = plot_spectra(
        {"recording": r.spectrum, "simulation": s.spectrum}, f_max_hz=SPECTRUM_BAND_HZ,
        title=f"{name}: spectral distance {result.spectral_distance_db:.2g} dB")
    center = _circ_mean(r.sections.phi) if len(r.sections) else 0.0
    out[f"{name}_sections.png"] = plot_section_points(
        {"recording": r.sections, "simulation": s.sections}, center_rad=center,
        title=f"{name}: KS statistic phi {result.sections_ks_phi:.2f}, "
              f"phi_dot {result.sections_ks_phi_dot:.2f}")
    return out
