"""Figures of the nonlinear-dynamics analysis: phase portraits, spectra, the 0-1 test, sweeps, maps.

Every function draws and returns a matplotlib Figure and writes nothing
(:mod:`pipeline.data.figures`): one-panel figures take ``ax=`` (draw into it;
the Figure returned is the one it belongs to), figures of several panels or a
figure-wide legend take ``fig=`` (an empty Figure or SubFigure). Without
either, a Figure of its own (object API, Agg canvas, no pyplot). Write it
with :func:`pipeline.data.figures.save_figure`::

    fig = plot_orbit(orbit.phi_rad, orbit.phi_dot_rad_s, orbit.sections, orbit.spectrum)
    save_figure(fig, "orbit.png", force=False)
"""
from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import FigureBase

from model.errors import RigError
from pipeline.data.figures import figure_and_axes, figure_for
from pipeline.dynamics.chaos import ZeroOneResult, wrap_angle

__all__ = ["plot_phase_portrait", "plot_spectrum", "plot_orbit", "plot_pq", "plot_kc", "plot_k_vs_length",
           "plot_k_vs_step", "plot_bifurcation", "plot_parameter_map", "plot_orbit_grid", "plot_class_strips"]


def _break_at_wraps(phi):
    """Indices where a wrapped angle jumps by more than pi (a line there would cross the plot)."""
    return np.flatnonzero(np.abs(np.diff(phi)) > np.pi) + 1


def _draw_portrait(ax, phi_rad, phi_dot_rad_s, sections, wrap):
    phi = np.asarray(phi_rad, dtype=float)
    phid = np.asarray(phi_dot_rad_s, dtype=float)
    if phi.shape != phid.shape or phi.ndim != 1:
        raise RigError(f"phi {phi.shape} and phi_dot {phid.shape} must be 1-D of one length",
                       field="phi, phi_dot")
    if wrap:
        phi = wrap_angle(phi)
        cut = _break_at_wraps(phi)
        phi = np.insert(phi, cut, np.nan)
        phid = np.insert(phid, cut, np.nan)
    ax.plot(phi, phid, lw=0.4, color="0.3", label="trajectory")
    if sections is not None:
        sp = np.asarray(sections.phi, dtype=float)
        ax.plot(wrap_angle(sp) if wrap else sp, np.asarray(sections.phi_dot, dtype=float),
                ".", ms=3, color="tab:red", label=f"Poincare points ({np.size(sp)})")
        ax.legend(loc="upper right", fontsize="small")
    ax.set_xlabel(r"$\phi$ [rad]" + (" (wrapped)" if wrap else ""))
    ax.set_ylabel(r"$\dot\phi$ [rad/s]")
    if wrap:
        ax.set_xlim(-np.pi, np.pi)


def _draw_spectrum(ax, spectrum, f_max_hz, peaks_hz):
    f, p = np.asarray(spectrum.f_hz), np.asarray(spectrum.psd)
    keep = f > 0
    ax.semilogy(f[keep], p[keep], lw=0.7)
    if peaks_hz is not None and np.size(peaks_hz):
        for fp in np.atleast_1d(peaks_hz):
            ax.axvline(fp, color="tab:red", lw=0.5, ls=":")
    f_hi = f_max_hz if f_max_hz else f[-1]
    ax.set_xlim(0, f_hi)
    shown = p[keep & (f <= f_hi)]
    if shown.size and shown.max() > 0:
        # twelve decades below the top: the range a spectrum of phi shows (Fig. 5)
        top = shown.max()
        ax.set_ylim(max(shown[shown > 0].min(), top * 1e-12) / 3, top * 3)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("PSD [unit$^2$/Hz]")


def plot_phase_portrait(phi_rad, phi_dot_rad_s, *, sections=None, wrap: bool = True,
                        title: str | None = None, ax: Axes | None = None) -> FigureBase:
    """Phase portrait (phi, phi_dot) with the Poincare points on top (paper Fig. 4).

    sections: anything with arrays ``phi`` and ``phi_dot`` (e.g.
    :class:`pipeline.dynamics.orbits.Sections`), drawn as red dots.  wrap: draw phi on
    the circle, (-pi, pi] rad, which a turning-over pendulum needs.
    """
    fig, ax = figure_and_axes(ax)
    _draw_portrait(ax, phi_rad, phi_dot_rad_s, sections, wrap)
    if title:
        ax.set_title(title)
    return fig


def plot_spectrum(spectrum, *, f_max_hz: float | None = None, peaks_hz=None,
                  title: str | None = None, ax: Axes | None = None) -> FigureBase:
    """Welch power spectral density on a log scale (paper Fig. 5).

    spectrum: :class:`pipeline.dynamics.orbits.Spectrum`; peaks_hz: frequencies to mark.
    """
    fig, ax = figure_and_axes(ax, 6.4, 3.6)
    _draw_spectrum(ax, spectrum, f_max_hz, peaks_hz)
    ax.set_title(title or f"Welch, {spectrum.nperseg} samples/segment, "
                          f"resolution {spectrum.rate_hz / spectrum.nperseg:.3g} Hz")
    return fig


def plot_orbit(phi_rad, phi_dot_rad_s, sections, spectrum, *, f_max_hz: float = 10.0,
               title: str | None = None, fig: FigureBase | None = None) -> FigureBase:
    """Fig. 4 and 5 of the paper side by side for one steady state.

    Left: the phase portrait (phi on the circle, phi_dot) with the Poincare
    points; right: the Welch spectrum of phi up to ``f_max_hz`` Hz.
    """
    fig = figure_for(fig, 11.0, 4.2)
    left, right = fig.subplots(1, 2, width_ratios=[1, 1.2])
    _draw_portrait(left, phi_rad, phi_dot_rad_s, sections, True)
    left.set_title("phase portrait and Poincare points (Fig. 4)", fontsize="medium")
    if spectrum is not None:
        _draw_spectrum(right, spectrum, f_max_hz, None)
        right.set_ylabel(r"PSD of $\phi$ [rad$^2$/Hz]")
        right.set_title(f"power spectrum of phi (Fig. 5), resolution "
                        f"{spectrum.rate_hz / spectrum.nperseg:.2g} Hz", fontsize="medium")
    else:
        right.set_axis_off()
    if title:
        fig.suptitle(title)
    return fig


def plot_pq(result: ZeroOneResult, *, title: str | None = None, ax: Axes | None = None) -> FigureBase:
    """The translation variables (p_c, q_c) of a 0-1 test for its ``c_pq`` (paper Fig. 6)."""
    fig, ax = figure_and_axes(ax, 4.8, 4.8)
    ax.plot(result.p, result.q, lw=0.4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(r"$p_c$")
    ax.set_ylabel(r"$q_c$")
    K = "nan" if not np.isfinite(result.K) else f"{result.K:.2f}"
    ax.set_title(title or f"c = {result.c_pq:.3g} rad, N = {result.n_samples}, K = {K}")
    return fig


def plot_kc(results: dict[str, ZeroOneResult], *, title: str | None = None,
            ax: Axes | None = None) -> FigureBase:
    """K_c against c for one or more series (paper Fig. 8b); labels are the dict keys."""
    fig, ax = figure_and_axes(ax, 6.4, 3.6)
    for label, r in results.items():
        K = "nan" if not np.isfinite(r.K) else f"{r.K:.2f}"
        ax.plot(r.c, r.K_c, ".-", lw=0.5, ms=3, label=f"{label} (K = {K})")
    ax.set_xlabel("c [rad]")
    ax.set_ylabel(r"$K_c$")
    ax.set_ylim(-0.2, 1.2)
    ax.legend(fontsize="small")
    if title:
        ax.set_title(title)
    return fig


def _k_curves(ax, x, curves, xlabel, logx, title, flagged=None):
    fig, ax = figure_and_axes(ax, 6.4, 3.6)
    for label, k in curves.items():
        line, = ax.plot(x, k, "o-", ms=3, lw=0.8, label=label)
        if flagged is not None and label in flagged:
            f = np.asarray(flagged[label], bool)
            ax.plot(np.asarray(x)[f], np.asarray(k)[f], "o", ms=8, mfc="none",
                    color=line.get_color())
    if flagged is not None:
        ax.plot([], [], "o", ms=8, mfc="none", color="0.3", label="warned: oversampled")
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("K")
    ax.set_ylim(-0.2, 1.2)
    ax.axhline(0, color="0.7", lw=0.5)
    ax.axhline(1, color="0.7", lw=0.5)
    ax.legend(fontsize="small")
    if title:
        ax.set_title(title)
    return fig


def plot_k_vs_length(lengths, curves: dict[str, np.ndarray], *, title: str | None = None,
                     ax: Axes | None = None) -> FigureBase:
    """K against the length N of the series (paper Fig. 8a); one curve per dict entry."""
    return _k_curves(ax, np.asarray(lengths), curves, "series length N [samples]", True, title)


def plot_k_vs_step(steps_s, curves: dict[str, np.ndarray], *, flagged=None,
                   xlabel: str = "sampling step [s]", title: str | None = None,
                   ax: Axes | None = None) -> FigureBase:
    """K against the time-subsampling step; one curve per dict entry.

    flagged: optional dict (same keys) of boolean arrays, True where the 0-1
    test warned of oversampling; those points get a ring.
    """
    return _k_curves(ax, np.asarray(steps_s), curves, xlabel, True, title, flagged)


def plot_bifurcation(sweeps, *, title: str | None = None, fig: FigureBase | None = None) -> FigureBase:
    """Bifurcation diagram like the paper's Fig. 7, one panel per sweep.

    sweeps: objects with ``u0_V``, ``K`` (one per voltage), ``section_u0_V``,
    ``section_phi_rad`` (one per section point), ``direction``, ``label`` and
    ``coexisting`` (items with ``u0_V``), e.g. :class:`pipeline.dynamics.bifurcation.Sweep`.
    Black: the section points of phi on the circle against u0; red, on the
    right axis: K of the 0-1 test; grey triangles: K undefined (period 1, the
    section series is constant); ticks on top: a second attractor found at that
    voltage (orange: confirmed, grey: not).
    """
    sweeps = list(sweeps)
    if not sweeps:
        raise RigError("no sweep to draw", field="sweeps")
    fig = figure_for(fig, 9.0, 3.4 * len(sweeps))
    axes = np.atleast_1d(fig.subplots(len(sweeps), 1, sharex=True, squeeze=False)[:, 0])
    legend = {}
    for ax, sw in zip(axes, sweeps):
        u, K = np.asarray(sw.u0_V, float), np.asarray(sw.K, float)
        ax.plot(np.asarray(sw.section_u0_V), wrap_angle(np.asarray(sw.section_phi_rad)), ",",
                color="k", alpha=0.6, rasterized=True)
        ax.set_ylim(-np.pi, np.pi)
        ax.set_ylabel(r"$\phi$ at the section [rad]")
        ka = ax.twinx()
        ka.plot(u, K, ".", ms=2.5, color="tab:red", label="K")
        undefined = ~np.isfinite(K)
        if undefined.any():
            ka.plot(u[undefined], np.zeros(undefined.sum()), "^", ms=2.5, color="0.6",
                    label="K undefined (period 1)")
        records = list(getattr(sw, "coexisting", []))
        for confirmed, colour, text in ((True, "tab:orange", "a second attractor (confirmed)"),
                                        (False, "0.6", "a second attractor (not confirmed)")):
            at = [c.u0_V for c in records if bool(getattr(c, "confirmed", True)) == confirmed]
            if at:
                ka.plot(at, np.full(len(at), 1.12), "|", ms=6, color=colour, label=text)
        ka.set_ylim(-0.15, 1.2)
        ka.set_ylabel("K", color="tab:red")
        handles, labels = ka.get_legend_handles_labels()
        for h, lab in zip(handles, labels):
            legend.setdefault(lab, h)
        name = getattr(sw, "label", "") or getattr(sw, "direction", "")
        arrow = {"up": "u0 increasing", "down": "u0 decreasing"}.get(getattr(sw, "direction", ""), "")
        ax.set_title(", ".join(x for x in (name if name not in ("up", "down") else "", arrow) if x),
                     fontsize="medium")
    axes[-1].set_xlabel(r"$u_0$ [V]")
    fig.legend(list(legend.values()), list(legend), loc="outside lower center", ncols=4,
               fontsize="small", markerscale=2)
    if title:
        fig.suptitle(title)
    return fig


_CLASS_COLOURS = {"period 1": "#c6dbef", "period >= 2": "#2171b5", "quasi-periodic": "#74c476",
                  "chaotic": "#cb181d"}


def plot_parameter_map(pmap, *, title: str | None = None, fig: FigureBase | None = None) -> FigureBase:
    """A two-parameter map: the class (left) and K (right) over u0 and a second parameter.

    pmap: an object with ``name``, ``unit``, ``values``, ``u0_V``, ``kinds``
    (rows of class names), ``periods`` and ``K`` (arrays, one row per value),
    e.g. :class:`pipeline.dynamics.bifurcation.ParameterMap`.
    """
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    u = np.asarray(pmap.u0_V, float)
    v = np.asarray(pmap.values, float)
    names = list(_CLASS_COLOURS)
    code = np.empty((v.size, u.size))
    for i, (row, per) in enumerate(zip(pmap.kinds, np.asarray(pmap.periods))):
        for j, (k, p) in enumerate(zip(row, per)):
            code[i, j] = names.index(k if k != "periodic" else ("period 1" if p == 1 else "period >= 2"))
    fig = figure_for(fig, 11.0, 4.2)
    left, right = fig.subplots(1, 2)

    def edges(x):
        """Cell edges around sorted centres (a lone centre gets a cell of +-5 %)."""
        if x.size == 1:
            h = 0.05 * abs(x[0]) or 0.5
            return np.array([x[0] - h, x[0] + h])
        mid = (x[1:] + x[:-1]) / 2
        return np.concatenate(([2 * x[0] - mid[0]], mid, [2 * x[-1] - mid[-1]]))

    ue, ve = edges(np.sort(u)), edges(np.sort(v))
    ou, ov = np.argsort(u), np.argsort(v)
    left.pcolormesh(ue, ve, code[ov][:, ou], cmap=ListedColormap(list(_CLASS_COLOURS.values())),
                    vmin=-0.5, vmax=len(names) - 0.5)
    left.legend(handles=[Patch(color=c, label=n) for n, c in _CLASS_COLOURS.items()],
                fontsize="x-small", loc="upper right")
    K = np.asarray(pmap.K, float)[ov][:, ou]
    mesh = right.pcolormesh(ue, ve, np.ma.masked_invalid(K), cmap="viridis", vmin=0, vmax=1)
    right.set_facecolor("0.85")
    fig.colorbar(mesh, ax=right, label="K (grey: undefined, period 1)")
    for ax, t in ((left, "class"), (right, "K of the 0-1 test")):
        ax.set_xlabel(r"$u_0$ [V]")
        ax.set_ylabel(f"{pmap.name} [{pmap.unit}]")
        ax.set_title(t, fontsize="medium")
    if title:
        fig.suptitle(title)
    return fig


def plot_orbit_grid(orbits, *, what: str = "portrait", titles=None, ncols: int = 3,
                    f_max_hz: float = 10.0, title: str | None = None,
                    fig: FigureBase | None = None) -> FigureBase:
    """Several steady states in one figure: phase portraits (paper Fig. 4) or spectra (Fig. 5).

    orbits: objects with ``phi_rad``, ``phi_dot_rad_s``, ``sections`` and
    ``spectrum`` (e.g. :class:`pipeline.dynamics.steady.SteadyOrbit`); titles: one per orbit.
    """
    orbits = list(orbits)
    if what not in ("portrait", "spectrum"):
        raise RigError(f"must be 'portrait' or 'spectrum', got {what!r}", field="what")
    if not orbits:
        raise RigError("no orbit to draw", field="orbits")
    nrows = -(-len(orbits) // ncols)
    fig = figure_for(fig, 4.0 * ncols, 3.2 * nrows)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
    for i, (ax, o) in enumerate(zip(axes, orbits)):
        if what == "portrait":
            _draw_portrait(ax, o.phi_rad, o.phi_dot_rad_s, o.sections, True)
            leg = ax.get_legend()
            if leg is not None:
                leg.remove()
        else:
            _draw_spectrum(ax, o.spectrum, f_max_hz, None)
            ax.set_ylabel(r"PSD of $\phi$ [rad$^2$/Hz]")
        if titles is not None:
            ax.set_title(titles[i], fontsize="small")
    for ax in axes[len(orbits):]:
        ax.set_axis_off()
    if title:
        fig.suptitle(title)
    return fig


_STRIP_COLOURS = {"periodic": "#2171b5", "quasi-periodic": "#74c476", "chaotic": "#cb181d",
                  "regular": "#9ecae1"}


def plot_class_strips(sweeps, *, reference=None, reference_label: str = "paper",
                      title: str | None = None, fig: FigureBase | None = None) -> FigureBase:
    """The class at each voltage as a coloured strip, one per sweep, over reference intervals.

    sweeps: objects with ``u0_V``, ``kinds`` and ``label`` or ``direction``.
    reference: optional list of (low_V, high_V, class) with class one of
    periodic, quasi-periodic, chaotic or regular (periodic or quasi-periodic),
    drawn as bars above the strips.
    """
    from matplotlib.patches import Patch

    sweeps = list(sweeps)
    rows = (1 if reference else 0) + len(sweeps)
    fig = figure_for(fig, 11.0, 0.9 + 0.75 * rows)
    ax = fig.add_subplot()
    y = rows - 1
    if reference:
        for lo, hi, kind in reference:
            # regular and quasi-periodic intervals overlap: quasi-periodic drawn on top, thinner
            h = 0.35 if kind == "quasi-periodic" else 0.7
            ax.add_patch(_rect(lo, y + 0.35 - h / 2, hi - lo, h, _STRIP_COLOURS[kind]))
        y -= 1
    labels = [reference_label] if reference else []
    for sw in sweeps:
        u = np.asarray(sw.u0_V, float)
        order = np.argsort(u)
        u = u[order]
        step = np.median(np.diff(u)) if u.size > 1 else 0.01
        for x, i in zip(u, order):
            ax.add_patch(_rect(x - step / 2, y, step, 0.7, _STRIP_COLOURS[sw.kinds[i]]))
        labels.append(getattr(sw, "label", "") or getattr(sw, "direction", ""))
        y -= 1
    ax.set_yticks(np.arange(rows) + 0.35, labels[::-1])
    ax.set_ylim(-0.3, rows)
    lo = min(np.min(s.u0_V) for s in sweeps)
    hi = max(np.max(s.u0_V) for s in sweeps)
    ax.set_xlim(lo - 0.02, hi + 0.02)
    ax.set_xlabel(r"$u_0$ [V]")
    fig.legend(handles=[Patch(color=c, label=n) for n, c in _STRIP_COLOURS.items()],
               fontsize="x-small", ncols=4, loc="outside lower center")
    if title:
        ax.set_title(title, fontsize="medium")
    return fig


def _rect(x, y, w, h, colour):
    from matplotlib.patches import Rectangle

    return Rectangle((x, y), w, h, color=colour, lw=0)
