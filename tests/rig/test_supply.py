"""The supply driver, PyMeasure style: against scripted (sent, reply) pairs on a real pty.

Then against the simulated supply of rig.simdevice, including its fault.
"""
from __future__ import annotations

import time

import pytest
from conftest import AnalyticPlant, ScriptedPeer

from model.errors import RigError
from rig.config import SupplyConfig
from rig.devices import DeviceError, Supply, SupplyError
from rig.simdevice import Faults, SimRig

IDN = ("*IDN?", "ACME,PS-3005,SN42,2.1")
NO_ERROR = ("SYST:ERR?", '0,"No error"')


def _cfg(port, polarity="bipolar", u_min=-12.0, u_max=12.0, slew=20.0, timeout=1.0):
    return SupplyConfig(port=port, u_min_V=u_min, u_max_V=u_max, slew_V_per_s=slew, polarity=polarity,
                        reply_timeout_s=timeout, source="configs/rig.toml")


def test_identity_voltage_output_and_readback():
    script = [
        IDN,
        ("VOLT -9.250", None), NO_ERROR,
        ("VOLT?", "-9.250"),
        ("OUTP ON", None), NO_ERROR,
        ("OUTP?", "1"),
        ("OUTP OFF", None), NO_ERROR,
    ]
    with ScriptedPeer(script) as peer:
        with Supply(_cfg(peer.path)) as sup:
            assert sup.identity == "ACME,PS-3005,SN42,2.1"
            sup.set_voltage(-9.25)
            assert sup.voltage_V() == -9.25 and sup.u_V == -9.25
            sup.set_output(True)
            assert sup.output_on()
            sup.set_output(False)
        peer.check()


def test_a_voltage_beyond_the_limits_is_refused_before_anything_is_sent():
    with ScriptedPeer([IDN]) as peer:
        with Supply(_cfg(peer.path)) as sup:
            for u, field in ((-12.5, "supply.u_min_V"), (13.0, "supply.u_max_V")):
                with pytest.raises(RigError) as info:
                    sup.set_voltage(u)
                assert info.value.field == field and info.value.path == "configs/rig.toml"
            with pytest.raises(RigError):
                sup.ramp_to(-20.0)
        peer.check()  # nothing but *IDN? went out


def test_negative_polarity_sends_the_mirrored_setpoint():
    script = [IDN, ("VOLT 9.000", None), NO_ERROR, ("VOLT?", "9.000")]
    with ScriptedPeer(script) as peer:
        with Supply(_cfg(peer.path, polarity="negative", u_max=0.0)) as sup:
            sup.set_voltage(-9.0)
            assert sup.voltage_V() == -9.0
            with pytest.raises(RigError) as info:
                sup.set_voltage(1.0)
            assert info.value.field == "supply.u_max_V"
        peer.check()


def test_errors_in_the_queue_raise_with_their_codes():
    script = [
        IDN,
        ("OUTP ON", None),
        ("SYST:ERR?", '-221,"Settings conflict"'),
        ("SYST:ERR?", '301,"Output protection tripped"'),
        NO_ERROR,
    ]
    with ScriptedPeer(script) as peer:
        with Supply(_cfg(peer.path)) as sup:
            with pytest.raises(SupplyError) as info:
                sup.set_output(True)
            assert info.value.errors == [(-221, "Settings conflict"), (301, "Output protection tripped")]
        peer.check()


@pytest.mark.parametrize("slew, held_s, sent", [
    # 100 V/s, a setpoint every 0.02 s: 2 V steps from the read-back 0 V to -5 V
    (100.0, 0.02, ("0.000", "-2.000", "-4.000", "-5.000")),
    # 20 V/s, a host held up for 1 s before each setpoint: steps of at most 20 V/s * 0.05 s, not one jump
    (20.0, 1.0, ("0.000", "-1.000", "-2.000", "-3.000")),
], ids=["on time", "late"])
def test_ramp_follows_the_slew_limit_and_a_late_ramp_does_not_jump(slew, held_s, sent):
    script = [IDN, ("VOLT?", "0.000")]
    for v in sent:
        script += [(f"VOLT {v}", None), NO_ERROR]
    clock = [0.0]
    with ScriptedPeer(script) as peer:
        with Supply(_cfg(peer.path, slew=slew)) as sup:
            sup.ramp_to(float(sent[-1]), dt_s=0.02, clock=lambda: clock[0],
                        sleep=lambda dt: clock.__setitem__(0, clock[0] + held_s))
            assert sup.u_V == float(sent[-1])
        peer.check()


def test_safe_off_goes_through_and_reports_the_errors():
    script = [IDN, ("VOLT 0.000", None), ("OUTP OFF", None), ("SYST:ERR?", '301,"Output protection tripped"'), NO_ERROR]
    with ScriptedPeer(script) as peer:
        with Supply(_cfg(peer.path, polarity="negative", u_max=0.0)) as sup:
            assert sup.safe_off() == [(301, "Output protection tripped")]
        peer.check()


def test_a_silent_port_gives_a_clear_error_at_the_deadline():
    with ScriptedPeer([("*IDN?", None)]) as peer:
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match="no reply to '\\*IDN\\?' within 0.3 s") as info:
            Supply(_cfg(peer.path, timeout=0.3)).open()
        assert 0.3 <= time.monotonic() - t0 < 1.5
        assert info.value.path == peer.path


def test_the_port_is_opened_exclusively():
    with ScriptedPeer([IDN]) as peer:
        with Supply(_cfg(peer.path)):
            with pytest.raises(DeviceError, match="cannot open"):
                Supply(_cfg(peer.path)).open()


def test_against_the_simulated_supply_and_its_fault():
    with SimRig(AnalyticPlant(), speed=1.0, faults=Faults(supply_error_after_s=0.3)) as sim:
        with Supply(_cfg(sim.supply_path)) as sup:
            assert sup.identity.startswith("PendulumRig,Supply-sim")
            sup.set_voltage(-6.0)
            sup.set_output(True)
            assert sup.voltage_V() == -6.0 and sup.output_on()
            time.sleep(0.05)
            assert sim.supply.motor_voltage_V == -6.0
            time.sleep(0.4)  # the supply trips 0.3 s after OUTP ON
            assert not sup.output_on() and sim.stats.supply_tripped
            with pytest.raises(SupplyError) as info:
                sup.check_errors()
            assert info.value.errors == [(301, "Output protection tripped")]
            with pytest.raises(SupplyError) as info:
                sup.set_output(True)  # refused while tripped
            assert info.value.errors[0][0] == -221
            assert sup.safe_off() == []  # 0 V and output off still go through
            assert sup.voltage_V() == 0.0 and sim.supply.motor_voltage_V == 0.0
        with Supply(_cfg(sim.supply_path, u_min=-50, u_max=50)) as sup:
            with pytest.raises(SupplyError) as info:
                sup.set_voltage(-40.0)  # beyond the simulated supply's own 30 V
            assert info.value.errors == [(-222, "Data out of range")]
