"""The profile of F_O over a named cause's headline magnitude: did its fit reach its own minimum?

A candidate's fit starts from the scan's and the signature's points at several
magnitudes, but F_O has valleys where the baseline's parameters hold part of
an effect, and a fit that stops in one of them reports the wrong magnitude
with a small standard error (seen: air drag stopped at a fifth of the hidden
value, docs/diagnose.md). The profile checks it: the headline held at a few
multiples of the fitted value, every other parameter refitted; if any of
those fits ends lower than the fit itself by more than ``tie_z`` standard
deviations of the noise's F_O (what tells two fits apart everywhere in the
diagnosis), the fit did not reach its minimum: the diagnosis refits the
cause from the lowest point (``best_params``) and reports both.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

from model.effects import effect_by_name
from model.params import Params
from pipeline.data.runs import Run
from pipeline.diagnosis.fits import Fit, clip_values, fit_model
from pipeline.fit.config import FitConfig

__all__ = ["MagnitudeProfile", "magnitude_profile", "PROFILE_FACTORS"]

PROFILE_FACTORS = (0.5, 0.8, 1.25, 2.0)
"""Multiples of the fitted headline at which it is held: a factor of two either way, where a fit stopped in a
side valley would show."""


@dataclass(frozen=True)
class MagnitudeProfile:
    """F_O with an effect's headline held at several values and the other parameters refitted."""

    effect: str
    key: str                        # the headline's key
    unit: str                       # its unit
    magnitudes: tuple[float, ...]   # the values held, SI, ascending, the fit's own among them
    f: tuple[float, ...]            # F_O at each (the fit's own F_O at its own value)
    fit_magnitude: float            # SI
    fit_f: float
    noise_sd: float                 # standard deviation of the noise's F_O
    tie_z: float
    best_params: Params | None = field(default=None, compare=False, repr=False)  # at the lowest point held

    @property
    def deficit(self) -> float:
        """How far the lowest profile point lies below the fit, in noise standard deviations (<= 0: none)."""
        if not self.noise_sd > 0 or not math.isfinite(self.noise_sd):
            return 0.0
        return max(0.0, (self.fit_f - min(self.f)) / self.noise_sd)

    @property
    def at_minimum(self) -> bool:
        """No profile point is lower than the fit by more than ``tie_z`` noise standard deviations."""
        return self.deficit <= self.tie_z

    @property
    def best_magnitude(self) -> float:
        """The held value of the lowest profile point, SI."""
        return self.magnitudes[min(range(len(self.f)), key=self.f.__getitem__)]

    def describe(self) -> str:
        """One sentence for the report's notes."""
        if self.at_minimum:
            return (f"{self.effect}: the fit is at its own minimum over {self.key} (held at "
                    f"{min(PROFILE_FACTORS):g}-{max(PROFILE_FACTORS):g} x {self.fit_magnitude:.3g} {self.unit}, "
                    "the rest refitted, no fit ends lower)")
        return (f"{self.effect}: the fit did not reach its own minimum: with {self.key} held at "
                f"{self.best_magnitude:.3g} {self.unit} the model fits {self.deficit:.1f} noise standard deviations "
                f"better than at the fitted {self.fit_magnitude:.3g} {self.unit}; its magnitude is uncertain "
                "beyond its standard error")


def magnitude_profile(runs: Sequence[Run], config: FitConfig, fit: Fit, effect: str, noise_sd: float,
                      iterations: int, tie_z: float, workers: int | None = None) -> MagnitudeProfile:
    """Hold ``effect``'s headline in ``fit`` at each of PROFILE_FACTORS times its value and refit the rest.

    ``config``: the model's fit without the effect (its other parameters
    are added, not the headline); ``iterations``: residual evaluations of
    each refit (they start from the fit, the headline moved); ``noise_sd``:
    the standard deviation of the noise's F_O.
    """
    eff = effect_by_name(effect)
    head = eff.param(eff.headline)
    values = dict(fit.params.effects[effect])
    m = float(values[head.key])
    cfg = config.with_effect(effect, keys=[p.key for p in eff.params if p.key != head.key])
    points, params = {m: fit.f}, {}
    for factor in PROFILE_FACTORS:
        held = clip_values(effect, {**values, head.key: m * factor})
        v = float(held[head.key])
        if v in points:
            continue
        start = fit.params.with_effect(effect, **{**values, head.key: v})
        held_fit = fit_model(runs, cfg, start, iterations, workers=workers)
        points[v], params[v] = held_fit.f, held_fit.params
    order = sorted(points)
    lowest = min(order, key=points.__getitem__)
    return MagnitudeProfile(effect, head.key, head.unit, tuple(order), tuple(points[v] for v in order), m, fit.f,
                            float(noise_sd), float(tie_z), params.get(lowest))
