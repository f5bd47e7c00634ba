"""Property-based tests (hypothesis): what must hold for every input, not only the ones we thought of.

- the frame parser: any split of a byte stream into chunks gives the same frames and counts;
- COBS: decode(encode(x)) == x, and no zero byte in the encoding;
- CSV and TOML: what is written reads back equal;
- the recording reader on corrupted files: a Recording or a RigError, never another exception, never a hang.

Each test is kept to a few seconds (max_examples, no per-example deadline:
the first example pays for imports and compilation).
"""
from __future__ import annotations

import faulthandler
import math
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from model.errors import RigError
from model.files import parse_toml
from model.params import SYMBOLS, paper_params, params_from_mapping, params_to_toml
from pipeline.data.recording import Recording, RecordingMeta, export_csv, import_csv, read_recording, write_recording
from rig.config import rig_config_from_toml
from rig.config_lookup import TEMPLATE
from rig.protocol import FrameParser, cobs_decode, cobs_encode, encode_reply, encode_samples

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@contextmanager
def no_hang(seconds: int = 60):
    """End the test run with a traceback if the body has not returned after ``seconds``: a hang, not slowness.

    faulthandler's watchdog is a C thread, so it fires even while the main thread
    is stuck inside HDF5 (where a Python signal handler would never run).
    """
    faulthandler.dump_traceback_later(seconds, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


# ---------------------------------------------------------------- the wire


@st.composite
def streams(draw):
    """Sample frames (some with a bad CRC, some lost), replies and garbage, as the device could send them."""
    n = draw(st.integers(1, 40))
    seq = np.cumsum(draw(st.lists(st.integers(1, 3), min_size=n, max_size=n))) - 1
    ints = st.integers(-(2**31), 2**31 - 1)
    theta = np.array(draw(st.lists(ints, min_size=n, max_size=n)))
    phi = np.array(draw(st.lists(ints, min_size=n, max_size=n)))
    spoil = np.array(draw(st.lists(st.sampled_from([0, 0, 0, 1]), min_size=n, max_size=n)), dtype=np.uint32)
    frames = encode_samples(seq, seq * 1000, theta, phi, crc_xor=spoil)
    parts = [frames[i].tobytes() for i in range(n)]
    extras = draw(st.lists(st.one_of(st.binary(max_size=30), st.just(encode_reply("OK"))), max_size=5))
    for extra in extras:
        parts.insert(draw(st.integers(0, len(parts))), extra)
    return b"".join(parts)


def _parse(chunks) -> tuple:
    parser = FrameParser(tick_hz=1e6, rate_hz=1e3)
    f = type(parser.feed(b"")).concat([parser.feed(c) for c in chunks])
    return (f.seq.tolist(), f.ticks.tolist(), f.theta_counts.tolist(), f.phi_counts.tolist(),
            [(m.kind, m.body) for m in f.messages], f.counts.frames_ok, f.counts.crc_failures, f.counts.lost_frames,
            f.counts.gaps)


@FAST
@given(stream=streams(), data=st.data())
def test_any_split_of_the_stream_gives_the_same_frames(stream, data):
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=12)))
    chunks = [stream[a:b] for a, b in zip([0] + cuts, cuts + [len(stream)])]
    assert _parse(chunks) == _parse([stream])


@FAST
@given(st.binary(max_size=1200))
def test_cobs_round_trip(data):
    enc = cobs_encode(data)
    assert 0 not in enc
    assert cobs_decode(enc) == data


# ---------------------------------------------------------------- files

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_subnormal=False)


@FAST
@given(n=st.integers(2, 60), data=st.data())
def test_csv_round_trip(tmp_path, n, data):
    steps = data.draw(st.lists(st.floats(1e-6, 10.0), min_size=n, max_size=n))
    t = np.cumsum(steps)
    series = [np.array(data.draw(st.lists(finite, min_size=n, max_size=n))) for _ in range(3)]
    rec = Recording(t, *series, meta=RecordingMeta("simulated", 100.0))
    path = tmp_path / "run.csv"
    export_csv(rec, path, force=True)
    back = import_csv(path)
    for name in ("time_s", "theta_rad", "phi_rad", "voltage_V"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rec, name))


@FAST
@given(data=st.data())
def test_parameter_toml_round_trip(data):
    # every value off the paper's by up to a factor of ten; the geometry (a < b, b1 <= b) kept
    paper = paper_params().values()
    values = {name: paper[name] * data.draw(st.floats(0.1, 10.0), label=name)
              for name in SYMBOLS if name not in ("a", "b", "b1")}
    p = paper_params().replace(**values)
    assert params_from_mapping(parse_toml(params_to_toml(p))) == p


@FAST
@given(u_min=st.floats(-30, 0, allow_subnormal=False), u_max=st.floats(0, 30, allow_subnormal=False),
       zero=st.floats(-math.pi, math.pi, allow_subnormal=False), direction=st.sampled_from([1, -1]))
def test_rig_config_toml_round_trip(u_min, u_max, zero, direction):
    from dataclasses import replace

    cfg = rig_config_from_toml(TEMPLATE.read_text())
    cfg = replace(cfg, supply=replace(cfg.supply, u_min_V=u_min, u_max_V=u_max),
                  encoder=replace(cfg.encoder, phi=replace(cfg.encoder.phi, zero_offset_rad=zero, direction=direction)))
    assert rig_config_from_toml(cfg.to_toml()) == cfg


@pytest.fixture(scope="module")
def good_file(tmp_path_factory) -> bytes:
    t = np.arange(4000) / 3124.0
    path = tmp_path_factory.mktemp("rec") / "run.h5"
    write_recording(path, Recording(t, -t, np.sin(t), -9 + 0 * t, meta=RecordingMeta("simulated", 3124.0)))
    return path.read_bytes()


@FAST
@given(data=st.data())
def test_a_corrupted_recording_reads_or_fails_with_a_rig_error(tmp_path, good_file, data):
    raw = bytearray(good_file)
    how = data.draw(st.sampled_from(["truncate", "flip", "both"]))
    if how in ("flip", "both"):
        for _ in range(data.draw(st.integers(1, 20))):
            raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    if how in ("truncate", "both"):
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    # a .partial file is read by following it (SWMR), whose retries on damaged metadata
    # can take minutes: it is checked only for truncation, which read_recording catches first
    name = data.draw(st.sampled_from(["bad.h5", "bad.h5.partial"])) if how == "truncate" else "bad.h5"
    path = tmp_path / name
    path.write_bytes(bytes(raw))
    with no_hang():
        try:
            rec = read_recording(path)
        except RigError as exc:
            assert str(path) in str(exc)
        else:
            assert isinstance(rec, Recording)
