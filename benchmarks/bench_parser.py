"""Speed of the vectorised frame parser against a plain per-frame Python parser.

Run: python benchmarks/bench_parser.py [--frames N]

Both parsers read the same byte stream (a 3.124 kHz recording of N frames with a
few garbage bursts, corrupted and dropped frames), in buffers of several sizes: the
reader thread's typical 20 ms chunk (about 1.3 kB at 3.124 kHz), 64 kB, and the
whole stream at once (as `rig recover` reads a raw log). Prints frames/s of each,
their ratio, and the multiple of the 3.124 kHz stream rate.

`NaiveParser` is also the reference implementation that the tests compare the
vectorised parser with: it follows docs/protocol.md, Sect. 1.6, one segment at a
time, with `struct` and `zlib` and nothing of rig.protocol.
"""
from __future__ import annotations

import argparse
import os
import struct
import sys
import time
import zlib

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

STREAM_RATE_HZ = 3124.0
_SAMPLE = struct.Struct("<BHIii")  # type, seq, ticks, theta, phi; then the CRC-32
_ENC_LEN = 20  # a SAMPLE segment: 19 payload bytes + 1 COBS overhead


def _cobs_decode(seg: bytes):
    if not seg:
        return None
    out = bytearray()
    i = 0
    while i < len(seg):
        code = seg[i]
        if i + code > len(seg):
            return None
        out += seg[i + 1 : i + code]
        i += code
        if code != 0xFF and i < len(seg):
            out.append(0)
    return bytes(out)


def _crc_ok(payload: bytes) -> bool:
    return len(payload) >= 5 and zlib.crc32(payload[:-4]) == int.from_bytes(payload[-4:], "little")


class NaiveParser:
    """The per-frame reference parser: same rules and counters as rig.protocol.FrameParser."""

    def __init__(self, tick_hz, rate_hz=None, first_seq=0):
        self.tick_hz = float(tick_hz)
        self.ticks_per_frame = None if rate_hz is None else tick_hz / rate_hz
        self.first_seq = first_seq
        self.tail = b""
        self.last = None  # (seq_raw, seq, ticks_raw, ticks, theta_raw, theta, phi_raw, phi)
        self.t0 = None
        self.frames = []  # (seq, ticks, t_s, theta, phi)
        self.messages = []  # (type, body)
        self.frames_ok = self.crc_failures = self.lost_frames = self.gaps = self.garbage_bytes = 0

    def feed(self, data: bytes) -> None:
        segments = (self.tail + data).split(b"\x00")
        self.tail = segments.pop()  # unfinished
        for seg in segments:
            self._segment(seg)

    def _segment(self, seg: bytes) -> None:
        if len(seg) >= _ENC_LEN:
            payload = _cobs_decode(seg[-_ENC_LEN:])
            if payload is not None and payload[0] == 1 and _crc_ok(payload):
                self.garbage_bytes += len(seg) - _ENC_LEN
                self._sample(*_SAMPLE.unpack(payload[:15])[1:])
                return
        payload = _cobs_decode(seg) if len(seg) <= 254 else None
        if payload is not None and len(payload) >= 5 and payload[0] != 1 and _crc_ok(payload):
            self.messages.append((payload[0], payload[1:-4]))
        elif len(seg) == _ENC_LEN:
            self.crc_failures += 1
        else:
            self.garbage_bytes += len(seg) + 1

    def _sample(self, seq_raw, ticks_raw, theta_raw, phi_raw) -> None:
        self.frames_ok += 1
        if self.last is None:
            seq = seq_raw
            if self.first_seq is not None:
                seq = self.first_seq + (seq_raw - self.first_seq) % 65536
                self.lost_frames += seq - self.first_seq
                self.gaps += seq > self.first_seq
            ticks, theta, phi = ticks_raw, theta_raw, phi_raw
            self.t0 = ticks
        else:
            sr, s, tr, t, thr, th, pr, p = self.last
            dt = (ticks_raw - tr) % 2**32
            ds = (seq_raw - sr - 1) % 65536 + 1
            if self.ticks_per_frame is not None:
                ds += 65536 * max(0, round((dt / self.ticks_per_frame - ds) / 65536))
            self.lost_frames += ds - 1
            self.gaps += ds > 1
            seq, ticks = s + ds, t + dt
            theta = th + (theta_raw - thr + 2**31) % 2**32 - 2**31
            phi = p + (phi_raw - pr + 2**31) % 2**32 - 2**31
        self.last = (seq_raw, seq, ticks_raw, ticks, theta_raw, theta, phi_raw, phi)
        self.frames.append((seq, ticks, (ticks - self.t0) / self.tick_hz, theta, phi))


def make_stream(n_frames: int, seed: int = 0) -> bytes:
    """A 3.124 kHz stream of n_frames with 0.1 % each of garbage, corruption and drops."""
    from rig.protocol import encode_samples

    rng = np.random.default_rng(seed)
    k = np.arange(n_frames)
    ticks = np.round(k * 1e6 / STREAM_RATE_HZ).astype(np.int64) + 2**32 - 10**6  # wraps after 1 s
    theta = np.round(-9.0 * k / STREAM_RATE_HZ * 4000 / (2 * np.pi)).astype(np.int64)
    phi = np.round(800 * np.sin(7.6 * k / STREAM_RATE_HZ)).astype(np.int64)
    fault = rng.random(n_frames)
    crc_xor = np.where((fault >= 0.001) & (fault < 0.002), 0xA5A5A5A5, 0).astype(np.uint32)
    wire = encode_samples(k, ticks, theta, phi, crc_xor=crc_xor)[fault >= 0.001]  # 0.1 % dropped
    pieces = []
    for row, f in zip(wire, fault[fault >= 0.001]):
        if 0.002 <= f < 0.003:  # garbage before a good frame
            pieces.append(rng.integers(1, 256, rng.integers(1, 17), dtype=np.uint8).tobytes())
        pieces.append(row.tobytes())
    return b"".join(pieces)


def _time_naive(stream: bytes, chunk: int) -> tuple[float, int]:
    t = time.perf_counter()
    p = NaiveParser(1e6, STREAM_RATE_HZ)
    for i in range(0, len(stream), chunk):
        p.feed(stream[i : i + chunk])
    return time.perf_counter() - t, p.frames_ok


def _time_vector(stream: bytes, chunk: int) -> tuple[float, int]:
    from rig.protocol import FrameParser

    t = time.perf_counter()
    p = FrameParser(1e6, STREAM_RATE_HZ)
    for i in range(0, len(stream), chunk):
        p.feed(stream[i : i + chunk])
    return time.perf_counter() - t, p.counts.frames_ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200_000, help="frames in the stream (default 64 s at 3.124 kHz)")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs")
    args = ap.parse_args()
    stream = make_stream(args.frames)
    chunk_20ms = int(0.02 * STREAM_RATE_HZ * 21)
    print(f"stream: {args.frames} frames, {len(stream)} bytes; best of {args.repeat}; one core")
    print(f"{'buffer':>14} {'naive frames/s':>15} {'numpy frames/s':>15} {'ratio':>7} {'x 3.124 kHz':>12}")
    for label, chunk in (("20 ms", chunk_20ms), ("64 kB", 65536), ("whole stream", len(stream))):
        tn, nn = min(_time_naive(stream, chunk) for _ in range(args.repeat))
        tv, nv = min(_time_vector(stream, chunk) for _ in range(args.repeat))
        assert nn == nv, (nn, nv)
        print(
            f"{label:>14} {nn / tn:15.3g} {nv / tv:15.3g}"
            f" {tn / tv:7.1f} {nv / tv / STREAM_RATE_HZ:12.0f}"
        )


if __name__ == "__main__":
    main()
