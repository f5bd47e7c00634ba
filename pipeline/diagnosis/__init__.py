"""Diagnosis: what the model gets wrong, which effect is missing, and what adding it gains.

The public names are importable from here; each module is loaded only when
one of its names is first used, so ``import pipeline.diagnosis`` stays cheap.
"""
from __future__ import annotations

from model.lazy import lazy_exports

_WHERE = {
    # not diagnose() nor screen() themselves: a package attribute named like a submodule becomes the module
    # once that is imported; use ``from pipeline.diagnosis.diagnose import diagnose``
    "diagnose": ("Diagnosis", "DiagnoseSettings", "Candidate"),
    "report": ("report_json", "write_report", "summary_lines"),
    "motion": ("measured_motion", "SignatureScore", "signature_scores"),
    "fits": ("Fit", "fit_model", "CommandTiming", "command_timing_fit"),
    "noise": ("Remeasured", "remeasure", "noise_objective", "Leftover", "leftover"),
    "screen": ("Screen",),
    "profile": ("MagnitudeProfile", "magnitude_profile"),
    "coverage": ("coverage_notes", "voltage_span_V"),
    "validation": ("HeldOut", "predict", "paired_z", "run_gains", "held_out_objective", "LeaveOneOut",
                   "leave_one_out", "cut_where_parted", "predictable_seconds"),
    "residuals": ("RunResiduals", "NoiseLevel", "run_residuals", "noise_level"),
    "plots": ("plot_residuals", "plot_signatures", "plot_harmonics", "plot_candidates", "plot_models",
              "plot_leftovers", "plot_profiles"),
}

__all__, __getattr__, __dir__ = lazy_exports(__name__, _WHERE)
__all__.sort()
