"""Model diagnosis: what the simulation gets wrong, which effect is missing, and what adding it gains.

Given recorded runs and a start parameter set, :func:`diagnose`

1. **refits the paper's model** on the runs (a least-squares fit of F_O from
   the start values), so that a parameter that is merely off is never taken
   for a missing effect;
2. **shows the residuals** (``pipeline.diagnosis.residuals``): phi and omega_f against
   the crank angle, their means over the crank phase and over phi, their
   crank-harmonic spectra, and their size against the measurement noise
   estimated from the recordings themselves;
3. **ranks the candidate effects by their signature**: the paper's
   inverse-dynamics residual r = M q'' + N q'^2 + w + r_e - f_e on the
   measured motion is regressed on each effect's columns
   (``model.signatures``) after the columns of the baseline's own fitted
   parameters have been projected out, so an effect the baseline can mimic
   scores only what it explains beyond that;
4. **settles by held-out validation**: every candidate is refitted with the
   baseline (its parameters plus the effect's), and each run is predicted by
   a fit to the other runs (leave one run out); the gain on the held-out runs
   is tested, revolution by revolution, against its own scatter. A cause is
   named only when the gain is significant at a family-wise level over all
   candidates, and not when two candidates do equally well;
5. reports the extended model (the effect's parameters with uncertainty, a
   parameter file with it switched on), the held-out F_O before and after,
   the 0-1 test K of experiment and simulation, and whether a residual well
   above the noise remains (``unexplained``: how an effect outside the
   catalogue shows).

Every threshold comes from the data: the noise level of the recordings, the
scatter of the held-out gain between revolutions, a family-wise error rate
(docs/diagnose.md).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from scipy import signal, stats

from model.effects import CATALOGUE, effect_by_name
from model.errors import RigError
from model.params import Params, paper_params
from model.signatures import Motion, residual, signature
from pipeline.fit.config import EFFECT_PREFIX, FitConfig, param_value, with_values
from pipeline.fit.identify import Objective, Run, integrated_autocorrelation
from pipeline.diagnosis.residuals import NoiseLevel, RunResiduals, noise_level, run_residuals
from pipeline.data.signals import AngleSeries, angle_series

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class DiagnoseSettings:
    """How the diagnosis runs. The defaults are what ``rig diagnose`` uses."""

    candidates: tuple[str, ...] | None = None  # effect names to try (None: the whole catalogue)
    refit: int = 3                 # leading candidates by signature refitted and validated ...
    refit_screened: int = 2        # ... and by the scan of their magnitude
    fit_iterations: int = 25       # residual evaluations of each full-data least-squares fit
    fold_iterations: int = 10      # of each leave-one-out fit (they start next to their answer)
    stage_s: float = 5.0           # each start is first fitted on this much of each run, s
    stage_iterations: int = 50     # residual evaluations of each of those first fits
    full_starts: int = 2           # the best first fits that go on to a fit on the whole runs
    scan_s: float = 5.0            # length of each run in the scan of an effect's magnitude, s
    scan_iterations: int = 5       # residual evaluations of the fit from each point of that scan
    family_alpha: float = 1e-3     # family-wise false-alarm rate over all candidates
    tie_z: float = 2.0             # two candidates whose held-out difference is below this z are a tie
    derivative_window_s: float = 0.04   # Savitzky-Golay window for the measured accelerations, s
    decimate: int = 4              # every n-th sample in the signature regression
    parting_rad: float = 0.5       # a run whose phi residual exceeds this has parted from the model
    workers: int | None = None


# ---------------------------------------------------------------------------
# measured motion and the signature regression


def measured_motion(run: Run, window_s: float, decimate: int = 1) -> Motion:
    """The recording's motion with velocities and accelerations from a Savitzky-Golay filter.

    A cubic over ``window_s`` seconds: short against the pendulum's period
    (0.8 s) and the crank's (0.6-1 s), long enough that the second derivative
    of a quantised angle is not noise.
    """
    rec = run.recording
    dt = 1.0 / run.rate_hz
    n = _window(len(rec), window_s / dt)
    out = {}
    for name, x in (("theta", rec.theta_rad), ("phi", rec.phi_rad)):
        out[name] = signal.savgol_filter(x, n, 3, deriv=0)
        out[name + "_dot"] = signal.savgol_filter(x, n, 3, deriv=1, delta=dt)
        out[name + "_ddot"] = signal.savgol_filter(x, n, 3, deriv=2, delta=dt)
    sl = slice(n, len(rec) - n, decimate)  # the filter's ends are extrapolations
    return Motion(rec.time_s[sl], out["theta"][sl], out["phi"][sl], out["theta_dot"][sl], out["phi_dot"][sl],
                  out["theta_ddot"][sl], out["phi_ddot"][sl], run.profile(rec.time_s[sl]))


def _window(n_samples: int, width: float) -> int:
    """An odd Savitzky-Golay window of about ``width`` samples, at least 5, at most the series."""
    n = max(5, int(round(width)) | 1)
    return min(n, n_samples if n_samples % 2 else n_samples - 1)


@dataclass(frozen=True)
class SignatureScore:
    """How much of the inverse-dynamics residual one candidate explains beyond the baseline's parameters."""

    effect: str
    explained: float               # fraction of the (weighted) residual sum of squares it removes
    values: dict                   # the effect's parameters that the regression suggests
    column: str                    # the column (or pair) that explains it


def _weights(r: np.ndarray) -> float:
    """1 / the residual's high-frequency scale: the noise of the differentiated data."""
    d = np.diff(r)
    s = 1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0)
    return 1.0 / max(s, 1e-12 * (np.abs(r).max() + 1e-300))


def signature_scores(params: Params, motions: Sequence[Motion],
                     candidates: Sequence[str]) -> list[SignatureScore]:
    """Rank candidates by the share of the paper's inverse-dynamics residual their columns explain.

    ``params`` is the baseline refitted to these runs: what a change of its
    parameters could absorb has been absorbed by the fit, so the residual on
    the measured motion is what is left of the missing effect, and each
    candidate's columns are regressed on it alone. (Projecting the
    parameters' own derivatives out as well does not work: the residual is
    linear in most of them, so their span plus almost any column reproduces it
    exactly, docs/diagnose.md.) Each row (theta, phi) of each run is weighted
    by its high-frequency noise.
    """
    rows, cands, sigs = [], {c: [] for c in candidates}, {}
    for mo in motions:
        r1, r2 = residual(params, mo)
        w1, w2 = _weights(r1), _weights(r2)
        rows.append(np.concatenate([w1 * r1, w2 * r2]))
        for c in candidates:
            s = signature(c, params, mo)
            cands[c].append(np.vstack([w1 * s.q_theta, w2 * s.q_phi]))
            sigs[c] = s
    r = np.concatenate(rows)
    rss = float(r @ r)
    scores = []
    for c in candidates:
        C = np.vstack(cands[c])
        sig = sigs[c]
        effect = effect_by_name(c)
        head = effect.param(effect.headline)
        best = (0.0, None, None)
        if sig.kind in ("single", "grid"):
            for j in range(C.shape[1]):
                cj = C[:, j]
                nn = float(cj @ cj)
                if not nn > 0:
                    continue
                coef = float(cj @ r) / nn
                if head.scale == "log" and coef <= 0:
                    continue  # a magnitude that must be positive cannot explain this
                gain = coef * coef * nn
                if gain > best[0]:
                    best = (gain, sig.values(coef, j), sig.names[j])
        else:  # components, used together
            coef, *_ = np.linalg.lstsq(C, r, rcond=None)
            best = (float(np.sum((C @ coef) ** 2)), sig.values(coef), " + ".join(sig.names))
        gain, values, column = best
        scores.append(SignatureScore(c, gain / rss if rss > 0 else 0.0, values or {}, column or ""))
    scores.sort(key=lambda s: -s.explained)
    return scores


# ---------------------------------------------------------------------------
# fits and held-out predictions


@dataclass(frozen=True, eq=False)
class Fit:
    """A least-squares fit of a model (the baseline or the baseline plus one effect) to some runs."""

    effect: str | None
    params: Params
    f: float              # F_O on the runs it was fitted to
    names: tuple[str, ...]
    values: np.ndarray    # the fitted parameters, SI
    se: np.ndarray        # their standard errors, SI (residual autocorrelation taken into account)
    jacobians: int
    seconds: float


def _clip_values(effect: str, values: dict) -> dict:
    out = {}
    for prm in effect_by_name(effect).params:
        v = float(values.get(prm.key, prm.default))
        if not math.isfinite(v):
            v = prm.default
        lo, hi = prm.lower, prm.upper
        if prm.scale == "log":
            v = min(max(v, lo * 1.01), hi / 1.01)
        else:
            v = min(max(v, lo + 0.01 * (hi - lo)), hi - 0.01 * (hi - lo))
        out[prm.key] = v
    return out


X_SCALE = "jac"
FTOL = 1e-12
_FAILED = 1e3  # a residual where a simulation failed: the trust region steps back


def fit_model(runs: Sequence[Run], config: FitConfig, start: Params, iterations: int, effect: str | None = None,
              workers: int | None = None, duration_s: float | None = None) -> Fit:
    """Least-squares fit of F_O = |r|^2 from ``start``: scipy's bounded trust region, forward differences.

    The config's parameters (and the effect's, if given) are fitted in the
    config's scaled space. Each Jacobian is one batch of n + 1 residual
    vectors on all cores, at the fit's integration tolerance (smooth enough:
    nearby parameter sets take nearly the same steps). The standard errors
    come from the last Jacobian with the residual's autocorrelation along
    each run taken into account (``pipeline.fit.identify.residual_covariance``).
    """
    from scipy.optimize import least_squares

    from pipeline.fit.identify import residual_covariance

    t0 = time.perf_counter()
    cfg = config.with_effect(effect) if effect is not None else config
    objective = Objective(runs, cfg, start, duration_s, workers=workers)
    lo, hi = objective.bounds
    h = cfg.sens_step
    n_res = sum(sl.stop - sl.start for _, _, sl in objective.residual_layout())
    cache = {}

    def vectors(points):
        vecs = objective.residual_vectors(points)
        return [v if v is not None else np.full(n_res, _FAILED) for v in vecs]

    def fun(z):
        key = np.asarray(z, float).tobytes()
        if key not in cache:
            cache[key] = vectors([z])[0]
        return cache[key]

    jac_count = [0]
    last = {}

    def jac(z):
        jac_count[0] += 1
        z = np.asarray(z, float)
        steps = np.where(z + h <= hi, h, -h)
        pts = [z + steps[k] * np.eye(z.size)[k] for k in range(z.size)]
        vecs = vectors(pts)
        r0 = fun(z)
        J = np.column_stack([(v - r0) / steps[k] for k, v in enumerate(vecs)])
        last["J"], last["r"] = J, r0
        return J

    x0 = np.clip(objective.x0, np.nextafter(lo, np.inf), np.nextafter(hi, -np.inf))
    res = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf", x_scale=X_SCALE,
                        max_nfev=max(2, int(iterations)), ftol=FTOL, xtol=FTOL, gtol=1e-12)
    x = np.asarray(res.x, float)
    r = fun(x)
    f = float(r @ r)
    if "J" not in last:
        jac(x)
    blocks = [sl for _, _, sl in objective.residual_layout()]
    cov = residual_covariance(last["J"], last["r"], blocks)[0]
    se_x = np.sqrt(np.where(np.isfinite(np.diag(cov)), np.maximum(np.diag(cov), 0.0), np.inf))
    values = objective.values_at(x)
    se = np.array([v * s if spec.scale == "log" else spec.unit_step * s
                   for v, s, spec in zip(values, se_x, objective.specs)])
    return Fit(effect, objective.params_at(x), f, cfg.names, values, se, jac_count[0], time.perf_counter() - t0)


def _headline_grid(prm, anchors: Sequence[float]) -> list[float]:
    """Values of an effect's headline for the scan, around each anchor, within the bounds.

    The anchors are the signature's suggestions and the catalogue's typical
    magnitude. A refitted baseline hides part of an effect, so a suggestion
    tends to under-state it: the grid reaches ten times above an anchor (and
    a third below); for a signed headline both signs are tried.
    """
    vals = []
    for a in anchors:
        if prm.scale == "log":
            a = a if a > prm.lower else prm.default
            vals += [a * f for f in (0.3, 1.0, 3.0, 10.0)]
        else:
            a = a if a != 0 else prm.default
            vals += [a * f for f in (0.5, 1.0, 2.0, -1.0)]
    vals = sorted(min(max(v, prm.lower), prm.upper) for v in vals)
    out = []
    for v in vals:  # one point where two anchors' grids come within 20 % of each other
        if not out or abs(v - out[-1]) > 0.2 * max(abs(v), abs(out[-1])):
            out.append(v)
    return out


@dataclass(frozen=True)
class Screen:
    """The scan of one candidate: its best points, as starts, and what they gain on the scan window."""

    effect: str
    starts: tuple[Params, ...]     # the best points of the scan, best first
    f: float                       # F_O of the best point on the scan window
    gain: float                    # 1 - f / (the baseline's F_O on the window, given the same fit)


def screen(runs: Sequence[Run], config: FitConfig, base: Params, effect: str, suggested: Sequence[dict],
           duration_s: float, iterations: int, f_base: float, keep: int = 2,
           workers: int | None = None) -> Screen:
    """Scan of an effect's headline: a few least-squares steps of baseline plus effect from each grid value.

    Where a baseline parameter has absorbed part of an effect (T_S takes the
    mean of a load-dependent slider friction, b1 and I_O an imbalance of the
    crank), the signature regression on the refitted baseline sees little of
    it, and F_O has valleys that a fit from one start does not leave. So from
    each value of a coarse grid of the headline (around the signature's
    suggestions and the catalogue's typical magnitude; the effect's other
    parameters at a suggestion or their typical value) the baseline's and the
    effect's parameters together get ``iterations`` least-squares steps on the
    first ``duration_s`` of each run. (Holding the effect fixed while the
    baseline moves does not work: the baseline has taken up the effect, and
    a few steps do not give it back.) The best points are the starts of the
    candidate's own fit, and the best F_O against ``f_base`` (the baseline's,
    fitted the same way) ranks the candidates next to their signature.
    """
    eff = effect_by_name(effect)
    head = eff.param(eff.headline)
    typical = {p.key: p.default for p in eff.params}
    others = [dict(s) for s in suggested if s] + [typical]
    tried, seen = [], set()
    for rest in others:
        # around this suggestion's own magnitude and the typical one: a suggestion's other parameters
        # belong with its magnitude
        for v in _headline_grid(head, [float(rest.get(head.key, head.default)), head.default]):
            values = _clip_values(effect, {**rest, head.key: v})
            key = tuple(round(x, 6) for x in values.values())
            if key in seen:
                continue
            seen.add(key)
            try:
                start = base.with_effect(effect, **values)
            except RigError:
                continue
            f = fit_model(runs, config, start, iterations, effect=effect, workers=workers, duration_s=duration_s)
            if math.isfinite(f.f):
                tried.append((f.f, f.params))
    tried.sort(key=lambda fp: fp[0])
    best = tried[0][0] if tried else math.inf
    gain = 1.0 - best / f_base if f_base > 0 and math.isfinite(best) else 0.0
    return Screen(effect, tuple(p for _, p in tried[:keep]), best, gain)


@dataclass(frozen=True, eq=False)
class HeldOut:
    """A model's prediction of one run it was not fitted to, on the run's angle grid."""

    run: int
    sim: AngleSeries | None     # None: the simulation failed
    exp: AngleSeries
    integral: float             # the run's part of F_O's numerator (rad), inf if the simulation failed
    length: float               # |theta_f - theta_0| of the run, rad
    point_f: np.ndarray         # w_phi dphi^2 + w_omega domega^2 at each grid point (trapezoid-weighted, rad)


def predict(run: Run, index: int, config: FitConfig, params: Params, workers: int | None = None) -> HeldOut:
    """Simulate ``run`` with ``params`` and compare it with the recording (angle domain)."""
    objective = Objective([run], config, params, None, rtol=config.sens_rtol, atol=config.sens_rtol,
                          workers=workers)
    (sim,) = objective.simulate_series([(params, 0)])
    exp = objective.exps[0]
    if sim is None:
        return HeldOut(index, None, exp, math.inf, exp.length_rad, np.full(len(exp), math.inf))
    d = config.w_phi * (sim.phi_rad - exp.phi_rad) ** 2 + config.w_omega * (sim.omega_f_rad_s - exp.omega_f_rad_s) ** 2
    w = np.full(len(exp), exp.step_rad)
    w[0] = w[-1] = 0.5 * exp.step_rad
    point = w * d
    return HeldOut(index, sim, exp, float(point.sum()), exp.length_rad, point)


def _blocks(point: np.ndarray, step_rad: float) -> np.ndarray:
    """Sums of a per-grid-point quantity over whole crank revolutions."""
    n = max(1, int(round(TWO_PI / step_rad)))
    m = len(point) // n
    return point[: m * n].reshape(m, n).sum(axis=1)


def paired_z(a: Sequence[HeldOut], b: Sequence[HeldOut]) -> tuple[float, float]:
    """z of the held-out improvement of b over a, and b's relative gain in held-out F_O.

    In each held-out run, d_k = a's minus b's squared residual summed over
    crank revolution k; the run's z is mean(d) over its standard error, the
    error inflated by the integrated autocorrelation time of d; the runs'
    z are combined by Stouffer's rule, so that one run with large residuals
    does not drown the others.
    """
    fa = sum(h.integral for h in a)
    fb = sum(h.integral for h in b)
    gain = (fa - fb) / fa if (fa > 0 and math.isfinite(fa)) else 0.0
    zs = []
    for ha, hb in zip(a, b):
        if not (math.isfinite(ha.integral) and math.isfinite(hb.integral)):
            if math.isfinite(ha.integral) != math.isfinite(hb.integral):
                return (-math.inf, -math.inf) if math.isfinite(ha.integral) else (math.inf, 1.0)
            continue
        d = _blocks(ha.point_f, ha.exp.step_rad) - _blocks(hb.point_f, hb.exp.step_rad)
        if len(d) < 4:
            continue
        tau = integrated_autocorrelation(d)
        sd = float(np.std(d, ddof=1))
        if sd == 0.0:
            continue
        zs.append(float(d.mean()) / (sd * math.sqrt(tau / len(d))))
    if not zs:
        return 0.0, gain
    return float(sum(zs) / math.sqrt(len(zs))), gain


def run_gains(a: Sequence[HeldOut], b: Sequence[HeldOut]) -> tuple[float, ...]:
    """b's relative gain in held-out F_O over a, run by run (-inf where b's simulation failed)."""
    out = []
    for ha, hb in zip(a, b):
        if not math.isfinite(hb.integral):
            out.append(-math.inf)
        elif ha.integral > 0 and math.isfinite(ha.integral):
            out.append((ha.integral - hb.integral) / ha.integral)
        else:
            out.append(0.0)
    return tuple(out)


def noise_objective(remeasured: Sequence, config: FitConfig) -> tuple[float, float]:
    """F_O of the measurement noise alone over the runs, and its standard deviation.

    The noise is a model's simulation re-measured minus clean (:func:`remeasure`);
    the standard deviation of its F_O comes from its scatter between crank
    revolutions (autocorrelation taken into account). A fit that lowers F_O by
    less than a few of these has found nothing the noise could not give.
    """
    total, var, length = 0.0, 0.0, 0.0
    for rm in remeasured:
        if rm is None:
            continue
        a, b = rm.measured, rm.clean
        d = config.w_phi * (a.phi_rad - b.phi_rad) ** 2 + config.w_omega * (a.omega_f_rad_s - b.omega_f_rad_s) ** 2
        w = np.full(len(a), a.step_rad)
        w[0] = w[-1] = 0.5 * a.step_rad
        blocks = _blocks(w * d, a.step_rad)
        total += float(np.sum(w * d))
        length += a.length_rad
        if len(blocks) >= 4:
            var += float(np.var(blocks, ddof=1)) * len(blocks) * integrated_autocorrelation(blocks)
    if length == 0:
        return math.nan, math.nan
    return total / length, math.sqrt(var) / length


def held_out_objective(preds: Sequence[HeldOut]) -> float:
    """F_O over held-out predictions: sum of their integrals over sum of their lengths."""
    return float(sum(h.integral for h in preds) / sum(h.length for h in preds))


# ---------------------------------------------------------------------------
# what is left after the best model


def _hf_sigma(x: np.ndarray) -> float:
    """Scale of the high-frequency part of a series: robust RMS of its second differences / sqrt(6)."""
    d2 = np.diff(x, 2)
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


@dataclass(frozen=True, eq=False)
class Remeasured:
    """A model's simulation of a run, seen clean and through the rig's measurement."""

    clean: AngleSeries
    measured: AngleSeries
    noise: NoiseLevel          # RMS of measured minus clean on the grid: the measurement's floor
    extra_noise_rad: tuple[float, float]  # white noise on theta, phi beyond the encoders' quantisation


def remeasure(run: Run, config: FitConfig, params: Params, seed: int = 0) -> Remeasured | None:
    """Simulate the run with ``params`` and pass the motion through the rig's measurement once more.

    The measurement is the recording's encoders (quantised at mid-count, when
    the recording gives their resolution) plus white noise matched to the
    recording: enough that the re-measured simulation's high-frequency scale
    equals the recording's. Measured minus clean, through the same filter and
    angle grid, is the noise floor of this run's residual: it includes what the
    quantisation does through G_f and through the first-arrival rule (a
    smoothing of the recording cannot separate that low-frequency part from
    the motion).
    """
    from model.integrate import simulate

    e = run.series
    end = float(e.t_s[np.isfinite(e.t_s)][-1]) if np.isfinite(e.t_s).any() else run.end_s
    job = run.job(params, (run.t0_s, max(end, run.t0_s + 1.0 / run.rate_hz) + 0.05), rtol=config.rtol,
                  atol=config.atol)
    res = simulate(**job)
    if not res.success:
        return None
    rec = run.recording
    enc = rec.meta.encoder
    steps = (TWO_PI / enc.theta_counts_per_rev, TWO_PI / enc.phi_counts_per_rev) if enc else (None, None)

    def measure(x, step, sigma, rng):
        y = x + sigma * rng.standard_normal(x.size) if sigma > 0 else x
        return (np.floor(y / step) + 0.5) * step if step else y

    quiet = np.random.default_rng(seed)
    extra = []
    for x, r, step in ((res.theta, rec.theta_rad, steps[0]), (res.phi, rec.phi_rad, steps[1])):
        got = _hf_sigma(r)
        base = _hf_sigma(measure(x, step, 0.0, quiet))
        extra.append(math.sqrt(max(got * got - base * base, 0.0)) if got > 1.05 * base else 0.0)
    rng = np.random.default_rng(seed)
    th = measure(res.theta, steps[0], extra[0], rng)
    ph = measure(res.phi, steps[1], extra[1], rng)

    def series(theta, phi):
        return angle_series(res.t, theta, phi, T_f_s=config.T_f_s, step_rad=config.step_rad, direction=e.direction,
                            theta0_rad=e.theta0_rad, n_points=len(e), rate_hz=run.rate_hz,
                            omega0_rad_s=run.initial[2])

    clean, measured = series(res.theta, res.phi), series(th, ph)
    noise = NoiseLevel(theta_rad=float(extra[0]), phi_rad=_rms(measured.phi_rad - clean.phi_rad),
                       omega_rad_s=_rms(measured.omega_f_rad_s - clean.omega_f_rad_s),
                       theta_step_rad=steps[0], phi_step_rad=steps[1])
    return Remeasured(clean, measured, noise, (float(extra[0]), float(extra[1])))


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@dataclass(frozen=True)
class Leftover:
    """The systematic part of a model's residual against the measurement noise (one run).

    noise: RMS of the model's own simulation re-measured minus clean
    (:func:`remeasure`); systematic: the residual's RMS with that noise taken
    out in quadrature. Both on the angle grid, through the same filter.
    """

    run: str
    phi_systematic_rad: float
    phi_noise_rad: float
    omega_systematic_rad_s: float
    omega_noise_rad_s: float

    @property
    def above_noise(self) -> bool:
        """The systematic residual is well above the noise: more than three times it (nine times its
        power), in phi or in omega_f. A fit that stopped in one of F_O's shallow local minima leaves
        up to about twice the noise (docs/diagnose.md)."""
        return (self.phi_systematic_rad > WELL_ABOVE * self.phi_noise_rad
                or self.omega_systematic_rad_s > WELL_ABOVE * self.omega_noise_rad_s)


WELL_ABOVE = 3.0


def leftover(name: str, exp: AngleSeries, rm: Remeasured | None) -> Leftover:
    """What a model still gets wrong in one run, beyond what the measurement alone explains."""
    if rm is None:
        return Leftover(name, math.inf, math.nan, math.inf, math.nan)
    tot_phi = _rms(exp.phi_rad - rm.clean.phi_rad)
    tot_om = _rms(exp.omega_f_rad_s - rm.clean.omega_f_rad_s)
    return Leftover(name, math.sqrt(max(tot_phi ** 2 - rm.noise.phi_rad ** 2, 0.0)), rm.noise.phi_rad,
                    math.sqrt(max(tot_om ** 2 - rm.noise.omega_rad_s ** 2, 0.0)), rm.noise.omega_rad_s)


# ---------------------------------------------------------------------------
# the diagnosis


@dataclass(frozen=True, eq=False)
class Candidate:
    """One candidate effect: its signature score, its fit and its held-out validation."""

    effect: str
    signature: SignatureScore
    fit: Fit
    folds: tuple[Fit, ...]
    held_out: tuple[HeldOut, ...]
    objective: float               # held-out F_O
    gain: float                    # relative held-out gain over the baseline
    z: float                       # its significance (revolution-by-revolution paired test)
    fit_gain: float                # F_O of the baseline (given the same chance) minus the candidate's, all runs
    fit_z: float                   # fit_gain over the standard deviation of the noise's own F_O
    magnitude: float               # the headline value of the full-data fit, SI
    magnitude_se: float            # its standard error (sensitivity at the fit), SI
    fold_magnitudes: tuple[float, ...]
    screen_gain: float             # what the best point of its scan gains on the scan window
    run_gains: tuple[float, ...]   # relative held-out gain on each left-out run

    @property
    def values(self) -> dict:
        return dict(self.fit.params.effects.get(self.effect, {}))


@dataclass(frozen=True, eq=False)
class Diagnosis:
    """The outcome of :func:`diagnose` (see its docstring, and ``to_json``)."""

    sources: tuple[str, ...]
    baseline: Fit
    baseline_folds: tuple[Fit, ...]
    baseline_held_out: tuple[HeldOut, ...]
    baseline_objective: float
    residuals: tuple[RunResiduals, ...]      # of the baseline's full-data fit
    noise: tuple[NoiseLevel, ...]
    signatures: tuple[SignatureScore, ...]   # every candidate's signature score, best first
    screens: tuple[Screen, ...]              # every candidate's scan, in the order of the signatures
    candidates: tuple[Candidate, ...]        # the leading ones, refitted, in order of held-out gain
    noise_objective: float                   # F_O of the measurement noise alone (the floor of any fit)
    noise_objective_sd: float                # its standard deviation
    cause: str | None
    ambiguous: tuple[str, ...]               # candidates that tie with the best (then cause is None)
    z_critical: float
    extended: Params                         # the baseline fit with the cause switched on (= baseline if None)
    extended_objective: float
    leftovers: tuple[Leftover, ...]          # of the extended model fitted to all runs
    baseline_leftovers: tuple[Leftover, ...]  # of the paper's model fitted to all runs
    unexplained: bool
    runs: tuple[Run, ...]                    # as compared (a run may be cut where it parts from the model)
    baseline_series: tuple[AngleSeries | None, ...]   # the fitted models' simulations on each run's grid
    extended_series: tuple[AngleSeries | None, ...]
    chaos: tuple[dict, ...]                  # per run: the 0-1 test K of recording, paper's model, extended model
    notes: tuple[str, ...]
    seconds: dict = field(default_factory=dict)

    @property
    def gain_percent(self) -> float:
        if self.baseline_objective <= 0:
            return 0.0
        return 100.0 * (self.baseline_objective - self.extended_objective) / self.baseline_objective

    def candidate(self, name: str) -> Candidate:
        for c in self.candidates:
            if c.effect == name:
                return c
        raise KeyError(name)


def _fold_runs(runs, i):
    return [r for k, r in enumerate(runs) if k != i]


def _parted(runs: Sequence[Run], fit: Fit, config: FitConfig, limit_rad: float, workers) -> tuple[list[Run], list[str]]:
    """Cut each run where the baseline and the recording part for good (a chaotic run), with a note."""
    out, notes = [], []
    for i, run in enumerate(runs):
        h = predict(run, i, config, fit.params, workers)
        if h.sim is None:
            out.append(run)
            continue
        r = np.abs(h.exp.phi_rad - h.sim.phi_rad)
        over = np.flatnonzero(r > limit_rad)
        if over.size and over[0] < len(r) - 1:
            j = int(over[0])
            t_cut = float(h.exp.t_s[j])
            if t_cut - run.t0_s < 2.0:
                notes.append(f"{run.source}: the simulation parts from the recording after "
                             f"{t_cut - run.t0_s:.2f} s; the run is kept whole, but its comparison is poor")
                out.append(run)
                continue
            series = run.series.first_seconds(t_cut, source=run.source)
            out.append(replace(run, series=series))
            notes.append(f"{run.source}: the simulation and the recording part after {t_cut - run.t0_s:.1f} s "
                         f"(|phi residual| > {limit_rad} rad): chaotic or not yet settled motion cannot be compared "
                         "point by point beyond that, so only that first part is used")
        else:
            out.append(run)
    return out, notes


def diagnose(runs: Sequence[Run], start: Params, config: FitConfig, settings: DiagnoseSettings = DiagnoseSettings(),
             progress: Callable[[str], None] | None = None) -> Diagnosis:
    """Diagnose the model on the runs (see the module docstring); ``start`` is where the refit begins."""
    say = progress or (lambda text: None)
    clock = {}
    t0 = time.perf_counter()
    if len(runs) < 2:
        raise RigError("the diagnosis validates on runs left out of the fit: give at least two recordings",
                       field="runs")
    candidates = tuple(settings.candidates) if settings.candidates else tuple(e.name for e in CATALOGUE)
    for c in candidates:
        effect_by_name(c)
    workers = settings.workers
    base_start = start.without_effects()

    say("refitting the paper's model")
    first = fit_model(runs, config, base_start, settings.stage_iterations, workers=workers,
                      duration_s=settings.stage_s)
    baseline = fit_model(runs, config, first.params, settings.fit_iterations, workers=workers)
    runs, notes = _parted(list(runs), baseline, config, settings.parting_rad, workers)
    if any("part after" in n for n in notes):
        baseline = fit_model(runs, config, baseline.params, settings.fit_iterations, workers=workers)
    clock["baseline fit"] = time.perf_counter() - t0

    t = time.perf_counter()
    base_rm = [remeasure(r, config, baseline.params) for r in runs]
    noise = tuple(rm.noise if rm is not None else noise_level(r.recording, config.T_f_s)
                  for r, rm in zip(runs, base_rm))
    res = tuple(run_residuals(r.source or f"run {i + 1}", r.series, rm.clean, nl, skip_rad=TWO_PI)
                for i, (r, rm, nl) in enumerate(zip(runs, base_rm, noise)) if rm is not None)
    noise_f, noise_sd = noise_objective(base_rm, config)
    clock["residuals"] = time.perf_counter() - t

    say("ranking the candidates by their residual signature")
    t = time.perf_counter()
    motions = [measured_motion(r, settings.derivative_window_s, settings.decimate) for r in runs]
    scores = signature_scores(baseline.params, motions, candidates)
    # The refit may have absorbed part of an effect (an imbalance in line with the crank pin is a shift
    # of b1), and so may the given parameters if they were identified without it: the signature on
    # the given parameters and on the paper's values (the physical prior, in the fitted parameters
    # only) shows more of it, and each is a further start.
    references = [base_start]
    paper = base_start.replace(**{n: v for n, v in paper_params().values().items() if n in config.names})
    if paper != base_start:
        references.append(paper)
    ref_scores = [{s.effect: s for s in signature_scores(ref, motions, candidates)} for ref in references]
    clock["signatures"] = time.perf_counter() - t

    say("leave-one-out fits of the paper's model")
    t = time.perf_counter()
    base_folds, base_ho = [], []
    for i in range(len(runs)):
        f = fit_model(_fold_runs(runs, i), config, baseline.params, settings.fold_iterations, workers=workers)
        base_folds.append(f)
        base_ho.append(predict(runs[i], i, config, f.params, workers))
    base_obj = held_out_objective(base_ho)
    clock["baseline folds"] = time.perf_counter() - t

    say(f"screening the {len(candidates)} candidates: a scan of each one's magnitude on the first "
        f"{settings.scan_s:g} s")
    t = time.perf_counter()
    f_window = fit_model(runs, config, baseline.params, settings.scan_iterations, workers=workers,
                         duration_s=settings.scan_s).f
    screens = {sc.effect: screen(runs, config, baseline.params, sc.effect,
                                 [sc.values, *(rs[sc.effect].values for rs in ref_scores)], settings.scan_s,
                                 settings.scan_iterations, f_window, workers=workers) for sc in scores}
    clock["screening"] = time.perf_counter() - t

    # the leading candidates: the best by their signature on the refit and on each reference, and the best
    # by the scan (which sees what the refit absorbed)
    by_screen = sorted(scores, key=lambda sc: -screens[sc.effect].gain)
    by_ref = [max(rs.values(), key=lambda s: s.explained).effect for rs in ref_scores]
    leading = list(scores[: max(1, settings.refit)])
    for sc in [*(s for s in scores if s.effect in by_ref), *by_screen[: max(1, settings.refit_screened)]]:
        if sc not in leading:
            leading.append(sc)
    cands = []
    for k, sc in enumerate(leading):
        say(f"candidate {k + 1}/{len(leading)}: {sc.effect}")
        t = time.perf_counter()
        starts = [baseline.params.with_effect(sc.effect, **_clip_values(sc.effect, sc.values)),
                  *(ref.with_effect(sc.effect, **_clip_values(sc.effect, rs[sc.effect].values))
                    for ref, rs in zip(references, ref_scores)),
                  *screens[sc.effect].starts]
        # Every start is fitted on the first stage_s of the runs, the best ones then on the whole runs.
        # A short window first, as the identification does: over the whole runs F_O has valleys where
        # the baseline's parameters hold part of the effect, and a start from a baseline fitted without
        # it lies in one of them (a tilt of the guide taken up by r and I_O, say).
        short = sorted((fit_model(runs, config, st, settings.stage_iterations, effect=sc.effect, workers=workers,
                                  duration_s=settings.stage_s) for st in starts), key=lambda f: f.f)
        full = min((fit_model(runs, config, s.params, settings.fit_iterations, effect=sc.effect, workers=workers)
                    for s in short[: max(1, settings.full_starts)]), key=lambda f: f.f)
        # The folds start from the full-data fit, as the baseline's folds start from the baseline's: the
        # held-out run has seen both starts alike (docs/diagnose.md).
        folds, ho = [], []
        for i in range(len(runs)):
            f = fit_model(_fold_runs(runs, i), config, full.params, settings.fold_iterations, effect=sc.effect,
                          workers=workers)
            folds.append(f)
            ho.append(predict(runs[i], i, config, f.params, workers))
        z, gain = paired_z(base_ho, ho)
        # the baseline gets the same chance: refitted from the candidate's own baseline part, since
        # F_O has shallow local minima that a fit with one more parameter can step out of
        fair = fit_model(runs, config, full.params.without_effects(), settings.fold_iterations, workers=workers)
        fit_gain = min(baseline.f, fair.f) - full.f
        head = effect_by_name(sc.effect).headline
        k_head = full.names.index(f"{EFFECT_PREFIX}{sc.effect}.{head}")
        cands.append(Candidate(
            effect=sc.effect, signature=sc, fit=full, folds=tuple(folds), held_out=tuple(ho),
            objective=held_out_objective(ho), gain=gain, z=z, fit_gain=fit_gain,
            fit_z=fit_gain / noise_sd if noise_sd > 0 else math.inf,
            magnitude=float(full.params.effects[sc.effect][head]), magnitude_se=float(full.se[k_head]),
            fold_magnitudes=tuple(float(f.params.effects[sc.effect][head]) for f in folds),
            screen_gain=screens[sc.effect].gain, run_gains=run_gains(base_ho, ho)))
        clock[f"candidate {sc.effect}"] = time.perf_counter() - t
    cands.sort(key=lambda c: -c.gain)

    z_crit = float(stats.norm.isf(settings.family_alpha / max(1, len(cands))))
    # Significant against the noise (all runs) and confirmed on runs left out of the fit: consistently
    # better revolution by revolution (z), and better on most left-out runs. Not "lower total held-out
    # F_O": with runs in different regimes one left-out run can be a regime the others do not cover,
    # and its extrapolation error, not the effect, then decides the total (docs/diagnose.md).
    significant = [c for c in cands if c.fit_z > z_crit and c.z > z_crit and float(np.median(c.run_gains)) > 0]
    cause, ambiguous = None, ()
    if significant:
        best = significant[0]
        ties = []
        for other in significant[1:]:
            z_pair, _ = paired_z(other.held_out, best.held_out)
            if z_pair < settings.tie_z:
                ties.append(other.effect)
        if ties:
            ambiguous = (best.effect, *ties)
            notes.append(f"{' and '.join(ambiguous)} explain the held-out runs equally well (their difference "
                         f"is below z = {settings.tie_z:g}); the data cannot tell them apart, so no cause is named")
        else:
            cause = best.effect
    for c in cands:
        if c.signature.explained > 0.1 and c.z <= z_crit:
            notes.append(f"{c.effect} explains {100 * c.signature.explained:.0f} % of the inverse-dynamics residual "
                         f"but gains nothing significant on held-out runs (z = {c.z:.1f}): the baseline's "
                         "parameters absorb it, or it is noise")
    chosen = next((c for c in cands if c.effect == cause), None)
    extended = chosen.fit.params if chosen else baseline.params
    ext_ho = chosen.held_out if chosen else tuple(base_ho)
    names = [r.source or f"run {i + 1}" for i, r in enumerate(runs)]
    if chosen is not None and chosen.gain <= 0:
        worst = int(np.argmin(chosen.run_gains))
        better = sum(g > 0 for g in chosen.run_gains)
        notes.append(f"{cause} predicts {better} of {len(runs)} left-out runs better (z = {chosen.z:.1f}), but the "
                     f"total held-out F_O is higher: {names[worst]} predicted from the other runs is "
                     f"{-100 * chosen.run_gains[worst]:.0f} % worse, a regime the other runs do not cover well "
                     f"enough to extrapolate the extended model's parameters to it")
    # what is left is judged on the extended model fitted to all runs: held-out predictions also carry
    # the error of extrapolating the parameters to a run of another regime, which is not a missing effect
    ext_rm = base_rm if chosen is None else [remeasure(r, config, extended) for r in runs]
    left = tuple(leftover(n, r.series, rm) for n, r, rm in zip(names, runs, ext_rm))
    base_left = tuple(leftover(n, r.series, rm) for n, r, rm in zip(names, runs, base_rm))
    say("0-1 test of the recordings and both models")
    t = time.perf_counter()
    chaos = tuple(_chaos(r, config, baseline.params, extended) for r in runs)
    clock["0-1 tests"] = time.perf_counter() - t
    clock["total"] = time.perf_counter() - t0
    return Diagnosis(
        sources=tuple(names), baseline=baseline, baseline_folds=tuple(base_folds), baseline_held_out=tuple(base_ho),
        baseline_objective=base_obj, residuals=res, noise=noise, signatures=tuple(scores),
        screens=tuple(screens[sc.effect] for sc in scores), candidates=tuple(cands),
        noise_objective=noise_f, noise_objective_sd=noise_sd,
        cause=cause, ambiguous=ambiguous, z_critical=z_crit, extended=extended,
        extended_objective=held_out_objective(ext_ho), leftovers=left, baseline_leftovers=base_left,
        unexplained=any(lo.above_noise for lo in left), runs=tuple(runs),
        baseline_series=tuple(rm.clean if rm else None for rm in base_rm),
        extended_series=tuple(rm.clean if rm else None for rm in ext_rm), chaos=chaos, notes=tuple(notes),
        seconds=clock)


def _chaos(run: Run, config: FitConfig, base: Params, ext: Params) -> dict:
    """The 0-1 test K of the recording and of both models' simulations of it (pipeline.dynamics.compare's rule)."""
    from pipeline.dynamics.compare import compare

    duration = run.end_s - run.t0_s
    transient = min(20.0, 0.3 * duration)
    out = {"run": run.source}
    try:
        cb = compare(run, base, config, transient_s=transient)
        out.update(K_recording=cb.recording.K, K_paper_model=cb.simulation.K,
                   warnings=sorted(set(cb.recording.K_warnings) | set(cb.simulation.K_warnings)))
        out["K_extended_model"] = (cb.simulation.K if ext is base else
                                   compare(run, ext, config, transient_s=transient).simulation.K)
    except RigError as exc:
        out.update(K_recording=math.nan, K_paper_model=math.nan, K_extended_model=math.nan, warnings=[exc.reason])
    return out


# ---------------------------------------------------------------------------
# the report


def _finite(x):
    """A float for JSON: NaN and infinities become None."""
    x = float(x)
    return x if math.isfinite(x) else None


def report_json(d: Diagnosis, params_file: str | None) -> dict:
    """The diagnosis as JSON-ready data (keys documented in docs/diagnose.md)."""
    def cand(c: Candidate) -> dict:
        head = effect_by_name(c.effect).headline
        return dict(name=c.effect, objective=_finite(c.objective), gain=_finite(c.gain), z=_finite(c.z),
                    fit_gain=_finite(c.fit_gain), fit_z=_finite(c.fit_z),
                    params={k: float(v) for k, v in c.values.items()}, magnitude=float(c.magnitude),
                    magnitude_key=head, magnitude_se=_finite(c.magnitude_se),
                    magnitude_folds=[float(m) for m in c.fold_magnitudes],
                    signature_share=float(c.signature.explained), screen_gain=_finite(c.screen_gain),
                    run_gains=[_finite(g) for g in c.run_gains],
                    fit_objective=float(c.fit.f))

    def left(lo: Leftover) -> dict:
        return dict(run=lo.run, phi_systematic_rad=_finite(lo.phi_systematic_rad), phi_noise_rad=_finite(lo.phi_noise_rad),
                    omega_systematic_rad_s=_finite(lo.omega_systematic_rad_s),
                    omega_noise_rad_s=_finite(lo.omega_noise_rad_s), above_noise=lo.above_noise)

    chosen = next((c for c in d.candidates if c.effect == d.cause), None)
    return dict(
        cause=d.cause,
        magnitude=None if chosen is None else float(chosen.magnitude),
        magnitude_se=None if chosen is None else _finite(chosen.magnitude_se),
        ambiguous=list(d.ambiguous),
        candidates=[cand(c) for c in d.candidates],
        signatures=[dict(name=s.effect, share=float(s.explained), suggested=s.values, column=s.column,
                         screen_gain=_finite(sc.gain)) for s, sc in zip(d.signatures, d.screens)],
        baseline_objective=_finite(d.baseline_objective),
        extended_objective=_finite(d.extended_objective),
        gain_percent=_finite(d.gain_percent),
        z_critical=float(d.z_critical),
        noise_objective=_finite(d.noise_objective), noise_objective_sd=_finite(d.noise_objective_sd),
        params_file=params_file,
        unexplained=bool(d.unexplained),
        leftovers=[left(lo) for lo in d.leftovers],
        baseline_leftovers=[left(lo) for lo in d.baseline_leftovers],
        chaos=[{k: (_finite(v) if isinstance(v, float) else v) for k, v in c.items()} for c in d.chaos],
        baseline_fit_objective=float(d.baseline.f),
        baseline_params={n: float(v) for n, v in zip(d.baseline.names, d.baseline.values)},
        sources=list(d.sources),
        notes=list(d.notes),
        seconds={k: round(float(v), 2) for k, v in d.seconds.items()},
    )


def write_report(d: Diagnosis, directory, *, json_path=None, force: bool = False) -> dict:
    """Write the figures, the extended parameter set and the JSON report into ``directory``.

    Returns the JSON data. Nothing is overwritten without ``force``; every
    file is written to a temporary name and renamed.
    """
    import json

    from model.files import write_text
    from model.params import save_params
    from pipeline.data.figures import save_figure
    from pipeline.diagnosis import plots as dp

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    params_path = out / "extended.toml"
    json_path = Path(json_path) if json_path is not None else out / "report.json"
    targets = [params_path, json_path] + [out / f"{n}.png" for n in
                                          ("residuals", "signatures", "harmonics", "candidates", "models",
                                           "leftovers")]
    if not force:
        for p in targets:
            if p.exists():
                raise RigError("exists; pass --force to overwrite", path=p)
    header = (f"Model diagnosis by pendulum-rig of {', '.join(Path(s).name for s in d.sources)}\n"
              + (f"cause: {d.cause} (held-out F_O {d.baseline_objective:.4g} -> {d.extended_objective:.4g}, "
                 f"{d.gain_percent:.1f} % lower)" if d.cause else
                 "no unmodelled effect named: this is the paper's model refitted to the runs"))
    save_params(d.extended, params_path, header=header, force=True)
    save_figure(dp.plot_residuals(d), out / "residuals.png", force=True)
    save_figure(dp.plot_signatures(d), out / "signatures.png", force=True)
    save_figure(dp.plot_harmonics(d), out / "harmonics.png", force=True)
    save_figure(dp.plot_candidates(d), out / "candidates.png", force=True)
    save_figure(dp.plot_models(d, d.runs, d.baseline_series, d.extended_series), out / "models.png", force=True)
    save_figure(dp.plot_leftovers(d, d.baseline_leftovers), out / "leftovers.png", force=True)
    data = report_json(d, str(params_path))
    write_text(json_path, json.dumps(data, indent=2, default=str) + "\n", force=True)
    return data


def summary_lines(d: Diagnosis) -> list[str]:
    """A short human-readable account of the diagnosis."""
    lines = [f"paper's model refitted: F_O = {d.baseline.f:.4g} on all runs, {d.baseline_objective:.4g} held out"]
    for c in d.candidates:
        mark = "*" if c.effect == d.cause else ("=" if c.effect in d.ambiguous else " ")
        head = effect_by_name(c.effect).headline
        unit = effect_by_name(c.effect).param(head).unit
        lines.append(f" {mark} {c.effect:22s} fit gain z = {c.fit_z:8.1f}  held-out gain {100 * c.gain:+7.2f} % "
                     f"z = {c.z:7.1f}  {head} = {c.magnitude:.4g} +- {c.magnitude_se:.2g} {unit}")
    if d.cause:
        change = f"{d.gain_percent:.1f} % lower" if d.gain_percent >= 0 else f"{-d.gain_percent:.1f} % higher"
        lines.append(f"cause: {d.cause} (z > {d.z_critical:.2f} needed); held-out F_O {d.baseline_objective:.4g} -> "
                     f"{d.extended_objective:.4g} ({change})")
    elif d.ambiguous:
        lines.append(f"no single cause: {' and '.join(d.ambiguous)} explain the data equally well")
    else:
        lines.append(f"no unmodelled effect found (none improves the held-out runs at z > {d.z_critical:.2f})")
    lines.append("what is left: " + ("a residual above the noise remains -- an effect outside the catalogue?"
                                     if d.unexplained else "the residual is at the noise level"))
    lines.extend(f"note: {n}" for n in d.notes)
    return lines
