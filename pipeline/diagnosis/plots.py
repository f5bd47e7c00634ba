"""Figures of the model diagnosis (``pipeline.diagnosis.diagnose``).

- :func:`plot_residuals`: phi and omega_f residuals of the refitted paper model
  against the crank revolution, with the measurement's noise band;
- :func:`plot_signatures`: their means over the crank phase and over phi;
- :func:`plot_harmonics`: their spectra in harmonics of the crank revolution;
- :func:`plot_candidates`: each candidate's signature share, held-out gain and z;
- :func:`plot_models`: the data, the paper's model and the extended model over
  the last revolutions of each run, with both residuals;
- :func:`plot_leftovers`: what each model still gets wrong against the noise;
- :func:`plot_profiles`: F_O over each named cause's magnitude, the fit at its bottom.

Every function lays out several panels, takes ``fig=`` (an empty Figure or
SubFigure to draw into; without it, a Figure of its own: object API, Agg
canvas, no pyplot) and returns the Figure; none writes a file. Write it with
:func:`pipeline.data.figures.save_figure` (see :mod:`pipeline.data.figures`).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from matplotlib.figure import FigureBase

from pipeline.data.figures import figure_for

__all__ = ["plot_residuals", "plot_signatures", "plot_harmonics", "plot_candidates", "plot_models",
           "plot_leftovers", "plot_profiles"]

TWO_PI = 2.0 * math.pi
BASE_COLOR = "tab:red"
EXT_COLOR = "tab:blue"
EXP_COLOR = "tab:green"


def _rev(series):
    return series.travelled_rad / TWO_PI if hasattr(series, "travelled_rad") else series


def plot_residuals(diagnosis, *, fig: FigureBase | None = None) -> FigureBase:
    """Recording minus refitted paper model, phi and omega_f, against the crank revolution."""
    res = diagnosis.residuals
    fig = figure_for(fig, 11.0, 2.4 * len(res) + 0.6)
    axes = fig.subplots(len(res), 2, squeeze=False, sharex="row")
    for row, r in zip(axes, res):
        rev = np.abs(r.theta_rad - r.theta_rad[0]) / TWO_PI
        for ax, y, noise, unit, name in ((row[0], r.phi_residual_rad, r.noise.phi_rad, "rad", r"$\phi$"),
                                         (row[1], r.omega_residual_rad_s, r.noise.omega_rad_s, "rad/s",
                                          r"$\omega_f$")):
            ax.plot(rev, y, lw=0.5, color=BASE_COLOR)
            ax.axhspan(-noise, noise, color="0.85", zorder=0, label=f"measurement noise (RMS {noise:.1e})")
            ax.set_ylabel(f"{name} residual [{unit}]")
            ax.set_title(f"{r.name}: RMS {np.sqrt(np.mean(y ** 2)):.2e} {unit}", fontsize="small")
            ax.legend(loc="upper right", fontsize="x-small")
    for ax in axes[-1]:
        ax.set_xlabel("crank revolutions travelled")
    fig.suptitle("What the paper's model (refitted) gets wrong: recording minus simulation")
    return fig


def plot_signatures(diagnosis, *, fig: FigureBase | None = None) -> FigureBase:
    """Mean residual over the crank phase (theta mod 2 pi) and over phi, each run a line."""
    res = diagnosis.residuals
    fig = figure_for(fig, 11.0, 6.4)
    axes = fig.subplots(2, 2, squeeze=False)
    for r in res:
        for ax, b, label in ((axes[0, 0], r.by_crank_phase_phi, r.name), (axes[1, 0], r.by_crank_phase_omega, r.name),
                             (axes[0, 1], r.by_phi_phi, r.name), (axes[1, 1], r.by_phi_omega, r.name)):
            ok = b.count > 0
            ax.errorbar(b.centres[ok], b.mean[ok], yerr=b.sem[ok], lw=0.9, capsize=1.5, label=label)
    axes[0, 0].set_ylabel(r"mean $\phi$ residual [rad]")
    axes[1, 0].set_ylabel(r"mean $\omega_f$ residual [rad/s]")
    axes[1, 0].set_xlabel(r"crank phase $\theta$ mod $2\pi$ [rad]")
    axes[1, 1].set_xlabel(r"pendulum angle $\phi$ (wrapped) [rad]")
    for ax in axes.flat:
        ax.axhline(0.0, color="0.6", lw=0.6)
    axes[0, 0].legend(fontsize="x-small")
    fig.suptitle("Residual signatures: tied to the mechanism (left) or to the pendulum (right)")
    return fig


def plot_harmonics(diagnosis, *, max_order: float = 12.0, fig: FigureBase | None = None) -> FigureBase:
    """Amplitude of the residuals in harmonics of the crank revolution, against the noise."""
    res = diagnosis.residuals
    fig = figure_for(fig, 11.0, 4.0)
    axes = fig.subplots(1, 2, squeeze=False)[0]
    for r in res:
        for ax, h in ((axes[0], r.harmonics_phi), (axes[1], r.harmonics_omega)):
            keep = (h.order > 0) & (h.order <= max_order)
            ax.semilogy(h.order[keep], h.amplitude[keep], lw=0.8, label=r.name)
    for ax, unit, name in ((axes[0], "rad", r"$\phi$"), (axes[1], "rad/s", r"$\omega_f$")):
        ax.set_xlabel("order [cycles per crank revolution]")
        ax.set_ylabel(f"{name} residual amplitude [{unit}]")
        for k in range(1, int(max_order) + 1):
            ax.axvline(k, color="0.85", lw=0.5, zorder=0)
    axes[0].legend(fontsize="x-small")
    fig.suptitle("Residual spectra in harmonics of the crank revolution")
    return fig


def plot_candidates(diagnosis, *, fig: FigureBase | None = None) -> FigureBase:
    """Every candidate's signature share and scan gain; the refitted ones' held-out gain and significance."""
    fig = figure_for(fig, 11.0, 4.2)
    ax0, ax1 = fig.subplots(1, 2)
    sig = diagnosis.signatures
    names = [s.effect for s in sig]
    y = np.arange(len(names))[::-1]
    ax0.barh(y + 0.2, [100 * s.explained for s in sig], height=0.4, color="0.5",
             label="signature: share of the inverse-dynamics residual explained")
    ax0.barh(y - 0.2, [100 * max(sc.gain, 0.0) for sc in diagnosis.screens], height=0.4, color="tab:blue",
             label="scan of its magnitude: F_O gained on the first seconds")
    ax0.set_yticks(y, names)
    ax0.set_xlabel("[%]")
    ax0.legend(fontsize="x-small", loc="lower right")
    ax0.set_title("every candidate, ranked two ways", fontsize="small")
    cands = diagnosis.candidates
    if cands:
        labels = [c.effect for c in cands][::-1]
        z = [c.z if math.isfinite(c.z) else np.sign(c.z) * 1e3 for c in cands][::-1]
        colours = [EXT_COLOR if c.effect == diagnosis.cause else ("tab:orange" if c.effect in diagnosis.ambiguous
                                                                   else "0.6") for c in cands][::-1]
        bars = ax1.barh(labels, z, color=colours)
        for bar, c in zip(bars, cands[::-1]):
            ax1.annotate(f" gain {100 * c.gain:+.1f} %", (max(bar.get_width(), 0), bar.get_y() + bar.get_height() / 2),
                         va="center", fontsize="x-small")
        ax1.axvline(diagnosis.z_critical, color="k", ls="--", lw=0.8, label=f"z needed ({diagnosis.z_critical:.2f})")
        ax1.set_xscale("symlog", linthresh=1.0)
        ax1.legend(fontsize="x-small", loc="lower right")
    ax1.set_xlabel("held-out improvement over the paper's model, z")
    ax1.set_title("refitted and validated on left-out runs", fontsize="small")
    verdict = diagnosis.cause or ("tie: " + " / ".join(diagnosis.ambiguous) if diagnosis.ambiguous else "none found")
    fig.suptitle(f"Which effect is missing? {verdict}")
    return fig


def plot_models(diagnosis, runs, base_sims, ext_sims, *, revolutions: float = 4.0,
                fig: FigureBase | None = None) -> FigureBase:
    """Data, paper's model and extended model over the last revolutions of each run, with residuals."""
    n = len(runs)
    fig = figure_for(fig, 11.0, 3.6 * n + 0.6)
    # each run: the signals above, their residuals below on the same x axis
    axes = fig.subplots(2 * n, 2, squeeze=False, gridspec_kw=dict(height_ratios=[3, 1] * n))
    for k, (run, b, e) in enumerate(zip(runs, base_sims, ext_sims)):
        row, res_row = axes[2 * k], axes[2 * k + 1]
        exp = run.series
        rev = exp.travelled_rad / TWO_PI
        keep = rev >= rev[-1] - revolutions
        for ax, res_ax, get, unit, name in ((row[0], res_row[0], lambda s: s.phi_rad, "rad", r"$\phi$"),
                                            (row[1], res_row[1], lambda s: s.omega_f_rad_s, "rad/s", r"$\omega_f$")):
            ax.sharex(res_ax)
            ax.plot(rev[keep], get(exp)[keep], color=EXP_COLOR, lw=1.6, label="recording")
            if b is not None:
                ax.plot(rev[keep], get(b)[keep], color=BASE_COLOR, lw=0.9, label="paper's model")
                res_ax.plot(rev[keep], get(exp)[keep] - get(b)[keep], color=BASE_COLOR, lw=0.6)
            if e is not None and diagnosis.cause:
                ax.plot(rev[keep], get(e)[keep], color=EXT_COLOR, lw=0.9, ls="--", label=f"+ {diagnosis.cause}")
                res_ax.plot(rev[keep], get(exp)[keep] - get(e)[keep], color=EXT_COLOR, lw=0.6)
            ax.set_ylabel(f"{name} [{unit}]")
            ax.set_title(Path(run.source).name if run.source else "run", fontsize="small")
            ax.tick_params(labelbottom=False)
            res_ax.set_ylabel(f"residual [{unit}]", fontsize="x-small")
            res_ax.tick_params(labelsize="x-small")
            res_ax.set_xlabel("crank revolutions travelled", fontsize="small")
        row[0].legend(fontsize="x-small", loc="upper left")
    fig.suptitle("The models against the data (last revolutions of each run)")
    return fig


def plot_leftovers(diagnosis, baseline_leftovers, *, fig: FigureBase | None = None) -> FigureBase:
    """Systematic residual of each model against the measurement noise, per run and channel."""
    fig = figure_for(fig, 11.0, 3.8)
    axes = fig.subplots(1, 2)
    runs = [lo.run for lo in diagnosis.leftovers]
    x = np.arange(len(runs))
    for ax, attr, noise_attr, unit, name in ((axes[0], "phi_systematic_rad", "phi_noise_rad", "rad", r"$\phi$"),
                                             (axes[1], "omega_systematic_rad_s", "omega_noise_rad_s", "rad/s",
                                              r"$\omega_f$")):
        ax.bar(x - 0.27, [getattr(lo, attr) for lo in baseline_leftovers], 0.27, color=BASE_COLOR,
               label="paper's model")
        ax.bar(x, [getattr(lo, attr) for lo in diagnosis.leftovers], 0.27, color=EXT_COLOR,
               label="extended model" if diagnosis.cause else "paper's model (no cause named)")
        ax.bar(x + 0.27, [getattr(lo, noise_attr) for lo in diagnosis.leftovers], 0.27, color="0.7",
               label="measurement noise")
        ax.set_yscale("log")
        ax.set_xticks(x, runs, fontsize="small")
        ax.set_ylabel(f"{name} RMS [{unit}]")
        ax.legend(fontsize="x-small")
    fig.suptitle("What is left against the noise" + (" -- an effect outside the catalogue?" if diagnosis.unexplained
                                                      else ""))
    return fig


def plot_profiles(diagnosis, *, fig: FigureBase | None = None) -> FigureBase:
    """For each named cause, F_O with its magnitude held and the rest refitted, against that magnitude: the fit
    should sit at the bottom (``pipeline.diagnosis.profile``)."""
    profiles = [c.profile for c in diagnosis.causes if c.profile is not None]
    fig = figure_for(fig, 4.0 * max(1, len(profiles)) + 1.0, 3.6)
    axes = fig.subplots(1, max(1, len(profiles)), squeeze=False)[0]
    if not profiles:
        axes[0].set_axis_off()
        axes[0].text(0.5, 0.5, "no cause named: no profile", ha="center", va="center")
    for ax, p in zip(axes, profiles):
        sd = p.noise_sd if p.noise_sd > 0 and math.isfinite(p.noise_sd) else 1.0
        rise = (np.asarray(p.f) - p.fit_f) / sd
        ax.plot(p.magnitudes, rise, "o-", color=EXT_COLOR, label="held, the rest refitted")
        ax.plot([p.fit_magnitude], [0.0], "*", ms=12, color=EXP_COLOR, label="the fit")
        ax.axhline(-p.tie_z, color="0.5", ls="--", lw=0.8, label=f"{p.tie_z:g} noise SD below the fit")
        ax.set_xscale("log" if min(p.magnitudes) > 0 else "linear")
        ax.set_xlabel(f"{p.key} [{p.unit}]")
        ax.set_ylabel("F_O - F_O(fit) [noise SD]")
        ax.set_title(f"{p.effect}: " + ("at its minimum" if p.at_minimum else "NOT at its minimum"),
                     fontsize="small")
        ax.legend(fontsize="x-small")
    fig.suptitle("Each cause's fit against the profile over its magnitude")
    return fig
