"""Nonlinear dynamics of the rig: the 0-1 test, steady states, quasi-static sweeps, figures.

- :mod:`~pipeline.dynamics.chaos`: the 0-1 test for chaos on any series;
- :mod:`~pipeline.dynamics.orbits`: Poincare points, spectra, the steady-state classifier;
- :mod:`~pipeline.dynamics.steady`: a steady state at one voltage, simulated or recorded;
- :mod:`~pipeline.dynamics.bifurcation`, :mod:`~pipeline.dynamics.sweepfile`: sweeps of u0,
  two-parameter maps, and their files;
- :mod:`~pipeline.dynamics.compare`: a recording beside its simulation
  (:func:`pipeline.dynamics.compare.compare`);
- :mod:`~pipeline.dynamics.plots`: the figures (each returns a Figure; see the module).

The names below are loaded from their module on first use (PEP 562), so
``import pipeline.dynamics`` is cheap and ``from pipeline.dynamics import
zero_one_test`` loads numpy and scipy only: not numba (the simulator), not
matplotlib, not the fit that :mod:`~pipeline.dynamics.compare` needs.
"""
from __future__ import annotations

from model.lazy import lazy_exports

_WHERE = {
    "chaos": ("ZeroOneResult", "zero_one_test", "k_against_length", "k_against_step", "wrap_angle",
        "phi_on_circle", "subsample"),
    "orbits": ("Sections", "poincare_points", "Spectrum", "power_spectrum", "SpectrumSummary",
        "summarize_spectrum", "SteadyState", "classify_steady_state", "same_attractor"),
    "steady": ("Settled", "settle", "mean_crank_speed", "SteadyOrbit", "steady_orbit", "recording_orbit",
        "write_orbit_json"),
    "bifurcation": ("SweepSettings", "SweepPoint", "Join", "Coexistence", "Sweep", "sweep", "sweep_both",
        "ParameterMap", "parameter_map"),
    "sweepfile": ("write_sweep", "read_sweep", "write_map", "read_map", "write_table_csv"),
    # not compare() itself: ``pipeline.dynamics.compare`` is the module's name
    "compare": ("Comparison", "Side", "save_comparison", "plot_comparison"),
    "plots": ("plot_phase_portrait", "plot_spectrum", "plot_orbit", "plot_pq", "plot_kc",
        "plot_k_vs_length", "plot_k_vs_step", "plot_bifurcation", "plot_parameter_map",
        "plot_orbit_grid", "plot_class_strips"),
}

__all__, __getattr__, __dir__ = lazy_exports(__name__, _WHERE)
