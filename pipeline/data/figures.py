"""Figures: the pipeline's one way to make a matplotlib Figure and to write it as PNG.

The convention of every plot function in ``pipeline`` (``dynamics.plots``,
``fit.plots``, ``diagnosis.plots``): it draws and RETURNS the Figure, and
writes nothing. A function of one panel takes ``ax=`` (draws there, e.g. into
``plt.subplots()``; without it, a Figure of its own); a function that lays out
its own panels or a figure-wide legend or title takes ``fig=`` (an empty
Figure or SubFigure to draw into). Writing is a separate step::

    fig = plot_orbit(...)                        # a notebook shows it inline
    save_figure(fig, "orbit.png", force=False)   # the CLI writes it

A Figure of its own is built with the object API (``Figure`` on an Agg
canvas, no pyplot): no global state, so threads may draw at once and the
caller's backend is left alone.

It lives in ``pipeline.data``, the bottom of ``pipeline``, so that
``dynamics``, ``fit`` and ``diagnosis`` plots (and ``rig``) share it without
importing one another's plot modules.
"""
from __future__ import annotations

from pathlib import Path

from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure, FigureBase

from model.files import atomic_path, refuse_existing

__all__ = ["DPI", "new_figure", "figure_and_axes", "figure_for", "save_figure", "save_figures"]

DPI = 120


def new_figure(width_in: float = 6.4, height_in: float = 4.8) -> Figure:
    """An empty Figure of ``width_in`` x ``height_in`` inches at :data:`DPI`, constrained layout, Agg canvas."""
    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_and_axes(ax: Axes | None, width_in: float = 6.4, height_in: float = 4.8) -> tuple[FigureBase, Axes]:
    """``ax`` and its figure, or a new Figure (:func:`new_figure`) with one Axes."""
    if ax is None:
        fig = new_figure(width_in, height_in)
        return fig, fig.add_subplot()
    return ax.figure, ax


def figure_for(fig: FigureBase | None, width_in: float, height_in: float) -> FigureBase:
    """``fig`` (a Figure or SubFigure to draw into), or a new one of the given size (inches)."""
    return new_figure(width_in, height_in) if fig is None else fig


def save_figure(fig: FigureBase, path, force: bool = False) -> Path:
    """Write ``fig`` as PNG at ``path`` atomically (:func:`model.files.atomic_path`); returns the path.

    Refuses an existing file unless ``force`` and a missing directory. A
    SubFigure writes the whole figure it belongs to.
    """
    root = fig.figure     # a Figure is its own .figure; a SubFigure's is the figure holding it
    with atomic_path(path, force, mkdir=False) as tmp:
        root.savefig(tmp, format="png")
    return Path(path)


def save_figures(figures: dict[str, FigureBase], directory, force: bool = False) -> list[Path]:
    """Write each figure as ``directory / name`` (names are file names); returns the paths.

    Every target is checked before the first is written, so a refusal leaves
    no partial set.
    """
    d = Path(directory)
    paths = [refuse_existing(d / name, force) for name in figures]
    return [save_figure(fig, p, force) for fig, p in zip(figures.values(), paths)]
