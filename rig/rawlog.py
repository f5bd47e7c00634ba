"""The raw log of a run: every byte the encoder sent, and every command the supply got.

An append-only file written beside the recording (``run-001.h5.raw``), one record
per write, so that a run that dies loses nothing the operating system was given.
``rig recover`` rebuilds the recording from it (rig.acquire.recover). The layout is
in docs/acquisition.md:

    magic   b"PENDULUM-RIG RAWLOG 1\\n"
    record  kind (u8), length (u32), host_time_s (f64), crc32 of the payload (u32),
            then the payload (little-endian, 17 bytes of header)

Kinds: HEADER (JSON: everything the recording's metadata needs), CHUNK (the bytes of
one read of the encoder port, unchanged), EVENT (JSON: a voltage command with its
device time, the output switched, the end of the run with its status). host_time_s
is time.monotonic() of the writing process; only for diagnosis (sample times come
from the device's ticks).
"""
from __future__ import annotations

import json
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

from model.errors import RigError
from model.files import refuse_existing

MAGIC = b"PENDULUM-RIG RAWLOG 1\n"
HEADER, CHUNK, EVENT = 1, 2, 3
KINDS = (HEADER, CHUNK, EVENT)
_RECORD = struct.Struct("<BIdI")  # kind, payload length, host time, CRC-32 of the payload
MAX_PAYLOAD = 1 << 26  # 64 MiB: no read of a serial port is that long; a longer length is a torn record


class RawLogWriter:
    """Append records to a new raw log; each record is one os.write of the whole record.

    Refuses an existing file unless ``force`` (then it is truncated). ``sync()``
    (fsync) makes the records written so far survive a power cut as well; a killed
    process loses nothing that was written.
    """

    def __init__(self, path, header: dict, *, force: bool = False, clock=None):
        import time

        self.path = Path(path)
        self._clock = clock or time.monotonic
        refuse_existing(self.path, force, "a raw log of an earlier run ")
        # Appended to in place, not atomic_path: what was written before a kill must stay
        # under this name. O_EXCL still refuses a file that appeared since the check.
        flags = os.O_WRONLY | os.O_CREAT | os.O_APPEND | (os.O_TRUNC if force else os.O_EXCL)
        try:
            self._fd = os.open(self.path, flags, 0o644)
        except OSError as exc:
            raise RigError(f"cannot create the raw log: {exc.strerror}", path=self.path) from None
        self._write(MAGIC)
        self.write(HEADER, json.dumps(header).encode())

    def write(self, kind: int, payload: bytes) -> None:
        """Append one record of ``kind`` (HEADER, CHUNK, EVENT)."""
        payload = bytes(payload)
        self._write(_RECORD.pack(kind, len(payload), self._clock(), zlib.crc32(payload)) + payload)

    def chunk(self, raw: bytes) -> None:
        """Append the bytes of one read of the encoder port."""
        self.write(CHUNK, raw)

    def event(self, **fields) -> None:
        """Append an event (JSON object of ``fields``)."""
        self.write(EVENT, json.dumps(fields).encode())

    def sync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd is not None:
            os.fsync(self._fd)
            os.close(self._fd)
            self._fd = None

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:  # a regular file takes it whole; loop for the rare short write
            view = view[os.write(self._fd, view):]


@dataclass(frozen=True)
class Record:
    """One record of a raw log: kind, host time (s, monotonic), payload."""

    kind: int
    host_time_s: float
    payload: bytes

    def json(self) -> dict:
        return json.loads(self.payload)


@dataclass(frozen=True)
class RawLog:
    """A raw log read back: its header, its records after the header in order, and damage.

    torn_bytes: bytes at the end that do not form a whole, intact record (a write cut
    by a crash); they are ignored.
    """

    path: Path
    header: dict
    records: tuple[Record, ...]
    torn_bytes: int = 0


def read_rawlog(path) -> RawLog:
    """Read a raw log; RigError if it is not one. A torn last record is dropped and counted."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise RigError("no such file", path=path) from None
    except OSError as exc:
        raise RigError(f"cannot read: {exc.strerror}", path=path) from None
    if not data.startswith(MAGIC):
        raise RigError(f"not a pendulum-rig raw log (it does not start with {MAGIC!r})", path=path)
    records = []
    pos = len(MAGIC)
    while pos + _RECORD.size <= len(data):
        kind, length, host_time, crc = _RECORD.unpack_from(data, pos)
        end = pos + _RECORD.size + length
        if kind not in KINDS or length > MAX_PAYLOAD or end > len(data):
            break
        payload = data[pos + _RECORD.size:end]
        if zlib.crc32(payload) != crc:
            break
        records.append(Record(kind, host_time, payload))
        pos = end
    if not records or records[0].kind != HEADER:
        raise RigError("the raw log has no header record", path=path)
    try:
        header = records[0].json()
    except ValueError as exc:
        raise RigError(f"the header record is not JSON: {exc}", path=path) from None
    return RawLog(path, header, tuple(records[1:]), torn_bytes=len(data) - pos)
