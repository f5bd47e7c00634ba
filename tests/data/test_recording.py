"""The recording format: round trips, every refused input, overwrite rules, SIGKILL safety, the CLI.

Files are real HDF5 and CSV files in tmp_path; the crash test kills a real
writer process with SIGKILL.
"""
from __future__ import annotations

import hashlib
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from model.errors import RigError
from pipeline.data.recording import (
    CSV_COLUMNS,
    FORMAT_VERSION,
    AcquisitionStats,
    EncoderResolution,
    InitialConditions,
    Recording,
    RecordingMeta,
    RecordingWriter,
    RunNotes,
    export_csv,
    import_csv,
    read_recording,
    write_recording,
)
from rig.cli import app

ROOT = Path(__file__).resolve().parents[2]
SERIES = ("time_s", "theta_rad", "phi_rad", "voltage_V")


def full_meta(**changes) -> RecordingMeta:
    """Metadata with every optional field filled, including awkward text."""
    fields = dict(
        source="hardware",
        sample_rate_hz=3124.0,
        status="disconnected",
        voltage_profile='kind = "ramp"\nu0_V = -8.0\nu1_V = -11.0\nduration_s = 60.0\n',
        initial=InitialConditions(-math.pi / 2, 0.0, 0.0, 1e-300),
        encoder=EncoderResolution(theta_counts_per_rev=4096, phi_counts_per_rev=2000),
        params="m_b = 0.1  # kg\nname = \"zażółć \\\"quoted\\\"\"\n",
        config="[encoder]\nport = \"/dev/ttyUSB0\"\n" + "x" * 100_000,  # longer than a compact attribute
        devices="encoder: PRIG-ENC v1.2 sn 17\nsupply: ACME PSU-30,SN42,fw 2.1",
        stats=AcquisitionStats(frames=187_440, crc_failures=3, lost_frames=12, gaps=2),
    )
    fields.update(changes)
    return RecordingMeta(**fields)


def random_recording(n=5000, seed=0, counts=True, **meta_changes) -> Recording:
    """Awkward floats on purpose: full 53-bit mantissas, tiny and huge magnitudes, -0.0."""
    rng = np.random.default_rng(seed)
    time_s = np.cumsum(rng.uniform(1e-6, 1e-3, n))
    theta = rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300, n)
    phi = rng.standard_normal(n)
    phi[: min(n, 3)] = -0.0
    voltage = rng.uniform(-12, 12, n)
    extra = {}
    if counts:
        extra = dict(theta_counts=rng.integers(-(2**62), 2**62, n), phi_counts=rng.integers(-5000, 5000, n))
    return Recording(time_s, theta, phi, voltage, meta=full_meta(**meta_changes), **extra)


def assert_same(a: Recording, b: Recording, names=SERIES + ("theta_counts", "phi_counts")):
    """Bit-for-bit equality of the series (so -0.0 and every last bit count) and equal metadata."""
    for name in names:
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
            continue
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name


def files_in(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


# ----------------------------------------------------------------------------- HDF5 round trips


def test_hdf5_round_trip_is_exact(tmp_path):
    rec = random_recording()
    write_recording(tmp_path / "run.h5", rec)
    back = read_recording(tmp_path / "run.h5")
    assert_same(rec, back)
    assert back.meta == rec.meta
    assert back.theta_counts.dtype == np.int64
    assert files_in(tmp_path) == ["run.h5"]  # the temporary file is gone


def test_hdf5_round_trip_without_optional_fields(tmp_path):
    t = np.arange(10) / 100.0
    meta = RecordingMeta(source="simulated", sample_rate_hz=100.0)
    rec = Recording(t, t, -t, np.full(10, -9.0), meta=meta)
    write_recording(tmp_path / "sim.h5", rec)
    back = read_recording(tmp_path / "sim.h5")
    assert_same(rec, back)
    assert back.meta == meta
    assert back.meta.initial is None and back.meta.encoder is None and back.meta.stats is None
    assert back.theta_counts is None


def test_empty_recording_round_trips(tmp_path):
    rec = Recording([], [], [], [], meta=RecordingMeta(source="replay", sample_rate_hz=3124.0))
    write_recording(tmp_path / "empty.h5", rec)
    assert len(read_recording(tmp_path / "empty.h5")) == 0


def test_default_metadata_is_sensible():
    from datetime import datetime, timezone

    meta = RecordingMeta(source="simulated", sample_rate_hz=3124.0)
    created = datetime.fromisoformat(meta.created_utc)
    assert created.utcoffset().total_seconds() == 0
    assert abs((datetime.now(timezone.utc) - created).total_seconds()) < 60
    assert meta.format_version == FORMAT_VERSION
    assert meta.status == "complete"
    assert meta.software_version and meta.software_version != "unknown"


def test_layout_is_documented(tmp_path):
    """Every dataset and attribute a writer produces is named in docs/format.md."""
    write_recording(tmp_path / "run.h5", random_recording(n=10))
    doc = (ROOT / "docs" / "format.md").read_text()
    with h5py.File(tmp_path / "run.h5") as f:
        names = list(f.keys()) + list(f.attrs.keys()) + list(f["acquisition_stats"].dtype.names)
    for name in names:
        assert f"`{name}`" in doc, name


def test_to_pandas_is_indexed_by_time_with_units_in_the_column_names(tmp_path):
    rec = read_recording(write_recording(tmp_path / "run.h5", random_recording(n=50, seed=3)))
    df = rec.to_pandas()
    assert df.index.name == "time_s" and list(df.columns) == ["theta_rad", "phi_rad", "voltage_V", "theta_counts",
                                                               "phi_counts"]
    assert np.array_equal(df.index.to_numpy(), rec.time_s) and len(df) == 50
    for name in df.columns:
        assert np.array_equal(df[name].to_numpy(), getattr(rec, name), equal_nan=False), name
    assert df["theta_counts"].dtype == np.int64 and df["phi_rad"].dtype == np.float64
    assert np.signbit(df["phi_rad"].to_numpy()[0])  # -0.0 survives: the values are the recording's, bit for bit
    plain = random_recording(n=5, counts=False, encoder=None).to_pandas()
    assert list(plain.columns) == ["theta_rad", "phi_rad", "voltage_V"]


# ----------------------------------------------------------------------------- refused HDF5 files


def good_file(tmp_path) -> Path:
    path = tmp_path / "run.h5"
    write_recording(path, random_recording(n=50))
    return path


def drop_dataset(f):
    del f["phi_rad"]


def drop_attribute(f):
    del f.attrs["sample_rate_hz"]


def two_dimensional(f):
    data = f["theta_rad"][:]
    del f["theta_rad"]
    f["theta_rad"] = np.stack([data, data], axis=1)


def shorter(f):
    data = f["voltage_V"][:-1]
    del f["voltage_V"]
    f["voltage_V"] = data


def nan_value(f):
    f["theta_rad"][17] = np.nan


def infinite_value(f):
    f["phi_rad"][3] = -np.inf


def time_repeats(f):
    f["time_s"][21] = f["time_s"][20]


def time_goes_back(f):
    f["time_s"][30] = 0.0


def text_where_numbers_belong(f):
    del f["voltage_V"]
    f["voltage_V"] = np.array([b"x"] * 50)


def counts_as_float(f):
    data = f["phi_counts"][:].astype(float)
    del f["phi_counts"]
    f["phi_counts"] = data


def one_count_series(f):
    del f["phi_counts"]


def unknown_source(f):
    f.attrs["source"] = "telepathy"


def unknown_status(f):
    f.attrs["status"] = "fine"


def negative_rate(f):
    f.attrs["sample_rate_hz"] = -1.0


def newer_major_version(f):
    f.attrs["format_version"] = "2.0"


def half_of_the_initial_conditions(f):
    del f.attrs["initial_phi_rad"]


def not_a_recording(f):
    del f.attrs["format"]


def missing_count(f):
    del f["n_samples"]


@pytest.mark.parametrize(
    "spoil, field, words",
    [
        (drop_dataset, "phi_rad", "missing"),
        (drop_attribute, "sample_rate_hz", "missing"),
        (two_dimensional, "theta_rad", "one-dimensional"),
        (shorter, "voltage_V", "49 samples"),
        (nan_value, "theta_rad", "NaN at sample 17"),
        (infinite_value, "phi_rad", "infinite value (-inf) at sample 3"),
        (time_repeats, "time_s", "does not increase at sample 21"),
        (time_goes_back, "time_s", "does not increase at sample 30"),
        (text_where_numbers_belong, "voltage_V", "dtype"),
        (counts_as_float, "phi_counts", "dtype"),
        (one_count_series, "theta_counts", "without phi_counts"),
        (unknown_source, "source", "telepathy"),
        (unknown_status, "status", "fine"),
        (negative_rate, "sample_rate_hz", "positive"),
        (newer_major_version, "format_version", "2.0"),
        (half_of_the_initial_conditions, "initial_phi_rad", "missing"),
        (not_a_recording, "format", "not a pendulum-rig recording"),
        (missing_count, "n_samples", "missing"),
    ],
    ids=lambda v: v.__name__ if callable(v) else None,
)
def test_reading_refuses_a_bad_file(tmp_path, spoil, field, words):
    path = good_file(tmp_path)
    with h5py.File(path, "r+") as f:
        spoil(f)
    with pytest.raises(RigError) as info:
        read_recording(path)
    message = str(info.value)
    assert str(path) in message and field in message and words in message, message
    assert info.value.field == field


def test_reading_refuses_a_file_that_is_not_hdf5(tmp_path):
    path = tmp_path / "run.h5"
    path.write_text("time_s,theta_rad\n")
    with pytest.raises(RigError, match="cannot open as HDF5") as info:
        read_recording(path)
    assert str(path) in str(info.value)


def test_reading_refuses_a_missing_file(tmp_path):
    with pytest.raises(RigError, match="no such file") as info:
        read_recording(tmp_path / "nowhere.h5")
    assert "nowhere.h5" in str(info.value)


def test_longer_series_are_cut_to_n_samples_only_in_an_interrupted_file(tmp_path):
    """A kill during a flush can leave samples past n_samples; only an unfinished file may have them."""
    path = good_file(tmp_path)
    with h5py.File(path, "r+") as f:
        f["n_samples"][()] = 40
    with pytest.raises(RigError, match="50 samples, n_samples says 40"):
        read_recording(path)
    with h5py.File(path, "r+") as f:
        f.attrs["status"] = "interrupted"
    rec = read_recording(path)
    assert len(rec) == 40
    assert_same(rec, Recording(*(getattr(random_recording(n=50), name)[:40] for name in SERIES),
                               meta=rec.meta), names=SERIES)


# ----------------------------------------------------------------------------- refused recordings


def test_recording_refuses_nan_and_time_going_back():
    meta = RecordingMeta(source="simulated", sample_rate_hz=10.0)
    with pytest.raises(RigError, match="NaN at sample 1") as info:
        Recording([0, 1], [0, np.nan], [0, 0], [0, 0], meta=meta)
    assert info.value.field == "theta_rad"
    with pytest.raises(RigError, match="does not increase at sample 2") as info:
        Recording([0, 1, 0.5], [0, 0, 0], [0, 0, 0], [0, 0, 0], meta=meta)
    assert info.value.field == "time_s"


def test_recording_refuses_counts_without_encoder_resolution():
    meta = RecordingMeta(source="hardware", sample_rate_hz=10.0)
    with pytest.raises(RigError) as info:
        Recording([0, 1], [0, 0], [0, 0], [0, 0], meta=meta, theta_counts=[0, 1], phi_counts=[0, 1])
    assert info.value.field == "encoder"


@pytest.mark.parametrize(
    "changes, field",
    [
        (dict(source="lab"), "source"),
        (dict(status="done"), "status"),
        (dict(sample_rate_hz=0.0), "sample_rate_hz"),
        (dict(sample_rate_hz=float("nan")), "sample_rate_hz"),
        (dict(created_utc="yesterday"), "created_utc"),
        (dict(format_version="one"), "format_version"),
    ],
)
def test_metadata_refuses_bad_values(changes, field):
    with pytest.raises(RigError) as info:
        RecordingMeta(**{"source": "simulated", "sample_rate_hz": 3124.0, **changes})
    assert info.value.field == field


def test_metadata_groups_refuse_bad_values():
    with pytest.raises(RigError) as info:
        EncoderResolution(4096, 0)
    assert info.value.field == "encoder.phi_counts_per_rev"
    with pytest.raises(RigError) as info:
        AcquisitionStats(frames=-1)
    assert info.value.field == "stats.frames"
    with pytest.raises(RigError) as info:
        InitialConditions(0.0, math.inf, 0.0, 0.0)
    assert info.value.field == "initial.phi_rad"


# ----------------------------------------------------------------------------- overwriting


def test_write_refuses_to_overwrite_and_force_replaces(tmp_path):
    path = tmp_path / "run.h5"
    write_recording(path, random_recording(n=10, seed=1))
    before = path.read_bytes()
    with pytest.raises(RigError, match="exists") as info:
        write_recording(path, random_recording(n=20, seed=2))
    assert str(path) in str(info.value)
    assert path.read_bytes() == before
    write_recording(path, random_recording(n=20, seed=2), force=True)
    assert len(read_recording(path)) == 20
    assert files_in(tmp_path) == ["run.h5"]


def test_export_refuses_to_overwrite_and_force_replaces(tmp_path):
    path = tmp_path / "data.csv"
    path.write_text("precious\n")
    with pytest.raises(RigError, match="exists"):
        export_csv(random_recording(n=10), path)
    assert path.read_text() == "precious\n"
    export_csv(random_recording(n=10), path, force=True)
    assert len(import_csv(path)) == 10
    assert files_in(tmp_path) == ["data.csv"]


def test_writer_refuses_existing_file_and_partial_file(tmp_path):
    meta = full_meta()
    (tmp_path / "run.h5").write_text("old run")
    with pytest.raises(RigError, match="exists") as info:
        RecordingWriter(tmp_path / "run.h5", meta)
    assert "run.h5" in str(info.value)
    (tmp_path / "new.h5.partial").write_text("a run that died")
    with pytest.raises(RigError, match="partial recording of an earlier run") as info:
        RecordingWriter(tmp_path / "new.h5", meta)
    assert "new.h5.partial" in str(info.value)
    assert (tmp_path / "run.h5").read_text() == "old run"
    assert (tmp_path / "new.h5.partial").read_text() == "a run that died"


def test_writer_with_force_replaces_only_at_close(tmp_path):
    path = tmp_path / "run.h5"
    write_recording(path, random_recording(n=10))
    writer = RecordingWriter(path, full_meta(), force=True)
    writer.append([0.0, 0.1], [0, 0], [0, 0], [0, 0])
    writer.flush()
    assert len(read_recording(path)) == 10  # the old run is intact until the new one is complete
    writer.close("complete")
    assert len(read_recording(path)) == 2


def test_writer_keeps_its_data_if_the_target_appears_meanwhile(tmp_path):
    path = tmp_path / "run.h5"
    writer = RecordingWriter(path, full_meta())
    writer.append([0.0, 0.1], [1.0, 2.0], [0, 0], [0, 0])
    path.write_text("someone else")
    with pytest.raises(RigError, match="kept in") as info:
        writer.close("complete")
    assert "run.h5.partial" in str(info.value)
    assert path.read_text() == "someone else"
    kept = read_recording(tmp_path / "run.h5.partial")
    assert kept.meta.status == "complete" and list(kept.theta_rad) == [1.0, 2.0]


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_writers_refuse_an_unwritable_directory(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    with pytest.raises(RigError, match="cannot"):
        write_recording(locked / "run.h5", random_recording(n=10))
    with pytest.raises(RigError, match="cannot"):
        RecordingWriter(locked / "run.h5", full_meta())
    assert files_in(locked) == []


def test_writers_refuse_a_missing_directory(tmp_path):
    for write in (lambda p: write_recording(p, random_recording(n=10)),
                  lambda p: export_csv(random_recording(n=10), p),
                  lambda p: RecordingWriter(p, full_meta())):
        with pytest.raises(RigError, match="directory does not exist") as info:
            write(tmp_path / "nowhere" / "run.h5")
        assert "nowhere" in str(info.value)


# ----------------------------------------------------------------------------- incremental writing


def test_writer_writes_what_was_appended(tmp_path):
    rec = random_recording(n=20_000, seed=3)
    stats = AcquisitionStats(frames=20_000, crc_failures=1, lost_frames=4, gaps=1)
    with RecordingWriter(tmp_path / "run.h5", rec.meta, counts=True) as writer:
        for start in range(0, 20_000, 1562):  # 0.5 s chunks at 3.124 kHz
            part = slice(start, start + 1562)
            writer.append(*(getattr(rec, name)[part] for name in SERIES + ("theta_counts", "phi_counts")))
            if start % 3124 == 0:
                writer.flush(AcquisitionStats(frames=start))
        writer.close("complete", stats)
    back = read_recording(tmp_path / "run.h5")
    assert_same(rec, back)
    assert back.meta.status == "complete" and back.meta.stats == stats
    assert back.meta.config == rec.meta.config and back.meta.encoder == rec.meta.encoder
    assert files_in(tmp_path) == ["run.h5"]


def test_partial_file_holds_exactly_the_flushed_samples(tmp_path):
    writer = RecordingWriter(tmp_path / "run.h5", full_meta())
    assert len(read_recording(tmp_path / "run.h5.partial")) == 0  # readable from the start
    writer.append([0.0, 0.1, 0.2], [1, 2, 3], [4, 5, 6], [-9, -9, -9])
    writer.flush(AcquisitionStats(frames=3))
    writer.append([0.3], [4], [7], [-9])  # not flushed yet
    live = read_recording(tmp_path / "run.h5.partial")
    assert list(live.time_s) == [0.0, 0.1, 0.2] and list(live.phi_rad) == [4, 5, 6]
    assert live.meta.status == "interrupted" and live.meta.stats == AcquisitionStats(frames=3)
    writer.close("disconnected")
    assert read_recording(tmp_path / "run.h5").meta.status == "disconnected"
    assert len(read_recording(tmp_path / "run.h5")) == 4


def test_writer_refuses_a_chunk_that_goes_back_in_time(tmp_path):
    writer = RecordingWriter(tmp_path / "run.h5", full_meta())
    writer.append([0.0, 0.1], [0, 0], [0, 0], [0, 0])
    with pytest.raises(RigError, match="between chunks") as info:
        writer.append([0.1, 0.2], [0, 0], [0, 0], [0, 0])
    assert info.value.field == "time_s" and "run.h5.partial" in str(info.value)
    with pytest.raises(RigError, match="NaN") as info:
        writer.append([0.2, 0.3], [0, 0], [0, np.nan], [0, 0])
    assert info.value.field == "phi_rad"
    writer.append([0.2], [0], [0], [0])
    writer.close("complete")
    assert list(read_recording(tmp_path / "run.h5").time_s) == [0.0, 0.1, 0.2]


def test_writer_closes_with_error_status_on_an_exception(tmp_path):
    with pytest.raises(ZeroDivisionError):
        with RecordingWriter(tmp_path / "run.h5", full_meta()) as writer:
            writer.append([0.0], [0], [0], [0])
            1 / 0
    assert read_recording(tmp_path / "run.h5").meta.status == "error"


CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from pipeline.data.recording import AcquisitionStats, EncoderResolution, RecordingMeta, RecordingWriter

    meta = RecordingMeta(source="hardware", sample_rate_hz=3124.0, encoder=EncoderResolution(2000, 2000))
    writer = RecordingWriter(sys.argv[1], meta, counts=True)
    print(0, flush=True)
    i, chunk = 0, 200
    while True:
        k = np.arange(i, i + chunk)
        writer.append(k / 3124.0, k * 1e-3, np.sin(k * 1e-2), -9.0 + 0.0 * k, k, -k)
        i += chunk
        if i % (3 * chunk) == 0:  # so that unflushed samples are pending at the kill
            writer.flush(AcquisitionStats(frames=i))
            print(writer.n_flushed, flush=True)
        time.sleep(0.001)
    """
)


@pytest.mark.parametrize("kill_after_s", [0.0, 0.4, 0.9])
def test_sigkill_during_incremental_writing_keeps_every_flushed_sample(tmp_path, kill_after_s):
    path = tmp_path / "run.h5"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True,
                             cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert child.stdout.readline().strip() == "0", "the writer did not start"
        time.sleep(kill_after_s)
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    reported = [int(line) for line in child.stdout.read().split()]
    last_flushed = reported[-1] if reported else 0
    assert child.returncode == -signal.SIGKILL

    rec = read_recording(tmp_path / "run.h5.partial")
    n = len(rec)
    assert n >= last_flushed  # the kill may fall between a flush and its report, never lose a flush
    if kill_after_s > 0:
        assert last_flushed > 0, "the kill came before any flush; the test proves nothing"
    k = np.arange(n)
    np.testing.assert_array_equal(rec.time_s, k / 3124.0)
    np.testing.assert_array_equal(rec.theta_rad, k * 1e-3)
    np.testing.assert_array_equal(rec.phi_rad, np.sin(k * 1e-2))
    np.testing.assert_array_equal(rec.voltage_V, np.full(n, -9.0))
    np.testing.assert_array_equal(rec.theta_counts, k)
    np.testing.assert_array_equal(rec.phi_counts, -k)
    assert rec.meta.status == "interrupted"
    # stats are written just after n_samples, so at most one flush (3 chunks of 200) behind
    assert rec.meta.stats.frames in (n, max(n - 600, 0))
    if n >= 2:  # the rest of the project can use the remains as they are
        export_csv(rec, tmp_path / "rescued.csv")
        assert len(import_csv(tmp_path / "rescued.csv")) == n


# ----------------------------------------------------------------------------- CSV


def test_csv_round_trip_is_exact(tmp_path):
    rec = random_recording(n=3000, seed=4, counts=False)
    export_csv(rec, tmp_path / "data.csv")
    back = import_csv(tmp_path / "data.csv")
    assert_same(rec, back, names=SERIES)
    assert back.meta.source == "import"
    assert (tmp_path / "data.csv").read_text().splitlines()[0] == ",".join(CSV_COLUMNS)
    assert files_in(tmp_path) == ["data.csv"]


def test_csv_import_of_a_hand_written_file(tmp_path):
    """Another system's file: its own column order, spaces, a blank last line, CRLF line ends."""
    path = tmp_path / "other.csv"
    path.write_bytes(
        b"voltage_V, time_s ,phi_rad,theta_rad\r\n"
        b"-8.0,0.000,0.5,-1.5707963267948966\r\n"
        b"-8.0,0.002,0.25,-1.6\r\n"
        b"-8.5,0.004,1e-3,-1.7\r\n"
        b"\r\n"
    )
    rec = import_csv(path)
    assert list(rec.time_s) == [0.0, 0.002, 0.004]
    assert list(rec.theta_rad) == [-math.pi / 2, -1.6, -1.7]
    assert list(rec.phi_rad) == [0.5, 0.25, 0.001]
    assert list(rec.voltage_V) == [-8.0, -8.0, -8.5]
    assert rec.meta.sample_rate_hz == pytest.approx(500.0, rel=1e-12)
    assert "other.csv" in rec.meta.config


HEADER = "time_s,theta_rad,phi_rad,voltage_V\n"


def refused_import(tmp_path, text: str) -> str:
    """Run `rig import` on a bad CSV file: exit code 2, no output file, the message returned."""
    csv_path = tmp_path / "bad.csv"
    csv_path.write_text(text)
    result = CliRunner().invoke(app, ["import", str(csv_path), str(tmp_path / "out.h5")])
    assert result.exit_code == 2, result.output
    assert files_in(tmp_path) == ["bad.csv"]  # nothing written, not even a temporary file
    with pytest.raises(RigError) as info:
        import_csv(csv_path)
    message = str(info.value)
    assert str(csv_path) in message
    assert message in result.stderr
    return message


def test_csv_refuses_a_missing_column(tmp_path):
    message = refused_import(tmp_path, "time_s,theta_rad,voltage_V\n0,0,0\n1,0,0\n")
    assert "line 1" in message and "phi_rad missing" in message


def test_csv_refuses_an_unknown_column(tmp_path):
    message = refused_import(tmp_path, "time_s,theta_rad,phi_rad,voltage_V,current_A\n0,0,0,0,0\n1,0,0,0,0\n")
    assert "line 1" in message and "'current_A'" in message


def test_csv_refuses_a_repeated_column(tmp_path):
    message = refused_import(tmp_path, "time_s,theta_rad,phi_rad,voltage_V,time_s\n0,0,0,0,0\n1,0,0,0,1\n")
    assert "line 1" in message and "twice" in message


def test_csv_refuses_a_non_numeric_value(tmp_path):
    message = refused_import(tmp_path, HEADER + "0,0,0,-9\n0.1,0,0,-9\n0.2,abc,0,-9\n")
    assert "line 4" in message and "theta_rad" in message and "not a number: 'abc'" in message


def test_csv_refuses_an_empty_value(tmp_path):
    message = refused_import(tmp_path, HEADER + "0,0,0,-9\n0.1,0,,-9\n")
    assert "line 3" in message and "phi_rad" in message and "not a number: ''" in message


def test_csv_refuses_nan(tmp_path):
    message = refused_import(tmp_path, HEADER + "0,0,0,-9\n0.1,0,0,NaN\n0.2,0,0,-9\n")
    assert "line 3" in message and "voltage_V" in message and "NaN" in message


def test_csv_refuses_infinity(tmp_path):
    message = refused_import(tmp_path, HEADER + "0,0,0,-9\n0.1,inf,0,-9\n")
    assert "line 3" in message and "theta_rad" in message and "infinite" in message


def test_csv_refuses_a_repeated_time(tmp_path):
    message = refused_import(tmp_path, HEADER + "0,0,0,-9\n0.1,0,0,-9\n0.2,0,0,-9\n0.2,0,0,-9\n")
    assert "line 5" in message and "time_s" in message and "does not increase" in message


def test_csv_refuses_a_time_going_back(tmp_path):
    message = refused_import(tmp_path, HEADER + "0,0,0,-9\n0.1,0,0,-9\n0.05,0,0,-9\n")
    assert "line 4" in message and "0.05 s after 0.1 s" in message


def test_csv_refuses_a_short_row(tmp_path):
    message = refused_import(tmp_path, HEADER + "0,0,0,-9\n0.1,0,0\n")
    assert "line 3" in message and "3 values" in message


def test_csv_refuses_an_empty_file(tmp_path):
    message = refused_import(tmp_path, "")
    assert "line 1" in message and "no header" in message


def test_csv_refuses_a_single_sample(tmp_path):
    message = refused_import(tmp_path, HEADER + "0,0,0,-9\n")
    assert "line 2" in message and "at least 2" in message


def test_csv_refuses_a_missing_file(tmp_path):
    with pytest.raises(RigError, match="no such file"):
        import_csv(tmp_path / "nowhere.csv")


# ----------------------------------------------------------------------------- CLI


def test_cli_import_and_export_round_trip(tmp_path):
    rec = random_recording(n=500, seed=5, counts=False)
    export_csv(rec, tmp_path / "in.csv")
    runner = CliRunner()
    result = runner.invoke(app, ["import", str(tmp_path / "in.csv"), str(tmp_path / "run.h5")])
    assert result.exit_code == 0, result.output
    assert "500 samples" in result.output
    result = runner.invoke(app, ["export", str(tmp_path / "run.h5"), str(tmp_path / "out.csv")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "out.csv").read_bytes() == (tmp_path / "in.csv").read_bytes()
    assert read_recording(tmp_path / "run.h5").meta.source == "import"


def test_cli_refuses_to_overwrite_without_force(tmp_path):
    export_csv(random_recording(n=50, counts=False), tmp_path / "in.csv")
    (tmp_path / "run.h5").write_text("old")
    (tmp_path / "out.csv").write_text("old")
    runner = CliRunner()
    result = runner.invoke(app, ["import", str(tmp_path / "in.csv"), str(tmp_path / "run.h5")])
    assert result.exit_code == 2 and "exists" in result.stderr and "--force" in result.stderr
    assert (tmp_path / "run.h5").read_text() == "old"
    result = runner.invoke(app, ["import", str(tmp_path / "in.csv"), str(tmp_path / "run.h5"), "--force"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["export", str(tmp_path / "run.h5"), str(tmp_path / "out.csv")])
    assert result.exit_code == 2 and "exists" in result.stderr
    assert (tmp_path / "out.csv").read_text() == "old"
    result = runner.invoke(app, ["export", str(tmp_path / "run.h5"), str(tmp_path / "out.csv"), "--force"])
    assert result.exit_code == 0, result.output
    assert len(import_csv(tmp_path / "out.csv")) == 50


def test_cli_export_refuses_a_bad_recording(tmp_path):
    (tmp_path / "run.h5").write_text("not hdf5")
    result = CliRunner().invoke(app, ["export", str(tmp_path / "run.h5"), str(tmp_path / "out.csv")])
    assert result.exit_code == 2 and "run.h5" in result.stderr and "Traceback" not in result.output
    assert files_in(tmp_path) == ["run.h5"]


def test_cli_as_a_real_process(tmp_path):
    """The installed entry point's path: python -m rig.cli, real exit codes, a red line and no traceback."""
    (tmp_path / "bad.csv").write_text(HEADER + "0,0,0,-9\n0.1,x,0,-9\n")
    command = [sys.executable, "-m", "rig.cli", "import", str(tmp_path / "bad.csv"), str(tmp_path / "run.h5")]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 2
    assert "line 3" in done.stderr and "bad.csv" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "run.h5").exists()
    for command in (["import", "--help"], ["export", "--help"]):
        result = CliRunner().invoke(app, command)
        assert result.exit_code == 0 and "--force" in result.output


# ----------------------------------------------------------------------------- who, what and why; import source


NOTES = RunNotes(operator="Zoë O'Brien", sample="pendulum B, new bearing", note="after re-glueing the arm\nsecond try",
                 tags=("damping", "long run", "a, b"))


def test_run_notes_round_trip_through_both_writers(tmp_path):
    rec = random_recording(n=300, seed=6)
    rec = Recording(*(getattr(rec, name) for name in SERIES), meta=rec.meta.with_notes(NOTES),
                    theta_counts=rec.theta_counts, phi_counts=rec.phi_counts)
    whole = read_recording(write_recording(tmp_path / "whole.h5", rec))
    with RecordingWriter(tmp_path / "live.h5", rec.meta, counts=True) as writer:
        writer.append(*(getattr(rec, name) for name in SERIES + ("theta_counts", "phi_counts")))
        writer.flush()
        live = read_recording(writer.partial_path)  # a live file has them from the start
    closed = read_recording(tmp_path / "live.h5")
    for back in (whole, live, closed):
        assert back.meta.notes == NOTES
        assert (back.meta.operator, back.meta.sample, back.meta.note) == (NOTES.operator, NOTES.sample, NOTES.note)
        assert back.meta.tags == NOTES.tags and isinstance(back.meta.tags, tuple)
    assert whole.meta == rec.meta


def test_a_file_without_notes_reads_with_empty_ones(tmp_path):
    """Files before format 1.1 have no notes and no import source: "" and no tags."""
    rec = random_recording(n=20, seed=7, operator="someone", tags=("x",), import_source="a.csv",
                           import_sha256="0" * 64)
    path = write_recording(tmp_path / "run.h5", rec)
    with h5py.File(path, "r+") as f:
        for name in ("operator", "sample", "note", "tags", "import_source", "import_sha256"):
            del f.attrs[name]
    meta = read_recording(path).meta
    assert meta.notes == RunNotes() and meta.tags == ()
    assert meta.import_source == "" and meta.import_sha256 == ""
    assert meta.config == rec.meta.config  # the rest as written


def test_run_notes_refuse_what_is_not_text():
    with pytest.raises(RigError) as info:
        RunNotes(tags=("ok", " "))
    assert info.value.field == "tags"
    with pytest.raises(RigError) as info:
        RunNotes(tags="damping")  # a string is not a sequence of tags
    assert info.value.field == "tags"
    with pytest.raises(RigError) as info:
        RunNotes(operator=42)
    assert info.value.field == "operator"
    with pytest.raises(RigError) as info:
        RecordingMeta(source="import", sample_rate_hz=10.0, import_sha256="not a digest")
    assert info.value.field == "import_sha256"
    assert RunNotes(tags=["a", "b"]).tags == ("a", "b")  # a list is taken, kept as a tuple


def test_import_records_the_file_name_and_the_sha256_of_its_bytes(tmp_path):
    path = tmp_path / "other system.csv"
    path.write_bytes(b"\xef\xbb\xbftime_s,theta_rad,phi_rad,voltage_V\r\n0,0,0.5,-8\r\n0.002,0.1,0.25,-8\r\n\r\n")
    rec = import_csv(path, run_notes=NOTES)
    assert rec.meta.import_source == "other system.csv"
    assert rec.meta.import_sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert rec.meta.notes == NOTES
    back = read_recording(write_recording(tmp_path / "run.h5", rec))
    assert (back.meta.import_source, back.meta.import_sha256) == (rec.meta.import_source, rec.meta.import_sha256)
    # one byte more (a trailing blank line) reads to the same samples but is another file
    path.write_bytes(path.read_bytes() + b"\r\n")
    again = import_csv(path)
    assert_same(rec, again, names=SERIES)
    assert again.meta.import_sha256 == hashlib.sha256(path.read_bytes()).hexdigest() != rec.meta.import_sha256
    assert again.meta.notes == RunNotes()


def test_import_keeps_any_file_name_as_valid_toml(tmp_path):
    import tomllib

    name = 'run "7" \\ ünïcode.csv'
    (tmp_path / name).write_text("time_s,theta_rad,phi_rad,voltage_V\n0,0,0.5,-8\n0.002,0.1,0.25,-8\n")
    meta = import_csv(tmp_path / name).meta
    assert tomllib.loads(meta.config)["import"]["file"] == name == meta.import_source


def test_import_hashes_a_file_larger_than_its_read_buffer(tmp_path):
    rec = random_recording(n=40_000, seed=8, counts=False)  # several MB: many reads through the hash
    export_csv(rec, tmp_path / "big.csv")
    back = import_csv(tmp_path / "big.csv")
    assert back.meta.import_sha256 == hashlib.sha256((tmp_path / "big.csv").read_bytes()).hexdigest()
    assert_same(rec, back, names=SERIES)


def test_cli_import_records_notes_and_source_and_info_shows_them(tmp_path):
    export_csv(random_recording(n=50, seed=9, counts=False), tmp_path / "in.csv")
    runner = CliRunner()
    args = ["import", str(tmp_path / "in.csv"), str(tmp_path / "run.h5"), "--operator", NOTES.operator,
            "--sample", NOTES.sample, "--note", NOTES.note]
    for tag in NOTES.tags:
        args += ["--tag", tag]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    meta = read_recording(tmp_path / "run.h5").meta
    digest = hashlib.sha256((tmp_path / "in.csv").read_bytes()).hexdigest()
    assert meta.notes == NOTES and meta.import_source == "in.csv" and meta.import_sha256 == digest
    result = runner.invoke(app, ["info", str(tmp_path / "run.h5")])
    assert result.exit_code == 0, result.output
    for words in (NOTES.operator, NOTES.sample, "after re-glueing the arm second try", "damping, long run, a, b",
                  f"in.csv (SHA-256 {digest})"):
        assert words in result.output, (words, result.output)
    # a recording without notes shows none of those lines
    runner.invoke(app, ["import", str(tmp_path / "in.csv"), str(tmp_path / "plain.h5")])
    result = runner.invoke(app, ["info", str(tmp_path / "plain.h5")])
    assert result.exit_code == 0 and "operator" not in result.output and "tags" not in result.output


def test_cli_import_refuses_an_empty_tag_and_writes_nothing(tmp_path):
    export_csv(random_recording(n=50, seed=9, counts=False), tmp_path / "in.csv")
    result = CliRunner().invoke(app, ["import", str(tmp_path / "in.csv"), str(tmp_path / "run.h5"), "--tag", ""])
    assert result.exit_code == 2 and "tags" in result.stderr
    assert files_in(tmp_path) == ["in.csv"]
