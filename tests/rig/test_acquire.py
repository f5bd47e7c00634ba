"""`rig acquire`, `rig recover` and `rig replay` through real pseudo-terminals.

The devices are the simulated rig of rig.simdevice (in this process, so that the
tests can look at what it sent and what its supply did, or in a child process for
`--sim`). References are independent of the acquisition code: a direct simulation of
the same model driven by the voltage the simulated supply applied
(SimRig.voltage_profile), closed-form motion for the analytic plant, the faults the
simulator counted, the commands the simulated devices received.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import AnalyticPlant, ctrl_c_as_at_a_terminal, exit_after_ctrl_c

from model.errors import RigError
from model.integrate import simulate
from model.params import paper_params, params_to_toml
from model.voltage import VoltageProfile
from pipeline.data.recording import PARTIAL_SUFFIX, read_recording
from rig.acquire import (EXIT_CODES, DeviceClock, acquire, dry_run, load_truth, longest_slew_step_s,
                         rawlog_path, recording_from_rawlog, recover, truth_path)
from rig.config import load_rig_config, rig_config_from_toml
from rig.rawlog import CHUNK, EVENT, RawLogWriter, read_rawlog
from rig.replay import ReplayRig
from rig.simdevice import Faults, ModelPlant, SimRig

REPO = Path(__file__).resolve().parents[2]
BASE = load_rig_config(REPO / "rig" / "rig.toml")
AXIS = BASE.encoder.theta
RATE = BASE.encoder.rate_hz
SERIES = ("time_s", "theta_rad", "phi_rad", "voltage_V", "theta_counts", "phi_counts")


def sim_rig(plant=None, **kw) -> SimRig:
    return SimRig(plant or AnalyticPlant(), theta_axis=BASE.encoder.theta, phi_axis=BASE.encoder.phi, **kw)


def rig_cfg(sim, **acquisition):
    """The shipped config with the simulated rig's ports (and acquisition settings changed)."""
    return replace(BASE, encoder=replace(BASE.encoder, port=sim.encoder_path),
                   supply=replace(BASE.supply, port=sim.supply_path),
                   acquisition=replace(BASE.acquisition, **acquisition))


def cfg_file(tmp_path, cfg) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(cfg.to_toml())
    return path


def cli(*args, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-X", "faulthandler", "-m", "rig.cli", *map(str, args)], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=ctrl_c_as_at_a_terminal, **kw)


def device_times(rec, sim) -> np.ndarray:
    """Device time (s, the simulated rig's clock) of each sample, from the recorded first tick."""
    dev = tomllib.loads(rec.meta.devices)["encoder"]
    ticks = dev["first_ticks"] + np.round(rec.time_s * dev["tick_hz"]).astype(np.int64)
    return sim.sample_time_s(ticks)


def assert_matches_model(rec, params, profile, t_dev):
    """theta, phi within one count (plus tick rounding and interpolation) of a direct simulation."""
    ref = simulate(params, u=profile, t_span=(0.0, t_dev[-1] + 0.01), rate_hz=RATE, sections=False)
    assert ref.success
    tol = AXIS.resolution_rad + 1e-4  # one count of an incremental counter; 0.5 us at < 12 rad/s; interpolation
    assert np.max(np.abs(rec.theta_rad - np.interp(t_dev, ref.t, ref.theta))) < tol
    assert np.max(np.abs(rec.phi_rad - np.interp(t_dev, ref.t, ref.phi))) < tol
    return ref


def assert_commands_timed(ct, cu, sim, t_dev):
    """Each command (recording time ct, setpoint cu) was timed just before the simulated supply applied it.

    The device takes a setpoint at its next engine pass (a block), and the host's
    device time lags by a read interval (20 ms of wall time when the machine is
    idle). Never ahead of the device; the median within 0.1 s of wall time (five
    read intervals, a loaded machine) still catches a stale clock (0.33 s of device
    time late on every command, once); one command may meet a host descheduled
    between timing and sending it (0.14 s of wall time seen on a loaded CI machine).
    """
    delays = np.array([max(t for t, v in sim.voltage_log if v == u) - t_dev[0] - t_cmd for t_cmd, u in zip(ct, cu)])
    assert np.all(delays > -0.005), delays
    assert np.median(delays) < 2 * sim.block_s + 0.1 * sim.speed, delays
    assert np.all(delays < 2 * sim.block_s + 0.4 * sim.speed), delays


def assert_same_samples(a, b, n=None):
    for name in SERIES:
        x, y = getattr(a, name), getattr(b, name)
        assert np.array_equal(x[:n], y[:n]), name


def sent_volts(commands) -> list[float]:
    return [float(c.split()[1]) for c in commands if c.startswith("VOLT ")]


def assert_supply_safe(sim):
    """The simulated supply ends at 0 V with its output off, and 0 V was the last setpoint sent."""
    assert sim.supply.motor_voltage_V == 0.0 and sim.supply.setpoint_V == 0.0 and not sim.supply.output
    assert sent_volts(sim.supply.commands)[-1] == 0.0 and "OUTP OFF" in sim.supply.commands


# ------------------------------------------------------------------ end to end


@pytest.mark.parametrize("how", ["function", "cli"])
def test_acquire_matches_a_direct_simulation_of_the_model(tmp_path, how):
    params = paper_params()
    out = tmp_path / "run.h5"
    with sim_rig(ModelPlant(params), speed=2.0) as sim:
        cfg = rig_cfg(sim)
        if how == "function":
            result = acquire(cfg, VoltageProfile.step(-9.0), 2.0, out, clock_ratio=sim.speed)
            assert result.status == "complete" and result.exit_code == 0 and result.supply_safe
        else:
            proc = cli("acquire", "--config", cfg_file(tmp_path, cfg), "--u0", -9.0, "--duration", 2.0,
                       "--out", out)
            stdout, stderr = proc.communicate(timeout=60)
            assert proc.returncode == 0, stderr
            assert stdout.startswith(f"recording to {out}") and "complete:" in stdout and stderr == ""
        profile = sim.voltage_profile()
        assert_supply_safe(sim)
    rec = read_recording(out)
    m = rec.meta
    assert m.status == "complete" and m.source == "hardware" and m.params == ""
    # every frame the device sent is in the recording, in order, none lost
    assert len(rec) == m.stats.frames == sim.stats.frames_sent and m.stats.lost_frames == m.stats.gaps == 0
    assert np.array_equal(np.round(rec.time_s * RATE), np.arange(len(rec)))
    assert rec.time_s[-1] >= BASE.acquisition.lead_in_s + 2.0 - 0.5 / RATE  # the profile ran its length
    t_dev = device_times(rec, sim)
    ref = assert_matches_model(rec, params, profile, t_dev)
    assert np.ptp(rec.theta_rad) > 5  # the crank turned (about 10 rad in 2 s): the voltage arrived
    # the voltage series: the setpoints the supply received, in that order
    changes = rec.voltage_V[np.r_[0, np.flatnonzero(np.diff(rec.voltage_V)) + 1]]
    assert list(changes) == sent_volts(sim.supply.commands)[:len(changes)]
    assert rec.voltage_V.min() == -9.0 and rec.voltage_V[0] == 0.0 and rec.voltage_V[-1] == 0.0
    # ... ramped at the configured slew (in device time), not faster; the final 0 V is a jump
    applied = VoltageProfile.from_json(m.voltage_profile)
    assert np.array_equal(applied(rec.time_s), rec.voltage_V)
    ct, cu = np.array(applied.t_s[::2]), np.array(applied.u_V[::2])  # the commands: time, setpoint
    # how many steps the slew takes depends on how often the host's loop turns (the machine's load): at
    # least one between 0 V and -9 V
    assert len(cu) >= 3 and cu[-1] == 0.0 and -9.0 < cu[0] < 0.0
    assert np.all(np.abs(np.diff(cu)[:-1]) <= BASE.supply.slew_V_per_s * np.diff(ct)[:-1] + 0.0011)
    # the slew began at the first command's time less the step it made (a loaded host's first turn is late)
    assert ct[np.argmax(cu == -9.0)] - ct[0] >= (9.0 + cu[0]) / BASE.supply.slew_V_per_s - 1e-3
    # ... and commanded (in the recording's time) just before the simulated supply applied it
    assert_commands_timed(ct, cu, sim, t_dev)
    # metadata: enough to repeat the run
    assert rig_config_from_toml(m.config).to_toml() == cfg.to_toml()
    run = tomllib.loads(m.config)["run"]
    assert run["duration_s"] == 2.0 and VoltageProfile.from_json(run["profile"]) == VoltageProfile.step(-9.0)
    devices = tomllib.loads(m.devices)
    assert devices["encoder"]["identity"].startswith("PendulumRig,EncoderDAQ-sim")
    assert devices["supply"]["identity"].startswith("PendulumRig,Supply-sim")
    assert m.software_version and m.encoder.theta_counts_per_rev == AXIS.counts_per_rev
    # the initial state: the model's at the first sample, to a count (velocities: a count over the fit window)
    i0 = np.searchsorted(ref.t, t_dev[0])
    assert m.initial.theta_rad == pytest.approx(ref.theta[i0], abs=2 * AXIS.resolution_rad)
    assert m.initial.phi_rad == pytest.approx(ref.phi[i0], abs=2 * AXIS.resolution_rad)
    assert m.initial.theta_dot_rad_s == pytest.approx(ref.theta_dot[i0], abs=AXIS.resolution_rad / 0.02 + 0.05)
    # the raw log rebuilds exactly this recording
    again, ended, torn = recording_from_rawlog(rawlog_path(out))
    assert ended and torn == 0 and again.meta == m
    assert_same_samples(again, rec)


def test_acquire_sim_keeps_a_hidden_effect_out_of_the_recording(tmp_path):
    params = paper_params().with_effect("crank-imbalance", m_e_e=5e-4, delta=0.3)
    (tmp_path / "hidden.toml").write_text(params_to_toml(params))
    out = tmp_path / "sim.h5"
    proc = cli("acquire", "--sim", "--params", tmp_path / "hidden.toml", "--speed", 3, "--u0", -9.5,
               "--duration", 2.0, "--out", out)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    rec = read_recording(out)
    m = rec.meta
    assert m.source == "simulated" and m.status == "complete" and m.params == ""
    for text in (m.config, m.devices, m.voltage_profile):
        assert "imbalance" not in text and "m_e_e" not in text
    assert "hidden" in tomllib.loads(m.config)["run"]["sim"]["params"]
    # the ground truth beside it: what the simulated rig did
    truth = load_truth(truth_path(out))
    assert "crank-imbalance" in truth["sim"]["params"]
    assert truth["supply_after_run"]["setpoint_V"] == 0.0 and truth["supply_after_run"]["output"] is False
    assert truth["injected"]["frames_sent"] == len(rec) == m.stats.frames
    profile = VoltageProfile.steps(truth["voltage_log"]["t_s"], truth["voltage_log"]["u_V"])
    first = tomllib.loads(m.devices)["encoder"]["first_ticks"]
    t_dev = ((first - truth["sim"]["tick_start"]) % 2**32) / truth["sim"]["tick_hz"] + rec.time_s
    assert_matches_model(rec, params, profile, t_dev)
    # without the effect the motion is measurably different: the recording does carry it
    ref = simulate(paper_params(), u=profile, t_span=(0.0, t_dev[-1] + 0.01), rate_hz=RATE, sections=False)
    assert np.max(np.abs(rec.theta_rad - np.interp(t_dev, ref.t, ref.theta))) > 10 * AXIS.resolution_rad


def test_a_ramp_profile_from_toml_is_followed_in_device_time(tmp_path):
    from model.voltage import load_profile

    (tmp_path / "ramp.toml").write_text('kind = "ramp"\nu_start_V = -2.0\nu_end_V = -6.0\n'
                                        't_start_s = 0.3\nt_end_s = 1.3\n')
    profile = load_profile(tmp_path / "ramp.toml")
    with sim_rig(speed=2.0) as sim:
        result = acquire(rig_cfg(sim), profile, 1.6, tmp_path / "run.h5", clock_ratio=sim.speed)
    rec = read_recording(result.path)
    lead = BASE.acquisition.lead_in_s
    target = np.array([0.0 if t < lead else profile(t - lead) for t in rec.time_s])
    # the setpoint trails a 4 V/s ramp by at most the interval since the last command (in device
    # time; how long a loop turn takes depends on the machine's load, so the bound is the
    # intervals this run really had, read from its applied profile), never leads it
    # from the ramp (once the slew from 0 V to its start is over) through the hold at -6 V to the end
    # -- or, after a turn so late that its command was held to one step of the slew
    # (longest_slew_step_s), by what such held steps left over
    ramp = (rec.time_s > lead + 0.3 + 2.0 / BASE.supply.slew_V_per_s + 0.1) & (rec.time_s < lead + 1.6)
    assert ramp.sum() > 1.0 * RATE
    applied = VoltageProfile.from_json(rec.meta.voltage_profile)
    t_cmd, u_cmd = np.array(applied.t_s[::2]), np.array(applied.u_V[::2])
    held = np.abs(np.diff(u_cmd, prepend=0.0)) >= BASE.supply.slew_V_per_s * longest_slew_step_s(sim.speed) - 0.0011
    i = np.searchsorted(t_cmd, rec.time_s[ramp], side="right") - 1
    since = rec.time_s[ramp] - t_cmd[i]
    lag = rec.voltage_V[ramp] - target[ramp]  # the ramp goes down: trailing it is a positive difference
    assert np.all(lag >= -0.0011)
    assert np.all((lag <= 4.0 * (since + 1.0 / RATE) + 0.0011) | held[i])
    assert np.all(np.abs(np.diff(u_cmd[:-1])) <= BASE.supply.slew_V_per_s * longest_slew_step_s(sim.speed) + 0.0011)
    assert np.median(since) < 0.1 * sim.speed  # and commands go out while the ramp runs, not once at its end
    assert applied.u_V[::2][-2] == -6.0 and np.all(rec.voltage_V[rec.time_s < lead] == 0.0)  # -6 V, then 0 V
    assert np.all(rec.voltage_V <= 0.0) and rec.voltage_V.min() == -6.0  # never beyond the profile


def test_a_host_that_reads_late_still_times_its_commands_by_the_device(tmp_path):
    # a display that computes for 0.15 s of every 0.25 s and holds the interpreter for up to
    # 0.1 s at a time: the reader thread stamps its chunks late, in bursts (a loaded machine)
    def busy(status):
        end = time.monotonic() + 0.15
        while time.monotonic() < end:
            pass

    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.1)
    try:
        with sim_rig(speed=2.0) as sim:
            # a stall is what this starved host must not be taken for (a loaded CI machine once saw 1 s)
            result = acquire(rig_cfg(sim, stall_timeout_s=5.0), VoltageProfile.step(-9.0), 2.0,
                             tmp_path / "run.h5", on_status=busy, clock_ratio=sim.speed)
            assert result.status == "complete", result.message
    finally:
        sys.setswitchinterval(switch)
    rec = read_recording(result.path)
    applied = VoltageProfile.from_json(rec.meta.voltage_profile)
    ct, cu = np.array(applied.t_s[::2]), np.array(applied.u_V[::2])
    assert len(cu) >= 3 and cu.min() == -9.0  # the host's turns are few: so are the slew's steps
    # but however late a turn, no command is more than a short stretch of the slew (0 V to -9 V in one was seen)
    assert np.all(np.abs(np.diff(cu[:-1], prepend=0.0)) <= BASE.supply.slew_V_per_s * longest_slew_step_s(sim.speed) + 0.0011), cu
    assert_commands_timed(ct[:-1], cu[:-1], sim, device_times(rec, sim))  # the last, 0 V, is the shutdown's


def test_a_command_is_timed_after_the_writes_that_came_before_it(tmp_path, monkeypatch):
    # the samples that bring the second step (at 1.5 s of the recording) take 0.2 s of host time to
    # write (a slow disk): a command timed by the host time of their read, before the write, would be
    # logged 0.2 s x speed = 0.8 s of device time before it was sent (so until 2026-12-22; at 20 x real
    # time a diagnosis took such a lag for an armature inductance)
    import pipeline.data.recording as recording

    append, slowed = recording.RecordingWriter.append, []

    def slow_append(self, **samples):
        if not slowed and samples["time_s"][-1] >= 1.5:
            slowed.append(True)
            time.sleep(0.2)
        return append(self, **samples)

    monkeypatch.setattr(recording.RecordingWriter, "append", slow_append)
    with sim_rig(speed=4.0) as sim:
        result = acquire(rig_cfg(sim), VoltageProfile.steps([0.0, 1.0], [-2.0, -4.0]), 2.0, tmp_path / "run.h5",
                         clock_ratio=sim.speed)
        assert result.status == "complete", result.message
    assert slowed
    rec = read_recording(result.path)
    applied = VoltageProfile.from_json(rec.meta.voltage_profile)
    ct, cu = np.array(applied.t_s[::2]), np.array(applied.u_V[::2])
    first = np.flatnonzero(cu < -2.0)[0]  # the first command of the second step
    t_applied = max(t for t, v in sim.voltage_log if v == cu[first]) - device_times(rec, sim)[0]
    # what is left is the engine's pass and the read; one descheduling of the host (0.1 s) allowed
    assert -0.005 < t_applied - ct[first] < 2 * sim.block_s + 0.1 * sim.speed, (ct[first], t_applied)


# ------------------------------------------------------------------ faults


def test_garbage_and_corrupted_frames_lose_only_the_bad_frames_and_are_counted(tmp_path):
    plant = AnalyticPlant()
    faults = Faults(garbage_prob=0.01, corrupt_prob=0.01, drop_prob=0.005, seed=11)
    with sim_rig(plant, speed=4.0, faults=faults) as sim:
        result = acquire(rig_cfg(sim), VoltageProfile.step(0.0), 1.5, tmp_path / "run.h5")
    assert result.status == "complete"
    rec = read_recording(result.path)
    s, st = sim.stats, rec.meta.stats
    assert s.frames_corrupted > 20 and s.frames_dropped > 10 and s.garbage_bytes > 300
    assert st.frames == len(rec) == s.frames_sent
    assert st.crc_failures == s.frames_corrupted
    seq = np.round(rec.time_s * RATE).astype(int)
    # a bad frame after the last good one leaves no gap the host could see
    assert st.lost_frames == np.count_nonzero(np.array(s.bad_seqs) < seq[-1])
    assert result.counts.garbage_bytes == s.garbage_bytes
    assert st.gaps == np.count_nonzero(np.diff(seq) > 1) and seq[-1] + 1 == len(rec) + st.lost_frames
    # no bad frame got in: every sample is the plant's motion (no voltage: closed form)
    t_dev = device_times(rec, sim)
    assert np.max(np.abs(rec.theta_rad - plant.theta_exact_unpowered(t_dev))) < AXIS.resolution_rad + 1e-5
    assert np.max(np.abs(rec.phi_rad - plant.phi_exact(t_dev))) < AXIS.resolution_rad + 1e-5


def test_a_disconnect_leaves_a_readable_file_and_the_supply_at_0_V(tmp_path):
    with sim_rig(speed=2.0, faults=Faults(disconnect_after_s=1.2)) as sim:
        result = acquire(rig_cfg(sim), VoltageProfile.step(-6.0), 10.0, tmp_path / "run.h5")
        assert_supply_safe(sim)
    assert result.status == "disconnected" and result.exit_code == EXIT_CODES["disconnected"] != 0
    assert "went away" in result.message and result.supply_safe
    rec = read_recording(tmp_path / "run.h5")
    assert rec.meta.status == "disconnected"
    assert len(rec) == sim.stats.frames_sent == pytest.approx(1.2 * RATE, abs=3)  # all it sent
    assert rec.voltage_V.min() == -6.0
    rebuilt, ended, _ = recording_from_rawlog(rawlog_path(tmp_path / "run.h5"))  # all that was received
    assert ended and rebuilt.meta.status == "disconnected"
    assert_same_samples(rebuilt, rec)


def test_a_stalled_stream_stops_the_run_as_disconnected(tmp_path):
    with sim_rig(speed=1.0, faults=Faults(pause_at_s=0.6, pause_s=5.0)) as sim:
        t0 = time.monotonic()
        result = acquire(rig_cfg(sim, stall_timeout_s=0.4), VoltageProfile.step(-6.0), 10.0, tmp_path / "run.h5")
        assert time.monotonic() - t0 < 4.0  # it did not wait for the end of the pause
        assert_supply_safe(sim)
    assert result.status == "disconnected" and "stalled: no frames for 0.4 s" in result.message
    assert read_recording(result.path).meta.status == "disconnected"


def test_a_supply_error_stops_the_run_safely(tmp_path):
    with sim_rig(speed=2.0, faults=Faults(supply_error_after_s=0.6)) as sim:
        result = acquire(rig_cfg(sim), VoltageProfile.step(-6.0), 10.0, tmp_path / "run.h5")
        assert sim.stats.supply_tripped
        assert_supply_safe(sim)
    assert result.status == "error" and result.exit_code == EXIT_CODES["error"] != 0
    assert "301" in result.message and "Output protection tripped" in result.message
    rec = read_recording(result.path)
    assert rec.meta.status == "error" and rec.time_s[-1] < 3.0  # stopped soon after the trip, not at 10 s


def test_any_exception_during_the_run_ends_in_the_safe_state(tmp_path):
    def broken_display(status):
        if status.elapsed_s > 0.8:
            raise ZeroDivisionError("a bug in the display")

    with sim_rig(speed=2.0) as sim:
        result = acquire(rig_cfg(sim), VoltageProfile.step(-6.0), 10.0, tmp_path / "run.h5", on_status=broken_display)
        assert_supply_safe(sim)
    assert result.status == "error" and isinstance(result.error, ZeroDivisionError)
    assert result.message == "ZeroDivisionError: a bug in the display" and result.exit_code != 0
    rec = read_recording(result.path)
    assert rec.meta.status == "error" and len(rec) == sim.stats.frames_sent


def _wait_for(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def test_sigkill_loses_no_frame_older_than_one_second(tmp_path):
    out = tmp_path / "run.h5"
    partial = out.with_name(out.name + PARTIAL_SUFFIX)
    with sim_rig(speed=1.0) as sim:
        proc = cli("acquire", "--config", cfg_file(tmp_path, rig_cfg(sim)), "--voltage", -6.0, "--duration", 30,
                   "--out", out)
        try:
            _wait_for(lambda: partial.exists() and sim.stats.frames_sent > 2.5 * RATE, 30, "2.5 s of data")
            t_kill = sim.device_time_s()
            proc.kill()
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists()  # never closed
    # the partial recording opens: everything flushed is in it
    rec = read_recording(partial)
    assert rec.meta.status == "interrupted" and rec.meta.stats.lost_frames == 0
    assert device_times(rec, sim)[-1] > t_kill - 1.0
    # `rig recover` rebuilds the recording from the raw log: at least as much, the same samples
    r = subprocess.run([sys.executable, "-m", "rig.cli", "recover", rawlog_path(out)], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert f"wrote {out}" in r.stdout and "the run died" in r.stdout
    rebuilt = read_recording(out)
    assert rebuilt.meta.status == "interrupted" and len(rebuilt) >= len(rec)
    assert device_times(rebuilt, sim)[-1] > t_kill - 1.0
    assert_same_samples(rebuilt, rec, len(rec))
    assert np.array_equal(np.round(rebuilt.time_s * RATE), np.arange(len(rebuilt)))  # contiguous, nothing lost
    assert rebuilt.meta.initial == rec.meta.initial and rebuilt.meta.config == rec.meta.config


def test_ctrl_c_on_acquire_sim_interrupts_safely(tmp_path):
    out = tmp_path / "sim.h5"
    # its own session, so that the Ctrl-C goes to the process group as a terminal sends it:
    # the acquisition and the simulated rig in its child process both get it
    proc = cli("acquire", "--sim", "--speed", 2, "--duration", 30, "--out", out, "--reveal-params",
               start_new_session=True)
    try:
        _wait_for(lambda: out.with_name(out.name + PARTIAL_SUFFIX).exists(), 60, "the recording to start")
        time.sleep(0.5)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == EXIT_CODES["interrupted"] == 130, stderr
    assert "stopped by SIGINT (Ctrl-C)" in stderr and "Traceback" not in stderr
    assert "simulated supply at the end: 0.000 V at the motor, setpoint 0.000 V, output off" in stdout
    rec = read_recording(out)
    assert rec.meta.status == "interrupted" and rec.voltage_V[-1] == 0.0 and len(rec) > 0.5 * RATE
    assert rec.meta.params == params_to_toml(paper_params())  # --reveal-params
    truth = load_truth(truth_path(out))
    assert truth["supply_after_run"] == {"setpoint_V": 0.0, "output": False, "tripped": False, "motor_voltage_V": 0.0}


def test_ctrl_c_again_during_the_shutdown_still_leaves_0_V(tmp_path):
    out = tmp_path / "run.h5"
    with sim_rig(speed=1.0) as sim:
        proc = cli("acquire", "--config", cfg_file(tmp_path, rig_cfg(sim)), "--voltage", -6.0, "--duration", 30,
                   "--out", out)
        try:
            _wait_for(lambda: out.with_name(out.name + PARTIAL_SUFFIX).exists(), 30, "the recording to start")
            time.sleep(0.3)
            while proc.poll() is None:  # an impatient user: Ctrl-C, Ctrl-C, Ctrl-C ...
                try:
                    os.kill(proc.pid, signal.SIGINT)
                except ProcessLookupError:
                    break
                time.sleep(0.002)
            stdout, stderr = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert_supply_safe(sim)
    assert proc.returncode == 130, stderr
    assert "SIGINT again: ignored, the shutdown goes on" in stderr  # some came during the shutdown
    assert "Traceback" not in stderr
    assert read_recording(out).meta.status == "interrupted"


# ------------------------------------------------------------------ refusals and checks


def test_a_run_in_another_thread_stops_when_its_stop_callable_says_so(tmp_path):
    # a notebook or another framework runs acquire in a worker thread (no signals there) and stops it
    import threading

    stop, results = threading.Event(), []
    with sim_rig(speed=2.0) as sim:
        worker = threading.Thread(target=lambda: results.append(
            acquire(rig_cfg(sim), VoltageProfile.step(-6.0), 30.0, tmp_path / "run.h5", stop=stop.is_set,
                    clock_ratio=sim.speed)))
        worker.start()
        time.sleep(1.5)
        assert worker.is_alive()  # still recording: a 30 s profile
        stop.set()
        worker.join(timeout=10)
        assert not worker.is_alive()
        assert_supply_safe(sim)
    (result,) = results
    assert result.status == "interrupted" and result.exit_code == EXIT_CODES["interrupted"] and result.supply_safe
    assert "stopped by the caller" in result.message
    rec = read_recording(result.path)
    assert rec.meta.status == "interrupted" and 0.5 < rec.time_s[-1] < 10.0


def test_a_voltage_outside_the_limits_is_refused_before_anything_is_sent(tmp_path):
    excursion = VoltageProfile.steps([0.0, 1.0, 2.0], [-6.0, 13.0, -6.0])  # beyond u_max_V for a second
    with sim_rig() as sim:
        cfg = rig_cfg(sim)
        with pytest.raises(RigError) as info:
            acquire(cfg, VoltageProfile.step(-13.0), 2.0, tmp_path / "a.h5")
        assert info.value.field == "supply.u_min_V" and "nothing was sent" in info.value.reason
        with pytest.raises(RigError) as info:
            acquire(cfg, excursion, 5.0, tmp_path / "b.h5")
        assert info.value.field == "supply.u_max_V" and "t = 1 s" in info.value.reason
        r = subprocess.run([sys.executable, "-m", "rig.cli", "acquire", "--config", cfg_file(tmp_path, cfg),
                            "--voltage", "-13", "--duration", "2", "--out", tmp_path / "c.h5"], cwd=REPO,
                           capture_output=True, text=True, timeout=60)
        time.sleep(0.05)
        assert sim.supply.commands == [] and sim.encoder_commands == []  # not even opened
    assert r.returncode == 2 and "supply.u_min_V" in r.stderr and "Traceback" not in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.toml"]
    # the same excursion after the end of the run is never applied, so it is not refused
    with sim_rig(speed=4.0) as sim:
        assert acquire(rig_cfg(sim), excursion, 0.5, tmp_path / "d.h5").status == "complete"


def test_an_existing_output_is_not_overwritten_without_force(tmp_path):
    out = tmp_path / "run.h5"
    out.write_bytes(b"precious")
    with sim_rig(speed=4.0) as sim:
        cfg = rig_cfg(sim)
        with pytest.raises(RigError, match="exists; pass --force"):
            acquire(cfg, VoltageProfile.step(-6.0), 0.5, out)
        assert out.read_bytes() == b"precious" and sim.supply.commands == []
        rawlog_path(out).write_bytes(b"an old raw log")
        out.unlink()
        with pytest.raises(RigError, match="raw log of an earlier run exists"):
            acquire(cfg, VoltageProfile.step(-6.0), 0.5, out)
        assert sim.supply.commands == []
        result = acquire(cfg, VoltageProfile.step(-6.0), 0.5, out, force=True)
    assert result.status == "complete" and read_recording(out).meta.status == "complete"
    assert read_rawlog(rawlog_path(out)).header["source"] == "hardware"


def test_dry_run_switches_nothing_on(tmp_path):
    with sim_rig() as sim:
        cfg = rig_cfg(sim)
        r = subprocess.run([sys.executable, "-m", "rig.cli", "acquire", "--config", cfg_file(tmp_path, cfg),
                            "--dry-run", "--voltage", "-9", "--out", tmp_path / "run.h5"], cwd=REPO,
                           capture_output=True, text=True, timeout=60)
        report = dry_run(cfg, VoltageProfile.step(-9.0), 60.0, tmp_path / "run.h5")
        time.sleep(0.05)
        assert sim.supply.commands == ["*IDN?", "*IDN?"]  # the CLI's and the function's
        assert "START" not in sim.encoder_commands and not sim.supply.output
    assert r.returncode == 0, r.stderr
    assert "encoder: PendulumRig,EncoderDAQ-sim" in r.stdout and "nothing was switched on" in r.stdout
    assert report.encoder.counts_per_rev == (AXIS.counts_per_rev, BASE.encoder.phi.counts_per_rev)
    assert report.supply_identity.startswith("PendulumRig,Supply-sim")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.toml"]


# ------------------------------------------------------------------ replay and recover


def test_a_replayed_recording_acquired_again_comes_back_identical(tmp_path):
    faults = Faults(drop_prob=0.003, seed=3)  # gaps in the original come back as gaps
    with sim_rig(speed=4.0, faults=faults) as sim:
        original = read_recording(acquire(rig_cfg(sim), VoltageProfile.step(-7.0), 1.5, tmp_path / "a.h5").path)
    assert original.meta.stats.gaps > 0
    with ReplayRig(original, speed=4.0) as rig:
        end = original.time_s[-1] - BASE.acquisition.lead_in_s
        result = acquire(rig_cfg(rig), VoltageProfile.step(-7.0), end, tmp_path / "b.h5")
        assert rig.finished
    assert result.status == "complete"
    again = read_recording(result.path)
    for name in ("time_s", "theta_rad", "phi_rad", "theta_counts", "phi_counts"):
        assert np.array_equal(getattr(again, name), getattr(original, name)), name
    # the gaps come back (frames lost before the first received one cannot: nothing tells of them)
    seq = np.round(original.time_s * RATE).astype(int)
    a, b = original.meta.stats, again.meta.stats
    assert (b.frames, b.lost_frames, b.gaps) == (a.frames, seq[-1] + 1 - len(seq), np.count_nonzero(np.diff(seq) > 1))
    assert a.lost_frames - b.lost_frames in (0, 1, 2) and a.gaps - b.gaps in (0, 1)
    assert "EncoderDAQ-replay" in again.meta.devices


def test_rig_replay_serves_a_simulation_without_counts(tmp_path):
    from pipeline.data.recording import write_recording
    from pipeline.data.simulation import simulate_recording

    sim_rec = simulate_recording(paper_params(), -9.0, 1.5, rate_hz=RATE)  # exact angles, no counts
    write_recording(tmp_path / "sim.h5", sim_rec)
    cfg_path = cfg_file(tmp_path, BASE)
    proc = cli("replay", tmp_path / "sim.h5", "--speed", 4, "--config", cfg_path)
    try:
        enc_line, sup_line = proc.stdout.readline(), proc.stdout.readline()
        assert enc_line.startswith("encoder: /dev/") and sup_line.startswith("supply:  /dev/"), proc.stderr.read()
        cfg = replace(BASE, encoder=replace(BASE.encoder, port=enc_line.split()[1]),
                      supply=replace(BASE.supply, port=sup_line.split()[1]))
        end = sim_rec.time_s[-1] - BASE.acquisition.lead_in_s
        result = acquire(cfg, VoltageProfile.step(-9.0), end, tmp_path / "again.h5")
        exit_after_ctrl_c(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    again = read_recording(result.path)
    assert result.status == "complete" and len(again) == len(sim_rec)
    assert np.max(np.abs(again.time_s - sim_rec.time_s)) <= 0.5e-6  # the recorded times, to a tick
    # the angles, converted with the config's resolution and back, read at mid-count: within half a count
    assert np.max(np.abs(sim_rec.theta_rad - again.theta_rad)) <= AXIS.resolution_rad / 2 * (1 + 1e-9)
    assert np.max(np.abs(sim_rec.phi_rad - again.phi_rad)) <= AXIS.resolution_rad / 2 * (1 + 1e-9)


def test_the_raw_log_survives_a_torn_last_record_and_refuses_other_files(tmp_path):
    path = tmp_path / "x.raw"
    log = RawLogWriter(path, {"hello": "world"})
    log.chunk(b"\x01\x02\x03")
    log.event(event="volt", t_s=0.5, u_V=-9.0)
    log.close()
    whole = path.read_bytes()
    path.write_bytes(whole + whole[-20:-3])  # a record cut by a crash
    back = read_rawlog(path)
    assert back.header == {"hello": "world"} and back.torn_bytes == 17
    assert [r.kind for r in back.records] == [CHUNK, EVENT] and back.records[0].payload == b"\x01\x02\x03"
    assert back.records[1].json() == {"event": "volt", "t_s": 0.5, "u_V": -9.0}
    with pytest.raises(RigError, match="raw log of an earlier run exists"):
        RawLogWriter(path, {})
    (tmp_path / "not.raw").write_bytes(b"HDF5 or anything else")
    with pytest.raises(RigError, match="not a pendulum-rig raw log") as info:
        recover(tmp_path / "not.raw")
    assert info.value.path == str(tmp_path / "not.raw")
    r = subprocess.run([sys.executable, "-m", "rig.cli", "recover", tmp_path / "not.raw"], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not a pendulum-rig raw log" in r.stderr and "Traceback" not in r.stderr


# ------------------------------------------------------------------ pieces


def test_the_device_clock_never_runs_back():
    clock = DeviceClock(RATE, ratio=4.0)  # a simulated rig at speed 4
    assert clock.now(0.0) is None
    clock.update(10.0, 1.0)
    assert clock.now(10.1) == pytest.approx(1.4)
    clock.update(10.5, 2.6)  # a chunk read 0.1 s late: the first frame's bound holds
    assert clock.now(10.6) == pytest.approx(3.4)
    clock.update(10.6, 3.8)  # one on time again after a stale estimate: it catches up at once
    assert clock.now(10.6) == pytest.approx(3.8, abs=1e-3)  # just after that frame
    clock.update(10.61, 3.7)  # late, and behind the clock already given: no step back
    assert clock.now(10.61) == pytest.approx(3.84, abs=1e-3)
    # a host that reads every chunk 0.3 s late for longer than the window (2 s) comes to trust the late bounds
    on_time = lambda h: 3.8 + 4.0 * (h - 10.6)  # noqa: E731
    for k in range(40):
        clock.update(11.0 + 0.1 * k, on_time(11.0 + 0.1 * k - 0.3))
    assert clock.now(15.0) == pytest.approx(on_time(15.0 - 0.3), rel=1e-9)
    unknown = DeviceClock(RATE)  # a device of unknown speed: rate 1 until there is a baseline, then measured
    unknown.update(10.0, 1.0)
    assert unknown.now(10.01) == pytest.approx(1.01)
    unknown.update(10.5, 3.0)
    assert unknown.ratio() == pytest.approx(4.0) and unknown.now(10.6) == pytest.approx(3.4)


def test_a_clock_of_unknown_speed_does_not_run_ahead_when_the_first_frames_came_late():
    """A device at speed 2 of unknown speed, read in chunks with random delays, the first one 60 ms late.

    The device time the clock gives must never be later than the device's own
    (a command timed by it would be stamped after the supply applied it).
    Measured between the first and the latest frame, the ratio came out 2.26 and
    the clock ran up to 150 ms ahead; from the hull's chord it is 1.998 and the
    clock stays behind.
    """
    rng = np.random.default_rng(7)
    speed, rate = 2.0, 500.0
    clock = DeviceClock(rate)
    reads = 0.01 * np.arange(1, 61) + rng.exponential(0.004, 60)  # a read every 10 ms or a little later
    reads[0] += 0.06
    reads = np.maximum.accumulate(reads)
    worst, sent = -math.inf, 0
    for k, host in enumerate(reads):
        made = int(rate * speed * (0.01 if k == 0 else host)) - int(rng.integers(0, 3))
        for n in range(sent, made):           # the frames made by then arrive together
            clock.update(host, n / rate)
        sent = max(sent, made)
        following = reads[k + 1] if k + 1 < len(reads) else host + 0.01
        for h in np.linspace(host, following, 4, endpoint=False):  # the loop asks for the time between reads
            worst = max(worst, clock.now(h) - speed * h)
    assert clock.ratio() == pytest.approx(speed, rel=0.02)
    assert worst < 0.5e-3


def test_the_live_display_shows_the_run():
    from rich.console import Console

    from rig.acquire import RunStatus
    from rig.live import LiveDisplay, render

    console = Console(record=True, width=100)
    console.print(render(RunStatus(12.3, 60.5, "profile", 3124.0, 38000, 7, 2, -8.91, -9.0)))
    text = console.export_text()
    for words in ("12.3 s of 60.5 s (profile)", "38,000", "3,124 /s", "7 lost, 2 CRC failures", "-8.91 rad/s",
                  "-9.000 V"):
        assert words in text
    assert LiveDisplay().enabled is False  # pytest's stdout is not a terminal: quiet


@pytest.mark.slow
def test_a_full_length_run_at_3124_hz_in_real_time(tmp_path):
    params = paper_params()
    out = tmp_path / "run.h5"
    # A regular regime (period 1, paper Sect. 4): at -9 V the motion is chaotic, and the
    # simulated rig's block-by-block integration (differences of 1e-8 rad) parts from a
    # one-piece simulation after about 10 s, whatever the acquisition does.
    with sim_rig(ModelPlant(params), speed=1.0) as sim:
        result = acquire(rig_cfg(sim), VoltageProfile.step(-8.25), 60.0, out)
        profile = sim.voltage_profile()
        assert_supply_safe(sim)
    assert result.status == "complete"
    rec = read_recording(out)
    assert rec.meta.stats.lost_frames == 0 and len(rec) == sim.stats.frames_sent > 60.5 * RATE
    assert_matches_model(rec, params, profile, device_times(rec, sim))
    rebuilt, ended, _ = recording_from_rawlog(rawlog_path(out))
    assert ended
    assert_same_samples(rebuilt, rec)
