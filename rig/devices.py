"""Drivers for the rig's two serial devices, one small class each, over pyserial.

``EncoderDevice`` speaks the binary protocol of docs/protocol.md (Sect. 1): it opens
the port exclusively, waits for the device's hello with a deadline, reads in large
chunks on a reader thread and parses them there (rig.protocol.FrameParser), handing
``Chunk`` objects (the raw bytes and their frames) to the caller through a queue.

``Supply`` speaks the SCPI subset of Sect. 2 and refuses a voltage outside the
configured limits before anything is sent. Its lines go over a serial port
(``SerialLine``, pyserial, the default) or a VISA resource (``VisaLine``, pyvisa,
imported only when ``supply.visa_address`` is configured).

Both take their settings from rig.config. Errors: ``DeviceError`` (a RigError, so the
CLI shows it as one red line) for a device that does not answer, answers wrongly or
reports an error; its subclass ``Disconnected`` when the port goes away.
"""
from __future__ import annotations

import math
import queue
import re
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass

import serial

from model.errors import RigError
from rig.config import EncoderConfig, SupplyConfig
from rig.protocol import HELLO, PROTOCOL_VERSION, REPLY, FrameParser, Frames, Message


class DeviceError(RigError):
    """A device did not answer in time, answered wrongly, or reported an error."""


class Disconnected(DeviceError):
    """The port went away (cable pulled, device reset): pyserial read no data or failed."""


class SupplyError(DeviceError):
    """The supply's error queue held errors; ``errors`` lists them as (code, message)."""

    def __init__(self, reason: str, errors: list[tuple[int, str]], *, path=None):
        super().__init__(reason, path=path)
        self.errors = errors


def open_port(url: str, baud: int, timeout_s: float) -> serial.SerialBase:
    """Open a serial port (a path or a pyserial URL) exclusively; DeviceError if it fails."""
    try:
        return serial.serial_for_url(url, baudrate=baud, timeout=timeout_s, write_timeout=2.0, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise DeviceError(f"cannot open the port: {exc}", path=url) from None


@dataclass(frozen=True)
class Chunk:
    """One read from the encoder device while streaming.

    host_time_s: time.monotonic() when the read returned, s (for rate displays and
    stall detection only; sample times come from the device's ticks).
    raw: the bytes read, unchanged (for the raw log). frames: what they parse to.
    Parsing the concatenated ``raw`` of all chunks of a stream with a fresh
    ``EncoderDevice.new_parser()`` gives the concatenated ``frames``.
    """

    host_time_s: float
    raw: bytes
    frames: Frames


@dataclass(frozen=True)
class EncoderInfo:
    """What the encoder device said about itself at the handshake."""

    identity: str
    version: tuple[int, int]
    counts_per_rev: tuple[int, int]  # theta, phi
    tick_hz: int
    rate_hz: float  # what RATE? answered: the rate the device samples at
    warnings: tuple[str, ...] = ()  # one line each, e.g. the device rounded the rate


class EncoderDevice:
    """The encoder data-acquisition device (docs/protocol.md, Sect. 1).

    Use as a context manager, or call ``open()`` and ``close()``::

        with EncoderDevice(cfg.encoder) as enc:
            enc.start()
            chunk = enc.read_chunk(timeout_s=0.5)   # Chunk or None; raises Disconnected
            enc.stop()

    read_interval_s: how long one read waits to gather bytes (the chunk size).
    """

    HELLO_RETRY_S = 0.25
    CHUNK_BYTES = 1024  # with less than this waiting, a read waits read_interval_s for more;
    # with more (a fast stream, or a backlog) it reads at once: a pty or N_TTY buffer holds
    # only about 4 kB, and sleeping on a full one would stall the device

    def __init__(self, cfg: EncoderConfig, *, read_interval_s: float = 0.02):
        self.cfg = cfg
        self.read_interval_s = read_interval_s
        self.info: EncoderInfo | None = None
        self._ser: serial.SerialBase | None = None
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()
        self._lock = threading.Lock()
        self._parser = FrameParser(tick_hz=1.0, first_seq=None)  # messages only, until start()
        self._streaming = False
        self._replies: queue.Queue = queue.Queue()
        self._chunks: queue.Queue = queue.Queue()
        self._error: DeviceError | None = None
        self._newest: tuple[float, float] | None = None  # (host s, device s) of the newest frame read

    # ------------------------------------------------------------ open and close

    def open(self) -> EncoderInfo:
        """Open the port, do the handshake, query the device and set its rate."""
        if self._ser is not None:
            raise DeviceError("the device is already open", path=self.cfg.port)
        self._ser = open_port(self.cfg.port, self.cfg.baud, self.read_interval_s)
        self._closing.clear()
        self._replies, self._chunks, self._error, self._newest = queue.Queue(), queue.Queue(), None, None
        self._parser, self._streaming, self.info = FrameParser(tick_hz=1.0, first_seq=None), False, None
        self._thread = threading.Thread(target=self._reader, name=f"encoder-reader {self.cfg.port}", daemon=True)
        self._thread.start()
        try:
            self._write("STOP")  # a previous host may have left it streaming
            version, identity = self._handshake()
            theta_cpr, phi_cpr = (int(v) for v in self.query("RES?").split(","))
            tick_hz = int(self.query("TICK?"))
            sent = f"{self.cfg.rate_hz:.9g}"
            self.query(f"RATE {sent}")
            reply = self.query("RATE?")
            rate_hz = float(reply)
            if tick_hz <= 0 or not (math.isfinite(rate_hz) and rate_hz > 0):
                raise ValueError(f"TICK? {tick_hz}, RATE? {reply!r} (both must be > 0)")
        except ValueError as exc:
            self.close()
            raise DeviceError(f"unexpected answer from the encoder device: {exc}", path=self.cfg.port) from None
        except BaseException:
            self.close()
            raise
        warnings = ()
        if rate_hz != float(sent):  # the device rounded it: its rate is the truth (docs/protocol.md, 1.5)
            warnings = (f"the encoder device runs at {rate_hz:.9g} Hz, not the {sent} Hz requested "
                        f"(encoder.rate_hz): its {rate_hz:.9g} Hz is used",)
        self.info = EncoderInfo(identity, version, (theta_cpr, phi_cpr), tick_hz, rate_hz, warnings)
        for name, axis, cpr in (("theta", self.cfg.theta, theta_cpr), ("phi", self.cfg.phi, phi_cpr)):
            if axis.counts_per_rev != cpr:
                self.close()
                raise RigError(
                    f"is {axis.counts_per_rev} but the device {self.cfg.port} reports {cpr} counts per revolution",
                    path=self.cfg.source,
                    field=f"encoder.{name}.counts_per_rev",
                )
        return self.info

    def close(self) -> None:
        """Stop streaming if possible, stop the reader thread, close the port."""
        if self._ser is None:
            return
        if self._streaming and self._error is None:
            try:
                self._write("STOP")
            except DeviceError:
                pass
        self._closing.set()
        try:
            self._ser.cancel_read()
        except (AttributeError, OSError, serial.SerialException):
            pass
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        try:
            self._ser.close()
        except (OSError, serial.SerialException):
            pass
        self._ser = None
        self._streaming = False

    def __enter__(self) -> EncoderDevice:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------ commands

    def query(self, command: str, timeout_s: float | None = None) -> str:
        """Send one command and return the device's REPLY text; DeviceError on ERR or timeout."""
        self._drain(self._replies)
        self._write(command)
        timeout_s = self.cfg.reply_timeout_s if timeout_s is None else timeout_s
        msg = self._wait_message(REPLY, timeout_s)
        if msg is None:
            raise DeviceError(f"no reply to {command!r} within {timeout_s:g} s", path=self.cfg.port)
        if msg.text.startswith("ERR"):
            raise DeviceError(f"{command!r} refused: {msg.text}", path=self.cfg.port)
        return msg.text

    def new_parser(self) -> FrameParser:
        """A parser for this device's stream (for re-parsing a raw log)."""
        return FrameParser(tick_hz=self.info.tick_hz, rate_hz=self.info.rate_hz, first_seq=0)

    def start(self) -> None:
        """Start streaming: every byte read from now on goes into a Chunk."""
        if self.info is None:
            raise DeviceError("the device is not open", path=self.cfg.port)
        with self._lock:
            self._parser = self.new_parser()
            self._streaming = True
        self._drain(self._chunks)
        self.query("START")

    def stop(self) -> None:
        """Stop streaming. The chunks read before the device's OK stay in the queue."""
        try:
            self.query("STOP")
        finally:
            self._streaming = False

    def read_chunk(self, timeout_s: float = 0.5) -> Chunk | None:
        """The next chunk read while streaming, or None after ``timeout_s``; raises Disconnected."""
        try:
            item = self._chunks.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if isinstance(item, DeviceError):
            self._chunks.put(item)  # every later call sees it too
            raise item
        return item

    def newest_frame(self) -> tuple[float, float] | None:
        """(host time s, device time s) of the newest frame read, queued or not; None before one.

        For timing commands: the caller may be behind the queue (writing what it took).
        """
        return self._newest

    # ------------------------------------------------------------ internals

    def _handshake(self) -> tuple[tuple[int, int], str]:
        deadline = time.monotonic() + self.cfg.hello_timeout_s
        while True:
            self._write("HELLO")
            msg = self._wait_message(HELLO, min(self.HELLO_RETRY_S, max(0.0, deadline - time.monotonic())))
            if msg is not None:
                break
            if time.monotonic() >= deadline:
                raise DeviceError(
                    f"no hello from the encoder device within {self.cfg.hello_timeout_s:g} s"
                    f" (is it the right port, and is the baud rate {self.cfg.baud}?)",
                    path=self.cfg.port,
                )
        version = msg.version
        if version is None or version[0] != PROTOCOL_VERSION[0]:
            raise DeviceError(
                f"the device speaks protocol {version}, this software speaks {PROTOCOL_VERSION[0]}.x",
                path=self.cfg.port,
            )
        return version, msg.text

    def _write(self, command: str) -> None:
        if self._error is not None:
            raise self._error
        try:
            self._ser.write(command.encode("ascii") + b"\n")
        except (serial.SerialException, OSError) as exc:
            raise Disconnected(f"write failed: {exc}", path=self.cfg.port) from None

    def _wait_message(self, kind: int, timeout_s: float) -> Message | None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                item = self._replies.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                return None
            if isinstance(item, DeviceError):
                self._replies.put(item)
                raise item
            if item.kind == kind:
                return item

    @staticmethod
    def _drain(q: queue.Queue) -> None:
        try:
            while True:
                item = q.get_nowait()
                if isinstance(item, DeviceError):
                    q.put(item)
                    return
        except queue.Empty:
            pass

    def _reader(self) -> None:
        """The reader thread: large reads, parsed at once; messages and chunks to queues."""
        while not self._closing.is_set():
            # Not one big read(n) with a timeout: if the port goes away during it, pyserial
            # raises and drops the bytes it had gathered. Instead: wait for one byte, let
            # a chunk gather, take what is there with one os.read.
            data, error = b"", None
            try:
                data = self._ser.read(1)  # waits up to read_interval_s
                if data:
                    if self._ser.in_waiting < self.CHUNK_BYTES:
                        time.sleep(self.read_interval_s)
                    waiting = self._ser.in_waiting
                    if waiting:
                        data += self._ser.read(waiting)
            except (serial.SerialException, OSError) as exc:
                # pyserial on Linux: "device reports readiness to read but returned no
                # data" from read, EIO from in_waiting
                error = exc
            if data:
                self._deliver(data)
            if error is not None:
                if not self._closing.is_set():
                    self._error = Disconnected(f"the device went away: {error}", path=self.cfg.port)
                    self._replies.put(self._error)
                    self._chunks.put(self._error)
                return

    def _deliver(self, data: bytes) -> None:
        """Parse one chunk; queue it (while streaming) and the messages in it."""
        now = time.monotonic()
        with self._lock:
            frames = self._parser.feed(data)
            streaming = self._streaming
        # The chunk first: when a caller sees a reply (STOP's OK), its chunk is queued.
        if streaming:
            self._chunks.put(Chunk(now, data, frames))
            if len(frames):
                self._newest = (now, float(frames.t_s[-1]))
        for msg in frames.messages:
            self._replies.put(msg)


# ------------------------------------------------------------------ the supply's link

class SerialLine:
    """Lines of ASCII text over a serial port (pyserial): the supply's default link."""

    READ_POLL_S = 0.05  # the port's read timeout, s; a line is awaited in a loop to a deadline

    def __init__(self, port: str, baud: int):
        self.address = port
        self.hint = f"is it the right port, and is the baud rate {baud}?"
        self._ser = open_port(port, baud, self.READ_POLL_S)

    def write_line(self, text: str) -> None:
        """Send ``text`` and LF."""
        try:
            self._ser.write(text.encode("ascii") + b"\n")
        except (serial.SerialException, OSError) as exc:
            raise Disconnected(f"write failed: {exc}", path=self.address) from None

    def read_line(self, timeout_s: float) -> str | None:
        """One line without its terminator, or None if none came within ``timeout_s`` (s)."""
        deadline = time.monotonic() + timeout_s
        buf = bytearray()
        while not buf.endswith(b"\n"):
            if time.monotonic() > deadline:
                return None
            try:
                buf += self._ser.read_until(b"\n")
            except (serial.SerialException, OSError) as exc:
                raise Disconnected(f"read failed: {exc}", path=self.address) from None
        return buf.decode("ascii", errors="replace").strip()

    def close(self) -> None:
        try:
            self._ser.close()
        except (OSError, serial.SerialException):
            pass


class VisaLine:
    """Lines of ASCII text over a VISA resource (pyvisa): USB-TMC, LAN, GPIB or serial (ASRL).

    pyvisa is imported here, so only a config with ``visa_address`` needs it. Whatever
    pyvisa or its backend raises becomes a DeviceError naming the address, in
    ``_errors`` alone (Disconnected when the link is lost).
    """

    def __init__(self, cfg: SupplyConfig):
        self.address = cfg.visa_address
        self.hint = f"is it the right address, and is backend {cfg.visa_backend!r} the one for it?"
        self._rm = self._res = None
        try:
            import pyvisa
        except ImportError:
            raise DeviceError("pyvisa is not installed: pip install 'pendulum-rig[visa]'", path=self.address) from None
        self._pyvisa = pyvisa
        self._timeout_s = cfg.reply_timeout_s
        try:
            with self._errors(f"cannot load the VISA backend {cfg.visa_backend!r}"):
                self._rm = pyvisa.ResourceManager(cfg.visa_backend)
            with self._errors("cannot open the VISA resource"):
                # open first, set the attributes after: given with the open, a name pyvisa
                # cannot parse is reported as an attribute error of a generic Resource
                ms = round(1000 * cfg.reply_timeout_s)
                self._res = self._rm.open_resource(self.address, open_timeout=ms)
                if not isinstance(self._res, pyvisa.resources.MessageBasedResource):
                    raise DeviceError("not a message-based VISA resource (an INSTR or SOCKET address is)",
                                      path=self.address)
                self._res.read_termination = cfg.visa_read_termination
                self._res.write_termination = cfg.visa_write_termination
                self._res.timeout = ms
                if self._res.interface_type == pyvisa.constants.InterfaceType.asrl:
                    self._res.baud_rate = cfg.baud  # a serial port behind VISA still has a baud rate
        except BaseException:
            self.close()
            raise

    def write_line(self, text: str) -> None:
        """Send ``text`` and the write termination."""
        with self._errors(f"cannot send {text!r}", io=True):
            self._res.write(text)

    def read_line(self, timeout_s: float) -> str | None:
        """One line without its terminator, or None if none came within ``timeout_s`` (s)."""
        with self._errors("cannot read a reply", io=True):
            if timeout_s != self._timeout_s:
                self._res.timeout, self._timeout_s = round(1000 * timeout_s), timeout_s
            try:
                raw = self._res.read_raw()
            except self._pyvisa.errors.VisaIOError as exc:
                if exc.error_code == self._pyvisa.constants.StatusCode.error_timeout:
                    return None
                raise
        return raw.decode("ascii", errors="replace").strip()

    def close(self) -> None:
        for thing in (self._res, self._rm):  # closing the manager ends its VISA session
            if thing is not None:
                try:
                    thing.close()
                except Exception:  # a backend that fails to close leaves nothing for us to undo
                    pass
        self._res = self._rm = None

    @contextmanager
    def _errors(self, what: str, *, io: bool = False):
        """Turn pyvisa's and its backend's exceptions into one-line DeviceErrors: '<what>: <reason>'.

        io: an exchange on an open resource, where a failing link (EIO from the port
        behind pyvisa-py, a lost connection) is Disconnected, as on the serial line.
        """
        errors, codes = self._pyvisa.errors, self._pyvisa.constants.StatusCode
        try:
            yield
        except errors.VisaIOError as exc:
            lost = io and exc.error_code in (codes.error_connection_lost, codes.error_io)
            raise (Disconnected if lost else DeviceError)(
                f"{what}: {_one_line(exc.description)} ({exc.abbreviation})", path=self.address) from None
        except (errors.Error, OSError, ValueError, ImportError) as exc:
            # pyvisa-py passes on OSError (refused, no such port, EIO), ValueError (a
            # missing backend package, a resource type it cannot open), ImportError
            reason = _one_line(str(exc)) or type(exc).__name__
            raise (Disconnected if io and isinstance(exc, OSError) else DeviceError)(
                f"{what}: {reason}", path=self.address) from None


def _one_line(text: str) -> str:
    """A backend's possibly multi-line message as one line (and without a dangling colon)."""
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip()).rstrip(" :;")


def open_line(cfg: SupplyConfig) -> SerialLine | VisaLine:
    """The supply's link as configured: VISA if ``visa_address`` is set, else the serial port."""
    return VisaLine(cfg) if cfg.visa_address is not None else SerialLine(cfg.port, cfg.baud)


# ------------------------------------------------------------------ the supply

_ERROR_RE = re.compile(r'^\s*([+-]?\d+)\s*,\s*"?(.*?)"?\s*$')


class Supply:
    """The programmable voltage generator over RS-232 or VISA (docs/protocol.md, Sect. 2).

    Voltages are the motor voltage u in V (the paper's sign convention); the
    polarity setting of the config turns them into setpoints. Every setting is
    followed by a check of the error queue. Use as a context manager or open()/close().
    The line to the supply is ``open_line(cfg)``: a serial port or a VISA resource.
    """

    def __init__(self, cfg: SupplyConfig):
        self.cfg = cfg
        self.identity: str | None = None
        self.u_V: float | None = None  # the last motor voltage commanded, V
        self._line: SerialLine | VisaLine | None = None

    def open(self) -> str:
        """Open the link and wait, up to the reply deadline, for the supply's identity."""
        self._line = open_line(self.cfg)
        try:
            self.identity = self.ask("*IDN?")
        except DeviceError as exc:
            hint = self._line.hint
            self.close()
            raise DeviceError(f"{exc.reason} ({hint})", path=self.cfg.address) from None
        return self.identity

    def close(self) -> None:
        if self._line is not None:
            self._line.close()
            self._line = None

    def __enter__(self) -> Supply:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------ SCPI

    def ask(self, command: str) -> str:
        """Send a query and return its reply line; DeviceError on timeout."""
        self._write(command)
        line = self._read_line(self.cfg.reply_timeout_s)
        if line is None:
            raise DeviceError(f"no reply to {command!r} within {self.cfg.reply_timeout_s:g} s", path=self.cfg.address)
        return line

    def read_errors(self) -> list[tuple[int, str]]:
        """Empty the error queue (SYST:ERR? until 0); returns the errors as (code, message)."""
        errors = []
        for _ in range(32):  # SCPI queues are short; a supply that never says 0 is broken
            reply = self.ask("SYST:ERR?")
            m = _ERROR_RE.match(reply)
            if m is None:
                raise DeviceError(f"unexpected answer to SYST:ERR?: {reply!r}", path=self.cfg.address)
            if int(m.group(1)) == 0:
                return errors
            errors.append((int(m.group(1)), m.group(2)))
        raise DeviceError("the error queue does not empty", path=self.cfg.address)

    def check_errors(self) -> None:
        """Raise SupplyError if the error queue holds anything."""
        errors = self.read_errors()
        if errors:
            text = "; ".join(f"{c}, {m}" for c, m in errors)
            raise SupplyError(f"the supply reports: {text}", errors, path=self.cfg.address)

    def set_voltage(self, u_V: float) -> None:
        """Command motor voltage ``u_V`` (V) now; RigError before sending if out of limits."""
        setpoint = self.cfg.setpoint_V(u_V)  # raises before anything is sent
        self._write(f"VOLT {setpoint:.3f}")
        self.check_errors()
        self.u_V = float(u_V)

    def voltage_V(self) -> float:
        """The motor voltage (V) the supply's setpoint gives (read back with VOLT?)."""
        reply = self.ask("VOLT?")
        try:
            value = float(reply)
        except ValueError:
            value = math.nan
        if not math.isfinite(value):  # nan or inf is no setpoint: never taken for a confirmation of 0 V
            raise DeviceError(f"unexpected answer to VOLT?: {reply!r}", path=self.cfg.address)
        return self.cfg.motor_voltage_V(value)

    def set_output(self, on: bool) -> None:
        """Switch the output on or off."""
        self._write("OUTP ON" if on else "OUTP OFF")
        self.check_errors()

    def output_on(self) -> bool:
        """Whether the output is on (OUTP?)."""
        reply = self.ask("OUTP?").upper()
        if reply not in ("0", "1", "ON", "OFF"):
            raise DeviceError(f"unexpected answer to OUTP?: {reply!r}", path=self.cfg.address)
        return reply in ("1", "ON")

    def ramp_to(self, u_V: float, *, dt_s: float = 0.02, clock=time.monotonic, sleep=time.sleep) -> None:
        """Move the motor voltage to ``u_V`` (V) at no more than the configured slew (V/s).

        Sends a setpoint every ``dt_s`` (or as fast as the link allows), each one a
        step of the slew since the last (SupplyConfig.slew_toward: a late one is not
        a jump); the end and the start are checked against the limits before the
        first is sent.
        """
        self.cfg.setpoint_V(u_V)
        start = self.voltage_V() if self.u_V is None else self.u_V
        self.cfg.setpoint_V(start)
        u, t_last = start, clock()
        while True:
            t = clock()
            u = self.cfg.slew_toward(u, u_V, t - t_last)
            t_last = t
            self.set_voltage(u)
            if u == u_V:
                return
            sleep(dt_s)

    def safe_off(self) -> list[tuple[int, str]]:
        """Set 0 V and switch the output off, whatever the error queue says.

        Returns the errors read afterwards; raises only if the supply cannot be
        reached (DeviceError).
        """
        self._write("VOLT 0.000")  # 0 V is 0 V in any polarity, and always within the limits
        self._write("OUTP OFF")
        self.u_V = 0.0
        return self.read_errors()

    # ------------------------------------------------------------ internals

    def _write(self, command: str) -> None:
        self._line.write_line(command)

    def _read_line(self, timeout_s: float) -> str | None:
        """One reply line without its terminator, or None if none came within ``timeout_s``."""
        return self._line.read_line(timeout_s)
