"""Which rig configuration is in force, and where it came from.

The lookup is the same from every working directory, so a lab's limits cannot
be bypassed by starting ``rig`` somewhere else:

1. ``--config FILE``;
2. the environment variable ``RIG_CONFIG``;
3. ``rig.toml`` in the user's configuration directory (typer's ``get_app_dir``:
   ``$XDG_CONFIG_HOME/pendulum-rig/rig.toml``, by default ``~/.config/pendulum-rig/rig.toml``);
4. only where no real device is switched on (``--sim``, ``rig demo``): the
   template shipped with the package, ``rig/rig.toml``.

Real hardware without 1-3 is refused with a message that says how to make one
(``rig config init``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import Mapping

from model.errors import RigError

ENV_VAR = "RIG_CONFIG"
APP_NAME = "pendulum-rig"
TEMPLATE = Path(str(files("rig").joinpath("rig.toml")))
"""The shipped template: the paper's rig, default ports, plus or minus 12 V (package data)."""


@dataclass(frozen=True)
class ConfigChoice:
    """A rig configuration file and the rule that chose it ("--config", "$RIG_CONFIG", ...)."""

    path: Path
    origin: str

    def describe(self) -> str:
        """``PATH (from ORIGIN)``, for the terminal and the recording."""
        return f"{self.path} (from {self.origin})"


def user_config_path() -> Path:
    """Where ``rig config init`` writes and the lookup reads the user's rig.toml."""
    import typer

    return Path(typer.get_app_dir(APP_NAME)) / "rig.toml"


def find_rig_config(option: Path | None, *, template_allowed: bool,
                    environ: Mapping[str, str] = os.environ) -> ConfigChoice:
    """The rig configuration in force: --config, then $RIG_CONFIG, then the user's, then (if allowed) the template.

    template_allowed: whether the shipped template may stand in (simulated rig,
    demo); for real hardware a missing configuration is a RigError saying how to
    make one. The file is not read here; a --config or $RIG_CONFIG that does not
    exist is reported when it is loaded, never replaced by another.
    """
    if option is not None:
        return ConfigChoice(Path(option), "--config")
    if environ.get(ENV_VAR):
        return ConfigChoice(Path(environ[ENV_VAR]), f"${ENV_VAR}")
    user = user_config_path()
    if user.is_file():
        return ConfigChoice(user, "the user's config directory")
    if template_allowed:
        return ConfigChoice(TEMPLATE, "the packaged template")
    raise RigError(f"no rig configuration for real hardware: run `rig config init` to write the template to "
                   f"{user}, then edit its ports and limits (or pass --config FILE, or set {ENV_VAR}=FILE); "
                   f"`rig config show` prints the one in force", field="--config")
