"""Residual signatures: headline * column reproduces each effect's force, or its change of the residual.

The motions are the paper's model's own (so the paper's residual vanishes on
them) at the paper's voltages; a small magnitude of each effect must give,
through its columns, the generalised force the simulator uses, or for a
measurement effect the residual of the shifted record, to first order: the
error is small and shrinks in proportion to the magnitude.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from model.effects import CATALOGUE
from model.integrate import simulate
from model.params import paper_params
from model.signatures import (Motion, all_signatures, generalised_forces, motion_from_result, residual,
                              signature)

P = paper_params()


@pytest.fixture(scope="module")
def motion():
    """3 s of the paper's model at each of the paper's voltages, after a 2 s start, at 500 Hz."""
    parts = [motion_from_result(simulate(P, u=u0, t_span=(0.0, 5.0), rate_hz=500.0)) for u0 in (-10.8, -8.0, -6.5)]
    keep = [m.t >= 2.0 for m in parts]
    return Motion(*(np.concatenate([getattr(m, f)[k] for m, k in zip(parts, keep)])
                    for f in ("t", "theta", "phi", "theta_dot", "phi_dot", "theta_ddot", "phi_ddot", "u")))


def rel(a, b):
    return np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b)


def test_the_papers_residual_vanishes_on_its_own_motion(motion):
    r1, r2 = residual(P, motion)
    torque = P.K_M * np.abs(motion.u).max()
    assert np.max(np.abs(r1)) < 1e-12 * torque and np.max(np.abs(r2)) < 1e-12 * torque
    # and it sees a parameter that is off: exactly the difference of K_M u
    r1, _ = residual(P.replace(K_M=1.01 * P.K_M), motion)
    np.testing.assert_allclose(r1, -0.01 * P.K_M * motion.u, rtol=1e-9)


def _forces(name, motion, **values):
    return np.concatenate(generalised_forces(P.with_effect(name, **values), motion))


@pytest.mark.parametrize("name, key, shape_key, shape", [
    ("air-drag", "c_a", "r_a", 0.07), ("pivot-stribeck", "M_st", "v_st", 0.6)])
def test_grid_effects_are_linear_in_their_headline(motion, name, key, shape_key, shape):
    sig = signature(name, P, motion, grid=[shape])
    assert sig.kind == "grid" and sig.shape_key == shape_key
    h = 3e-5 if name == "air-drag" else 2e-3
    Q = _forces(name, motion, **{key: h, shape_key: shape})
    assert np.abs(Q).max() > 0
    assert rel(h * sig.matrix[:, 0], Q) < 1e-12
    assert sig.values(h, 0) == {key: h, shape_key: shape}
    # the default grid spans the catalogue's typical shape
    grid = signature(name, P, motion).shape_values
    assert min(grid) < P.with_effect(name).effects[name][shape_key] < max(grid)


def test_the_imbalance_pair_gives_magnitude_and_phase(motion):
    sig = signature("crank-imbalance", P, motion)
    assert sig.kind == "components" and sig.matrix.shape[1] == 2
    m_e_e, delta = 1.3e-3, -2.2
    Q = _forces("crank-imbalance", motion, m_e_e=m_e_e, delta=delta)
    coef, *_ = np.linalg.lstsq(sig.matrix, Q, rcond=None)
    assert rel(sig.matrix @ coef, Q) < 1e-12
    v = sig.values(coef)
    assert v["m_e_e"] == pytest.approx(m_e_e, rel=1e-10) and v["delta"] == pytest.approx(delta, abs=1e-10)


@pytest.mark.parametrize("name, key, h", [("guide-tilt", "alpha", 2e-3), ("guide-tilt", "alpha", -2e-3),
                                          ("slider-load-friction", "mu_N", 2e-2)])
def test_first_order_force_columns(motion, name, key, h):
    col = signature(name, P, motion).matrix[:, 0]
    errs = [rel(x * col, _forces(name, motion, **{key: x})) for x in (h, h / 2)]
    assert errs[0] < 0.02
    assert 1.7 < errs[0] / errs[1] < 2.3  # first order: the error halves with the magnitude


@pytest.mark.parametrize("name, d", [("phi-offset", 0.01), ("phi-offset", -0.01), ("theta-offset", 0.01)])
def test_measurement_columns_are_the_change_of_the_residual(motion, name, d):
    """The encoder reports angle + d; the paper's residual of that record is d * column to first order."""
    errs = []
    for x in (d, d / 2):
        shifted = motion.shifted(**({"d_phi": x} if name == "phi-offset" else {"d_theta": x}))
        r = np.concatenate(residual(P, shifted))
        col = signature(name, P, shifted).matrix[:, 0]
        errs.append(rel(x * col, r))
    assert errs[0] < 0.02
    assert 1.6 < errs[0] / errs[1] < 2.4


def test_the_phi_offset_column_is_the_numerical_derivative_of_the_residual(motion):
    h = 1e-6
    up = np.concatenate(residual(P, motion.shifted(d_phi=h)))
    down = np.concatenate(residual(P, motion.shifted(d_phi=-h)))
    col = signature("phi-offset", P, motion).matrix[:, 0]
    assert rel(col, (up - down) / (2 * h)) < 1e-8


def test_the_inductance_column_is_the_lag_of_the_torque(motion):
    """On the motion of the 5-state model, the paper's residual is tau_e (C_O theta'' - K_M u') to first order."""
    errs = []
    for tau in (1e-3, 5e-4):
        res = simulate(P.with_effect("motor-inductance", tau_e=tau), u=-8.0, t_span=(0.0, 3.0), rate_hz=500.0)
        mo = motion_from_result(res)
        keep = mo.t > 0.5  # after the electrical start (the step's u' is a delta the samples miss)
        r = residual(P, mo)[0][keep]
        # the residual is the torque state minus the paper's folded torque, exactly
        np.testing.assert_allclose(r, res.extra[0][keep] - (P.K_M * -8.0 - P.C_O * res.theta_dot[keep]),
                                   rtol=1e-9, atol=1e-12)
        col = signature("motor-inductance", P, mo).q_theta[keep, 0]
        errs.append(rel(tau * col, r))
    assert errs[0] < 0.1
    assert 1.6 < errs[0] / errs[1] < 2.4


def test_every_effect_has_named_columns_of_the_right_shape(motion):
    sigs = all_signatures(P, motion)
    assert [s.effect for s in sigs] == [e.name for e in CATALOGUE]
    for s, e in zip(sigs, CATALOGUE):
        assert s.q_theta.shape == s.q_phi.shape == (len(motion), len(s.names))
        assert np.all(np.isfinite(s.matrix)) and np.linalg.norm(s.matrix) > 0
        assert s.kind in ("single", "grid", "components")
        if s.kind != "components":
            v = s.values(0.5 * e.param(e.headline).default)
            assert set(v) == {p.key for p in e.params}
    assert math.isclose(np.abs(signature("crank-imbalance", P, motion).q_phi).max(), 0.0)


@pytest.mark.parametrize("name", [e.name for e in CATALOGUE])
def test_regressing_the_papers_residual_of_an_effects_motion_recovers_its_headline(name):
    """The diagnosis's use: the rig (here the model with the effect at its typical magnitude) runs, the
    paper's residual of what it records is regressed on the effect's columns, the headline comes back."""
    effect = next(e for e in CATALOGUE if e.name == name)
    q = P.with_effect(name)
    values = q.effects[name]
    mo = motion_from_result(simulate(q, u=-10.8, t_span=(0.0, 6.0), rate_hz=500.0))
    keep = mo.t > 0.5
    mo = Motion(*(getattr(mo, f)[keep] for f in
                  ("t", "theta", "phi", "theta_dot", "phi_dot", "theta_ddot", "phi_ddot", "u")))
    r = np.concatenate(residual(P, mo))
    grid = {"air-drag": "r_a", "pivot-stribeck": "v_st"}.get(name)
    sig = signature(name, P, mo, grid=None if grid is None else [values[grid]])
    coef, *_ = np.linalg.lstsq(sig.matrix, r, rcond=None)
    fitted = sig.values(coef if sig.kind == "components" else coef[0])
    assert fitted[effect.headline] == pytest.approx(values[effect.headline], rel=0.02)
    assert np.linalg.norm(r - sig.matrix @ coef) < 0.05 * np.linalg.norm(r)
