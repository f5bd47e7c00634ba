"""CPU load of receiving a 3.124 kHz stream: EncoderDevice (reader thread + vectorised parser).

Run: python benchmarks/bench_stream.py [--seconds 10] [--rate 3124]

The simulated rig runs in a child process (so its CPU does not count); the parent
opens the encoder port, streams for the given time and reports its own CPU time
(all threads, from getrusage) as a share of one core. Baseline in the same run: the
CPU time the plain per-frame parser (bench_parser.NaiveParser) needs for the same
bytes, i.e. what parsing alone would cost the reader thread without numpy.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from benchmarks.bench_parser import NaiveParser  # noqa: E402
from rig.config import EncoderAxis, EncoderConfig  # noqa: E402
from rig.devices import EncoderDevice  # noqa: E402
from rig.protocol import Frames  # noqa: E402


class _TurningPlant:
    """A crank turning at -9 rad/s and a pendulum swinging at 7.6 rad/s: cheap, no model."""

    def advance(self, t_s, u_V):
        return -9.0 * t_s, 0.3 * np.sin(7.6 * t_s)


def _serve(conn, rate_hz):
    from rig.simdevice import SimRig

    with SimRig(_TurningPlant(), rate_hz=rate_hz, baud=2_000_000) as sim:
        conn.send(sim.encoder_path)
        conn.recv()  # until the parent is done


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="streaming time, s")
    ap.add_argument("--rate", type=float, default=3124.0, help="sample rate, Hz")
    args = ap.parse_args()
    parent, child = mp.Pipe()
    proc = mp.get_context("fork").Process(target=_serve, args=(child, args.rate), daemon=True)
    proc.start()
    path = parent.recv()
    cfg = EncoderConfig(port=path, theta=EncoderAxis(4000), phi=EncoderAxis(4000), baud=2_000_000, rate_hz=args.rate)
    chunks = []
    with EncoderDevice(cfg) as enc:
        enc.start()
        cpu0, wall0 = _cpu_s(), time.monotonic()
        deadline = wall0 + args.seconds
        while time.monotonic() < deadline:
            c = enc.read_chunk(timeout_s=0.5)
            if c is not None:
                chunks.append(c)
        cpu, wall = _cpu_s() - cpu0, time.monotonic() - wall0
        enc.stop()
    parent.send("done")
    proc.join(timeout=5)
    f = Frames.concat([c.frames for c in chunks])
    raw = b"".join(c.raw for c in chunks)
    t = time.process_time()
    naive = NaiveParser(1e6, args.rate)
    for c in chunks:
        naive.feed(c.raw)
    naive_cpu = time.process_time() - t
    sizes = [len(c.frames) for c in chunks]
    print(f"streamed {len(f)} frames ({len(raw)} bytes) in {wall:.1f} s: {len(f) / wall:.0f} frames/s,"
          f" lost {f.counts.lost_frames}, chunks of median {int(np.median(sizes))} frames")
    print(f"host CPU (reader thread, vectorised parser, queue): {cpu:.3f} s = {100 * cpu / wall:.1f} % of one core")
    print(f"baseline, per-frame Python parser on the same chunks: {naive_cpu:.3f} s = {100 * naive_cpu / wall:.1f} %"
          f" of one core for parsing alone")


if __name__ == "__main__":
    main()
