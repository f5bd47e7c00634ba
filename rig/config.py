"""The rig configuration (template: ``rig/rig.toml``): ports or VISA address, encoders, supply limits, run safety.

One frozen dataclass per TOML table. ``load_rig_config`` checks every key (type,
range, unknown keys, the link budget of the encoder's baud rate, limits that fit the
supply's polarity) and raises RigError naming the file and the key. The conversion
of encoder counts to radians lives here, in ``EncoderAxis``, and nowhere else.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from model.errors import RigError
from model.files import FINITE, NON_NEGATIVE, POSITIVE, Table, parse_toml, read_toml
from rig.protocol import link_budget_hz

POLARITIES = ("bipolar", "positive", "negative")
# The longest stretch of the slew one setpoint may cover (s): at 20 V/s a step of at most 1 V.
MAX_SLEW_STEP_S = 0.05
NON_EMPTY = (lambda v: v.strip() != "", "must not be empty")


@dataclass(frozen=True)
class EncoderAxis:
    """One encoder: counts per revolution, sign and zero (docs/protocol.md, Sect. 1.4).

    angle = direction * 2 pi * (counts + 1/2) / counts_per_rev - zero_offset_rad, in rad (the
    middle of the count).
    zero_offset_rad is the reading (after the direction) at the model's zero: for phi
    the pendulum hanging down at rest, for theta the crank angle 0 of Fig. 1c.
    """

    counts_per_rev: int
    direction: int = 1
    zero_offset_rad: float = 0.0

    @property
    def resolution_rad(self) -> float:
        """One count, rad."""
        return 2 * math.pi / self.counts_per_rev

    def to_rad(self, counts) -> np.ndarray:
        """Angle in rad of (unwrapped) counts, read at the middle of the count.

        A count c means the angle lies in [c, c + 1) steps, so c + 1/2 is the
        unbiased reading; c itself would put every recorded angle half a count
        low, which the diagnosis would find as an encoder offset.
        """
        return (self.direction * (np.asarray(counts, dtype=np.float64) + 0.5) * self.resolution_rad
                - self.zero_offset_rad)

    def to_counts(self, angle_rad) -> np.ndarray:
        """The counts an ideal incremental encoder shows at ``angle_rad``, int64.

        floor, as a counter that steps when an edge passes (the same rule as
        pipeline.data.simulation.quantise): to_rad(to_counts(a)) is within one count of a.
        """
        counts = (np.asarray(angle_rad, dtype=np.float64) + self.zero_offset_rad) / self.resolution_rad
        return np.floor(self.direction * counts).astype(np.int64)


@dataclass(frozen=True)
class EncoderConfig:
    """The encoder device: its port (path or pyserial URL), link and the two axes."""

    port: str
    theta: EncoderAxis
    phi: EncoderAxis
    baud: int = 921600  # bit/s
    rate_hz: float = 3124.0  # sample rate requested at start, Hz
    hello_timeout_s: float = 2.0  # deadline for the handshake, s
    reply_timeout_s: float = 1.0  # deadline for the answer to a command, s
    source: str | None = None  # the TOML file it came from, for error messages


VISA_TERMINATIONS = ("\n", "\r\n", "\r")


@dataclass(frozen=True)
class SupplyConfig:
    """The voltage generator: its link, polarity and limits on the motor voltage u.

    u is the motor voltage in the paper's sign convention (docs/protocol.md, 2.3).
    The link is exactly one of ``port`` (a serial port through pyserial: a path or a
    pyserial URL) and ``visa_address`` (a VISA resource through pyvisa, e.g.
    ``TCPIP::192.168.1.5::INSTR``, opened with ``visa_backend``). ``baud`` applies to
    the serial port and to a VISA serial (ASRL) resource.
    """

    port: str | None
    u_min_V: float
    u_max_V: float
    slew_V_per_s: float
    polarity: str = "bipolar"
    baud: int = 9600  # bit/s
    reply_timeout_s: float = 1.0  # s
    visa_address: str | None = None
    visa_backend: str = "@py"  # pyvisa's backend: "@py" is pyvisa-py, "@ivi" a vendor's VISA library
    visa_read_termination: str = "\n"
    visa_write_termination: str = "\n"
    source: str | None = None

    def __post_init__(self):
        # Also for configs built in code: a config naming both links (e.g. a VISA config
        # whose port was replaced by a simulated one) must not drive the VISA supply.
        reason = link_problem(self.port, self.visa_address)
        if reason is not None:
            raise RigError(reason[1], path=self.source, field=f"supply.{reason[0]}")

    @property
    def address(self) -> str:
        """Where the supply is: the VISA address or the serial port (for messages)."""
        return self.visa_address if self.visa_address is not None else self.port

    def slew_toward(self, u_from_V: float, u_to_V: float, dt_s: float, longest_s: float = MAX_SLEW_STEP_S) -> float:
        """The next setpoint (V) from ``u_from_V`` toward ``u_to_V`` after ``dt_s`` (s) at the slew rate.

        One step covers at most ``longest_s`` (s) of the slew, however long ``dt_s``:
        a host that was held up (a loaded machine) then ramps on at the slew rate
        instead of sending the whole change in one command.
        """
        step = self.slew_V_per_s * min(max(dt_s, 0.0), longest_s)
        return u_from_V + min(max(u_to_V - u_from_V, -step), step)

    def setpoint_V(self, u_V: float) -> float:
        """The supply setpoint (V) that gives motor voltage ``u_V``; RigError if not allowed."""
        u = float(u_V)
        if not math.isfinite(u):
            raise RigError(f"motor voltage {u_V!r} is not a number", path=self.source, field="supply")
        if u < self.u_min_V:
            raise RigError(f"motor voltage {u:g} V is below u_min_V = {self.u_min_V:g} V", path=self.source, field="supply.u_min_V")
        if u > self.u_max_V:
            raise RigError(f"motor voltage {u:g} V is above u_max_V = {self.u_max_V:g} V", path=self.source, field="supply.u_max_V")
        if self.polarity == "positive" and u < 0 or self.polarity == "negative" and u > 0:
            raise RigError(
                f"motor voltage {u:g} V is impossible with polarity = {self.polarity!r}",
                path=self.source,
                field="supply.polarity",
            )
        return -u if self.polarity == "negative" else u

    def motor_voltage_V(self, setpoint_V: float) -> float:
        """The motor voltage (V) that a supply setpoint (V) gives."""
        return -setpoint_V if self.polarity == "negative" else setpoint_V


@dataclass(frozen=True)
class AcquisitionConfig:
    """How a run guards itself and its data (docs/acquisition.md); all times in s.

    stall_timeout_s: no frame for this long (host time) ends the run as 'disconnected'.
    flush_interval_s: the recording is flushed to disk at least this often (<= 0.5 s).
    lead_in_s: device time recorded at 0 V before the voltage profile starts, so the
        recording holds the initial state at rest.
    supply_check_interval_s: how often the supply's error queue is polled during a run.
    """

    stall_timeout_s: float = 1.0
    flush_interval_s: float = 0.25
    lead_in_s: float = 0.5
    supply_check_interval_s: float = 0.25


@dataclass(frozen=True)
class RigConfig:
    """Everything in a rig configuration file (template: rig/rig.toml)."""

    encoder: EncoderConfig
    supply: SupplyConfig
    acquisition: AcquisitionConfig = AcquisitionConfig()
    source: str | None = None

    def to_dict(self) -> dict:
        """Plain values, for a recording's metadata."""
        return asdict(self)

    def to_toml(self) -> str:
        """The configuration as TOML that ``rig_config_from_toml`` reads back to an equal one."""
        e, s, a = self.encoder, self.supply, self.acquisition
        tables = [
            ("encoder", {k: getattr(e, k) for k in ("port", "baud", "rate_hz", "hello_timeout_s", "reply_timeout_s")}),
            ("encoder.theta", asdict(e.theta)),
            ("encoder.phi", asdict(e.phi)),
            ("supply", {k: getattr(s, k) for k in _link_keys(s) + ("baud", "polarity", "u_min_V", "u_max_V",
                                                                    "slew_V_per_s", "reply_timeout_s")}),
            ("acquisition", asdict(a)),
        ]
        return toml_tables(tables)


def link_problem(port, visa_address) -> tuple[str, str] | None:
    """(key, reason) if not exactly one of ``port`` and ``visa_address`` is set, else None."""
    if port is None and visa_address is None:
        return "port", "missing: set port (a serial port) or visa_address (a VISA resource)"
    if port is not None and visa_address is not None:
        return "visa_address", f"set port or visa_address, not both (port = {port!r})"
    return None


_VISA_KEYS = ("visa_address", "visa_backend", "visa_read_termination", "visa_write_termination")


def _link_keys(s: SupplyConfig) -> tuple[str, ...]:
    """The keys of the supply's link, as written to TOML (TOML has no null)."""
    return _VISA_KEYS if s.visa_address is not None else ("port",)


def toml_value(value) -> str:
    """One TOML value: a string, bool, int, finite float or a list of them."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(value):
            raise ValueError(f"TOML has no place for {value!r} here")
        return repr(float(value))
    if isinstance(value, str):
        return json.dumps(value)  # JSON string escapes are valid TOML basic-string escapes
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {type(value).__name__}")


def toml_tables(tables) -> str:
    """TOML text of (table name, {key: value}) pairs, in order."""
    out = []
    for name, values in tables:
        out.append(f"[{name}]")
        out += [f"{key} = {toml_value(v)}" for key, v in values.items()]
        out.append("")
    return "\n".join(out)


_AXIS_KEYS = ("counts_per_rev", "direction", "zero_offset_rad")


def _axis(t: Table) -> EncoderAxis:
    axis = EncoderAxis(
        counts_per_rev=t.get("counts_per_rev", int, check=POSITIVE),
        direction=t.get("direction", int, 1, check=(lambda v: v in (1, -1), "must be 1 or -1")),
        zero_offset_rad=t.get("zero_offset_rad", float, 0.0, check=FINITE),
    )
    return axis


def load_rig_config(path: str | Path) -> RigConfig:
    """Read and check a rig configuration TOML; RigError names the file and the key."""

    path = str(path)
    return rig_config_from_mapping(read_toml(path), path)


def rig_config_from_toml(text: str, source: str | None = None) -> RigConfig:
    """A rig configuration from TOML text (e.g. a recording's ``config`` attribute).

    Tables other than encoder, supply and acquisition (a recording's ``[run]``) are ignored.
    """
    data = parse_toml(text, source)
    return rig_config_from_mapping({k: v for k, v in data.items() if k in _TABLES}, source)


_TABLES = ("encoder", "supply", "acquisition")


def rig_config_from_mapping(data: dict, path: str | None = None) -> RigConfig:
    """Check a parsed rig configuration; RigError names the file and the key."""
    root = Table(data, path=path).only(_TABLES, what="table")

    e = root.table("encoder", ("port", "baud", "rate_hz", "hello_timeout_s", "reply_timeout_s", "theta", "phi"))
    baud = e.get("baud", int, 921600, check=POSITIVE)
    rate = e.get("rate_hz", float, 3124.0, check=POSITIVE)
    if rate > link_budget_hz(baud):
        raise e.error(
            "rate_hz",
            f"{rate:g} Hz needs more than 90 % of a {baud} baud link (at most {link_budget_hz(baud):.0f} Hz;"
            " see docs/protocol.md, Sect. 1.1)",
        )
    encoder = EncoderConfig(
        port=e.get("port", str),
        baud=baud,
        rate_hz=rate,
        hello_timeout_s=e.get("hello_timeout_s", float, 2.0, check=POSITIVE),
        reply_timeout_s=e.get("reply_timeout_s", float, 1.0, check=POSITIVE),
        theta=_axis(e.table("theta", _AXIS_KEYS)),
        phi=_axis(e.table("phi", _AXIS_KEYS)),
        source=path,
    )

    s = root.table("supply", ("port", "baud", "polarity", "u_min_V", "u_max_V", "slew_V_per_s", "reply_timeout_s")
                   + _VISA_KEYS)
    port = s.get("port", str, None, check=NON_EMPTY)
    visa_address = s.get("visa_address", str, None, check=NON_EMPTY)
    if (problem := link_problem(port, visa_address)) is not None:
        raise s.error(*problem)
    if port is not None:
        for key in _VISA_KEYS[1:]:
            if key in s:
                raise s.error(key, "applies only with visa_address (this supply is on port)")
    terminations = (lambda v: v in VISA_TERMINATIONS, f"must be one of {VISA_TERMINATIONS}")
    polarity = s.get("polarity", str, "bipolar", check=(lambda v: v in POLARITIES, f"must be one of {POLARITIES}"))
    u_min = s.get("u_min_V", float, check=FINITE)
    u_max = s.get("u_max_V", float, check=FINITE)
    if u_min > u_max:
        raise s.error("u_max_V", f"must be >= u_min_V = {u_min:g} V, got {u_max:g}")
    if polarity == "positive" and u_min < 0:
        raise s.error("u_min_V", f"must be >= 0 V with polarity = 'positive', got {u_min:g}")
    if polarity == "negative" and u_max > 0:
        raise s.error("u_max_V", f"must be <= 0 V with polarity = 'negative', got {u_max:g}")
    if not u_min <= 0 <= u_max:
        raise s.error("u_min_V" if u_min > 0 else "u_max_V", "the limits must include 0 V, the safe state")
    supply = SupplyConfig(
        port=port,
        baud=s.get("baud", int, 9600, check=POSITIVE),
        polarity=polarity,
        u_min_V=u_min,
        u_max_V=u_max,
        slew_V_per_s=s.get("slew_V_per_s", float, check=POSITIVE),
        reply_timeout_s=s.get("reply_timeout_s", float, 1.0, check=POSITIVE),
        visa_address=visa_address,
        visa_backend=s.get("visa_backend", str, "@py", check=NON_EMPTY),
        visa_read_termination=s.get("visa_read_termination", str, "\n", check=terminations),
        visa_write_termination=s.get("visa_write_termination", str, "\n", check=terminations),
        source=path,
    )

    acquisition = AcquisitionConfig()
    if "acquisition" in data:
        a = root.table("acquisition", tuple(f.name for f in fields(AcquisitionConfig)))
        d = AcquisitionConfig()
        acquisition = AcquisitionConfig(
            stall_timeout_s=a.get("stall_timeout_s", float, d.stall_timeout_s, check=POSITIVE),
            flush_interval_s=a.get("flush_interval_s", float, d.flush_interval_s,
                                   check=(lambda v: 0 < v <= 0.5, "must be > 0 and <= 0.5 (docs/format.md)")),
            lead_in_s=a.get("lead_in_s", float, d.lead_in_s, check=NON_NEGATIVE),
            supply_check_interval_s=a.get("supply_check_interval_s", float, d.supply_check_interval_s,
                                          check=POSITIVE),
        )
    return RigConfig(encoder=encoder, supply=supply, acquisition=acquisition, source=path)
