"""JSON reports: one writer, which stamps the software that made the numbers and can write to standard output.

Every report (``identify.json``, ``report.json`` of a diagnosis, a comparison,
an orbit) carries ``software``: the version of pendulum-rig and of the
libraries whose versions can change its numbers, as a recording does. The path
``-`` means standard output (``rig ... --json -``).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from model.files import write_text
from pipeline.data.recording import LIBRARIES, library_versions, software_version

STDOUT = "-"
"""The output path that means standard output."""


def is_stdout(path) -> bool:
    """Whether ``path`` is :data:`STDOUT` (``-``)."""
    return path is not None and str(path) == STDOUT


def software() -> dict:
    """The ``software`` entry of a report: pendulum-rig's version and those of :data:`LIBRARIES`."""
    return {"pendulum_rig": software_version(), "libraries": library_versions()}


def report_text(data: dict) -> str:
    """``data`` with its ``software`` entry, as indented JSON (numpy numbers and arrays as JSON's).

    NaN and infinities, which JSON does not have, are written as null (a value
    that could not be computed, or is unbounded: each report's docs say which).
    """
    text = json.dumps({**data, "software": software()}, default=_plain)
    clean = json.loads(text, parse_constant=lambda name: None)  # NaN, Infinity, -Infinity -> null
    return json.dumps(clean, indent=2, allow_nan=False) + "\n"


def write_json(path, data: dict, force: bool = False, *, mkdir: bool = True) -> Path:
    """Write the report ``data`` (see report_text) atomically, or to standard output if ``path`` is ``-``.

    Refuses an existing file unless ``force``; ``mkdir``: see model.files.atomic_path.
    """
    text = report_text(data)
    if is_stdout(path):
        sys.stdout.write(text)
        sys.stdout.flush()
        return Path(STDOUT)
    return write_text(path, text, force, mkdir=mkdir)


def _plain(o):
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)  # a path, a date: its text


__all__ = ["STDOUT", "LIBRARIES", "is_stdout", "software", "report_text", "write_json"]
