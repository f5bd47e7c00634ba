"""The screen: a scan of each candidate effect's magnitude, a few least-squares steps from each grid value.

It finds what a signature on the refitted baseline cannot see: an effect that
a baseline parameter has absorbed (docs/diagnose.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from model.effects import effect_by_name
from model.errors import RigError
from model.params import Params
from pipeline.data.runs import Run
from pipeline.diagnosis.fits import clip_values, fit_model
from pipeline.fit.config import FitConfig

__all__ = ["Screen", "screen"]


def _headline_grid(prm, anchors: Sequence[float]) -> list[float]:
    """Values of an effect's headline for the scan, around each anchor, within the bounds.

    The anchors are the signature's suggestions and the catalogue's typical
    magnitude. A refitted baseline hides part of an effect, so a suggestion
    tends to under-state it, and a typical magnitude can lie below what the
    runs can show at all (an inductance shows from tau_e of some 10 ms, its
    typical value is 1 ms): the grid reaches thirty times above an anchor
    (and a third below); for a signed headline both signs are tried.
    """
    vals = []
    for a in anchors:
        if prm.scale == "log":
            a = a if a > prm.lower else prm.default
            vals += [a * f for f in (0.3, 1.0, 3.0, 10.0, 30.0)]
        else:
            a = a if a != 0 else prm.default
            vals += [a * f for f in (0.5, 1.0, 2.0, -1.0)]
    vals = sorted(min(max(v, prm.lower), prm.upper) for v in vals)
    out = []
    for v in vals:  # one point where two anchors' grids come within 20 % of each other
        if not out or abs(v - out[-1]) > 0.2 * max(abs(v), abs(out[-1])):
            out.append(v)
    return out


@dataclass(frozen=True)
class Screen:
    """The scan of one candidate: its best points, as starts, and what they gain on the scan window."""

    effect: str
    starts: tuple[Params, ...]     # the best points of the scan, best first
    f: float                       # F_O of the best point on the scan window
    gain: float                    # 1 - f / (the baseline's F_O on the window, given the same fit)


def screen(runs: Sequence[Run], config: FitConfig, base: Params, effect: str, suggested: Sequence[dict],
           duration_s: float, iterations: int, f_base: float, keep: int = 2,
           workers: int | None = None) -> Screen:
    """Scan of an effect's headline: a few least-squares steps of baseline plus effect from each grid value.

    Where a baseline parameter has absorbed part of an effect (T_S takes the
    mean of a load-dependent slider friction, b1 and I_O an imbalance of the
    crank), the signature regression on the refitted baseline sees little of
    it, and F_O has valleys that a fit from one start does not leave. So from
    each value of a coarse grid of the headline (around the signature's
    suggestions and the catalogue's typical magnitude; the effect's other
    parameters at a suggestion or their typical value) the baseline's and the
    effect's parameters together get ``iterations`` least-squares steps on the
    first ``duration_s`` of each run. (Holding the effect fixed while the
    baseline moves does not work: the baseline has taken up the effect, and
    a few steps do not give it back.) The best points are the starts of the
    candidate's own fit, and the best F_O against ``f_base`` (the baseline's,
    fitted the same way) ranks the candidates next to their signature.
    """
    eff = effect_by_name(effect)
    head = eff.param(eff.headline)
    typical = {p.key: p.default for p in eff.params}
    others = [dict(s) for s in suggested if s] + [typical]
    tried, seen = [], set()
    for rest in others:
        # around this suggestion's own magnitude and the typical one: a suggestion's other parameters
        # belong with its magnitude
        for v in _headline_grid(head, [float(rest.get(head.key, head.default)), head.default]):
            values = clip_values(effect, {**rest, head.key: v})
            key = tuple(round(x, 6) for x in values.values())
            if key in seen:
                continue
            seen.add(key)
            try:
                start = base.with_effect(effect, **values)
            except RigError:
                continue
            f = fit_model(runs, config, start, iterations, effect=effect, workers=workers, duration_s=duration_s)
            if math.isfinite(f.f):
                tried.append((f.f, f.params))
    tried.sort(key=lambda fp: fp[0])
    best = tried[0][0] if tried else math.inf
    gain = 1.0 - best / f_base if f_base > 0 and math.isfinite(best) else 0.0
    return Screen(effect, tuple(p for _, p in tried[:keep]), best, gain)
