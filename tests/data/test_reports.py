"""The one JSON writer of reports: versions stamped, '-' for standard output, strict JSON."""
from __future__ import annotations

import json
from importlib import metadata

import numpy as np
import pytest

from pipeline.data.reports import report_text, write_json


def test_a_report_is_strict_json_with_the_versions(tmp_path, capsys):
    data = {"f": float("nan"), "g": [np.inf, np.float64(2.5)], "h": -np.inf, "n": np.int64(3)}
    text = report_text(data)
    d = json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} is not JSON"))
    assert d["f"] is None and d["g"] == [None, 2.5] and d["h"] is None and d["n"] == 3
    assert d["software"]["libraries"].startswith(f"numpy {metadata.version('numpy')}")
    write_json(tmp_path / "r.json", data)
    assert (tmp_path / "r.json").read_text() == text
    write_json("-", data)
    assert capsys.readouterr().out == text
