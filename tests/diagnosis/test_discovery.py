"""Terms outside the catalogue (pipeline.diagnosis.discovery), on rigs the simulator does not know.

The recordings with an effect outside the catalogue are simulated by scipy's
solve_ivp on the paper's equations typed out once more in plain Python
(benchmarks/python_model.py) with an extra torque of the test's own, not by
the compiled simulator or the library's terms: the hidden laws below are not
terms of the library either (a tanh where the library has an arctan, a
saturating motor where it has u^3), so a match must come from the data.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from model.effects import TERMS, term_columns
from model.params import paper_params
from model.signatures import baseline, generalised_forces
from model.voltage import VoltageProfile
from pipeline.data.recording import EncoderResolution, InitialConditions, Recording, RecordingMeta
from pipeline.data.runs import prepare_run
from pipeline.data.simulation import quantise, reading
from pipeline.diagnosis.discovery import FoundTerm, judge, measured_twin, select_terms
from pipeline.diagnosis.motion import measured_motion
from pipeline.fit.config import paper_fit_config

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from benchmarks.python_model import make_rhs  # noqa: E402

P = paper_params()
CFG = paper_fit_config()
U0 = (-10.8, -8.0, -6.5)
RATE = 3124.0
COUNTS = 4096


def scipy_recording(u0, duration_s, extra=None, seed=0):
    """A recording of the paper's model plus ``extra(y, u) -> (Q_theta, Q_phi)`` (N m), by solve_ivp (DOP853).

    The extra torque enters Eq. 7's right-hand side as a generalised force:
    the accelerations gain M^-1 Q. 4096 counts per revolution with 1e-4 rad of
    white noise before the counter, mid-count readings.
    """
    v = P.values()
    base = make_rhs(P, u0)

    def f(t, y):
        d = base(t, y)
        if extra is None:
            return d
        q1, q2 = extra(y, u0)
        th, ph = y[0], y[1]
        # the mass matrix of Eq. 2, as python_model has it
        a, b, b1 = v["a"], v["b"], v["b1"]
        s, c = math.sin(th), math.cos(th)
        G = 1.0 / math.sqrt(1.0 - (a / b) ** 2 * s ** 2)
        F = (1 + a / b * G * c) * s
        F1 = (1 + a * b1 / b ** 2 * G * c) * s
        m11 = (v["I_O"] + a ** 2 * (F ** 2 * (v["m"] + v["m_s"]) + F1 ** 2 * v["m_b"])
               + a ** 2 / b ** 2 * c ** 2 * ((b - b1) ** 2 * v["m_b"] + G ** 2 * v["I_b"]))
        m12 = -a * v["m"] * v["r"] * F * math.cos(ph)
        m22 = v["I"] + v["m"] * v["r"] ** 2
        det = m11 * m22 - m12 * m12
        return [d[0], d[1], d[2] + (m22 * q1 - m12 * q2) / det, d[3] + (m11 * q2 - m12 * q1) / det]

    t = np.arange(int(duration_s * RATE)) / RATE
    sol = solve_ivp(f, (0.0, t[-1]), [-math.pi / 2, 0.0, 0.0, 0.0], method="DOP853", t_eval=t, rtol=1e-10,
                    atol=1e-10)
    assert sol.success
    rng = np.random.default_rng(seed)
    th = reading(quantise(sol.y[0] + 1e-4 * rng.standard_normal(len(t)), COUNTS), COUNTS)
    ph = reading(quantise(sol.y[1] + 1e-4 * rng.standard_normal(len(t)), COUNTS), COUNTS)
    meta = RecordingMeta(source="simulated", sample_rate_hz=RATE, voltage_profile=VoltageProfile.step(u0).to_json(),
                         initial=InitialConditions(float(th[0]), float(ph[0]), 0.0, 0.0),
                         encoder=EncoderResolution(COUNTS, COUNTS), params="")
    return Recording(time_s=t, theta_rad=th, phi_rad=ph, voltage_V=np.full(len(t), u0), meta=meta)


def selection(extra, duration_s=10.0):
    runs = [prepare_run(scipy_recording(u, duration_s, extra), CFG, source=f"{u} V") for u in U0]
    motions = [measured_motion(r, 0.04, 4) for r in runs]
    twins = [measured_motion(measured_twin(r, CFG, P, seed=5), 0.04, 4) for r in runs]
    return select_terms(P, motions, reference=twins), motions


def predicted(terms: tuple[FoundTerm, ...], motion, row: str) -> np.ndarray:
    cols = term_columns(baseline(P, motion))
    keys = [t.key for t in TERMS]
    out = np.zeros(len(motion))
    for ft in terms:
        if ft.term.row == row:
            out += ft.coefficient * cols[:, keys.index(ft.term.key)]
    return out


def test_found_terms_that_fail_on_one_run_in_total_are_refused():
    z_crit = 3.09
    # the saturating motor of the slow test below: z 91, two of three left-out runs better, the total 300 times worse
    ok, why = judge(z=91.0, fit_z=400.0, gain=-299.0, gains=(0.6, 0.4, -2000.0), z_crit=z_crit)
    assert not ok and "300 times" in why
    assert judge(z=91.0, fit_z=400.0, gain=0.5, gains=(0.6, 0.4, -0.1), z_crit=z_crit) == (True, "")
    # each of the other conditions refuses alone, and says which
    for kwargs, words in ((dict(fit_z=2.0), "noise standard deviations"), (dict(z=1.0), "z = 1.0"),
                          (dict(gains=(-0.1, -0.2, 0.9)), "predicted worse")):
        args = dict(z=91.0, fit_z=400.0, gain=0.5, gains=(0.6, 0.4, 0.1), z_crit=z_crit) | kwargs
        ok, why = judge(**args)
        assert not ok and words in why


def test_found_terms_that_only_match_a_tied_candidate_are_refused():
    # the README demo's case: crank-imbalance and guide-tilt tied, then u cos(theta) found, with a 99.9 % held-out
    # gain over the model but, on step runs, the same cos(theta) torque per run as the tied imbalance
    good = dict(z=20.0, fit_z=400.0, gain=0.999, gains=(0.99, 0.99, 0.99), z_crit=3.09)
    ok, why = judge(**good, rivals=(("crank-imbalance", -0.4), ("guide-tilt", 5.0)), tie_z=2.0)
    assert not ok and "crank-imbalance" in why and "guide-tilt" not in why and "same tie" in why
    ok, why = judge(**good, rivals=(("crank-imbalance", float("nan")),), tie_z=2.0)
    assert not ok, "a comparison that cannot be made is no proof the terms are better"
    assert judge(**good, rivals=(("crank-imbalance", 2.5), ("guide-tilt", 5.0)), tie_z=2.0) == (True, "")
    assert judge(**good) == (True, ""), "without a tie, the terms are judged against the model alone"


def test_the_found_terms_force_is_its_columns():
    rng = np.random.default_rng(3)
    coef = {t.key: float(rng.uniform(-1, 1) * t.size) for t in TERMS}
    params = P.with_effect("found-terms", scale=1.0, **coef)
    runs = [prepare_run(scipy_recording(-9.0, 3.0), CFG, source="-9 V")]
    mo = measured_motion(runs[0], 0.04, 1)
    q1, q2 = generalised_forces(params, mo)
    cols = term_columns(baseline(P, mo))
    c = np.array([coef[t.key] for t in TERMS])
    theta = np.array([t.row == "theta" for t in TERMS])
    assert np.allclose(q1, cols[:, theta] @ c[theta], rtol=1e-12, atol=1e-15)
    assert np.allclose(q2, cols[:, ~theta] @ c[~theta], rtol=1e-12, atol=1e-15)
    assert np.ptp(q1) > 0 and np.ptp(q2) > 0


def test_no_term_is_found_on_the_papers_own_model():
    """The derivative filter leaves 7e-4 N m of sin(2 theta) on any motion: the twin takes it out."""
    sel, _ = selection(None)
    assert sel.terms == ()


def test_a_guide_that_drags_more_at_one_end_is_found_as_friction_along_the_guide():
    # a friction force of 0.2 N xi against the slider's motion, with a tanh for a sign (the library's is arctan)
    a, b = P.a, P.b

    def extra(y, u):
        s, c = math.sin(y[0]), math.cos(y[0])
        G = 1.0 / math.sqrt(1.0 - (a / b) ** 2 * s ** 2)
        F = (1 + a / b * G * c) * s
        xi = c + (b / a) * (1.0 / G - 1.0)
        fx = -0.2 * xi * math.tanh(-a * F * y[2] / 0.005)
        return fx * (-a * F), 0.0

    sel, _ = selection(extra)
    keys = [ft.term.key for ft in sel.terms]
    assert "t_xi_sgn" in keys and len(keys) <= 3
    ft = sel.terms[keys.index("t_xi_sgn")]
    assert ft.coefficient == pytest.approx(0.2, rel=0.1) and ft.z > sel.z_critical
    assert ft.describe().startswith(f"a torque of ({ft.coefficient / 0.1:.2f} +- ") and ft.describe().endswith(
        "e-01 N * a F sgn(x_dot) xi on the crank")


def test_a_motor_that_saturates_is_found_as_a_torque_that_grows_slower_than_the_voltage():
    # K_M u_s tanh(u / u_s) instead of K_M u: 20 V of saturation voltage, a 10 % deficit at 10.8 V
    u_s = 20.0

    def extra(y, u):
        return P.K_M * (u_s * math.tanh(u / u_s) - u), 0.0

    sel, motions = selection(extra)
    keys = [ft.term.key for ft in sel.terms]
    assert keys and set(keys) <= {"t_1", "t_u3", "t_thd_abs"} and "t_u3" in keys
    for u, mo in zip(U0, motions):  # the torque the terms give, run by run, against the hidden one
        true = P.K_M * (u_s * math.tanh(u / u_s) - u)
        assert np.mean(predicted(sel.terms, mo, "theta")) == pytest.approx(true, rel=0.15)


def test_a_twice_per_turn_crank_torque_is_found_with_its_phase():
    # a bent shaft: 2e-3 N m sin(2 theta + 0.5)
    def extra(y, u):
        return 2e-3 * math.sin(2 * y[0] + 0.5), 0.0

    sel, _ = selection(extra)
    got = {ft.term.key: ft.coefficient for ft in sel.terms}
    assert set(got) == {"t_sin2", "t_cos2"}
    assert got["t_sin2"] == pytest.approx(2e-3 * math.cos(0.5), rel=0.05)
    assert got["t_cos2"] == pytest.approx(2e-3 * math.sin(0.5), rel=0.05)


def _guide_friction(y, u):
    a, b = P.a, P.b
    s, c = math.sin(y[0]), math.cos(y[0])
    G = 1.0 / math.sqrt(1.0 - (a / b) ** 2 * s ** 2)
    F = (1 + a / b * G * c) * s
    xi = c + (b / a) * (1.0 / G - 1.0)
    return -0.2 * xi * math.tanh(-a * F * y[2] / 0.005) * (-a * F), 0.0


OUTSIDE = {
    "guide friction 0.2 N xi": (_guide_friction, {"t_xi_sgn"}),
    "motor saturating at 20 V": (lambda y, u: (P.K_M * (20.0 * math.tanh(u / 20.0) - u), 0.0), {"t_u3"}),
    "bent shaft 2e-3 N m sin(2 theta + 0.5)": (lambda y, u: (2e-3 * math.sin(2 * y[0] + 0.5), 0.0),
                                               {"t_sin2", "t_cos2"}),
    # a gear whose mesh loads the motor once a turn in proportion to its current: 3e-3 N m at 10 V, a size of
    # the bent shaft's; at one voltage it is a crank imbalance (pipeline/diagnosis/coverage.py), at three not
    "current-dependent ripple 3e-4 N m/V u sin(theta)": (lambda y, u: (3e-4 * u * math.sin(y[0]), 0.0),
                                                          {"t_u_sin1"}),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(OUTSIDE))
def test_the_diagnosis_finds_an_effect_outside_the_catalogue_as_terms(name, capsys):
    """The whole diagnosis on 20 s runs of a rig with a law no catalogue effect has: found as terms of the
    library, the residual at the noise, and no catalogue effect named in its place."""
    from pipeline.diagnosis.diagnose import DiagnoseSettings, diagnose
    from pipeline.diagnosis.report import report_json, summary_lines

    extra, expected = OUTSIDE[name]
    runs = [prepare_run(scipy_recording(u, 20.0, extra), CFG, source=f"{u} V") for u in U0]
    d = diagnose(runs, P, CFG, DiagnoseSettings())
    with capsys.disabled():
        print(f"\n{name}:\n  " + "\n  ".join(summary_lines(d)) + f"\n  seconds {d.seconds}")
    report = report_json(d, None)
    assert report["discovered"] is not None and report["discovered"]["accepted"], report["discovered"]
    assert expected <= {t["key"] for t in report["discovered"]["terms"]}
    assert report["unexplained"] is False
    assert report["cause"] is None, "a catalogue effect named for a law outside the catalogue"


def test_a_cause_the_found_terms_take_the_place_of_is_withdrawn_and_a_real_one_kept():
    """A ripple 3e-4 N m/V u sin(theta), first named as a crank imbalance (the slow case of docs/diagnose.md): with
    u sin(theta), sin(theta) and cos(theta) found, the imbalance is refitted away and withdrawn, and sin(theta) and
    cos(theta) go with it. On a rig with a real imbalance and no ripple, the same imbalance stays: it still passes,
    beside the terms, the fit's and the held-out test that named it."""
    from pipeline.diagnosis.discovery import EFFECT, Discovery, TermSelection, start_with_terms, withdraw_replaced
    from pipeline.diagnosis.fits import fit_model
    from pipeline.diagnosis.validation import leave_one_out

    terms = {t.key: t for t in TERMS}

    def found(runs, imbalance, keys, ripple):
        cfg = CFG.with_effect("crank-imbalance").with_effect(EFFECT, keys=keys)
        start = start_with_terms(P.with_effect("crank-imbalance", m_e_e=imbalance, delta=0.0),
                                 [FoundTerm(terms["t_u_sin1"], ripple, 0.0)])
        fit = fit_model(runs, cfg, start, 25)
        selected = tuple(FoundTerm(terms[k], 0.0, 1.0) for k in keys)
        return cfg, Discovery(TermSelection(selected, 3.9, 1.0), fit, None, selected, 1.0, 10.0, (), 10.0, 3.1, True,
                              0.0)

    def noise_sd(runs):  # the noise's F_O standard deviation, as the diagnosis measures it
        from pipeline.diagnosis.noise import noise_objective, remeasure

        return noise_objective([remeasure(r, CFG, P) for r in runs], CFG)[1]

    ripple = [prepare_run(scipy_recording(u, 6.0, lambda y, u: (3e-4 * u * math.sin(y[0]), 0.0)), CFG,
                          source=f"{u} V") for u in U0]
    base_loo = leave_one_out(ripple, CFG, P, 10)
    cfg, disc = found(ripple, 7.25e-4, ["t_sin1", "t_cos1", "t_u_sin1"], 3e-4)
    withdrawn, after, lines = withdraw_replaced(ripple, cfg, disc, ["crank-imbalance"], base_loo, noise_sd(ripple),
                                         alpha=1e-3, iterations=25, fold_iterations=10)
    assert withdrawn == ("crank-imbalance",) and lines[0].startswith("crank-imbalance withdrawn"), lines
    assert "crank-imbalance" not in after.fit.params.effects
    kept = {t.term.key: t.coefficient for t in after.terms}
    assert "t_u_sin1" in kept and kept["t_u_sin1"] == pytest.approx(3e-4, rel=0.05), kept
    assert after.gain > 0.9 and after.loo is not None

    g, e = 9.81, 7e-4
    imbalanced = [prepare_run(scipy_recording(u, 6.0, lambda y, u: (-e * g * math.sin(y[0]), 0.0)), CFG,
                              source=f"{u} V") for u in U0]
    cfg, disc = found(imbalanced, 7e-4, ["t_u_sin1"], 1e-5)
    withdrawn, after, lines = withdraw_replaced(imbalanced, cfg, disc, ["crank-imbalance"],
                                         leave_one_out(imbalanced, CFG, P, 10), noise_sd(imbalanced), alpha=1e-3,
                                         iterations=25, fold_iterations=10)
    assert withdrawn == () and after is disc
    assert lines[0].startswith("crank-imbalance kept beside the terms"), lines
