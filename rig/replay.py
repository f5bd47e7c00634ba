"""A recorded run served on a pseudo-terminal, speaking the encoder protocol (``rig replay``).

``ReplayRig`` is the simulated rig (rig.simdevice.SimRig) with the plant replaced by
a recording: after START it sends the recorded samples as SAMPLE frames at their
recorded times (or ``speed`` times faster), with sequence numbers and ticks rebuilt
from the recorded times, so gaps in the recording are gaps on the wire again. The
counts are the recording's own, or its angles converted with the given encoder axes
(the config's resolution) when it has none. A simulated supply answers beside it
(it changes nothing in the replayed motion). When the recording is exhausted the
device goes silent, as a stalled stream.

Acquiring a replay of a recording gives the same times, angles and counts back
(tests/rig/test_acquire.py); the recorded times are exact multiples of the tick, as
every acquired recording's are.
"""
from __future__ import annotations

import numpy as np

from model.errors import RigError
from model.files import parse_toml
from pipeline.data.recording import Recording
from rig.config import EncoderAxis
from rig.protocol import encode_reply
from rig.simdevice import Faults, SimRig

DEFAULT_TICK_HZ = 1_000_000


def recorded_tick_hz(rec: Recording) -> int:
    """The device clock of an acquired recording (its ``devices`` metadata), else 1 MHz."""
    try:
        return int(parse_toml(rec.meta.devices)["encoder"]["tick_hz"])
    except (RigError, KeyError, TypeError, ValueError):
        return DEFAULT_TICK_HZ


class ReplayRig(SimRig):
    """A recording served as the encoder device; ``encoder_path``, ``supply_path``.

    theta_axis, phi_axis: used only when the recording has no counts (its angles are
    converted to counts with them); otherwise the device reports the recording's
    resolution. speed: replay time per wall time. The rate is the recording's; a
    RATE command asking for another is refused.
    """

    def __init__(self, rec: Recording, *, theta_axis: EncoderAxis | None = None, phi_axis: EncoderAxis | None = None,
                 speed: float = 1.0, baud: int = 921600, tick_hz: int | None = None, tick_start: int = 0,
                 faults: Faults = Faults(), name: str = "recording"):
        if len(rec) == 0:
            raise RigError("the recording has no samples to replay", field="n_samples")
        if rec.theta_counts is not None:
            enc = rec.meta.encoder
            theta_axis = EncoderAxis(enc.theta_counts_per_rev)
            phi_axis = EncoderAxis(enc.phi_counts_per_rev)
            theta_c, phi_c = rec.theta_counts, rec.phi_counts
        else:
            if theta_axis is None or phi_axis is None:
                raise RigError("the recording has no encoder counts: give the encoder axes (--config) to convert"
                               " its angles", field="theta_counts")
            theta_c, phi_c = theta_axis.to_counts(rec.theta_rad), phi_axis.to_counts(rec.phi_rad)
        tick_hz = recorded_tick_hz(rec) if tick_hz is None else int(tick_hz)
        super().__init__(None, theta_axis=theta_axis, phi_axis=phi_axis, rate_hz=rec.meta.sample_rate_hz,
                         tick_hz=tick_hz, tick_start=tick_start, speed=speed, baud=baud, faults=faults)
        safe = "".join(c if c.isascii() and c.isprintable() and c != "," else "_" for c in name)[:80]
        self.encoder_identity = f"PendulumRig,EncoderDAQ-replay,{safe},1.0"
        rel = rec.time_s - rec.time_s[0]
        self._ticks_rel = np.round(rel * tick_hz).astype(np.int64)  # exact for tick-multiple times
        self._seq = np.round(rel * self.rate_hz).astype(np.int64)  # the sample clock: gaps come back
        self._offset_s = 1.0 / self.rate_hz + rel  # the first sample one period after START
        self._theta_c, self._phi_c = np.asarray(theta_c), np.asarray(phi_c)
        self._start_s = 0.0
        self._next = 0
        self.n_samples = len(rec)

    @property
    def finished(self) -> bool:
        """Every sample has been sent (since the last START)."""
        return self._next >= self.n_samples

    def _encoder_command(self, text: str, now: float) -> bytes:
        if text.startswith("RATE ") and not self._streaming:
            try:
                rate = float(text[5:])
            except ValueError:
                return encode_reply("ERR bad number")
            if rate != self.rate_hz:
                return encode_reply(f"ERR a replay runs at the recorded rate, {self.rate_hz:.9g} Hz")
            return encode_reply("OK")
        if text == "START":  # every START replays from the beginning
            self._start_s, self._next = now, 0
        return super()._encoder_command(text, now)

    def _advance(self, now: float) -> None:
        """Send the recorded samples that are due (replay time since START)."""
        if not self._streaming or self._enc_m is None or self._next >= self.n_samples:
            return
        due = int(np.searchsorted(self._offset_s, now - self._start_s, side="right"))
        if due <= self._next:
            return
        part = slice(self._next, due)
        tick0 = self.tick_start + round((self._start_s + self._offset_s[0]) * self.tick_hz)
        self._send_frames(self._seq[part], self._start_s + self._offset_s[part], tick0 + self._ticks_rel[part],
                          self._theta_c[part], self._phi_c[part])
        self._next = due


def replay_rig_from_file(path, config_path=None, *, speed: float = 1.0) -> ReplayRig:
    """The replay of the recording at ``path``, ready to start.

    config_path: a rig config whose encoder axes convert the angles of a recording
    without counts, and whose baud rate the device takes; None: the recording's own.
    """
    from pathlib import Path

    from pipeline.data.recording import read_recording
    from rig.config import load_rig_config

    if not speed > 0:
        raise RigError(f"must be > 0, got {speed!r}", field="--speed")
    rec = read_recording(path)
    kw = {}
    if config_path is not None:
        cfg = load_rig_config(config_path)
        kw = dict(theta_axis=cfg.encoder.theta, phi_axis=cfg.encoder.phi, baud=cfg.encoder.baud)
    try:
        return ReplayRig(rec, speed=speed, name=Path(path).name, **kw)
    except RigError as exc:
        raise RigError(exc.reason, path=path, field=exc.field) from None
