"""Full-scale checks against the paper's Sect. 4 (run with -m slow; several minutes).

Expected values are the paper's: the verdicts of Fig. 4 (Sect. 4.1) and the
intervals of Fig. 7 (Sect. 4.2). docs/reproduction.md gives the numbers.
"""
from __future__ import annotations

import numpy as np
import pytest

from model.params import paper_params
from pipeline.dynamics.bifurcation import SweepSettings, sweep, sweep_both
from pipeline.dynamics.orbits import classify_steady_state, same_attractor
from pipeline.dynamics.steady import settle, steady_orbit

pytestmark = pytest.mark.slow
P = paper_params()
GRID_V = 0.01

# Sect. 4.1: u0 in V -> (class, period) of Fig. 4, from the paper's initial state
FIG4 = {-11.75: ("periodic", 5), -11.55: ("periodic", 1), -11.25: ("quasi-periodic", None),
        -10.5: ("periodic", 3), -10.2: ("quasi-periodic", None), -9.75: ("periodic", 11),
        -9.5: ("periodic", 4), -9.0: ("chaotic", None), -8.25: ("periodic", 1)}
# Sect. 4.2: the intervals of Fig. 7, V
REGULAR = [(-12.0, -9.85), (-9.5, -9.14), (-8.37, -8.0)]
CHAOTIC = [(-9.86, -9.51), (-9.13, -8.38)]
QUASI = [(-11.50, -11.05), (-10.55, -10.05)]


@pytest.mark.parametrize("u0", list(FIG4))
def test_fig4_from_the_paper_initial_state(u0):
    """Every case of Fig. 4 after 10,000 s from rest (-11.55 V needs that long to settle)."""
    o = steady_orbit(P, u0, transient_s=10000.0, revolutions=1000, sample_s=0.0)
    assert (o.kind, o.period) == FIG4[u0], o.state.reason
    if o.kind == "chaotic":
        assert o.K > 0.9
    elif o.period != 1:
        assert abs(o.K) < 0.1


@pytest.fixture(scope="module")
def sweeps():
    return sweep_both(P, SweepSettings(-12.0, -8.0, GRID_V))


def inside(sw, a, b):
    return [p for p in sw.points if a < p.u0_V < b]


def test_fig7_no_chaos_in_the_regular_intervals(sweeps):
    for sw in sweeps:
        for a, b in REGULAR:
            chaotic = [p.u0_V for p in inside(sw, a, b) if p.kind == "chaotic"]
            assert chaotic == [], (sw.direction, a, b)


@pytest.mark.parametrize("interval", CHAOTIC)
def test_fig7_chaotic_intervals(sweeps, interval):
    """Chaos fills each interval to within 0.02 V of its ends (periodic windows inside
    are allowed: 'In those regions, there are also some periodic solutions')."""
    a, b = interval
    for sw in sweeps:
        chaotic = [p for p in sw.points if p.kind == "chaotic" and a - 0.02 < p.u0_V < b + 0.02]
        u = [p.u0_V for p in chaotic]
        assert min(u) <= a + GRID_V + 0.02 and max(u) >= b - GRID_V - 0.02, (sw.direction, u)
        assert len(chaotic) > 0.5 * len(inside(sw, a, b))
        assert np.median([p.K for p in chaotic]) > 0.9


def test_fig7_quasi_periodic_intervals(sweeps):
    """The first interval in both directions; the second in the down sweep. Up, the period-3
    orbit persists into the second interval (hysteresis, docs/reproduction.md), and what
    the up sweep finds there is still regular."""
    up, down = sweeps
    for sw in sweeps:
        a, b = QUASI[0]
        pts = inside(sw, a, b)
        assert sum(p.kind == "quasi-periodic" for p in pts) >= 0.9 * len(pts), sw.direction
    a, b = QUASI[1]
    pts = inside(down, a, b)
    assert sum(p.kind == "quasi-periodic" for p in pts) >= 0.9 * len(pts)
    assert all(p.kind != "chaotic" for p in inside(up, a, b))
    # where the two directions differ there, the up sweep is periodic: two attractors coexist
    d = {p.u0_V: p for p in down.points}
    differ = [p for p in inside(up, a, b) if p.kind != d[p.u0_V].kind]
    assert all(p.kind == "periodic" for p in differ)


def test_full_sweep_in_parallel_matches_the_sequential_one(sweeps):
    """Outside the chaotic intervals (where a chaotic transient can end on either of two
    attractors) class and period agree at every voltage, or, where a slowly settling
    state reads differently (a torus near a 1:3 resonance read as period 3 on one side,
    quasi-periodic with low confidence on the other), both states run 3000 s more
    reach the same attractor."""
    up = sweeps[0]
    seq = sweep(P, SweepSettings(-12.0, -8.0, GRID_V, segment_points=None), workers=1)
    assert np.array_equal(seq.u0_V, up.u0_V)
    in_chaos = lambda u: any(a - 0.02 < u < b + 0.02 for a, b in CHAOTIC)  # noqa: E731
    differ = [(p, q) for p, q in zip(seq.points, up.points)
              if not in_chaos(p.u0_V) and (p.kind, p.period) != (q.kind, q.period)]
    assert len(differ) <= 0.01 * len(up.points)
    for p, q in differ:
        a = settle(P, p.u0_V, p.y_final, transient_s=3000.0)
        b = settle(P, q.u0_V, q.y_final, transient_s=3000.0)
        ok, why = same_attractor(a.sections, b.sections, classify_steady_state(a.sections),
                                 classify_steady_state(b.sections))
        assert ok, (p.u0_V, p.kind, p.period, q.kind, q.period, why)
