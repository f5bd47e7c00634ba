"""Least squares on F_O = |r(x)|^2: the trust-region driver and the covariance of its result.

One driver for every least-squares fit of the package: the polish at the end
of each stage of the identification (``pipeline.fit.identify.polish``) and the
diagnosis's fits of the baseline and of each candidate
(``pipeline.diagnosis.fits``). It minimises the weighted residual vector of an
:class:`pipeline.fit.objective.Objective` by scipy's bounded trust region
(``method="trf"``) with a finite-difference Jacobian, each Jacobian one batch
of simulations on all cores, in the objective's scaled space.

:func:`residual_covariance` turns a Jacobian and its residual into the
covariance of x with the residual's autocorrelation along each run taken into
account, and :func:`standard_errors` carries it out of the scaled space (the
one conversion, ``ParameterSpace.standard_errors``).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from model.errors import RigError
from pipeline.fit.objective import Objective

__all__ = ["forward_jacobian", "FAILED_RESIDUAL", "LeastSquares", "trust_region", "residual_covariance", "standard_errors",
           "integrated_autocorrelation"]

FAILED_RESIDUAL = 1e3
"""Stands for each residual of a vector whose simulation failed: far worse than any fit, so the trust region
steps back."""


def one_blas_thread(func):
    """Run ``func`` with the linear algebra (BLAS) on one thread.

    The fits' simulations take every core; BLAS's own threads, which wait
    for work by spinning, then compete with them, and a fit on three 60 s runs
    took 17-21 % longer with two BLAS threads than with one on two cores
    (docs/speed.md). One thread also makes a fit's result independent of the
    machine's BLAS thread count (summation order): with two, the same fit ended
    at another F_O in the 4th digit.
    """
    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with threadpool_limits(limits=1, user_api="blas"):
            return func(*args, **kwargs)
    return wrapper


@dataclass(frozen=True, eq=False)
class LeastSquares:
    """The outcome of :func:`trust_region`."""

    x: np.ndarray                 # the scaled point reached (the start if the fit was stopped)
    residual: np.ndarray | None   # r(x), FAILED_RESIDUAL where a simulation failed (None: the fit was stopped)
    message: str                  # scipy's, or why the fit stopped
    jacobians: int                # Jacobians computed
    evaluations: int              # residual vectors computed (each Jacobian's points included)
    jacobian: np.ndarray | None   # the last Jacobian, dr/dx (None: none was computed)
    jacobian_r: np.ndarray | None  # the residual vector where it was computed


@one_blas_thread
def trust_region(objective: Objective, x, max_evaluations: int, *, differences: str = "central",
                 tol: float = 1e-8) -> LeastSquares:
    """Minimise |r(x)|^2 from the scaled point x by scipy's bounded trust region (at most ``max_evaluations``).

    differences:

    - ``"central"``: (r(x + h) - r(x - h)) / 2h, the step clipped at a bound;
      2n residual vectors per Jacobian. A simulation that fails next to the
      point stops the fit (a difference across a failure means nothing): x
      is then the start and ``message`` says why.
    - ``"forward"``: (r(x + h) - r(x)) / h, backwards at an upper bound; n
      vectors per Jacobian. A failed vector counts as FAILED_RESIDUAL.

    h is ``config.sens_step`` in x. ``tol``: scipy's ftol and xtol (a relative
    change of F_O or of x below it ends the fit). ``x_scale="jac"``: steps are
    measured in units of each parameter's influence, which evens out the
    conditioning (the singular values span five decades).
    """
    from scipy.optimize import least_squares

    if differences not in ("central", "forward"):
        raise ValueError(f"differences must be 'central' or 'forward', got {differences!r}")
    x = np.asarray(x, dtype=float)
    lo, hi = objective.bounds
    h = objective.config.sens_step
    n_res = objective.n_residuals
    cache: dict[bytes, np.ndarray] = {}
    count = dict(vectors=0, jacobians=0)
    last = {}

    def vectors(points, strict: bool):
        count["vectors"] += len(points)
        vecs = objective.residual_vectors(points)
        if strict and any(v is None for v in vecs):
            raise RigError("a simulation fails next to the polished point; keep the search's result", field="params")
        return [v if v is not None else np.full(n_res, FAILED_RESIDUAL) for v in vecs]

    def fun(z):
        key = np.asarray(z, float).tobytes()
        if key not in cache:
            cache[key] = vectors([z], strict=False)[0]
        return cache[key]

    def jac(z):
        z = np.asarray(z, float)
        n = z.size
        if differences == "central":
            pts, steps = [], np.empty(n)
            for k in range(n):
                up, down = z.copy(), z.copy()
                up[k] = min(z[k] + h, hi[k])
                down[k] = max(z[k] - h, lo[k])
                steps[k] = up[k] - down[k]
                pts += [up, down]
            vecs = vectors(pts, strict=True)
            J = np.column_stack([(vecs[2 * k] - vecs[2 * k + 1]) / steps[k] for k in range(n)])
        else:
            steps = np.where(z + h <= hi, h, -h)
            vecs = vectors([z + steps[k] * np.eye(n)[k] for k in range(n)], strict=False)
            r0 = fun(z)
            J = np.column_stack([(v - r0) / steps[k] for k, v in enumerate(vecs)])
        count["jacobians"] += 1
        last["J"], last["z"] = J, z
        return J

    inside = np.clip(x, np.nextafter(lo, np.inf), np.nextafter(hi, -np.inf))
    try:
        res = least_squares(fun, inside, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                            max_nfev=max(1, int(max_evaluations)), ftol=tol, xtol=tol, gtol=1e-12)
        x_new, message = np.asarray(res.x, float), str(res.message)
        r_new = fun(x_new)  # scipy evaluated it: from the cache
    except RigError as exc:
        x_new, message, r_new = x, exc.reason, None
        count["jacobians"] = 0
    J = last.get("J")
    r_J = None if J is None else fun(last["z"])
    return LeastSquares(x=x_new, residual=r_new, message=message, jacobians=count["jacobians"], evaluations=count["vectors"],
                        jacobian=J, jacobian_r=r_J)


@one_blas_thread
def forward_jacobian(objective: Objective, x) -> tuple[np.ndarray, np.ndarray] | None:
    """(J, r): the residual vector r(x) and dr/dx by forward differences (step ``config.sens_step``).

    One batch of n + 1 residual vectors on all cores; backwards at an upper
    bound. None if any simulation failed.
    """
    x = np.asarray(x, dtype=float)
    _, hi = objective.bounds
    h = objective.config.sens_step
    steps = np.where(x + h <= hi, h, -h)
    vecs = objective.residual_vectors([x] + [x + steps[k] * np.eye(x.size)[k] for k in range(x.size)])
    if any(v is None for v in vecs):
        return None
    r0 = vecs[0]
    return np.column_stack([(v - r0) / steps[k] for k, v in enumerate(vecs[1:])]), r0


# ---------------------------------------------------------------------------
# the covariance of a least-squares fit


def integrated_autocorrelation(r, c: float = 5.0) -> float:
    """Integrated autocorrelation time of a series, in samples: 1 + 2 sum_k rho(k).

    Summed up to the first lag M >= c * tau(M) (Sokal's adaptive window, as
    in emcee), which keeps the noise of the far tail out; at least 1.
    """
    r = np.asarray(r, dtype=float) - np.mean(r)
    n = r.size
    if n < 4 or not np.any(r):
        return 1.0
    size = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(r, size)
    acf = np.fft.irfft(f * np.conj(f), size)[:n]
    acf /= acf[0]
    taus = 2.0 * np.cumsum(acf) - 1.0
    window = np.arange(n) >= c * taus
    m = int(np.argmax(window)) if window.any() else n - 1
    return float(max(1.0, taus[m]))


def residual_covariance(J, r, blocks: Sequence[slice], block_noise=None):
    """Covariance of a least-squares fit x from its Jacobian J = dr/dx and residual r at the minimum.

    The residual is taken as noise, correlated along each block (a run's phi
    or omega_f on the grid): block b's variance |r_b|^2 / N_b is inflated by
    its integrated autocorrelation time tau_b, i.e. it counts N_b / tau_b
    independent residuals. The Gauss-Newton sandwich cov = A^-1 B A^-1, with
    A = J^T J and B = sum_b c_b J_b^T J_b, c_b = |r_b|^2 / N_b * tau_b (and a
    small-sample factor n_eff / (n_eff - n)), is formed from J = U S V^T as
    V S^-1 C S^-1 V^T with C = sum_b c_b U_b^T U_b: no normal equations, and a
    direction the residual does not feel at all (s = 0) gets an infinite
    variance instead of being dropped as a pseudo-inverse would.

    ``block_noise``: for each block None (estimated from r, as above) or the
    (variance per point, tau) it is known to have: a run not yet recorded,
    whose noise is that of the runs that were (``pipeline.design``).

    Returns (cov, singular values, V, standard error along each column of V,
    tau of each block, n_eff).
    """
    J = np.asarray(J, dtype=float)
    r = np.asarray(r, dtype=float)
    n = J.shape[1]
    given = list(block_noise) if block_noise is not None else [None] * len(blocks)
    taus = np.array([integrated_autocorrelation(r[b]) if g is None else float(g[1]) for b, g in zip(blocks, given)])
    variances = [float(r[b] @ r[b]) / r[b].size if g is None else float(g[0]) for b, g in zip(blocks, given)]
    U, svals, vt = np.linalg.svd(J, full_matrices=False)
    V = vt.T
    n_eff = float(sum(r[b].size / tau for b, tau in zip(blocks, taus)))
    dof = n_eff / max(n_eff - n, 1.0)
    C = np.zeros((n, n))
    for b, tau, var in zip(blocks, taus, variances):
        Ub = U[b]
        C += dof * var * tau * (Ub.T @ Ub)
    flat = ~(svals > 0)
    s_inv = np.where(flat, 0.0, 1.0 / np.where(flat, 1.0, svals))
    core = s_inv[:, None] * C * s_inv[None, :]
    cov = V @ core @ V.T
    if flat.any():  # every parameter with a component along a flat direction is unbounded
        touched = (np.abs(V[:, flat]) > 1e-12).any(axis=1)
        cov[touched, :] = cov[:, touched] = np.inf
    dir_se = np.where(flat, np.inf, np.sqrt(np.maximum(np.diag(core), 0.0)))
    return cov, svals, V, dir_se, taus, n_eff


@one_blas_thread
def standard_errors(objective: Objective, x, J, r) -> tuple[np.ndarray, np.ndarray]:
    """(standard errors in x, in SI) at the scaled point x from a Jacobian J and its residual r."""
    blocks = [sl for _, _, sl in objective.residual_layout()]
    cov = residual_covariance(J, r, blocks)[0]
    return objective.space.standard_errors(x, cov)
