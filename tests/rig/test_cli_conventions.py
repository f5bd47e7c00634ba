"""The conventions of the command line: flags as flags, defaults in the help, exit codes listed, completion."""
from __future__ import annotations

import os
import subprocess
import sys

import typer.main
from typer.core import TyperOption
from typer.testing import CliRunner

from rig.acquire import EXIT_CODES
from rig.cli import app

TYPER_OWN = {"--help", "--install-completion", "--show-completion"}


def _options():
    """(command name, option) for every option of every command, subcommands included."""
    def walk(group, prefix):
        for name, cmd in getattr(group, "commands", {}).items():
            yield from walk(cmd, f"{prefix} {name}".strip())
            for p in cmd.params:
                if isinstance(p, TyperOption):
                    yield f"{prefix} {name}".strip(), p

    root = typer.main.get_command(app)
    yield from (("", p) for p in root.params if isinstance(p, TyperOption))
    yield from walk(root, "")


def test_every_flag_is_shown_as_a_flag_and_every_default_is_shown():
    seen = 0
    for command, opt in _options():
        if set(opt.opts) & TYPER_OWN:
            continue
        if opt.is_flag:
            seen += 1
            assert opt.metavar == "", f"rig {command} {opt.opts[0]}: a flag shown with a value"
        else:
            assert opt.show_default is not False, f"rig {command} {opt.opts[0]}: default hidden"
    assert seen >= 15  # --force on every writer, --sim, --dry-run, ...


def test_the_help_lists_every_exit_code():
    text = " ".join(CliRunner().invoke(app, ["--help"]).output.split())
    for code in {2, *EXIT_CODES.values()}:
        assert f" {code} " in text, code
    assert "Exit codes:" in text


def test_the_step_voltage_is_u0_everywhere_and_voltage_still_works(tmp_path):
    for command in ("simulate", "orbit", "acquire"):
        opts = [o for c, o in _options() if c == command]
        assert any("--u0" in o.opts for o in opts), command
    for name in ("--u0", "--voltage"):
        r = CliRunner().invoke(app, ["acquire", "--sim", "--dry-run", name, "-5", "--out", str(tmp_path / "r.h5")])
        assert r.exit_code == 0 and "profile -5 .. 0 V" in r.output, r.output


def test_shell_completion_is_offered():
    # Typer takes the shell from the parent processes unless told not to; a test started without a shell above
    # it (nohup, a CI runner) finds none, so the shell is named and detection is off
    env = {**os.environ, "_TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION": "1"}
    r = subprocess.run([sys.executable, "-m", "rig.cli", "--show-completion", "bash"], capture_output=True, text=True,
                       timeout=60, env=env)
    assert r.returncode == 0 and "complete" in r.stdout and "rig" in r.stdout, r.stderr
