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


def load_params_option(path: Path | None):
    """The parameter set of --params, or the paper's."""
    from model.params import load_params, paper_params

    return paper_params() if path is None else load_params(path)


PARAMS_HELP = "Parameter set (TOML, see configs/params/paper.toml); default: the paper's."


@app.command("simulate")
@user_errors
def simulate_cmd(
    out: Path = typer.Option(..., "--out", help="HDF5 recording to write."),
    u0: float = typer.Option(-9.0, "--u0", help="Step voltage u0 in V (ignored with --profile)."),
    profile: Path = typer.Option(None, "--profile", help="Voltage profile TOML (step, ramp, steps, table)."),
    duration: float = typer.Option(60.0, "--duration", help="Simulated time in s."),
    params: Path = typer.Option(None, "--params", help=PARAMS_HELP),
    theta0: float = typer.Option(-1.5707963267948966, "--theta0", help="Initial crank angle in rad (paper: -pi/2)."),
    phi0: float = typer.Option(0.0, "--phi0", help="Initial pendulum angle in rad (0 = hanging down)."),
    theta_dot0: float = typer.Option(0.0, "--theta-dot0", help="Initial crank speed in rad/s."),
    phi_dot0: float = typer.Option(0.0, "--phi-dot0", help="Initial pendulum speed in rad/s."),
    rate: float = typer.Option(3124.0, "--rate", help="Sampling rate in Hz (the rig's: 3124)."),
    counts: int = typer.Option(0, "--counts", help="Quantise both angles to this many encoder counts/rev (0: exact)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing output file."),
):
    """Simulate the model and write the run as a recording."""
    from model.voltage import load_profile
    from pipeline.recording import EncoderResolution, write_recording
    from pipeline.simulation import simulate_recording

    if out.exists() and not force:
        raise RigError("exists; pass --force to overwrite", path=out)
    p = load_params_option(params)
    u = load_profile(profile) if profile is not None else u0
    encoder = EncoderResolution(counts, counts) if counts else None
    y0 = (theta0, phi0, theta_dot0, phi_dot0)
    if duration > 600:  # a second or more of computing: show where it is
        with typer.progressbar(length=1000, label="simulating") as bar:
            done = [0]

            def step(fraction):
                bar.update(int(fraction * 1000) - done[0])
                done[0] = int(fraction * 1000)

            rec = simulate_recording(p, u, duration, y0=y0, rate_hz=rate, encoder=encoder, progress=step)
    else:
        rec = simulate_recording(p, u, duration, y0=y0, rate_hz=rate, encoder=encoder)
    write_recording(out, rec, force=force)
    speed = (rec.theta_rad[-1] - rec.theta_rad[len(rec) // 2]) / (rec.time_s[-1] - rec.time_s[len(rec) // 2])
    typer.echo(f"wrote {out}: {duration:g} s at {rate:g} Hz ({len(rec)} samples); "
               f"mean crank speed over the second half {speed:.3f} rad/s")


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
