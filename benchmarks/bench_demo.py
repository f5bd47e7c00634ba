"""`rig demo`'s outcome for every effect it can hide, and for none: the main job, end to end.

Each case is the demo as a user runs it (``rig.demo.run_demo``: three runs through
the simulated rig's serial devices, the identification, the diagnosis), one
after another in a fresh directory. The output is a line per case: the
outcome ("right": the causes named are the effects hidden; "undecided": no
wrong cause named, the hidden one among those tied; "wrong"), the headline
magnitude found against the hidden one, in standard errors, the held-out gain
and z, and the minutes it took.

    python benchmarks/bench_demo.py                       # every effect and none, 20 s runs at 2 x
    python benchmarks/bench_demo.py --effects none,air-drag --duration 12
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.effects import effect_by_name  # noqa: E402
from rig.demo import DEMO_EFFECTS, run_demo  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--effects", default=",".join(["none", *sorted(DEMO_EFFECTS)]),
                    help="comma-separated effects to hide, one demo each ('none': nothing hidden)")
    ap.add_argument("--duration", type=float, default=20.0, help="length of each run, s")
    ap.add_argument("--speed", type=float, default=2.0, help="the simulated rig's time per wall time")
    args = ap.parse_args()
    names = [e.strip() for e in args.effects.split(",") if e.strip()]
    print(f"rig demo, {args.duration:g} s runs at {args.speed:g} x, {len(names)} cases")
    counts = {"right": 0, "undecided": 0, "wrong": 0}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            t = time.perf_counter()
            res = run_demo(Path(tmp) / name, effect=name, duration_s=args.duration, speed=args.speed,
                           say=lambda text: None)
            minutes = (time.perf_counter() - t) / 60.0
            counts[res.outcome] += 1
            d = res.diagnosis
            found = ", ".join(c["name"] for c in d["causes"]) or "none"
            line = f"{name:22s} {res.outcome:9s} found {found}"
            if name != "none" and d["causes"] and d["causes"][0]["name"] == name:
                c = d["causes"][0]
                head = effect_by_name(name).headline
                true = DEMO_EFFECTS[name][head]
                off = (c["magnitude"] - true) / c["magnitude_se"] if c["magnitude_se"] else float("nan")
                line += (f"; {head} {c['magnitude']:.4g} +- {c['magnitude_se']:.2g} (true {true:g}, {off:+.1f} SE, "
                         f"{100 * (c['magnitude'] / true - 1):+.1f} %); held-out gain {c['gain_percent']:.1f} %, "
                         f"z {c['z']:.1f}")
            if d.get("ambiguous"):
                line += f"; tied: {', '.join(d['ambiguous'])}"
            print(f"{line}; {minutes:.1f} min", flush=True)
    print(f"right {counts['right']}, undecided {counts['undecided']}, wrong {counts['wrong']} of {len(names)}")


if __name__ == "__main__":
    main()
