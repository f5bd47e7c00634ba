"""Host CPU load of a 3.124 kHz acquisition: rig.acquire.acquire against the simulated rig in a child process.

Run: python benchmarks/bench_acquire.py [--seconds 15] [--rate 3124]

The simulated rig (the model, the encoder frames, the supply) runs in a child process
(rig.simdevice.SimRigProcess), so its CPU is not the host's. The parent reports its
own CPU time (getrusage, all threads: the reader thread and its parser, the raw log,
the HDF5 writer and its flushes, the profile and the supply polling) as a share of
one core, for:

- baseline: the bare driver (EncoderDevice streaming and parsing, nothing written),
  measured in the same run;
- acquire: the whole acquisition, quiet (stdout not a terminal);
- acquire + display: with the live display rendered 4 times a second (to a
  discarded terminal console, so the rendering is paid for but not shown).

The child's CPU (from /proc) is printed for reference. Wall-clock real time: each
part takes --seconds.
"""
from __future__ import annotations

import argparse
import io
import os
import resource
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from model.voltage import VoltageProfile  # noqa: E402
from rig.acquire import acquire  # noqa: E402
from rig.config import load_rig_config  # noqa: E402
from rig.devices import EncoderDevice  # noqa: E402
from rig.simdevice import SimRigProcess  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _child_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _with_sim(cfg, rate_hz, body):
    """Run body(cfg with the simulated rig's ports) -> (host cpu s, wall s, frames); add the child's CPU."""
    with SimRigProcess(theta_axis=cfg.encoder.theta, phi_axis=cfg.encoder.phi, rate_hz=rate_hz,
                       baud=cfg.encoder.baud, polarity=cfg.supply.polarity) as sim:
        sim_cfg = replace(cfg, encoder=replace(cfg.encoder, port=sim.encoder_path, rate_hz=rate_hz),
                          supply=replace(cfg.supply, port=sim.supply_path))
        child0 = _child_cpu_s(sim._proc.pid)
        cpu, wall, frames = body(sim_cfg)
        child = _child_cpu_s(sim._proc.pid) - child0
    return cpu, wall, frames, child


def _bare(seconds):
    def body(cfg):
        n = 0
        with EncoderDevice(cfg.encoder) as enc:
            enc.start()
            cpu0, wall0 = _cpu_s(), time.monotonic()
            while time.monotonic() < wall0 + seconds:
                c = enc.read_chunk(timeout_s=0.5)
                n += len(c.frames) if c is not None else 0
            cpu, wall = _cpu_s() - cpu0, time.monotonic() - wall0
            enc.stop()
        return cpu, wall, n
    return body


def _acquire(seconds, tmp, name, on_status=None):
    def body(cfg):
        cpu0, wall0 = _cpu_s(), time.monotonic()
        r = acquire(cfg, VoltageProfile.step(-9.0), seconds - cfg.acquisition.lead_in_s, Path(tmp) / name,
                    on_status=on_status)
        assert r.status == "complete", r.message
        return _cpu_s() - cpu0, time.monotonic() - wall0, r.n_samples
    return body


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="length of each part, s (real time)")
    ap.add_argument("--rate", type=float, default=3124.0, help="sample rate, Hz")
    args = ap.parse_args()
    cfg = load_rig_config(REPO / "rig" / "rig.toml")
    if args.rate > 3950:
        cfg = replace(cfg, encoder=replace(cfg.encoder, baud=2_000_000))

    from rich.console import Console

    from rig.live import render

    console = Console(file=io.StringIO(), force_terminal=True, width=100)

    def display(status):
        console.print(render(status))
        console.file.seek(0)
        console.file.truncate()

    with tempfile.TemporaryDirectory() as tmp:
        rows = [("baseline: bare driver", _with_sim(cfg, args.rate, _bare(args.seconds))),
                ("acquire", _with_sim(cfg, args.rate, _acquire(args.seconds, tmp, "a.h5"))),
                ("acquire + display", _with_sim(cfg, args.rate, _acquire(args.seconds, tmp, "b.h5", display)))]
    base = rows[0][1][0] / rows[0][1][1]
    print(f"{args.rate:g} Hz, {args.seconds:g} s each, host CPU as a share of one core (all threads)")
    print(f"{'':>24} {'frames':>8} {'host CPU':>9} {'x baseline':>10} {'sim child':>10}")
    for label, (cpu, wall, frames, child) in rows:
        print(f"{label:>24} {frames:8d} {100 * cpu / wall:8.1f}% {cpu / wall / base:10.2f} {100 * child / wall:9.1f}%")


if __name__ == "__main__":
    main()
