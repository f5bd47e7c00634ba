"""The `rig` command line: one thin command per job, each calling one library function."""
from __future__ import annotations

import os
import sys
import time
from contextlib import contextmanager
from functools import wraps
from pathlib import Path
from typing import Optional

import typer

from model.errors import RigError
from model.files import refuse_existing

EXIT_CODES_HELP = (
    "Exit codes: 0 done; 2 bad input (a file, a field or an option: one red line says which; an output that "
    "exists, without --force); 3 acquisition: the encoder's stream was lost or stalled; 4 acquisition: a device "
    "error, or the supply not confirmed at 0 V; 130 interrupted (Ctrl-C, SIGTERM, or stop() from Python), 0 V "
    "and output off. Anything else is a bug: please report it."
)

app = typer.Typer(
    help="Lab software for the DC-motor-driven pendulum on a slider-crank.",
    epilog=EXIT_CODES_HELP,
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
)


def flag(name: str, **kw):
    """A boolean option that takes no value (shown without one in the help)."""
    return typer.Option(False, name, metavar="", **kw)


JSON_HELP = " ('-': to standard output, the other lines then go to standard error)."


def _say_for(json_path):
    """typer.echo, to standard error when the JSON goes to standard output (--json -), so that stdout is JSON alone."""
    from pipeline.data.reports import is_stdout

    err = is_stdout(json_path)
    return lambda text="": typer.echo(text, err=err)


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


# Who, what and why of a run (acquire, simulate, import): recorded in its metadata, shown by `rig info`.
OPERATOR_OPTION = typer.Option("", "--operator", help="Who made the run (recorded in it, shown by `rig info`).")
SAMPLE_OPTION = typer.Option("", "--sample", help="What was on the rig or simulated: a pendulum, a build, a variant.")
NOTE_OPTION = typer.Option("", "--note", help="Why the run was made, or anything worth knowing about it.")
TAG_OPTION = typer.Option(None, "--tag", help="A word to find the run by; repeat for several tags.")


def _run_notes(operator: str, sample: str, note: str, tags: list[str] | None):
    """The RunNotes of --operator, --sample, --note and --tag (RigError for an empty tag)."""
    from pipeline.data.recording import RunNotes

    return RunNotes(operator, sample, note, tuple(tags or ()))


@app.command("import")
@user_errors
def import_cmd(
    csv_path: Path = typer.Argument(..., help="CSV file with the columns time_s,theta_rad,phi_rad,voltage_V."),
    out: Path = typer.Argument(..., help="HDF5 recording to write."),
    counts_per_rev: str = typer.Option(
        None, "--counts-per-rev",
        help="The encoders' resolution: one value for both, or THETA,PHI. Without it the step is found in the "
             "data (and said)."),
    force: bool = flag("--force", help="Overwrite an existing output file."),
    operator: str = OPERATOR_OPTION,
    sample: str = SAMPLE_OPTION,
    note: str = NOTE_OPTION,
    tags: Optional[list[str]] = TAG_OPTION,
):
    """Import a CSV file (time_s,theta_rad,phi_rad,voltage_V) as an HDF5 recording."""
    import dataclasses
    import math

    from pipeline.data.noise import detect_step
    from pipeline.data.recording import import_csv, write_recording

    encoder = _counts_option(counts_per_rev) if counts_per_rev is not None else None
    notes = _run_notes(operator, sample, note, tags)
    refuse_existing(out, force)
    rec = import_csv(csv_path, run_notes=notes)
    if encoder is not None:
        rec = dataclasses.replace(rec, meta=dataclasses.replace(rec.meta, encoder=encoder))
    write_recording(out, rec, force=force)
    typer.echo(f"wrote {out}: {len(rec)} samples")
    if encoder is None:
        for name, x in (("theta", rec.theta_rad), ("phi", rec.phi_rad)):
            step = detect_step(x)
            typer.echo(f"{name}: quantised, step {step:.4g} rad = 2 pi / {2 * math.pi / step:.6g} "
                       "(found in the data; --counts-per-rev states it)" if step else
                       f"{name}: not on a lattice of steps (unquantised, or noise after the encoder)")


def _counts_option(text: str):
    """--counts-per-rev: one positive integer, or two separated by a comma."""
    from pipeline.data.recording import EncoderResolution

    parts = [p.strip() for p in text.split(",")]
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (1, 2) or min(values) <= 0:
        raise RigError(f"must be a positive integer or THETA,PHI (two of them), got {text!r}",
                       field="--counts-per-rev")
    return EncoderResolution(values[0], values[-1])


@app.command("export")
@user_errors
def export_cmd(
    recording: Path = typer.Argument(..., help="HDF5 recording to read."),
    csv_path: Path = typer.Argument(..., help="CSV file to write."),
    force: bool = flag("--force", help="Overwrite an existing output file."),
):
    """Export an HDF5 recording as CSV (time_s,theta_rad,phi_rad,voltage_V)."""
    from pipeline.data.recording import export_csv, read_recording

    rec = read_recording(recording)
    export_csv(rec, csv_path, force=force)
    typer.echo(f"wrote {csv_path}: {len(rec)} samples")


def load_params_option(path: Path | None):
    """The parameter set of --params, or the paper's."""
    from model.params import load_params, paper_params

    return paper_params() if path is None else load_params(path)


PARAMS_HELP = "Parameter set (TOML, the layout of model/paper.toml); default: the paper's."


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
    force: bool = flag("--force", help="Overwrite an existing output file."),
    operator: str = OPERATOR_OPTION,
    sample: str = SAMPLE_OPTION,
    note: str = NOTE_OPTION,
    tags: Optional[list[str]] = TAG_OPTION,
):
    """Simulate the model and write the run as a recording."""
    import dataclasses

    from model.voltage import load_profile
    from pipeline.data.recording import EncoderResolution, write_recording
    from pipeline.data.simulation import simulate_recording

    notes = _run_notes(operator, sample, note, tags)  # a bad tag is refused before the computation
    refuse_existing(out, force)  # before the long computation; the writer refuses too
    _check_sample_count(duration, rate)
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
    rec = dataclasses.replace(rec, meta=rec.meta.with_notes(notes))
    write_recording(out, rec, force=force)
    speed = (rec.theta_rad[-1] - rec.theta_rad[len(rec) // 2]) / (rec.time_s[-1] - rec.time_s[len(rec) // 2])
    typer.echo(f"wrote {out}: {duration:g} s at {rate:g} Hz ({len(rec)} samples); "
               f"mean crank speed over the second half {speed:.3f} rad/s")


# float64 values held per sample while a simulation becomes a recording: the
# integrator's state and output (t, 4 states, u) and the recording's copies
_BYTES_PER_SAMPLE = 16 * 8


def _check_sample_count(duration_s: float, rate_hz: float) -> None:
    """RigError before anything is allocated if the samples of a simulation would not fit in memory."""
    import math

    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise RigError(f"must be a positive number of Hz, got {rate_hz:g}", field="--rate")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise RigError(f"must be a positive number of s, got {duration_s:g}", field="--duration")
    n = duration_s * rate_hz + 1
    try:
        free = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not on Linux: assume 4 GiB
        free = 4 << 30
    if n * _BYTES_PER_SAMPLE > free:
        raise RigError(f"{n:.3g} samples ({duration_s:g} s at {rate_hz:g} Hz) need about "
                       f"{n * _BYTES_PER_SAMPLE / 2**30:.3g} GiB of memory, {free / 2**30:.3g} GiB are free; "
                       f"lower --rate or --duration", field="--rate")


def _serve(rig, *lines: str) -> None:
    """Run a simulated or replayed rig: print its two ports (and lines), serve until Ctrl-C or its error."""
    with rig:
        typer.echo(f"encoder: {rig.encoder_path}")
        typer.echo(f"supply:  {rig.supply_path}")
        for line in lines:
            typer.echo(line)
        sys.stdout.flush()
        try:
            while rig.error is None:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass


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
    _serve(sim)


def _stderr_line(text: str) -> None:
    """One line on stderr with os.write: safe from a signal handler."""
    os.write(2, (text + "\n").encode(errors="replace"))


@app.command("acquire")
@user_errors
def acquire_cmd(
    out: Path = typer.Option(..., "--out", help="HDF5 recording to write; its raw log goes beside it (OUT.raw)."),
    config: Optional[Path] = typer.Option(None, "--config", help="Rig config: ports, encoders, limits "
                                          "(default: $RIG_CONFIG, else the user's, see `rig config show`; "
                                          "--sim falls back to the shipped template)."),
    voltage: float = typer.Option(-9.0, "--u0", "--voltage", help="Step voltage u0 in V (ignored with --profile; "
                                  "--voltage is the old name)."),
    profile: Optional[Path] = typer.Option(None, "--profile", help="Voltage profile TOML (examples/profiles/)."),
    duration: float = typer.Option(60.0, "--duration", help="Length of the profile in s (after the lead-in)."),
    force: bool = flag("--force", help="Overwrite an existing recording and raw log."),
    dry_run: bool = flag("--dry-run", help="Check config, profile and devices; switch nothing on."),
    sim: bool = flag("--sim", help="Use the built-in simulated rig (no ports needed)."),
    params: Optional[Path] = typer.Option(None, "--params", help="With --sim: the simulated rig's parameter TOML "
                                          "(may switch on effects of model/effects.py)."),
    speed: float = typer.Option(1.0, "--speed", help="With --sim: device time per wall time."),
    reveal_params: bool = flag("--reveal-params", help="With --sim: record the parameters in the "
                                       "recording (default: kept out, in OUT.truth.toml)."),
    operator: str = OPERATOR_OPTION,
    sample: str = SAMPLE_OPTION,
    note: str = NOTE_OPTION,
    tags: Optional[list[str]] = TAG_OPTION,
):
    """Record a run: supply on, voltage profile, both encoders; then 0 V and output off."""
    import signal
    import traceback

    from model.voltage import VoltageProfile, load_profile
    from rig import acquire as acq
    from rig.config import load_rig_config, toml_tables
    from rig.config_lookup import find_rig_config
    from rig.live import LiveDisplay

    if not sim and (params is not None or reveal_params or speed != 1.0):
        raise RigError("--params, --speed and --reveal-params apply only with --sim", field="--sim")
    notes = _run_notes(operator, sample, note, tags)
    choice = find_rig_config(config, template_allowed=sim)
    config = choice.path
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
        typer.echo(f"rig config: {choice.describe()}: ok; profile {plan.profile.min_V:g} .. {plan.profile.max_V:g} V within "
                   f"{cfg.supply.u_min_V:g} .. {cfg.supply.u_max_V:g} V; {plan.lead_in_s:g} s lead-in + "
                   f"{plan.duration_s:g} s")
        typer.echo(f"encoder: {report.encoder.identity} (protocol {report.encoder.version[0]}."
                   f"{report.encoder.version[1]}, {report.encoder.counts_per_rev[0]}/{report.encoder.counts_per_rev[1]}"
                   f" counts/rev, {report.encoder.rate_hz:g} Hz)")
        typer.echo(f"supply:  {report.supply_identity}")
        for warning in report.encoder.warnings:
            typer.secho(f"warning: {warning}", fg=typer.colors.YELLOW, err=True)
        typer.echo("dry run: nothing was switched on")
        return
    typer.echo(f"recording to {out} (raw log {acq.rawlog_path(out)}); Ctrl-C stops safely")
    typer.echo(f"rig config: {choice.describe()}")
    sys.stdout.flush()
    # which file the limits came from, for whoever reads the recording later
    used = toml_tables([("run.config", {"file": str(choice.path), "origin": choice.origin})])
    kw = dict(force=force, notify=_stderr_line, restore_signals=False, notes_toml=used, run_notes=notes)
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
    force: bool = flag("--force", help="Overwrite an existing recording."),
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
    _serve(rig, f"replaying {rig.n_samples} samples at {rig.rate_hz:g} Hz x {speed:g} after START")


FIT_HELP = "Fit config (TOML, the layout of pipeline/fit/fit.toml); default: the paper's choice."


def _fit_config_option(path: Path | None, seed: int | None = None):
    from pipeline.fit.config import load_fit_config, paper_fit_config

    config = paper_fit_config() if path is None else load_fit_config(path)
    return config if seed is None else config.with_restart(seed=seed)


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


@app.command("identify")
@user_errors
def identify_cmd(
    runs: list[Path] = typer.Argument(..., help="Recordings (HDF5) to fit, e.g. the paper's three step runs."),
    out: Path = typer.Option(..., "--out", help="Fitted parameter set to write (TOML, the keys of model/paper.toml)."),
    init: Path = typer.Option(None, "--init", help="Start parameter set (TOML); default: the paper's values."),
    fit: Path = typer.Option(None, "--fit", help=FIT_HELP),
    seed: int = typer.Option(None, "--seed", help="Seed of the bootstrap resamples (overrides the fit config)."),
    report: Path = typer.Option(None, "--report", help="Directory for Fig. 2 (fit.png), Fig. 3 (restarts.png) and identify.json."),
    json_path: Path = typer.Option(None, "--json", help="Write the numbers (identify.json's) here too" + JSON_HELP),
    checkpoint: Path = typer.Option(None, "--checkpoint", help="Checkpoint prefix; default: OUT.checkpoint (one JSON per stage)."),
    resume: bool = flag("--resume", help="Continue from the checkpoints of a stopped fit."),
    force: bool = flag("--force", help="Overwrite the output and start over existing checkpoints."),
):
    """Fit the model to recordings: F_O of Eq. 8, Nelder-Mead with bootstrap restarting, two stages (paper Sect. 3)."""
    from model.params import save_params
    from pipeline.data.runs import load_runs
    from pipeline.data.reports import write_json
    from pipeline.fit.identify import identify, result_header, result_summary, write_report

    say = _say_for(json_path)
    refuse_existing(out, force)  # before the long computation; the writers refuse too
    _refuse_existing([json_path], force)
    config = _fit_config_option(fit, seed)
    start = load_params_option(init)
    recordings = load_runs(runs, config)
    for run in recordings:
        for note in (f"profile from {run.profile_rule}, initial state from {run.initial_rule}",) + run.notes:
            say(f"{run.source}: {note}")

    def show(p):
        pr = p.progress
        say(f"stage {p.stage}/{p.n_stages} ({p.stage_name}) round {pr.round}/{pr.n_rounds}  "
                   f"best F_O {pr.f_best:.6g}  elapsed {_duration(pr.elapsed_s)}  "
                   f"stage left ~{_duration(pr.eta_s)}")

    prefix = checkpoint if checkpoint is not None else out.with_name(out.name + ".checkpoint")
    result = identify(recordings, start, config, checkpoint=prefix, resume=resume, force=force, progress=show)
    save_params(result.params, out, header=result_header(result), force=True)
    sens = result.sensitivity
    say(f"{'parameter':<24} {'start':>11} {'fitted':>11} {'bootstrap':>10} {'std.err.':>9}")
    for k, name in enumerate(result.names):
        mark = "  not determined" if name in sens.undetermined else ""
        say(f"{name:<24} {result.initial[k]:>11.4g} {result.values[k]:>11.4g} "
                   f"{result.spread_rel[k]:>9.2%} {sens.rse[k]:>9.2%}{mark}")
    if result.polish is not None:
        pol = result.polish
        say(f"least-squares polish: F_O {pol.f_start:.6g} -> {pol.f:.6g} "
                   f"({'kept' if pol.accepted else 'not kept'}; {pol.iterations} Jacobians, {_duration(pol.seconds)})")
    say(f"F_O = {result.f:.6g}; singular values of the Jacobian: "
               + ", ".join(f"{v:.3g}" for v in sens.singular_values))
    if sens.undetermined:
        say(f"not determined by these data (95 % interval wider than +-{sens.rse_limit:.0%}): "
                   + ", ".join(sens.undetermined))
    if report is not None:
        for path in write_report(result, recordings, report, force=force):
            say(f"wrote {path}")
    if json_path is not None:
        write_json(json_path, result_summary(result), force=force)
        say(f"wrote {json_path}")
    say(f"wrote {out} ({_duration(result.seconds)})")


@app.command("diagnose")
@user_errors
def diagnose_cmd(
    runs: list[Path] = typer.Argument(..., help="Recordings (HDF5) to diagnose: two or more, e.g. the paper's three runs."),
    params: Path = typer.Option(None, "--params", help="Where the model starts (TOML, e.g. the output of rig identify); "
                                "default: the paper's values. The diagnosis refits it first."),
    out: Path = typer.Option(Path("diagnosis"), "--out", help="Directory for the figures, extended.toml and report.json."),
    json_path: Path = typer.Option(None, "--json", help="Write the JSON report here (default: OUT/report.json)"
                                   + JSON_HELP),
    fit: Path = typer.Option(None, "--fit", help=FIT_HELP),
    candidates: str = typer.Option(None, "--candidates", help="Comma-separated effects to consider (default: the whole "
                                   "catalogue, model/effects.py)."),
    refit: int = typer.Option(3, "--refit", help="Leading candidates (by residual signature) refitted and validated."),
    max_causes: int = typer.Option(3, "--max-causes", min=1,
                                   help="Causes named one after another at most (each round starts from the "
                                        "model with the causes before it)."),
    force: bool = flag("--force", help="Overwrite an existing report."),
):
    """Say what the model gets wrong on the runs, which effect is missing, and what adding it gains."""
    from pipeline.data.reports import is_stdout
    from pipeline.data.runs import load_runs
    from pipeline.diagnosis.diagnose import DiagnoseSettings, diagnose
    from pipeline.diagnosis.report import summary_lines, write_report

    say = _say_for(json_path)
    for p in ([] if is_stdout(json_path) else [json_path or out / "report.json"]) + [out / "extended.toml"]:
        refuse_existing(p, force)  # before the long computation; the writer refuses too
    config = _fit_config_option(fit, None)
    start = load_params_option(params)
    recordings = load_runs(runs, config)
    names = tuple(c.strip() for c in candidates.split(",")) if candidates else None
    settings = DiagnoseSettings(candidates=names, refit=refit, max_causes=max_causes)
    t0 = time.perf_counter()
    result = diagnose(recordings, start, config, settings,
                      progress=lambda text: say(f"[{_duration(time.perf_counter() - t0)}] {text}"))
    for line in summary_lines(result):
        say(line)
    data = write_report(result, out, json_path=json_path, force=force)
    say(f"wrote {out}/ (figures, extended.toml, report) and {json_path or out / 'report.json'}; "
        f"extended parameter set: {data['params_file']} ({_duration(time.perf_counter() - t0)})")


@app.command("design")
@user_errors
def design_cmd(
    runs: list[Path] = typer.Argument(..., help="The recordings (HDF5) so far, e.g. the paper's three runs."),
    params: Path = typer.Option(None, "--params", help="The model fitted to them (TOML, e.g. rig identify's); "
                                "default: the paper's values."),
    report: Path = typer.Option(None, "--report", help="A diagnosis's report.json: propose the run that tells its "
                                "tied candidates apart (or its two best)."),
    target: str = typer.Option(None, "--target", help="Parameters to pin, comma-separated (e.g. I_b): propose the "
                               "run after which their standard errors are smallest. Default without --report: "
                               "those the runs do not determine."),
    duration: float = typer.Option(60.0, "--duration", help="Length of the proposed run in s (after the lead-in)."),
    config: Optional[Path] = typer.Option(None, "--config", help="Rig config whose limits bound the profile "
                                          "(voltage range, slew rate); default as for acquire, else the template."),
    fit: Path = typer.Option(None, "--fit", help=FIT_HELP),
    families: str = typer.Option(None, "--families", help="Profile families to search, comma-separated (step, "
                                 "two-levels, ramp, levels, sine); default: all."),
    budget: int = typer.Option(16, "--budget", min=3, help="Profiles evaluated per family at most."),
    late_ms: float = typer.Option(5.0, "--late-ms", min=0.0, help="How much later than recorded a command may "
                                  "reach the motor, in ms: a predicted run is judged only as far as commands that "
                                  "late would leave it unchanged (0: exact commands)."),
    out: Path = typer.Option(..., "--out", help="Profile TOML to write (rig acquire --profile takes it)."),
    json_path: Path = typer.Option(None, "--json", help="The numbers; default: OUT with .json" + JSON_HELP),
    plot: Path = typer.Option(None, "--plot", help="The figure; default: OUT with .png."),
    force: bool = flag("--force", help="Overwrite existing outputs."),
):
    """Propose the next run: the profile that tells competing models apart, or pins parameters."""
    from model.files import read_json, write_text
    from pipeline.data.figures import save_figure
    from pipeline.data.reports import write_json
    from pipeline.data.runs import load_runs
    from pipeline.design import (Limits, Model, competitors_from_report, design_discrimination, design_json,
                                 design_precision, pooled_need, profile_toml, undetermined)
    from pipeline.design.plots import plot_design
    from rig.config import load_rig_config
    from rig.config_lookup import find_rig_config

    json_path = json_path if json_path is not None else out.with_suffix(".json")
    plot = plot if plot is not None else out.with_suffix(".png")
    say = _say_for(json_path)
    _refuse_existing([out, json_path, plot], force)
    if report is not None and target is not None:
        raise RigError("give --report (to tell models apart) or --target (to pin parameters), not both",
                       field="--target")
    choice = find_rig_config(config, template_allowed=True)
    rig_cfg = load_rig_config(choice.path)
    cfg = _fit_config_option(fit, None)
    recordings = load_runs(runs, cfg)
    finals = [r.profile.u_V[-1] for r in recordings if r.profile.u_V[-1] != 0]
    sign = -1.0 if not finals or sum(finals) < 0 else 1.0
    limits = Limits(rig_cfg.supply.u_min_V, rig_cfg.supply.u_max_V, rig_cfg.supply.slew_V_per_s, duration, sign,
                    command_jitter_s=late_ms / 1e3)
    say(f"limits from {choice.describe()}: {limits.u_min_V:g} .. {limits.u_max_V:g} V, "
        f"{limits.slew_V_per_s:g} V/s; {duration:g} s; commands up to {late_ms:g} ms late")
    start = load_params_option(params)
    names = [f.strip() for f in families.split(",")] if families else None
    t0 = time.perf_counter()
    progress = lambda text: say(f"[{_duration(time.perf_counter() - t0)}] {text}")  # noqa: E731
    extra = {}
    if report is not None:
        data = read_json(report, "diagnosis report")
        models = competitors_from_report(data, start, cfg, str(report))
        say("telling apart: " + ", ".join(m.name for m in models if m.truth) + "; each must also beat "
            + ", ".join(m.name for m in models if not m.truth))
        result = design_discrimination(recordings, models, cfg, limits, families=names, budget=budget,
                                       progress=progress)
        say(f"proposed: {result.description}; smallest held-out z = {result.score:.3g} "
            f"(reference, {result.reference_description}: {result.reference_score:.3g})")
        for s in result.separations:
            say(f"  {s.truth} true, {s.rival} refitted: the diagnosis's held-out z on this run {s.z_paired:.3g} "
                f"(F_O integral {s.leftover:.3g} rad left of {s.raw:.3g} before its refit; the noise's "
                f"{s.noise:.3g} rad; separation z {s.z:.3g})")
        z_crit = float((data.get("rounds") or [{}])[-1].get("z_critical", data.get("z_critical", 3.09)))
        need, enough_s = pooled_need(result.score, len(recordings), z_crit, result.duration_s)
        extra = {"pooled_need_z": need, "pooled_need_duration_s": enough_s}
        if result.score < need:
            say(f"  expect it not to settle the question alone: pooled with the {len(recordings)} runs the "
                f"diagnosis needs about z = {need:.3g} from this run (z_crit {z_crit:.2f} x sqrt "
                f"{len(recordings) + 1}); this profile would reach it in about {enough_s:.0f} s "
                f"(--duration), if the runs so far add nothing")
    else:
        model = Model("fitted", start, cfg)
        if target is not None:
            targets = [t.strip() for t in target.split(",") if t.strip()]
        else:
            targets = undetermined(recordings, model)
            if not targets:
                raise RigError("the runs determine every fitted parameter: give --target or --report",
                               field="--target")
            say("not determined by the runs: " + ", ".join(targets))
        result = design_precision(recordings, model, targets, cfg, limits, families=names, budget=budget,
                                  progress=progress)
        say(f"proposed: {result.description}")
        for n, v, b, a in zip(result.precision.names, result.precision.values, result.precision.se_before,
                              result.precision.se_after):
            say(f"  {n} = {v:.4g}: standard error {b:.3g} now, {a:.3g} with the proposed run "
                f"({abs(b / v):.1%} -> {abs(a / v):.1%} of its value)")
    header = (f"Designed by pendulum-rig from {', '.join(p.name for p in runs)}; limits of {choice.path}")
    write_text(out, profile_toml(result, header), force)
    say(f"wrote {out} (rig acquire --profile {out} --duration {result.duration_s:g})")
    save_figure(plot_design(result), plot, force)
    say(f"wrote {plot}")
    write_json(json_path, {**design_json(result), **extra, "runs": [str(p) for p in runs],
                           "rig_config": str(choice.path)}, force)
    say(f"wrote {json_path} ({_duration(time.perf_counter() - t0)})")


@app.command("demo")
@user_errors
def demo_cmd(
    effect: str = typer.Option(None, "--effect", help="Effect to hide in the simulated rig (model/effects.py), several "
                               "separated by commas (guide-tilt,air-drag), or 'none'; default: one at random."),
    seed: int = typer.Option(None, "--seed", help="Seed of the random choice of effect."),
    out: Path = typer.Option(Path("demo"), "--out", help="Directory for the recordings, the fits and index.html."),
    duration: float = typer.Option(20.0, "--duration", help="Length of each run in s (the paper: 60)."),
    speed: float = typer.Option(2.0, "--speed", help="Simulated rig's time per wall time. Faster, the host's 1-2 ms "
                                "between a frame and a command become that many times more of device time, which "
                                "a diagnosis takes for an armature lag (docs/acquisition.md)."),
    rounds: int = typer.Option(2, "--rounds", help="Bootstrap rounds per identification stage (the paper: 20)."),
    max_causes: int = typer.Option(None, "--max-causes", min=1, help="Causes the diagnosis names one after another "
                                   "at most (default: as many as effects hidden, to keep the demo short; rig "
                                   "diagnose goes on until a round names none)."),
    candidates: str = typer.Option(None, "--candidates", help="Comma-separated effects the diagnosis tries "
                                   "(default: the whole catalogue; fewer is quicker)."),
    design: bool = flag("--design", help="The loop of experiment design instead: three runs at one voltage that "
                        "leave a hidden effect open, the run rig design proposes, recorded, the diagnosis on four; "
                        "then a run to pin I_b."),
    force: bool = flag("--force", help="Run again over an existing demo directory."),
):
    """The whole story on the simulated rig: hidden effect, three runs, identification, diagnosis, report."""
    from rig.demo import run_demo

    t0 = time.perf_counter()
    if design:
        from rig.demo_design import run_design_demo

        if effect is not None or max_causes is not None or candidates is not None:
            raise RigError("--design hides its own case (rig/demo_design.py): no --effect, --max-causes or "
                           "--candidates", field="--design")
        r = run_design_demo(out, duration_s=duration, speed=speed, force=force,
                            say=lambda text: typer.echo(f"[{_duration(time.perf_counter() - t0)}] {text}"))
        before = r.cause_before or ("tie " + " / ".join(r.ambiguous_before) if r.ambiguous_before else "none named")
        typer.echo(f"hidden: {r.hidden}; three runs: {before}; "
                   f"with the designed run: {r.cause_after or 'none'} ({'right' if r.right else 'wrong'}); "
                   f"open {r.page} ({_duration(time.perf_counter() - t0)})")
        return
    names = tuple(c.strip() for c in candidates.split(",")) if candidates else None
    result = run_demo(out, effect=effect, seed=seed, duration_s=duration, speed=speed, rounds=rounds,
                      max_causes=max_causes, candidates=names, force=force,
                      say=lambda text: typer.echo(f"[{_duration(time.perf_counter() - t0)}] {text}"))
    found = ", ".join(c["name"] for c in result.diagnosis["causes"]) or "none"
    typer.echo(f"hidden: {', '.join(result.effects) or 'none'} {result.truth}; found: {found} "
               f"({result.outcome}); "
               f"open {result.page} ({_duration(time.perf_counter() - t0)})")


@app.command("compare")
@user_errors
def compare_cmd(
    run: Path = typer.Argument(..., help="Recording (HDF5) to compare with its simulation."),
    params: Path = typer.Option(None, "--params", help=PARAMS_HELP),
    fit: Path = typer.Option(None, "--fit", help=FIT_HELP + " (for T_f, the weights and the grid)"),
    transient: float = typer.Option(20.0, "--transient", help="Seconds left out of K, spectra, sections and mean speed."),
    out: Path = typer.Option(None, "--json", "--out", help="JSON file of the numbers; default: RUN-stem.compare.json "
                             "here" + JSON_HELP + " --out is the old name."),
    report: Path = typer.Option(None, "--report", help="Directory for the figures."),
    force: bool = flag("--force", help="Overwrite existing output files."),
):
    """Simulate a recorded run and put the simulation beside it: residuals, phase portraits, spectra, 0-1 test."""
    from pipeline.data.figures import save_figures
    from pipeline.data.reports import is_stdout
    from pipeline.data.runs import load_runs
    from pipeline.dynamics.compare import compare, plot_comparison, save_comparison

    out = out if out is not None else Path(f"{run.stem}.compare.json")
    say = _say_for(out)
    if not is_stdout(out):
        refuse_existing(out, force)  # before the long computation; the writer refuses too
    config = _fit_config_option(fit)
    (recording,) = load_runs([run], config)
    result = compare(recording, load_params_option(params), config, transient_s=transient)
    say(f"{run}: F_O = {result.F_O:.4g}, RMS residual phi {result.rms_phi_rad:.4g} rad, "
               f"omega_f {result.rms_omega_rad_s:.4g} rad/s (first {result.short_s:g} s: "
               f"{result.rms_phi_short_rad:.4g} rad, {result.rms_omega_short_rad_s:.4g} rad/s)")
    say(f"{'':<48} {'recording':>12} {'simulation':>12}")
    for name, a, b in result.table():
        say(f"{name:<48} {a:>12} {b:>12}")
    say(f"predictable for {result.predictability_s:.3g} s (simulations one encoder count apart in phi_0); "
               f"{'chaotic: compare the statistics, not the residuals' if result.chaotic else 'not chaotic over this run'}")
    say(f"spectral distance {result.spectral_distance_db:.3g} dB; section points, KS statistic: "
               f"phi {result.sections_ks_phi:.3f}, phi_dot {result.sections_ks_phi_dot:.3f}")
    for note in result.notes:
        say(f"note: {note}")
    if report is not None:
        report.mkdir(parents=True, exist_ok=True)
        for path in save_figures(plot_comparison(result), report, force=force):
            say(f"wrote {path}")
    save_comparison(result, out, force=force)
    say(f"wrote {out}")


# ------------------------------------------------------------ nonlinear dynamics

THETA0_HELP = "Initial crank angle in rad (paper: -pi/2)."


def _refuse_existing(paths, force: bool):
    """Refuse before any long computation if an output exists (and --force is not given)."""
    from pipeline.data.reports import is_stdout

    for path in paths:
        if path is not None and not is_stdout(path):
            refuse_existing(path, force, need_dir=True)


def _print_orbit(orbit, say=typer.echo):
    s = orbit.summary()
    K = "undefined (period 1: the section series is constant)" if s["K"] is None else f"{s['K']:.3f}"
    period = "" if s["period"] is None else f", period {s['period']}"
    say(f"{s['class']}{period} (confidence {s['confidence']:.2f}); K = {K}; "
        f"mean crank speed {s['theta_dot_mean_rad_s']:.4f} rad/s over {s['revolutions']} revolutions")
    say(f"why: {s['reason']}")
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
    json_path: Path = typer.Option(None, "--json", help="Write class, period, K and the rest as JSON" + JSON_HELP),
    plot: Path = typer.Option(None, "--plot", help="Write Fig. 4 and 5 for this steady state (PNG)."),
    force: bool = flag("--force", help="Overwrite existing output files."),
):
    """The steady state at one voltage, from the paper's initial state by default."""
    from pipeline.data.figures import save_figure
    from pipeline.dynamics.plots import plot_orbit
    from pipeline.dynamics.steady import steady_orbit, write_orbit_json

    _refuse_existing([json_path, plot], force)
    if plot and not sample > 0:
        raise RigError(f"must be positive to draw the portrait and the spectrum, got {sample:g} s",
                       field="--sample")
    # sampled with or without --plot, so that the spectrum weighs in the same either way
    say = _say_for(json_path)
    orbit = steady_orbit(load_params_option(params), u0, (theta0, phi0, theta_dot0, phi_dot0),
                         transient_s=transient, revolutions=revolutions, sample_s=sample)
    _print_orbit(orbit, say)
    if plot:
        save_figure(plot_orbit(orbit.phi_rad, orbit.phi_dot_rad_s, orbit.sections, orbit.spectrum,
                               title=f"u0 = {u0:g} V after {transient:g} s: {_verdict(orbit)}"), plot, force)
        say(f"wrote {plot}")
    if json_path:
        write_orbit_json(orbit, json_path, force=force)
        say(f"wrote {json_path}")


def _verdict(orbit):
    import math

    K = f"K = {orbit.K:.2f}" if math.isfinite(orbit.K) else "K undefined"
    return f"{orbit.kind}" + (f" (period {orbit.period})" if orbit.period else "") + f", {K}"


@app.command("chaos")
@user_errors
def chaos_cmd(
    recording: Path = typer.Argument(..., help="HDF5 recording to read."),
    transient: float = typer.Option(0.0, "--transient", help="Seconds at the start to discard."),
    json_path: Path = typer.Option(None, "--json", help="Write class, period, K and the rest as JSON" + JSON_HELP),
    force: bool = flag("--force", help="Overwrite an existing JSON file."),
):
    """K of the 0-1 test and the class of the steady state in a recording."""
    from pipeline.data.recording import read_recording
    from pipeline.dynamics.steady import recording_orbit, write_orbit_json

    _refuse_existing([json_path], force)
    say = _say_for(json_path)
    orbit = recording_orbit(read_recording(recording), transient_s=transient, source=str(recording))
    _print_orbit(orbit, say)
    if json_path:
        write_orbit_json(orbit, json_path, force=force)
        say(f"wrote {json_path}")


@app.command("portrait")
@user_errors
def portrait_cmd(
    recording: Path = typer.Argument(..., help="HDF5 recording to read."),
    out: Path = typer.Option(..., "--out", help="PNG to write: phase portrait and spectrum (Fig. 4 and 5)."),
    transient: float = typer.Option(0.0, "--transient", help="Seconds at the start to discard."),
    force: bool = flag("--force", help="Overwrite an existing PNG."),
):
    """Draw the phase portrait with Poincare points and the spectrum of phi for a recording."""
    from pipeline.data.figures import save_figure
    from pipeline.dynamics.plots import plot_orbit
    from pipeline.data.recording import read_recording
    from pipeline.dynamics.steady import recording_orbit

    _refuse_existing([out], force)
    orbit = recording_orbit(read_recording(recording), transient_s=transient, source=str(recording))
    save_figure(plot_orbit(orbit.phi_rad, orbit.phi_dot_rad_s, orbit.sections, orbit.spectrum,
                           title=f"{recording.name}: {_verdict(orbit)}"), out, force)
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
    from pipeline.dynamics.bifurcation import SweepSettings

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
    sequential: bool = flag("--sequential", help="One segment: the plain sequential sweep."),
    confirm: float = typer.Option(2000.0, "--confirm", help="Seconds both runs continue where a join disagrees."),
    confirm_all: bool = flag("--confirm-all", help="Confirm every disagreement, not only at joins."),
    force: bool = flag("--force", help="Overwrite existing output files."),
):
    """Quasi-static sweep of u0 (paper Fig. 7): section points of phi, the class, period and K at each voltage."""
    from pipeline.dynamics.bifurcation import sweep, sweep_both
    from pipeline.data.figures import save_figure
    from pipeline.dynamics.plots import plot_bifurcation
    from pipeline.dynamics.sweepfile import write_sweep, write_table_csv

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
    save_figure(plot_bifurcation(sweeps), out / "bifurcation.png", force)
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
    param: str = typer.Option(..., "--param", help="Second parameter (a name of model/paper.toml, e.g. r or M_B)."),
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
    force: bool = flag("--force", help="Overwrite existing output files."),
):
    """Two-parameter map: an up-sweep of u0 for each value of a second parameter; class and K at each point."""
    from pipeline.dynamics.bifurcation import parameter_map
    from pipeline.data.figures import save_figure
    from pipeline.dynamics.plots import plot_parameter_map
    from pipeline.dynamics.sweepfile import write_map, write_table_csv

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
    save_figure(plot_parameter_map(m), targets[2], force)
    typer.echo(f"{len(vals)} x {len(m.u0_V)} points in {m.wall_s:.1f} s wall "
               f"({m.simulated_s / m.wall_s:.3g} simulated s per wall s); wrote map.h5, map.csv, map.png in {out}")


# ------------------------------------------------------------ the rig configuration

config_app = typer.Typer(help="The rig configuration: where it is looked up, the one in force, a fresh one.",
                         no_args_is_help=True)
app.add_typer(config_app, name="config")


@config_app.command("init")
@user_errors
def config_init_cmd(
    out: Optional[Path] = typer.Option(None, "--out", help="Where to write (default: the user's config directory, "
                                       "where `rig acquire` looks)."),
    force: bool = flag("--force", help="Overwrite an existing config."),
):
    """Write the shipped template (the paper's rig, default ports, +-12 V) to edit for this lab's rig."""
    from model.files import write_text
    from rig.config_lookup import TEMPLATE, user_config_path

    out = out if out is not None else user_config_path()
    write_text(out, TEMPLATE.read_text(encoding="utf-8"), force=force)
    typer.echo(f"wrote {out}: edit the ports, the encoders' directions and zeros and the supply's limits; "
               f"`rig config show` prints the config in force")


@config_app.command("show")
@user_errors
def config_show_cmd(
    config: Optional[Path] = typer.Option(None, "--config", help="Show this file (checked) instead of the lookup's."),
):
    """Print the rig config in force and where it came from (--config, $RIG_CONFIG, the user's, the template)."""
    from rig.config import load_rig_config
    from rig.config_lookup import ENV_VAR, find_rig_config, user_config_path

    choice = find_rig_config(config, template_allowed=True)
    load_rig_config(choice.path)  # a config that would not load is an error here, not at the rig
    typer.echo(f"# rig config: {choice.describe()}")
    if choice.origin == "the packaged template":
        typer.echo(f"# only --sim and rig demo use the template; for the real rig run `rig config init` "
                   f"(writes {user_config_path()}) or set {ENV_VAR}")
    typer.echo(choice.path.read_text(encoding="utf-8"), nl=False)


# ------------------------------------------------------------ what is installed, what a recording holds


def _print_version(value: bool) -> None:
    if value:
        from pipeline.data.recording import library_versions, software_version

        typer.echo(f"pendulum-rig {software_version()} ({library_versions()})")
        raise typer.Exit()


@app.callback()
def _main(
    version: bool = flag("--version", callback=_print_version, is_eager=True,
                                 help="Print the version (and those of numpy, scipy, numba, h5py) and exit."),
):
    pass


def _one_line(text: str, width: int = 100) -> str:
    flat = " ".join(line.split("#")[0].strip() for line in text.splitlines() if line.split("#")[0].strip())
    return flat if len(flat) <= width else flat[: width - 3] + "..."


@app.command("info")
@user_errors
def info_cmd(
    recording: Path = typer.Argument(..., help="HDF5 recording to describe."),
    json_path: Path = typer.Option(None, "--json", help="Write the metadata as JSON (every field, as recorded)"
                                   + JSON_HELP),
    force: bool = flag("--force", help="Overwrite an existing JSON file."),
):
    """What a recording holds: status, duration, rate, encoders, profile, metadata, lost frames and CRC failures."""
    import dataclasses
    import tomllib

    from pipeline.data.recording import read_recording
    from pipeline.data.reports import write_json

    _refuse_existing([json_path], force)
    rec = read_recording(recording)
    m = rec.meta
    duration = float(rec.time_s[-1] - rec.time_s[0]) if len(rec) else 0.0
    if json_path is not None:
        write_json(json_path, {"file": str(recording), "samples": len(rec), "duration_s": duration,
                               "raw_counts": rec.theta_counts is not None, "meta": dataclasses.asdict(m)}, force)
        if str(json_path) == "-":
            return
    rows = [
        ("status", m.status),
        ("source", m.source),
        ("samples", f"{len(rec)} over {duration:.6g} s at {m.sample_rate_hz:g} Hz (nominal)"),
        ("encoders", "none recorded" if m.encoder is None else
         f"theta {m.encoder.theta_counts_per_rev}, phi {m.encoder.phi_counts_per_rev} counts/rev"
         + ("; raw counts recorded" if rec.theta_counts is not None else "")),
        ("profile", _one_line(m.voltage_profile) or "none recorded"),
    ]
    # who, what and why, only those given; the note on one line
    rows += [(name, value) for name, value in (("operator", m.operator), ("sample", m.sample),
                                               ("note", " ".join(m.note.split())), ("tags", ", ".join(m.tags)))
             if value]
    if m.import_source:
        rows.append(("imported from", f"{m.import_source} (SHA-256 {m.import_sha256})"))
    if m.initial is not None:
        i = m.initial
        rows.append(("initial state", f"theta {i.theta_rad:.6g} rad, phi {i.phi_rad:.6g} rad, theta_dot "
                                      f"{i.theta_dot_rad_s:.6g} rad/s, phi_dot {i.phi_dot_rad_s:.6g} rad/s"))
    s = m.stats
    rows.append(("frames", "not recorded (not an acquisition)" if s is None else
                 f"{s.frames} received, {s.lost_frames} lost in {s.gaps} gaps, {s.crc_failures} CRC failures"))
    try:
        run_config = tomllib.loads(m.config).get("run", {}).get("config", {}) if m.config else {}
    except tomllib.TOMLDecodeError:
        run_config = {}
    if run_config:
        rows.append(("rig config", f"{run_config.get('file')} (from {run_config.get('origin')})"))
    rows.append(("parameters", "recorded" if m.params else "not recorded"))
    if m.devices:
        rows.append(("devices", _one_line(m.devices)))
    rows += [("created", f"{m.created_utc} by pendulum-rig {m.software_version}"),
             ("libraries", m.library_versions or "not recorded"),
             ("format", m.format_version)]
    typer.echo(f"{recording}")
    for name, value in rows:
        typer.echo(f"  {name:<14} {value}")


if __name__ == "__main__":
    app()
