"""The state of the rig at a recording's first sample, as its encoders read it.

One rule, for the acquisition (``rig.acquire`` stores it as ``meta.initial``)
and for a recording read later (``pipeline.data.runs.prepare_run`` reads it
again where an older acquisition stored a speed the encoders did not show).
"""
from __future__ import annotations

import math

import numpy as np

from pipeline.data.recording import InitialConditions

__all__ = ["INITIAL_WINDOW_S", "read_initial_state"]

INITIAL_WINDOW_S = 0.02
"""Device time from the first sample over which the initial angular velocities are fitted, s."""


def read_initial_state(time_s, theta_rad, phi_rad, window_s: float = INITIAL_WINDOW_S,
                       counts_per_rev: tuple[int, int] | None = None) -> InitialConditions | None:
    """The state at the first sample: its angles (rad), and velocities (rad/s) fitted over window_s.

    A least-squares line through the samples of the first window_s seconds (at
    least two); None with fewer than two samples. An angle whose samples over
    the window span no more than one encoder count (``counts_per_rev``:
    theta's and phi's) is at rest as far as the encoder can tell: its velocity
    is 0 and its angle the window's mean. A rig at rest on a count boundary
    flickers between two counts; a line through one such flip within 20 ms
    read 0.054 rad/s, from which the -10.8 V step, sensitive to its start,
    was predicted 300 times the noise's F_O off by the true model.
    """
    t = np.asarray(time_s)
    n = max(2, int(np.searchsorted(t, t[0] + window_s, side="right"))) if len(t) else 0
    if len(t) < 2:
        return None
    t = t[:n] - t[0]
    out = []
    for k, angle in enumerate((theta_rad, phi_rad)):
        a = np.asarray(angle)[:n]
        slope = float(np.polyfit(t, a, 1)[0])
        step = 2.0 * math.pi / counts_per_rev[k] if counts_per_rev else 0.0
        if float(np.ptp(a)) <= 1.000001 * step:
            out.append((float(np.mean(a)), 0.0))
        else:
            out.append((float(a[0]), slope))
    (th, thd), (ph, phd) = out
    return InitialConditions(th, ph, thd, phd)
