"""The simulated rig: both devices on pseudo-terminals, a plant behind them.

``SimRig`` opens one pseudo-terminal per device (raw mode) and serves them from one
engine thread: it answers the encoder device's commands and streams SAMPLE frames
(docs/protocol.md, Sect. 1), and it plays the SCPI supply (Sect. 2). Behind them a
*plant* advances in device time up to the present, at most ``block_s`` per step, with
the motor voltage the supply outputs; device time runs ``speed`` times as fast as the
wall clock. A command reaches the plant at the engine's next pass (every
``ENGINE_PASS_S`` of wall time, ``speed`` times that in device time), as a real
device's does at its next sample. The
angles are quantised to counts by the encoder axes of rig.config (floor, as an
incremental encoder), so a host that converts with the same axes gets the plant's
angles back to within one count.

A plant is any object with ``advance(t_s, u_V) -> (theta_rad, phi_rad)``: advance to
``t_s[-1]`` holding the motor voltage ``u_V`` and return the angles at the sample
times ``t_s`` (increasing, after the plant's current time). ``ModelPlant`` is the
model of ``model/``; tests use small analytic plants.

Faults for tests (``Faults``) are described in docs/protocol.md, Sect. 3; what was
injected is counted in ``SimRig.stats``.
"""
from __future__ import annotations

import errno
import fcntl
import math
import os
import re
import select
import struct
import termios
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from rig.config import EncoderAxis
from rig.protocol import TICK_MOD, encode_hello, encode_reply, encode_samples, link_budget_hz

ENCODER_IDENTITY = "PendulumRig,EncoderDAQ-sim,SIM0001,1.0"
SUPPLY_IDENTITY = "PendulumRig,Supply-sim,SIM0002,1.0"
MAX_BACKLOG_BYTES = 1 << 16  # the simulated device's transmit buffer at real time: 1 s of frames at 3.1 kHz
ENGINE_PASS_S = 0.005  # wall time between the engine's passes (select timeout), s


class ModelPlant:
    """The model as a plant: ``simulate`` block by block, continuing from ``y_final``.

    params: a model.params.Params (None: the paper's); y0: initial state (None: the
    paper's, theta = -pi/2 rad, at rest); further keywords go to ``simulate``.
    """

    def __init__(self, params=None, y0=None, **simulate_kw):
        from model.integrate import simulate
        from model.params import paper_params

        self._simulate = simulate
        self.params = paper_params() if params is None else params
        self._y = y0
        self._t = 0.0
        self._kw = {"sections": False, **simulate_kw}
        # Compile the integrator now (seconds on a fresh machine, cached after), not on
        # the first block, where it would stall the device past the host's hello deadline.
        simulate(self.params, u=0.0, y0=y0, t_span=(0.0, 1e-3), rate_hz=1000.0, **self._kw)

    def advance(self, t_s: np.ndarray, u_V: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance to t_s[-1] (s) at motor voltage u_V (V); theta, phi (rad) at t_s."""
        t_s = np.asarray(t_s, dtype=np.float64)
        rate_hz = (len(t_s) - 1) / (t_s[-1] - t_s[0]) if len(t_s) > 1 else 1.0 / (t_s[0] - self._t)
        res = self._simulate(self.params, u=float(u_V), y0=self._y, t_span=(self._t, float(t_s[-1])),
                             rate_hz=rate_hz, **self._kw)
        if not res.success:
            raise RuntimeError(f"the model failed at t = {self._t:g} s: {res.message}")
        self._y, self._t = res.y_final, float(t_s[-1])
        # the samples fall on res.t (same start and rate); interp only absorbs rounding
        return np.interp(t_s, res.t, res.theta), np.interp(t_s, res.t, res.phi)


@dataclass(frozen=True)
class Faults:
    """Faults to inject (docs/protocol.md, Sect. 3). Times are device time in s."""

    garbage_prob: float = 0.0  # per frame: a burst of 1-16 random bytes before it
    corrupt_prob: float = 0.0  # per frame: its CRC altered
    drop_prob: float = 0.0  # per frame: not sent, its seq skipped
    pause_at_s: float | None = None  # after the first START
    pause_s: float = 0.0
    disconnect_after_s: float | None = None  # after the first START: the encoder port closes
    supply_error_after_s: float | None = None  # after the first OUTP ON: the supply trips
    seed: int = 0


@dataclass
class SimStats:
    """What the simulated devices did, for tests to compare with what the host saw."""

    frames_sent: int = 0  # good frames written
    frames_corrupted: int = 0
    frames_dropped: int = 0
    frames_paused: int = 0
    frames_overflowed: int = 0  # the host did not read: transmit buffer full
    garbage_bytes: int = 0
    bad_seqs: list[int] = field(default_factory=list)  # sequence numbers dropped or corrupted, in order
    disconnected: bool = False
    supply_tripped: bool = False

    @property
    def frames_missing(self) -> int:
        """Sequence numbers the host cannot receive intact."""
        return self.frames_corrupted + self.frames_dropped + self.frames_paused + self.frames_overflowed


class SimSupply:
    """The SCPI supply's state and command interpreter (docs/protocol.md, Sect. 2)."""

    ERRORS = {
        -113: "Undefined header",
        -221: "Settings conflict",
        -222: "Data out of range",
        -350: "Queue overflow",
        301: "Output protection tripped",
    }

    def __init__(self, polarity: str = "bipolar", max_V: float = 30.0, identity: str = SUPPLY_IDENTITY):
        self.polarity = polarity
        self.range_V = (-max_V, max_V) if polarity == "bipolar" else (0.0, max_V)
        self.identity = identity
        self.setpoint_V = 0.0
        self.output = False
        self.tripped = False
        self.errors: deque[int] = deque()
        self.commands: list[str] = []  # every line received, for tests

    @property
    def motor_voltage_V(self) -> float:
        """The voltage at the motor, V (paper's sign convention)."""
        if not self.output:
            return 0.0
        return -self.setpoint_V if self.polarity == "negative" else self.setpoint_V

    def trip(self) -> None:
        """Fault: output off, error 301 queued, settings refused until restart."""
        self.tripped = True
        self.output = False
        self._error(301)

    def _error(self, code: int) -> None:
        if len(self.errors) >= 16:
            self.errors[-1] = -350
        else:
            self.errors.append(code)

    def handle(self, line: str) -> str | None:
        """Execute one command line; returns the reply line (without LF) or None."""
        self.commands.append(line)
        m = re.fullmatch(r"\s*([*A-Za-z:]+\??)\s*(.*?)\s*", line)
        if m is None:
            self._error(-113)
            return None
        header, arg = m.group(1).upper(), m.group(2).upper()
        header = {"VOLTAGE": "VOLT", "SOUR:VOLT": "VOLT", "OUTPUT": "OUTP", "SYSTEM:ERROR?": "SYST:ERR?"}.get(
            header, header
        )
        if header == "*IDN?":
            return self.identity
        if header == "*CLS":
            self.errors.clear()
            return None
        if header == "SYST:ERR?":
            if not self.errors:
                return '0,"No error"'
            code = self.errors.popleft()
            return f'{code},"{self.ERRORS[code]}"'
        if header == "VOLT?":
            return f"{self.setpoint_V:.3f}"
        if header == "OUTP?":
            return "1" if self.output else "0"
        if header == "VOLT":
            try:
                value = float(arg)
            except ValueError:
                self._error(-113)
                return None
            if not self.range_V[0] <= value <= self.range_V[1]:
                self._error(-222)
            elif self.tripped and value != 0.0:
                self._error(-221)
            else:
                self.setpoint_V = value
            return None
        if header == "OUTP" and arg in ("ON", "1", "OFF", "0"):
            on = arg in ("ON", "1")
            if on and self.tripped:
                self._error(-221)
            else:
                self.output = on
            return None
        self._error(-113)
        return None


def _open_pty() -> tuple[int, int, str]:
    """A pseudo-terminal in raw mode: (master fd, slave fd, slave path)."""
    master, slave = os.openpty()
    tty.setraw(slave)  # bytes pass unchanged (no echo, no CR/LF translation)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


def _unread_bytes(slave_fd: int) -> int:
    """Bytes written to the master that the host has not read yet."""
    return struct.unpack("i", fcntl.ioctl(slave_fd, termios.FIONREAD, b"\0\0\0\0"))[0]


class SimRig:
    """The simulated rig on two pseudo-terminals; ``encoder_path`` and ``supply_path``.

    plant: see the module docstring. theta_axis, phi_axis: the encoders (counts per
    revolution, direction, zero offset). rate_hz: initial sample rate, Hz. tick_hz:
    device clock, Hz; tick_start: its value at power-up (ticks). speed: device time
    per wall time. polarity, max_V: the supply (bipolar: -max_V..max_V, else 0..max_V).
    baud: the nominal link of the encoder (for its rate limit). block_s: the most
    device time per plant step, s (None: one engine pass, ``ENGINE_PASS_S * speed``:
    the plant is then called about 200 times a wall second at any speed, each call
    costing about half a millisecond, so 20 x real time keeps up as 1 x does).
    round_rate: the sample timer divides the tick clock by a whole number, so a rate
    set with ``RATE`` becomes ``tick_hz / round(tick_hz / rate)`` (3124 Hz: 3125 Hz),
    which ``RATE?`` then reports (docs/protocol.md, Sect. 1.5); False: kept exactly.

    Use as a context manager (or ``start()`` and ``stop()``).
    """

    def __init__(
        self,
        plant,
        *,
        theta_axis: EncoderAxis = EncoderAxis(4000),
        phi_axis: EncoderAxis = EncoderAxis(4000),
        rate_hz: float = 3124.0,
        tick_hz: int = 1_000_000,
        tick_start: int = 0,
        speed: float = 1.0,
        polarity: str = "bipolar",
        max_V: float = 30.0,
        baud: int = 921600,
        block_s: float | None = None,
        faults: Faults = Faults(),
        round_rate: bool = False,
    ):
        if not speed > 0:
            raise ValueError("speed must be > 0")
        self.plant = plant
        self.theta_axis, self.phi_axis = theta_axis, phi_axis
        self.tick_hz, self.tick_start = int(tick_hz), int(tick_start)
        self.speed, self.baud = float(speed), int(baud)
        self.block_s = ENGINE_PASS_S * self.speed if block_s is None else float(block_s)
        # faster than real time, the buffer holds as much wall time of frames as the real one: a host
        # that keeps up with the rig must not lose frames because the simulation runs ahead
        self.backlog_limit_bytes = int(MAX_BACKLOG_BYTES * max(1.0, self.speed))
        self.faults = faults
        self.round_rate = bool(round_rate)
        self.supply = SimSupply(polarity, max_V)
        self.stats = SimStats()
        self.voltage_log: list[tuple[float, float]] = [(0.0, 0.0)]  # (device time s, motor V) changes
        self.encoder_commands: list[str] = []
        self.encoder_identity = ENCODER_IDENTITY
        self.error: BaseException | None = None  # an exception that stopped the engine
        self._rng = np.random.default_rng(faults.seed)
        self._enc_m, self._enc_s, self.encoder_path = _open_pty()
        self._sup_m, self._sup_s, self.supply_path = _open_pty()
        self._enc_in = bytearray()
        self._sup_in = bytearray()
        self._backlog = bytearray()
        # sample clock: sample j after the base is at t_base + j / rate
        self.rate_hz = float(rate_hz)
        self._t_base, self._k_base = 0.0, 0
        self._k_done = 0  # last sample index the plant has computed
        self._streaming = False
        self._stream_k0 = 0  # sample index of seq 0
        self._first_start_s: float | None = None
        self._first_on_s: float | None = None
        self._wall0 = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._engine, name="sim-rig", daemon=True)

    # ------------------------------------------------------------ life cycle

    def start(self) -> SimRig:
        self._wall0 = time.monotonic()
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the engine and close the pseudo-terminals; re-raises an engine error."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        for fd in (self._enc_m, self._enc_s, self._sup_m, self._sup_s):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._enc_m = self._enc_s = self._sup_m = self._sup_s = None
        if self.error is not None:
            raise RuntimeError("the simulated rig failed") from self.error

    def __enter__(self) -> SimRig:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def device_time_s(self) -> float:
        """Device time now, s."""
        return (time.monotonic() - self._wall0) * self.speed

    def voltage_profile(self):
        """The motor voltage the plant got so far, as a model.voltage.VoltageProfile (device time)."""
        from model.voltage import VoltageProfile

        times, volts = zip(*self.voltage_log)
        return VoltageProfile.steps(times, volts)

    def sample_time_s(self, ticks) -> np.ndarray:
        """Device time (s) of samples from their unwrapped ticks (as the parser gives them).

        Valid if the first of them came less than one tick wrap (71 min) after power-up.
        """
        ticks = np.asarray(ticks, dtype=np.int64)
        if ticks.size == 0:
            return np.zeros(0)
        first = (int(ticks.flat[0]) - self.tick_start) % TICK_MOD
        return (first + (ticks - ticks.flat[0])) / self.tick_hz

    # ------------------------------------------------------------ engine

    def _engine(self) -> None:
        try:
            while not self._stop.is_set():
                reads = [fd for fd in (self._enc_m, self._sup_m) if fd is not None]
                writes = [self._enc_m] if self._backlog and self._enc_m is not None else []
                ready, _, _ = select.select(reads, writes, [], ENGINE_PASS_S)
                now = self.device_time_s()
                self._advance(now)
                if self._sup_m is not None and self._sup_m in ready:
                    self._serve_supply(now)
                if self._enc_m is not None and self._enc_m in ready:
                    self._serve_encoder(now)
                self._flush()
                self._scheduled_faults(now)
        except BaseException as exc:  # surfaced by stop()
            self.error = exc

    def _read(self, fd: int) -> bytes:
        try:
            return os.read(fd, 4096)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EIO):  # EIO: no host has the port open
                return b""
            raise

    def _serve_supply(self, now: float) -> None:
        self._sup_in += self._read(self._sup_m)
        while b"\n" in self._sup_in:
            line, _, rest = bytes(self._sup_in).partition(b"\n")
            self._sup_in = bytearray(rest)
            text = line.decode("ascii", errors="replace").strip()
            if not text:
                continue
            was_on = self.supply.output
            reply = self.supply.handle(text)
            if self.supply.output and not was_on and self._first_on_s is None:
                self._first_on_s = now
            if reply is not None:
                try:
                    os.write(self._sup_m, reply.encode("ascii") + b"\n")
                except BlockingIOError:
                    pass  # the host does not read its replies

    def _serve_encoder(self, now: float) -> None:
        self._enc_in += self._read(self._enc_m)
        while b"\n" in self._enc_in:
            line, _, rest = bytes(self._enc_in).partition(b"\n")
            self._enc_in = bytearray(rest)
            text = line.decode("ascii", errors="replace").strip()
            if text:
                self.encoder_commands.append(text)
                self._backlog += self._encoder_command(text, now)

    def _encoder_command(self, text: str, now: float) -> bytes:
        if text == "HELLO":
            return encode_hello(self.encoder_identity)
        if text == "*IDN?":
            return encode_reply(self.encoder_identity)
        if text == "RES?":
            return encode_reply(f"{self.theta_axis.counts_per_rev},{self.phi_axis.counts_per_rev}")
        if text == "TICK?":
            return encode_reply(str(self.tick_hz))
        if text == "RATE?":
            return encode_reply(f"{self.rate_hz:.9g}")
        if text.startswith("RATE "):
            if self._streaming:
                return encode_reply("ERR busy: streaming")
            try:
                rate = float(text[5:])
            except ValueError:
                return encode_reply("ERR bad number")
            if self.round_rate and rate > 0:
                rate = self.tick_hz / max(1, round(self.tick_hz / rate))
            if not 0 < rate <= link_budget_hz(self.baud):
                return encode_reply(f"ERR rate out of range (0, {link_budget_hz(self.baud):.0f}] Hz at {self.baud} baud")
            self._set_rate(rate)
            return encode_reply("OK")
        if text == "START":
            self._streaming = True
            self._stream_k0 = self._k_at(now) + 1  # the next sample is seq 0
            if self._first_start_s is None:
                self._first_start_s = now
            return encode_reply("OK")
        if text == "STOP":
            self._streaming = False
            return encode_reply("OK")
        return encode_reply("ERR unknown command")

    # sample clock ------------------------------------------------

    def _t_of(self, k: np.ndarray) -> np.ndarray:
        return self._t_base + (k - self._k_base) / self.rate_hz

    def _k_at(self, t: float) -> int:
        """Index of the last sample at or before device time t."""
        return self._k_base + int(math.floor((t - self._t_base) * self.rate_hz + 1e-9))

    def _set_rate(self, rate: float) -> None:
        # the new clock starts at the last sample computed, so it stays continuous
        self._t_base = float(self._t_of(self._k_done))
        self._k_base = self._k_done
        self.rate_hz = rate

    def _advance(self, now: float) -> None:
        """Run the plant up to ``now`` (at most ``block_s`` per step) and send the samples.

        Computing ahead of the present would apply a command that arrives in the
        meantime only from the next block on; computing to the present applies it
        from the next engine pass, and each step's samples go out at once.
        """
        k_now = self._k_at(now)
        per_step = max(1, int(round(self.block_s * self.rate_hz)))
        while self._k_done < k_now:
            k = np.arange(self._k_done + 1, min(self._k_done + per_step, k_now) + 1)
            t = self._t_of(k)
            u = self.supply.motor_voltage_V
            if u != self.voltage_log[-1][1]:
                self.voltage_log.append((float(self._t_of(self._k_done)), u))
            theta, phi = self.plant.advance(t, u)
            self._k_done = int(k[-1])
            if self._streaming and self._enc_m is not None:
                keep = k >= self._stream_k0
                self._send_samples(k[keep], t[keep], np.asarray(theta)[keep], np.asarray(phi)[keep])

    def _send_samples(self, k, t, theta, phi) -> None:
        """The plant's samples (index k, device time t in s, angles in rad) as frames."""
        if len(k) == 0:
            return
        ticks = self.tick_start + np.round(t * self.tick_hz).astype(np.int64)
        self._send_frames(k - self._stream_k0, t, ticks, self.theta_axis.to_counts(theta), self.phi_axis.to_counts(phi))

    def _send_frames(self, seq, t, ticks, theta_counts, phi_counts) -> None:
        """Encode frames (device time t in s for the faults), with the faults, into the transmit backlog."""
        k = seq
        f = self.faults
        t_rel = t - self._first_start_s
        sent = np.ones(len(k), dtype=bool)
        if f.pause_at_s is not None:
            paused = (t_rel >= f.pause_at_s) & (t_rel < f.pause_at_s + f.pause_s)
            self.stats.frames_paused += int(paused.sum())
            sent &= ~paused
        if f.disconnect_after_s is not None:
            sent &= t_rel < f.disconnect_after_s
        if len(self._backlog) > self.backlog_limit_bytes:  # the host is not reading
            self.stats.frames_overflowed += int(sent.sum())
            return
        r = self._rng.random(len(k))
        p_drop, p_corrupt = f.drop_prob, f.drop_prob + f.corrupt_prob
        dropped = sent & (r < p_drop)
        corrupt = sent & (r >= p_drop) & (r < p_corrupt)
        garbage = sent & (r >= p_corrupt) & (r < p_corrupt + f.garbage_prob)
        sent &= ~dropped
        self.stats.frames_dropped += int(dropped.sum())
        self.stats.frames_corrupted += int(corrupt.sum())
        self.stats.frames_sent += int((sent & ~corrupt).sum())
        self.stats.bad_seqs.extend(int(q) for q in k[dropped | corrupt])
        crc_xor = np.where(corrupt, self._rng.integers(1, 2**32, len(k), dtype=np.uint32), 0).astype(np.uint32)
        wire = encode_samples(seq, ticks, theta_counts, phi_counts, crc_xor=crc_xor)
        if not garbage.any():
            self._backlog += wire[sent].tobytes()
            return
        for row, g in zip(wire[sent], garbage[sent]):
            if g:
                burst = self._rng.integers(0, 256, int(self._rng.integers(1, 17)), dtype=np.uint8).tobytes()
                self.stats.garbage_bytes += len(burst)
                self._backlog += burst
            self._backlog += row.tobytes()

    def _flush(self) -> None:
        if not self._backlog or self._enc_m is None:
            return
        try:
            n = os.write(self._enc_m, self._backlog)
        except BlockingIOError:
            return
        del self._backlog[:n]

    # faults -------------------------------------------------------

    def _scheduled_faults(self, now: float) -> None:
        f = self.faults
        if (
            f.disconnect_after_s is not None
            and self._first_start_s is not None
            and not self.stats.disconnected
            and now - self._first_start_s >= f.disconnect_after_s
        ):
            self._disconnect_encoder()
        if (
            f.supply_error_after_s is not None
            and self._first_on_s is not None
            and not self.supply.tripped
            and now - self._first_on_s >= f.supply_error_after_s
        ):
            self.supply.trip()
            self.stats.supply_tripped = True

    DRAINED_S = 0.05  # the host port must look empty this long before the simulated cable is pulled

    def _disconnect_encoder(self) -> None:
        """Close the encoder's pseudo-terminal once the host has read what was sent."""
        # FIONREAD counts only what the line discipline holds; bytes written to the master
        # pass through the kernel's flip buffer, pushed on by a worker thread, so a single
        # zero can be read while bytes are still on their way (and the hangup discards them).
        deadline = time.monotonic() + 1.0
        empty_since = None
        while time.monotonic() < deadline:
            self._flush()
            if self._backlog or _unread_bytes(self._enc_s) > 0:
                empty_since = None
            elif empty_since is None:
                empty_since = time.monotonic()
            elif time.monotonic() - empty_since >= self.DRAINED_S:
                break
            time.sleep(0.002)
        # counted before the hangup: the host can see the port go and look at the counts before the next line
        self.stats.disconnected = True
        for fd in (self._enc_m, self._enc_s):
            os.close(fd)
        self._enc_m = self._enc_s = None


def sim_rig_from_files(params_path=None, config_path=None, *, speed: float = 1.0, faults: Faults = Faults()) -> SimRig:
    """The simulated rig running the model, ready to start.

    params_path: a parameter TOML (model.params; None: the paper's parameters).
    config_path: a rig config (template: rig/rig.toml) whose encoder resolutions, sample
    rate, baud rate and supply polarity the simulated devices take; None: defaults
    that match the shipped config.
    """
    from model.errors import RigError
    from model.params import load_params, paper_params
    from rig.config import load_rig_config

    params = paper_params() if params_path is None else load_params(params_path)
    if not speed > 0:
        raise RigError(f"must be > 0, got {speed!r}", field="--speed")
    kw = {}
    if config_path is not None:
        cfg = load_rig_config(config_path)
        kw = dict(theta_axis=cfg.encoder.theta, phi_axis=cfg.encoder.phi, rate_hz=cfg.encoder.rate_hz,
                  baud=cfg.encoder.baud, polarity=cfg.supply.polarity)
    return SimRig(ModelPlant(params), speed=speed, faults=faults, **kw)


# ------------------------------------------------------------------ in a child process


@dataclass(frozen=True)
class SimState:
    """A snapshot of a simulated rig, as ``SimRigProcess.state()`` returns it.

    voltage_log: (device time s, motor V) from which each voltage was applied;
    setpoint_V, output, tripped: the simulated supply now; motor_voltage_V: what the
    motor gets now (0 with the output off); tick_start, tick_hz: the encoder's clock.
    """

    voltage_log: tuple[tuple[float, float], ...]
    stats: SimStats
    setpoint_V: float
    output: bool
    tripped: bool
    motor_voltage_V: float
    tick_start: int
    tick_hz: int
    supply_commands: tuple[str, ...]
    encoder_commands: tuple[str, ...]

    def voltage_profile(self):
        """The motor voltage the plant got, as a model.voltage.VoltageProfile (device time)."""
        from model.voltage import VoltageProfile

        times, volts = zip(*self.voltage_log)
        return VoltageProfile.steps(times, volts)

    def sample_time_s(self, ticks) -> np.ndarray:
        """Device time (s) of samples from their unwrapped ticks (see SimRig.sample_time_s)."""
        ticks = np.asarray(ticks, dtype=np.int64)
        if ticks.size == 0:
            return np.zeros(0)
        first = (int(ticks.flat[0]) - self.tick_start) % TICK_MOD
        return (first + (ticks - ticks.flat[0])) / self.tick_hz


def sim_state(sim: SimRig) -> SimState:
    """A snapshot of ``sim`` (its lists copied)."""
    sup = sim.supply
    return SimState(tuple(sim.voltage_log), SimStats(**vars(sim.stats)), sup.setpoint_V, sup.output, sup.tripped,
                    sup.motor_voltage_V, sim.tick_start, sim.tick_hz, tuple(sup.commands), tuple(sim.encoder_commands))


def _child_main(conn, params_toml: str, rig_kw: dict) -> None:
    """Body of the child process of SimRigProcess: serve until told to stop or the parent is gone."""
    import signal
    import tomllib

    from model.params import params_from_mapping

    # A Ctrl-C in the terminal reaches the whole process group; the simulated rig, like
    # the hardware, must keep running while the host shuts down safely.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        sim = SimRig(ModelPlant(params_from_mapping(tomllib.loads(params_toml))), **rig_kw)
    except BaseException as exc:  # reported to the parent as text
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    with sim:
        conn.send(("ready", (sim.encoder_path, sim.supply_path)))
        while sim.error is None:
            try:
                if not conn.poll(0.2):
                    continue
                request = conn.recv()
            except (EOFError, OSError):  # the parent died: stop, as a rig would when unplugged
                return
            if request == "state":
                conn.send(("state", sim_state(sim)))
            else:
                break
        if sim.error is not None:
            conn.send(("error", f"the simulated rig failed: {sim.error!r}"))


class SimRigProcess:
    """The simulated rig running the model in a child process; ``encoder_path``, ``supply_path``.

    Its CPU is not the host's, it keeps running through the host's Ctrl-C (it ignores
    SIGINT), and it stops when told or when the host process dies. params: a
    model.params.Params (None: the paper's); the keywords are SimRig's (axes, rate_hz,
    speed, faults, ...). ``state()`` returns a SimState.
    """

    # A fresh machine compiles the integrator first: minutes on a loaded one. The wait goes on while the
    # child lives (a child that died is reported at once), up to this bound, so nothing hangs for ever.
    START_TIMEOUT_S = 900.0

    def __init__(self, params=None, **rig_kw):
        from model.params import paper_params, params_to_toml

        self._params_toml = params_to_toml(paper_params() if params is None else params)
        self._rig_kw = rig_kw
        self._proc = None
        self._conn = None
        self.encoder_path = self.supply_path = None

    def start(self) -> SimRigProcess:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # no fork of a process that may run threads
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child_main, args=(child, self._params_toml, self._rig_kw),
                                 name="sim-rig", daemon=True)
        self._proc.start()
        child.close()
        deadline = time.monotonic() + self.START_TIMEOUT_S
        while not self._conn.poll(1.0):
            if not self._proc.is_alive():
                kind, value = "error", f"its process ended (exit code {self._proc.exitcode})"
                break
            if time.monotonic() > deadline:
                kind, value = "error", f"no answer within {self.START_TIMEOUT_S:g} s"
                break
        else:
            kind, value = self._receive(0.0)
        if kind != "ready":
            self.stop()
            raise RuntimeError(f"the simulated rig did not start: {value}")
        self.encoder_path, self.supply_path = value
        return self

    def state(self, timeout_s: float = 5.0) -> SimState:
        """A snapshot of the simulated rig now."""
        self._conn.send("state")
        kind, value = self._receive(timeout_s)
        if kind != "state":
            raise RuntimeError(f"the simulated rig failed: {value}")
        return value

    def stop(self) -> None:
        if self._proc is None:
            return
        try:
            self._conn.send("stop")
        except (OSError, ValueError):
            pass
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        self._conn.close()
        self._proc = None

    def _receive(self, timeout_s: float):
        if not self._conn.poll(timeout_s):
            return "error", f"no answer within {timeout_s:g} s"
        try:
            return self._conn.recv()
        except EOFError:
            return "error", "the child process ended"

    def __enter__(self) -> SimRigProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
