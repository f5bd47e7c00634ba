"""pipeline.data.noise: the encoder's quantum and the white noise of a recorded angle, from the data alone."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.data.noise import detect_step, hf_power, measure, white_noise_sigma


def motion(rate_hz: float, duration_s: float = 20.0, kind: str = "pendulum") -> np.ndarray:
    """A smooth angle, rad: a pendulum's swing of slowly varying amplitude, or a crank turning at a varying speed."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    if kind == "pendulum":
        return 0.8 * (1 + 0.5 * np.sin(0.3 * t)) * np.sin(2 * math.pi * 1.21 * t + 0.2 * np.sin(0.7 * t))
    return -9.0 * t - 1.5 * np.sin(2 * math.pi * 0.9 * t) - math.pi / 2


CASES = [(rate, cpr, kind) for rate in (500.0, 3124.0, 10000.0) for cpr in (1000, 4096, 10000)
         for kind in ("pendulum", "crank")]


@pytest.mark.parametrize("rate_hz, cpr, kind", CASES)
def test_the_step_of_quantised_data_is_found_and_white_noise_is_not_taken_for_it(rate_hz, cpr, kind):
    x = motion(rate_hz, 10.0, kind)
    q = 2 * math.pi / cpr
    rng = np.random.default_rng(3)
    for sigma in (0.0, 0.3 * q, 2.0 * q):
        assert detect_step(measure(x, q, sigma, rng)) == pytest.approx(q, rel=1e-6)
    assert detect_step(x + 1e-4 * rng.standard_normal(x.size)) is None
    assert detect_step(measure(x, q, 0.0) + 3e-4 * rng.standard_normal(x.size)) is None  # noise after the encoder


def test_a_step_printed_to_six_figures_in_a_csv_is_still_found():
    q = 2 * math.pi / 2000
    x = measure(motion(1000.0), q, 0.0)
    printed = np.array([float(f"{v:.6g}") for v in x])
    assert detect_step(printed) == pytest.approx(q, rel=1e-4)


@pytest.mark.parametrize("rate_hz, cpr, kind", CASES)
def test_white_noise_is_recovered_on_quantised_and_unquantised_data(rate_hz, cpr, kind):
    x = motion(rate_hz, 20.0, kind)
    q = 2 * math.pi / cpr
    rng = np.random.default_rng(11)
    for sigma in (0.5 * q, 2.0 * q, 3e-4):
        if sigma < 0.3 * q:
            continue  # below a third of a step the power cannot tell noise from none: tested below
        got = white_noise_sigma(measure(x, q, sigma, rng), x, q, seed=5)
        assert got == pytest.approx(sigma, rel=0.1), (sigma / q, got / q)
    noisy = x + 3e-4 * rng.standard_normal(x.size)
    assert white_noise_sigma(noisy, x, None) == pytest.approx(3e-4, rel=0.05)


@pytest.mark.parametrize("rate_hz, cpr", [(500.0, 1000), (3124.0, 4096), (10000.0, 10000)])
def test_quantisation_alone_is_not_read_as_much_white_noise(rate_hz, cpr):
    """The old estimator (a median of differences) read a quantised signal as no noise at all, and a
    quantised signal with sub-step noise as none either; the power matching gives at most a quarter
    of a step of white noise where there is none (the largest sigma that matches: docs/diagnose.md)."""
    q = 2 * math.pi / cpr
    for kind in ("pendulum", "crank"):
        x = motion(rate_hz, 20.0, kind)
        assert white_noise_sigma(measure(x, q, 0.0), x, q) <= 0.25 * q
        # whatever sigma comes out, the re-measured series has the recording's power, within 10 %
        rec = measure(x, q, 0.0)
        s = white_noise_sigma(rec, x, q, seed=2)
        assert hf_power(measure(x, q, s, np.random.default_rng(9))) == pytest.approx(hf_power(rec), rel=0.1)


def test_rig_import_states_or_finds_the_encoder_step(tmp_path):
    from typer.testing import CliRunner

    from pipeline.data.recording import read_recording
    from rig.cli import app

    q = 2 * math.pi / 2000
    t = np.arange(0.0, 3.0, 1e-3)
    theta, phi = measure(-9.0 * t - math.pi / 2, q, 0.0), measure(motion(1000.0, 3.0), q, 0.0)
    csv = tmp_path / "other-daq.csv"
    csv.write_text("time_s,theta_rad,phi_rad,voltage_V\n"
                   + "".join(f"{a:.6f},{b:.9g},{c:.9g},-8.0\n" for a, b, c in zip(t, theta, phi)))
    found = CliRunner().invoke(app, ["import", str(csv), str(tmp_path / "a.h5")])
    assert found.exit_code == 0, found.output
    assert found.output.count("2 pi / 2000 (found in the data") == 2
    assert read_recording(tmp_path / "a.h5").meta.encoder is None  # found is not stated: nothing written as fact
    stated = CliRunner().invoke(app, ["import", str(csv), str(tmp_path / "b.h5"), "--counts-per-rev", "2000,4096"])
    assert stated.exit_code == 0, stated.output
    enc = read_recording(tmp_path / "b.h5").meta.encoder
    assert (enc.theta_counts_per_rev, enc.phi_counts_per_rev) == (2000, 4096)
    bad = CliRunner().invoke(app, ["import", str(csv), str(tmp_path / "c.h5"), "--counts-per-rev", "-5"])
    assert bad.exit_code == 2 and "--counts-per-rev" in bad.output and not (tmp_path / "c.h5").exists()
