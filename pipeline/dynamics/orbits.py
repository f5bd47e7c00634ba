"""Poincare points, power spectra and the steady-state classifier (array-based).

The Poincare section of this rig is the crank angle: one point each time
theta crosses a multiple of 2 pi, in either direction.  A steady state is
classified from its section points as

* periodic with period n (n crank revolutions; n found from the points),
* quasi-periodic (no period up to ``n_max`` and the 0-1 test gives K ~ 0),
* chaotic (no period and K ~ 1).

Thresholds come from the data: the noise level of the section points is
estimated from the scatter inside the candidate clusters, and every decision
is a statistical test at false-alarm level ``alpha`` against that noise.
See docs/chaos.md.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy import signal, stats
from scipy.spatial import cKDTree

from model.errors import RigError
from pipeline.dynamics.chaos import MIN_SAMPLES, phi_on_circle, wrap_angle, zero_one_test

# Section points a classification needs when it computes K from them: the 0-1 test's own minimum
MIN_SECTIONS = MIN_SAMPLES


def sections_needed(k_given: bool) -> int:
    """Section points classify_steady_state needs: 8 with a K from elsewhere, MIN_SECTIONS when it computes K."""
    return 8 if k_given else MIN_SECTIONS


def require_seconds(value: float, field: str) -> None:
    """RigError unless ``value`` is a finite time of at least 0 s (a transient, a confirmation time)."""
    if not (value >= 0 and math.isfinite(value)):
        raise RigError(f"must be >= 0 s, got {value!r}", field=field)

TWO_PI = 2 * np.pi
# A spectral peak lies on a harmonic if within this many frequency bins of it:
# the interpolated peak position is good to a few hundredths of a bin, so a
# quarter bin leaves room for the scatter of the mean crank frequency.
PEAK_TOL_BINS = 0.25
# Clusters that drift but whose return steps shrink below this fraction over
# the record are a transient still dying out (a period, settling), not a torus.
SETTLED_SHRINK = 0.5


@dataclass(frozen=True)
class Sections:
    """Poincare points: the state where theta crosses ``2 pi k``.

    Same fields as the simulator's section events.  t in s, angles in rad
    (theta and phi as in the input, not wrapped), rates in rad/s.
    """

    t: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    theta_dot: np.ndarray
    phi_dot: np.ndarray
    k: np.ndarray          # the multiple of 2 pi crossed (int)

    def __len__(self) -> int:
        return int(np.size(self.t))


def _hermite(y0, y1, d0, d1, h, s):
    """Cubic Hermite interpolant on [0, 1] (slopes d in units per second, step h s)."""
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * d0
            + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * h * d1)


def _hermite_slope(y0, y1, d0, d1, h, s):
    """d/ds of :func:`_hermite`."""
    s2 = s * s
    return ((6 * s2 - 6 * s) * y0 + (3 * s2 - 4 * s + 1) * h * d0
            + (-6 * s2 + 6 * s) * y1 + (3 * s2 - 2 * s) * h * d1)


def poincare_points(t_s, theta_rad, phi_rad, phi_dot_rad_s, theta_dot_rad_s=None) -> Sections:
    """Poincare points of a sampled series: where theta crosses a multiple of 2 pi.

    The crossing is located by interpolating theta between the two samples
    around it (cubic Hermite with theta_dot when given, else linear), and phi
    is interpolated there with its slope phi_dot (cubic Hermite, error O(h^4));
    the rates are interpolated linearly.  Crossings in both directions count.
    Without theta_dot, theta_dot at the section is the finite difference of
    the two samples.
    """
    t = np.asarray(t_s, dtype=float)
    th = np.asarray(theta_rad, dtype=float)
    ph = np.asarray(phi_rad, dtype=float)
    phd = np.asarray(phi_dot_rad_s, dtype=float)
    named = {"t": t, "theta": th, "phi": ph, "phi_dot": phd}
    if theta_dot_rad_s is not None:
        named["theta_dot"] = np.asarray(theta_dot_rad_s, dtype=float)
    for name, a in named.items():
        if a.ndim != 1 or a.size != t.size:
            raise RigError(f"has shape {a.shape}; expected 1-D of length {t.size} like t",
                           field=name)
        if not np.all(np.isfinite(a)):
            raise RigError("has non-finite values", field=name)
    if t.size < 2 or not np.all(np.diff(t) > 0):
        raise RigError("times must be at least two and strictly increasing", field="t")

    m = np.floor(th / TWO_PI).astype(np.int64)
    dm = np.diff(m)
    counts = np.abs(dm[dm != 0])                                  # multiples crossed in each interval
    i = np.repeat(np.flatnonzero(dm), counts)                      # interval of each crossing
    # within one interval the r-th multiple crossed, counted from the start (no crossing: all empty)
    r = np.arange(i.size) - np.repeat(np.cumsum(counts) - counts, counts)
    up = dm[i] > 0
    k = np.where(up, m[i] + 1 + r, m[i] - r)
    target = TWO_PI * k

    h = t[i + 1] - t[i]
    s = (target - th[i]) / (th[i + 1] - th[i])
    if "theta_dot" in named:
        thd = named["theta_dot"]
        for _ in range(4):      # Newton on the Hermite theta; linear s is the start
            g = _hermite(th[i], th[i + 1], thd[i], thd[i + 1], h, s) - target
            dg = _hermite_slope(th[i], th[i + 1], thd[i], thd[i + 1], h, s)
            s = np.clip(s - g / np.where(dg == 0, np.inf, dg), 0.0, 1.0)
        theta_dot = thd[i] + s * (thd[i + 1] - thd[i])
    else:
        theta_dot = (th[i + 1] - th[i]) / h
    phi = _hermite(ph[i], ph[i + 1], phd[i], phd[i + 1], h, s)
    return Sections(t=t[i] + s * h, theta=target, phi=phi, theta_dot=theta_dot,
                    phi_dot=phd[i] + s * (phd[i + 1] - phd[i]), k=k)


# ----------------------------------------------------------------- spectra

@dataclass(frozen=True)
class Spectrum:
    """Welch power spectral density of one signal."""

    f_hz: np.ndarray
    psd: np.ndarray          # (signal unit)^2 / Hz, e.g. rad^2/Hz for phi
    rate_hz: float
    nperseg: int
    n_segments: int          # independent-ish averages (sets the chi^2 dof)


def power_spectrum(x, rate_hz: float, *, nperseg: int | None = None) -> Spectrum:
    """Welch PSD of ``x`` sampled at ``rate_hz`` (Hann window, 50 % overlap).

    Default segment length: the largest power of two giving at least 8
    segments, so each PSD value averages about 15 periodograms (relative
    scatter ~ 25 %) at a resolution of ``rate_hz / nperseg``.
    For phi, pass it unwrapped unless the pendulum turns over (then pass
    ``wrap_angle(phi)`` or ``sin(phi)``: a 2 pi step is broadband).
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or x.size < 16:
        raise RigError(f"x has shape {x.shape}; need a 1-D series of 16 or more samples",
                       field="x")
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise RigError(f"rate_hz is {rate_hz}; it must be positive", field="rate_hz")
    if nperseg is None:
        nperseg = max(16, 2 ** int(np.floor(np.log2(x.size / 8))) if x.size >= 128 else x.size)
    nperseg = int(min(nperseg, x.size))
    f, p = signal.welch(x, fs=rate_hz, window="hann", nperseg=nperseg,
                        noverlap=nperseg // 2, detrend="constant")
    n_seg = 1 + (x.size - nperseg) // (nperseg - nperseg // 2)
    return Spectrum(f, p, float(rate_hz), nperseg, int(n_seg))


@dataclass(frozen=True)
class SpectrumSummary:
    """Peaks of a spectrum and how they relate to the crank frequency."""

    peaks_hz: np.ndarray          # significant peaks, strongest first
    broadband_fraction: float     # power away from the peaks / total power
    harmonic_n: int | None        # smallest n with every peak on the grid f_crank / n
    f_crank_hz: float


def summarize_spectrum(spectrum: Spectrum, f_crank_hz: float, *, n_max: int = 16,
                       alpha: float = 0.01, max_peaks: int = 12) -> SpectrumSummary:
    """Significant peaks and the broadband fraction of a Welch spectrum.

    A bin is a peak if it is a local maximum and exceeds the running median
    of the spectrum (the broadband background) by the chi-squared quantile a
    Welch average of ``n_segments`` periodograms reaches by chance with
    probability ``alpha`` over all bins.  Peaks are then compared with the
    harmonics of ``f_crank_hz / n`` (n <= n_max) within ``PEAK_TOL_BINS``.
    """
    f, p = spectrum.f_hz[1:], spectrum.psd[1:]            # drop DC
    df = spectrum.rate_hz / spectrum.nperseg
    dof = 2 * spectrum.n_segments
    win = max(5, (len(p) // 50) | 1)
    background = _running_median(p, win) / (1 - 2 / (9 * dof)) ** 3   # median -> mean
    factor = stats.chi2.isf(alpha / len(p), dof) / dof
    local_max = np.r_[False, (p[1:-1] > p[:-2]) & (p[1:-1] >= p[2:]), False]
    cand = np.flatnonzero(local_max & (p > factor * background))
    cand = cand[np.argsort(p[cand])[::-1]][:max_peaks]
    near = np.zeros(len(p), bool)
    for c in cand:
        near[max(0, c - 2):c + 3] = True           # Hann main lobe: +-2 bins
    total = p.sum()
    broadband = float(p[~near].sum() / total) if total > 0 else 0.0
    peaks = f[cand] + df * _parabolic_offset(np.log(np.maximum(p, p.max() * 1e-300)), cand)
    harmonic_n = None
    if peaks.size and f_crank_hz > 0:
        for n in range(1, n_max + 1):
            base = f_crank_hz / n
            if np.all(np.abs(peaks - np.round(peaks / base) * base) <= PEAK_TOL_BINS * df):
                harmonic_n = n
                break
    return SpectrumSummary(peaks, broadband, harmonic_n, float(f_crank_hz))


def _parabolic_offset(logp, i):
    """Peak position between bins, in bins, from a parabola through log PSD.

    For a Hann window this is accurate to a few hundredths of a bin
    (Gasior & Gonzalez, CERN-AB-2004-023), against half a bin for the bin
    centre itself.
    """
    i = np.clip(i, 1, len(logp) - 2)
    a, b, c = logp[i - 1], logp[i], logp[i + 1]
    den = a - 2 * b + c
    return np.where(den < 0, 0.5 * (a - c) / np.where(den == 0, -1, den), 0.0)


def _running_median(x, win):
    pad = win // 2
    xp = np.pad(x, pad, mode="edge")
    return np.median(np.lib.stride_tricks.sliding_window_view(xp, win), axis=1)


# -------------------------------------------------------------- classifier

@dataclass(frozen=True)
class SteadyState:
    """A classified steady state."""

    kind: str                 # "periodic", "quasi-periodic" or "chaotic"
    period: int | None        # crank revolutions per period, when periodic
    confidence: float         # 0..1
    reason: str               # human-readable: what was measured and decided
    K: float                  # 0-1 test K of the wrapped section phi (nan if meaningless)
    noise_rad: float          # estimated scatter of a section point about its orbit point
    warnings: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class _Candidate:
    n: int
    sigma: np.ndarray         # per-coordinate within-cluster std (rad)
    separation: float         # min distance between cluster centres, in noise units
    drift: float              # serial correlation of the residuals
    shrink: float             # return step in the last third / in the first third
    robust: np.ndarray        # per-coordinate 1.4826 x median |residual| (std if Gaussian)
    off: int                  # points whose residual exceeds the floor in some coordinate
    off_max: float            # the largest residual, rad


@functools.lru_cache(maxsize=4096)
def _f_isf(alpha: float, d1: int, d2: int) -> float:
    """The F distribution's upper alpha point: the same few hundred (d1, d2) at every voltage of a sweep."""
    return float(stats.f.isf(alpha, d1, d2))


def _cluster_stats(phi, v, n, floor):
    """Cluster points by index mod n; centre, per-coordinate scatter, separation."""
    (s0, s1, sep, drift, shrink, r0, r1, off, off_max) = _cluster_kernel(phi, v, n, float(floor[0]), float(floor[1]))
    return _Candidate(n, np.array([s0, s1]), sep, drift, shrink, np.array([r0, r1]), int(off), off_max)


@njit(cache=True, nogil=True)
def _wrap(a):
    """wrap_angle(a) for one angle: (-pi, pi] rad."""
    if -math.pi < a <= math.pi:
        return a   # nearly always (differences of angles on the circle): no modulo
    return math.pi - (math.pi - a) % (2 * math.pi)


@njit(cache=True, nogil=True)
def _cluster_kernel(phi, v, n, floor0, floor1):
    # compiled: a sweep classifies every voltage against 16 to 40 periods, and as numpy calls this was
    # 80 % of the classifier's time (benchmarks/bench_sweep.py)
    N = phi.size
    cre, cim, cv, cnt = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    for i in range(N):
        k = i % n
        cre[k] += math.cos(phi[i])
        cim[k] += math.sin(phi[i])
        cv[k] += v[i]
        cnt[k] += 1.0
    mu_phi, mu_v = np.empty(n), np.empty(n)
    for k in range(n):
        mu_phi[k] = math.atan2(cim[k], cre[k])
        mu_v[k] = cv[k] / cnt[k]
    r0, r1 = np.empty(N), np.empty(N)
    ss0 = ss1 = 0.0
    for i in range(N):
        r0[i] = _wrap(phi[i] - mu_phi[i % n])
        r1[i] = v[i] - mu_v[i % n]
        ss0 += r0[i] * r0[i]
        ss1 += r1[i] * r1[i]
    sigma0, sigma1 = math.sqrt(ss0 / (N - n)), math.sqrt(ss1 / (N - n))
    scale0, scale1 = max(sigma0, floor0), max(sigma1, floor1)
    sep = math.inf
    if n > 1:
        for a in range(n):
            for b in range(a + 1, n):   # the distance is symmetric
                sep = min(sep, math.hypot(_wrap(mu_phi[a] - mu_phi[b]) / scale0, (mu_v[a] - mu_v[b]) / scale1))
    num = den = 0.0
    for i in range(N):
        x0, x1 = r0[i] / scale0, r1[i] / scale1
        den += x0 * x0 + x1 * x1
        if i + n < N:
            num += x0 * r0[i + n] / scale0 + x1 * r1[i + n] / scale1
    drift = num / den if den > 0 else 0.0
    # A transient still dying out moves each point less and less from one
    # return to the next; a torus near resonance moves it steadily along an arc.
    m = N - n
    steps = np.empty(m)
    for i in range(m):
        steps[i] = math.hypot((r0[i + n] - r0[i]) / scale0, (r1[i + n] - r1[i]) / scale1)
    # the thirds of np.array_split: the first m % 3 one longer
    base, extra = m // 3, m % 3
    len0 = base + (1 if extra > 0 else 0)
    len2 = base
    start2 = m - len2
    # too few returns to see a trend: no shrinking
    shrink = 1.0
    if len0 > 0 and len2 > 0:
        shrink = np.median(steps[start2:]) / max(np.median(steps[:len0]), 1e-300)
    off, off_max = 0, 0.0
    a0, a1 = np.empty(N), np.empty(N)
    for i in range(N):
        a0[i], a1[i] = abs(r0[i]), abs(r1[i])
        if a0[i] > floor0 or a1[i] > floor1:
            off += 1
        off_max = max(off_max, a0[i], a1[i])
    return (sigma0, sigma1, sep, drift, shrink, 1.4826 * np.median(a0), 1.4826 * np.median(a1), off, off_max)


def _unpredictability(phi, v, scale):
    """Nearest-neighbour forecast error over the spread, squared (~1 for noise).

    For a noisy fixed point successive points are independent and the
    successor of a point's nearest neighbour is as far from its own successor
    as two random points; for deterministic dynamics it is much closer.
    """
    P = np.column_stack((wrap_angle(phi - np.angle(np.exp(1j * phi).mean())), v - v.mean()))
    P = P / scale
    tree = cKDTree(P[:-1])
    _, j = tree.query(P[:-1], k=2)
    nb = j[:, 1]
    err = ((P[1:] - P[nb + 1]) ** 2).sum(axis=1).mean()
    spread = ((P - P.mean(axis=0)) ** 2).sum(axis=1).mean()
    return float(err / (2 * spread)) if spread > 0 else 0.0


@dataclass(frozen=True)
class _Period:
    n: int
    confidence: float
    why: str
    noise_rad: float


def _find_period(cands, phi, v, floor, sig_min, z_N, alpha, notes):
    """The smallest n whose groups (index mod n) are tight, resolved and steady.

    Returns ``(_Period or None, drifted)``, drifted telling whether a candidate
    was turned down only for drifting; appends to ``notes`` why.
    """
    N = phi.size
    drifted = False
    drift_lim = stats.norm.isf(alpha) / np.sqrt(N)
    for c in cands:
        resolved = np.all(c.sigma <= floor)
        # Most points at the floor and a few off: a transient or a kick that
        # died out (the simulator now and then makes a 1e-6..1e-5 rad error in
        # one step), not a drift; a torus's points spread evenly along their
        # arcs, so its median residual is as large as its rms one.
        kicked = not resolved and np.all(c.robust <= floor) and c.off < N / 2
        if kicked:
            resolved = True
        if not resolved:
            # the scatter for this n must be the noise floor seen at the best n
            F = _f_isf(alpha, N - c.n, N - 1)
            at_floor = (c.sigma <= floor) | (c.sigma ** 2 <= F * np.maximum(sig_min, floor) ** 2)
            if not np.all(at_floor):
                continue
        if c.n == 1:
            if kicked:
                why, conf = (f"{N - c.off} of {N} section points agree to {floor.max():.1e} rad", 1.0)
            elif resolved:
                why, conf = f"all {N} section points agree to {c.sigma.max():.1e} rad", 1.0
            else:
                u = _unpredictability(phi, v, np.maximum(c.sigma, floor))
                # for noise u ~ 1 +- 1/sqrt(N); deterministic dynamics give u << 1
                if u < 1 - z_N / np.sqrt(N):
                    continue
                why = (f"one point per revolution, scattered like noise (nearest-neighbour "
                       f"forecast error ratio {u:.2f} ~ 1)")
                conf = float(stats.norm.cdf(z_N - (1 - u) * np.sqrt(N)))
        else:
            if c.separation / 2 <= z_N:
                continue
            conf = float(np.clip(1 - N * stats.norm.sf(c.separation / 2), 0.0, 1.0))
            why = (f"{c.n} clusters separated by >= {c.separation:.3g} noise std "
                   f"(needs > {2 * z_N:.1f})")
        if kicked:
            why += (f"; {c.off} points lie off the orbit by up to {c.off_max:.1e} rad (a "
                    "transient or a kick dying out)")
        if not resolved and c.shrink < SETTLED_SHRINK:
            conf *= 0.5
            why += (f"; still settling (steps between returns shrink x{c.shrink:.2f} over "
                    "the record: use a longer transient)")
        elif not resolved and c.drift > drift_lim:
            drifted = True
            notes.append(f"period {c.n} rejected: its points drift (serial correlation "
                         f"{c.drift:.2f}), as on a torus near resonance, or as a period-"
                         f"{c.n} orbit settling slowly (return steps x{c.shrink:.2f} over "
                         "the record): if so, a longer transient will show it")
            continue
        return _Period(c.n, conf, why, float(np.hypot(*c.sigma))), drifted
    return None, drifted


def classify_steady_state(sections, *, K: float | None = None, spectrum: Spectrum | None = None,
                          n_max: int = 16, resolution_rad: float = 0.0,
                          resolution_rad_s: float = 0.0, atol_rad: float = 1e-6,
                          alpha: float = 0.01, seed: int = 0) -> SteadyState:
    """Classify a steady state from its Poincare points.

    sections: anything with arrays ``phi`` (rad), ``phi_dot``, ``theta_dot``
        (rad/s), e.g. :class:`Sections` or the simulator's section events,
        taken after the transient.
    K: the 0-1 test K, if already computed; else it is computed here from the
        wrapped section phi.
    spectrum: a Welch spectrum of phi, used as supporting evidence.
    n_max: largest period looked for (in crank revolutions).
    resolution_rad_s: the same for phi_dot (rad/s), e.g. what a derivative
        filter makes of one encoder step; without it, the serially correlated
        error of a derivative of quantised data reads as drift.
    resolution_rad: resolution of phi (e.g. an encoder step); scatter below it
        is not resolved.  atol_rad: the same for computed data (integrator
        error).  alpha: false-alarm probability of each statistical test.

    Points are compared in (phi on the circle, phi_dot / mean |theta_dot|),
    both in rad, each coordinate measured in units of its own noise.
    """
    phi = np.asarray(sections.phi, dtype=float)
    phi_dot = np.asarray(sections.phi_dot, dtype=float)
    theta_dot = np.asarray(sections.theta_dot, dtype=float)
    N = phi.size
    need = sections_needed(K is not None)
    if N < need:
        raise RigError(f"{N} section points; classifying a steady state needs at least {need} "
                       "(and a few hundred for confidence)", field="sections")
    for name, a in (("phi", phi), ("phi_dot", phi_dot), ("theta_dot", theta_dot)):
        if a.shape != (N,) or not np.all(np.isfinite(a)):
            raise RigError(f"must be {N} finite values", field=f"sections.{name}")
    omega = np.abs(theta_dot).mean()
    if omega <= 0:
        raise RigError("the crank does not turn (mean |theta_dot| = 0)", field="sections.theta_dot")
    phi = phi_on_circle(phi)
    v = phi_dot / omega                    # rad of phi per rad of crank
    floor = np.array([max(resolution_rad, atol_rad), max(resolution_rad_s / omega, atol_rad)])
    n_top = min(n_max, N // 3)             # at least 3 points per cluster
    notes: list[str] = []
    if n_top < n_max:
        notes.append(f"only periods up to {n_top} checked ({N} points)")

    zres = None
    if K is None:
        zres = zero_one_test(phi, seed=seed, resolution=floor[0])
        K = zres.K
    warnings = list(zres.warnings) if zres is not None else []

    cands = [_cluster_stats(phi, v, n, floor) for n in range(1, n_top + 1)]
    sig_min = np.min([c.sigma for c in cands], axis=0)
    z_N = stats.norm.isf(alpha / N)        # no point should cross half-way by chance
    found, drifting = _find_period(cands, phi, v, floor, sig_min, z_N, alpha, notes)
    period = found.n if found is not None else None

    spec = None
    if spectrum is not None:
        f_crank = _revolution_frequency(sections, omega)
        spec = summarize_spectrum(spectrum, f_crank, n_max=n_max, alpha=alpha)
        notes.append(_spectrum_note(spec))

    if period == 1 and zres is not None:
        # one noisy point per revolution: the 0-1 test sees only the noise and
        # says K ~ 1; that number says nothing about the dynamics.
        K = np.nan
        notes.append("K of the section series set to nan: a period-1 orbit gives one point "
                     "per revolution (sample phi in time for the 0-1 test)")
    Ktxt = "K = nan" if not np.isfinite(K) else f"K = {K:.2f}"
    if period is not None:
        conf = found.confidence
        if np.isfinite(K) and K > 0.5:
            if zres is None:          # the caller's K, e.g. from phi sampled in time
                conf *= 0.5
                notes.append(f"but the 0-1 test disagrees ({Ktxt})")
            else:
                notes.append(f"the 0-1 test on these {N} section points disagrees ({Ktxt}): "
                             f"a period-{period} series has {period} resonant frequencies "
                             "and needs a longer record for K")
        if spec is not None and spec.harmonic_n is not None and period % spec.harmonic_n:
            conf *= 0.8
            notes.append("spectrum peaks do not fit this period")
        reason = f"period {period}: {found.why}; {Ktxt}"
        return SteadyState("periodic", period, round(conf, 3), _join(reason, notes), float(K),
                           found.noise_rad, warnings)

    # not periodic up to n_top: the 0-1 test decides between torus and chaos,
    # unless the points still converge onto a periodic orbit (a slow focus
    # spirals like a torus, but its return steps shrink; a torus's do not)
    noise = float(np.hypot(*np.maximum(sig_min, floor)))
    settling, n = None, None
    for c in cands:
        if c.shrink < SETTLED_SHRINK:
            n = _smallest_equivalent_divisor(phi, v, c.n, floor, alpha)
            if c.n == 1 or n > 1:     # grouping by c.n must explain some of the scatter
                settling = c
                break
    if settling is not None:
        return SteadyState("periodic", n, 0.3, _join(
            f"period {n}, still settling: the points converge (steps between returns "
            f"shrink x{settling.shrink:.2f} over the record) but have not arrived; "
            f"use a longer transient; {Ktxt}", notes), float(K), noise, warnings)
    if not np.isfinite(K):
        return SteadyState("periodic", 1, 0.3, _join(
            "section series degenerate for the 0-1 test, but the points did not pass as "
            "period 1", notes), float(K), noise, warnings)
    kind = "chaotic" if K > 0.5 else "quasi-periodic"
    conf = float(np.clip(abs(K - 0.5) * 2, 0, 1))
    reason = f"{kind}: no period up to {n_top} revolutions fits the section points; {Ktxt}"
    if spec is not None:
        broadband_says_chaos = spec.broadband_fraction > 0.5
        if broadband_says_chaos != (kind == "chaotic"):
            conf *= 0.7
    longer = _longer_period(phi, v, floor, n_top, min(N // 3, 4 * n_max), z_N, alpha)
    if longer is not None:
        conf *= 0.5
        notes.append(f"the points look like period {longer} > n_max = {n_max}: raise n_max "
                     "to classify it")
    if zres is not None and zres.oversampled:
        conf *= 0.7
    if drifting:
        conf = min(conf, 0.5)
    return SteadyState(kind, None, round(conf, 3), _join(reason, notes), float(K), noise,
                       warnings)


def _smallest_equivalent_divisor(phi, v, n, floor, alpha):
    """The smallest divisor d of n whose groups are as tight as those of n (F-test at alpha).

    Grouped by index mod a multiple of the period, the points fall into
    clusters that coincide in sets; grouped by the period itself they are as
    tight. So a settling period-5 orbit seen as "period 15" is period 5.
    Judged on the last third of the record, where a settling orbit is nearest
    its end state.
    """
    m = phi.size // 3
    if m <= n + 1:
        return n  # too few points in the last third to compare groupings
    phi, v = phi[-m:], v[-m:]
    c_n = _cluster_stats(phi, v, n, floor)
    for d in range(1, n):
        if n % d:
            continue
        F = stats.f.isf(alpha, m - d, m - n)
        if np.all(_cluster_stats(phi, v, d, floor).sigma ** 2 <= F * np.maximum(c_n.sigma, floor) ** 2):
            return d
    return n


def _revolution_frequency(sections, omega_rad_s):
    """Crank revolutions per second, Hz, from the section times.

    The crank speed at the section (theta = 2 pi k) is not its mean: over a
    revolution the slider-crank slows and speeds it by ~20 %, so the spectrum's
    harmonics are those of the revolution rate, (N - 1) / (t_N - t_1). Without
    section times, the speed at the section is the best guess.
    """
    t = np.asarray(getattr(sections, "t", ()), dtype=float)
    if t.size >= 2 and t[-1] > t[0]:
        return float((t.size - 1) / (t[-1] - t[0]))
    return float(omega_rad_s / TWO_PI)


def _longer_period(phi, v, floor, n_lo, n_hi, z_N, alpha):
    """Smallest n in (n_lo, n_hi] whose clusters are tight and separated, or None."""
    N = phi.size
    cands = [_cluster_stats(phi, v, n, floor) for n in range(n_lo + 1, n_hi + 1)]
    if not cands:
        return None
    sig_min = np.min([c.sigma for c in cands], axis=0)
    for c in cands:
        F = _f_isf(alpha, N - c.n, N - 1)
        tight = (c.sigma <= floor) | (c.sigma ** 2 <= F * np.maximum(sig_min, floor) ** 2)
        if np.all(tight) and c.separation / 2 > z_N:
            return c.n
    return None


def _spectrum_note(spec: SpectrumSummary) -> str:
    if spec.peaks_hz.size == 0:
        return f"spectrum: no significant peak, broadband fraction {spec.broadband_fraction:.2f}"
    lines = (f"spectrum: {spec.peaks_hz.size} peaks (strongest {spec.peaks_hz[0]:.3g} Hz), "
             f"broadband fraction {spec.broadband_fraction:.2f}, ")
    if spec.harmonic_n is None:
        return lines + "peaks not all on harmonics of f_crank/n for n <= 16 (incommensurate)"
    return lines + f"all peaks on harmonics of f_crank/{spec.harmonic_n}"


def _join(reason: str, notes: list[str]) -> str:
    return "; ".join([reason] + [n for n in notes if n])


# ------------------------------------------------------- same attractor?

# Centres of two runs of one periodic orbit differ by their settling residual
# (noise_rad) and the integrator's error (~1e-8 rad on a settled orbit); two
# distinct orbits of this rig lie 0.05 rad or more apart (docs/reproduction.md).
# 1e-3 rad sits between the two with room on both sides.
SAME_ORBIT_ATOL_RAD = 1e-3
# Two samples of one attractor interleave: the nearest point of the other
# sample is about as near as the nearest point of one's own sample. Three
# times the own spacing allows for the scatter of the median of ~1000 distances
# and for two samples of unequal density; a different attractor is many
# spacings away.
SAME_CLOUD_FACTOR = 3.0
# But 1000 points of a torus near a p/q resonance bunch into q arcs, and two
# samples of one torus can then lie a few spacings apart on the same curve
# (0.006 rad at -10.09 V, unchanged after 10,000 s more). Below 0.01 rad two
# sets are the same for the bifurcation diagram, whose phi axis spans 2 pi
# (0.01 rad is about one pixel of Fig. 7).
SAME_CLOUD_ATOL_RAD = 0.01


def _plane(sections, centre_rad, omega):
    phi = wrap_angle(np.asarray(sections.phi, dtype=float), centre_rad)
    v = np.asarray(sections.phi_dot, dtype=float) / omega
    # the circle as a chord, so that points either side of the cut are near
    return np.column_stack((np.cos(phi), np.sin(phi), v))


def same_attractor(a, b, state_a: SteadyState, state_b: SteadyState) -> tuple[bool, str]:
    """Whether two sets of section points lie on the same attractor, and why.

    a, b: section points (arrays ``phi``, ``phi_dot``, ``theta_dot``) with
    their verdicts. Periodic orbits agree when they have the same period and
    every centre of one is within ``SAME_ORBIT_ATOL_RAD`` plus five times the
    two noise levels of a centre of the other (as sets: the phase along the
    orbit does not matter). Other attractors agree when the two point clouds
    interleave: the median distance from a point of one to the nearest point
    of the other is at most ``SAME_CLOUD_FACTOR`` times the median spacing
    within either, or below ``SAME_CLOUD_ATOL_RAD``. Distances are in (phi on
    the circle, phi_dot / mean |theta_dot|), rad.
    """
    if state_a.kind != state_b.kind:
        return False, f"{_verdict(state_a)} against {_verdict(state_b)}"
    if state_a.kind == "periodic" and state_a.period != state_b.period:
        return False, f"{_verdict(state_a)} against {_verdict(state_b)}"
    both_phi = np.concatenate((np.asarray(a.phi, float), np.asarray(b.phi, float)))
    centre = float(np.angle(np.exp(1j * both_phi).mean()))
    omega = np.abs(np.concatenate((np.asarray(a.theta_dot, float),
                                   np.asarray(b.theta_dot, float)))).mean()
    pa, pb = _plane(a, centre, omega), _plane(b, centre, omega)
    if state_a.kind == "periodic":
        n = state_a.period
        ca = np.array([pa[i::n].mean(axis=0) for i in range(n)])
        cb = np.array([pb[i::n].mean(axis=0) for i in range(n)])
        d = max(cKDTree(cb).query(ca)[0].max(), cKDTree(ca).query(cb)[0].max())
        tol = SAME_ORBIT_ATOL_RAD + 5 * (state_a.noise_rad + state_b.noise_rad)
        ok = bool(d <= tol)
        return ok, (f"period {n}, centres {'within' if ok else 'apart by'} {d:.2g} rad "
                    f"(tolerance {tol:.2g} rad)")
    d_ab = np.median(cKDTree(pb).query(pa)[0])
    d_ba = np.median(cKDTree(pa).query(pb)[0])
    own = max(np.median(cKDTree(pa).query(pa, k=2)[0][:, 1]),
              np.median(cKDTree(pb).query(pb, k=2)[0][:, 1]))
    tol = max(SAME_CLOUD_FACTOR * own, SAME_CLOUD_ATOL_RAD)
    ok = bool(max(d_ab, d_ba) <= tol)
    return ok, (f"{state_a.kind}, median distance to the other set {max(d_ab, d_ba):.2g} rad "
                f"({'within' if ok else 'beyond'} {tol:.2g} rad: {SAME_CLOUD_FACTOR:g} x the "
                f"spacing {own:.2g} rad, at least {SAME_CLOUD_ATOL_RAD:g} rad)")


def _verdict(state: SteadyState) -> str:
    if state.kind == "periodic":
        return f"period {state.period}"
    return state.kind
