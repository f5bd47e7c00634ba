"""Data: recordings (HDF5, CSV), simulations as recordings, the angle-domain signals, runs prepared for the fit.

The public names are importable from here; each module is loaded only when
one of its names is first used, so ``import pipeline.data`` stays cheap (no
HDF5, numba or integrator loaded until needed).
"""
from __future__ import annotations

from model.lazy import lazy_exports

_WHERE = {
    "recording": ("Recording", "RecordingMeta", "InitialConditions", "EncoderResolution", "AcquisitionStats",
                  "RunNotes", "RecordingWriter", "read_recording", "write_recording", "import_csv", "export_csv"),
    "simulation": ("simulate_recording", "recording_from_simulation", "quantise", "reading"),
    "signals": ("AngleSeries", "angle_series", "uniform_grid", "filter_speed", "filter_coefficients"),
    "noise": ("detect_step", "white_noise_sigma", "hf_power"),
    "runs": ("Run", "prepare_run", "load_runs", "profile_from_samples", "parse_profile", "switch_off_time",
             "simulate_on_grids", "on_grid"),
    "figures": ("save_figure", "save_figures", "new_figure"),
    "reports": ("write_json", "report_text", "software", "is_stdout", "STDOUT"),
}

__all__, __getattr__, __dir__ = lazy_exports(__name__, _WHERE)
__all__.sort()
