"""The physics of the rig: the paper's model, its parameters, the catalogue of effects, the simulator.

The public names, in one import::

    from model import simulate, Params, paper_params, CATALOGUE, VoltageProfile

The modules, bottom up (each imports only those before it):

    errors      RigError, the one error a user can fix
    files       atomic writes and checked TOML (infrastructure)
    effects     the catalogue: each effect's parameters, force term, columns, story
    params      Params: the paper's symbols with units, validation, TOML
    layout      the packed parameter vector of the compiled code, pack()
    voltage     u(t): steps, ramps, tabulated profiles
    equations   Eq. 7 and its right-hand side
    integrate   the compiled integrator: simulate, simulate_batch
    signatures  residuals and regression columns for the diagnosis

A name is imported from its module on first use (``__getattr__`` below), so
``import model.errors`` stays cheap: numba and scipy load only with the
modules that need them, and nothing is compiled at import.
"""
from __future__ import annotations

from model.lazy import lazy_exports

_EXPORTS: dict[str, tuple[str, ...]] = {
    "model.errors": ("RigError",),
    "model.effects": ("CATALOGUE", "Effect", "EffectParam", "effect_by_name", "measured_state", "physical_state",
                      "rest_angle"),
    "model.params": ("Params", "SYMBOLS", "NAMES", "PAPER_VALUES", "paper_params", "load_params", "save_params",
                     "params_to_toml", "params_from_mapping"),
    "model.layout": ("pack",),
    "model.voltage": ("VoltageProfile", "as_profile", "load_profile"),
    "model.equations": ("derivative", "matrices", "energy"),
    "model.integrate": ("simulate", "simulate_batch", "initial_state", "SimResult", "Sections", "PAPER_Y0",
                        "PAPER_RATE_HZ"),
    "model.signatures": ("Motion", "Signature", "residual", "signature", "all_signatures", "motion_from_result",
                         "generalised_forces"),
}

__all__, __getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
