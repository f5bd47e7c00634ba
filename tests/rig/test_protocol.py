"""The wire protocol: CRC-32, COBS, the frame layout and the vectorised parser.

References: zlib for CRC-32 and its published check value; the COBS examples of
Cheshire and Baker as listed on Wikipedia; struct for the frame layout; the plain
per-frame parser of benchmarks/bench_parser.py (written from docs/protocol.md, with
nothing of rig.protocol) for the parser on arbitrary, damaged streams.
"""
from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from benchmarks.bench_parser import NaiveParser
from rig.protocol import (
    HELLO,
    MAX_SEGMENT_LEN,
    REPLY,
    SAMPLE,
    SAMPLE_WIRE_LEN,
    FrameParser,
    Frames,
    cobs_decode,
    cobs_decode_columns,
    cobs_encode,
    cobs_encode_rows,
    crc32_columns,
    encode_hello,
    encode_reply,
    encode_samples,
    link_budget_hz,
)

TICK_HZ = 1_000_000
RATE_HZ = 3124.0


def _h(s: str) -> bytes:
    return bytes.fromhex(s)


WIKIPEDIA_COBS = [
    (_h("00"), _h("0101")),
    (_h("0000"), _h("010101")),
    (_h("001100"), _h("01021101")),
    (_h("11220033"), _h("0311220233")),
    (_h("11223344"), _h("0511223344")),
    (_h("11000000"), _h("0211010101")),
    (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255))),
    (bytes(range(0, 255)), b"\x01\xff" + bytes(range(1, 255))),
    (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
    (bytes(range(2, 256)) + b"\x00", b"\xff" + bytes(range(2, 256)) + b"\x01\x01"),
    (bytes(range(3, 256)) + b"\x00\x01", b"\xfe" + bytes(range(3, 256)) + b"\x02\x01"),
]


@pytest.mark.parametrize("raw, encoded", WIKIPEDIA_COBS)
def test_cobs_matches_the_published_examples(raw, encoded):
    assert cobs_encode(raw) == encoded
    assert cobs_decode(encoded) == raw


def test_cobs_decode_rejects_broken_segments():
    assert cobs_decode(b"") is None
    assert cobs_decode(_h("05112233")) is None  # the code points past the end
    assert cobs_decode(_h("0311002233")) is None  # a zero inside a segment


def test_vectorised_cobs_agrees_with_the_scalar_one():
    rng = np.random.default_rng(1)
    rows = rng.integers(0, 256, (500, 19), dtype=np.uint8)
    rows[rng.random(rows.shape) < 0.3] = 0  # many zeros, in runs too
    rows[0] = 0
    rows[1] = 7
    enc = cobs_encode_rows(rows)
    for r, e in zip(rows, enc):
        assert e.tobytes() == cobs_encode(r.tobytes())
    decoded, ok = cobs_decode_columns(enc.T.copy())
    assert ok.all() and np.array_equal(decoded.T, rows)
    broken = enc.copy()
    broken[:, 0] = 21  # every chain now points past the end
    assert not cobs_decode_columns(broken.T.copy())[1].any()


def test_crc32_is_the_ieee_one():
    check = np.frombuffer(b"123456789", dtype=np.uint8)[:, None]
    assert int(crc32_columns(check)[0]) == 0xCBF43926  # the published check value
    rng = np.random.default_rng(2)
    msgs = rng.integers(0, 256, (15, 300), dtype=np.uint8)
    expected = [zlib.crc32(msgs[:, i].tobytes()) for i in range(300)]
    assert crc32_columns(msgs).tolist() == expected


def test_sample_frame_layout_is_the_documented_one():
    wire = encode_samples([7], [123456789], [-5], [2**31 - 1])[0].tobytes()
    assert len(wire) == SAMPLE_WIRE_LEN == 21 and wire[-1] == 0 and 0 not in wire[:-1]
    payload = cobs_decode(wire[:-1])
    body = struct.pack("<BHIii", SAMPLE, 7, 123456789, -5, 2**31 - 1)
    assert payload == body + struct.pack("<I", zlib.crc32(body))


def test_link_budget_of_the_doc():
    assert link_budget_hz(921600) == pytest.approx(0.9 * 921600 / 210)
    assert link_budget_hz(921600) > RATE_HZ > link_budget_hz(460800)


def _true_stream(n, seq0=0, tick0=0, theta0=0, phi0=0):
    """True (seq, ticks, theta, phi) of n samples at 3.124 kHz, as int64 without wrap."""
    k = np.arange(n, dtype=np.int64)
    ticks = tick0 + np.round(k * TICK_HZ / RATE_HZ).astype(np.int64)
    theta = theta0 - np.round(k * 9.0 / RATE_HZ * 4000 / (2 * np.pi)).astype(np.int64)
    phi = phi0 + np.round(900 * np.sin(7.6 * k / RATE_HZ)).astype(np.int64)
    return seq0 + k, ticks, theta, phi


def _parse(stream: bytes, chunk: int | None = None, **kw) -> tuple[Frames, FrameParser]:
    p = FrameParser(TICK_HZ, **kw)
    if chunk is None:
        return p.feed(stream), p
    return Frames.concat([p.feed(stream[i : i + chunk]) for i in range(0, len(stream), chunk)]), p


def test_clean_stream_round_trip_and_time_from_ticks():
    seq, ticks, theta, phi = _true_stream(5000, tick0=12345)
    f, p = _parse(encode_samples(seq, ticks, theta, phi).tobytes(), rate_hz=RATE_HZ)
    assert p.counts.frames_ok == 5000 and p.counts.lost_frames == 0
    assert p.counts.crc_failures == p.counts.garbage_bytes == 0
    assert np.array_equal(f.seq, seq) and np.array_equal(f.ticks, ticks)
    assert np.array_equal(f.theta_counts, theta) and np.array_equal(f.phi_counts, phi)
    assert np.allclose(f.t_s, (ticks - 12345) / TICK_HZ, rtol=0, atol=1e-12)
    assert abs(np.median(np.diff(f.t_s)) * RATE_HZ - 1) < 1 / 320  # within a tick of 1/3124 s


def test_every_counter_wraps_and_is_unwrapped():
    # 70 000 frames: seq wraps once; ticks start 0.5 s before their wrap;
    # theta starts just above -2^31 and runs down through it; phi swings around +2^31.
    seq, ticks, theta, phi = _true_stream(70_000, tick0=2**32 - 500_000, theta0=-(2**31) + 1000, phi0=2**31 - 300)
    wire = encode_samples(seq, ticks, theta, phi).tobytes()
    f, p = _parse(wire, chunk=65536, rate_hz=RATE_HZ)
    assert p.counts.lost_frames == 0 and p.counts.frames_ok == 70_000
    assert np.array_equal(f.seq, seq)
    assert np.array_equal(f.ticks, ticks) and f.ticks[-1] > 2**32
    assert np.array_equal(f.theta_counts, theta) and f.theta_counts.min() < -(2**31)
    assert np.array_equal(f.phi_counts, phi) and f.phi_counts.max() >= 2**31


def test_gap_longer_than_the_seq_wrap_is_resolved_from_the_ticks():
    seq, ticks, theta, phi = _true_stream(80_000)
    keep = np.r_[0:100, 70_100:80_000]  # 70 000 frames lost: more than 2^16
    wire = encode_samples(seq[keep], ticks[keep], theta[keep], phi[keep]).tobytes()
    f, p = _parse(wire, rate_hz=RATE_HZ)
    assert p.counts.lost_frames == 70_000 and np.array_equal(f.seq, seq[keep])
    # without the rate, the sequence number alone cannot see the whole wrap
    f, p = _parse(wire, rate_hz=None)
    assert p.counts.lost_frames == 70_000 - 2**16


def test_faults_are_counted_exactly():
    rng = np.random.default_rng(3)
    seq, ticks, theta, phi = _true_stream(3000)
    crc_xor = np.zeros(3000, dtype=np.uint32)
    corrupted = [10, 11, 500, 2990]
    crc_xor[corrupted] = 0x00010000
    dropped = {3, 4, 5, 1000}
    garbage_before = {20: rng.integers(1, 256, 7), 21: np.array([0, 5, 0]), 22: rng.integers(0, 256, 16), 400: [0]}
    wire = encode_samples(seq, ticks, theta, phi, crc_xor=crc_xor)
    parts, n_garbage = [], 0
    for i, row in enumerate(wire):
        if i in garbage_before:
            g = np.asarray(garbage_before[i], dtype=np.uint8).tobytes()
            parts.append(g)
            n_garbage += len(g)
        if i not in dropped:
            parts.append(row.tobytes())
    # a frame cut in two by a byte that became zero: two garbage segments, one lost frame
    cut = bytearray(parts.pop(1500))
    cut[8] = 0
    parts.insert(1500, bytes(cut))
    stream = b"".join(parts)
    f, p = _parse(stream, chunk=97, rate_hz=RATE_HZ)
    c = p.counts
    assert c.crc_failures == len(corrupted)
    assert c.garbage_bytes == n_garbage + SAMPLE_WIRE_LEN
    assert c.lost_frames == len(dropped) + len(corrupted) + 1
    assert c.gaps == 6  # 3-5, 10-11, 500, 1000, the cut frame, 2990
    assert c.frames_ok == 3000 - len(dropped) - len(corrupted) - 1
    assert SAMPLE_WIRE_LEN * (c.frames_ok + c.crc_failures) + c.garbage_bytes == len(stream)
    assert set(np.diff(f.seq)) == {1, 2, 3, 4}  # the gaps show in the seq steps
    assert np.isin(f.seq, list(dropped | set(corrupted))).sum() == 0


def test_frames_lost_before_the_first_one_are_counted():
    seq, ticks, theta, phi = _true_stream(10)
    wire = encode_samples(seq, ticks, theta, phi)[4:].tobytes()
    f, p = _parse(wire)  # first_seq=0: the stream starts at seq 0 after START
    assert p.counts.lost_frames == 4 and p.counts.gaps == 1 and f.seq[0] == 4 and f.t_s[0] == 0.0
    f, p = _parse(wire, first_seq=None)
    assert p.counts.lost_frames == 0


def test_messages_between_frames():
    seq, ticks, theta, phi = _true_stream(4)
    w = [r.tobytes() for r in encode_samples(seq, ticks, theta, phi)]
    stream = w[0] + encode_hello("Maker,Model,SN1,1.0", (1, 3)) + w[1] + encode_reply("OK") + w[2] + encode_reply("") + w[3]
    f, p = _parse(stream, chunk=5)
    assert len(f) == 4 and p.counts.garbage_bytes == 0 and p.counts.lost_frames == 0
    kinds = [(m.kind, m.text) for m in f.messages]
    assert kinds == [(HELLO, "Maker,Model,SN1,1.0"), (REPLY, "OK"), (REPLY, "")]
    assert f.messages[0].version == (1, 3) and f.messages[1].version is None
    total = SAMPLE_WIRE_LEN * 4 + p.counts.message_bytes
    assert total == len(stream)


def test_a_long_run_without_delimiter_is_garbage_and_bounded():
    seq, ticks, theta, phi = _true_stream(3)
    noise = np.random.default_rng(4).integers(1, 256, 10_000, dtype=np.uint8).tobytes()
    p = FrameParser(TICK_HZ)
    p.feed(noise[:6000])
    assert p.pending_bytes <= MAX_SEGMENT_LEN
    f = Frames.concat([p.feed(noise[6000:]), p.feed(encode_samples(seq, ticks, theta, phi).tobytes())])
    assert len(f) == 3 and p.counts.garbage_bytes == len(noise)


def _nasty_stream(seed: int) -> bytes:
    """Frames, replies and noise, then random bit flips, zeros, deletions and insertions."""
    rng = np.random.default_rng(seed)
    seq, ticks, theta, phi = _true_stream(4000, tick0=int(rng.integers(0, 2**32)), theta0=2**31 - 2000)
    wire = encode_samples(seq, ticks, theta, phi)
    parts = []
    for i, row in enumerate(wire):
        r = rng.random()
        if r < 0.02:
            parts.append(rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes())
        elif r < 0.03:
            parts.append(encode_reply("VALUE " + str(i)))
        elif r < 0.04:
            continue
        parts.append(row.tobytes())
    b = np.frombuffer(b"".join(parts), dtype=np.uint8).copy()
    flips = rng.random(b.size) < 5e-4
    b[flips] ^= rng.integers(1, 256, flips.sum(), dtype=np.uint8)
    b[rng.random(b.size) < 2e-4] = 0
    keep = rng.random(b.size) > 2e-4
    b = b[keep]
    return b.tobytes() + b"\x00"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_parser_agrees_with_the_per_frame_reference_on_damaged_streams(seed):
    stream = _nasty_stream(seed)
    rng = np.random.default_rng(100 + seed)
    cuts = np.unique(rng.integers(0, len(stream), 300))
    p = FrameParser(TICK_HZ, RATE_HZ)
    f = Frames.concat([p.feed(stream[a:b]) for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(stream)])])
    ref = NaiveParser(TICK_HZ, RATE_HZ)
    for i in range(0, len(stream), 1000):
        ref.feed(stream[i : i + 1000])
    c = p.counts
    assert (c.frames_ok, c.crc_failures, c.lost_frames, c.gaps, c.garbage_bytes) == (
        ref.frames_ok,
        ref.crc_failures,
        ref.lost_frames,
        ref.gaps,
        ref.garbage_bytes,
    )
    assert c.crc_failures > 0 and c.lost_frames > 0 and c.garbage_bytes > 0  # the stream is damaged
    expected = np.array(ref.frames)
    for col, name in enumerate(("seq", "ticks", "t_s", "theta_counts", "phi_counts")):
        assert np.array_equal(getattr(f, name), expected[:, col]), name
    assert [(m.kind, m.body) for m in f.messages] == ref.messages
    assert SAMPLE_WIRE_LEN * (c.frames_ok + c.crc_failures) + c.garbage_bytes + c.message_bytes == len(stream)
