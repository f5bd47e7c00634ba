"""The encoder driver against the simulated rig, through real pseudo-terminals.

The plant behind the simulated rig is analytic (conftest.AnalyticPlant), so the
angles received can be checked against closed-form motion at the device's sample
times, and the faults the simulator injected against what the parser counted.
"""
from __future__ import annotations

import os
import threading
import time
import tty

import numpy as np
import pytest
from conftest import AnalyticPlant

from model.errors import RigError
from rig.config import EncoderAxis, EncoderConfig, SupplyConfig
from rig.devices import DeviceError, Disconnected, EncoderDevice, Supply
from rig.protocol import REPLY, FrameParser, Frames
from rig.simdevice import Faults, SimRig

THETA = EncoderAxis(4000, direction=-1, zero_offset_rad=0.4)
PHI = EncoderAxis(2048)


def _cfg(port, rate_hz=3124.0, baud=921600, theta=THETA, phi=PHI, hello_timeout_s=2.0):
    return EncoderConfig(port=port, theta=theta, phi=phi, baud=baud, rate_hz=rate_hz,
                         hello_timeout_s=hello_timeout_s, reply_timeout_s=1.0, source="configs/rig.toml")


def _sim(plant=None, **kw):
    return SimRig(plant or AnalyticPlant(), theta_axis=THETA, phi_axis=PHI, **kw)


def _stream(enc: EncoderDevice, duration_s: float):
    """Stream for ``duration_s`` wall time; returns the chunks up to STOP's OK."""
    enc.start()
    time.sleep(duration_s)
    enc.stop()
    chunks = []
    while (c := enc.read_chunk(timeout_s=0)) is not None:
        chunks.append(c)
    return chunks


def _all_frames(chunks) -> Frames:
    return Frames.concat([c.frames for c in chunks])


def test_handshake_and_queries():
    with _sim() as sim, EncoderDevice(_cfg(sim.encoder_path)) as enc:
        info = enc.info
        assert info.identity.startswith("PendulumRig,EncoderDAQ-sim") and info.version == (1, 0)
        assert info.counts_per_rev == (4000, 2048) and info.tick_hz == 1_000_000 and info.rate_hz == 3124.0
        assert sim.encoder_commands[:2] == ["STOP", "HELLO"]
        with pytest.raises(DeviceError, match="refused: ERR unknown command"):
            enc.query("FOO?")


def test_the_handshake_waits_for_a_late_device_with_a_deadline():
    sim = _sim()
    threading.Timer(0.6, sim.start).start()  # the device "boots" 0.6 s after the port opens
    try:
        t0 = time.monotonic()
        with EncoderDevice(_cfg(sim.encoder_path)) as enc:
            assert 0.5 < time.monotonic() - t0 < 1.5 and enc.info.version == (1, 0)
    finally:
        time.sleep(0.1)
        sim.stop()


def test_a_silent_port_fails_at_the_deadline():
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match="no hello from the encoder device within 0.5 s") as info:
            EncoderDevice(_cfg(os.ttyname(slave), hello_timeout_s=0.5)).open()
        assert 0.5 <= time.monotonic() - t0 < 1.5
        assert info.value.path == os.ttyname(slave)
    finally:
        os.close(master)
        os.close(slave)


def test_a_resolution_that_differs_from_the_config_names_the_key():
    with _sim() as sim:
        with pytest.raises(RigError) as info:
            EncoderDevice(_cfg(sim.encoder_path, theta=EncoderAxis(8000))).open()
        assert info.value.field == "encoder.theta.counts_per_rev" and "reports 4000" in info.value.reason


def test_streaming_at_3124_hz_matches_the_plant_to_a_count():
    # within one count (an incremental counter) plus the tick rounding (0.5 us at < 10 rad/s)
    plant = AnalyticPlant()
    with _sim(plant, tick_start=2**32 - 700_000) as sim, EncoderDevice(_cfg(sim.encoder_path)) as enc:
        chunks = _stream(enc, 1.2)
        f = _all_frames(chunks)
    c = f.counts
    assert c.lost_frames == c.crc_failures == c.garbage_bytes == 0
    assert c.frames_ok == sim.stats.frames_sent == len(f) > 0.9 * 1.2 * 3124
    assert np.array_equal(f.seq, np.arange(len(f)))
    assert f.ticks[-1] > 2**32  # the tick clock wrapped during the run
    dt = np.diff(f.t_s)
    assert np.all(np.abs(dt - 1 / 3124) <= 1e-6)  # the device's spacing, to a tick
    # the angles, converted with the config's axes, are the plant's to within a count
    t_dev = sim.sample_time_s(f.ticks)
    theta = THETA.to_rad(f.theta_counts)
    phi = PHI.to_rad(f.phi_counts)
    assert np.max(np.abs(theta - plant.theta_exact_unpowered(t_dev))) < THETA.resolution_rad + 1e-5
    assert np.max(np.abs(phi - plant.phi_exact(t_dev))) < PHI.resolution_rad + 1e-5
    # the raw bytes of the chunks parse again to the same frames (what `rig recover` needs)
    again = enc.new_parser().feed(b"".join(ch.raw for ch in chunks))
    assert np.array_equal(again.seq, f.seq) and np.array_equal(again.theta_counts, f.theta_counts)
    assert again.counts == c
    assert [m.text for m in f.messages if m.kind == REPLY] == ["OK", "OK"]  # START, STOP
    # reads come in chunks, not frame by frame
    assert np.median([len(ch.frames) for ch in chunks]) > 20


def test_injected_faults_are_counted_exactly():
    faults = Faults(garbage_prob=0.01, corrupt_prob=0.01, drop_prob=0.01, seed=7)
    with _sim(speed=5.0, faults=faults) as sim, EncoderDevice(_cfg(sim.encoder_path)) as enc:
        f = _all_frames(_stream(enc, 1.0))
    s, c = sim.stats, f.counts
    assert s.frames_corrupted > 10 and s.frames_dropped > 10 and s.garbage_bytes > 100
    assert c.frames_ok == s.frames_sent
    assert c.crc_failures == s.frames_corrupted
    assert c.garbage_bytes == s.garbage_bytes
    assert c.lost_frames == s.frames_dropped + s.frames_corrupted
    assert f.seq[-1] + 1 == s.frames_sent + s.frames_dropped + s.frames_corrupted


def test_a_pause_is_a_stall_and_a_gap():
    with _sim(speed=2.0, faults=Faults(pause_at_s=0.4, pause_s=0.6)) as sim, EncoderDevice(_cfg(sim.encoder_path)) as enc:
        chunks = _stream(enc, 1.0)
    f = _all_frames(chunks)
    assert f.counts.lost_frames == sim.stats.frames_paused == pytest.approx(0.6 * 3124, abs=2)
    assert f.counts.gaps == 1
    gap = np.argmax(np.diff(f.t_s))
    assert np.diff(f.t_s)[gap] == pytest.approx(0.6, abs=2e-3) and np.diff(f.seq)[gap] - 1 == f.counts.lost_frames
    arrivals = np.array([ch.host_time_s for ch in chunks if len(ch.frames)])
    assert np.max(np.diff(arrivals)) > 0.2  # 0.3 s of wall time without data


def test_a_disconnect_raises_after_everything_sent_was_received():
    with _sim(faults=Faults(disconnect_after_s=0.5)) as sim:
        enc = EncoderDevice(_cfg(sim.encoder_path))
        enc.open()
        enc.start()
        chunks = []
        with pytest.raises(Disconnected, match="went away") as info:
            deadline = time.monotonic() + 3
            while time.monotonic() < deadline:
                if (c := enc.read_chunk(timeout_s=0.5)) is not None:
                    chunks.append(c)
        assert info.value.path == sim.encoder_path and sim.stats.disconnected
        with pytest.raises(Disconnected):
            enc.read_chunk()  # it stays disconnected
        with pytest.raises(Disconnected):
            enc.query("STOP")
        enc.close()
    f = _all_frames(chunks)
    assert f.counts.frames_ok == sim.stats.frames_sent == pytest.approx(0.5 * 3124, abs=2)
    assert f.counts.lost_frames == 0


def test_the_supply_drives_the_plant():
    plant = AnalyticPlant(omega0=0.0, tau_s=0.1, gain=0.8)
    with _sim(plant, speed=2.0) as sim, EncoderDevice(_cfg(sim.encoder_path)) as enc:
        with Supply(SupplyConfig(sim.supply_path, u_min_V=-12.0, u_max_V=12.0, slew_V_per_s=100.0)) as sup:
            sup.set_voltage(-9.0)
            sup.set_output(True)
            f = _all_frames(_stream(enc, 0.6))  # 1.2 s of device time: 12 time constants
            sup.safe_off()
    t, theta = f.t_s, THETA.to_rad(f.theta_counts)
    late = t > t[-1] - 0.2
    speed = np.polyfit(t[late], theta[late], 1)[0]
    assert speed == pytest.approx(0.8 * -9.0, rel=1e-3)
    (t_on, u_on), (t_off, u_off) = sim.voltage_log[1:]
    assert (u_on, u_off) == (-9.0, 0.0)
    # a command takes effect at a plant block's start, within two blocks of device time
    assert t_on < sim.sample_time_s(f.ticks[0]) + 2 * sim.block_s
    assert sim.sample_time_s(f.ticks[-1]) < t_off


def test_rates_beyond_3124_hz_and_the_link_budget():
    with _sim(baud=2_000_000) as sim, EncoderDevice(_cfg(sim.encoder_path, rate_hz=8000.0, baud=2_000_000)) as enc:
        assert enc.info.rate_hz == 8000.0
        f = _all_frames(_stream(enc, 0.4))
    assert f.counts.lost_frames == 0 and np.allclose(np.diff(f.t_s), 1 / 8000, atol=1e-6)
    with _sim(baud=921600) as sim:  # the device's own link cannot carry 8 kHz
        with pytest.raises(DeviceError, match="RATE 8000' refused: ERR rate out of range"):
            EncoderDevice(_cfg(sim.encoder_path, rate_hz=8000.0, baud=2_000_000)).open()


def test_a_host_that_does_not_read_loses_frames_the_device_counts():
    import serial

    with _sim(speed=3.0) as sim:
        port = serial.Serial(sim.encoder_path, timeout=0.05, exclusive=True)
        port.write(b"START\n")
        time.sleep(2.0)  # not reading: the pty fills, then the device's buffer (3 x 64 kB at 3 x real time)
        raw = b""
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:  # reading again: the stream goes on after a gap
            raw += port.read(1 << 16)
        port.write(b"STOP\n")
        while chunk := port.read(1 << 16):
            raw += chunk
        port.close()
    f = FrameParser(1e6, 3124.0).feed(raw)
    assert sim.stats.frames_overflowed > 0
    assert f.counts.frames_ok == sim.stats.frames_sent
    assert f.counts.lost_frames == sim.stats.frames_overflowed
    assert [m.text for m in f.messages] == ["OK", "OK"]
