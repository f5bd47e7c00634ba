"""The `rig` command line: one thin command per job, each calling one library function."""
from __future__ import annotations

import sys
from functools import wraps
from pathlib import Path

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


@app.command("import")
@user_errors
def import_cmd(
    csv_path: Path = typer.Argument(..., help="CSV file with the columns time_s,theta_rad,phi_rad,voltage_V."),
    out: Path = typer.Argument(..., help="HDF5 recording to write."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing output file."),
):
    """Import a CSV file (time_s,theta_rad,phi_rad,voltage_V) as an HDF5 recording."""
    from pipeline.recording import import_csv, write_recording

    rec = import_csv(csv_path)
    write_recording(out, rec, force=force)
    typer.echo(f"wrote {out}: {len(rec)} samples")


@app.command("export")
@user_errors
def export_cmd(
    recording: Path = typer.Argument(..., help="HDF5 recording to read."),
    csv_path: Path = typer.Argument(..., help="CSV file to write."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing output file."),
):
    """Export an HDF5 recording as CSV (time_s,theta_rad,phi_rad,voltage_V)."""
    from pipeline.recording import export_csv, read_recording

    rec = read_recording(recording)
    export_csv(rec, csv_path, force=force)
    typer.echo(f"wrote {csv_path}: {len(rec)} samples")


if __name__ == "__main__":
    app()
