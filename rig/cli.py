"""The `rig` command line: one thin command per job, each calling one library function."""
from __future__ import annotations

import sys
import time
from functools import wraps
from pathlib import Path
from typing import Optional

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


@app.callback()
def _main() -> None:
    """Lab software for the DC-motor-driven pendulum on a slider-crank."""
    # A callback keeps `rig COMMAND` a group even while it has a single command.


@app.command("sim-device")
@user_errors
def sim_device(
    speed: float = typer.Option(1.0, help="Device time per wall time (1 = real time)."),
    params: Optional[Path] = typer.Option(None, help="Parameter TOML for the model (default: the paper's)."),
    config: Optional[Path] = typer.Option(None, help="Rig config whose encoders, rate and polarity to simulate."),
    garbage: float = typer.Option(0.0, help="Probability per frame of a burst of garbage bytes before it."),
    corrupt: float = typer.Option(0.0, help="Probability per frame of a corrupted CRC."),
    drop: float = typer.Option(0.0, help="Probability per frame of not sending it."),
    pause_at: Optional[float] = typer.Option(None, help="Pause the stream this many s after the first START."),
    pause: float = typer.Option(0.0, help="Length of the pause, s (its frames are lost)."),
    disconnect_after: Optional[float] = typer.Option(None, help="Close the encoder port this many s after the first START."),
    supply_error_after: Optional[float] = typer.Option(None, help="Trip the supply this many s after the first OUTP ON."),
    seed: int = typer.Option(0, help="Seed of the random faults."),
):
    """Run the simulated rig on two pseudo-terminals until Ctrl-C; prints their paths."""
    from rig.simdevice import Faults, sim_rig_from_files

    faults = Faults(garbage, corrupt, drop, pause_at, pause, disconnect_after, supply_error_after, seed)
    sim = sim_rig_from_files(params, config, speed=speed, faults=faults)
    with sim:
        typer.echo(f"encoder: {sim.encoder_path}")
        typer.echo(f"supply:  {sim.supply_path}")
        sys.stdout.flush()
        try:
            while sim.error is None:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass


if __name__ == "__main__":
    app()
