"""The encoder device's wire protocol: frame layout, COBS, CRC-32 and the parser.

The specification is ``docs/protocol.md``; this module is its one implementation on
the host side (the simulated device uses the encoders here too). The parser works on
whole buffers with numpy: it finds the delimiters, decodes COBS, checks CRCs and
unwraps the counters in array operations, so it keeps up with any rate a serial link
can carry. Only the rare segments that are not sample frames (replies, the hello,
garbage) go through plain Python.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

PROTOCOL_VERSION = (1, 0)  # (major, minor); the host accepts any minor of its major

SAMPLE = 0x01
REPLY = 0x02
HELLO = 0x03

# A SAMPLE payload: type, seq, ticks, theta, phi, CRC-32 (little-endian, packed).
SAMPLE_DTYPE = np.dtype(
    [("type", "u1"), ("seq", "<u2"), ("ticks", "<u4"), ("theta", "<i4"), ("phi", "<i4"), ("crc", "<u4")]
)
CRC_LEN = 4
SAMPLE_LEN = SAMPLE_DTYPE.itemsize  # 19 bytes of payload
SAMPLE_ENC_LEN = SAMPLE_LEN + 1  # 20 bytes COBS-encoded (payloads < 254 bytes: 1 byte overhead)
SAMPLE_WIRE_LEN = SAMPLE_ENC_LEN + 1  # 21 bytes on the wire, with the zero delimiter
MIN_MESSAGE_LEN = 1 + CRC_LEN  # type and CRC, empty body
MAX_TEXT_LEN = 200  # longest REPLY / HELLO text, bytes
MAX_SEGMENT_LEN = 254  # no valid message encodes longer; longer runs are garbage

SEQ_MOD = 1 << 16
TICK_MOD = 1 << 32
COUNT_MOD = 1 << 32


def link_budget_hz(baud: int, utilisation: float = 0.9) -> float:
    """Highest sample rate (Hz) that ``utilisation`` of a ``baud`` bit/s 8N1 link carries."""
    return utilisation * baud / (10 * SAMPLE_WIRE_LEN)


# --------------------------------------------------------------------- CRC-32


def crc32(data: bytes) -> int:
    """CRC-32 (IEEE 802.3, the one of zlib) of ``data``."""
    return zlib.crc32(data)


@lru_cache(maxsize=8)
def _crc32_position_tables(length: int) -> tuple[np.ndarray, int]:
    """Tables for the CRC-32 of messages of one length, one table per byte position.

    The CRC is affine over GF(2): for a fixed length, crc(m) is crc(0...0) XOR the XOR
    over positions j of T_j[m_j], with T_j[b] = crc(b at j, zeros elsewhere) XOR
    crc(0...0). So the CRCs of many messages are one table gather and one XOR-reduce.
    """
    zero = zlib.crc32(bytes(length))
    tables = np.empty((length, 256), dtype=np.uint32)
    msg = bytearray(length)
    for j in range(length):
        for b in range(256):
            msg[j] = b
            tables[j, b] = zlib.crc32(msg) ^ zero
        msg[j] = 0
    return tables.ravel(), zero


def crc32_columns(cols: np.ndarray) -> np.ndarray:
    """CRC-32 of each column of an (L, n) uint8 array (byte j of message i is cols[j, i])."""
    tables, zero = _crc32_position_tables(cols.shape[0])
    index = cols + np.arange(0, 256 * cols.shape[0], 256, dtype=np.intp)[:, None]
    return np.bitwise_xor.reduce(tables[index], axis=0) ^ np.uint32(zero)


# --------------------------------------------------------------------- COBS


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (without the trailing zero delimiter)."""
    out = bytearray()
    block = bytearray()
    full = False  # the last thing written was a full 254-byte block (code 0xFF)
    for byte in data:
        full = False
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(0xFF)
                out += block
                block.clear()
                full = True
    if not full:  # a final full block needs no empty block after it
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def cobs_decode(enc: bytes) -> bytes | None:
    """Decode one COBS segment (without its delimiter); None if it is not valid COBS."""
    if not enc or 0 in enc:
        return None
    out = bytearray()
    i, n = 0, len(enc)
    while i < n:
        code = enc[i]
        if i + code > n:  # the code points past the end of the segment
            return None
        out += enc[i + 1 : i + code]
        i += code
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def cobs_encode_rows(payload: np.ndarray) -> np.ndarray:
    """COBS-encode each row of an (n, L) uint8 array (L < 254) into an (n, L + 1) array."""
    n, length = payload.shape
    pos = np.arange(length)
    zero_pos = np.where(payload == 0, pos, length)
    next_zero = np.minimum.accumulate(zero_pos[:, ::-1], axis=1)[:, ::-1]  # at or after pos
    after = np.concatenate([next_zero[:, 1:], np.full((n, 1), length)], axis=1)  # after pos
    enc = np.empty((n, length + 1), dtype=np.uint8)
    enc[:, 0] = next_zero[:, 0] + 1
    enc[:, 1:] = np.where(payload == 0, after - pos, payload)
    return enc


def cobs_decode_columns(enc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Decode n COBS segments of one length L + 1 (L < 254), given as an (L + 1, n) array.

    Byte j of segment i is enc[j, i]. Returns the decoded (L, n) array, laid out the
    same way, and a mask of the segments whose code chain is valid (it must end
    exactly at the end of the segment). One pass over the byte positions, vectorised
    over the segments.
    """
    enc_len, n = enc.shape
    is_code = np.empty((enc_len, n), dtype=bool)
    next_code = np.zeros(n, dtype=np.int16)  # where each segment's next code byte is
    for j in range(enc_len):
        np.equal(next_code, j, out=is_code[j])
        np.add(next_code, enc[j], out=next_code, where=is_code[j])
    decoded = np.where(is_code[1:], np.uint8(0), enc[1:])  # a code byte stands for a zero
    return decoded, next_code == enc_len


# --------------------------------------------------------------------- device side


def encode_message(kind: int, body: bytes) -> bytes:
    """One device-to-host message on the wire: COBS(type, body, CRC-32), then a zero."""
    payload = bytes([kind]) + body
    return cobs_encode(payload + crc32(payload).to_bytes(CRC_LEN, "little")) + b"\x00"


def encode_reply(text: str) -> bytes:
    """A REPLY message carrying ``text`` (ASCII, at most 200 bytes)."""
    body = text.encode("ascii")
    if len(body) > MAX_TEXT_LEN:
        raise ValueError(f"reply longer than {MAX_TEXT_LEN} bytes")
    return encode_message(REPLY, body)


def encode_hello(identity: str, version: tuple[int, int] = PROTOCOL_VERSION) -> bytes:
    """A HELLO message: the protocol version and the identity."""
    body = identity.encode("ascii")
    if len(body) > MAX_TEXT_LEN:
        raise ValueError(f"identity longer than {MAX_TEXT_LEN} bytes")
    return encode_message(HELLO, bytes(version) + body)


def _wrap_signed32(x) -> np.ndarray:
    return (np.asarray(x, dtype=np.int64) + (1 << 31)) % COUNT_MOD - (1 << 31)


def encode_samples(seq, ticks, theta, phi, crc_xor=None) -> np.ndarray:
    """SAMPLE messages as an (n, 21) uint8 array, one frame per row, ready to send.

    ``seq``, ``ticks``, ``theta``, ``phi`` are integer arrays, reduced to the field
    widths (u16, u32, i32, i32); ``crc_xor`` (uint32 per frame, optional) spoils the
    CRCs of chosen frames, for tests.
    """
    n = len(seq)
    rec = np.zeros(n, dtype=SAMPLE_DTYPE)
    rec["type"] = SAMPLE
    rec["seq"] = np.asarray(seq, dtype=np.int64) % SEQ_MOD
    rec["ticks"] = np.asarray(ticks, dtype=np.int64) % TICK_MOD
    rec["theta"] = _wrap_signed32(theta)
    rec["phi"] = _wrap_signed32(phi)
    rows = rec.view(np.uint8).reshape(n, SAMPLE_LEN)
    crc = crc32_columns(rows[:, : SAMPLE_LEN - CRC_LEN].T)
    if crc_xor is not None:
        crc = crc ^ np.asarray(crc_xor, dtype=np.uint32)
    rec["crc"] = crc
    wire = np.zeros((n, SAMPLE_WIRE_LEN), dtype=np.uint8)
    wire[:, :SAMPLE_ENC_LEN] = cobs_encode_rows(rows)
    return wire


# --------------------------------------------------------------------- host side


@dataclass(frozen=True)
class Message:
    """A non-sample message from the device: its type and body (CRC stripped)."""

    kind: int
    body: bytes

    @property
    def text(self) -> str:
        """The text of a REPLY, or the identity in a HELLO."""
        body = self.body[2:] if self.kind == HELLO else self.body
        return body.decode("ascii", errors="replace")

    @property
    def version(self) -> tuple[int, int] | None:
        """(major, minor) protocol version of a HELLO, else None."""
        if self.kind != HELLO or len(self.body) < 2:
            return None
        return self.body[0], self.body[1]


@dataclass(frozen=True)
class Counts:
    """What the parser counted (docs/protocol.md, Sect. 1.6).

    frames_ok: good sample frames. crc_failures: corrupted sample frames, dropped.
    lost_frames: sequence numbers missing between good frames, for any reason
    (dropped by the device, corrupted, cut by noise). gaps: places in the sequence
    where at least one frame is missing. garbage_bytes: bytes that belong to no good
    frame or message. message_bytes: bytes of REPLY / HELLO messages.
    """

    frames_ok: int = 0
    crc_failures: int = 0
    lost_frames: int = 0
    gaps: int = 0
    garbage_bytes: int = 0
    message_bytes: int = 0

    def __add__(self, other: Counts) -> Counts:
        return Counts(*(a + b for a, b in zip(_fields(self), _fields(other))))


def _fields(c: Counts) -> tuple[int, ...]:
    return c.frames_ok, c.crc_failures, c.lost_frames, c.gaps, c.garbage_bytes, c.message_bytes


def _empty_int() -> np.ndarray:
    return np.zeros(0, dtype=np.int64)


@dataclass(frozen=True)
class Frames:
    """The sample frames of one buffer, or of several joined with ``concat``.

    seq: unwrapped sequence numbers (0 = the first sample after START).
    ticks: unwrapped device clock, ticks.
    t_s: device time since the parser's first frame, s (from the ticks).
    theta_counts, phi_counts: unwrapped encoder counters, counts.
    messages: the REPLY / HELLO messages in stream order.
    counts: what was counted in these buffers. Gaps are where ``np.diff(seq) > 1``.
    """

    seq: np.ndarray = field(default_factory=_empty_int)
    ticks: np.ndarray = field(default_factory=_empty_int)
    t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    theta_counts: np.ndarray = field(default_factory=_empty_int)
    phi_counts: np.ndarray = field(default_factory=_empty_int)
    messages: tuple[Message, ...] = ()
    counts: Counts = Counts()

    def __len__(self) -> int:
        return len(self.seq)

    @staticmethod
    def concat(parts: list[Frames]) -> Frames:
        """Join the results of consecutive buffers into one."""
        total = Counts()
        for p in parts:
            total = total + p.counts
        cat = lambda name: np.concatenate([getattr(p, name) for p in parts]) if parts else getattr(Frames(), name)
        return Frames(
            seq=cat("seq"),
            ticks=cat("ticks"),
            t_s=cat("t_s"),
            theta_counts=cat("theta_counts"),
            phi_counts=cat("phi_counts"),
            messages=tuple(m for p in parts for m in p.messages),
            counts=total,
        )


def decode_message(segment: bytes) -> Message | None:
    """The non-sample message in one COBS segment, or None if it holds none (rule 3)."""
    payload = cobs_decode(segment)
    if payload is None or len(payload) < MIN_MESSAGE_LEN or payload[0] == SAMPLE:
        return None
    if crc32(payload[:-CRC_LEN]) != int.from_bytes(payload[-CRC_LEN:], "little"):
        return None
    return Message(payload[0], payload[1:-CRC_LEN])


# Unwrapping of (seq, ticks, theta, phi): a step x between two frames is reduced to
# (x + a) % m - a: seq in [1, 2^16], ticks in [0, 2^32), counters in [-2^31, 2^31).
_MOD = np.array([SEQ_MOD, TICK_MOD, COUNT_MOD, COUNT_MOD], dtype=np.int64)[:, None]
_SHIFT = np.array([-1, 0, 1 << 31, 1 << 31], dtype=np.int64)[:, None]


class FrameParser:
    """Incremental parser of the encoder device's byte stream (docs/protocol.md, 1.6).

    Feed it the bytes as they arrive, in buffers of any size: it keeps an unfinished
    frame at the end of a buffer for the next one, and the unwrapping state across
    buffers. Parsing the concatenation of the buffers gives the same frames.

    tick_hz: the device clock (``TICK?``), Hz.
    rate_hz: the sample rate (``RATE?``), Hz; if given, gaps of 2^16 frames or more
        are resolved from the ticks; None: from the sequence numbers alone.
    first_seq: sequence number of the stream's first frame (0 after START), from
        which frames lost before the first received one are counted; None: unknown.
    """

    def __init__(self, tick_hz: float, rate_hz: float | None = None, first_seq: int | None = 0):
        self.tick_hz = float(tick_hz)
        self._ticks_per_frame = None if rate_hz is None else self.tick_hz / float(rate_hz)
        self._first_seq = first_seq
        self._tail = b""
        self._last_raw: np.ndarray | None = None  # (seq, ticks, theta, phi) of the last good frame
        self._last_unwrapped: np.ndarray | None = None
        self.t0_ticks: int | None = None  # unwrapped ticks of the first good frame
        self.counts = Counts()  # totals since the parser was made

    @property
    def pending_bytes(self) -> int:
        """Bytes held back for the next buffer (an unfinished segment)."""
        return len(self._tail)

    def feed(self, data: bytes) -> Frames:
        """Parse one buffer; returns its frames, messages and counts."""
        buf = np.frombuffer(self._tail + bytes(data), dtype=np.uint8)
        delims = np.flatnonzero(buf == 0)
        if delims.size == 0:
            counts = Counts(garbage_bytes=self._keep_tail(buf))
            self.counts = self.counts + counts
            return Frames(counts=counts)
        garbage = self._keep_tail(buf[delims[-1] + 1 :])
        ends = delims
        starts = np.concatenate(([0], delims[:-1] + 1))
        lengths = ends - starts

        # Rule 2: the last 20 bytes of each segment long enough, as a candidate sample.
        cand = np.flatnonzero(lengths >= SAMPLE_ENC_LEN)
        enc = buf[np.arange(-SAMPLE_ENC_LEN, 0)[:, None] + ends[cand]]  # (20, n) column-wise
        payload, good = cobs_decode_columns(enc)
        good &= payload[0] == SAMPLE
        rec = np.ascontiguousarray(payload.T).view(SAMPLE_DTYPE).ravel()
        good &= crc32_columns(payload[: SAMPLE_LEN - CRC_LEN]) == rec["crc"]
        rec = rec[good]
        garbage += int(np.sum(lengths[cand[good]] - SAMPLE_ENC_LEN))

        # Rules 3-5 for the other segments: few of them (replies, noise), plain Python.
        other = np.ones(len(lengths), dtype=bool)
        other[cand[good]] = False
        messages = []
        crc_failures = message_bytes = 0
        for i in np.flatnonzero(other):
            s, e = int(starts[i]), int(ends[i])
            msg = decode_message(buf[s:e].tobytes()) if 0 < e - s <= MAX_SEGMENT_LEN else None
            if msg is not None:
                messages.append(msg)
                message_bytes += e - s + 1
            elif e - s == SAMPLE_ENC_LEN:
                crc_failures += 1
            else:
                garbage += e - s + 1

        unwrapped, lost, gaps = self._unwrap(rec)
        counts = Counts(len(rec), crc_failures, lost, gaps, garbage, message_bytes)
        self.counts = self.counts + counts
        if unwrapped is None:
            return Frames(messages=tuple(messages), counts=counts)
        seq, ticks, theta, phi = unwrapped
        t_s = (ticks - self.t0_ticks) / self.tick_hz
        return Frames(seq, ticks, t_s, theta, phi, messages=tuple(messages), counts=counts)

    def _keep_tail(self, tail: np.ndarray) -> int:
        """Keep an unfinished segment for the next buffer; returns the garbage bytes dropped."""
        # Only its last MAX_SEGMENT_LEN bytes can still end up in a good frame or message.
        drop = max(0, len(tail) - MAX_SEGMENT_LEN)
        self._tail = tail[drop:].tobytes()
        return drop

    def _unwrap(self, rec: np.ndarray) -> tuple[np.ndarray | None, int, int]:
        """Unwrapped (seq, ticks, theta, phi) of the good frames, frames lost, gaps."""
        if len(rec) == 0:
            return None, 0, 0
        raw = np.stack([rec[k].astype(np.int64) for k in ("seq", "ticks", "theta", "phi")])
        lost = 0
        if self._last_raw is None:
            # The first frame starts the unwrapped values at its raw ones, with a
            # reference one sample before it (so its own step is 1 frame, 0 ticks).
            seq0 = int(raw[0, 0])
            if self._first_seq is not None:
                lost = (seq0 - self._first_seq) % SEQ_MOD
                seq0 = self._first_seq + lost
            self._last_raw = raw[:, 0] - np.array([1, 0, 0, 0])
            self._last_unwrapped = np.array([seq0 - 1, raw[1, 0], raw[2, 0], raw[3, 0]])
            self.t0_ticks = int(raw[1, 0])
        steps = np.diff(raw, axis=1, prepend=self._last_raw[:, None])
        steps = (steps + _SHIFT) % _MOD - _SHIFT
        if self._ticks_per_frame is not None:
            # A gap of 2^16 frames or more: the ticks tell how many seq wraps were missed.
            expected = steps[1] / self._ticks_per_frame
            steps[0] += SEQ_MOD * np.maximum(np.round((expected - steps[0]) / SEQ_MOD), 0).astype(np.int64)
        gaps = int(lost > 0) + int(np.count_nonzero(steps[0] > 1))
        lost += int(np.sum(steps[0] - 1))
        unwrapped = self._last_unwrapped[:, None] + np.cumsum(steps, axis=1)
        self._last_raw = raw[:, -1]
        self._last_unwrapped = unwrapped[:, -1]
        return unwrapped, lost, gaps
