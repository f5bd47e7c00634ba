"""Synthetic recordings for the identification tests: the paper's three runs, simulated, quantised, noisy."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from model.params import Params, paper_params
from pipeline.fit.space import with_values
from pipeline.data.recording import EncoderResolution, Recording
from pipeline.data.simulation import simulate_recording

PAPER_U0_V = (-10.8, -8.0, -6.5)   # Sect. 3: the three step runs, from the paper's initial state at rest
COUNTS_PER_REV = 4096              # a realistic incremental encoder (1.5 mrad per count)


def paper_runs(duration_s: float, *, counts: int | None = COUNTS_PER_REV, noise_counts: float = 1.0,
               theta_noise_counts: float | None = None, seed: int = 0, params: Params | None = None,
               u0_V=PAPER_U0_V) -> list[Recording]:
    """The paper's runs simulated with ``params`` (default the paper's) as recordings.

    With ``counts``: Gaussian noise of ``noise_counts`` encoder steps added to
    both angles (vibration, play, an encoder's edge jitter), then quantised like
    an incremental encoder (to the count), read as the middle of the count:
    angle = (count + 1/2) * step, which is unbiased. (Reading it as
    count * step would shift phi by half a count, 0.77 mrad, which the
    paper's model cannot represent and which biases the fit: docs/identify.md.)
    ``theta_noise_counts`` (default: the same as phi's) sets the crank's noise apart.
    Without ``counts``: the exact simulation.
    """
    p = paper_params() if params is None else params
    rng = np.random.default_rng(seed)
    out = []
    for u0 in u0_V:
        rec = simulate_recording(p, u0, duration_s)
        if counts is None:
            out.append(rec)
            continue
        step = 2 * math.pi / counts
        th_noise = noise_counts if theta_noise_counts is None else theta_noise_counts
        ct = np.floor((rec.theta_rad + rng.normal(0.0, th_noise * step, len(rec))) / step).astype(np.int64)
        cp = np.floor((rec.phi_rad + rng.normal(0.0, noise_counts * step, len(rec))) / step).astype(np.int64)
        out.append(Recording(rec.time_s, (ct + 0.5) * step, (cp + 0.5) * step, rec.voltage_V,
                             replace(rec.meta, encoder=EncoderResolution(counts, counts)),
                             theta_counts=ct, phi_counts=cp))
    return out


def off_by(params: Params, names, fraction: float = 0.3, seed: int = 0) -> Params:
    """``params`` with each named parameter multiplied by 1 + fraction or 1 - fraction (random signs)."""
    rng = np.random.default_rng(seed)
    signs = np.where(rng.random(len(names)) < 0.5, -1.0, 1.0)
    values = [getattr(params, n) * (1 + s * fraction) for n, s in zip(names, signs)]
    return with_values(params, names, values)
