"""Experiment design: the next run that tells competing explanations apart, or pins a parameter.

Modules, in the order a design goes through them:

- ``families``: profiles a person can run and read (steps, two levels, ramps,
  level sequences, a sinusoidal modulation) within the rig's limits;
- ``prediction``: what a model predicts the rig records under a profile, noise included;
- ``criteria``: the separation of two models after the rival's refit, and the
  standard errors a run leaves;
- ``profile_search``: Nelder-Mead over each family;
- ``design``: the two goals, and the profile TOML and JSON they write;
- ``plots``: the competing predictions, or the standard errors before and after.
"""
from __future__ import annotations

from model.lazy import lazy_exports

_WHERE = {
    "families": ("Limits", "Family", "FAMILIES", "family_by_name", "slew_limited"),
    "prediction": ("NoiseModel", "noise_model", "Prediction", "predict", "PAPER_START"),
    "criteria": ("Model", "OldInformation", "old_information", "Separation", "separation", "Precision",
                 "precision"),
    "profile_search": ("search", "SearchResult", "Tried"),
    "design": ("Design", "design_discrimination", "design_long_enough", "design_precision", "reference_profile", "design_json",
               "profile_toml", "competitors_from_report", "undetermined", "pooled_need", "decisive_z"),
    "plots": ("plot_design",),
}

__all__, __getattr__, __dir__ = lazy_exports(__name__, _WHERE)
__all__.sort()
