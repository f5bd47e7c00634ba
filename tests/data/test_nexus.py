"""Units and the NeXus view of a recording: what HDF5 viewers (h5web, silx, nexusformat) read.

Checked with h5py by hand: the attributes NeXus defines, that /entry/data holds
hard links (the very datasets of the root, not copies), that they survive
incremental (SWMR) writing, a live reader, a kill and a rename, and that the
reader ignores the view and reads files written before it. One test opens the
files with silx, a real NeXus reader, when it is installed (the test extra).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from pipeline.data import recording
from pipeline.data.recording import (COUNTS, NEXUS_SIGNAL, SERIES, UNITS, AcquisitionStats, EncoderResolution,
                                     Recording, RecordingMeta, RecordingWriter, read_recording, write_recording)

ROOT = Path(__file__).resolve().parents[2]


def a_run(n: int, counts: bool = True, seed: int = 0) -> Recording:
    """n samples of a made-up run at 3124 Hz (s, rad, rad, V), with encoder counts if asked."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    extra = dict(theta_counts=k * 3, phi_counts=rng.integers(-1000, 1000, n)) if counts else {}
    meta = RecordingMeta(source="hardware", sample_rate_hz=3124.0,
                         encoder=EncoderResolution(2000, 2000) if counts else None,
                         stats=AcquisitionStats(frames=n) if counts else None)
    return Recording(k / 3124.0, k * 1e-3, np.sin(k * 1e-2) + rng.normal(0, 1e-3, n), -9.0 + 0.0 * k, meta=meta,
                     **extra)


def written_in_chunks(path: Path, rec: Recording, chunk: int = 1000) -> Path:
    """rec through RecordingWriter, chunk samples per append, a flush after each; returns the final path."""
    names = SERIES + (COUNTS if rec.theta_counts is not None else ())
    with RecordingWriter(path, rec.meta, counts=rec.theta_counts is not None) as writer:
        for start in range(0, len(rec), chunk):
            writer.append(*(getattr(rec, name)[start:start + chunk] for name in names))
            writer.flush(AcquisitionStats(frames=start))
        return writer.close("complete", AcquisitionStats(frames=len(rec)))


def address(obj) -> int:
    """The object header address of an HDF5 object: equal for two names of one object."""
    return h5py.h5o.get_info(obj.id).addr


def assert_view(f: h5py.File, names) -> None:
    """/entry/data is an NXdata of hard links to the root's datasets names, plotted as phi over time."""
    assert f.attrs["default"] == "entry"
    entry = f["entry"]
    assert entry.attrs["NX_class"] == "NXentry" and entry.attrs["default"] == "data"
    data = entry[entry.attrs["default"]]
    assert data.attrs["NX_class"] == "NXdata"
    assert data.attrs["signal"] == NEXUS_SIGNAL == "phi_rad"
    assert list(data.attrs["auxiliary_signals"]) == ["theta_rad", "voltage_V"]
    assert data.attrs["axes"] == "time_s" and data.attrs["time_s_indices"] == 0
    assert sorted(data) == sorted(names)
    for name in names:
        link = data.get(name, getlink=True)
        assert isinstance(link, h5py.HardLink), name
        assert data[name] == f[name], name  # h5py compares the objects, not the values
        assert address(data[name]) == address(f[name]), name
        assert h5py.h5o.get_info(f[name].id).rc == 2, name  # two names, one object
        assert data[name].attrs["units"] == UNITS[name], name
        assert data[name].attrs["target"] == f"/{name}", name  # NeXus: where the linked object lives


def test_every_dataset_has_its_unit(tmp_path):
    for path in (write_recording(tmp_path / "whole.h5", a_run(50)),
                 written_in_chunks(tmp_path / "chunks.h5", a_run(50), chunk=20)):
        with h5py.File(path, "r") as f:
            datasets = []
            f.visititems(lambda name, obj: datasets.append(obj) if isinstance(obj, h5py.Dataset) else None)
            assert len(datasets) == 8, path  # 6 series, n_samples, acquisition_stats: each once (hard links)
            for ds in datasets:
                assert ds.attrs["units"] == UNITS[ds.name.rsplit("/", 1)[-1]], (path, ds.name)
            assert f["time_s"].attrs["units"] == "s" and f["phi_rad"].attrs["units"] == "rad"
            assert f["voltage_V"].attrs["units"] == "V" and f["phi_counts"].attrs["units"] == "counts"


@pytest.mark.parametrize("counts", [True, False])
def test_write_recording_adds_the_nexus_view_of_hard_links(tmp_path, counts):
    rec = a_run(300, counts=counts)
    path = write_recording(tmp_path / "run.h5", rec)
    with h5py.File(path, "r") as f:
        assert_view(f, SERIES + (COUNTS if counts else ()))
        np.testing.assert_array_equal(f["entry/data/phi_rad"][()], rec.phi_rad)


def test_the_view_costs_no_copy_of_the_data(tmp_path, monkeypatch):
    rec = a_run(100_000)  # 800 kB per series: a copy of one would be plain in the file size
    with_view = write_recording(tmp_path / "with.h5", rec).stat().st_size
    monkeypatch.setattr(recording, "_write_view", lambda f: None)
    without = write_recording(tmp_path / "without.h5", rec).stat().st_size
    assert with_view - without < 0.02 * rec.phi_rad.nbytes, (with_view, without)
    data_bytes = sum(getattr(rec, name).nbytes for name in SERIES + COUNTS)
    assert with_view < data_bytes + 0.5 * rec.phi_rad.nbytes


def test_a_recording_written_in_chunks_has_the_view_over_all_its_samples(tmp_path):
    rec = a_run(20_000, seed=1)  # several 8192-sample HDF5 chunks, appended 3000 at a time
    path = written_in_chunks(tmp_path / "run.h5", rec, chunk=3000)
    with h5py.File(path, "r") as f:
        assert_view(f, SERIES + COUNTS)
        for name in SERIES + COUNTS:
            assert f["entry/data"][name].shape == (20_000,), name
            np.testing.assert_array_equal(f["entry/data"][name][()], getattr(rec, name))
    back = read_recording(path)
    assert len(back) == 20_000 and back.meta.status == "complete"


def test_a_live_file_shows_the_view_to_a_swmr_reader(tmp_path):
    rec = a_run(5000, seed=2)
    writer = RecordingWriter(tmp_path / "run.h5", rec.meta, counts=True)
    names = SERIES + COUNTS
    writer.append(*(getattr(rec, name)[:2000] for name in names))
    writer.flush()
    with h5py.File(writer.partial_path, "r", swmr=True) as f:
        assert_view(f, names)
        phi = f["entry/data/phi_rad"]
        assert phi.shape == (2000,)
        writer.append(*(getattr(rec, name)[2000:] for name in names))
        writer.flush()
        phi.refresh()  # the view's name follows the growing dataset: it is the same one
        assert phi.shape == (5000,)
        np.testing.assert_array_equal(phi[()], rec.phi_rad)
        assert len(read_recording(writer.partial_path)) == 5000
    writer.close("complete")


CHILD = textwrap.dedent(
    """
    import sys
    import numpy as np
    from pipeline.data.recording import EncoderResolution, RecordingMeta, RecordingWriter

    meta = RecordingMeta(source="hardware", sample_rate_hz=3124.0, encoder=EncoderResolution(2000, 2000))
    writer = RecordingWriter(sys.argv[1], meta, counts=True)
    k = np.arange(3000)
    writer.append(k / 3124.0, k * 1e-3, np.sin(k * 1e-2), -9.0 + 0.0 * k, k, -k)
    writer.flush()
    print(writer.n_flushed, flush=True)
    sys.stdin.read()  # until killed
    """
)


def test_a_killed_writer_leaves_the_view_in_its_partial_file(tmp_path):
    path = tmp_path / "run.h5"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert child.stdout.readline().strip() == "3000", "the writer did not flush"
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    partial = tmp_path / "run.h5.partial"
    with h5py.File(partial, "r", swmr=True) as f:
        assert_view(f, SERIES + COUNTS)
        assert f["entry/data/phi_rad"].shape == (3000,)
    assert len(read_recording(partial)) == 3000


def test_the_reader_ignores_the_view(tmp_path):
    """Changing /entry changes nothing read: the reader reads the root's datasets only."""
    rec = a_run(100, seed=3)
    path = write_recording(tmp_path / "run.h5", rec)
    with h5py.File(path, "r+") as f:
        del f["entry/data/phi_rad"]  # one name of the object gone; the root's stays
        f["entry/data/phi_rad"] = np.zeros(7)  # and something else under it
        f["entry"].attrs["NX_class"] = "NXcollection"
    back = read_recording(path)
    np.testing.assert_array_equal(back.phi_rad, rec.phi_rad)
    assert len(back) == 100


def test_a_file_written_before_the_view_still_reads(tmp_path):
    """Format 1.0 files: no /entry, no units, no root `default`."""
    rec = a_run(100, seed=4)
    path = write_recording(tmp_path / "run.h5", rec)
    with h5py.File(path, "r+") as f:
        del f["entry"]
        del f.attrs["default"]
        for name in f:
            del f[name].attrs["units"]
        f.attrs["format_version"] = "1.0"
    back = read_recording(path)
    for name in SERIES + COUNTS:
        np.testing.assert_array_equal(getattr(back, name), getattr(rec, name))
    assert back.meta.format_version == "1.0"


@pytest.mark.parametrize("counts", [True, False])
def test_silx_finds_the_plot(tmp_path, counts):
    """A real NeXus reader, the one of `silx view`: the default plot is phi over time, in rad over s."""
    nxdata = pytest.importorskip("silx.io.nxdata", reason="silx comes with the test extra")
    rec = a_run(4000, counts=counts, seed=5)
    for path in (write_recording(tmp_path / "whole.h5", rec),
                 written_in_chunks(tmp_path / "chunks.h5", rec, chunk=1500)):
        with h5py.File(path, "r") as f:
            plot = nxdata.get_default(f)
            assert plot is not None and plot.group.name == "/entry/data", path
            assert plot.is_curve and plot.signal_name == "phi_rad (rad)"
            assert plot.axes_names == ["time_s (s)"]
            assert plot.auxiliary_signals_names == ["theta_rad", "voltage_V"]
            np.testing.assert_array_equal(plot.signal[()], rec.phi_rad)
            np.testing.assert_array_equal(plot.axes[0][()], rec.time_s)
