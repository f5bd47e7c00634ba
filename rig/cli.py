"""The `rig` command line: one thin command per job, each calling one library function."""
from __future__ import annotations

import os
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


def _stderr_line(text: str) -> None:
    """One line on stderr with os.write: safe from a signal handler."""
    os.write(2, (text + "\n").encode(errors="replace"))


@app.command("acquire")
@user_errors
def acquire_cmd(
    out: Path = typer.Option(..., "--out", help="HDF5 recording to write; its raw log goes beside it (OUT.raw)."),
    config: Optional[Path] = typer.Option(None, "--config", help="Rig config: ports, encoders, limits "
                                          "(default: configs/rig.toml here, else the shipped one)."),
    voltage: float = typer.Option(-9.0, "--voltage", help="Step voltage in V (ignored with --profile)."),
    profile: Optional[Path] = typer.Option(None, "--profile", help="Voltage profile TOML (configs/profiles/)."),
    duration: float = typer.Option(60.0, "--duration", help="Length of the profile in s (after the lead-in)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing recording and raw log."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Check config, profile and devices; switch nothing on."),
    sim: bool = typer.Option(False, "--sim", help="Use the built-in simulated rig (no ports needed)."),
    params: Optional[Path] = typer.Option(None, "--params", help="With --sim: the simulated rig's parameter TOML "
                                          "(may switch on effects of model/effects.py)."),
    speed: float = typer.Option(1.0, "--speed", help="With --sim: device time per wall time."),
    reveal_params: bool = typer.Option(False, "--reveal-params", help="With --sim: record the parameters in the "
                                       "recording (default: kept out, in OUT.truth.toml)."),
):
    """Record a run: supply on, voltage profile, both encoders; then 0 V and output off."""
    import signal
    import traceback

    from model.voltage import VoltageProfile, load_profile
    from rig import acquire as acq
    from rig.config import load_rig_config
    from rig.live import LiveDisplay

    if not sim and (params is not None or reveal_params or speed != 1.0):
        raise RigError("--params, --speed and --reveal-params apply only with --sim", field="--sim")
    if config is None:
        here = Path("configs") / "rig.toml"
        config = here if here.exists() else Path(__file__).resolve().parents[1] / "configs" / "rig.toml"
    cfg = load_rig_config(config)
    u = load_profile(profile) if profile is not None else VoltageProfile.step(voltage)
    p = load_params_option(params) if sim else None
    if dry_run:
        if sim:
            with acq.simulated_rig(cfg, p, speed=speed) as (_, sim_cfg):
                report = acq.dry_run(sim_cfg, u, duration, out, force=force, extra_outputs=(acq.truth_path(out),))
        else:
            report = acq.dry_run(cfg, u, duration, out, force=force)
        plan = report.plan
        typer.echo(f"config {config}: ok; profile {plan.profile.min_V:g} .. {plan.profile.max_V:g} V within "
                   f"{cfg.supply.u_min_V:g} .. {cfg.supply.u_max_V:g} V; {plan.lead_in_s:g} s lead-in + "
                   f"{plan.duration_s:g} s")
        typer.echo(f"encoder: {report.encoder.identity} (protocol {report.encoder.version[0]}."
                   f"{report.encoder.version[1]}, {report.encoder.counts_per_rev[0]}/{report.encoder.counts_per_rev[1]}"
                   f" counts/rev, {report.encoder.rate_hz:g} Hz)")
        typer.echo(f"supply:  {report.supply_identity}")
        typer.echo("dry run: nothing was switched on")
        return
    typer.echo(f"recording to {out} (raw log {acq.rawlog_path(out)}); Ctrl-C stops safely")
    sys.stdout.flush()
    kw = dict(force=force, notify=_stderr_line, restore_signals=False)
    state = None
    try:
        with LiveDisplay() as display:
            if sim:
                result, state = acq.acquire_sim(cfg, u, duration, out, params=p, speed=speed,
                                                reveal_params=reveal_params, on_status=display, **kw)
            else:
                result = acq.acquire(cfg, u, duration, out, on_status=display, **kw)
    except KeyboardInterrupt:
        _stderr_line("interrupted before anything was switched on")
        raise typer.Exit(code=acq.EXIT_CODES["interrupted"])
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the run is over: let the report finish
    s = result.stats
    typer.echo(f"{result.status}: {result.n_samples} samples, {s.lost_frames} frames lost in {s.gaps} gaps, "
               f"{s.crc_failures} CRC failures, {result.counts.garbage_bytes} garbage bytes -> {result.path}")
    if state is not None:
        typer.echo(f"simulated supply at the end: {state.motor_voltage_V:.3f} V at the motor, setpoint "
                   f"{state.setpoint_V:.3f} V, output {'on' if state.output else 'off'}; ground truth in "
                   f"{acq.truth_path(out)}")
    if result.exit_code:
        if result.error is not None and not isinstance(result.error, RigError):
            traceback.print_exception(result.error)
        typer.secho(f"{result.status}: {result.message}", fg=typer.colors.RED, err=True)
        typer.secho(f"the supply is {'at 0 V, output off' if result.supply_safe else 'NOT CONFIRMED SAFE'}",
                    fg=typer.colors.RED, err=True)
        raise typer.Exit(code=result.exit_code)


@app.command("recover")
@user_errors
def recover_cmd(
    rawlog: Path = typer.Argument(..., help="Raw log of a run (OUT.raw)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Recording to write (default: the raw log's name "
                                       "without .raw)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing recording."),
):
    """Rebuild the recording of a run from its raw log (after a crash, a kill, a full disk)."""
    from rig.acquire import recover

    r = recover(rawlog, out, force=force)
    how = "the run's end is in the log" if r.ended else "the log has no end: the run died"
    torn = f"; {r.torn_bytes} bytes of a cut last record ignored" if r.torn_bytes else ""
    typer.echo(f"wrote {r.path}: {r.n_samples} samples, status {r.status} ({how}){torn}")


@app.command("replay")
@user_errors
def replay_cmd(
    recording: Path = typer.Argument(..., help="HDF5 recording to serve."),
    speed: float = typer.Option(1.0, help="Replay time per wall time (1 = the recorded rate)."),
    config: Optional[Path] = typer.Option(None, help="Rig config: encoder axes for a recording without counts, "
                                          "baud rate."),
):
    """Serve a recording on a pseudo-terminal as the encoder device (and a simulated supply) until Ctrl-C."""
    from rig.replay import replay_rig_from_file

    rig = replay_rig_from_file(recording, config, speed=speed)
    with rig:
        typer.echo(f"encoder: {rig.encoder_path}")
        typer.echo(f"supply:  {rig.supply_path}")
        typer.echo(f"replaying {rig.n_samples} samples at {rig.rate_hz:g} Hz x {speed:g} after START")
        sys.stdout.flush()
        try:
            while rig.error is None:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass


FIT_HELP = "Fit config (TOML, see configs/fit.toml); default: the paper's choice."


def _fit_config_option(path: Path | None, seed: int | None = None):
    from pipeline.fit_config import load_fit_config, paper_fit_config

    config = paper_fit_config() if path is None else load_fit_config(path)
    return config if seed is None else config.with_restart(seed=seed)


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


@app.command("identify")
@user_errors
def identify_cmd(
    runs: list[Path] = typer.Argument(..., help="Recordings (HDF5) to fit, e.g. the paper's three step runs."),
    out: Path = typer.Option(..., "--out", help="Fitted parameter set to write (TOML, the keys of configs/params/paper.toml)."),
    init: Path = typer.Option(None, "--init", help="Start parameter set (TOML); default: the paper's values."),
    fit: Path = typer.Option(None, "--fit", help=FIT_HELP),
    seed: int = typer.Option(None, "--seed", help="Seed of the bootstrap resamples (overrides the fit config)."),
    report: Path = typer.Option(None, "--report", help="Directory for Fig. 2 (fit.png), Fig. 3 (restarts.png) and identify.json."),
    checkpoint: Path = typer.Option(None, "--checkpoint", help="Checkpoint prefix; default: OUT.checkpoint (one JSON per stage)."),
    resume: bool = typer.Option(False, "--resume", help="Continue from the checkpoints of a stopped fit."),
    force: bool = typer.Option(False, "--force", help="Overwrite the output and start over existing checkpoints."),
):
    """Fit the model to recordings: F_O of Eq. 8, Nelder-Mead with bootstrap restarting, two stages (paper Sect. 3)."""
    from model.params import save_params
    from pipeline.identify import identify, load_runs, result_header, write_report

    if out.exists() and not force:
        raise RigError("exists; pass --force to overwrite", path=out)
    config = _fit_config_option(fit, seed)
    start = load_params_option(init)
    recordings = load_runs(runs, config)
    for run in recordings:
        for note in (f"profile from {run.profile_rule}, initial state from {run.initial_rule}",) + run.notes:
            typer.echo(f"{run.source}: {note}")

    def show(p):
        pr = p.progress
        typer.echo(f"stage {p.stage}/{p.n_stages} ({p.stage_name}) round {pr.round}/{pr.n_rounds}  "
                   f"best F_O {pr.f_best:.6g}  elapsed {_duration(pr.elapsed_s)}  "
                   f"stage left ~{_duration(pr.eta_s)}")

    prefix = checkpoint if checkpoint is not None else out.with_name(out.name + ".checkpoint")
    result = identify(recordings, start, config, checkpoint=prefix, resume=resume, force=force, progress=show)
    save_params(result.params, out, header=result_header(result), force=True)
    sens = result.sensitivity
    typer.echo(f"{'parameter':<24} {'start':>11} {'fitted':>11} {'bootstrap':>10} {'std.err.':>9}")
    for k, name in enumerate(result.names):
        flag = "  not determined" if name in sens.undetermined else ""
        typer.echo(f"{name:<24} {result.initial[k]:>11.4g} {result.values[k]:>11.4g} "
                   f"{result.spread_rel[k]:>9.2%} {sens.rse[k]:>9.2%}{flag}")
    if result.polish is not None:
        pol = result.polish
        typer.echo(f"least-squares polish: F_O {pol.f_start:.6g} -> {pol.f:.6g} "
                   f"({'kept' if pol.accepted else 'not kept'}; {pol.iterations} Jacobians, {_duration(pol.seconds)})")
    typer.echo(f"F_O = {result.f:.6g}; singular values of the Jacobian: "
               + ", ".join(f"{v:.3g}" for v in sens.singular_values))
    if sens.undetermined:
        typer.echo(f"not determined by these data (95 % interval wider than +-{sens.rse_limit:.0%}): "
                   + ", ".join(sens.undetermined))
    if report is not None:
        for path in write_report(result, recordings, report, force=force):
            typer.echo(f"wrote {path}")
    typer.echo(f"wrote {out} ({_duration(result.seconds)})")


@app.command("compare")
@user_errors
def compare_cmd(
    run: Path = typer.Argument(..., help="Recording (HDF5) to compare with its simulation."),
    params: Path = typer.Option(None, "--params", help=PARAMS_HELP),
    fit: Path = typer.Option(None, "--fit", help=FIT_HELP + " (for T_f, the weights and the grid)"),
    transient: float = typer.Option(20.0, "--transient", help="Seconds left out of K, spectra, sections and mean speed."),
    out: Path = typer.Option(None, "--out", help="JSON file of the numbers; default: RUN-stem.compare.json here."),
    report: Path = typer.Option(None, "--report", help="Directory for the figures."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing output files."),
):
    """Simulate a recorded run and put the simulation beside it: residuals, phase portraits, spectra, 0-1 test."""
    from pipeline.compare import compare, plot_comparison, save_comparison
    from pipeline.identify import load_runs

    out = out if out is not None else Path(f"{run.stem}.compare.json")
    if out.exists() and not force:
        raise RigError("exists; pass --force to overwrite", path=out)
    config = _fit_config_option(fit)
    (recording,) = load_runs([run], config)
    result = compare(recording, load_params_option(params), config, transient_s=transient)
    typer.echo(f"{run}: F_O = {result.F_O:.4g}, RMS residual phi {result.rms_phi_rad:.4g} rad, "
               f"omega_f {result.rms_omega_rad_s:.4g} rad/s (first {result.short_s:g} s: "
               f"{result.rms_phi_short_rad:.4g} rad, {result.rms_omega_short_rad_s:.4g} rad/s)")
    typer.echo(f"{'':<48} {'recording':>12} {'simulation':>12}")
    for name, a, b in result.table():
        typer.echo(f"{name:<48} {a:>12} {b:>12}")
    typer.echo(f"predictable for {result.predictability_s:.3g} s (simulations one encoder count apart in phi_0); "
               f"{'chaotic: compare the statistics, not the residuals' if result.chaotic else 'not chaotic over this run'}")
    typer.echo(f"spectral distance {result.spectral_distance_db:.3g} dB; section points, KS statistic: "
               f"phi {result.sections_ks_phi:.3f}, phi_dot {result.sections_ks_phi_dot:.3f}")
    for note in result.notes:
        typer.echo(f"note: {note}")
    save_comparison(result, out, force=force)
    typer.echo(f"wrote {out}")
    if report is not None:
        report.mkdir(parents=True, exist_ok=True)
        for path in plot_comparison(result, report, force=force):
            typer.echo(f"wrote {path}")


if __name__ == "__main__":
    app()
