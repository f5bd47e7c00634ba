"""rig compare's library: a recording beside its simulation, and the rule for a chaotic run."""
from __future__ import annotations

import json
import math

import matplotlib.image as mpimg
import numpy as np
import pytest

from model.errors import RigError
from model.params import paper_params
from pipeline.data.figures import save_figures
from pipeline.dynamics.compare import compare, phi_rate, plot_comparison, save_comparison
from pipeline.fit.config import paper_fit_config
from pipeline.data.runs import prepare_run
from tests.identify_helpers import paper_runs

CFG = paper_fit_config()


def run_at(u0, duration_s, counts=4096):
    (rec,) = paper_runs(duration_s, u0_V=(u0,), counts=counts, noise_counts=0.0)
    return prepare_run(rec, CFG, source=f"run{u0}.h5")


@pytest.fixture(scope="module")
def periodic():
    return run_at(-10.8, 30.0)   # period 3 (Fig. 4 of the paper at -10.5 V is period 3 too)


@pytest.fixture(scope="module")
def chaotic():
    return run_at(-9.0, 30.0)    # the paper's chaotic example (Sect. 4)


def test_phi_rate_is_the_derivative_without_delay():
    t = np.arange(0, 3, 1 / 3124.0)
    w = 7.6
    d = phi_rate(0.8 * np.sin(w * t), t[1] - t[0])
    np.testing.assert_allclose(d[100:-100], 0.8 * w * np.cos(w * t[100:-100]), atol=1e-4)


def test_a_periodic_run_at_its_own_parameters_agrees_point_by_point(periodic):
    c = compare(periodic, paper_params(), CFG, transient_s=10.0)
    count = 2 * math.pi / 4096
    assert c.rms_phi_rad < count and c.rms_omega_rad_s < 0.01  # only the encoder's quantisation is left
    assert not c.chaotic and math.isinf(c.predictability_s) and math.isinf(c.horizon_s)
    assert c.recording.mean_crank_speed_rad_s == pytest.approx(c.simulation.mean_crank_speed_rad_s, rel=1e-4)
    assert c.recording.mean_crank_speed_rad_s < 0  # negative u0 turns the crank backwards
    assert abs(len(c.recording.sections) - len(c.simulation.sections)) <= 1
    assert c.spectral_distance_db < 1.0
    assert np.isfinite(c.recording.K) and np.isfinite(c.simulation.K)
    # 20 s after the transient at ~8.9 rad/s: ~28 revolutions, all seen
    assert len(c.recording.sections) == pytest.approx(abs(c.recording.mean_crank_speed_rad_s) * 20 / (2 * math.pi),
                                                      abs=1.5)


def test_wrong_parameters_show_in_the_residuals_of_a_periodic_run(periodic):
    good = compare(periodic, paper_params(), CFG, transient_s=10.0)
    bad = compare(periodic, paper_params().replace(K_M=paper_params().K_M * 1.03), CFG, transient_s=10.0)
    assert bad.F_O > 100 * good.F_O
    assert not bad.chaotic
    assert bad.simulation.mean_crank_speed_rad_s < bad.recording.mean_crank_speed_rad_s  # faster backwards


def test_a_chaotic_run_is_called_chaotic_and_said_so(chaotic):
    c = compare(chaotic, paper_params().replace(K_M=paper_params().K_M * 1.001), CFG, transient_s=10.0)
    assert c.chaotic and c.predictability_s < 30.0
    assert any("chaotic run" in n for n in c.notes)
    # what the attractor shares agrees even though the trajectories do not
    assert c.rms_phi_rad > 0.1
    assert c.simulation.mean_crank_speed_rad_s == pytest.approx(c.recording.mean_crank_speed_rad_s, rel=0.02)


def test_the_comparison_is_saved_and_drawn(tmp_path, periodic):
    c = compare(periodic, paper_params(), CFG, transient_s=10.0)
    path = save_comparison(c, tmp_path / "c.json")
    doc = json.loads(path.read_text())
    assert doc["chaotic"] is False and doc["F_O"] == pytest.approx(c.F_O)
    assert set(doc["recording"]) >= {"K", "mean_crank_speed_rad_s", "n_sections", "steady_state"}
    with pytest.raises(RigError, match="exists"):
        save_comparison(c, path)
    figures = save_figures(plot_comparison(c), tmp_path)
    assert len(figures) == 5
    for fig in figures:
        assert mpimg.imread(fig).shape[0] > 100
    with pytest.raises(RigError, match="exists"):
        save_figures(plot_comparison(c), tmp_path)


def test_a_run_shorter_than_the_transient_is_refused(periodic):
    with pytest.raises(RigError, match="transient") as err:
        compare(periodic, paper_params(), CFG, transient_s=40.0)
    assert err.value.field == "transient_s"
