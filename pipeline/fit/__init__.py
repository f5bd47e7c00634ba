"""Fit: the parameter space, F_O of Eq. 8 over runs, the optimisers, and the identification of Sect. 3.

The public names are importable from here; each module is loaded only when
one of its names is first used, so ``import pipeline.fit`` stays cheap (no
numba or integrator loaded until needed).
"""
from __future__ import annotations

from model.lazy import lazy_exports

_WHERE = {
    "config": ("FitConfig", "FittedParam", "Stage", "PAPER_HELD", "load_fit_config", "paper_fit_config",
               "fit_config_from_mapping"),
    "space": ("EFFECT_PREFIX", "split_name", "param_unit", "param_value", "with_values", "ParamSpec", "to_scaled",
              "from_scaled", "scaled_bounds", "ParameterSpace"),
    "objective": ("Objective", "EvalStats", "ObjectiveValue", "objective_of_series", "run_integral", "combine",
                  "trapezoid_weights", "point_residuals"),
    "least_squares": ("trust_region", "forward_jacobian", "LeastSquares", "residual_covariance", "standard_errors",
                      "integrated_autocorrelation"),
    # not bootstrap_restart() nor identify() themselves: a package attribute named like a submodule becomes the
    # module once that is imported; use ``from pipeline.fit.identify import identify``
    "bootstrap_restart": ("RestartSettings", "RestartResult", "Progress"),
    "identify": ("IdentifyResult", "StageResult", "FitProgress", "Sensitivity", "sensitivity", "Polish",
                 "polish", "checkpoint_paths", "result_summary", "result_header", "fit_series", "write_report"),
    "plots": ("plot_fit", "plot_restart_history", "plot_spectra", "plot_section_points"),
}

__all__, __getattr__, __dir__ = lazy_exports(__name__, _WHERE)
__all__.sort()
