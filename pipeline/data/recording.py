"""Recordings on disk: the one module that knows the HDF5 layout (docs/format.md).

Every run -- recorded on the rig, simulated, replayed or imported -- is a
:class:`Recording`: four time series (time in s, theta and phi in rad,
unwrapped, the commanded voltage in V), optional raw encoder counts, and a
:class:`RecordingMeta`.

- :func:`write_recording` / :func:`read_recording`: a whole recording at once.
- :class:`RecordingWriter`: incremental writing for acquisition; survives SIGKILL
  with everything up to the last :meth:`RecordingWriter.flush`.
- :func:`import_csv` / :func:`export_csv`: the columns ``time_s,theta_rad,phi_rad,voltage_V``.
- :meth:`Recording.to_pandas`: the samples as a DataFrame indexed by ``time_s``.

Every dataset carries its unit (attribute ``units``), and ``/entry/data`` is a
NeXus NXdata view of hard links to the series, so that HDF5 viewers (h5web,
silx) open a run on a plot of phi over time; the reader ignores it.

Every writer writes to a temporary file in the target's directory and renames
it when complete (``model.files``), and refuses to overwrite an existing file
unless ``force``.
Anything wrong with a file is a :class:`RigError` naming the file and the field.
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np

from model.errors import RigError
from model.files import atomic_path, publish, read_toml, refuse_existing

FORMAT = "pendulum-rig recording"
FORMAT_VERSION = "1.1"  # 1.1: units, the NeXus view, run notes, import source
SOURCES = ("hardware", "simulated", "replay", "import")
STATUSES = ("complete", "interrupted", "disconnected", "error")
CSV_COLUMNS = ("time_s", "theta_rad", "phi_rad", "voltage_V")
SERIES = CSV_COLUMNS  # the float64 series, in file order
COUNTS = ("theta_counts", "phi_counts")  # the optional int64 series
PARTIAL_SUFFIX = ".partial"
UNITS = {"time_s": "s", "theta_rad": "rad", "phi_rad": "rad", "voltage_V": "V", "theta_counts": "counts",
         "phi_counts": "counts", "n_samples": "samples", "acquisition_stats": "frames"}
"""The ``units`` attribute of every dataset a writer creates."""
NEXUS_ENTRY = "entry"  # the NXentry group; its NXdata is NEXUS_ENTRY/data
NEXUS_SIGNAL = "phi_rad"  # what a viewer plots first: the pendulum angle over time

# SWMR needs the v110 file format; the low bound keeps files readable by HDF5 >= 1.10.
_LIBVER = ("v110", "latest")
_CHUNK_SAMPLES = 8192  # 64 KiB of float64 per chunk, about 2.6 s at 3.124 kHz
_STATS_DTYPE = np.dtype(
    [("frames", "<i8"), ("crc_failures", "<i8"), ("lost_frames", "<i8"), ("gaps", "<i8")]
)


def software_version() -> str:
    """The installed version of pendulum-rig, or the source tree's version marked '+uninstalled'."""
    from importlib import metadata

    try:
        return metadata.version("pendulum-rig")
    except metadata.PackageNotFoundError:
        pass
    try:
        pyproject = Path(__file__).resolve().parents[2] / "pyproject.toml"
        return read_toml(pyproject)["project"]["version"] + "+uninstalled"
    except (RigError, KeyError, TypeError):
        return "unknown"


LIBRARIES = ("numpy", "scipy", "numba", "h5py")
"""The libraries whose versions can change the numbers in a recording or a result."""


def library_versions() -> str:
    """The installed versions of :data:`LIBRARIES`, e.g. ``"numpy 1.26.4, scipy 1.11.4, numba 0.59.1, h5py 3.10.0"``."""
    from importlib import metadata

    def version(name: str) -> str:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "not installed"

    return ", ".join(f"{name} {version(name)}" for name in LIBRARIES)


def utc_now() -> str:
    """The current time as ISO 8601 in UTC, to the second."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


# ----------------------------------------------------------------------------- metadata


@dataclass(frozen=True)
class InitialConditions:
    """The state at the first sample: angles in rad, angular velocities in rad/s."""

    theta_rad: float
    phi_rad: float
    theta_dot_rad_s: float
    phi_dot_rad_s: float

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            _require(_is_real(value) and math.isfinite(value), f"must be a finite number, got {value!r}",
                     f"initial.{f.name}")
            object.__setattr__(self, f.name, float(value))


@dataclass(frozen=True)
class EncoderResolution:
    """Counts per revolution of the crank (theta) and pendulum (phi) encoders."""

    theta_counts_per_rev: int
    phi_counts_per_rev: int

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            _require(_is_int(value) and value > 0, f"must be a positive integer, got {value!r}",
                     f"encoder.{f.name}")
            object.__setattr__(self, f.name, int(value))


@dataclass(frozen=True)
class AcquisitionStats:
    """What the acquisition saw on the wire, in frames.

    frames: frames received with a valid CRC; crc_failures: frames dropped for a
    bad CRC; lost_frames: frames missing from the sequence numbers; gaps: places
    in the sequence where at least one frame is missing.
    """

    frames: int = 0
    crc_failures: int = 0
    lost_frames: int = 0
    gaps: int = 0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            _require(_is_int(value) and value >= 0, f"must be a non-negative integer, got {value!r}",
                     f"stats.{f.name}")
            object.__setattr__(self, f.name, int(value))


@dataclass(frozen=True)
class RunNotes:
    """Who recorded a run, on what and why: free text given by the user, "" (or no tags) for none.

    operator: who ran it; sample: what was on the rig (a pendulum, a build);
    note: why, or anything worth knowing; tags: words to find the run by.
    """

    operator: str = ""
    sample: str = ""
    note: str = ""
    tags: tuple[str, ...] = ()

    def __post_init__(self):
        for name in ("operator", "sample", "note"):
            _require(isinstance(getattr(self, name), str), "must be text", name)
        tags = self.tags
        _require(isinstance(tags, (tuple, list)), f"must be a sequence of text, got {tags!r}", "tags")
        for tag in tags:
            _require(isinstance(tag, str) and tag.strip() != "", f"each tag must be non-empty text, got {tag!r}",
                     "tags")
        object.__setattr__(self, "tags", tuple(tags))


_SHA256_HEX = re.compile(r"[0-9a-f]{64}")


@dataclass(frozen=True)
class RecordingMeta:
    """Everything about a recording except its samples.

    The text fields (voltage_profile as TOML or JSON, params as TOML, config,
    devices) are opaque here; "" means none. initial, encoder and stats are
    None when they do not apply (stats only exist for acquired runs).
    operator, sample, note, tags: the run's notes (:class:`RunNotes`).
    import_source, import_sha256: the file name of an imported CSV file and the
    SHA-256 of its bytes (lower-case hex); "" for a run that was not imported.
    """

    source: str  # one of SOURCES
    sample_rate_hz: float  # nominal sampling rate, Hz
    status: str = "complete"  # one of STATUSES
    voltage_profile: str = ""
    initial: InitialConditions | None = None
    encoder: EncoderResolution | None = None
    params: str = ""
    config: str = ""
    devices: str = ""
    stats: AcquisitionStats | None = None
    operator: str = ""
    sample: str = ""
    note: str = ""
    tags: tuple[str, ...] = ()
    import_source: str = ""
    import_sha256: str = ""
    software_version: str = field(default_factory=software_version)
    library_versions: str = field(default_factory=library_versions)  # "" in files written before it was recorded
    created_utc: str = field(default_factory=utc_now)
    format_version: str = FORMAT_VERSION

    def __post_init__(self):
        _require(self.source in SOURCES, f"must be one of {', '.join(SOURCES)}; got {self.source!r}", "source")
        _require(self.status in STATUSES, f"must be one of {', '.join(STATUSES)}; got {self.status!r}", "status")
        rate = self.sample_rate_hz
        _require(_is_real(rate) and math.isfinite(rate) and rate > 0,
                 f"must be a positive number of Hz, got {rate!r}", "sample_rate_hz")
        object.__setattr__(self, "sample_rate_hz", float(rate))
        for name in ("voltage_profile", "params", "config", "devices", "software_version", "library_versions",
                     "import_source", "import_sha256"):
            _require(isinstance(getattr(self, name), str), "must be text", name)
        object.__setattr__(self, "tags", RunNotes(self.operator, self.sample, self.note, self.tags).tags)
        _require(self.import_sha256 == "" or _SHA256_HEX.fullmatch(self.import_sha256) is not None,
                 f"must be 64 lower-case hex digits or empty, got {self.import_sha256!r}", "import_sha256")
        for name, kind in (("initial", InitialConditions), ("encoder", EncoderResolution),
                           ("stats", AcquisitionStats)):
            value = getattr(self, name)
            _require(value is None or isinstance(value, kind), f"must be a {kind.__name__} or None", name)
        try:
            datetime.fromisoformat(self.created_utc)
        except (TypeError, ValueError):
            raise RigError(f"must be an ISO 8601 time, got {self.created_utc!r}", field="created_utc") from None
        _format_major(self.format_version)

    @property
    def notes(self) -> RunNotes:
        """Who, what and why, as given when the run was made."""
        return RunNotes(self.operator, self.sample, self.note, self.tags)

    def with_notes(self, notes: RunNotes) -> RecordingMeta:
        """The same metadata with the run's notes replaced by notes."""
        _require(isinstance(notes, RunNotes), "must be a RunNotes", "notes")
        return dataclasses.replace(self, **{f.name: getattr(notes, f.name) for f in dataclasses.fields(notes)})


# ----------------------------------------------------------------------------- the recording


@dataclass(eq=False)
class Recording:
    """A run: samples (s, rad, rad, V; optional int64 encoder counts) and metadata.

    theta_rad and phi_rad are unwrapped; phi = 0 is the pendulum hanging down.
    Construction validates: 1-D series of one length, finite values, time
    strictly increasing, counts only together with an encoder resolution.
    """

    time_s: np.ndarray
    theta_rad: np.ndarray
    phi_rad: np.ndarray
    voltage_V: np.ndarray
    meta: RecordingMeta
    theta_counts: np.ndarray | None = None
    phi_counts: np.ndarray | None = None

    def __post_init__(self):
        _require(isinstance(self.meta, RecordingMeta), "must be a RecordingMeta", "meta")
        for name in SERIES:
            setattr(self, name, _float_series(getattr(self, name), name))
        n = len(self.time_s)
        for name in SERIES[1:]:
            _require(len(getattr(self, name)) == n,
                     f"has {len(getattr(self, name))} samples, time_s has {n}", name)
        for name in SERIES:
            values = getattr(self, name)
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                raise RigError(f"{_describe_nonfinite(values[bad[0]])} at sample {bad[0]}", field=name)
        back = np.flatnonzero(~(np.diff(self.time_s) > 0))
        if back.size:
            i = back[0] + 1
            raise RigError(f"time does not increase at sample {i}: {float(self.time_s[i])!r} s after "
                           f"{float(self.time_s[i - 1])!r} s", field="time_s")
        given = [name for name in COUNTS if getattr(self, name) is not None]
        if given:
            missing = [name for name in COUNTS if name not in given]
            if missing:
                raise RigError(f"{given[0]} given without {missing[0]}", field=given[0])
            _require(self.meta.encoder is not None, "encoder counts need meta.encoder (counts per revolution)",
                     "encoder")
            for name in COUNTS:
                values = _int_series(getattr(self, name), name)
                _require(len(values) == n, f"has {len(values)} samples, time_s has {n}", name)
                setattr(self, name, values)

    def __len__(self) -> int:
        return len(self.time_s)

    def to_pandas(self):
        """The samples as a pandas DataFrame indexed by ``time_s`` (s).

        Columns, the unit in each name: ``theta_rad``, ``phi_rad``, ``voltage_V``,
        and ``theta_counts``, ``phi_counts`` (int64) if the recording has counts.
        The metadata stay on the Recording.
        """
        import pandas as pd

        names = SERIES[1:] + (COUNTS if self.theta_counts is not None else ())
        return pd.DataFrame({name: getattr(self, name) for name in names},
                            index=pd.Index(self.time_s, name="time_s"))


def _float_series(values, name: str) -> np.ndarray:
    try:
        array = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise RigError("must be an array of numbers", field=name) from None
    _require(array.ndim == 1, f"must be one-dimensional, has shape {array.shape}", name)
    return array


def _int_series(values, name: str) -> np.ndarray:
    array = np.asarray(values)
    _require(array.ndim == 1, f"must be one-dimensional, has shape {array.shape}", name)
    _require(array.dtype.kind in "iu" or array.size == 0, f"must be integer counts, has dtype {array.dtype}", name)
    return array.astype(np.int64)


def _describe_nonfinite(value: float) -> str:
    return "NaN" if math.isnan(value) else f"infinite value ({value})"


def _require(ok: bool, reason: str, field: str | None = None) -> None:
    """Raise RigError(reason, field=field) unless ok."""
    if not ok:
        raise RigError(reason, field=field)


def _is_real(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _format_major(version) -> int:
    """The major number of a format version 'MAJOR.MINOR'; refuse majors this code does not read."""
    try:
        major, minor = (int(part) for part in str(version).split("."))
    except ValueError:
        raise RigError(f"must be 'MAJOR.MINOR', got {version!r}", field="format_version") from None
    supported = int(FORMAT_VERSION.split(".")[0])
    _require(major == supported, f"format version {version} cannot be read by this software, which reads "
                                 f"{supported}.x; use a pendulum-rig that matches the file", "format_version")
    return major


def _with_path(exc: RigError, path) -> RigError:
    """The same error, naming the file."""
    return RigError(exc.reason, path=path, field=exc.field)


# ----------------------------------------------------------------------------- HDF5 layout
# Root attributes hold the metadata, root datasets the series; see docs/format.md.

_TEXT_ATTRS = ("source", "status", "voltage_profile", "params", "config", "devices",
               "software_version", "library_versions", "created_utc", "format_version",
               "operator", "sample", "note", "import_source", "import_sha256")
# absent from older files, read as "": library_versions (added within 1.0), the rest (added in 1.1)
_OPTIONAL_TEXT_ATTRS = ("library_versions", "operator", "sample", "note", "import_source", "import_sha256")
_INITIAL_ATTRS = {"theta_rad": "initial_theta_rad", "phi_rad": "initial_phi_rad",
                  "theta_dot_rad_s": "initial_theta_dot_rad_s", "phi_dot_rad_s": "initial_phi_dot_rad_s"}
_ENCODER_ATTRS = {"theta_counts_per_rev": "theta_counts_per_rev", "phi_counts_per_rev": "phi_counts_per_rev"}


def _write_attrs(f: h5py.File, meta: RecordingMeta) -> None:
    f.attrs["format"] = FORMAT
    for name in _TEXT_ATTRS:
        f.attrs[name] = getattr(meta, name)
    f.attrs["sample_rate_hz"] = np.float64(meta.sample_rate_hz)
    # an array of strings, so that a tag may hold any character (a comma too); may be empty
    f.attrs["tags"] = np.array(meta.tags, dtype=h5py.string_dtype())
    for group, names, dtype in ((meta.initial, _INITIAL_ATTRS, np.float64),
                                (meta.encoder, _ENCODER_ATTRS, np.int64)):
        if group is not None:
            for name, attr in names.items():
                f.attrs[attr] = dtype(getattr(group, name))


def _write_view(f: h5py.File) -> None:
    """The units of every dataset, and the NeXus view: /entry (NXentry) with /entry/data (NXdata).

    The NXdata holds hard links to the root's series, no copies: the same
    datasets under a second name, so they grow with them while a run is
    appended. Called after the datasets exist and, for a live file, before SWMR
    mode (which forbids creating groups, links and attributes).
    """
    for name, obj in f.items():
        obj.attrs["units"] = UNITS[name]  # a KeyError here: a new dataset needs its unit in UNITS
    entry = f.create_group(NEXUS_ENTRY)
    entry.attrs["NX_class"] = "NXentry"
    entry.attrs["default"] = "data"
    data = entry.create_group("data")
    data.attrs["NX_class"] = "NXdata"
    for name in SERIES + COUNTS:
        if name in f:
            data[name] = f[name]  # assigning an object makes a hard link
            f[name].attrs["target"] = f"/{name}"  # NeXus: a linked dataset names its original's path
    data.attrs["signal"] = NEXUS_SIGNAL
    # the other series in rad and V; the raw counts are linked but not plotted, their
    # scale (thousands per revolution) would flatten the angles beside them
    data.attrs["auxiliary_signals"] = np.array([name for name in SERIES[1:] if name != NEXUS_SIGNAL],
                                               dtype=h5py.string_dtype())
    data.attrs["axes"] = "time_s"
    data.attrs["time_s_indices"] = np.int64(0)
    f.attrs["default"] = NEXUS_ENTRY


def _stats_record(stats: AcquisitionStats) -> np.ndarray:
    return np.array(tuple(dataclasses.astuple(stats)), dtype=_STATS_DTYPE)


def _read_meta(f: h5py.File) -> RecordingMeta:
    attrs = f.attrs
    tag = attrs.get("format")
    _require(isinstance(tag, str) and tag == FORMAT,
             f"not a pendulum-rig recording (root attribute 'format' is {tag!r}, expected {FORMAT!r})", "format")
    _format_major(_attr(attrs, "format_version", str))
    text = {name: _attr(attrs, name, str) for name in _TEXT_ATTRS
            if name in attrs or name not in _OPTIONAL_TEXT_ATTRS}
    for name in _OPTIONAL_TEXT_ATTRS:
        text.setdefault(name, "")
    return RecordingMeta(
        sample_rate_hz=_attr(attrs, "sample_rate_hz", float),
        tags=_read_tags(attrs),
        initial=_attr_group(attrs, _INITIAL_ATTRS, float, InitialConditions),
        encoder=_attr_group(attrs, _ENCODER_ATTRS, int, EncoderResolution),
        stats=_read_stats(f),
        **text,
    )


def _attr(attrs, name: str, kind: type):
    _require(name in attrs, "attribute missing", name)
    value = attrs[name]
    if kind is str:
        _require(isinstance(value, str), f"must be text, found {type(value).__name__}", name)
        return value
    ok = _is_int(value) if kind is int else _is_real(value)
    _require(ok, f"must be a {'integer' if kind is int else 'number'}, found {value!r}", name)
    return kind(value)


def _read_tags(attrs) -> tuple[str, ...]:
    """The tags: a 1-D array of text, absent (no tags) from files before format 1.1."""
    if "tags" not in attrs:
        return ()
    value = attrs["tags"]
    ok = isinstance(value, np.ndarray) and value.ndim == 1 and all(isinstance(tag, str) for tag in value)
    _require(ok, f"must be a one-dimensional array of text, found {value!r}", "tags")
    return tuple(value)


def _attr_group(attrs, names: dict, kind: type, cls):
    """A metadata group stored as several root attributes: all of them or none."""
    present = [attr for attr in names.values() if attr in attrs]
    if not present:
        return None
    missing = [attr for attr in names.values() if attr not in attrs]
    _require(not missing, f"attribute missing (the other {cls.__name__} attributes are present)",
             missing[0] if missing else None)
    return cls(**{name: _attr(attrs, attr, kind) for name, attr in names.items()})


def _read_stats(f: h5py.File) -> AcquisitionStats | None:
    if "acquisition_stats" not in f:
        return None
    ds = f["acquisition_stats"]
    _require(ds.dtype == _STATS_DTYPE and ds.shape == (),
             f"must be a scalar with fields {', '.join(_STATS_DTYPE.names)}", "acquisition_stats")
    record = ds[()]
    return AcquisitionStats(**{name: int(record[name]) for name in _STATS_DTYPE.names})


def _read_series(f: h5py.File, name: str, n: int, kind: str, truncate: bool) -> np.ndarray:
    _require(name in f and isinstance(f[name], h5py.Dataset), "dataset missing", name)
    ds = f[name]
    _require(ds.ndim == 1, f"must be one-dimensional, has shape {ds.shape}", name)
    _require(ds.dtype.kind in kind, f"has dtype {ds.dtype}, expected {'float64' if kind == 'f' else 'int64'}",
             name)
    # An interrupted file may hold samples beyond n_samples from a flush that did
    # not finish; only the first n_samples are known to be whole.
    ok = len(ds) >= n if truncate else len(ds) == n
    _require(ok, f"has {len(ds)} samples, n_samples says {n}", name)
    return ds[:n]


_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_RECOVER_HINT = "if it was being recorded, `rig recover RUN.raw` rebuilds it from the raw log"


def _check_whole(path: Path) -> None:
    """RigError at once for a file that is empty, not HDF5, or shorter than its superblock says.

    Reading with SWMR skips HDF5's own end-of-file check and retries, for
    minutes, where a truncated file ends; this check comes first. It reads the
    end-of-file address of a version 2/3 superblock (the layout this module
    writes), at the start of the file.
    """
    size = path.stat().st_size
    if size == 0:
        raise RigError("cannot open as HDF5: empty file (0 bytes), not a recording", path=path)
    with open(path, "rb") as handle:
        head = handle.read(48)
    if not head.startswith(_HDF5_SIGNATURE):
        raise RigError("cannot open as HDF5: not an HDF5 file (no HDF5 signature at its start); a recording is "
                       "HDF5, see docs/format.md",
                       path=path)
    version, offset_size = head[8], head[9]
    if version in (2, 3) and offset_size == 8 and len(head) >= 36:
        base, _extension, end = (int.from_bytes(head[12 + 8 * k:20 + 8 * k], "little") for k in range(3))
        if base + end > size:
            raise RigError(f"cannot open as HDF5: truncated, {size} bytes of the {base + end} its header records "
                           f"(a copy cut short or a full disk); {_RECOVER_HINT}", path=path)


def _open_error(exc: OSError, path: Path) -> RigError:
    """The reason HDF5 gives, in a user's words."""
    text = str(exc)
    if "truncated file" in text:
        return RigError(f"cannot open as HDF5: truncated (HDF5: {text.split('(', 1)[-1].rstrip(')')}); a copy cut short or a full "
                        f"disk; {_RECOVER_HINT}", path=path)
    if "already open for write" in text or "consistency flags" in text:
        return RigError("cannot open as HDF5: not closed, its writer died or is still writing (a .partial file under another name); "
                        f"{_RECOVER_HINT}, or read the writer's RUN.h5.partial", path=path)
    if "signature" in text:
        return RigError("cannot open as HDF5: not an HDF5 file; a recording is HDF5, see docs/format.md", path=path)
    return RigError(f"cannot open as HDF5: {text}", path=path)


def read_recording(path, *, live: bool | None = None) -> Recording:
    """Read and validate a recording (also a live or killed writer's ``.partial`` file).

    live: follow a file a writer has open (HDF5 SWMR reading); by default only
    for ``.partial`` files, the ones RecordingWriter writes. Other files are
    read with HDF5's checks, so a truncated, empty or foreign file fails at once.
    Raises RigError naming the file and the field for anything missing or wrong.
    """
    path = Path(path)
    if not path.is_file():
        raise RigError("is a directory, not a recording" if path.is_dir() else "no such file", path=path)
    live = path.name.endswith(PARTIAL_SUFFIX) if live is None else live
    try:
        _check_whole(path)
        f = h5py.File(path, "r", swmr=live)
    except OSError as exc:
        raise _open_error(exc, path) from None
    try:
        with f:
            meta = _read_meta(f)
            count = f.get("n_samples")
            _require(isinstance(count, h5py.Dataset) and count.shape == () and count.dtype.kind == "i",
                     "dataset missing or not a scalar integer", "n_samples")
            n = int(count[()])
            _require(n >= 0, f"must not be negative, is {n}", "n_samples")
            truncate = meta.status == "interrupted"
            series = {name: _read_series(f, name, n, "f", truncate) for name in SERIES}
            counts = {name: _read_series(f, name, n, "iu", truncate) for name in COUNTS if name in f}
            return Recording(meta=meta, **series, **counts)
    except RigError as exc:
        raise _with_path(exc, path) from None
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        # h5py's errors for bytes damaged inside the file (object headers, B-trees, chunks)
        raise RigError(f"damaged: HDF5 cannot read it ({exc}); {_RECOVER_HINT}", path=path) from None


def write_recording(path, rec: Recording, *, force: bool = False) -> Path:
    """Write a whole recording to path (via a temporary file and a rename); returns path.

    Refuses an existing file unless force. The metadata are written as given.
    """
    with atomic_path(path, force, mkdir=False) as tmp, h5py.File(tmp, "w", libver=_LIBVER) as f:
        _write_attrs(f, rec.meta)
        for name in SERIES:
            f.create_dataset(name, data=getattr(rec, name), dtype=np.float64)
        if rec.theta_counts is not None:
            for name in COUNTS:
                f.create_dataset(name, data=getattr(rec, name), dtype=np.int64)
        f.create_dataset("n_samples", data=np.int64(len(rec)))
        if rec.meta.stats is not None:
            f.create_dataset("acquisition_stats", data=_stats_record(rec.meta.stats))
        _write_view(f)
    return Path(path)


# ----------------------------------------------------------------------------- incremental writing


class RecordingWriter:
    """Write a recording while it is acquired; a SIGKILL loses nothing older than the last flush.

    The samples go to ``<path>.partial`` (status "interrupted" until closed);
    :meth:`close` sets the final status and renames it to ``path``. The file is
    HDF5 in SWMR mode: the library orders its writes so that the file on disk is
    always consistent, and ``n_samples`` is advanced only after the samples it
    counts are written, so a reader takes exactly the flushed samples.

    Usage::

        with RecordingWriter("run.h5", meta, counts=True) as w:
            w.append(t, theta, phi, u, theta_counts, phi_counts)
            w.flush(stats)                     # at least every 0.5 s
            w.close("complete", stats)
    """

    def __init__(self, path, meta: RecordingMeta, *, counts: bool = False, force: bool = False):
        """Open ``path + '.partial'``; refuse if path or the partial file exists, unless force.

        meta's status and stats are replaced by the writer's. counts: whether
        encoder counts are recorded (then meta.encoder is required).
        """
        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        # Not atomic_path: the samples must be on disk under a name that recovery
        # knows (<path>.partial, docs/format.md) while the run goes on.
        refuse_existing(self.path, force)
        refuse_existing(self.partial_path, force, "a partial recording of an earlier run (recover or remove it) ")
        if not self.path.parent.is_dir():
            raise RigError("directory does not exist", path=self.path.parent)
        if counts and meta.encoder is None:
            raise RigError("encoder counts need meta.encoder (counts per revolution)", path=self.path,
                           field="encoder")
        self.force = force
        self.counts = counts
        self.meta = dataclasses.replace(meta, status="interrupted", stats=AcquisitionStats())
        self._names = SERIES + (COUNTS if counts else ())
        self._pending: list[dict[str, np.ndarray]] = []
        self._n_flushed = 0
        self._last_time = -math.inf
        self._closed = False

        try:
            self._file = h5py.File(self.partial_path, "w", libver=_LIBVER)
        except OSError as exc:
            raise RigError(f"cannot create: {exc}", path=self.partial_path) from None
        _write_attrs(self._file, self.meta)
        for name in self._names:
            self._file.create_dataset(name, shape=(0,), maxshape=(None,), chunks=(_CHUNK_SAMPLES,),
                                      dtype=np.int64 if name in COUNTS else np.float64)
        self._file.create_dataset("n_samples", data=np.int64(0))
        self._file.create_dataset("acquisition_stats", data=_stats_record(self.meta.stats))
        _write_view(self._file)  # now: a killed run's partial file has its units and view too
        # SWMR forbids creating objects and attributes from here on; it flushes the file.
        self._file.swmr_mode = True

    def append(self, time_s, theta_rad, phi_rad, voltage_V, theta_counts=None, phi_counts=None) -> None:
        """Queue a chunk of samples (s, rad, rad, V; int counts if the writer records them).

        A chunk that is malformed or goes back in time is refused whole (RigError).
        """
        if self._closed:
            raise RigError("the recording is closed", path=self.path)
        if (theta_counts is not None or phi_counts is not None) != self.counts:
            raise RigError("encoder counts must be given exactly when the writer records them (counts=)",
                           path=self.partial_path, field="theta_counts")
        try:
            chunk = Recording(time_s, theta_rad, phi_rad, voltage_V, meta=self.meta,
                              theta_counts=theta_counts, phi_counts=phi_counts)
        except RigError as exc:
            raise _with_path(exc, self.partial_path) from None
        if len(chunk) == 0:
            return
        if not chunk.time_s[0] > self._last_time:
            raise RigError(f"time does not increase between chunks: {float(chunk.time_s[0])!r} s after "
                           f"{self._last_time!r} s", path=self.partial_path, field="time_s")
        self._last_time = float(chunk.time_s[-1])
        self._pending.append({name: getattr(chunk, name) for name in self._names})

    def flush(self, stats: AcquisitionStats | None = None) -> None:
        """Write the queued samples (and stats, if given) to disk; after this a SIGKILL keeps them."""
        if self._closed:
            raise RigError("the recording is closed", path=self.path)
        f = self._file
        if self._pending:
            n_new = sum(len(chunk["time_s"]) for chunk in self._pending)
            end = self._n_flushed + n_new
            for name in self._names:
                ds = f[name]
                ds.resize((end,))
                ds[self._n_flushed:end] = np.concatenate([chunk[name] for chunk in self._pending])
            # First the samples, then the count that admits them: a kill between
            # the two flushes leaves extra samples beyond n_samples, never too few.
            f.flush()
            f["n_samples"][()] = end
            self._n_flushed = end
            self._pending.clear()
        if stats is not None:
            f["acquisition_stats"][()] = _stats_record(stats)
        f.flush()

    @property
    def n_flushed(self) -> int:
        """The number of samples on disk."""
        return self._n_flushed

    def close(self, status: str, stats: AcquisitionStats | None = None, *, voltage_profile: str | None = None) -> Path:
        """Flush, set the final status (one of STATUSES), rename to path; returns path.

        voltage_profile: if given, replaces the metadata's profile text (acquisition
        knows the profile as applied only at the end; SWMR forbids changing it before).
        If path appeared meanwhile and force is off, RigError; the data stay in the partial file.
        """
        if voltage_profile is not None and not isinstance(voltage_profile, str):
            raise RigError("must be text", path=self.path, field="voltage_profile")
        if status not in STATUSES:
            raise RigError(f"must be one of {', '.join(STATUSES)}; got {status!r}", path=self.path,
                           field="status")
        if self._closed:
            raise RigError("the recording is closed", path=self.path)
        self.flush(stats)
        self._file.close()
        self._closed = True
        # Attributes cannot change in SWMR mode, so the status is set after reopening normally.
        with h5py.File(self.partial_path, "r+", libver=_LIBVER) as f:
            f.attrs["status"] = status
            if voltage_profile is not None:
                f.attrs["voltage_profile"] = voltage_profile
        try:
            publish(self.partial_path, self.path, self.force)
        except RigError as exc:
            raise RigError(f"{exc.reason}; the recording is kept in {self.partial_path}", path=self.path) from None
        return self.path

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if not self._closed:
            status = "interrupted" if exc_type is KeyboardInterrupt else "error" if exc_type else "complete"
            self.close(status)
        return False


# ----------------------------------------------------------------------------- CSV


def import_csv(csv_path, *, sample_rate_hz: float | None = None, run_notes: RunNotes | None = None) -> Recording:
    """Read a CSV file with the columns time_s,theta_rad,phi_rad,voltage_V (s, rad, rad, V).

    The column order is free; other columns are refused. sample_rate_hz
    defaults to 1 / the median time step; run_notes go into the metadata, and so
    do the file's name and the SHA-256 of its bytes (import_source,
    import_sha256). Any bad value is a RigError naming the file, the line and
    the reason.
    """
    csv_path = Path(csv_path)
    if not csv_path.is_file():
        raise RigError("no such file", path=csv_path)
    _require(run_notes is None or isinstance(run_notes, RunNotes), "must be a RunNotes", "run_notes")
    try:
        return _read_csv(csv_path, sample_rate_hz, run_notes or RunNotes())
    except UnicodeDecodeError as exc:
        raise RigError(f"not a text file in UTF-8 (byte {exc.start}); a CSV file with the columns "
                       f"{','.join(CSV_COLUMNS)} is expected", path=csv_path) from None


class _HashingReader(io.RawIOBase):
    """A binary file read through a hash, so that the digest is of exactly the bytes parsed."""

    def __init__(self, raw, digest):
        self._raw, self._digest = raw, digest

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        n = self._raw.readinto(buffer)
        self._digest.update(memoryview(buffer)[:n])
        return n


def _read_csv(csv_path: Path, sample_rate_hz: float | None, run_notes: RunNotes) -> Recording:
    def refuse(line: int, reason: str, column: str | None = None):
        raise RigError(f"line {line}: {reason}", path=csv_path, field=column)

    columns = {name: [] for name in CSV_COLUMNS}
    digest = hashlib.sha256()
    # one pass over the bytes for both the digest and the values: reading the file twice
    # could hash one version of it and import another
    with open(csv_path, "rb") as raw, io.TextIOWrapper(io.BufferedReader(_HashingReader(raw, digest)),
                                                       encoding="utf-8-sig", newline="") as handle:
        reader = csv.reader(handle)
        header = [name.strip() for name in next(reader, [])]
        if not header:
            refuse(1, f"no header; expected the columns {','.join(CSV_COLUMNS)}")
        missing = [name for name in CSV_COLUMNS if name not in header]
        if missing:
            refuse(1, f"column {', '.join(missing)} missing; expected the columns {','.join(CSV_COLUMNS)}")
        unknown = [name for name in header if name not in CSV_COLUMNS]
        if unknown or len(header) != len(CSV_COLUMNS):
            extra = ", ".join(map(repr, unknown)) or "a column twice"
            refuse(1, f"unexpected column {extra}; expected exactly {','.join(CSV_COLUMNS)}")
        where = [(name, header.index(name)) for name in CSV_COLUMNS]
        previous_time = -math.inf
        for row in reader:
            line = reader.line_num
            if not row:  # blank line
                continue
            if len(row) != len(header):
                refuse(line, f"{len(row)} values, the header has {len(header)}")
            for name, index in where:
                text = row[index].strip()
                try:
                    value = float(text)
                except ValueError:
                    refuse(line, f"not a number: {text!r}", name)
                if not math.isfinite(value):
                    refuse(line, _describe_nonfinite(value), name)
                columns[name].append(value)
            time = columns["time_s"][-1]
            if not time > previous_time:
                refuse(line, f"time does not increase: {time!r} s after {previous_time!r} s", "time_s")
            previous_time = time
        handle.buffer.read()  # the csv reader stopped at the end, but the digest must cover every byte
    n = len(columns["time_s"])
    if n < 2:
        refuse(reader.line_num, f"{n} samples; at least 2 are needed to know the sampling rate")
    if sample_rate_hz is None:
        sample_rate_hz = 1.0 / float(np.median(np.diff(columns["time_s"])))
    meta = RecordingMeta(source="import", sample_rate_hz=sample_rate_hz,
                         config=f'[import]\nfile = {json.dumps(csv_path.name)}\n', import_source=csv_path.name,
                         import_sha256=digest.hexdigest()).with_notes(run_notes)
    try:
        return Recording(meta=meta, **columns)
    except RigError as exc:
        raise _with_path(exc, csv_path) from None


def export_csv(rec: Recording, csv_path, *, force: bool = False) -> Path:
    """Write the four series as CSV (time_s,theta_rad,phi_rad,voltage_V); returns csv_path.

    Values are written to full precision, so import_csv reads back the same
    numbers. Metadata and encoder counts stay in the HDF5 file.
    """
    with atomic_path(csv_path, force, mkdir=False) as tmp, open(tmp, "w", newline="", encoding="utf-8") as handle:
        handle.write(",".join(CSV_COLUMNS) + "\n")
        # repr of a Python float is the shortest text that reads back to the same float.
        series = [getattr(rec, name).tolist() for name in CSV_COLUMNS]
        handle.writelines(f"{t!r},{a!r},{b!r},{u!r}\n" for t, a, b, u in zip(*series))
    return Path(csv_path)
