"""rig/rig.toml (the shipped template): loading, checks that name the file and the key, counts to radians."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from model.errors import RigError
from rig.config import EncoderAxis, load_rig_config

REPO = Path(__file__).resolve().parents[2]
SHIPPED = (REPO / "rig" / "rig.toml").read_text()


def test_the_shipped_config_loads():
    cfg = load_rig_config(REPO / "rig" / "rig.toml")
    assert cfg.encoder.rate_hz == 3124.0 and cfg.encoder.baud == 921600
    assert cfg.encoder.theta.counts_per_rev > 0 and cfg.supply.u_min_V <= 0 <= cfg.supply.u_max_V
    assert cfg.to_dict()["supply"]["polarity"] in ("bipolar", "positive", "negative")


@pytest.mark.parametrize(
    "old, new, field, words",
    [
        ("counts_per_rev = 4000         # counts per revolution (quad", "counts_per_rev = -4  #", "encoder.theta.counts_per_rev", "> 0"),
        ("direction = 1                 # +1 or -1: the sign", "direction = 2 #", "encoder.theta.direction", "1 or -1"),
        ('port = "/dev/ttyUSB1"', "port = 5", "supply.port", "a string"),
        ("u_min_V = -12.0", 'u_min_V = "low"', "supply.u_min_V", "a number"),
        ("u_max_V = 12.0", "u_max_V = -13.0", "supply.u_max_V", ">= u_min_V"),
        ('polarity = "bipolar"', 'polarity = "negative"', "supply.u_max_V", "<= 0 V"),
        ('polarity = "bipolar"', 'polarity = "reversed"', "supply.polarity", "one of"),
        ("baud = 921600", "baud = 115200", "encoder.rate_hz", "baud link"),
        ("slew_V_per_s = 20.0", "slew_rate = 20.0", "supply.slew_rate", "unknown key"),
        ("slew_V_per_s = 20.0", "", "supply.slew_V_per_s", "missing"),
    ],
)
def test_a_bad_value_names_the_file_and_the_key(tmp_path, old, new, field, words):
    assert old in SHIPPED
    path = tmp_path / "rig.toml"
    path.write_text(SHIPPED.replace(old, new, 1))
    with pytest.raises(RigError) as info:
        load_rig_config(path)
    assert info.value.path == str(path) and info.value.field == field
    assert words in info.value.reason


def test_broken_toml_and_missing_file(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text("[encoder\nport = 1")
    with pytest.raises(RigError, match="not valid TOML") as info:
        load_rig_config(path)
    assert info.value.path == str(path)
    with pytest.raises(RigError, match="no such file"):
        load_rig_config(tmp_path / "nope.toml")


def test_counts_to_radians():
    axis = EncoderAxis(counts_per_rev=4000, direction=-1, zero_offset_rad=0.25)
    half = axis.resolution_rad / 2
    assert axis.to_rad(0) == pytest.approx(-half - 0.25)  # count 0 spans [0, 1) steps: read at its middle
    assert axis.to_rad(-1000) == pytest.approx(math.pi / 2 - half - 0.25)  # a quarter turn the other way
    angles = np.linspace(-30, 30, 10001)  # several turns: theta is unwrapped
    for ax in (axis, EncoderAxis(4000, direction=1, zero_offset_rad=-0.1)):
        err = angles - ax.to_rad(ax.to_counts(angles))
        # a counter steps at each edge; read at the middle of the count the error is at most half
        # a count and averages to zero
        assert np.max(np.abs(err)) <= half * (1 + 1e-9)
        assert abs(np.mean(err)) < 0.02 * half


def test_supply_limits_and_polarity(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(SHIPPED.replace('polarity = "bipolar"', 'polarity = "negative"').replace("u_max_V = 12.0", "u_max_V = 0.0"))
    s = load_rig_config(path).supply
    assert s.setpoint_V(-9.0) == 9.0 and s.motor_voltage_V(9.0) == -9.0
    for u, field in ((0.5, "supply.u_max_V"), (-12.5, "supply.u_min_V")):
        with pytest.raises(RigError) as info:
            s.setpoint_V(u)
        assert info.value.field == field and info.value.path == str(path)
