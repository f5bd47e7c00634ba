"""Model diagnosis: what the simulation gets wrong, which effect is missing, and what adding it gains.

Given recorded runs and a start parameter set, :func:`diagnose`

1. **refits the paper's model** on the runs (a least-squares fit of F_O from
   the start values), so that a parameter that is merely off is never taken
   for a missing effect;
2. **shows the residuals** (``pipeline.residuals``): phi and omega_f against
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
from typing import Callable, Sequence

import numpy as np
from scipy import signal, stats

from model.effects import CATALOGUE, effect_by_name
from model.errors import RigError
from model.params import Params
from model.signatures import Motion, residual, signature
from pipeline.fit_config import EFFECT_PREFIX, FitConfig, param_value, with_values
from pipeline.identify import Objective, Run, integrated_autocorrelation, polish, sensitivity
from pipeline.residuals import NoiseLevel, RunResiduals, noise_level, run_residuals
from pipeline.signals import AngleSeries

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class DiagnoseSettings:
    """How the diagnosis runs. The defaults are what ``rig diagnose`` uses."""

    candidates: tuple[str, ...] | None = None  # effect names to try (None: the whole catalogue)
    fit_evaluations: int = 40      # residual evaluations of each full-data least-squares fit
    fold_evaluations: int = 25     # of each leave-one-out fit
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
    n = max(5, int(round(window_s / dt)) | 1)
    n = min(n, (len(rec) - 1) | 1 if len(rec) % 2 == 0 else len(rec))
    out = {}
    for name, x in (("theta", rec.theta_rad), ("phi", rec.phi_rad)):
        out[name] = signal.savgol_filter(x, n, 3, deriv=0)
        out[name + "_dot"] = signal.savgol_filter(x, n, 3, deriv=1, delta=dt)
        out[name + "_ddot"] = signal.savgol_filter(x, n, 3, deriv=2, delta=dt)
    sl = slice(n, len(rec) - n, decimate)  # the filter's ends are extrapolations
    return Motion(rec.time_s[sl], out["theta"][sl], out["phi"][sl], out["theta_dot"][sl], out["phi_dot"][sl],
                  out["theta_ddot"][sl], out["phi_ddot"][sl], run.profile(rec.time_s[sl]))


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


def signature_scores(params: Params, config: FitConfig, motions: Sequence[Motion],
                     candidates: Sequence[str]) -> tuple[list[SignatureScore], float]:
    """Rank candidates by the share of the inverse-dynamics residual they explain (and the baseline's share).

    The regressors of the baseline are the derivatives of the residual with
    respect to the fitted paper parameters (a relative step for log-scaled
    ones): what a refit of the baseline could still change. Returns the
    scores and the fraction of the residual those nuisance columns explain.
    """
    base_names = [n for n in config.names if not n.startswith(EFFECT_PREFIX)]
    rows, nuis, cands = [], [], {c: [] for c in candidates}
    sig_objs = {c: [] for c in candidates}
    for mo in motions:
        r1, r2 = residual(params, mo)
        w1, w2 = _weights(r1), _weights(r2)
        rows.append(np.concatenate([w1 * r1, w2 * r2]))
        cols = []
        for name in base_names:
            v = param_value(params, name)
            h = 1e-4 * abs(v) if v != 0 else 1e-6
            up = residual(with_values(params, [name], [v + h]), mo)
            down = residual(with_values(params, [name], [v - h]), mo)
            cols.append(np.concatenate([w1 * (up[0] - down[0]), w2 * (up[1] - down[1])]) / (2 * h))
        nuis.append(np.column_stack(cols) if cols else np.zeros((2 * len(mo), 0)))
        for c in candidates:
            s = signature(c, params, mo)
            # the residual is M q'' + ... - f_e; an extra generalised force Q appears as r = -Q... the
            # signatures are defined so that r ~ headline * column (model/signatures.py)
            cands[c].append(np.vstack([w1 * s.q_theta, w2 * s.q_phi]))
            sig_objs[c].append(s)
    r = np.concatenate(rows)
    N = np.vstack(nuis)
    rss0 = float(r @ r)
    if N.shape[1]:
        # scale the columns before the QR, so that parameters of very different sizes are treated alike
        scale = np.linalg.norm(N, axis=0)
        scale[scale == 0] = 1.0
        Q, _ = np.linalg.qr(N / scale)
        r_perp = r - Q @ (Q.T @ r)
    else:
        Q = None
        r_perp = r
    rss_n = float(r_perp @ r_perp)
    scores = []
    for c in candidates:
        C = np.vstack(cands[c])
        if Q is not None:
            C = C - Q @ (Q.T @ C)
        sig = sig_objs[c][0]
        effect = effect_by_name(c)
        head = effect.param(effect.headline)
        best = (0.0, None, None)
        if sig.kind in ("single", "grid"):
            for j in range(C.shape[1]):
                cj = C[:, j]
                nn = float(cj @ cj)
                if nn <= 0:
                    continue
                coef = float(cj @ r_perp) / nn
                if head.scale == "log" and coef <= 0:
                    continue  # a magnitude that must be positive cannot explain this
                gain = coef * coef * nn
                if gain > best[0]:
                    best = (gain, sig.values(coef, j), sig.names[j])
        else:  # components, used together
            coef, *_ = np.linalg.lstsq(C, r_perp, rcond=None)
            gain = float(np.sum((C @ coef) ** 2))
            best = (gain, sig.values(coef), " + ".join(sig.names))
        gain, values, column = best
        scores.append(SignatureScore(c, gain / rss_n if rss_n > 0 else 0.0, values or {}, column or ""))
    scores.sort(key=lambda s: -s.explained)
    return scores, (1.0 - rss_n / rss0) if rss0 > 0 else 0.0


# ---------------------------------------------------------------------------
# fits and held-out predictions


@dataclass(frozen=True, eq=False)
class Fit:
    """A least-squares fit of a model (the baseline or the baseline plus one effect) to some runs."""

    effect: str | None
    params: Params
    f: float              # F_O on the runs it was fitted to
    names: tuple[str, ...]
    values: np.ndarray
    evaluations: int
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


def fit_model(runs: Sequence[Run], config: FitConfig, start: Params, evaluations: int, effect: str | None = None,
              workers: int | None = None) -> Fit:
    """Least-squares fit (scipy's trust region, bounded) of the config's parameters to the runs from ``start``."""
    t0 = time.perf_counter()
    cfg = config.with_effect(effect) if effect is not None else config
    objective = Objective(runs, cfg, start, None, rtol=cfg.sens_rtol, atol=cfg.sens_rtol, workers=workers)
    result = polish(objective, objective.x0, evaluations)
    params = objective.params_at(result.x)
    return Fit(effect, params, float(result.f), cfg.names, objective.values_at(result.x), result.evaluations,
               time.perf_counter() - t0)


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
    """z of the held-out improvement of b over a, revolution by revolution, and the relative gain.

    d_k = (a's minus b's squared residual) summed over revolution k of every
    held-out run; z = mean(d) / its standard error, the error inflated by the
    integrated autocorrelation time of d along the runs.
    """
    ds = []
    for ha, hb in zip(a, b):
        if not (math.isfinite(ha.integral) and math.isfinite(hb.integral)):
            if math.isfinite(ha.integral) and not math.isfinite(hb.integral):
                return -math.inf, -math.inf
            if not math.isfinite(ha.integral) and math.isfinite(hb.integral):
                return math.inf, 1.0
            continue
        ds.append(_blocks(ha.point_f, ha.exp.step_rad) - _blocks(hb.point_f, hb.exp.step_rad))
    if not ds:
        return 0.0, 0.0
    d = np.concatenate(ds)
    fa = sum(h.integral for h in a)
    gain = float(d.sum()) / fa if fa > 0 else 0.0
    if len(d) < 3:
        return 0.0, gain
    tau = max(integrated_autocorrelation(x) for x in ds if len(x) >= 4) if any(len(x) >= 4 for x in ds) else 1.0
    se = float(np.std(d, ddof=1)) * math.sqrt(tau / len(d))
    if se == 0.0:
        return (math.inf if d.mean() > 0 else 0.0), gain
    return float(d.mean()) / se, gain


def held_out_objective(preds: Sequence[HeldOut]) -> float:
    """F_O over held-out predictions: sum of their integrals over sum of their lengths."""
    return float(sum(h.integral for h in preds) / sum(h.length for h in preds))


# ---------------------------------------------------------------------------
# what is left after the best model


@dataclass(frozen=True)
class Leftover:
    """The systematic part of a held-out residual against the measurement noise (one run)."""

    run: str
    phi_systematic_rad: float      # RMS of the residual beyond its white (measurement) part
    phi_noise_rad: float           # RMS of its white part: the encoders' and the first-arrival noise
    omega_systematic_rad_s: float
    omega_noise_rad_s: float       # the theta noise carried through G_f

    @property
    def above_noise(self) -> bool:
        """The systematic residual is larger than the noise in phi or in omega_f."""
        return self.phi_systematic_rad > self.phi_noise_rad or self.omega_systematic_rad_s > self.omega_noise_rad_s


def leftover(name: str, h: HeldOut, noise: NoiseLevel) -> Leftover:
    """Split a held-out residual into its white part and a systematic rest (see :class:`Leftover`)."""
    if h.sim is None:
        return Leftover(name, math.inf, noise.phi_rad, math.inf, noise.omega_rad_s)
    rp = h.exp.phi_rad - h.sim.phi_rad
    ro = h.exp.omega_f_rad_s - h.sim.omega_f_rad_s
    d2 = np.diff(rp, 2)
    white = 1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0)
    white = max(white, noise.phi_rad)
    sys_phi = math.sqrt(max(float(np.mean((rp - 0.0) ** 2)) - white ** 2, 0.0))
    sys_om = math.sqrt(max(float(np.mean(ro ** 2)) - noise.omega_rad_s ** 2, 0.0))
    return Leftover(name, sys_phi, white, sys_om, noise.omega_rad_s)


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
    magnitude: float               # the headline value of the full-data fit, SI
    magnitude_se: float            # its standard error (sensitivity at the fit), SI
    fold_magnitudes: tuple[float, ...]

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
    nuisance_share: float                    # share of the inverse-dynamics residual the baseline can move
    candidates: tuple[Candidate, ...]        # in order of held-out gain
    cause: str | None
    ambiguous: tuple[str, ...]               # candidates that tie with the best (then cause is None)
    z_critical: float
    extended: Params                         # the baseline fit with the cause switched on (= baseline if None)
    extended_objective: float
    leftovers: tuple[Leftover, ...]          # after the extended model
    unexplained: bool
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
    baseline = fit_model(runs, config, base_start, settings.fit_evaluations, workers=workers)
    runs, notes = _parted(list(runs), baseline, config, settings.parting_rad, workers)
    if any("part after" in n for n in notes):
        baseline = fit_model(runs, config, baseline.params, settings.fit_evaluations, workers=workers)
    clock["baseline fit"] = time.perf_counter() - t0

    t = time.perf_counter()
    noise = tuple(noise_level(r.recording, config.T_f_s) for r in runs)
    full_preds = [predict(r, i, config, baseline.params, workers) for i, r in enumerate(runs)]
    res = tuple(run_residuals(r.source or f"run {i + 1}", h.exp, h.sim, nl, skip_rad=TWO_PI)
                for i, (r, h, nl) in enumerate(zip(runs, full_preds, noise)) if h.sim is not None)
    clock["residuals"] = time.perf_counter() - t

    say("ranking the candidates by their residual signature")
    t = time.perf_counter()
    motions = [measured_motion(r, settings.derivative_window_s, settings.decimate) for r in runs]
    scores, nuisance = signature_scores(baseline.params, config, motions, candidates)
    fold_scores = []
    for i in range(len(runs)):
        fs, _ = signature_scores(baseline.params, config, _fold_runs(motions, i), candidates)
        fold_scores.append({s.effect: s for s in fs})
    clock["signatures"] = time.perf_counter() - t

    say("leave-one-out fits of the paper's model")
    t = time.perf_counter()
    base_folds, base_ho = [], []
    for i in range(len(runs)):
        f = fit_model(_fold_runs(runs, i), config, baseline.params, settings.fold_evaluations, workers=workers)
        base_folds.append(f)
        base_ho.append(predict(runs[i], i, config, f.params, workers))
    base_obj = held_out_objective(base_ho)
    clock["baseline folds"] = time.perf_counter() - t

    cands = []
    for k, sc in enumerate(scores):
        say(f"candidate {k + 1}/{len(scores)}: {sc.effect}")
        t = time.perf_counter()
        start_c = baseline.params.with_effect(sc.effect, **_clip_values(sc.effect, sc.values))
        full = fit_model(runs, config, start_c, settings.fit_evaluations, effect=sc.effect, workers=workers)
        folds, ho = [], []
        for i in range(len(runs)):
            fsc = fold_scores[i][sc.effect]
            start_f = base_folds[i].params.with_effect(sc.effect, **_clip_values(sc.effect, fsc.values))
            f = fit_model(_fold_runs(runs, i), config, start_f, settings.fold_evaluations, effect=sc.effect,
                          workers=workers)
            folds.append(f)
            ho.append(predict(runs[i], i, config, f.params, workers))
        z, gain = paired_z(base_ho, ho)
        head = effect_by_name(sc.effect).headline
        sens = _headline_se(runs, config, full, sc.effect, workers)
        cands.append(Candidate(
            effect=sc.effect, signature=sc, fit=full, folds=tuple(folds), held_out=tuple(ho),
            objective=held_out_objective(ho), gain=gain, z=z,
            magnitude=float(full.params.effects[sc.effect][head]), magnitude_se=sens,
            fold_magnitudes=tuple(float(f.params.effects[sc.effect][head]) for f in folds)))
        clock[f"candidate {sc.effect}"] = time.perf_counter() - t
    cands.sort(key=lambda c: -c.gain)

    z_crit = float(stats.norm.isf(settings.family_alpha / max(1, len(cands))))
    significant = [c for c in cands if c.z > z_crit and c.gain > 0]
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
    left = tuple(leftover(n, h, nl) for n, h, nl in zip(names, ext_ho, noise))
    clock["total"] = time.perf_counter() - t0
    return Diagnosis(
        sources=tuple(names), baseline=baseline, baseline_folds=tuple(base_folds), baseline_held_out=tuple(base_ho),
        baseline_objective=base_obj, residuals=res, noise=noise, nuisance_share=nuisance, candidates=tuple(cands),
        cause=cause, ambiguous=ambiguous, z_critical=z_crit, extended=extended,
        extended_objective=held_out_objective(ext_ho), leftovers=left,
        unexplained=any(lo.above_noise for lo in left), notes=tuple(notes), seconds=clock)


def _headline_se(runs, config, fit: Fit, effect: str, workers) -> float:
    """Standard error of the effect's headline at its fit (autocorrelation-corrected Gauss-Newton)."""
    cfg = config.with_effect(effect)
    objective = Objective(runs, cfg, fit.params, None, rtol=cfg.sens_rtol, atol=cfg.sens_rtol, workers=workers)
    try:
        sens = sensitivity(objective, objective.x0)
    except RigError:
        return math.nan
    name = f"{EFFECT_PREFIX}{effect}.{effect_by_name(effect).headline}"
    return float(sens.se[list(sens.names).index(name)])
