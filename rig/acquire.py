"""A run on the rig: the voltage profile, safety, the raw log, the live recording, the status.

``acquire`` switches the supply on at 0 V, starts the encoder stream, records a
lead-in at rest, applies the voltage profile (slew-limited, timed in device time),
and at the end, or on Ctrl-C, a disconnect, a stalled stream, a supply error or any
exception, commands 0 V, switches the output off, stops the stream and closes the
recording with its status. The design (raw log, flush policy, statuses, shutdown,
recover) is in docs/acquisition.md.

Time is device time: the parser's ``t_s``, zero at the first frame received. The
recording holds every frame received between START and STOP's answer; its
``voltage_V`` is the setpoint in effect at each sample's device time, from the
commands as they were sent (logged with the device time at which they were sent).

``recover`` rebuilds the recording from the raw log with the same code, so a
recording and its recovery from the raw log are identical.
"""
from __future__ import annotations

import bisect
import math
import signal
import threading
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from model.errors import RigError
from model.files import read_toml, refuse_existing, write_text
from model.voltage import VoltageProfile
from pipeline.data.initial import INITIAL_WINDOW_S, read_initial_state
from pipeline.data.recording import (PARTIAL_SUFFIX, AcquisitionStats, EncoderResolution, Recording,
                                RecordingMeta, RecordingWriter, RunNotes, library_versions, software_version, utc_now,
                                write_recording)
from rig.config import MAX_SLEW_STEP_S, EncoderAxis, RigConfig, rig_config_from_toml, toml_tables
from rig.devices import DeviceError, Disconnected, EncoderDevice, EncoderInfo, Supply
from rig.protocol import Counts, FrameParser, Frames
from rig.rawlog import CHUNK, EVENT, RawLogWriter, read_rawlog

RAW_SUFFIX = ".raw"
TRUTH_SUFFIX = ".truth.toml"
EXIT_CODES = {"complete": 0, "interrupted": 130, "disconnected": 3, "error": 4}
MIN_COMMAND_INTERVAL_S = 0.02  # host time between two setpoints (a SCPI command and its error check)
SETPOINT_STEP_V = 0.001  # the supply is told volts with 3 decimals
STATUS_INTERVAL_S = 0.25  # live display updates, host time
RAWLOG_FORMAT = "pendulum-rig raw log"


def longest_slew_step_s(clock_ratio: float) -> float:
    """The most device time (s) of the slew one setpoint may cover, for a device at ``clock_ratio``.

    MAX_SLEW_STEP_S on hardware; a simulated rig faster than real time takes a
    setpoint at most every MIN_COMMAND_INTERVAL_S of host time, ``clock_ratio``
    times that of its own, so a step may cover two such intervals and the slew
    keeps its rate.
    """
    return max(MAX_SLEW_STEP_S, 2.0 * MIN_COMMAND_INTERVAL_S * clock_ratio)


def rawlog_path(out) -> Path:
    """The raw log beside a recording: ``run-001.h5`` -> ``run-001.h5.raw``."""
    out = Path(out)
    return out.with_name(out.name + RAW_SUFFIX)


def truth_path(out) -> Path:
    """The simulated rig's ground truth beside a recording made with --sim."""
    out = Path(out)
    return out.with_name(out.name + TRUTH_SUFFIX)


# ------------------------------------------------------------------ the plan


@dataclass(frozen=True)
class Plan:
    """What a run commands, in the recording's time (device time since the first frame, s).

    profile: the requested voltage profile (V); its t = 0 is ``lead_in_s`` into the
    recording. The supply gets 0 V before, profile(t - lead_in_s) from then until
    ``end_s``, never changing faster than ``slew_V_per_s``.
    """

    profile: VoltageProfile
    duration_s: float
    lead_in_s: float
    slew_V_per_s: float

    @property
    def end_s(self) -> float:
        return self.lead_in_s + self.duration_s

    def target_V(self, t_s: float) -> float:
        """The requested motor voltage (V) at recording time t_s (s), before the slew limit."""
        return 0.0 if t_s < self.lead_in_s else float(self.profile(t_s - self.lead_in_s))


def check_plan(cfg: RigConfig, profile: VoltageProfile, duration_s: float) -> Plan:
    """The run's plan, or RigError if the duration is not positive or a voltage is outside the limits.

    Every voltage the profile reaches during [0, duration_s] is checked against the
    supply's limits and polarity (a piecewise-linear profile has its extremes at its
    knots and ends), before any port is opened.
    """
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > 0):
        raise RigError(f"must be a positive number of s, got {duration_s!r}", field="--duration")
    # a piecewise-linear profile reaches its extremes on [0, duration] at the ends or at
    # its knots (both values of a jump are knots)
    reached = [(0.0, float(profile(0.0))), (float(duration_s), float(profile(float(duration_s))))]
    reached += [(t, u) for t, u in zip(profile.t_s, profile.u_V) if 0.0 < t < duration_s]
    for t, u in sorted(reached):
        try:
            cfg.supply.setpoint_V(u)
        except RigError as exc:
            raise RigError(f"{exc.reason} (the voltage profile at t = {t:g} s); nothing was sent",
                           path=exc.path, field=exc.field) from None
    return Plan(profile, float(duration_s), cfg.acquisition.lead_in_s, cfg.supply.slew_V_per_s)


def check_outputs(out, force: bool, extra: tuple[Path, ...] = ()) -> None:
    """RigError if the recording, its partial file, its raw log (or ``extra``) exist and not force."""
    out = refuse_existing(out, force, need_dir=True)
    partial = out.with_name(out.name + PARTIAL_SUFFIX)
    for path, what in ((partial, "a partial recording of an earlier run (recover or remove it) "),
                       (rawlog_path(out), "a raw log of an earlier run "), *((p, "") for p in extra)):
        refuse_existing(path, force, what)


# ------------------------------------------------------------------ frames to samples


class SampleBuilder:
    """Frames to samples: angles from the counts (the config's axes), the commanded voltage.

    The voltage of a sample is the last setpoint commanded at or before its device
    time (0 V before the first). Commands must come in increasing device time.
    """

    def __init__(self, theta_axis: EncoderAxis, phi_axis: EncoderAxis):
        self.theta_axis, self.phi_axis = theta_axis, phi_axis
        self._cmd_t: list[float] = []
        self._cmd_u: list[float] = []

    def command(self, t_s: float, u_V: float) -> None:
        """A setpoint u_V (V) in effect from device time t_s (s)."""
        if self._cmd_t and t_s < self._cmd_t[-1]:
            raise ValueError(f"command at {t_s} s before the previous one at {self._cmd_t[-1]} s")
        self._cmd_t.append(float(t_s))
        self._cmd_u.append(float(u_V))

    def voltage_at(self, t_s: np.ndarray) -> np.ndarray:
        """The setpoint (V) in effect at device times t_s (s)."""
        i = np.searchsorted(np.asarray(self._cmd_t), t_s, side="right") - 1
        return np.where(i >= 0, np.asarray(self._cmd_u + [0.0])[i], 0.0)

    def samples(self, f: Frames) -> dict[str, np.ndarray]:
        """The samples of frames, as RecordingWriter.append's keyword arguments."""
        return dict(time_s=f.t_s, theta_rad=self.theta_axis.to_rad(f.theta_counts),
                    phi_rad=self.phi_axis.to_rad(f.phi_counts), voltage_V=self.voltage_at(f.t_s),
                    theta_counts=f.theta_counts, phi_counts=f.phi_counts)

    def applied_profile(self) -> VoltageProfile:
        """The setpoints as commanded, a sequence of steps in device time (0 V before)."""
        if not self._cmd_t:
            return VoltageProfile((0.0,), (0.0,))
        return VoltageProfile.steps(self._cmd_t, self._cmd_u)


def _stats(c: Counts) -> AcquisitionStats:
    return AcquisitionStats(frames=c.frames_ok, crc_failures=c.crc_failures, lost_frames=c.lost_frames, gaps=c.gaps)


def _devices_toml(h: dict, first_ticks: int | None) -> str:
    enc = {"identity": h["encoder_identity"], "protocol_version": ".".join(map(str, h["protocol_version"])),
           "counts_per_rev": list(h["counts_per_rev"]), "tick_hz": h["tick_hz"], "rate_hz": h["rate_hz"]}
    if h.get("encoder_warnings"):
        enc["warnings"] = list(h["encoder_warnings"])  # e.g. a rate the device rounded
    if first_ticks is not None:
        enc["first_ticks"] = first_ticks  # the raw tick count of the first frame: t = 0 of the recording
    return toml_tables([("encoder", enc), ("supply", {"identity": h["supply_identity"]})])


def _meta(h: dict, status: str, first_ticks, initial, stats: AcquisitionStats, profile_text: str) -> RecordingMeta:
    """The recording's metadata, from the raw log's header (the same for a run and its recovery)."""
    return RecordingMeta(source=h["source"], sample_rate_hz=h["rate_hz"], status=status,
                         voltage_profile=profile_text, initial=initial,
                         encoder=EncoderResolution(*h["counts_per_rev"]), params=h["params"], config=h["config"],
                         devices=_devices_toml(h, first_ticks), stats=stats,
                         software_version=h["software_version"],
                         library_versions=h.get("library_versions", ""), created_utc=h["created_utc"],
                         **asdict(RunNotes(**h.get("run_notes", {}))))  # raw logs before the notes lack them


# ------------------------------------------------------------------ device time


class DeviceClock:
    """Device time now (s, the recording's time), from when frames arrived.

    A frame stamped t_i that arrived at host time h_i was made no later than h_i,
    so device time at host time h is at least t_i + ratio (h - h_i); the clock
    takes the largest of these bounds over the frames of the last window_s of
    host time. A host that reads its frames late (a loaded machine) therefore
    cannot make the clock lag, as long as some frame of the window came on time;
    the window keeps a rate error (a crystal's 100 ppm) to ratio error x window_s.
    The clock is never earlier than just after the last frame received and never
    runs backwards.

    ratio: device seconds per host second (1 for hardware, a simulated rig's
    speed); None measures it (1 until MIN_BASELINE_S of host time), for a device
    whose speed is not known: from the lower convex hull of the arrivals (t_i, h_i),
    the frames that came soonest after they were made. Between the first and the
    latest frame, a late first frame would make the ratio too large and the clock
    run ahead of the device.
    """

    MIN_BASELINE_S = 0.1

    def __init__(self, rate_hz: float, ratio: float | None = None, window_s: float = 2.0):
        self._after_s = 0.5 / rate_hz
        self._ratio, self._window_s = ratio, window_s
        self._frames: deque[tuple[float, float]] = deque()  # (host s, device s) of the last window_s
        self._hull_t: list[float] = []  # lower hull of (device s, host s) over every frame (for the ratio)
        self._hull_h: list[float] = []
        self._t_last = -math.inf
        self._now = -math.inf

    def update(self, host_s: float, t_s: float) -> None:
        if self._frames and self._frames[-1] == (host_s, t_s):
            return  # the same frame again (the reader's newest, then its chunk taken)
        self._frames.append((host_s, t_s))
        while self._frames[0][0] < host_s - self._window_s:
            self._frames.popleft()
        if self._ratio is None and t_s > self._t_last:
            ht, hh = self._hull_t, self._hull_h
            while len(ht) >= 2 and ((ht[-1] - ht[-2]) * (host_s - hh[-2]) - (hh[-1] - hh[-2]) * (t_s - ht[-2])) <= 0:
                ht.pop()
                hh.pop()
            ht.append(t_s)
            hh.append(host_s)
        self._t_last = max(self._t_last, t_s)

    def ratio(self) -> float:
        """Device seconds per host second, given or measured.

        Measured: the chord of the lower hull between its vertices nearest a
        quarter and three quarters of the device time so far (two frames that
        came soon after they were made, half the baseline apart).
        """
        if self._ratio is not None:
            return self._ratio
        ht, hh = self._hull_t, self._hull_h
        if len(ht) < 2 or hh[-1] - hh[0] < self.MIN_BASELINE_S:
            return 1.0
        span = ht[-1] - ht[0]
        i = min(bisect.bisect_left(ht, ht[0] + 0.25 * span), len(ht) - 2)
        j = max(bisect.bisect_left(ht, ht[0] + 0.75 * span), i + 1)
        return (ht[j] - ht[i]) / (hh[j] - hh[i]) if hh[j] > hh[i] else 1.0

    def now(self, host_s: float) -> float | None:
        """Device time at host time host_s (time.monotonic()), or None before the first frame."""
        if not self._frames:
            return None
        r = self.ratio()
        bound = max(t - r * h for h, t in self._frames) + r * host_s
        self._now = max(bound, self._t_last + self._after_s, self._now)
        return self._now


# ------------------------------------------------------------------ signals


class _SignalGuard:
    """Ctrl-C (SIGINT) and SIGTERM during a run ask it to stop; during the shutdown they are only counted.

    So a second Ctrl-C cannot skip the 0 V. Installed only in the main thread (Python
    delivers signals there). restore: put the previous handlers back on exit (the CLI
    keeps these until it exits, so a late Ctrl-C cannot interrupt the final report).
    """

    def __init__(self, notify: Callable[[str], None] | None, restore: bool):
        self.count = 0
        self.name: str | None = None
        self.shutting_down = False
        self._notify, self._restore, self._old = notify, restore, {}

    def _handle(self, signum, frame) -> None:
        self.count += 1
        self.name = self.name or signal.Signals(signum).name
        if self.shutting_down and self._notify:
            self._notify(f"{signal.Signals(signum).name} again: ignored, the shutdown goes on (0 V, output off)")

    def __enter__(self) -> _SignalGuard:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        if self._restore:
            for sig, old in self._old.items():
                signal.signal(sig, old)


# ------------------------------------------------------------------ results


@dataclass(frozen=True)
class RunStatus:
    """What the live display shows; device times in s."""

    elapsed_s: float  # device time since the first frame
    end_s: float  # device time at which the profile ends
    phase: str  # "lead-in", "profile"
    frame_rate_hz: float  # frames per second of host time, over the last update interval
    frames: int
    lost_frames: int
    crc_failures: int
    crank_speed_rad_s: float  # over the last 0.1 s of device time
    voltage_V: float  # the setpoint in effect


@dataclass(frozen=True)
class AcquisitionResult:
    """How a run ended.

    path: the recording (its .partial file if it could not be closed); rawlog: the
    raw log; stats: as in the recording; counts: all the parser counted (garbage
    bytes too); supply_safe: 0 V and output off read back from the supply at the end;
    interrupts: Ctrl-C / SIGTERM received; first_ticks: raw tick count of the first
    frame (t = 0); error: the exception that stopped the run, if any.
    """

    status: str
    message: str
    path: Path
    rawlog: Path
    n_samples: int
    stats: AcquisitionStats
    counts: Counts
    supply_safe: bool
    interrupts: int
    first_ticks: int | None
    tick_hz: int
    error: BaseException | None = None

    @property
    def exit_code(self) -> int:
        """0 for a complete run with the supply safe, else non-zero (EXIT_CODES)."""
        if self.status == "complete" and not self.supply_safe:
            return EXIT_CODES["error"]
        return EXIT_CODES[self.status]


@dataclass(frozen=True)
class DryRunReport:
    """What a dry run found: the plan and the devices' identities."""

    plan: Plan
    encoder: EncoderInfo
    supply_identity: str


# ------------------------------------------------------------------ the run


def _run_toml(plan: Plan, out: Path, notes: str) -> str:
    run = {"duration_s": plan.duration_s, "lead_in_s": plan.lead_in_s, "profile": plan.profile.to_json(),
           "out": str(out)}
    return toml_tables([("run", run)]) + notes


def dry_run(cfg: RigConfig, profile: VoltageProfile, duration_s: float, out=None, *, force: bool = False,
            extra_outputs: tuple[Path, ...] = ()) -> DryRunReport:
    """Check the config, the profile against the limits, the outputs and the devices' identities.

    Opens both ports and talks to the devices (identity, resolution, rate), but sends
    no START, no VOLT, no OUTP: nothing is switched on.
    """
    plan = check_plan(cfg, profile, duration_s)
    if out is not None:
        check_outputs(out, force, extra_outputs)
    with Supply(cfg.supply) as supply, EncoderDevice(cfg.encoder) as enc:
        return DryRunReport(plan, enc.info, supply.identity)


def acquire(cfg: RigConfig, profile: VoltageProfile, duration_s: float, out, *, force: bool = False,
            source: str = "hardware", params_toml: str = "", notes_toml: str = "", run_notes: RunNotes | None = None,
            on_status: Callable[[RunStatus], None] | None = None,
            notify: Callable[[str], None] | None = None, restore_signals: bool = True,
            clock_ratio: float | None = None, stop: Callable[[], bool] | None = None) -> AcquisitionResult:
    """Record a run to ``out`` (HDF5, docs/format.md) with its raw log ``out + '.raw'``.

    profile: the voltage profile (V) from lead_in_s on; duration_s: its length (s).
    source: the recording's source; params_toml: its ``params`` ("" keeps a
    simulated rig's parameters out); notes_toml: TOML tables added to its ``config``;
    run_notes: who, what and why (operator, sample, note, tags), kept in the raw log's header too.
    on_status: called with a RunStatus every 0.25 s; notify: called with a line of
    text when the run starts stopping and for a Ctrl-C during the shutdown.
    clock_ratio: device seconds per host second, by which commands are timed
    (acquire_sim passes the simulated rig's speed); None estimates it.
    stop: asked every turn of the loop (at most 50 ms apart); True stops the run
    as a Ctrl-C does (status "interrupted", 0 V, output off), so that a notebook
    or another thread can stop it (e.g. ``stop=event.is_set``). Signals are
    watched only when acquire runs in the main thread.

    RigError before anything is switched on (a voltage outside the limits, an
    existing output without force, a device that does not answer). Once the supply
    is on, failures do not raise: the run shuts down safely and the result says how
    it ended (status, message, exit_code).
    """
    plan = check_plan(cfg, profile, duration_s)
    out = Path(out)
    check_outputs(out, force)
    supply = Supply(cfg.supply)
    supply.open()
    enc = EncoderDevice(cfg.encoder)
    try:
        enc.open()
    except BaseException:
        supply.close()
        raise
    header = {
        "format": RAWLOG_FORMAT, "version": 1, "created_utc": utc_now(), "software_version": software_version(),
        "library_versions": library_versions(), "source": source, "params": params_toml, "config": cfg.to_toml() + "\n" + _run_toml(plan, out, notes_toml),
        "encoder_identity": enc.info.identity, "protocol_version": list(enc.info.version),
        "counts_per_rev": list(enc.info.counts_per_rev), "tick_hz": enc.info.tick_hz, "rate_hz": enc.info.rate_hz,
        "encoder_warnings": list(enc.info.warnings), "supply_identity": supply.identity, "initial_window_s": INITIAL_WINDOW_S,
        # in the header, so that `rig recover` rebuilds them with the rest of the metadata
        "run_notes": asdict(run_notes or RunNotes()),
    }
    try:
        rawlog = RawLogWriter(rawlog_path(out), header, force=force)
    except BaseException:
        enc.close()
        supply.close()
        raise
    for warning in enc.info.warnings:
        if notify is not None:
            notify(f"warning: {warning}")
    run = _Run(cfg, plan, out, force, header, supply, enc, rawlog, clock_ratio)
    with _SignalGuard(notify, restore_signals) as guard:
        return run.execute(guard, on_status, notify, stop)


class _Run:
    """The state of one acquisition between switching on and closing the files."""

    def __init__(self, cfg, plan, out, force, header, supply, enc, rawlog, clock_ratio):
        self.cfg, self.plan, self.out, self.force, self.header = cfg, plan, out, force, header
        self.supply, self.enc, self.rawlog = supply, enc, rawlog
        self.rate_hz = enc.info.rate_hz
        self.builder = SampleBuilder(cfg.encoder.theta, cfg.encoder.phi)
        self.clock = DeviceClock(self.rate_hz, clock_ratio)
        self.counts = Counts()
        self.writer: RecordingWriter | None = None
        self.pending: list[dict] = []  # samples received before the writer exists
        self.first_ticks: int | None = None
        self.t_last: float | None = None
        self.last_frame_host = time.monotonic()
        self.u_sent = 0.0  # the last setpoint commanded, V
        self.u_limited = 0.0  # the slew-limited target, V
        self.t_limited: float | None = None  # device time of the last slew-limiter step
        self.t_command = -math.inf  # device time of the last command
        self.host_command = -math.inf
        self.recent: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))  # t, theta of the last samples

    # -------------------------------------------------------- the run's phases

    def execute(self, guard: _SignalGuard, on_status, notify, stop=None) -> AcquisitionResult:
        status, message, error = "complete", "", None
        # The profile is evaluated by compiled code whose first call loads it (about a second): done
        # here, that second does not fall at the profile's first step, where it would send the step
        # late (and, on the simulated rig at 20 x real time, leave the host 20 s behind its frames).
        self.plan.target_V(self.plan.lead_in_s)
        try:
            self.supply.set_voltage(0.0)
            self.rawlog.event(event="volt", t_s=None, u_V=0.0)
            self.supply.set_output(True)
            self.rawlog.event(event="output", t_s=None, on=True)
            self.enc.start()
            self.last_frame_host = time.monotonic()
            status, message = self._loop(guard, on_status, stop)
        except Disconnected as exc:
            status, message = "disconnected", str(exc)
        except DeviceError as exc:  # a supply error (SupplyError), a device that answered wrongly
            status, message = "error", str(exc)
        except KeyboardInterrupt:  # only when the guard could not be installed (not the main thread)
            status, message = "interrupted", "stopped by KeyboardInterrupt"
        except BaseException as exc:  # noqa: BLE001 -- any failure must end in the safe state
            status, message, error = "error", f"{type(exc).__name__}: {exc}", exc
        guard.shutting_down = True
        if notify and status != "complete":
            notify(f"stopping ({status}{': ' + message if message else ''}); setting 0 V and switching the output off")
        return self._shutdown(status, message, error, guard)

    def _loop(self, guard: _SignalGuard, on_status, stop) -> tuple[str, str]:
        acq = self.cfg.acquisition
        now = time.monotonic()
        next_flush, next_check = now + acq.flush_interval_s, now + acq.supply_check_interval_s
        next_status = now + STATUS_INTERVAL_S
        frames_at_status, host_at_status = 0, now
        while True:
            if guard.count:
                return "interrupted", f"stopped by {guard.name}" + (" (Ctrl-C)" if guard.name == "SIGINT" else "")
            if stop is not None and stop():
                return "interrupted", "stopped by the caller (stop)"
            chunk = self.enc.read_chunk(timeout_s=0.05)
            now = time.monotonic()
            if chunk is not None:
                self._take(chunk)
            if self.t_last is not None and self.t_last >= self.plan.end_s - 0.5 / self.rate_hz:
                return "complete", ""
            if now - self.last_frame_host > acq.stall_timeout_s:
                return "disconnected", (f"the stream stalled: no frames for {acq.stall_timeout_s:g} s"
                                        f" (encoder.port {self.cfg.encoder.port})")
            # a fresh host time: _take's writes (the HDF5 file's creation among them) would date the
            # command early by their duration, times the speed on a simulated rig
            self._follow_profile(time.monotonic())
            if now >= next_check:
                self.supply.check_errors()
                next_check = now + acq.supply_check_interval_s
            if now >= next_flush:
                self._flush()
                next_flush = now + acq.flush_interval_s
            if on_status is not None and now >= next_status:
                rate = (self.counts.frames_ok - frames_at_status) / max(now - host_at_status, 1e-9)
                frames_at_status, host_at_status = self.counts.frames_ok, now
                on_status(self._status(rate))
                next_status = now + STATUS_INTERVAL_S

    def _shutdown(self, status: str, message: str, error, guard: _SignalGuard) -> AcquisitionResult:
        """0 V and output off first, then the stream and the files; each step whatever the others did."""
        notes = [message] if message else []
        supply_safe = False
        try:
            t = self.clock.now(time.monotonic())
            self._log_command(t, 0.0)
            errors = self.supply.safe_off()
            self.rawlog.event(event="output", t_s=t, on=False)
            supply_safe = self.supply.voltage_V() == 0.0 and not self.supply.output_on()
            if not supply_safe:
                notes.append("THE SUPPLY DID NOT CONFIRM 0 V AND OUTPUT OFF: check it by hand")
            if errors:
                notes.append("the supply reports: " + "; ".join(f"{c}, {m}" for c, m in errors))
                if status == "complete":
                    status = "error"
        except (DeviceError, OSError) as exc:
            notes.append(f"COULD NOT SWITCH THE SUPPLY OFF ({exc}): switch it off by hand")
            if status == "complete":
                status = "disconnected" if isinstance(exc, Disconnected) else "error"
        try:
            self.enc.stop()
        except DeviceError:
            pass  # gone already, or it did not answer: the frames up to now are still taken below
        try:
            while (chunk := self.enc.read_chunk(timeout_s=0)) is not None:
                self._take(chunk)
        except DeviceError:
            pass
        self.enc.close()
        self.supply.close()
        message = "; ".join(notes)
        self.rawlog.event(event="end", status=status, message=message)
        self.rawlog.close()
        path = self.out
        try:
            self._ensure_writer()
            path = self.writer.close(status, _stats(self.counts),
                                     voltage_profile=self.builder.applied_profile().to_json())
        except (RigError, OSError) as exc:
            message += f"; the recording could not be closed ({exc}); rebuild it with `rig recover {self.rawlog.path}`"
            path = self.writer.partial_path if self.writer is not None else self.out
            if status == "complete":
                status = "error"
        n = self.writer.n_flushed if self.writer is not None else 0
        return AcquisitionResult(status, message, Path(path), self.rawlog.path, n, _stats(self.counts), self.counts,
                                 supply_safe, guard.count, self.first_ticks, int(self.header["tick_hz"]), error)

    # -------------------------------------------------------- pieces

    def _take(self, chunk) -> None:
        """One read of the encoder: to the raw log at once, then to the recording."""
        self.rawlog.chunk(chunk.raw)
        self.counts = self.counts + chunk.frames.counts
        f = chunk.frames
        if not len(f):
            return
        if self.first_ticks is None:
            self.first_ticks = int(f.ticks[0])
        samples = self.builder.samples(f)
        if self.writer is None:
            self.pending.append(samples)
            if f.t_s[-1] >= INITIAL_WINDOW_S:
                self._ensure_writer()
        else:
            self.writer.append(**samples)
        self.clock.update(chunk.host_time_s, float(f.t_s[-1]))
        self.t_last = float(f.t_s[-1])
        self.last_frame_host = chunk.host_time_s
        t, th = self.recent
        keep = t > self.t_last - 0.1
        self.recent = (np.concatenate([t[keep], f.t_s]), np.concatenate([th[keep], samples["theta_rad"]]))

    def _ensure_writer(self) -> None:
        """Create the recording once the initial state is known (its metadata cannot change later)."""
        if self.writer is not None:
            return
        cat = {k: np.concatenate([p[k] for p in self.pending]) for k in self.pending[0]} if self.pending else None
        initial = (read_initial_state(cat["time_s"], cat["theta_rad"], cat["phi_rad"],
                                      counts_per_rev=tuple(self.header["counts_per_rev"])) if cat else None)
        meta = _meta(self.header, "interrupted", self.first_ticks, initial, AcquisitionStats(), "")
        self.writer = RecordingWriter(self.out, meta, counts=True, force=self.force)
        if cat is not None:
            self.writer.append(**cat)
        self.pending = []
        self._flush()

    def _flush(self) -> None:
        if self.writer is not None:
            self.writer.flush(_stats(self.counts))
        self.rawlog.sync()

    def _follow_profile(self, host_s: float) -> None:
        """Move the setpoint toward the profile, at most slew_V_per_s, at most every MIN_COMMAND_INTERVAL_S."""
        newest = self.enc.newest_frame()
        if newest is not None:  # frames still in the queue, read on time while this loop wrote (at 20 x
            self.clock.update(*newest)  # real time the first command came 0.35 s late)
        t = self.clock.now(host_s)
        if t is None:
            return  # no frame yet: nothing to time the profile by
        target = self.plan.target_V(t)
        if self.t_limited is not None:  # the slew line, in device time (no bound on a turn's stretch of it)
            self.u_limited = self.cfg.supply.slew_toward(self.u_limited, target, t - self.t_limited, math.inf)
        self.t_limited = t
        # and no command further from the last than a short stretch of that line (a late turn)
        longest = longest_slew_step_s(self.clock.ratio())
        u = round(self.cfg.supply.slew_toward(self.u_sent, self.u_limited, t - self.t_command, longest), 3)
        if abs(u - self.u_sent) >= SETPOINT_STEP_V / 2 and host_s - self.host_command >= MIN_COMMAND_INTERVAL_S:
            self._log_command(t, u)
            self.supply.set_voltage(u)
            self.u_sent, self.host_command = u, host_s

    def _log_command(self, t_s: float | None, u_V: float) -> None:
        """Log a setpoint before it is sent: a crash while sending still leaves it in the raw log."""
        if t_s is not None:
            t_s = max(t_s, self.t_command + 1e-9)  # commands in increasing device time
            self.t_command = t_s
            self.builder.command(t_s, u_V)
        self.rawlog.event(event="volt", t_s=t_s, u_V=u_V)

    def _status(self, frame_rate_hz: float) -> RunStatus:
        t, th = self.recent
        speed = float((th[-1] - th[0]) / (t[-1] - t[0])) if len(t) > 1 and t[-1] > t[0] else 0.0
        elapsed = self.t_last or 0.0
        c = self.counts
        return RunStatus(elapsed, self.plan.end_s, "lead-in" if elapsed < self.plan.lead_in_s else "profile",
                         frame_rate_hz, c.frames_ok, c.lost_frames, c.crc_failures, speed, self.u_sent)


# ------------------------------------------------------------------ recover


@dataclass(frozen=True)
class RecoverResult:
    """A recording rebuilt from a raw log: where, its status, samples and stats.

    ended: the raw log has the run's end record (else the run died: status
    'interrupted'); torn_bytes: bytes of a last record cut by the crash, ignored.
    """

    path: Path
    status: str
    n_samples: int
    stats: AcquisitionStats
    ended: bool
    torn_bytes: int


def recording_from_rawlog(path) -> tuple[Recording, bool, int]:
    """The recording a raw log holds, whether the log has its end record, and its torn bytes."""
    log = read_rawlog(path)
    h = log.header
    if h.get("format") != RAWLOG_FORMAT or h.get("version") != 1:
        raise RigError(f"unknown raw log format {h.get('format')!r} version {h.get('version')!r}", path=path)
    cfg = rig_config_from_toml(h["config"], source=f"{path} (header)")
    parser = FrameParser(h["tick_hz"], h["rate_hz"], first_seq=0)
    builder = SampleBuilder(cfg.encoder.theta, cfg.encoder.phi)
    counts, parts, first_ticks, status = Counts(), [], None, None
    for r in log.records:
        if r.kind == CHUNK:
            f = parser.feed(r.payload)
            counts = counts + f.counts
            if len(f):
                first_ticks = int(f.ticks[0]) if first_ticks is None else first_ticks
                parts.append(builder.samples(f))
        elif r.kind == EVENT:
            e = r.json()
            if e.get("event") == "volt" and e.get("t_s") is not None:
                builder.command(e["t_s"], e["u_V"])
            elif e.get("event") == "end":
                status = e["status"]
    names = ("time_s", "theta_rad", "phi_rad", "voltage_V", "theta_counts", "phi_counts")
    cat = {k: np.concatenate([p[k] for p in parts]) if parts else np.zeros(0, dtype=np.int64 if "counts" in k else float)
           for k in names}
    initial = read_initial_state(cat["time_s"], cat["theta_rad"], cat["phi_rad"], h["initial_window_s"],
                                 tuple(h["counts_per_rev"]))
    meta = _meta(h, status or "interrupted", first_ticks, initial, _stats(counts),
                 builder.applied_profile().to_json())
    return Recording(meta=meta, **cat), status is not None, log.torn_bytes


def recover(rawlog, out=None, *, force: bool = False) -> RecoverResult:
    """Rebuild the recording of a run from its raw log (``rig recover``); returns where it went.

    out: default the raw log's name without '.raw' (``run-001.h5.raw`` -> ``run-001.h5``).
    The status is the run's if the raw log has its end, else 'interrupted'.
    """
    rawlog = Path(rawlog)
    if out is None:
        if not rawlog.name.endswith(RAW_SUFFIX):
            raise RigError(f"cannot name the recording: the raw log's name does not end in {RAW_SUFFIX!r};"
                           " give --out", path=rawlog)
        out = rawlog.with_name(rawlog.name[: -len(RAW_SUFFIX)])
    refuse_existing(out, force)  # before reading a log of maybe hours; the writer refuses too
    rec, ended, torn = recording_from_rawlog(rawlog)
    path = write_recording(out, rec, force=force)
    return RecoverResult(path, rec.meta.status, len(rec), rec.meta.stats, ended, torn)


# ------------------------------------------------------------------ against the simulated rig


def acquire_sim(cfg: RigConfig, profile: VoltageProfile, duration_s: float, out, *, params=None,
                speed: float = 1.0, faults=None, reveal_params: bool = False, force: bool = False,
                **acquire_kw) -> tuple[AcquisitionResult, object]:
    """``acquire`` against the simulated rig (rig.simdevice) in a child process, on pseudo-terminals.

    cfg's encoders, rate, baud and polarity are simulated; its ports are replaced by
    the simulated rig's. params: the model's parameter set (may hold hidden effects);
    it stays out of the recording unless reveal_params, and goes, with what the
    simulated rig did (its voltage log, its supply at the end, the faults it
    injected), to the ground-truth file ``out + '.truth.toml'``. Returns the result
    and the simulated rig's final SimState (None if it could not be read).
    """
    from model.params import paper_params, params_to_toml
    from rig.simdevice import Faults

    params = paper_params() if params is None else params
    faults = Faults() if faults is None else faults
    check_plan(cfg, profile, duration_s)
    check_outputs(out, force, (truth_path(out),))
    params_toml = params_to_toml(params)
    notes = toml_tables([("run.sim", {"speed": float(speed),
                                      "params": "recorded in the params attribute" if reveal_params else
                                      "hidden (see the ground-truth file of the run)",
                                      "faults": _faults_text(faults)})]) + acquire_kw.pop("notes_toml", "")
    with simulated_rig(cfg, params, speed=speed, faults=faults) as (sim, sim_cfg):
        result = acquire(sim_cfg, profile, duration_s, out, force=force, source="simulated",
                         params_toml=params_toml if reveal_params else "", notes_toml=notes,
                         clock_ratio=speed, **acquire_kw)
        try:
            state = sim.state()
        except RuntimeError:
            state = None
    if state is not None:
        write_text(truth_path(out), _truth_toml(state, params_toml, speed, faults, result), force)
    return result, state


@contextmanager
def simulated_rig(cfg: RigConfig, params=None, *, speed: float = 1.0, faults=None):
    """The simulated rig in a child process, with cfg's encoders, rate, baud and polarity.

    Yields (SimRigProcess, cfg with the simulated rig's ports); stops it on exit.
    """
    from rig.simdevice import Faults, SimRigProcess

    if not speed > 0:
        raise RigError(f"must be > 0, got {speed!r}", field="--speed")
    sim = SimRigProcess(params, theta_axis=cfg.encoder.theta, phi_axis=cfg.encoder.phi, rate_hz=cfg.encoder.rate_hz,
                        baud=cfg.encoder.baud, polarity=cfg.supply.polarity, speed=speed,
                        faults=Faults() if faults is None else faults)
    try:
        sim.start()
    except RuntimeError as exc:
        raise RigError(str(exc), field="--sim") from None
    try:
        yield sim, replace(cfg, encoder=replace(cfg.encoder, port=sim.encoder_path),
                           supply=replace(cfg.supply, port=sim.supply_path, visa_address=None))
    finally:
        sim.stop()


def _faults_text(faults) -> str:
    from dataclasses import asdict

    active = [f"{k}={v}" for k, v in asdict(faults).items() if v not in (None, 0.0) and k != "seed"]
    return f"{', '.join(active)} (seed {faults.seed})" if active else "none"


def _truth_toml(state, params_toml: str, speed: float, faults, result: AcquisitionResult) -> str:
    from dataclasses import asdict

    t, u = zip(*state.voltage_log)
    first = None if result.first_ticks is None else float(state.sample_time_s([result.first_ticks])[0])
    head = ("# Ground truth of a simulated run (rig acquire --sim): what the recording does not say.\n"
            "# voltage_log: device time (s since the simulated rig started) from which each motor voltage\n"
            "# was applied; first_sample_device_time_s: the device time of the recording's t = 0.\n\n")
    sim = {"speed": float(speed), "tick_start": state.tick_start, "tick_hz": state.tick_hz, "params": params_toml}
    if first is not None:
        sim["first_sample_device_time_s"] = first
    return head + toml_tables([
        ("sim", sim),
        ("faults", {k: v for k, v in asdict(faults).items() if v is not None}),
        ("injected", asdict(state.stats)),
        ("supply_after_run", {"setpoint_V": state.setpoint_V, "output": state.output, "tripped": state.tripped,
                              "motor_voltage_V": state.motor_voltage_V}),
        ("voltage_log", {"t_s": list(t), "u_V": list(u)}),
    ])


def load_truth(path) -> dict:
    """The ground-truth file of a simulated run, as a dict (see _truth_toml)."""
    return read_toml(path, "ground-truth file")

