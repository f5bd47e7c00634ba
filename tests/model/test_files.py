"""model/files.py on real files: atomic writes, refusing to overwrite, TOML reading, checked tables;
and every `rig` command that writes refuses an existing output without --force and leaves it as it was."""
from __future__ import annotations

import os
import stat

import pytest
from typer.testing import CliRunner

from model.errors import RigError
from model.files import (FINITE, POSITIVE, Table, atomic_path, parse_toml, publish, read_toml, refuse_existing,
                         write_bytes, write_text)
from rig.cli import app


def names(directory) -> list[str]:
    """Every entry of ``directory``, hidden temporary files included."""
    return sorted(p.name for p in directory.iterdir())


# ------------------------------------------------------------------ writing


def test_an_existing_file_is_refused_without_force_and_replaced_with_it(tmp_path):
    path = tmp_path / "out.txt"
    write_text(path, "first\n")
    with pytest.raises(RigError, match="exists; pass --force to overwrite") as info:
        write_text(path, "second\n")
    assert info.value.path == str(path)
    with pytest.raises(RigError, match="exists"):
        write_bytes(path, b"second\n")
    assert path.read_text() == "first\n" and names(tmp_path) == ["out.txt"]
    write_text(path, "second\n", force=True)
    assert path.read_text() == "second\n" and names(tmp_path) == ["out.txt"]
    write_bytes(path, b"\x00third", force=True)
    assert path.read_bytes() == b"\x00third" and names(tmp_path) == ["out.txt"]


def test_text_is_utf8(tmp_path):
    path = write_text(tmp_path / "u.txt", "zażółć 2 µm\n")
    assert path.read_bytes() == "zażółć 2 µm\n".encode("utf-8")


def test_a_directory_is_refused_even_with_force(tmp_path):
    (tmp_path / "d").mkdir()
    for force in (False, True):
        with pytest.raises(RigError, match="is a directory") as info:
            write_text(tmp_path / "d", "x", force=force)
        assert info.value.path == str(tmp_path / "d")
    assert names(tmp_path) == ["d"] and names(tmp_path / "d") == []


def test_a_writer_that_raises_midway_leaves_no_file_and_no_temporary(tmp_path):
    path = tmp_path / "out.h5"
    with pytest.raises(ZeroDivisionError):
        with atomic_path(path) as tmp:
            assert tmp.parent == tmp_path and tmp != path
            tmp.write_bytes(b"half a file")
            1 / 0
    assert names(tmp_path) == []
    # with force, the old file stays whole until the new one is complete
    path.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(path, force=True) as tmp:
            tmp.write_text("half")
            raise KeyboardInterrupt
    assert path.read_text() == "old" and names(tmp_path) == ["out.h5"]


def test_a_missing_directory_is_made_or_refused(tmp_path):
    with pytest.raises(RigError, match="directory does not exist") as info:
        with atomic_path(tmp_path / "no" / "out.txt", mkdir=False) as tmp:
            tmp.write_text("x")
    assert info.value.path == str(tmp_path / "no") and names(tmp_path) == []
    with pytest.raises(RigError, match="directory does not exist"):
        write_text(tmp_path / "no" / "out.txt", "x", mkdir=False)
    assert write_text(tmp_path / "a" / "b" / "out.txt", "x").read_text() == "x"


def test_a_published_file_has_the_mode_of_any_new_file(tmp_path):
    old = os.umask(0o022)
    try:
        path = write_text(tmp_path / "out.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_publish_moves_a_finished_file_but_never_over_another_without_force(tmp_path):
    src, dst = tmp_path / "run.h5.partial", tmp_path / "run.h5"
    src.write_text("new")
    dst.write_text("someone else's")
    with pytest.raises(RigError, match="exists; pass --force") as info:
        publish(src, dst)
    assert info.value.path == str(dst)
    assert src.read_text() == "new" and dst.read_text() == "someone else's"  # nothing lost
    assert publish(src, dst, force=True) == dst
    assert dst.read_text() == "new" and names(tmp_path) == ["run.h5"]
    src.write_text("newer")
    dst.unlink()
    publish(src, dst)
    assert dst.read_text() == "newer" and names(tmp_path) == ["run.h5"]


def test_refuse_existing_names_what_and_may_need_the_directory(tmp_path):
    path = tmp_path / "run.h5.raw"
    path.write_bytes(b"old log")
    with pytest.raises(RigError, match="^.*: a raw log of an earlier run exists; pass --force to overwrite$"):
        refuse_existing(path, what="a raw log of an earlier run ")
    assert refuse_existing(path, force=True) == path
    assert refuse_existing(tmp_path / "nowhere" / "x.json") == tmp_path / "nowhere" / "x.json"
    with pytest.raises(RigError, match="directory does not exist"):
        refuse_existing(tmp_path / "nowhere" / "x.json", need_dir=True)
    assert path.read_bytes() == b"old log"


# ------------------------------------------------------------------ reading TOML


def test_read_toml_reads_utf8_toml(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text('name = "zażółć"\n[supply]\nu_min_V = -12\n', encoding="utf-8")
    assert read_toml(path) == {"name": "zażółć", "supply": {"u_min_V": -12}}


@pytest.mark.parametrize("content, words", [
    (None, "no such file"),
    (b"\xff\xfe\x00b\x00", "not a text file in UTF-8"),
    (b"m_b = = 1\n", "not valid TOML"),
    (b"[supply\nport = 1\n", "not valid TOML"),
])
def test_read_toml_refuses_a_missing_non_utf8_or_invalid_file(tmp_path, content, words):
    path = tmp_path / "bad.toml"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(RigError, match=words) as info:
        read_toml(path)
    assert info.value.path == str(path) and str(path) in str(info.value)


def test_read_toml_names_what_is_missing_and_refuses_a_directory(tmp_path):
    with pytest.raises(RigError, match="no such fit config"):
        read_toml(tmp_path / "fit.toml", "fit config")
    with pytest.raises(RigError, match="is a directory"):
        read_toml(tmp_path)


def test_parse_toml_names_the_source():
    with pytest.raises(RigError, match="not valid TOML") as info:
        parse_toml("a = ", source="run.h5: config")
    assert info.value.path == "run.h5: config"
    assert parse_toml("a = 1") == {"a": 1}


# ------------------------------------------------------------------ checked tables


def checked(tmp_path, text):
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return Table(read_toml(path), path=path), str(path)


@pytest.mark.parametrize("text, read, field, words", [
    ("[supply]\nu_min_V = -12.0\nslew = 1\n", lambda r: r.table("supply", ("u_min_V",)), "supply.slew",
     "unknown key"),
    ("[supply]\n", lambda r: r.table("supply").get("u_min_V", float), "supply.u_min_V", "missing"),
    ("", lambda r: r.table("supply"), "supply", "missing table"),
    ("supply = 3\n", lambda r: r.table("supply"), "supply", "must be a table"),
    ('[encoder.theta]\ncounts_per_rev = "4000"\n',
     lambda r: r.table("encoder").table("theta").get("counts_per_rev", int), "encoder.theta.counts_per_rev",
     "must be an integer"),
    ("[encoder.theta]\ncounts_per_rev = true\n",
     lambda r: r.table("encoder").table("theta").get("counts_per_rev", int), "encoder.theta.counts_per_rev",
     "must be an integer"),
    ("[encoder.theta]\ncounts_per_rev = -4\n",
     lambda r: r.table("encoder").table("theta").get("counts_per_rev", int, check=POSITIVE),
     "encoder.theta.counts_per_rev", "must be > 0, got -4"),
    ("[supply]\nu_min_V = inf\n", lambda r: r.table("supply").get("u_min_V", float, check=FINITE),
     "supply.u_min_V", "must be finite"),
    ("[[stage]]\nname = 1\n", lambda r: r.tables("stage")[0].get("name", str), "stage[0].name", "must be a string"),
    ("[[stage]]\nname = \"a\"\n[[stage]]\nnmae = \"b\"\n", lambda r: r.tables("stage", ("name",)), "stage[1].nmae",
     "unknown key"),
    ("stage = []\n", lambda r: r.tables("stage"), "stage", "one or more [[stage]] tables"),
    ("[wires]\n", lambda r: r.only(("encoder", "supply"), what="table"), "wires", "unknown table"),
])
def test_table_errors_name_the_file_and_the_dotted_key(tmp_path, text, read, field, words):
    root, path = checked(tmp_path, text)
    with pytest.raises(RigError) as info:
        read(root)
    assert info.value.path == path and info.value.field == field and words in info.value.reason
    assert str(info.value).startswith(f"{path}: {field}: ")


def test_table_defaults_and_numbers(tmp_path):
    root, _ = checked(tmp_path, "[supply]\nu_min_V = -12\n[[stage]]\nname = \"short\"\n")
    s = root.table("supply")
    assert s.get("u_min_V", float) == -12.0 and isinstance(s.get("u_min_V", float), float)  # an integer is a number
    assert s.get("slew_V_per_s", float, 20.0) == 20.0
    assert s.get("typical", float, None) is None  # None is a default like any other
    assert root.table("acquisition", required=False).keys() == []
    assert root.tables("stage")[0].get("name", str) == "short" and root.tables("nothing", required=False) == []
    assert "supply" in root and "acquisition" not in root


# ------------------------------------------------------------------ the commands that write


# (command line, the existing output among the {t}/ paths); {t} is the test's directory. Each is
# refused before anything is read or computed, so the inputs need not exist. import and export:
# tests/data/test_recording.py::test_cli_refuses_to_overwrite_without_force.
COMMANDS = [
    ("simulate --out {t}/run.h5 --duration 1", "run.h5"),
    ("acquire --sim --out {t}/run.h5 --duration 0.5", "run.h5"),
    ("acquire --sim --out {t}/run.h5 --duration 0.5", "run.h5.raw"),
    ("acquire --sim --out {t}/run.h5 --duration 0.5", "run.h5.partial"),
    ("acquire --sim --out {t}/run.h5 --duration 0.5", "run.h5.truth.toml"),
    ("recover {t}/nope.h5.raw --out {t}/run.h5", "run.h5"),
    ("recover {t}/run.h5.raw", "run.h5"),
    ("identify {t}/nope.h5 --out {t}/fitted.toml", "fitted.toml"),
    ("diagnose {t}/a.h5 {t}/b.h5 --out {t}/diag", "diag/report.json"),
    ("diagnose {t}/a.h5 {t}/b.h5 --out {t}/diag", "diag/extended.toml"),
    ("diagnose {t}/a.h5 {t}/b.h5 --out {t}/diag --json {t}/r.json", "r.json"),
    ("demo --out {t}/demo", "demo/index.html"),
    ("compare {t}/nope.h5 --out {t}/c.json", "c.json"),
    ("orbit --u0 -9 --json {t}/o.json", "o.json"),
    ("orbit --u0 -9 --plot {t}/o.png", "o.png"),
    ("chaos {t}/nope.h5 --json {t}/k.json", "k.json"),
    ("portrait {t}/nope.h5 --out {t}/p.png", "p.png"),
    ("bifurcation --out {t} --direction both", "sweep-down.csv"),
    ("map --out {t} --param r --values 0.1", "map.png"),
]


@pytest.mark.parametrize("command, existing", COMMANDS, ids=[f"{c.split()[0]}:{e}" for c, e in COMMANDS])
def test_every_command_that_writes_refuses_an_existing_output_without_force(tmp_path, command, existing):
    path = tmp_path / existing
    path.parent.mkdir(exist_ok=True)
    path.write_bytes(b"precious \x00 data")
    before = names(tmp_path)
    result = CliRunner().invoke(app, command.format(t=tmp_path).split())
    assert result.exit_code == 2, result.output
    assert f"{path}: " in result.output and "exists; pass --force to overwrite" in result.output
    assert "Traceback" not in result.output
    assert path.read_bytes() == b"precious \x00 data" and names(tmp_path) == before
