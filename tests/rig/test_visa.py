"""The supply over VISA: pyvisa-py's serial (ASRL) resource on the simulated supply's pty.

Real parts only: the simulated rig of rig.simdevice on pseudo-terminals, pyvisa with
the pyvisa-py backend, the driver as the acquisition uses it. USB-TMC and TCPIP
instruments are not here (no hardware); they differ only below pyvisa.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
import tty
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import AnalyticPlant

from model.errors import RigError
from model.voltage import VoltageProfile
from pipeline.data.recording import read_recording
from rig.acquire import acquire
from rig.config import SupplyConfig, load_rig_config, rig_config_from_toml
from rig.devices import DeviceError, Disconnected, Supply, SupplyError
from rig.simdevice import SimRig

REPO = Path(__file__).resolve().parents[2]
TEMPLATE = REPO / "rig" / "rig.toml"
SHIPPED = TEMPLATE.read_text()
BASE = load_rig_config(TEMPLATE)
PORT_LINE = next(line for line in SHIPPED.splitlines() if line.startswith('port = "/dev/ttyUSB1"'))  # the supply's


def asrl(path: str) -> str:
    """The VISA name of a serial port (pyvisa-py opens it through pyserial)."""
    return f"ASRL{path}::INSTR"


def visa_cfg(address, timeout=1.0, port=None, **kw) -> SupplyConfig:
    """A supply config on ``address`` (VISA) or ``port`` (serial), limits wider than the simulated supply's."""
    return SupplyConfig(port, u_min_V=-50.0, u_max_V=50.0, slew_V_per_s=100.0, reply_timeout_s=timeout,
                        visa_address=address, source="configs/rig.toml", **kw)


def session(sup: Supply) -> list:
    """The driver's whole repertoire, with what it returned at each step."""
    seen = [sup.identity]
    sup.set_voltage(-6.5)
    seen.append(sup.voltage_V())
    sup.set_output(True)
    seen.append(sup.output_on())
    with pytest.raises(SupplyError) as info:
        sup.set_voltage(-40.0)  # within the config's limits, beyond the simulated supply's 30 V
    seen.append(info.value.errors)
    sup.set_output(False)
    seen.append(sup.output_on())
    sup.set_output(True)
    seen.append(sup.safe_off())
    seen += [sup.voltage_V(), sup.output_on()]
    return seen


def test_the_same_commands_and_replies_as_over_the_serial_port():
    results = {}
    for link in ("serial", "visa"):
        with SimRig(AnalyticPlant(), speed=1.0) as sim:
            cfg = visa_cfg(asrl(sim.supply_path)) if link == "visa" else visa_cfg(None, port=sim.supply_path)
            with Supply(cfg) as sup:
                results[link] = (session(sup), list(sim.supply.commands))
                assert sim.supply.setpoint_V == 0.0 and not sim.supply.output  # safe_off ended at 0 V, off
    seen, commands = results["visa"]
    assert seen == [sim.supply.identity, -6.5, True, [(-222, "Data out of range")], False, [], 0.0, False]
    assert commands[:4] == ["*IDN?", "VOLT -6.500", "SYST:ERR?", "VOLT?"]
    assert commands[-5:] == ["VOLT 0.000", "OUTP OFF", "SYST:ERR?", "VOLT?", "OUTP?"]
    assert results["visa"] == results["serial"]


def test_the_supply_going_away_is_a_disconnect_naming_the_address():
    with SimRig(AnalyticPlant(), speed=1.0) as sim:
        sup = Supply(visa_cfg(asrl(sim.supply_path), timeout=0.3))
        sup.open()
    try:  # the simulated rig has closed its pseudo-terminals
        with pytest.raises(Disconnected) as info:
            sup.voltage_V()
    finally:
        sup.close()
    assert info.value.path == asrl(sim.supply_path) and "\n" not in str(info.value)


@pytest.fixture
def silent_pty():
    """A serial port nobody answers on."""
    master, slave = os.openpty()
    tty.setraw(slave)
    yield os.ttyname(slave)
    os.close(master)
    os.close(slave)


@pytest.mark.parametrize("address, words", [
    ("ASRL/dev/no-such-supply::INSTR", "cannot open the VISA resource: "),
    ("the supply on the bench", "cannot open the VISA resource: "),
    ("TCPIP::127.0.0.1::1::SOCKET", "refused"),
    ("silent", "no reply to '*IDN?' within 0.3 s"),
])
def test_a_wrong_visa_address_is_one_line_naming_it(address, words, silent_pty):
    address = asrl(silent_pty) if address == "silent" else address
    t0 = time.monotonic()
    with pytest.raises(DeviceError) as info:
        Supply(visa_cfg(address, timeout=0.3)).open()
    assert time.monotonic() - t0 < 2.0
    assert info.value.path == address and words in info.value.reason
    assert str(info.value).startswith(f"{address}: ") and "\n" not in str(info.value)


def test_a_missing_backend_or_pyvisa_is_one_line():
    with pytest.raises(DeviceError) as info:
        Supply(visa_cfg("ASRL/dev/ttyS0::INSTR", visa_backend="@no-such-backend")).open()
    assert "cannot load the VISA backend '@no-such-backend'" in info.value.reason and "\n" not in str(info.value)
    assert info.value.path == "ASRL/dev/ttyS0::INSTR"
    # Without pyvisa (an import that fails, as in an install without the visa extra) the
    # serial rig works and never imports it; a VISA address says what to install.
    code = (
        "import sys; sys.modules['pyvisa'] = None\n"
        "import rig.acquire, rig.cli\n"
        "from rig.config import load_rig_config, SupplyConfig\n"
        "from rig.devices import Supply, DeviceError\n"
        f"load_rig_config({str(TEMPLATE)!r})\n"
        "try:\n"
        "    Supply(SupplyConfig(None, -1.0, 1.0, 1.0, visa_address='TCPIP::192.168.1.5::INSTR')).open()\n"
        "except DeviceError as exc:\n"
        "    print(exc)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout == "TCPIP::192.168.1.5::INSTR: pyvisa is not installed: pip install 'pendulum-rig[visa]'\n"


def test_serial_use_does_not_import_pyvisa():
    code = ("import sys, rig.acquire, rig.cli\n"
            f"from rig.config import load_rig_config; load_rig_config({str(TEMPLATE)!r})\n"
            "print('pyvisa' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout == "False\n", r.stderr


@pytest.mark.parametrize("old, new, field, words", [
    (PORT_LINE, PORT_LINE + '\nvisa_address = "TCPIP::192.168.1.5::INSTR"', "supply.visa_address", "not both"),
    (PORT_LINE, "", "supply.port", "missing: set port (a serial port) or visa_address"),
    (PORT_LINE, 'visa_address = ""', "supply.visa_address", "must not be empty"),
    (PORT_LINE, PORT_LINE + '\nvisa_backend = "@py"', "supply.visa_backend", "only with visa_address"),
    (PORT_LINE, 'visa_address = "TCPIP::192.168.1.5::INSTR"\nvisa_read_termination = ";"',
     "supply.visa_read_termination", "must be one of"),
])
def test_the_config_needs_exactly_one_of_port_and_visa_address(tmp_path, old, new, field, words):
    assert old in SHIPPED
    path = tmp_path / "rig.toml"
    path.write_text(SHIPPED.replace(old, new, 1))
    with pytest.raises(RigError) as info:
        load_rig_config(path)
    assert info.value.path == str(path) and info.value.field == field and words in info.value.reason


def test_a_visa_config_loads_and_round_trips(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(SHIPPED.replace(PORT_LINE, 'visa_address = "TCPIP::192.168.1.5::INSTR"\n'
                                               'visa_write_termination = "\\r\\n"', 1))
    cfg = load_rig_config(path)
    s = cfg.supply
    assert (s.port, s.visa_address, s.visa_backend) == (None, "TCPIP::192.168.1.5::INSTR", "@py")
    assert (s.visa_read_termination, s.visa_write_termination, s.address) == ("\n", "\r\n", s.visa_address)
    assert rig_config_from_toml(cfg.to_toml(), str(path)) == cfg and "port" not in cfg.to_toml().split("[supply]")[1]
    # a config built in code cannot name both links either (a VISA config given a simulated port)
    with pytest.raises(RigError) as info:
        replace(s, port="/dev/pts/9")
    assert info.value.field == "supply.visa_address" and info.value.path == str(path)


def test_an_acquisition_with_the_supply_over_visa(tmp_path):
    out = tmp_path / "run.h5"
    with SimRig(AnalyticPlant(), theta_axis=BASE.encoder.theta, phi_axis=BASE.encoder.phi, speed=2.0) as sim:
        cfg = replace(BASE, encoder=replace(BASE.encoder, port=sim.encoder_path),
                      supply=replace(BASE.supply, port=None, visa_address=asrl(sim.supply_path)))
        result = acquire(cfg, VoltageProfile.step(-6.0), 1.0, out, clock_ratio=sim.speed)
        assert result.status == "complete" and result.supply_safe, result.message
        assert sim.supply.motor_voltage_V == 0.0 and not sim.supply.output
        sent = [float(c.split()[1]) for c in sim.supply.commands if c.startswith("VOLT ")]
        assert min(sent) == -6.0 and sent[-1] == 0.0 and "OUTP ON" in sim.supply.commands
        frames_sent = sim.stats.frames_sent
    rec = read_recording(out)
    assert rec.meta.status == "complete" and len(rec) == frames_sent
    assert rec.voltage_V.min() == -6.0 and rec.voltage_V[-1] == 0.0
    changes = rec.voltage_V[np.r_[0, np.flatnonzero(np.diff(rec.voltage_V)) + 1]]
    assert list(changes) == sent[:len(changes)]  # the setpoints as the supply received them over VISA
    assert rig_config_from_toml(rec.meta.config).supply.visa_address == asrl(sim.supply_path)


def test_the_simulated_rig_takes_the_place_of_a_supply_configured_over_visa(tmp_path):
    from rig.acquire import simulated_rig

    cfg = replace(BASE, supply=replace(BASE.supply, port=None, visa_address="TCPIP::192.168.1.5::INSTR"))
    with simulated_rig(cfg) as (sim, sim_cfg):
        assert (sim_cfg.supply.port, sim_cfg.supply.visa_address) == (sim.supply_path, None)
        with Supply(sim_cfg.supply) as sup:
            assert "Supply-sim" in sup.identity
