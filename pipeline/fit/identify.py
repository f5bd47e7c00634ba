"""Identification of the model's parameters from recorded runs (paper Sect. 3).

From N recordings (``pipeline.data.runs``) and a start parameter set to the
fitted parameter set, with a measure of how well each parameter is known:

- :func:`identify`: the stages of Sect. 3 (first 5 s, then the whole runs),
  each a bootstrap-restarted Nelder-Mead on F_O
  (:class:`pipeline.fit.objective.Objective`), with progress, checkpoints and
  resume, each ended by a least-squares :func:`polish`; then
  :func:`sensitivity` at the result;
- :func:`sensitivity`: the Jacobian of the weighted residual vector with
  respect to the scaled parameters, its singular values, standard errors
  corrected for the residuals' autocorrelation, and the parameters the data
  cannot pin down;
- :func:`write_report`: Fig. 2, Fig. 3 and the numbers.

Choices and their reasons: ``docs/identify.md``.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from model.errors import RigError
from model.files import refuse_existing
from model.params import Params
from pipeline.data.reports import write_json
from pipeline.data.runs import Run, simulate_on_grids
from pipeline.data.signals import AngleSeries
from pipeline.fit.bootstrap_restart import Progress, RestartResult, bootstrap_restart
from pipeline.fit.config import FitConfig, Stage
from pipeline.fit.least_squares import residual_covariance, trust_region
from pipeline.fit.objective import EvalStats, Objective

# ---------------------------------------------------------------------------
# local sensitivity


@dataclass(frozen=True, eq=False)
class Sensitivity:
    """How well the data pin down each parameter, from the Jacobian at the fit.

    J = dr/dx, r the weighted residual vector (F_O = |r|^2), x the scaled
    parameters (a unit of x is a relative change for a log-scaled parameter).
    The covariance of x is the Gauss-Newton sandwich with each residual
    block's variance inflated by its integrated autocorrelation time ``tau``
    (grid points), i.e. counting N/tau independent residuals instead of N
    (docs/identify.md). ``rse`` is a parameter's standard error relative to
    its value; it is "not determined" when 1.96 se_scaled > ``rse_limit``
    (se_scaled = rse for a log-scaled parameter).
    """

    names: tuple[str, ...]
    values: np.ndarray            # SI, at the fit
    f: float                      # F_O at the fit (sensitivity tolerance)
    jacobian: np.ndarray          # (n_residuals, n_params)
    singular_values: np.ndarray   # of J, descending
    directions: np.ndarray        # (n_params, n_params), column k: right singular vector of singular value k
    direction_se: np.ndarray      # standard error of x along each direction
    covariance: np.ndarray        # of x
    se_scaled: np.ndarray         # standard error of each x
    se: np.ndarray                # standard error of each parameter, SI
    rse: np.ndarray               # se / |value|
    tau: np.ndarray               # integrated autocorrelation time of each residual block, grid points
    n_residuals: int
    n_effective: float            # sum over blocks of N_b / tau_b
    rse_limit: float

    @property
    def undetermined(self) -> tuple[str, ...]:
        """Parameters whose 95 % confidence half-width exceeds rse_limit of their scale.

        The scale is the value for a log-scaled parameter (se_scaled is then the
        relative standard error) and the typical size for a linear one, whose
        value may be 0 (an encoder offset of a fraction of a count is known
        well in rad even if not relative to itself).
        """
        return tuple(n for n, r in zip(self.names, self.se_scaled) if not 1.96 * r <= self.rse_limit)

    def weak_directions(self, top: int = 3) -> list[tuple[float, list[tuple[str, float]]]]:
        """Directions of x the data do not fix to within rse_limit: (se along it, [(name, component)])."""
        out = []
        for k in range(len(self.names)):
            if not 1.96 * self.direction_se[k] <= self.rse_limit:
                v = self.directions[:, k]
                order = np.argsort(-np.abs(v))[:top]
                out.append((float(self.direction_se[k]), [(self.names[j], float(v[j])) for j in order]))
        return out


def sensitivity(objective: Objective, x, rse_limit: float | None = None) -> Sensitivity:
    """The local sensitivity of the residual at the scaled point x (central differences).

    The step is ``config.sens_step`` in x, one-sided at a bound; the
    simulations use the objective's tolerances (build it with
    ``rtol=config.sens_rtol``), all 2n + 1 points in one batch on all cores.
    """
    cfg = objective.config
    x = np.asarray(x, dtype=float)
    n = x.size
    h = cfg.sens_step
    lo, hi = objective.bounds
    plus, minus = [], []
    for k in range(n):
        e = np.zeros(n)
        e[k] = h
        plus.append(np.minimum(x + e, hi) if x[k] + h <= hi[k] else x.copy())
        minus.append(np.maximum(x - e, lo) if x[k] - h >= lo[k] else x.copy())
    vectors = objective.residual_vectors([x] + plus + minus)
    r0 = vectors[0]
    if r0 is None:
        raise RigError("the simulation at the fitted parameters fails; no sensitivity", field="params")
    J = np.empty((r0.size, n))
    for k in range(n):
        rp, rm = vectors[1 + k], vectors[1 + n + k]
        dp, dm = plus[k][k] - x[k], x[k] - minus[k][k]
        if rp is None or rm is None or dp + dm == 0:
            raise RigError(f"the simulation fails next to the fit when {objective.names[k]} moves; "
                           "no sensitivity", field=objective.names[k])
        J[:, k] = (rp - rm) / (dp + dm)
    blocks = [sl for _, _, sl in objective.residual_layout()]
    cov, svals, V, dir_se, taus, n_eff = residual_covariance(J, r0, blocks)
    se_x, se = objective.space.standard_errors(x, cov)
    values = objective.values_at(x)
    with np.errstate(divide="ignore", invalid="ignore"):
        rse = np.where(values != 0, se / np.abs(values), np.inf)
    return Sensitivity(names=objective.names, values=values, f=float(r0 @ r0), jacobian=J, singular_values=svals,
                       directions=V, direction_se=dir_se, covariance=cov, se_scaled=se_x, se=se, rse=rse,
                       tau=taus, n_residuals=int(r0.size), n_effective=float(n_eff),
                       rse_limit=cfg.rse_limit if rse_limit is None else rse_limit)


# ---------------------------------------------------------------------------
# polishing: Gauss-Newton on the residual after the paper's search


@dataclass(frozen=True, eq=False)
class Polish:
    """The trust-region least-squares polish at the end of a stage (not in the paper, docs/identify.md)."""

    x_start: np.ndarray
    f_start: float          # F_O where the paper's search ended (the polish's tolerance)
    x: np.ndarray
    f: float                # F_O after the polish
    accepted: bool          # the polish lowered F_O (else the search's result stands)
    iterations: int         # Jacobians computed
    evaluations: int        # residual vectors computed
    seconds: float
    message: str


def polish(objective: Objective, x, max_evaluations: int) -> Polish:
    """Minimise |r(x)|^2 = F_O from x by trust-region least squares (bounded, central differences).

    Nelder-Mead in 14 dimensions stops short of the minimum along weakly
    influential directions (dry frictions, smoothing slopes) within its
    iteration budget; near a least-squares minimum Gauss-Newton converges in a
    few steps (``pipeline.fit.least_squares.trust_region``; ftol and xtol
    1e-8: a relative change of 1e-8 in F_O or in the parameters is far below
    anything the data can tell). Use an objective with the sensitivity
    tolerance (finite differences need a smooth residual).
    """
    t_start = time.perf_counter()
    x = np.asarray(x, dtype=float)
    f_start = objective(x)
    fit = trust_region(objective, x, max_evaluations, differences="central", tol=1e-8)
    f_new = objective(fit.x)
    accepted = bool(f_new < f_start)
    return Polish(x_start=x, f_start=float(f_start), x=fit.x if accepted else x, f=float(min(f_new, f_start)),
                  accepted=accepted, iterations=fit.jacobians, evaluations=fit.evaluations,
                  seconds=time.perf_counter() - t_start, message=fit.message)


# ---------------------------------------------------------------------------
# the fit


@dataclass(frozen=True)
class FitProgress:
    """What the progress callback hears: the stage and the restart's Progress."""

    stage: int            # 1-based
    n_stages: int
    stage_name: str
    progress: Progress    # round, n_rounds, f_best, elapsed_s, eta_s (of this stage)


@dataclass(frozen=True, eq=False)
class StageResult:
    """One stage: its bootstrap-restarted fit and where the objective's time went."""

    stage: Stage
    restart: RestartResult
    params: Params           # at the end of the stage (after its polish, if any)
    values: np.ndarray       # the fitted parameters, SI, at the end of the stage
    stats: EvalStats
    polish: "Polish | None" = None   # the least-squares polish that ended the stage

    @property
    def history(self):
        """(k, F_O(p_k), best F_O after round k) for k = 0..K (Fig. 3)."""
        return self.restart.history


@dataclass(frozen=True, eq=False)
class IdentifyResult:
    """The outcome of :func:`identify`."""

    params: Params                # the fitted parameter set (save with model.params.save_params)
    f: float                      # F_O at the fit: whole runs, sensitivity tolerance
    names: tuple[str, ...]        # the fitted parameters
    initial: np.ndarray           # their start values, SI
    values: np.ndarray            # their fitted values, SI
    stages: tuple[StageResult, ...]
    spread: np.ndarray            # bootstrap spread of each parameter (std over rounds of p*_k), SI
    spread_rel: np.ndarray        # the same relative to the value
    sensitivity: Sensitivity
    polish: Polish | None         # the least-squares polish that ended the last stage (None: switched off)
    sources: tuple[str, ...]
    seconds: float                # wall time of this call, s
    config: FitConfig = field(repr=False)

    @property
    def undetermined(self) -> tuple[str, ...]:
        return self.sensitivity.undetermined


def checkpoint_paths(prefix, config: FitConfig) -> list[Path]:
    """The checkpoint file of each stage: ``<prefix>.stage1.json``, ..."""
    prefix = Path(prefix)
    return [prefix.with_name(f"{prefix.name}.stage{i + 1}.json") for i in range(len(config.stages))]


def identify(runs: Sequence[Run], init: Params, config: FitConfig, *, checkpoint=None, resume: bool = False,
             force: bool = False, progress: Callable[[FitProgress], None] | None = None,
             workers: int | None = None) -> IdentifyResult:
    """Fit the parameters of ``config`` to the runs, starting from ``init`` (Sect. 3 of the paper).

    Each stage of ``config`` (the paper's: the first 5 s, then the whole
    runs) is a Nelder-Mead with bootstrap restarting, started where the
    previous stage ended, in one scaled space around ``init``. Unless
    ``config.polish_evaluations`` is 0, each stage ends with a least-squares
    polish from where Nelder-Mead stopped (:func:`polish`, not in the
    paper). Then the sensitivity at the result (whole runs, tight tolerance).

    checkpoint: a path prefix; stage i writes ``<prefix>.stage<i>.json``
    after every round. ``resume=True`` continues from them (they must belong
    to the same runs, config and start); ``force=True`` starts afresh over
    them; otherwise existing checkpoints are refused.
    progress: called after step 0 and after every round of each stage.
    """
    t_start = time.perf_counter()
    init = config.start(init)
    paths = checkpoint_paths(checkpoint, config) if checkpoint is not None else [None] * len(config.stages)
    tight: dict[float | None, Objective] = {}

    def tight_objective(duration_s):
        """F_O at the sensitivity tolerance (finite differences need a smooth residual), one per window:
        the last stage's polish and the sensitivity share theirs."""
        if duration_s not in tight:
            tight[duration_s] = Objective(runs, config, init, duration_s, rtol=config.sens_rtol,
                                          atol=config.sens_rtol, workers=workers)
        return tight[duration_s]

    x = None
    stages = []
    for si, stage in enumerate(config.stages):
        objective = Objective(runs, config, init, stage.duration_s, workers=workers)
        if x is None:
            x = objective.x0
            _check_start(objective, x)
        res = _search(objective, x, si, config, paths[si], resume=resume, force=force, progress=progress)
        x = res.x
        polished = None
        if config.polish_evaluations > 0:
            # every stage ends at its least-squares minimum, so the next one starts from there
            polished = polish(tight_objective(stage.duration_s), x, config.polish_evaluations)
            x = polished.x
        stages.append(StageResult(stage, res, objective.params_at(x), objective.values_at(x), objective.stats,
                                  polished))
    last = stages[-1]
    sens = sensitivity(tight_objective(None), x)
    spread, spread_rel = _bootstrap_spread(objective, last.restart)
    return IdentifyResult(params=objective.params_at(x), f=sens.f, names=config.names,
                          initial=objective.values_at(objective.x0), values=objective.values_at(x),
                          stages=tuple(stages), spread=spread, spread_rel=spread_rel, sensitivity=sens,
                          polish=last.polish, sources=tuple(r.source for r in runs),
                          seconds=time.perf_counter() - t_start, config=config)


def _search(objective: Objective, x, si: int, config: FitConfig, checkpoint, *, resume: bool, force: bool,
            progress: Callable[[FitProgress], None] | None) -> RestartResult:
    """Stage si's bootstrap-restarted Nelder-Mead from x, telling ``progress`` as it goes."""
    stage = config.stages[si]
    heard = []

    def tell(p: Progress) -> None:
        heard.append(p)
        progress(FitProgress(si + 1, len(config.stages), stage.name, p))

    res = bootstrap_restart(objective, x, len(objective.runs), stage.restart, bounds=objective.bounds,
                            checkpoint=checkpoint, resume=resume, force=force,
                            callback=None if progress is None else tell,
                            fingerprint=objective.fingerprint())
    if progress is not None and not heard:  # a stage read back whole from its checkpoint
        done = res.seconds_step0 + sum(r.seconds for r in res.rounds)
        progress(FitProgress(si + 1, len(config.stages), stage.name,
                             Progress(len(res.rounds), stage.restart.n_rounds, res.f, done, 0.0)))
    return res


def _check_start(objective: Objective, x) -> None:
    """Refuse a start where a run cannot even be simulated: the fit would only see inf."""
    try:
        params = objective.params_at(x)
    except RigError as exc:
        raise RigError(f"the initial parameter set is refused by the model: {exc}", field=exc.field) from None
    sims = objective.simulate_series([(params, i) for i in range(len(objective.runs))])
    for run, s in zip(objective.runs, sims):
        if s is None:
            raise RigError("the simulation of this run fails with the initial parameters (it blows up or "
                           "needs too many steps); start from a parameter set closer to the rig",
                           path=run.source or None, field="init")


def _bootstrap_spread(objective: Objective, res: RestartResult):
    """Std over the rounds of the fits to bootstrap resamples p*_k, SI and relative to the value."""
    n = len(objective.names)
    if len(res.rounds) < 2:
        return np.full(n, np.nan), np.full(n, np.nan)
    values = np.array([objective.values_at(xb) for xb in res.x_boot])
    best = objective.values_at(res.x)
    spread = values.std(axis=0, ddof=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(best != 0, spread / np.abs(best), np.inf)
    return spread, rel


# ---------------------------------------------------------------------------
# reporting


def result_summary(result: IdentifyResult) -> dict:
    """The result as plain JSON-ready data (history, spread, sensitivity)."""
    sens = result.sensitivity
    params = []
    for k, name in enumerate(result.names):
        params.append(dict(name=name, initial=float(result.initial[k]), value=float(result.values[k]),
                           bootstrap_spread=float(result.spread[k]), bootstrap_spread_rel=float(result.spread_rel[k]),
                           se=float(sens.se[k]), rse=float(sens.rse[k]),
                           determined=name not in sens.undetermined))
    stages = []
    for s in result.stages:
        k, f, best = s.history
        stages.append(dict(name=s.stage.name, duration_s=s.stage.duration_s, k=k.tolist(), f=f.tolist(),
                           f_best=best.tolist(), accepted=[r.accepted for r in s.restart.rounds],
                           multiplicities=[list(r.multiplicities) for r in s.restart.rounds],
                           nfev=s.restart.nfev, seconds=s.stats.total_s, stats=asdict(s.stats)))
    pol = result.polish
    polish_doc = None if pol is None else dict(f_start=pol.f_start, f=pol.f, accepted=pol.accepted,
                                               iterations=pol.iterations, evaluations=pol.evaluations,
                                               seconds=pol.seconds, message=pol.message)
    return dict(
        sources=list(result.sources), f=result.f, seconds=result.seconds, parameters=params, stages=stages,
        polish=polish_doc,
        sensitivity=dict(f=sens.f, singular_values=sens.singular_values.tolist(), tau=sens.tau.tolist(),
                         n_residuals=sens.n_residuals, n_effective=sens.n_effective, rse_limit=sens.rse_limit,
                         undetermined=list(sens.undetermined),
                         weak_directions=[dict(se=se, components=comp) for se, comp in sens.weak_directions()]),
    )


def result_header(result: IdentifyResult) -> str:
    """A comment header for the fitted parameter file."""
    lines = [f"Identified by pendulum-rig from {', '.join(Path(s).name for s in result.sources)}",
             f"F_O = {result.f:.6g} ({result.config.stages[-1].name}); fitted: {', '.join(result.names)}"]
    if result.undetermined:
        lines.append(f"not determined by these data (95 % interval wider than +-{result.sensitivity.rse_limit:.0%}): "
                     f"{', '.join(result.undetermined)}")
    return "\n".join(lines)


__all__ = ["Sensitivity", "sensitivity", "Polish", "polish", "identify", "IdentifyResult", "StageResult",
           "FitProgress", "checkpoint_paths", "result_summary", "result_header", "fit_series", "write_report"]


def fit_series(runs: Sequence[Run], params: Params, config: FitConfig) -> list[tuple[AngleSeries, AngleSeries]]:
    """(recorded, simulated) angle series of every whole run at ``params`` (sensitivity tolerance; Fig. 2)."""
    sims = simulate_on_grids([(r, params, r.series) for r in runs], config, rtol=config.sens_rtol,
                             atol=config.sens_rtol)
    for run, s in zip(runs, sims):
        if s is None:
            raise RigError("the simulation with the fitted parameters fails", path=run.source or None, field="params")
    return [(r.series, s) for r, s in zip(runs, sims)]


def write_report(result: IdentifyResult, runs: Sequence[Run], directory, *, force: bool = False) -> list[Path]:
    """Fig. 2 (fit.png), Fig. 3 (restarts.png) and the numbers (identify.json) in ``directory``."""
    from pipeline.data.figures import save_figure
    from pipeline.fit.plots import plot_fit, plot_restart_history

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    json_path = refuse_existing(d / "identify.json", force)
    labels = [Path(r.source).stem or f"run {i + 1}" for i, r in enumerate(runs)]
    out = [save_figure(plot_fit(fit_series(runs, result.params, result.config), labels,
                                title=f"simulation (red) over recording (green), F_O = {result.f:.3g}"),
                       d / "fit.png", force),
           save_figure(plot_restart_history([(s.stage.name, *s.history) for s in result.stages]),
                       d / "restarts.png", force)]
    write_json(json_path, result_summary(result), force=force)
    return out + [json_path]
