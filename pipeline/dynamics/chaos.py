"""The 0-1 test for chaos (Gottwald and Melbourne), for any 1-D series.

The test as the paper gives it (Eqs. 9-13) and as its authors recommend
implementing it (G. A. Gottwald and I. Melbourne, "On the implementation of
the 0-1 test for chaos", SIAM J. Appl. Dyn. Syst. 8 (2009) 129-145):

* translation variables ``p_c(n) = sum_{j<=n} x(j) cos(j c)``,
  ``q_c(n) = sum_{j<=n} x(j) sin(j c)`` (Eq. 9);
* mean square displacement ``M_c(n)`` (Eq. 10) for ``n <= n_cut = N/10``,
  averaged over the ``N - n`` available pairs;
* the modified displacement ``D_c(n) = M_c(n) - V_osc(c, n)`` with
  ``V_osc = (mean x)^2 (1 - cos(n c)) / (1 - cos c)``, which removes the
  bounded oscillation a non-zero mean produces;
* ``K_c`` by the correlation method (Eq. 12, with ``D_c`` in place of
  ``M_c``), or optionally by the regression method (Eq. 11) on
  ``D_c - min D_c``;
* ``c`` drawn uniformly in ``(pi/5, 4 pi/5)``, 100 values, ``K`` = median.

``M_c(n)`` for all ``n <= n_cut`` comes from one FFT autocorrelation of the
complex walk ``z = p + i q`` per ``c``: O(N log N) instead of the
O(N * n_cut) double sum.  See docs/chaos.md for the sampling this rig needs.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import fft as sfft

from model.errors import RigError
from pipeline.data.signals import wrap_angle  # noqa: F401  (part of the 0-1 test's public names)

C_MIN = np.pi / 5          # rad; c near 0 and pi resonates with the mean and
C_MAX = 4 * np.pi / 5      # with period-2 content (Gottwald & Melbourne 2009)
MIN_SAMPLES = 30           # n_cut = N/10 >= 3 lags: the least a correlation needs
SHORT_SAMPLES = 1000       # below this K_c scatters widely (docs/chaos.md)
# Oversampling checks of the authors' reference code (P. Matthews' z1test.m,
# distributed with Gottwald & Melbourne 2009, arXiv:0906.1418):
OVERSAMPLED_RANGE_RATIO = 10.0   # (max - min) / mean |x[n+1] - x[n]|
OVERSAMPLED_KC_GAP = 0.5         # median K_c(small c) - median K_c(large c)
_CHUNK = 8                        # c values per FFT batch (bounds memory)


@dataclass(frozen=True)
class ZeroOneResult:
    """Outcome of :func:`zero_one_test`.

    ``K`` is the median of ``K_c``: near 0 for regular, near 1 for chaotic
    dynamics.  It is ``nan`` when ``degenerate`` is true (a constant series,
    e.g. a period-1 orbit seen once per period): the test has nothing to
    measure there and any number would be rounding noise.
    """

    K: float
    c: np.ndarray            # rad, the c values used, ascending
    K_c: np.ndarray          # K_c for each c (Fig. 8b of the paper)
    method: str              # "correlation" or "regression"
    n_samples: int           # N
    n_cut: int               # largest lag n used in M_c(n)
    c_pq: float              # rad, the c for which p and q are kept
    p: np.ndarray            # p_c(n), n = 1..N, for c = c_pq (Fig. 6)
    q: np.ndarray            # q_c(n)
    degenerate: bool         # series constant to within its resolution
    oversampled: bool        # one of the oversampling checks fired
    warnings: list[str] = field(default_factory=list)

    @property
    def meaningful(self) -> bool:
        """False when K carries no information (degenerate series)."""
        return not self.degenerate


def phi_on_circle(phi_rad):
    """phi wrapped onto the circle with the cut opposite its circular mean, in rad.

    Wrapping at +-pi would cut an orbit that sits near the top (or a wide
    orbit that reaches past +-pi) into two pieces whose jumps look like
    diffusion to the 0-1 test; cutting where the orbit is not avoids that.
    For an orbit that covers the whole circle any cut is as good.
    """
    phi = np.asarray(phi_rad, dtype=float)
    return wrap_angle(phi, float(np.angle(np.exp(1j * phi).mean())))


def subsample(t_s, x, step_s: float):
    """Sample ``x(t)`` every ``step_s`` seconds (linear interpolation).

    Returns ``(t_new_s, x_new)`` on the grid ``t[0] + k * step_s``.  For a
    uniform input whose sampling interval divides ``step_s`` this simply
    picks every m-th sample.  A flow sampled at its recording rate is
    oversampled for the 0-1 test; see docs/chaos.md for the step to use.
    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(x, dtype=float)
    if t.ndim != 1 or t.shape != y.shape:
        raise RigError(f"t has shape {t.shape} and x {y.shape}; need two 1-D arrays of "
                       "the same length", field="t, x")
    if not np.all(np.diff(t) > 0):
        raise RigError("times must increase strictly", field="t")
    if not (np.isfinite(step_s) and step_s > 0):
        raise RigError(f"step_s is {step_s}; it must be a positive number of seconds",
                       field="step_s")
    n = int(np.floor((t[-1] - t[0]) / step_s * (1 + 1e-12))) + 1
    grid = t[0] + step_s * np.arange(n)
    return grid, np.interp(grid, t, y)


def translation_variables(x, c: float):
    """``p_c(n), q_c(n)`` for ``n = 1..N`` (paper Eq. 9), for one c in rad."""
    x = np.asarray(x, dtype=float)
    j = np.arange(1, x.size + 1)
    return np.cumsum(x * np.cos(j * c)), np.cumsum(x * np.sin(j * c))


def mean_square_displacement(x, c, n_cut: int):
    """``M_c(n)`` for ``n = 1..n_cut`` (Eq. 10) by FFT autocorrelation.

    ``M_c(n) = 1/(N-n) sum_{j=1}^{N-n} |z(j+n) - z(j)|^2`` with
    ``z = p_c + i q_c``.  Expanding the square, the cross term is the
    autocorrelation of z at lag n, which one zero-padded FFT gives for all
    lags at once.  ``c`` may be a scalar or a 1-D array; the result has shape
    ``(n_cut,)`` or ``(len(c), n_cut)``.
    """
    x = np.asarray(x, dtype=float)
    cs = np.atleast_1d(np.asarray(c, dtype=float))
    N = x.size
    if not 1 <= n_cut < N:
        raise RigError(f"n_cut is {n_cut}; it must lie in [1, N-1] = [1, {N - 1}]",
                       field="n_cut")
    j = np.arange(1, N + 1)
    lags = np.arange(1, n_cut + 1)
    L = sfft.next_fast_len(N + n_cut)       # no circular wrap for lags <= n_cut
    out = np.empty((cs.size, n_cut))
    for lo in range(0, cs.size, _CHUNK):
        cc = cs[lo:lo + _CHUNK, None]
        z = np.cumsum(x * np.exp(1j * j * cc), axis=1)
        # M_c is blind to a constant shift of z; removing the mean keeps the
        # three terms below small, so less cancels between them.
        z -= z.mean(axis=1, keepdims=True)
        Z = sfft.fft(z, n=L, axis=1)
        cross = sfft.ifft(Z * Z.conj(), axis=1)[:, 1:n_cut + 1].real
        sq = np.abs(z) ** 2
        csum = np.cumsum(sq, axis=1)
        total = csum[:, -1:]
        head = csum[:, N - lags - 1]            # sum_{j=1}^{N-n} |z(j)|^2
        tail = total - csum[:, lags - 1]        # sum_{j=n+1}^{N} |z(j)|^2
        out[lo:lo + _CHUNK] = (head + tail - 2 * cross) / (N - lags)
    return out[0] if np.ndim(c) == 0 else out


def oscillatory_term(mean_x: float, c, n_cut: int):
    """``V_osc(c, n) = (E x)^2 (1 - cos(n c)) / (1 - cos c)`` for n = 1..n_cut."""
    cs = np.atleast_1d(np.asarray(c, dtype=float))[:, None]
    n = np.arange(1, n_cut + 1)
    v = mean_x ** 2 * (1 - np.cos(n * cs)) / (1 - np.cos(cs))
    return v[0] if np.ndim(c) == 0 else v


def _k_correlation(D):
    """Correlation of each row of D with n = 1..n_cut (Eq. 12)."""
    n = np.arange(1, D.shape[1] + 1, dtype=float)
    dn = n - n.mean()
    dD = D - D.mean(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (dD @ dn) / np.sqrt((dD ** 2).sum(axis=1) * (dn ** 2).sum())


def _k_regression(D):
    """Slope of log(D - min D) against log n (Eq. 11, as in GM 2009).

    D_c can be negative, so the authors shift it by its minimum; the lag
    where the shifted value is exactly 0 has no logarithm and is left out.
    """
    logn = np.log(np.arange(1, D.shape[1] + 1, dtype=float))
    Dt = D - D.min(axis=1, keepdims=True)
    K = np.empty(D.shape[0])
    for i, row in enumerate(Dt):
        ok = row > 0
        if ok.sum() < 2:
            K[i] = np.nan
            continue
        K[i] = np.polyfit(logn[ok], np.log(row[ok]), 1)[0]
    return K


def zero_one_test(x, *, n_c: int = 100, seed: int = 0, method: str = "correlation",
                  c=None, n_cut: int | None = None, c_pq: float = 1.0,
                  resolution: float = 0.0, constant_rtol: float = 1e-6) -> ZeroOneResult:
    """Gottwald-Melbourne 0-1 test on a 1-D series ``x`` (any unit).

    n_c: number of random c values, drawn in (pi/5, 4 pi/5) rad with ``seed``.
    method: "correlation" (recommended by the authors) or "regression".
    c: explicit c values in rad instead of random ones.
    n_cut: largest lag; default N // 10.
    c_pq: c in rad for which p_c, q_c are returned (paper Fig. 6 uses 1.0).
    resolution: resolution of x in its own unit (e.g. an encoder step
        2 pi/4096 rad); a series whose standard deviation is at most this
        (or at most ``constant_rtol`` times its largest magnitude, the
        rounding floor of computed data) counts as constant: ``K = nan``,
        ``degenerate = True`` and a warning.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise RigError(f"x has shape {x.shape}; the 0-1 test takes one 1-D series", field="x")
    if x.size < MIN_SAMPLES:
        raise RigError(f"x has {x.size} samples; the 0-1 test needs at least {MIN_SAMPLES} "
                       f"(and {SHORT_SAMPLES} or more to be reliable)", field="x")
    bad = ~np.isfinite(x)
    if bad.any():
        raise RigError(f"x has {bad.sum()} non-finite values (first at index "
                       f"{np.flatnonzero(bad)[0]}); remove or fill them first", field="x")
    if method not in ("correlation", "regression"):
        raise RigError(f"method is {method!r}; use 'correlation' or 'regression'", field="method")
    N = x.size
    n_cut = N // 10 if n_cut is None else int(n_cut)
    if c is None:
        if n_c < 1:
            raise RigError(f"n_c is {n_c}; it must be at least 1", field="n_c")
        c = np.random.default_rng(seed).uniform(C_MIN, C_MAX, n_c)
    c = np.sort(np.atleast_1d(np.asarray(c, dtype=float)))
    if np.any((c <= 0) | (c >= np.pi)):
        raise RigError("every c must lie in (0, pi) rad", field="c")

    p, q = translation_variables(x, c_pq)
    warnings: list[str] = []
    if N < SHORT_SAMPLES:
        warnings.append(
            f"too short: {N} samples (n_cut = {n_cut} lags); K_c scatters widely below "
            f"{SHORT_SAMPLES} samples. Record longer, or sample more often (a smaller "
            "time step, as long as the series does not become oversampled).")

    spread = x.std()
    floor = max(resolution, constant_rtol * np.abs(x).max())
    if spread <= floor:
        warnings.append(
            f"degenerate: the series is constant to within {floor:.3g} (std {spread:.3g}); "
            "K would be rounding or quantisation noise, so K = nan. A period-1 orbit seen "
            "once per period looks like this: sample phi in time instead (subsample with a "
            "step that is not a multiple of the period), or classify from the section points.")
        nan = np.full(c.size, np.nan)
        return ZeroOneResult(np.nan, c, nan, method, N, n_cut, c_pq, p, q,
                             True, False, warnings)

    D = mean_square_displacement(x, c, n_cut) - oscillatory_term(x.mean(), c, n_cut)
    K_c = _k_correlation(D) if method == "correlation" else _k_regression(D)
    K = float(np.nanmedian(K_c))

    oversampled = False
    ratio = (x.max() - x.min()) / np.abs(np.diff(x)).mean()
    if ratio > OVERSAMPLED_RANGE_RATIO:
        oversampled = True
        warnings.append(
            f"oversampled: (max - min) / mean |x[n+1] - x[n]| = {ratio:.3g} > "
            f"{OVERSAMPLED_RANGE_RATIO:g}; successive samples barely differ. Sample more "
            "coarsely (a larger time step, or once per crank revolution at the Poincare "
            "section).")
    if c.size >= 4:
        mid = c.mean()
        gap = np.nanmedian(K_c[c < mid]) - np.nanmedian(K_c[c >= mid])
        if gap > OVERSAMPLED_KC_GAP:
            oversampled = True
            warnings.append(
                f"oversampled: median K_c is {gap:.2f} higher for c < {mid:.2f} rad than "
                "above; only the low-frequency end of the spectrum carries the dynamics. "
                "Sample more coarsely (a larger time step, or once per crank revolution at "
                "the Poincare section), or restrict c to small values.")
    thirds = np.array_split(x, 3)
    shift = abs(thirds[2].mean() - thirds[0].mean())
    within = max(thirds[0].std(), thirds[2].std())
    if shift > within:
        warnings.append(
            f"drift: the mean of the last third differs from the first by {shift:.3g}, more "
            f"than the spread within a third ({within:.3g}); a trend grows M_c like chaos "
            "does. If x is an unwrapped angle, wrap it (wrap_angle); if it is a transient, "
            "drop it.")
    return ZeroOneResult(K, c, K_c, method, N, n_cut, c_pq, p, q,
                         False, oversampled, warnings)


def k_against_length(x, lengths, **kwargs):
    """K of the first ``n`` samples for each n in ``lengths`` (paper Fig. 8a).

    Keyword arguments go to :func:`zero_one_test`; the same seed (and so the
    same c values) is used for every length.  Returns an array of K.
    """
    x = np.asarray(x, dtype=float)
    return np.array([zero_one_test(x[:int(n)], **kwargs).K for n in lengths])


def k_against_step(t_s, x, steps_s, **kwargs):
    """K of ``x(t)`` subsampled every ``step`` s, for each step in ``steps_s``.

    Keyword arguments go to :func:`zero_one_test`.  Returns an array of K.
    """
    return np.array([zero_one_test(subsample(t_s, x, s)[1], **kwargs).K for s in steps_s])
