"""Files: the one place for atomic writes, refusing to overwrite, and reading TOML into checked tables.

Every layer writes its outputs through :func:`atomic_path` (or
:func:`write_text` / :func:`write_bytes`), so a reader never sees a half
file and an existing file is never replaced without ``force`` (``--force`` on
the command line); a writer that must name its own temporary file (the live
recording's ``.partial``) checks with :func:`refuse_existing` and ends with
:func:`publish`. Every TOML input (parameter sets, profiles, the fit and rig
configurations) is read by :func:`read_toml` and checked through
:class:`Table`, so a bad value is reported the same way everywhere: the file,
the dotted key, what is wrong.

It lives in ``model`` because ``model`` is the bottom of the house: every
package may import it, and it imports nothing of ours but the error type.
"""
from __future__ import annotations

import math
import os
import secrets
import tomllib
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from model.errors import RigError

__all__ = ["refuse_existing", "atomic_path", "publish", "write_text", "write_bytes", "read_toml", "parse_toml",
           "Table", "REQUIRED", "POSITIVE", "FINITE", "NON_NEGATIVE", "EXISTS"]

EXISTS = "exists; pass --force to overwrite"


def refuse_existing(path, force: bool = False, what: str = "", *, need_dir: bool = False) -> Path:
    """Check that ``path`` may be written: RigError if it is a directory, or exists and not ``force``.

    ``what`` (e.g. ``"a raw log of an earlier run "``) is put before the reason.
    ``need_dir``: also refuse if its directory does not exist (a check before a
    long computation whose writer will not create it).
    """
    path = Path(path)
    if path.is_dir():
        raise RigError(f"{what}is a directory; give a file name", path=path)
    if path.exists() and not force:
        raise RigError(f"{what}{EXISTS}", path=path)
    if need_dir and not path.parent.is_dir():
        raise RigError("directory does not exist", path=path.parent)
    return path


def publish(src, path, force: bool = False) -> Path:
    """Move the finished file ``src`` to ``path`` in the same directory, atomically; returns ``path``.

    Never over an existing file unless ``force`` (RigError, ``src`` stays). For a
    writer that must own the name of its temporary file (the live recording's
    ``.partial``); everything else uses :func:`atomic_path`.
    """
    src, path = Path(src), Path(path)
    if force:
        os.replace(src, path)
        return path
    try:
        os.link(src, path)  # fails if path appeared meanwhile: no window between check and rename
    except FileExistsError:
        raise RigError(EXISTS, path=path) from None
    except OSError:  # file systems without hard links
        refuse_existing(path, force)
        os.rename(src, path)
        return path
    os.unlink(src)
    return path


def _new_temp_beside(path: Path) -> Path:
    """A new empty file ``.<name>.<random>.tmp`` beside ``path``, so renaming it over ``path`` is atomic.

    Created with mode 0o666 less the umask, like any new file (mkstemp's 0o600
    would make every published output private to its writer).
    """
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        except OSError as exc:
            raise RigError(f"cannot write here: {exc.strerror or exc}", path=path) from None
        return tmp
    raise RigError("cannot find a free temporary name beside it", path=path)


@contextmanager
def atomic_path(path, force: bool = False, *, mkdir: bool = True) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; on success it becomes ``path``, on failure it is removed.

    Refuses before anything is written if ``path`` exists (unless ``force``) or
    is a directory. ``mkdir``: create missing parent directories, else refuse
    with "directory does not exist".
    """
    path = refuse_existing(path, force, need_dir=not mkdir)
    if not path.parent.is_dir():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RigError(f"cannot create the directory: {exc.strerror or exc}", path=path.parent) from None
    tmp = _new_temp_beside(path)
    try:
        yield tmp
        publish(tmp, path, force)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path, text: str, force: bool = False, *, mkdir: bool = True) -> Path:
    """Write text (UTF-8) atomically; refuses an existing file unless ``force`` (``mkdir``: see atomic_path)."""
    with atomic_path(path, force, mkdir=mkdir) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_bytes(path, data: bytes, force: bool = False, *, mkdir: bool = True) -> Path:
    """Write bytes atomically; refuses an existing file unless ``force`` (``mkdir``: see atomic_path)."""
    with atomic_path(path, force, mkdir=mkdir) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def parse_toml(text: str, source=None) -> dict:
    """Parse TOML text; RigError naming ``source`` if it is not valid TOML."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigError(f"not valid TOML: {exc}", path=source) from None


def read_text(path, what: str = "file", kind: str = "text") -> str:
    """Read a UTF-8 text file; RigError if it is missing, a directory, unreadable or not UTF-8.

    ``what`` names the file in "no such ..." (``"parameter file"``); ``kind``
    the format expected, in the messages (``"TOML"``, ``"JSON"``).
    """
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise RigError(f"no such {what}", path=path) from None
    except IsADirectoryError:
        raise RigError(f"is a directory, not a {kind} file", path=path) from None
    except OSError as exc:
        raise RigError(f"cannot read: {exc.strerror or exc}", path=path) from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RigError(f"not a text file in UTF-8 (byte {exc.start}); is it {kind}?", path=path) from None


def read_toml(path, what: str = "file") -> dict:
    """Read a TOML file; RigError if it is missing, not a file, not UTF-8 or not valid TOML.

    ``what`` names the file in "no such ..." (``"parameter file"``, ``"fit config"``).
    """
    return parse_toml(read_text(path, what, "TOML"), path)


def read_json(path, what: str = "file") -> Any:
    """Read a JSON file; RigError if it is missing, not a file, not UTF-8 or not valid JSON."""
    import json

    try:
        return json.loads(read_text(path, what, "JSON"))
    except json.JSONDecodeError as exc:
        raise RigError(f"not valid JSON: {exc}", path=path) from None


Check = tuple[Callable[[Any], bool], str]
POSITIVE: Check = (lambda v: v > 0 and math.isfinite(v), "must be > 0")
NON_NEGATIVE: Check = (lambda v: v >= 0 and math.isfinite(v), "must be >= 0")
FINITE: Check = (math.isfinite, "must be finite")
REQUIRED = object()
"""The default of :meth:`Table.get` for a key that must be there."""
_KIND_NAMES = {int: "an integer", float: "a number", str: "a string", bool: "true or false", list: "a list",
               dict: "a table"}


class Table:
    """One TOML table and its dotted name, handing out checked values.

    Every error names the file and the dotted key (``supply.u_min_V``)::

        root = Table(read_toml(path), path=path)
        s = root.table("supply", ("port", "u_min_V"))
        u_min = s.get("u_min_V", float, check=FINITE)
    """

    def __init__(self, data: dict, name: str = "", path=None):
        self.data, self.name, self.path = data, name, path

    def field(self, key: str) -> str:
        """The dotted name of ``key`` in this table."""
        return f"{self.name}.{key}" if self.name else key

    def error(self, key: str, reason: str) -> RigError:
        """A RigError about ``key`` of this table."""
        return RigError(reason, path=self.path, field=self.field(key))

    def keys(self) -> list[str]:
        return list(self.data)

    def __contains__(self, key: str) -> bool:
        return key in self.data

    def only(self, keys: Sequence[str], what: str = "key") -> "Table":
        """Refuse any key not in ``keys`` (a typo is caught first); returns self."""
        unknown = sorted(set(self.data) - set(keys))
        if unknown:
            raise self.error(unknown[0], f"unknown {what} (a typo? the {what}s are {', '.join(keys)})")
        return self

    def table(self, key: str, keys: Sequence[str] | None = None, *, required: bool = True) -> "Table":
        """The sub-table ``key``, which may hold only ``keys`` (None: any).

        Not ``required``: an absent table is an empty one.
        """
        value = self.data.get(key)
        if value is None and not required:
            value = {}
        if not isinstance(value, dict):
            raise self.error(key, "missing table" if value is None else "must be a table")
        sub = Table(value, self.field(key), self.path)
        return sub if keys is None else sub.only(keys)

    def tables(self, key: str, keys: Sequence[str] | None = None, *, required: bool = True) -> list["Table"]:
        """The array of tables ``key`` (``[[key]]`` in TOML), each named ``key[i]`` and holding only ``keys``.

        Not ``required``: an absent array is an empty list. A present one must hold at least one table.
        """
        value = self.data.get(key)
        if value is None and not required:
            return []
        if not isinstance(value, list) or not value or not all(isinstance(v, dict) for v in value):
            raise self.error(key, f"must be one or more [[{self.field(key)}]] tables")
        subs = [Table(v, f"{self.field(key)}[{i}]", self.path) for i, v in enumerate(value)]
        return subs if keys is None else [sub.only(keys) for sub in subs]

    def get(self, key: str, kind: type, default=REQUIRED, *, check: Check | None = None):
        """The value of ``key``, of type ``kind`` (an integer is accepted as a float).

        ``default``: what an absent key gives (it may be None); without one the key is required.
        ``check``: (predicate, reason), e.g. :data:`POSITIVE`.
        """
        if key not in self.data:
            if default is REQUIRED:
                raise self.error(key, "missing")
            return default
        value = self.data[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
            raise self.error(key, f"must be {_KIND_NAMES.get(kind, kind.__name__)}, got {value!r}")
        if check is not None and not check[0](value):
            raise self.error(key, f"{check[1]}, got {value!r}")
        return value
