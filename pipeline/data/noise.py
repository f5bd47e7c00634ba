"""The measurement noise of a recorded angle: the encoder's quantum and the white noise beyond it.

A recorded angle is the motion read through an encoder: white noise (vibration,
play, edge jitter), then quantisation to the encoder's step, read at mid-count.
Both parts are estimated here from the data, so that the diagnosis can measure
a model's simulation again *the way this recording was measured*, whatever
acquisition system made it:

- :func:`detect_step`: the quantum (rad) of a series whose values lie on a
  lattice, from its differences (for a CSV import that states no resolution);
  ``None`` when the values are not on one (unquantised data, or noise added
  after quantisation).
- :func:`white_noise_sigma`: the standard deviation (rad) of white noise before
  quantisation that makes a clean series, measured like the recording, have
  the recording's high-frequency power.

Why not a robust scale of differences (a median absolute deviation)? A
quantised signal that moves slowly repeats its value, most of its differences
are zero, and their median is zero: the noise would be read as nothing. The
power of the fourth difference, matched by simulating the measurement (the
same quantiser, common random numbers), is right for quantised data with and
without white noise and for unquantised data alike, and the fourth difference
takes out the motion even at 500 Hz. ``docs/diagnose.md`` has the figures.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["detect_step", "recording_steps", "white_noise_sigma", "noise_sigma", "measure", "hf_power",
           "LATTICE_SHARE", "LATTICE_TOL"]

LATTICE_TOL = 0.02     # a difference is on the lattice when within this share of a step of a multiple of it
LATTICE_SHARE = 0.99   # ... and the series is quantised when this share of its nonzero differences are
MAX_DIVISOR = 16       # the step may be the smallest difference seen divided by up to this
ZERO_TOL = 0.03       # the clean motion's quantisation within this share of the recording's power: no white noise
_TRIM = 1e-3           # share of the largest fourth differences left out of the power (glitches)
_D4 = np.array([1.0, -4.0, 6.0, -4.0, 1.0])  # the fourth difference; white noise's has variance 70 sigma^2


def detect_step(x, *, min_step_rad: float = 1e-7) -> float | None:
    """The quantum of a series on a lattice, rad, or None if it is not on one.

    The step is the largest q (the smallest nonzero difference divided by
    1..16) such that at least 99 % of the nonzero differences are within 2 % of
    q of a multiple of q. The tolerance admits values printed to six
    significant figures (a CSV); white noise puts only about 4 % of
    differences that close, so unquantised data are not taken for quantised.
    """
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 16:
        return None
    d = np.abs(np.diff(x))
    scale = max(1.0, float(np.max(np.abs(x))))
    d = d[d > 1e-12 * scale]
    if d.size < 8:
        return None
    smallest = float(np.min(d))
    for k in range(1, MAX_DIVISOR + 1):
        q = smallest / k
        if q < min_step_rad:
            return None
        r = d / q
        if np.mean(np.abs(r - np.rint(r)) <= LATTICE_TOL) >= LATTICE_SHARE:
            # a smaller difference that is a multiple of q's half would have been the smallest: refine q
            # as the least-squares step over the differences, to undo rounding in the stored values
            m = np.rint(r)
            ok = (np.abs(r - m) <= LATTICE_TOL) & (m > 0)
            return float(np.sum(d[ok] * m[ok]) / np.sum(m[ok] * m[ok]))
    return None


def measure(x, step_rad: float | None, sigma_rad: float, rng: np.random.Generator | None = None,
            noise: np.ndarray | None = None) -> np.ndarray:
    """x (rad) read like an encoder: white noise of ``sigma_rad``, then quantised to ``step_rad`` at mid-count.

    ``noise`` (standard normal, the size of x) may be given to reuse the same
    random numbers; else they are drawn from ``rng``.
    """
    x = np.asarray(x, dtype=float)
    if sigma_rad > 0:
        if noise is None:
            noise = (rng or np.random.default_rng()).standard_normal(x.size)
        x = x + sigma_rad * noise
    if step_rad:
        return (np.floor(x / step_rad) + 0.5) * step_rad
    return x


_BLOCK = 32768         # samples: the power is taken over at most four such blocks spread over the series
_BLOCKS = 4


def hf_power(x) -> float:
    """Mean square of the fourth difference of x (rad^2), without its largest 0.1 % (glitches).

    Over at most four blocks of 32768 samples spread evenly over x (the same
    samples for any x of the same length), so a long fast recording costs no
    more than a 40 s one at 3 kHz.
    """
    x = np.asarray(x, dtype=float)
    if x.size < 6:
        return math.nan
    if x.size <= _BLOCK * _BLOCKS:
        d4 = np.convolve(x, _D4, mode="valid")
    else:
        starts = np.linspace(0, x.size - _BLOCK, _BLOCKS).astype(int)
        d4 = np.concatenate([np.convolve(x[s:s + _BLOCK], _D4, mode="valid") for s in starts])
    sq = np.sort(d4 * d4)
    keep = max(1, int(round(sq.size * (1.0 - _TRIM))))
    return float(np.mean(sq[:keep]))


def white_noise_sigma(recorded, clean, step_rad: float | None, *, seed: int = 0, rel_tol: float = 1e-3) -> float:
    """Standard deviation (rad) of white noise before quantisation that explains the recording's noise.

    ``clean`` is the motion without noise (a model's simulation) on the
    recording's time grid. Returns the sigma at which ``measure(clean,
    step_rad, sigma)`` has the fourth-difference power of ``recorded``
    (common random numbers, so the match is a smooth function of sigma). 0 when
    the quantisation of the clean motion alone comes within 3 % of the
    recording's power, or none above a thousandth of a step matches; else the
    largest sigma that matches (below a quarter of a step, noise dithers the
    quantiser and can lower the power, so several may).
    """
    recorded = np.asarray(recorded, dtype=float)
    clean = np.asarray(clean, dtype=float)
    n = min(recorded.size, clean.size)
    recorded, clean = recorded[:n], clean[:n]
    target = hf_power(recorded)
    if not math.isfinite(target):
        return 0.0
    z = np.random.default_rng(seed).standard_normal(n)

    def power(sigma: float) -> float:
        return hf_power(measure(clean, step_rad, sigma, noise=z))

    # The power is not monotone in sigma below about a quarter of a step (a little noise dithers the
    # quantiser and lowers it). Where the quantisation of the clean motion alone has the recording's
    # power (to ZERO_TOL), there is no evidence of white noise: 0. Else take the largest sigma that
    # matches: scan down from above the match, then bisect the first bracket found.
    if power(0.0) >= (1.0 - ZERO_TOL) * target:
        return 0.0
    hi = math.sqrt(target / 70.0) + (step_rad or 0.0)
    while power(hi) < target:
        hi *= 2.0
    floor = 1e-3 * (step_rad or hi)
    lo = 0.8 * hi
    while power(lo) >= target:
        if lo < floor:
            return 0.0
        hi, lo = lo, 0.8 * lo
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        if power(mid) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def recording_steps(rec) -> tuple[float | None, float | None]:
    """The encoder steps (theta, phi) of a recording, rad: as its metadata states them, else found in the data.

    None for an angle whose values are not on a lattice (unquantised data, or
    noise added after the encoder).
    """
    enc = rec.meta.encoder
    if enc is not None:
        return 2 * math.pi / enc.theta_counts_per_rev, 2 * math.pi / enc.phi_counts_per_rev
    return detect_step(rec.theta_rad), detect_step(rec.phi_rad)


def noise_sigma(x, step_rad: float | None) -> float:
    """RMS noise of a recorded angle without a model of its motion, rad.

    The fourth difference's power over 70 (white noise's share), at least the
    quantisation's step / sqrt(12). Use :func:`white_noise_sigma` when a clean
    motion is at hand: it separates the quantisation from the white noise.
    """
    s = math.sqrt(max(hf_power(x), 0.0) / 70.0)
    return max(s, step_rad / math.sqrt(12.0)) if step_rad else s
