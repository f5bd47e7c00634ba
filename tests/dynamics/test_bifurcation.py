"""Quasi-static sweeps: the grid, segments that join, any executor, files, figures, maps.

Short runs (transients of 100-200 s, 100-200 revolutions) so that every code
path runs in a few seconds; the full Fig. 7 sweep is in test_reproduction_slow.py.
"""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from model.errors import RigError
from model.integrate import Sections
from model.params import paper_params
from pipeline.dynamics.bifurcation import SweepSettings, parameter_map, sweep, sweep_both
from pipeline.dynamics.orbits import SteadyState, same_attractor
from pipeline.data.figures import save_figure
from pipeline.dynamics.plots import plot_bifurcation, plot_parameter_map
from pipeline.dynamics.steady import settle
from pipeline.dynamics.sweepfile import read_map, read_sweep, write_map, write_sweep, write_table_csv

P = paper_params()
# -10.6 .. -10.3 V: period 3 giving way to tori, with a second attractor near
# -10.4 V that a start from rest finds (so joins disagree and get repaired).
SHORT = dict(transient_s=100.0, start_transient_s=200.0, revolutions=200, confirm_s=200.0)


def settings(**kw):
    base = dict(start_V=-10.6, stop_V=-10.3, step_V=0.05, segment_points=3, overlap_points=2, **SHORT)
    base.update(kw)
    return SweepSettings(**base)


def bitwise_equal(a, b):
    """Two sweeps with the same points, section points and joins, to the last bit."""
    assert len(a.points) == len(b.points)
    for p, q in zip(a.points, b.points):
        assert (p.u0_V, p.kind, p.period, p.reason) == (q.u0_V, q.kind, q.period, q.reason)
        assert np.array_equal(p.K, q.K, equal_nan=True)
        for f in ("t", "phi", "phi_dot", "theta_dot"):
            assert np.array_equal(getattr(p.sections, f), getattr(q.sections, f))
    assert a.joins == b.joins
    assert a.coexisting == b.coexisting


@pytest.fixture(scope="module")
def threaded():
    with ThreadPoolExecutor(2) as ex:
        return sweep(P, settings(), executor=ex)


# ------------------------------------------------------------------ settings

def test_grid_runs_from_start_to_stop_in_either_direction():
    up = SweepSettings(-12.0, -8.0, 0.01).grid()
    assert len(up) == 401 and up[0] == -12.0 and up[-1] == -8.0
    assert up[37] == -11.63                      # rounded: no -11.629999999999999
    down = SweepSettings(-8.0, -12.0, 0.01).grid()
    assert np.array_equal(down, up[::-1])
    assert SweepSettings(-12.0, -8.0, 0.01).direction == "up"
    assert SweepSettings(-8.0, -12.0, 0.01).direction == "down"
    # a step that does not divide the range stops before the end
    assert SweepSettings(0.0, 1.0, 0.3).grid().tolist() == [0.0, 0.3, 0.6, 0.9]


@pytest.mark.parametrize("kw, field", [
    (dict(step_V=0.0), "step_V"), (dict(step_V=-0.1), "step_V"), (dict(transient_s=-1.0), "transient_s"),
    (dict(revolutions=3), "revolutions"), (dict(revolutions=29), "revolutions"), (dict(segment_points=0), "segment_points"),
    (dict(overlap_points=0), "overlap_points"), (dict(start_V=float("nan")), "start_V"),
    (dict(confirm_s=-5.0), "confirm_s")])
def test_bad_settings_name_the_field(kw, field):
    base = dict(start_V=-10.0, stop_V=-9.0, step_V=0.1)
    base.update(kw)
    with pytest.raises(RigError) as e:
        SweepSettings(**base)
    assert e.value.field == field


# ------------------------------------------------------- segments and joins

def test_a_parallel_sweep_matches_the_sequential_one(threaded):
    """Segments with warm-ups (and a repaired join) land on the sequential sweep's branch."""
    seq = sweep(P, settings(segment_points=None))
    assert seq.n_segments == 1 and seq.joins == [] and seq.coexisting == []
    assert threaded.n_segments == 3
    assert np.array_equal(seq.u0_V, threaded.u0_V)
    assert seq.kinds == threaded.kinds
    assert seq.periods == threaded.periods
    for p, q in zip(seq.points, threaded.points):
        if p.kind == "periodic":
            ok, why = same_attractor(p.sections, q.sections, p.state, q.state)
            assert ok, (p.u0_V, why)


def test_the_segments_are_the_ones_planned_and_joins_are_checked(threaded):
    # 7 voltages in segments of 3: [0-2], [3-5] after 2 warm-up steps, [6] after 2
    assert [p.segment for p in threaded.points] == [0, 0, 0, 1, 1, 1, 2]
    assert [j.segment for j in threaded.joins] == [1, 2]
    assert [j.u0_V for j in threaded.joins] == [-10.5, -10.35]     # the last warm-up voltage
    for j in threaded.joins:
        assert j.repaired == (not j.agree)
        assert j.detail


def test_a_disagreeing_join_is_reported_not_hidden(threaded):
    """At -10.35 V the warm-up from rest finds another torus than the sweep: it coexists,
    and the segment was rerun from the previous segment's state."""
    bad = [j for j in threaded.joins if not j.agree]
    assert bad, "the fixture range was chosen for its coexisting attractors"
    assert all(j.repaired for j in bad)
    at = {c.u0_V for c in threaded.coexisting}
    assert {j.u0_V for j in bad} <= at
    assert all(c.confirmed for c in threaded.coexisting if c.u0_V in {j.u0_V for j in bad})


def test_confirm_all_runs_every_disagreement_longer():
    s = sweep(P, settings(confirm_all=True), workers=2)
    assert s.coexisting
    for c in s.coexisting:
        assert "after a further 200 s" in c.detail or "both settled periodic orbits" in c.detail
        assert c.confirmed == ("still after" in c.detail or "both settled" in c.detail)


def test_without_repair_the_other_branch_is_kept_and_still_reported():
    s = sweep(P, settings(repair=False, confirm_s=0.0), workers=1)
    bad = [j for j in s.joins if not j.agree]
    assert bad and not any(j.repaired for j in bad)
    assert not any(c.confirmed for c in s.coexisting)          # confirm_s = 0: not checked


def test_any_executor_gives_the_same_result_to_the_last_bit(threaded):
    inline = sweep(P, settings(), workers=1)
    bitwise_equal(inline, threaded)
    with ProcessPoolExecutor(2) as ex:           # Params travel as plain mappings
        bitwise_equal(sweep(P, settings(), executor=ex), threaded)


def test_the_dask_path_gives_the_same_result(threaded):
    import distributed      # in the test extra, so CI runs this (no silent skip)

    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        bitwise_equal(sweep(P, settings(), executor=client.get_executor()), threaded)


def test_progress_counts_every_voltage_and_ends_at_the_total():
    calls = []
    s = sweep(P, settings(stop_V=-10.45), progress=lambda d, n: calls.append((d, n)))
    done = [d for d, _ in calls]
    assert done == sorted(done) and calls[-1][0] == calls[-1][1]
    assert calls[-1][1] >= len(s.points)


def test_the_sweep_continues_the_state():
    """Each voltage starts where the last one stopped: a two-point sweep equals two settle calls."""
    s = sweep(P, settings(start_V=-10.5, stop_V=-10.45, segment_points=None))
    a = settle(P, -10.5, None, transient_s=SHORT["start_transient_s"], revolutions=200)
    b = settle(P, -10.45, a.y_final, transient_s=SHORT["transient_s"], revolutions=200)
    assert np.array_equal(s.points[0].sections.phi, a.sections.phi)
    assert np.array_equal(s.points[1].sections.phi, b.sections.phi)
    assert s.points[1].y_final == tuple(b.y_final)


def test_sweep_both_runs_up_and_down():
    up, down = sweep_both(P, settings(start_V=-10.5, stop_V=-10.4, segment_points=None), workers=2)
    assert up.direction == "up" and down.direction == "down"
    assert np.array_equal(up.u0_V, down.u0_V[::-1])
    # both ends from rest with the same transient: the same state at the start voltage
    assert np.array_equal(up.points[0].sections.phi,
                          sweep(P, settings(start_V=-10.5, stop_V=-10.5, segment_points=None)).points[0].sections.phi)


# ------------------------------------------------------------ same_attractor

def _sec(phi, phi_dot, theta_dot=-9.0):
    n = len(phi)
    return Sections(t=np.arange(n, dtype=float), k=-np.arange(n), theta=-2 * np.pi * np.arange(n),
                    phi=np.asarray(phi, float), phi_dot=np.asarray(phi_dot, float),
                    theta_dot=np.full(n, theta_dot))


def _state(kind, period=None, noise=1e-9):
    return SteadyState(kind, period, 1.0, "", 0.0, noise)


def test_same_periodic_orbit_whatever_its_phase():
    centres = np.array([[0.3, 2.0], [-1.2, -0.5], [2.9, 1.0]])      # one centre near +pi
    a = np.tile(centres, (50, 1))
    b = np.roll(a, 1, axis=0) + 1e-7                                # another phase, tiny error
    b[:, 0] += 2 * np.pi * (np.arange(150) % 2)                    # turned over: same on the circle
    ok, _ = same_attractor(_sec(*a.T), _sec(*b.T), _state("periodic", 3), _state("periodic", 3))
    assert ok
    c = a.copy()
    c[::3, 0] += 0.05                                               # one centre moved by 0.05 rad
    ok, why = same_attractor(_sec(*a.T), _sec(*c.T), _state("periodic", 3), _state("periodic", 3))
    assert not ok and "apart" in why
    ok, why = same_attractor(_sec(*a.T), _sec(*a.T), _state("periodic", 3), _state("periodic", 6))
    assert not ok and "period 3 against period 6" in why


def test_same_torus_from_two_samples_but_not_a_neighbouring_one():
    rng = np.random.default_rng(1)
    golden = (np.sqrt(5) - 1) / 2

    def circle(n, start, radius):
        ang = 2 * np.pi * (start + golden * np.arange(n))
        return radius * np.cos(ang), 9.0 * radius * np.sin(ang)     # v = phi_dot / 9

    a, b = circle(1000, 0.0, 0.5), circle(1000, rng.uniform(), 0.5)
    q = _state("quasi-periodic")
    assert same_attractor(_sec(*a), _sec(*b), q, q)[0]
    assert not same_attractor(_sec(*a), _sec(*circle(1000, 0.1, 0.45)), q, q)[0]


# -------------------------------------------------------------- files, figures

def test_sweep_file_round_trip_and_csv(threaded, tmp_path):
    h5 = write_sweep(tmp_path / "s.h5", threaded)
    back = read_sweep(h5)
    bitwise_equal(back, threaded)
    assert back.settings == threaded.settings and back.params == threaded.params
    assert [p.y_final for p in back.points] == [p.y_final for p in threaded.points]
    csv = write_table_csv(tmp_path / "s.csv", threaded.table())
    t = pd.read_csv(csv)
    for col in ("u0_V", "theta_dot_mean_rad_s", "class", "period", "K"):
        assert col in t.columns
    assert set(t["class"]) <= {"periodic", "quasi-periodic", "chaotic"}
    assert t["period"].isna().tolist() == [p.period is None for p in threaded.points]
    assert (t["theta_dot_mean_rad_s"] < 0).all()                     # negative u0: turning back
    assert sorted(x.name for x in tmp_path.iterdir()) == ["s.csv", "s.h5"]   # no temp file left


def test_sweep_files_refuse_to_overwrite_and_say_what_is_wrong(threaded, tmp_path):
    path = write_sweep(tmp_path / "s.h5", threaded)
    before = path.read_bytes()
    with pytest.raises(RigError, match="exists"):
        write_sweep(path, threaded)
    with pytest.raises(RigError, match="exists"):
        write_table_csv(path, threaded.table())
    assert path.read_bytes() == before
    with pytest.raises(RigError, match="directory does not exist"):
        write_sweep(tmp_path / "no" / "s.h5", threaded)
    (tmp_path / "x.h5").write_bytes(b"not hdf5")
    with pytest.raises(RigError, match="not an HDF5 file"):
        read_sweep(tmp_path / "x.h5")
    with pytest.raises(RigError, match="no such file"):
        read_sweep(tmp_path / "missing.h5")


def test_bifurcation_figure(threaded, tmp_path):
    up, down = threaded, sweep(P, settings(start_V=-10.3, stop_V=-10.6), workers=2)
    path = save_figure(plot_bifurcation([up, down]), tmp_path / "b.png")
    img = mpimg.imread(path)
    assert img.shape[0] > 600 and img.shape[1] > 900
    with pytest.raises(RigError, match="exists"):
        save_figure(plot_bifurcation([up]), path)


# ------------------------------------------------------------------- maps

def test_a_parameter_map_is_a_set_of_sweeps_on_one_executor(tmp_path):
    s = settings(start_V=-10.6, stop_V=-10.5, segment_points=2, overlap_points=1)
    m = parameter_map(P, "r", [0.05, P.r], s, workers=2)
    assert m.K.shape == (2, 3) and m.periods.shape == (2, 3) and m.unit == "m"
    # the row at the paper's r is the paper's sweep, to the last bit
    bitwise_equal(m.sweeps[1], sweep(P, s, workers=1))
    assert m.sweeps[0].params.r == 0.05
    t = m.table()
    assert list(t.columns[:3]) == ["r", "u0_V", "theta_dot_mean_rad_s"] and len(t) == 6
    back = read_map(write_map(tmp_path / "m.h5", m))
    assert back.name == "r" and np.array_equal(back.values, m.values)
    pd.testing.assert_frame_equal(back.table(), t)
    img = mpimg.imread(save_figure(plot_parameter_map(m), tmp_path / "m.png"))
    assert img.shape[1] > 900
    with pytest.raises(RigError) as e:
        parameter_map(P, "length", [1.0], s)
    assert e.value.field == "length"
    with pytest.raises(RigError) as e:
        parameter_map(P, "r", [-0.01], s)                # Params validation names the field
    assert e.value.field == "r"
