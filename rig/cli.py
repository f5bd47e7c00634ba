"""The `rig` command line: one thin command per job, each calling one library function."""
from __future__ import annotations

import sys
from functools import wraps

import typer

from model.errors import RigError

app = typer.Typer(
    help="Lab software for the DC-motor-driven pendulum on a slider-crank.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def user_errors(func):
    """Turn a RigError into one red line on stderr and exit code 2."""

    @wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except RigError as exc:
            typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
            raise typer.Exit(code=2)

    return wrapper


if __name__ == "__main__":
    app()
