"""The `rig` command line: one thin command per job, each calling one library function."""
from __future__ import annotations

import sys
from contextlib import contextmanager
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


# ------------------------------------------------------------ nonlinear dynamics

THETA0_HELP = "Initial crank angle in rad (paper: -pi/2)."


def _refuse_existing(paths, force: bool):
    """Refuse before any long computation if an output exists (and --force is not given)."""
    for path in paths:
        if path is not None and Path(path).exists() and not force:
            raise RigError("exists; pass --force to overwrite", path=path)
        if path is not None and not Path(path).parent.is_dir():
            raise RigError("directory does not exist", path=Path(path).parent)


def _print_orbit(orbit):
    s = orbit.summary()
    K = "undefined (period 1: the section series is constant)" if s["K"] is None else f"{s['K']:.3f}"
    period = "" if s["period"] is None else f", period {s['period']}"
    typer.echo(f"{s['class']}{period} (confidence {s['confidence']:.2f}); K = {K}; "
               f"mean crank speed {s['theta_dot_mean_rad_s']:.4f} rad/s over {s['revolutions']} revolutions")
    typer.echo(f"why: {s['reason']}")
    for w in s["warnings"]:
        typer.secho(f"warning: {w}", fg=typer.colors.YELLOW, err=True)


@app.command("orbit")
@user_errors
def orbit_cmd(
    u0: float = typer.Option(..., "--u0", help="Step voltage u0 in V."),
    transient: float = typer.Option(3000.0, "--transient", help="Seconds discarded before the steady state."),
    revolutions: int = typer.Option(1000, "--revolutions", help="Crank revolutions kept (section points)."),
    params: Path = typer.Option(None, "--params", help=PARAMS_HELP),
    theta0: float = typer.Option(-1.5707963267948966, "--theta0", help=THETA0_HELP),
    phi0: float = typer.Option(0.0, "--phi0", help="Initial pendulum angle in rad (0 = hanging down)."),
    theta_dot0: float = typer.Option(0.0, "--theta-dot0", help="Initial crank speed in rad/s."),
    phi_dot0: float = typer.Option(0.0, "--phi-dot0", help="Initial pendulum speed in rad/s."),
    sample: float = typer.Option(100.0, "--sample", help="Seconds sampled at 3124 Hz for the portrait and spectrum."),
    json_path: Path = typer.Option(None, "--json", help="Write class, period, K and the rest as JSON."),
    plot: Path = typer.Option(None, "--plot", help="Write Fig. 4 and 5 for this steady state (PNG)."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing output files."),
):
    """The steady state at one voltage, from the paper's initial state by default."""
    from pipeline.plots import plot_orbit
    from pipeline.steady import steady_orbit, write_orbit_json

    _refuse_existing([json_path, plot], force)
    if plot and not sample > 0:
        raise RigError(f"must be positive to draw the portrait and the spectrum, got {sample:g} s",
                       field="--sample")
    # sampled with or without --plot, so that the spectrum weighs in the same either way
    orbit = steady_orbit(load_params_option(params), u0, (theta0, phi0, theta_dot0, phi_dot0),
                         transient_s=transient, revolutions=revolutions, sample_s=sample)
    _print_orbit(orbit)
    if json_path:
        write_orbit_json(orbit, json_path, force=force)
        typer.echo(f"wrote {json_path}")
    if plot:
        plot_orbit(plot, orbit.phi_rad, orbit.phi_dot_rad_s, orbit.sections, orbit.spectrum,
                   title=f"u0 = {u0:g} V after {transient:g} s: {_verdict(orbit)}", force=force)
        typer.echo(f"wrote {plot}")


def _verdict(orbit):
    import math

    K = f"K = {orbit.K:.2f}" if math.isfinite(orbit.K) else "K undefined"
    return f"{orbit.kind}" + (f" (period {orbit.period})" if orbit.period else "") + f", {K}"


@app.command("chaos")
@user_errors
def chaos_cmd(
    recording: Path = typer.Argument(..., help="HDF5 recording to read."),
    transient: float = typer.Option(0.0, "--transient", help="Seconds at the start to discard."),
    json_path: Path = typer.Option(None, "--json", help="Write class, period, K and the rest as JSON."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing JSON file."),
):
    """K of the 0-1 test and the class of the steady state in a recording."""
    from pipeline.recording import read_recording
    from pipeline.steady import recording_orbit, write_orbit_json

    _refuse_existing([json_path], force)
    orbit = recording_orbit(read_recording(recording), transient_s=transient, source=str(recording))
    _print_orbit(orbit)
    if json_path:
        write_orbit_json(orbit, json_path, force=force)
        typer.echo(f"wrote {json_path}")


@app.command("portrait")
@user_errors
def portrait_cmd(
    recording: Path = typer.Argument(..., help="HDF5 recording to read."),
    out: Path = typer.Option(..., "--out", help="PNG to write: phase portrait and spectrum (Fig. 4 and 5)."),
    transient: float = typer.Option(0.0, "--transient", help="Seconds at the start to discard."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing PNG."),
):
    """Draw the phase portrait with Poincare points and the spectrum of phi for a recording."""
    from pipeline.plots import plot_orbit
    from pipeline.recording import read_recording
    from pipeline.steady import recording_orbit

    _refuse_existing([out], force)
    orbit = recording_orbit(read_recording(recording), transient_s=transient, source=str(recording))
    plot_orbit(out, orbit.phi_rad, orbit.phi_dot_rad_s, orbit.sections, orbit.spectrum,
               title=f"{recording.name}: {_verdict(orbit)}", force=force)
    typer.echo(f"wrote {out}: {_verdict(orbit)}")


@contextmanager
def _executor(scheduler: str | None):
    """None (local cores), or a Dask cluster's concurrent.futures executor."""
    if not scheduler:
        yield None
        return
    try:
        from distributed import Client
    except ImportError:
        raise RigError("needs Dask: install the optional extra, pip install 'pendulum-rig[dask]'",
                       field="--scheduler") from None
    try:
        client = Client(scheduler, timeout=10)
    except (OSError, TimeoutError) as exc:
        raise RigError(f"cannot reach the Dask scheduler ({exc})", field="--scheduler") from None
    with client:
        yield client.get_executor()


@contextmanager
def _progress(label: str):
    """A progress bar on stderr with the voltages done, the total and the time left."""
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                               TimeElapsedColumn, TimeRemainingColumn)

    columns = (TextColumn(label), BarColumn(), MofNCompleteColumn(), TextColumn("points, left:"),
               TimeRemainingColumn(), TextColumn("elapsed:"), TimeElapsedColumn())
    with Progress(*columns, console=Console(stderr=True), transient=False) as bar:
        task = bar.add_task(label, total=None)

        def update(done, total):
            bar.update(task, completed=done, total=total)

        yield update


def _settings(u0_min, u0_max, step, transient, start_transient, revolutions, segment, overlap,
              sequential, y0):
    from pipeline.bifurcation import SweepSettings

    if u0_min >= u0_max:
        raise RigError(f"must be below --u0-max ({u0_max:g} V), got {u0_min:g} V", field="--u0-min")
    return SweepSettings(u0_min, u0_max, step, transient_s=transient, start_transient_s=start_transient,
                         revolutions=revolutions, segment_points=None if sequential else segment,
                         overlap_points=overlap, y0=y0)


@app.command("bifurcation")
@user_errors
def bifurcation_cmd(
    out: Path = typer.Option(..., "--out", help="Directory for sweep-up/down.h5 and .csv and bifurcation.png."),
    u0_min: float = typer.Option(-12.0, "--u0-min", help="Low end of the range, V."),
    u0_max: float = typer.Option(-8.0, "--u0-max", help="High end of the range, V."),
    step: float = typer.Option(0.01, "--step", help="Voltage step, V."),
    direction: str = typer.Option("up", "--direction", help="up, down or both (hysteresis)."),
    transient: float = typer.Option(300.0, "--transient", help="Seconds discarded at each voltage."),
    start_transient: float = typer.Option(1000.0, "--start-transient",
                                          help="Seconds discarded where a run starts from the initial state."),
    revolutions: int = typer.Option(1000, "--revolutions", help="Crank revolutions kept at each voltage."),
    params: Path = typer.Option(None, "--params", help=PARAMS_HELP),
    theta0: float = typer.Option(-1.5707963267948966, "--theta0", help=THETA0_HELP),
    phi0: float = typer.Option(0.0, "--phi0", help="Initial pendulum angle in rad."),
    workers: int = typer.Option(0, "--workers", help="Local threads (0: all cores)."),
    scheduler: str = typer.Option(None, "--scheduler", help="Dask scheduler address (tcp://host:8786) instead of local cores."),
    segment: int = typer.Option(30, "--segment", help="Voltages per parallel segment."),
    overlap: int = typer.Option(3, "--overlap", help="Warm-up voltages of a segment, checked against the one before."),
    sequential: bool = typer.Option(False, "--sequential", help="One segment: the plain sequential sweep."),
    confirm: float = typer.Option(2000.0, "--confirm", help="Seconds both runs continue where a join disagrees."),
    confirm_all: bool = typer.Option(False, "--confirm-all", help="Confirm every disagreement, not only at joins."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing output files."),
):
    """Quasi-static sweep of u0 (paper Fig. 7): section points of phi, the class, period and K at each voltage."""
    from pipeline.bifurcation import sweep, sweep_both
    from pipeline.plots import plot_bifurcation
    from pipeline.sweepfile import write_sweep, write_table_csv

    if direction not in ("up", "down", "both"):
        raise RigError(f"must be up, down or both, got {direction!r}", field="--direction")
    dirs = ("up", "down") if direction == "both" else (direction,)
    if not out.is_dir():
        raise RigError("directory does not exist", path=out)
    targets = [out / f"sweep-{d}.{ext}" for d in dirs for ext in ("h5", "csv")] + [out / "bifurcation.png"]
    _refuse_existing(targets, force)
    p = load_params_option(params)
    from dataclasses import replace

    s = replace(_settings(u0_min, u0_max, step, transient, start_transient, revolutions, segment, overlap,
                          sequential, (theta0, phi0, 0.0, 0.0)), confirm_s=confirm, confirm_all=confirm_all)
    if direction == "down":
        s = replace(s, start_V=u0_max, stop_V=u0_min)
    with _executor(scheduler) as executor, _progress("sweep") as progress:
        kw = dict(executor=executor, workers=workers or None, progress=progress)
        sweeps = sweep_both(p, s, **kw) if direction == "both" else (sweep(p, s, **kw),)
    for sw in sweeps:
        write_sweep(out / f"sweep-{sw.direction}.h5", sw, force=force)
        write_table_csv(out / f"sweep-{sw.direction}.csv", sw.table(), force=force)
    plot_bifurcation(out / "bifurcation.png", sweeps, force=force)
    wall = sweeps[0].wall_s
    sim = sum(sw.simulated_s for sw in sweeps)
    for sw in sweeps:
        counts = sw.table()["class"].value_counts().to_dict()
        typer.echo(f"{sw.direction}: {len(sw.points)} voltages, {counts}; {len(sw.coexisting)} "
                   f"coexisting attractor(s) found, {sum(not j.agree for j in sw.joins)} of "
                   f"{len(sw.joins)} joins disagreed")
        for c in sw.coexisting:
            typer.echo(f"  at {c.u0_V:g} V also {c.kind}" + (f" period {c.period}" if c.period else "")
                       + ("" if c.confirmed else " (not confirmed)") + f": {c.detail}")
    typer.echo(f"{wall:.1f} s wall, {sim:.3g} s simulated ({sim / wall:.3g} simulated s per wall s); "
               f"wrote {', '.join(t.name for t in targets)} in {out}")


@app.command("map")
@user_errors
def map_cmd(
    out: Path = typer.Option(..., "--out", help="Directory for map.h5, map.csv and map.png."),
    param: str = typer.Option(..., "--param", help="Second parameter (a name of configs/params/paper.toml, e.g. r or M_B)."),
    values: str = typer.Option(..., "--values", help="Its values, comma-separated, in its SI unit."),
    u0_min: float = typer.Option(-12.0, "--u0-min", help="Low end of the u0 range, V."),
    u0_max: float = typer.Option(-8.0, "--u0-max", help="High end of the u0 range, V."),
    step: float = typer.Option(0.05, "--step", help="Voltage step, V."),
    transient: float = typer.Option(300.0, "--transient", help="Seconds discarded at each voltage."),
    start_transient: float = typer.Option(1000.0, "--start-transient",
                                          help="Seconds discarded where a run starts from the initial state."),
    revolutions: int = typer.Option(1000, "--revolutions", help="Crank revolutions kept at each point."),
    params: Path = typer.Option(None, "--params", help=PARAMS_HELP),
    workers: int = typer.Option(0, "--workers", help="Local threads (0: all cores)."),
    scheduler: str = typer.Option(None, "--scheduler", help="Dask scheduler address instead of local cores."),
    segment: int = typer.Option(30, "--segment", help="Voltages per parallel segment."),
    overlap: int = typer.Option(3, "--overlap", help="Warm-up voltages of a segment."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing output files."),
):
    """Two-parameter map: an up-sweep of u0 for each value of a second parameter; class and K at each point."""
    from pipeline.bifurcation import parameter_map
    from pipeline.plots import plot_parameter_map
    from pipeline.sweepfile import write_map, write_table_csv

    try:
        vals = [float(v) for v in values.split(",") if v.strip()]
    except ValueError:
        raise RigError(f"must be numbers separated by commas, got {values!r}", field="--values") from None
    if not out.is_dir():
        raise RigError("directory does not exist", path=out)
    targets = [out / "map.h5", out / "map.csv", out / "map.png"]
    _refuse_existing(targets, force)
    s = _settings(u0_min, u0_max, step, transient, start_transient, revolutions, segment, overlap, False, None)
    with _executor(scheduler) as executor, _progress("map") as progress:
        m = parameter_map(load_params_option(params), param, vals, s, executor=executor,
                          workers=workers or None, progress=progress)
    write_map(targets[0], m, force=force)
    write_table_csv(targets[1], m.table(), force=force)
    plot_parameter_map(targets[2], m, force=force)
    typer.echo(f"{len(vals)} x {len(m.u0_V)} points in {m.wall_s:.1f} s wall "
               f"({m.simulated_s / m.wall_s:.3g} simulated s per wall s); wrote map.h5, map.csv, map.png in {out}")


if __name__ == "__main__":
    app()
