"""Nelder-Mead with bootstrap restarting on synthetic multi-run problems with known minima."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import least_squares, minimize

import pipeline.fit.bootstrap_restart as br
from model.errors import RigError
from pipeline.fit.bootstrap_restart import RestartSettings, bootstrap_restart, initial_simplex, resample
from pipeline.fit.space import ParamSpec, from_scaled, scaled_bounds, to_scaled

# --- a landscape with a spurious minimum that only two of the three runs share ---
#
# F(x, m) = sum_i m_i g_i(x) / sum_i m_i, g_i = q |x|^2 - a_i exp(-|x - c|^2 / s^2)
# with a dip in runs 0 and 1 (a_0 = a_1 = a) and none in run 2. The dip is a local
# minimum of F while it carries weight 2/3 (the full data) but not at weight 1/3
# or 0 (a resample with run 2 drawn twice or three times: 7 of 27 resamples). The
# global minimum is at x = 0 (F ~ -1e-9, the dip's tail); the dip's is F ~ 0.26.
Q, A_DIP, S_DIP, C_DIP = 0.1, 1.0, 0.7, np.array([3.0, 1.0])
X0_DIP = np.array([3.3, 0.6])


def dip_objective(x, m):
    base = Q * np.sum(x**2)
    dip = A_DIP * np.exp(-np.sum((x - C_DIP) ** 2) / S_DIP**2)
    g = np.array([base - dip, base - dip, base])
    return float(m @ g / m.sum())


def test_plain_nelder_mead_stays_in_the_spurious_minimum():
    res = minimize(dip_objective, X0_DIP, args=(np.ones(3),), method="Nelder-Mead",
                   options=dict(maxiter=800))
    assert res.fun > 0.2 and np.linalg.norm(res.x - C_DIP) < 0.5


@pytest.mark.parametrize("seed", range(4))
def test_bootstrap_restarting_escapes_to_the_global_minimum(seed):
    res = bootstrap_restart(dip_objective, X0_DIP, 3, RestartSettings(n_rounds=20, seed=seed))
    assert res.f_step0 > 0.2  # step 0 is a plain local search: stuck
    assert res.f < 1e-6 and np.linalg.norm(res.x) < 1e-3
    k, f_k, best = res.history
    assert k.tolist() == list(range(21)) and best[0] == res.f_step0
    assert np.all(np.diff(best) <= 0) and best[-1] == res.f  # step 3 keeps the better
    assert (f_k[1:] >= best[1:]).all()
    # the accepted rounds are the ones whose F fell below the best before them
    assert [r.accepted for r in res.rounds] == list(f_k[1:] < best[:-1])
    assert res.x_boot.shape == (20, 2) and res.x_rounds.shape == (20, 2)


def test_it_is_the_resample_that_does_it(monkeypatch):
    """With every 'resample' the full data, the restarts stay where step 0 left off."""
    monkeypatch.setattr(br, "resample", lambda seed, k, n: np.ones(n, dtype=np.int64))
    res = bootstrap_restart(dip_objective, X0_DIP, 3, RestartSettings(n_rounds=10, seed=0))
    assert res.f > 0.2


def test_resamples_depend_on_seed_and_round_only():
    draws = [tuple(resample(3, k, 3)) for k in range(1, 200)]
    assert all(sum(d) == 3 for d in draws)
    assert draws == [tuple(resample(3, k, 3)) for k in range(1, 200)]
    assert draws != [tuple(resample(4, k, 3)) for k in range(1, 200)]
    # all 10 multisets of 3 runs turn up, about as often as multinomial sampling says
    counts = {}
    for k in range(1, 2701):
        d = tuple(resample(0, k, 3))
        counts[d] = counts.get(d, 0) + 1
    assert len(counts) == 10
    assert counts[(1, 1, 1)] / 2700 == pytest.approx(6 / 27, abs=0.03)
    assert counts[(3, 0, 0)] / 2700 == pytest.approx(1 / 27, abs=0.015)


def test_same_seed_same_fit_other_seed_other_resamples():
    s = RestartSettings(n_rounds=6, seed=11)
    a = bootstrap_restart(dip_objective, X0_DIP, 3, s)
    b = bootstrap_restart(dip_objective, X0_DIP, 3, s)
    c = bootstrap_restart(dip_objective, X0_DIP, 3, RestartSettings(n_rounds=6, seed=12))
    assert a.f == b.f and np.array_equal(a.x, b.x)
    assert [r.multiplicities for r in a.rounds] == [r.multiplicities for r in b.rounds]
    assert [r.f for r in a.rounds] == [r.f for r in b.rounds]
    assert [r.multiplicities for r in a.rounds] != [r.multiplicities for r in c.rounds]


# --- checkpoint and resume --------------------------------------------------


class Stop(Exception):
    pass


def test_a_resumed_fit_is_the_uninterrupted_fit(tmp_path):
    settings = RestartSettings(n_rounds=8, seed=5)
    calls = {"n": 0}

    def counted(x, m):
        calls["n"] += 1
        return dip_objective(x, m)

    whole = bootstrap_restart(counted, X0_DIP, 3, settings, checkpoint=tmp_path / "whole.json")
    n_whole = calls["n"]

    def stop_after_3(progress):
        if progress.round == 3:
            raise Stop

    path = tmp_path / "fit.json"
    with pytest.raises(Stop):
        bootstrap_restart(counted, X0_DIP, 3, settings, checkpoint=path, callback=stop_after_3)
    assert len(json.loads(path.read_text())["rounds"]) == 3
    calls["n"] = 0
    resumed = bootstrap_restart(counted, X0_DIP, 3, settings, checkpoint=path, resume=True)
    assert 0 < calls["n"] < n_whole  # it did not redo step 0 or the first rounds
    assert resumed.f == whole.f and np.array_equal(resumed.x, whole.x)
    assert resumed.f_step0 == whole.f_step0
    for r, w in zip(resumed.rounds, whole.rounds, strict=True):
        assert (r.k, r.multiplicities, r.f, r.f_boot, r.accepted, r.f_best, r.nfev) == \
               (w.k, w.multiplicities, w.f, w.f_boot, w.accepted, w.f_best, w.nfev)
        assert np.array_equal(r.x, w.x) and np.array_equal(r.x_boot, w.x_boot)
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary files left behind


def test_resume_can_add_rounds_and_finished_fit_resumes_to_itself(tmp_path):
    path = tmp_path / "fit.json"
    short = bootstrap_restart(dip_objective, X0_DIP, 3, RestartSettings(n_rounds=3, seed=2), checkpoint=path)
    again = bootstrap_restart(lambda x, m: pytest.fail("nothing left to evaluate"), X0_DIP, 3,
                              RestartSettings(n_rounds=3, seed=2), checkpoint=path, resume=True)
    assert again.f == short.f and len(again.rounds) == 3
    longer = bootstrap_restart(dip_objective, X0_DIP, 3, RestartSettings(n_rounds=6, seed=2),
                               checkpoint=path, resume=True)
    direct = bootstrap_restart(dip_objective, X0_DIP, 3, RestartSettings(n_rounds=6, seed=2))
    assert longer.f == direct.f and [r.f for r in longer.rounds] == [r.f for r in direct.rounds]


def test_an_existing_checkpoint_is_not_overwritten_without_force(tmp_path):
    path = tmp_path / "fit.json"
    bootstrap_restart(dip_objective, X0_DIP, 3, RestartSettings(n_rounds=1), checkpoint=path)
    before = path.read_text()
    with pytest.raises(RigError, match="resume it, or start over with force") as err:
        bootstrap_restart(dip_objective, X0_DIP, 3, RestartSettings(n_rounds=1), checkpoint=path)
    assert err.value.path == str(path) and path.read_text() == before
    bootstrap_restart(dip_objective, X0_DIP, 3, RestartSettings(n_rounds=2), checkpoint=path, force=True)
    assert len(json.loads(path.read_text())["rounds"]) == 2


@pytest.mark.parametrize("change, field", [
    (dict(settings=RestartSettings(n_rounds=2, seed=9)), "settings.seed"),
    (dict(settings=RestartSettings(n_rounds=2, maxiter_boot=100)), "settings.maxiter_boot"),
    (dict(x0=X0_DIP + 0.1), "x0"),
    (dict(n_runs=4), "n_runs"),
])
def test_resuming_a_different_fit_is_refused(tmp_path, change, field):
    path = tmp_path / "fit.json"
    bootstrap_restart(dip_objective, X0_DIP, 3, RestartSettings(n_rounds=2), checkpoint=path)
    args = dict(x0=X0_DIP, n_runs=3, settings=RestartSettings(n_rounds=2))
    args.update(change)
    with pytest.raises(RigError) as err:
        bootstrap_restart(dip_objective, args["x0"], args["n_runs"], args["settings"], checkpoint=path,
                          resume=True)
    assert err.value.field == field and err.value.path == str(path)


def test_a_broken_checkpoint_is_refused(tmp_path):
    path = tmp_path / "fit.json"
    path.write_text("{not json")
    with pytest.raises(RigError, match="cannot read the checkpoint"):
        bootstrap_restart(dip_objective, X0_DIP, 3, RestartSettings(n_rounds=1), checkpoint=path, resume=True)
    path.write_text(json.dumps({"kind": "something else"}))
    with pytest.raises(RigError, match="not a bootstrap-restart checkpoint"):
        bootstrap_restart(dip_objective, X0_DIP, 3, RestartSettings(n_rounds=1), checkpoint=path, resume=True)


def test_progress_reports_every_round_with_a_shrinking_time_left():
    seen = []
    bootstrap_restart(dip_objective, X0_DIP, 3, RestartSettings(n_rounds=5), callback=seen.append)
    assert [p.round for p in seen] == [0, 1, 2, 3, 4, 5]
    assert all(p.n_rounds == 5 for p in seen)
    assert seen[-1].eta_s == 0.0 and all(p.eta_s > 0 for p in seen[:-1])
    assert all(b.f_best <= a.f_best for a, b in zip(seen, seen[1:]))
    assert all(b.elapsed_s >= a.elapsed_s for a, b in zip(seen, seen[1:]))


def test_nan_counts_as_worse_than_anything():
    def f(x, m):
        return math.nan if x[0] < 0.5 else (x[0] - 1.0) ** 2 + x[1] ** 2
    res = bootstrap_restart(f, np.array([2.0, 1.0]), 2, RestartSettings(n_rounds=2, xatol=1e-8, fatol=1e-12))
    assert res.x == pytest.approx([1.0, 0.0], abs=1e-4)


# --- a least-squares problem over three runs with a known answer ------------

TRUE = np.array([2.0, 0.7, 0.3])  # amplitude (m), time constant (s), offset (m)
WINDOWS = [(0.0, 1.0), (0.0, 3.0), (0.5, 5.0)]


def decay(p, t):
    return p[0] * np.exp(-t / p[1]) + p[2]


def make_runs(noise, seed=0):
    rng = np.random.default_rng(seed)
    ts = [np.linspace(a, b, 60 + 40 * i) for i, (a, b) in enumerate(WINDOWS)]
    return ts, [decay(TRUE, t) + noise * rng.normal(size=t.size) for t in ts]


def lsq_objective(specs, ts, ys, seen=None):
    def f(x, m):
        if seen is not None:
            seen.append(np.array(x))
        p = from_scaled(specs, x)
        sse = np.array([np.sum((decay(p, t) - y) ** 2) for t, y in zip(ts, ys)])
        return float(m @ sse / (m @ np.array([t.size for t in ts])))
    return f


def specs_30_percent_off(**bounds):
    names = ("amplitude_m", "tau_s", "offset_m")
    return [ParamSpec(n, v, **bounds.get(n, {})) for n, v in zip(names, TRUE * np.array([1.3, 0.7, 1.3]))]


def fit(specs, ts, ys, seen=None, **settings):
    lo, hi = scaled_bounds(specs)
    x0 = to_scaled(specs, [s.initial for s in specs])
    res = bootstrap_restart(lsq_objective(specs, ts, ys, seen), x0, 3,
                            RestartSettings(**{"n_rounds": 3, "xatol": 1e-9, "fatol": 1e-15, **settings}),
                            bounds=(lo, hi))
    return res, from_scaled(specs, res.x)


def test_noise_free_runs_give_back_the_true_parameters():
    ts, ys = make_runs(noise=0.0)
    specs = specs_30_percent_off()
    res, p = fit(specs, ts, ys)
    np.testing.assert_allclose(p, TRUE, rtol=1e-6)
    assert res.f < 1e-12


def test_noisy_runs_give_the_least_squares_answer():
    ts, ys = make_runs(noise=0.02, seed=1)
    res, p = fit(specs_30_percent_off(), ts, ys)
    ref = least_squares(lambda p: np.concatenate([decay(p, t) - y for t, y in zip(ts, ys)]), TRUE,
                        xtol=1e-14, ftol=1e-14)
    np.testing.assert_allclose(p, ref.x, rtol=1e-5)


def test_a_bound_holds_and_the_fit_lands_on_it():
    ts, ys = make_runs(noise=0.0)
    seen = []
    specs = specs_30_percent_off(tau_s=dict(lower=0.1, upper=0.6))  # the truth, 0.7 s, is outside
    res, p = fit(specs, ts, ys, seen=seen)
    lo, hi = scaled_bounds(specs)
    xs = np.array(seen)
    assert ((xs >= lo) & (xs <= hi)).all()  # no evaluation outside the box
    assert p[1] == pytest.approx(0.6, rel=1e-9)
    ref = least_squares(lambda q: np.concatenate([decay(q, t) - y for t, y in zip(ts, ys)]),
                        np.array([2.0, 0.55, 0.3]), bounds=([0, 0.1, 0], [np.inf, 0.6, np.inf]),
                        xtol=1e-14, ftol=1e-14)
    np.testing.assert_allclose(p, ref.x, rtol=1e-5)


# --- the scaled space -------------------------------------------------------


def test_scaled_space_round_trip_and_units():
    specs = [ParamSpec("K_M", 3.066e-2, 1e-3, 1.0), ParamSpec("I_b", 2.373e-6),
             ParamSpec("b_1", 8.8e-2, -0.1, 0.2, scale="linear"),
             ParamSpec("offset", 0.0, -1.0, 1.0, scale="linear", typical=0.5)]
    p = np.array([4e-2, 1e-6, 0.05, -0.25])
    x = to_scaled(specs, p)
    np.testing.assert_allclose(x, [math.log(4e-2 / 3.066e-2), math.log(1e-6 / 2.373e-6),
                                   (0.05 - 8.8e-2) / 8.8e-2, -0.5])
    np.testing.assert_allclose(from_scaled(specs, x), p, rtol=1e-14)
    np.testing.assert_allclose(to_scaled(specs, [s.initial for s in specs]), 0.0, atol=1e-15)
    lo, hi = scaled_bounds(specs)
    np.testing.assert_allclose(lo, [math.log(1e-3 / 3.066e-2), -math.inf, -0.188 / 0.088, -2.0])
    np.testing.assert_allclose(hi, [math.log(1.0 / 3.066e-2), math.inf, 0.112 / 0.088, 2.0])
    assert from_scaled(specs, hi + [0, 0, 1e-15, 0])[2] <= 0.2  # clipped against round-off


@pytest.mark.parametrize("kwargs, match", [
    (dict(initial=-1.0), "must be positive"),
    (dict(initial=1.0, lower=-1.0), "must be positive"),
    (dict(initial=1.0, lower=2.0, upper=3.0), "outside its bounds"),
    (dict(initial=1.0, lower=1.0, upper=1.0), "hold the parameter"),
    (dict(initial=0.0, scale="linear"), "typical"),
    (dict(initial=1.0, scale="cubic"), "scale must be"),
    (dict(initial=math.nan), "finite"),
])
def test_bad_specs_name_the_parameter(kwargs, match):
    with pytest.raises(RigError, match=match) as err:
        ParamSpec("C_O", **kwargs)
    assert err.value.field == "C_O"


def test_initial_simplex_turns_inwards_at_a_bound():
    sim = initial_simplex([0.0, 1.0, 0.5], 0.05, [-1.0, -1.0, 0.48], [1.0, 1.0, 0.52])
    np.testing.assert_allclose(sim, [[0.0, 1.0, 0.5], [0.05, 1.0, 0.5], [0.0, 0.95, 0.5], [0.0, 1.0, 0.52]])


def test_settings_are_checked():
    with pytest.raises(RigError) as err:
        RestartSettings(n_rounds=-1)
    assert err.value.field == "n_rounds"
    with pytest.raises(RigError):
        RestartSettings(simplex_step=0.0)


def test_a_checkpoint_in_a_missing_directory_is_refused_before_any_work(tmp_path):
    def f(x, m):
        pytest.fail("evaluated before the checkpoint path was checked")
    with pytest.raises(RigError, match="directory does not exist"):
        bootstrap_restart(f, X0_DIP, 3, RestartSettings(n_rounds=1), checkpoint=tmp_path / "no" / "fit.json")


def test_numpy_integer_settings_still_write_a_checkpoint(tmp_path):
    s = RestartSettings(n_rounds=np.int64(1), seed=np.int64(3))
    assert type(s.seed) is int
    bootstrap_restart(dip_objective, X0_DIP, 3, s, checkpoint=tmp_path / "fit.json")
    assert json.loads((tmp_path / "fit.json").read_text())["settings"]["seed"] == 3
