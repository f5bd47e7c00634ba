"""Figures of the identification and of the comparison of a simulation with a recording.

- :func:`plot_fit` (paper Fig. 2): phi and omega_f against theta, simulation
  over recording, with the residual below, one row per run;
- :func:`plot_restart_history` (paper Fig. 3): F_O against the restart number
  k for each stage;
- :func:`plot_spectra` and :func:`plot_section_points`: a recording and its
  simulation on the same axes (``rig compare``); phase portraits use
  :func:`pipeline.dynamics.plots.plot_phase_portrait`.

Every function draws and returns a matplotlib Figure and writes nothing
(:mod:`pipeline.data.figures`): :func:`plot_spectra`, one panel, takes
``ax=``; the others lay out several panels and take ``fig=`` (an empty Figure
or SubFigure). Without either, a Figure of its own (object API, Agg canvas,
no pyplot). Write it with :func:`pipeline.data.figures.save_figure`.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import FigureBase
from matplotlib.ticker import MaxNLocator

from pipeline.data.figures import figure_and_axes, figure_for
from pipeline.data.signals import AngleSeries
from pipeline.data.signals import wrap_angle

__all__ = ["plot_fit", "plot_restart_history", "plot_spectra", "plot_section_points"]

SIM_COLOR = "tab:red"     # the paper's Fig. 2: simulation red, experiment green
EXP_COLOR = "tab:green"


def plot_fit(pairs: Sequence[tuple[AngleSeries, AngleSeries]], labels: Sequence[str], *,
             title: str | None = None, fig: FigureBase | None = None) -> FigureBase:
    """Fig. 2: for each (recorded, simulated) pair, phi and omega_f against theta with their residuals.

    One row per run; the left column is phi (rad), the right omega_f (rad/s),
    each with the residual simulation - recording in a strip below.
    """
    n = len(pairs)
    fig = figure_for(fig, 11.0, 3.0 * n + 0.4)
    grid = fig.add_gridspec(2 * n, 2, height_ratios=[3, 1] * n)
    for row, ((exp, sim), label) in enumerate(zip(pairs, labels)):
        theta = exp.theta_rad
        for col, (name, unit, e, s) in enumerate((("phi", "rad", exp.phi_rad, sim.phi_rad),
                                                  ("omega_f", "rad/s", exp.omega_f_rad_s, sim.omega_f_rad_s))):
            ax = fig.add_subplot(grid[2 * row, col])
            ax.plot(theta, e, lw=0.5, color=EXP_COLOR, label="recording")
            ax.plot(theta, s, lw=0.5, color=SIM_COLOR, label="simulation")
            sym = r"$\phi$" if name == "phi" else r"$\omega_f$"
            ax.set_ylabel(f"{sym} [{unit}]")
            ax.set_title(f"{label}: {sym}", fontsize="small")
            ax.tick_params(labelbottom=False)
            if row == 0 and col == 0:
                ax.legend(loc="upper right", fontsize="x-small")
            res = fig.add_subplot(grid[2 * row + 1, col], sharex=ax)
            res.plot(theta, s - e, lw=0.4, color="0.25")
            res.axhline(0.0, lw=0.4, color="0.6")
            rms = float(np.sqrt(np.mean((s - e) ** 2)))
            res.set_ylabel("residual", fontsize="x-small")
            res.text(0.01, 0.95, f"RMS {rms:.3g} {unit}", transform=res.transAxes, va="top", fontsize="x-small")
            if exp.direction < 0 and not ax.xaxis_inverted():
                ax.invert_xaxis()  # the crank turns backwards: keep time running to the right
            if row == n - 1:
                res.set_xlabel(r"$\theta$ [rad]" + (" (decreasing: the crank turns backwards)"
                                                     if exp.direction < 0 else ""))
    if title:
        fig.suptitle(title)
    return fig


def plot_restart_history(histories: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray]], *,
                         fig: FigureBase | None = None) -> FigureBase:
    """Fig. 3: F_O(p_k) of step 2 against the bootstrap restart k, one panel per stage.

    histories: (stage name, k, F_O(p_k), best F_O after round k); k = 0 is step 0.
    """
    fig = figure_for(fig, 5.0 * len(histories), 3.6)
    for i, (name, k, f, best) in enumerate(histories):
        ax = fig.add_subplot(1, len(histories), i + 1)
        f = np.asarray(f, dtype=float)
        shown = np.where(np.isfinite(f), f, np.nan)
        ax.semilogy(k, shown, "o", ms=4, color="tab:blue", label=r"$F_O(\mathbf{p}_k)$ (step 2; k = 0: step 0)")
        ax.semilogy(k, best, drawstyle="steps-post", color="tab:orange", lw=1.0, label="best so far")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("bootstrap restart k")
        ax.set_ylabel(r"$F_O$")
        ax.set_title(f"({chr(ord('a') + i)}) {name}", fontsize="small")
        ax.legend(fontsize="x-small")
    return fig


def plot_spectra(spectra: dict, *, f_max_hz: float = 10.0, title: str | None = None,
                 ax: Axes | None = None) -> FigureBase:
    """Welch spectra (pipeline.dynamics.orbits.Spectrum) of several series on one log axis; labels are the keys."""
    fig, ax = figure_and_axes(ax, 6.4, 3.6)
    colors = {"recording": EXP_COLOR, "simulation": SIM_COLOR}
    for label, spec in spectra.items():
        keep = (spec.f_hz > 0) & (spec.f_hz <= f_max_hz)
        ax.semilogy(spec.f_hz[keep], spec.psd[keep], lw=0.8, color=colors.get(label), label=label)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel(r"PSD of sin $\phi$ [1/Hz]")
    ax.set_xlim(0, f_max_hz)
    ax.legend(fontsize="small")
    if title:
        ax.set_title(title, fontsize="small")
    return fig


def plot_section_points(sections: dict, *, center_rad: float = 0.0, title: str | None = None,
                        fig: FigureBase | None = None) -> FigureBase:
    """Poincare points (phi wrapped about center_rad, phi_dot) of several runs, and the histograms of phi."""
    fig = figure_for(fig, 10.0, 4.0)
    ax = fig.add_subplot(1, 2, 1)
    hist = fig.add_subplot(1, 2, 2)
    colors = {"recording": EXP_COLOR, "simulation": SIM_COLOR}
    all_phi = [wrap_angle(np.asarray(s.phi), center_rad) for s in sections.values()]
    lo = min((p.min() for p in all_phi if p.size), default=center_rad - np.pi)
    hi = max((p.max() for p in all_phi if p.size), default=center_rad + np.pi)
    bins = np.linspace(lo, hi if hi > lo else lo + 1e-3, 25)
    for (label, s), phi in zip(sections.items(), all_phi):
        ax.plot(phi, s.phi_dot, ".", ms=4, color=colors.get(label), label=f"{label} ({phi.size})")
        hist.hist(phi, bins=bins, histtype="step", color=colors.get(label), label=label, density=True)
    ax.set_xlabel(r"$\phi$ at the section [rad]")
    ax.set_ylabel(r"$\dot\phi$ at the section [rad/s]")
    ax.legend(fontsize="x-small")
    hist.set_xlabel(r"$\phi$ at the section [rad]")
    hist.set_ylabel("density")
    hist.legend(fontsize="x-small")
    if title:
        fig.suptitle(title, fontsize="small")
    return fig
