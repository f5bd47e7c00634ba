"""docs/protocol.md against the code: the claims a firmware author relies on.

Where the doc states something exact (the angle formula, the handshake's bytes, the
number formats, the link-budget table), the test reads it from the doc and checks it
against the code, so a change to either side that breaks the other fails here. The
devices are the simulated rig on real pseudo-terminals, with pyserial on the host side.
"""
from __future__ import annotations

import math
import re
import struct
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import AnalyticPlant, ScriptedPeer

from model.voltage import VoltageProfile
from rig.acquire import acquire, dry_run
from rig.config import EncoderAxis, SupplyConfig, load_rig_config
from rig.devices import DeviceError, EncoderDevice, Supply
from rig.protocol import (
    SAMPLE_DTYPE,
    SAMPLE_WIRE_LEN,
    FrameParser,
    crc32,
    encode_samples,
    link_budget_hz,
)
from rig.simdevice import SimRig

REPO = Path(__file__).resolve().parents[2]
DOC = (REPO / "docs" / "protocol.md").read_text()
BASE = load_rig_config(REPO / "rig" / "rig.toml")


class RecordingSimRig(SimRig):
    """The simulated rig, keeping every byte its two devices received from the host."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.encoder_bytes = bytearray()
        self.supply_bytes = bytearray()

    def _read(self, fd: int) -> bytes:
        data = super()._read(fd)
        if fd == self._enc_m:
            self.encoder_bytes += data
        elif fd == self._sup_m:
            self.supply_bytes += data
        return data


def _sim(**kw) -> RecordingSimRig:
    return RecordingSimRig(AnalyticPlant(), theta_axis=BASE.encoder.theta, phi_axis=BASE.encoder.phi, **kw)


def _cfg(sim, rate_hz: float = BASE.encoder.rate_hz):
    return replace(BASE, encoder=replace(BASE.encoder, port=sim.encoder_path, rate_hz=rate_hz),
                   supply=replace(BASE.supply, port=sim.supply_path))


def _doc_block(after: str) -> str:
    """The first fenced block of the doc after the text ``after``."""
    i = DOC.index(after)
    m = re.compile(r"^```[a-z]*\n(.*?)^```", re.DOTALL | re.MULTILINE).search(DOC, i)
    assert m is not None, f"no fenced block after {after!r} in docs/protocol.md"
    return m.group(1)


# ------------------------------------------------------------------ Sect. 1.4: counts to radians


def test_the_documented_angle_formula_is_the_conversion_of_the_code():
    # the formula exactly as the doc writes it, evaluated on a few counts
    m = re.search(r"`(angle_rad = [^`]+)`", DOC)
    assert m is not None, "docs/protocol.md states no `angle_rad = ...` formula"
    expr = m.group(1).split("=", 1)[1]
    counts = np.array([-4001, -1, 0, 1, 2047, 4000, 123456])
    for axis in (EncoderAxis(4000), EncoderAxis(4000, direction=-1, zero_offset_rad=0.4),
                 EncoderAxis(2048, direction=1, zero_offset_rad=-1.25)):
        names = {"direction": axis.direction, "counts": counts, "counts_per_rev": axis.counts_per_rev,
                 "zero_offset_rad": axis.zero_offset_rad, "pi": math.pi}
        doc_angle = eval(expr, {"__builtins__": {}}, names)
        assert np.allclose(axis.to_rad(counts), doc_angle, rtol=0, atol=1e-12), axis
    # the half count: count 0 reads half a count, direction and offset as documented
    axis = EncoderAxis(4000, direction=-1, zero_offset_rad=0.4)
    assert axis.to_rad(0) == pytest.approx(-math.pi / 4000 - 0.4, abs=1e-15)


# ------------------------------------------------------------------ Sect. 1.5: the handshake


def _handshake_regex() -> re.Pattern:
    """The doc's handshake block as a byte pattern: one command a line, '(repeated)' lines may repeat."""
    parts = []
    for line in _doc_block("**Handshake (host side).**").splitlines():
        command, _, comment = line.partition("  ")
        command = command.strip()
        if not command:
            continue
        assert command.endswith(r"\n"), f"handshake line {line!r}: no \\n"
        text = re.escape(command[:-2].encode()).replace(rb"<hz>", rb"(?P<hz>[^\n]+)")
        parts.append(b"(?:" + text + b"\n)" + (b"+" if "repeated" in comment else b""))
    return re.compile(b"".join(parts))


@pytest.mark.parametrize("rate_hz, sent", [(3124.0, "3124"), (3124.5, "3124.5"), (1 / 3, "0.333333333")])
def test_the_host_sends_the_documented_handshake_bytes_and_rate_format(rate_hz, sent):
    with _sim() as sim, EncoderDevice(_cfg(sim, rate_hz).encoder) as enc:
        info = enc.info  # RATE? was answered: the device has read every line sent
    received = bytes(sim.encoder_bytes)
    m = _handshake_regex().fullmatch(received)
    assert m is not None, f"the host sent {received!r}, not the handshake of docs/protocol.md 1.5"
    assert m.group("hz") == sent.encode() == f"{rate_hz:.9g}".encode()
    assert b"*IDN?" not in received and b"START" not in received
    assert info.rate_hz == float(sent) and info.warnings == ()


def test_a_dry_run_sets_the_rate_and_switches_nothing_on():
    with _sim(rate_hz=3124.0) as sim:
        report = dry_run(_cfg(sim, 3000.5), VoltageProfile.step(-9.0), 1.0)
        time.sleep(0.05)
        assert sim.rate_hz == 3000.5 and report.encoder.rate_hz == 3000.5  # the rate is configured ...
        assert not sim.supply.output and sim.supply.setpoint_V == 0.0  # ... nothing is switched on
        enc, sup = bytes(sim.encoder_bytes), bytes(sim.supply_bytes)
    assert b"RATE 3000.5\n" in enc and b"START" not in enc
    assert sup == b"*IDN?\n"  # no VOLT, no OUTP


# ------------------------------------------------------------------ a device that rounds the rate


def test_a_device_that_rounds_the_rate_is_warned_about_and_its_rate_is_used():
    with _sim(round_rate=True) as sim, EncoderDevice(_cfg(sim, 3124.0).encoder) as enc:
        info = enc.info
        enc.start()
        time.sleep(0.2)
        enc.stop()
        chunks = []
        while (c := enc.read_chunk(timeout_s=0)) is not None:
            chunks.append(c)
    assert info.rate_hz == 3125.0  # 1 MHz / 320, what RATE? said
    assert len(info.warnings) == 1 and "\n" not in info.warnings[0]
    assert "3124" in info.warnings[0] and "3125" in info.warnings[0]
    ticks = np.concatenate([c.frames.ticks for c in chunks])
    seq = np.concatenate([c.frames.seq for c in chunks])
    assert len(ticks) > 100 and np.array_equal(np.diff(ticks), 320 * np.diff(seq))  # the device's clock


def test_a_recording_from_a_rounding_device_has_the_device_rate(tmp_path):
    said = []
    with _sim(round_rate=True, speed=4.0) as sim:
        result = acquire(_cfg(sim, 3124.0), VoltageProfile.step(-3.0), 0.2, tmp_path / "r.h5", notify=said.append)
    import tomllib

    from pipeline.data.recording import read_recording

    rec = read_recording(result.path)
    assert result.status == "complete" and rec.meta.sample_rate_hz == 3125.0
    # the warning is said as the run starts and stays with the recording
    (warning,) = [line for line in said if line.startswith("warning:")]
    assert "3124" in warning and "3125" in warning
    assert tomllib.loads(rec.meta.devices)["encoder"]["warnings"] == [warning.removeprefix("warning: ")]
    periods = rec.time_s * 3125.0  # whole periods of the device's 320 ticks, not of 1e6 / 3124 ticks
    assert len(periods) > 100 and np.allclose(periods, np.round(periods), rtol=0, atol=1e-6)


@pytest.mark.parametrize("reply", ["nan", "0", "-3124", "inf"])
def test_an_impossible_rate_from_the_device_is_refused(reply):
    class Liar(RecordingSimRig):
        def _encoder_command(self, text, now):
            from rig.protocol import encode_reply

            return encode_reply(reply) if text == "RATE?" else super()._encoder_command(text, now)

    with (Liar(AnalyticPlant(), theta_axis=BASE.encoder.theta, phi_axis=BASE.encoder.phi) as sim,
          pytest.raises(DeviceError, match=r"unexpected answer from the encoder device: .*RATE\?")):
        EncoderDevice(_cfg(sim).encoder).open()


# ------------------------------------------------------------------ Sect. 1.3, 1.6: frames, gaps


def test_the_sample_layout_and_crc_are_as_documented():
    assert crc32(b"123456789") == 0xCBF43926
    assert SAMPLE_WIRE_LEN == 21
    offsets = {name: SAMPLE_DTYPE.fields[name][1] for name in SAMPLE_DTYPE.names}
    assert offsets == {"type": 0, "seq": 1, "ticks": 3, "theta": 7, "phi": 11, "crc": 15}
    from rig.protocol import cobs_decode

    wire = encode_samples([7], [2**32 - 5], [-2], [123456])[0].tobytes()
    assert wire[-1] == 0 and 0 not in wire[:-1]
    payload = cobs_decode(wire[:-1])
    kind, seq, ticks, theta, phi, crc = struct.unpack("<BHIiiI", payload)
    assert (kind, seq, ticks, theta, phi) == (1, 7, 2**32 - 5, -2, 123456) and crc == crc32(payload[:15])


def test_frames_lost_before_the_first_good_one_are_lost_frames_and_one_gap():
    def frames(seq):
        seq = np.asarray(seq)
        return encode_samples(seq, 1000 + 320 * seq, seq, -seq).tobytes()

    parser = FrameParser(tick_hz=1e6, rate_hz=3125.0, first_seq=0)  # as EncoderDevice.new_parser makes it
    f = parser.feed(frames(range(5, 10)))
    assert (f.counts.lost_frames, f.counts.gaps, f.counts.frames_ok) == (5, 1, 5)
    assert list(f.seq) == [5, 6, 7, 8, 9] and f.t_s[0] == 0.0  # time starts at the first frame received
    f = parser.feed(frames([10, 12]))  # and a gap between two received frames
    assert (f.counts.lost_frames, f.counts.gaps) == (1, 1)
    clean = FrameParser(tick_hz=1e6, rate_hz=3125.0, first_seq=0).feed(frames(range(5)))
    assert (clean.counts.lost_frames, clean.counts.gaps) == (0, 0)


# ------------------------------------------------------------------ Sect. 1.1: the link budget


def test_the_link_budget_table_is_what_the_config_loader_checks():
    table = re.findall(r"^\| \**([\d ]+)\** \| ([\d ]+) Hz \| \**([\d ]+) Hz\**", DOC, re.MULTILINE)
    assert len(table) >= 5, "no link budget table in docs/protocol.md 1.1"
    for baud, full, accepted in table:
        baud, full, accepted = (int(x.replace(" ", "")) for x in (baud, full, accepted))
        assert full == round(link_budget_hz(baud, 1.0)) and accepted == round(link_budget_hz(baud)), baud


# ------------------------------------------------------------------ Sect. 2.2: the supply's numbers


def _supply(port, polarity="bipolar"):
    lo, hi = (-12.0, 12.0) if polarity == "bipolar" else (-12.0, 0.0)
    return Supply(SupplyConfig(port=port, u_min_V=lo, u_max_V=hi, slew_V_per_s=20.0, polarity=polarity,
                               reply_timeout_s=0.5))


IDN = ("*IDN?", "ACME,PSU,1,1.0")
NO_ERROR = ("SYST:ERR?", '0,"No error"')


@pytest.mark.parametrize("reply, value", [("-9.000", -9.0), ("-9", -9.0), ("-9.0E+00", -9.0), ("-9.12345", -9.12345),
                                          ("  0.5 ", 0.5), ("-0.000", 0.0)])
def test_volt_replies_the_host_reads(reply, value):
    with ScriptedPeer([IDN, ("VOLT?", reply)]) as peer:
        with _supply(peer.path) as sup:
            assert sup.voltage_V() == value
        peer.check()


@pytest.mark.parametrize("reply", ["-9.000V", "-9,000", "VOLT -9.000", "nan", "inf"])
def test_volt_replies_the_host_refuses(reply):
    with ScriptedPeer([IDN, ("VOLT?", reply)]) as peer:
        with _supply(peer.path) as sup, pytest.raises(DeviceError, match="unexpected answer to VOLT"):
            sup.voltage_V()
        peer.check()


def test_volt_is_sent_with_three_decimals_and_negative_zero_with_a_negative_polarity():
    pairs = [IDN, ("VOLT -9.000", None), NO_ERROR, ("VOLT 0.333", None), NO_ERROR]
    with ScriptedPeer(pairs) as peer:
        with _supply(peer.path) as sup:
            sup.set_voltage(-9.0)
            sup.set_voltage(1 / 3)
        peer.check()
    with ScriptedPeer([IDN, ("VOLT -0.000", None), NO_ERROR, ("VOLT 9.000", None), NO_ERROR]) as peer:
        with _supply(peer.path, "negative") as sup:
            sup.set_voltage(0.0)  # setpoint -u = -0.0
            sup.set_voltage(-9.0)
        peer.check()
