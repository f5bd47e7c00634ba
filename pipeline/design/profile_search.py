"""The search over profile families: a few starts each, then a bounded Nelder-Mead on the unit cube.

The criterion is a noisy, non-smooth function of the profile (a run's angle
grid changes length with it; chaos can set in), so the search is
derivative-free: scipy's Nelder-Mead with bounds, from the family's starts,
``budget`` evaluations per family. Every evaluation is kept, so the
report can say what was tried and what it cost.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from model.voltage import VoltageProfile
from pipeline.design.families import Family, Limits

__all__ = ["Tried", "SearchResult", "search"]

FAILED = -1e9   # the score of a profile whose prediction fails (a stalled crank, a failed simulation)


@dataclass(frozen=True)
class Tried:
    """One profile evaluated: its family, its point in the unit cube, its score (larger is better)."""

    family: str
    z: tuple[float, ...]
    score: float


@dataclass(frozen=True)
class SearchResult:
    """The best profile found, and everything tried on the way."""

    family: Family
    z: tuple[float, ...]
    score: float
    profile: VoltageProfile
    tried: tuple[Tried, ...]
    seconds: float

    def best_of(self, name: str) -> Tried | None:
        """The best profile tried in family ``name``."""
        own = [t for t in self.tried if t.family == name]
        return max(own, key=lambda t: t.score) if own else None


def search(score: Callable[[VoltageProfile], float], families: Sequence[Family], limits: Limits,
           budget: int = 20, progress: Callable[[str], None] | None = None) -> SearchResult:
    """Maximise ``score(profile)`` over each family (at most ``budget`` evaluations per family)."""
    from scipy.optimize import minimize

    t0 = time.perf_counter()
    tried: list[Tried] = []
    best: tuple[float, Family, tuple[float, ...]] | None = None
    for fam in families:
        cache: dict[tuple[float, ...], float] = {}

        def f(z, fam=fam, cache=cache):
            key = tuple(round(float(v), 4) for v in np.clip(z, 0.0, 1.0))
            if key not in cache:
                if len(cache) >= budget:
                    return -FAILED  # over budget: Nelder-Mead stops on maxfev anyway
                value = score(fam.build(np.array(key), limits))
                cache[key] = value if math.isfinite(value) else FAILED
                tried.append(Tried(fam.name, key, cache[key]))
            return -cache[key]

        starts = sorted(fam.starts, key=lambda z: f(np.array(z)))
        z0 = np.array(starts[0])
        left = budget - len(cache)
        if left > fam.dim + 1:
            minimize(f, z0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * fam.dim,
                     options=dict(maxfev=left, xatol=0.01, fatol=1e-3, initial_simplex=_simplex(z0)))
        z_best = max(cache, key=cache.get)
        if progress is not None:
            progress(f"{fam.name}: best {cache[z_best]:.4g} after {len(cache)} profiles "
                     f"({fam.describe(np.array(z_best), limits)})")
        if best is None or cache[z_best] > best[0]:
            best = (cache[z_best], fam, z_best)
    value, fam, z = best
    return SearchResult(fam, z, value, fam.build(np.array(z), limits), tuple(tried), time.perf_counter() - t0)


def _simplex(z0: np.ndarray, size: float = 0.25) -> np.ndarray:
    """A simplex of edge ``size`` at z0, pointing inward from the bounds."""
    pts = [z0]
    for k in range(z0.size):
        p = z0.copy()
        p[k] = p[k] + size if p[k] + size <= 1.0 else p[k] - size
        pts.append(p)
    return np.array(pts)
