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

Every writer writes to a temporary file in the target's directory and renames
it when complete (``model.files``), and refuses to overwrite an existing file
unless ``force``.
Anything wrong with a file is a :class:`RigError` naming the file and the field.
"""
from __future__ import annotations

import csv
import dataclasses
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np

from model.errors import RigError
from model.files import atomic_path, publish, read_toml, refuse_existing

FORMAT = "pendulum-rig recording"
FORMAT_VERSION = "1.0"
SOURCES = ("hardware", "simulated", "replay", "import")
STATUSES = ("complete", "interrupted", "disconnected", "error")
CSV_COLUMNS = ("time_s", "theta_rad", "phi_rad", "voltage_V")
SERIES = CSV_COLUMNS  # the float64 series, in file order
COUNTS = ("theta_counts", "phi_counts")  # the optional int64 series
PARTIAL_SUFFIX = ".partial"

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
class RecordingMeta:
    """Everything about a recording except its samples.

    The text fields (voltage_profile as TOML or JSON, params as TOML, config,
    devices) are opaque here; "" means none. initial, encoder and stats are
    None when they do not apply (stats only exist for acquired runs).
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
        for name in ("voltage_profile", "params", "config", "devices", "software_version", "library_versions"):
            _require(isinstance(getattr(self, name), str), "must be text", name)
        for name, kind in (("initial", InitialConditions), ("encoder", EncoderResolution),
                           ("stats", AcquisitionStats)):
            value = getattr(self, name)
            _require(value is None or isinstance(value, kind), f"must be a {kind.__name__} or None", name)
        try:
            datetime.fromisoformat(self.created_utc)
        except (TypeError, ValueError):
            raise RigError(f"must be an ISO 8601 time, got {self.created_utc!r}", field="created_utc") from None
        _format_major(self.format_version)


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
               "software_version", "library_versions", "created_utc", "format_version")
_OPTIONAL_TEXT_ATTRS = ("library_versions",)  # added within format 1.0: absent from older files
_INITIAL_ATTRS = {"theta_rad": "initial_theta_rad", "phi_rad": "initial_phi_rad",
                  "theta_dot_rad_s": "initial_theta_dot_rad_s", "phi_dot_rad_s": "initial_phi_dot_rad_s"}
_ENCODER_ATTRS = {"theta_counts_per_rev": "theta_counts_per_rev", "phi_counts_per_rev": "phi_counts_per_rev"}


def _write_attrs(f: h5py.File, meta: RecordingMeta) -> None:
    f.attrs["format"] = FORMAT
    for name in _TEXT_ATTRS:
        f.attrs[name] = getattr(meta, name)
    f.attrs["sample_rate_hz"] = np.float64(meta.sample_rate_hz)
    for group, names, dtype in ((meta.initial, _INITIAL_ATTRS, np.float64),
                                (meta.encoder, _ENCODER_ATTRS, np.int64)):
        if group is not None:
            for name, attr in names.items():
                f.attrs[attr] = dtype(getattr(group, name))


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
    text.setdefault("library_versions", "")
    return RecordingMeta(
        sample_rate_hz=_attr(attrs, "sample_rate_hz", float),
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


def import_csv(csv_path, *, sample_rate_hz: float | None = None) -> Recording:
    """Read a CSV file with the columns time_s,theta_rad,phi_rad,voltage_V (s, rad, rad, V).

    The column order is free; other columns are refused. sample_rate_hz
    defaults to 1 / the median time step. Any bad value is a RigError naming
    the file, the line and the reason.
    """
    csv_path = Path(csv_path)
    if not csv_path.is_file():
        raise RigError("no such file", path=csv_path)
    try:
        return _read_csv(csv_path, sample_rate_hz)
    except UnicodeDecodeError as exc:
        raise RigError(f"not a text file in UTF-8 (byte {exc.start}); a CSV file with the columns "
                       f"{','.join(CSV_COLUMNS)} is expected", path=csv_path) from None


def _read_csv(csv_path: Path, sample_rate_hz: float | None) -> Recording:
    def refuse(line: int, reason: str, column: str | None = None):
        raise RigError(f"line {line}: {reason}", path=csv_path, field=column)

    columns = {name: [] for name in CSV_COLUMNS}
    with open(csv_path, newline="", encoding="utf-8-sig") as handle:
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
    n = len(columns["time_s"])
    if n < 2:
        refuse(reader.line_num, f"{n} samples; at least 2 are needed to know the sampling rate")
    if sample_rate_hz is None:
        sample_rate_hz = 1.0 / float(np.median(np.diff(columns["time_s"])))
    meta = RecordingMeta(source="import", sample_rate_hz=sample_rate_hz,
                         config=f'[import]\nfile = "{csv_path.name}"\n')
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
