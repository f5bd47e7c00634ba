"""How good a run would be: the separation of competing models, or the standard errors it leaves.

Both criteria work in the units of F_O's integral (Eq. 8 unnormalised: I in
rad, summed over runs) so that the runs already recorded and the one proposed
weigh by their length, as in a fit over all of them.

- :func:`separation`: a rival model B fitted to the runs so far, against the
  motion the truth A predicts on the new run. B may refit its parameters to
  the new run, at the cost the old runs charge for moving them (their
  Gauss-Newton Hessian H_old, the d minimising |r + J d|^2 + d' H_old d):
  what is left is what B cannot absorb. Its significance z: on data = A's
  motion + the predicted noise, B's squared residual exceeds A's by the
  leftover, give or take the noise's cross term; z is the leftover over that
  term's standard deviation (the noise's autocorrelation along the grid taken
  into account), the separation in units of the noise; ``z_paired``: the
  diagnosis's own held-out test (log losses over revolutions) on that one
  predicted run, the criterion the design maximises.
- :func:`precision`: the standard errors of target parameters after the
  new run: the covariance a fit over old and new runs would report
  (``pipeline.fit.least_squares.residual_covariance``, residual
  autocorrelation included), the new run as noisy as the old ones.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from model.errors import RigError
from model.params import Params
from pipeline.data.runs import Run
from pipeline.design.prediction import Prediction
from pipeline.diagnosis.validation import log_loss_z
from pipeline.fit.config import FitConfig
from pipeline.fit.least_squares import (forward_jacobian, integrated_autocorrelation, residual_covariance,
                                        standard_errors)
from pipeline.fit.objective import Objective, trapezoid_weights

__all__ = ["Model", "OldInformation", "old_information", "Separation", "separation", "Precision", "precision",
           "absorbed_leftover"]


@dataclass(frozen=True, eq=False)
class Model:
    """A competing explanation: its name, its parameter set and the fit config it is refitted in.

    ``truth=False``: a rival only, never taken for the truth: the model without
    either candidate, which the true one must beat on the new run as well as
    its rival (the diagnosis names a cause only if it is significant over the
    model without it).
    """

    name: str
    params: Params
    config: FitConfig
    truth: bool = True


@dataclass(frozen=True, eq=False)
class OldInformation:
    """What the runs so far say about a model's parameters (Jacobian and residual of F_O at its point)."""

    model: Model
    x: np.ndarray             # the model's point in its scaled space (0: its parameter set)
    jacobian: np.ndarray      # dr/dx of the runs' residual vector (F_O = |r|^2)
    residual: np.ndarray      # r at x
    length_rad: float         # sum of the runs' lengths L (F_O's denominator)
    blocks: tuple[slice, ...]  # one per run and channel (phi, omega_f), for the autocorrelation
    se_x: np.ndarray          # standard errors in x from the old runs (inf: not determined)
    se_si: np.ndarray         # the same in SI units
    names: tuple[str, ...]

    @property
    def hessian(self) -> np.ndarray:
        """J' J L: the Gauss-Newton Hessian of the runs' integral (rad per unit of x squared)."""
        return (self.jacobian.T @ self.jacobian) * self.length_rad


def old_information(runs: Sequence[Run], model: Model) -> OldInformation:
    """The Jacobian, residual and standard errors of ``model`` on the recorded ``runs``."""
    obj = Objective(runs, model.config, model.params)
    x = obj.x0
    got = forward_jacobian(obj, x)
    if got is None:
        raise RigError(f"the simulation of model {model.name!r} fails next to its parameter set", field="params")
    J, r = got
    se_x, se_si = standard_errors(obj, x, J, r)
    return OldInformation(model, x, J, r, float(obj.lengths.sum()), tuple(sl for _, _, sl in obj.residual_layout()),
                          np.asarray(se_x), np.asarray(se_si), tuple(obj.names))


def absorbed_leftover(J: np.ndarray, r: np.ndarray, H_old: np.ndarray) -> float:
    """min over d of |r + J d|^2 + d' H_old d: the part of r a refit at the old runs' cost cannot absorb."""
    d = refit_step(J, r, H_old)
    left = r + J @ d
    return float(left @ left + d @ H_old @ d)


@dataclass(frozen=True)
class Separation:
    """A rival against the truth on the new run: what its refit leaves, and how significant that is."""

    truth: str
    rival: str
    raw: float             # the rival's F_O integral against the truth's motion, before any refit, rad
    leftover: float        # after the refit, rad
    noise: float           # the noise's own integral on the run, rad
    z: float               # the rival's expected excess over the truth on noisy data, over its noise sd
    z_paired: float        # the diagnosis's held-out z of the truth over the rival on one predicted noisy run
                           # (NaN: under four revolutions, which the diagnosis cannot use)


def separation(truth: Prediction, truth_name: str, rival: OldInformation, config: FitConfig) -> Separation | None:
    """How far the rival stays from the truth's predicted run after refitting (None: its simulation fails)."""
    obj = Objective([truth.run], rival.model.config, rival.model.params)
    got = forward_jacobian(obj, rival.x)
    if got is None:
        return None
    J, r = got
    scale = math.sqrt(float(obj.lengths.sum()))  # |r|^2 = F_O on this run; times its length: the integral
    J, r = J * scale, r * scale
    d = refit_step(J, r, rival.hessian)
    left = r + J @ d
    noise = _noise_vector(truth, config)
    return Separation(truth_name, rival.model.name, float(r @ r), float(left @ left), float(noise @ noise),
                      expected_excess_z(left, noise), paired_excess_z(left, noise, truth.clean.step_rad))


def expected_excess_z(left: np.ndarray, noise: np.ndarray) -> float:
    """The rival's excess S = |left|^2 over the truth, over the noise's standard deviation of that excess.

    On data = truth + n the excess is S - 2 left.n; the second term is the
    noise's, of variance 4 sum over channels of v tau |left_ch|^2 (v the
    noise's variance per point, tau its integrated autocorrelation along the
    grid). So z = S / (2 sqrt(sum v tau S_ch)) = sqrt(S) / (2 sigma_eff): the
    separation in units of the noise, the likelihood-ratio test's.
    """
    half = left.size // 2
    var = 0.0
    for sl in (slice(0, half), slice(half, left.size)):
        n = noise[sl]
        v = float(n @ n) / max(n.size, 1)
        var += 4.0 * v * integrated_autocorrelation(n) * float(left[sl] @ left[sl])
    S = float(left @ left)
    return S / math.sqrt(var) if var > 0 else math.inf


def refit_step(J: np.ndarray, r: np.ndarray, H_old: np.ndarray) -> np.ndarray:
    """The parameter change d minimising |r + J d|^2 + d' H_old d."""
    return -np.linalg.lstsq(J.T @ J + H_old, J.T @ r, rcond=1e-13)[0]


def _noise_vector(pred: Prediction, config: FitConfig) -> np.ndarray:
    """The noise of the predicted run (read minus clean) in the layout and weights of the residual vector, rad^0.5."""
    w = np.sqrt(trapezoid_weights(pred.clean))
    return np.concatenate([math.sqrt(config.w_phi) * w * (pred.measured.phi_rad - pred.clean.phi_rad),
                           math.sqrt(config.w_omega) * w * (pred.measured.omega_f_rad_s - pred.clean.omega_f_rad_s)])


def paired_excess_z(left: np.ndarray, noise: np.ndarray, step_rad: float) -> float:
    """z of the truth's improvement over the rival on data = truth + noise: the diagnosis's own held-out test.

    The rival's squared residual at each grid point is (left - n)^2, the
    truth's n^2 (phi and omega_f together, in the residual vector's weights);
    ``pipeline.diagnosis.validation.log_loss_z`` then tests the log of their
    ratio over crank revolutions, as the diagnosis does on a left-out run. It
    saturates for a large, smooth excess (a few turns give a few units of z
    however large the excess), and a run of fewer than four revolutions gives
    nothing (NaN), as in the diagnosis: which is why the design maximises it.
    """
    half = left.size // 2
    rival = (left[:half] - noise[:half]) ** 2 + (left[half:] - noise[half:]) ** 2
    truth = noise[:half] ** 2 + noise[half:] ** 2
    z = log_loss_z(rival, truth, step_rad)
    return math.nan if z is None else z


@dataclass(frozen=True)
class Precision:
    """Standard errors of the targets (SI) from the runs so far and with the proposed run added."""

    names: tuple[str, ...]
    values: tuple[float, ...]
    se_before: tuple[float, ...]
    se_after: tuple[float, ...]

    @property
    def relative_after(self) -> np.ndarray:
        return np.abs(np.array(self.se_after) / np.array(self.values))

    @property
    def relative_before(self) -> np.ndarray:
        return np.abs(np.array(self.se_before) / np.array(self.values))


def _block_noise(r_block: np.ndarray) -> tuple[float, float]:
    return float(r_block @ r_block) / r_block.size, integrated_autocorrelation(r_block)


def _old_noise(info: OldInformation, a: float) -> list[tuple[float, float]]:
    """(variance per point, tau) of each old block, its residual scaled by a."""
    return [_block_noise(info.residual[sl] * a) for sl in info.blocks]


def _new_noise(info: OldInformation, a: float, obj: Objective) -> list[tuple[float, float]]:
    """The new run's blocks: as noisy as the old runs' of the same channel (their mean; same grid step).

    Its own predicted residual is one draw of quantisation and white noise,
    whose variance in a block can be far too small (a periodic motion's
    quantisation error is not random), and would make the run look exact.
    """
    old = _old_noise(info, a)
    by_channel = {}
    for k, (var, tau) in enumerate(old):
        by_channel.setdefault(k % 2, []).append((var, tau))  # blocks alternate phi, omega_f (residual_layout)
    mean = {c: (float(np.mean([v for v, _ in vs])), float(np.mean([t for _, t in vs]))) for c, vs in by_channel.items()}
    return [mean[k % 2] for k in range(len(obj.residual_layout()))]


def precision(new: Prediction, info: OldInformation, targets: Sequence[str]) -> Precision | None:
    """The targets' standard errors before and after the new run (None: the simulation fails next to it).

    After: the covariance a fit over the old runs and the new one would
    report (``residual_covariance``: the sandwich with the residual's
    autocorrelation), the new run's noise per point and correlation time
    those of the old runs (:func:`_new_noise`).
    """
    model = info.model
    obj = Objective([new.noisy_run], model.config, model.params)
    got = forward_jacobian(obj, info.x)
    if got is None:
        return None
    J_new, r_new = got
    L_new = float(obj.lengths.sum())
    total = info.length_rad + L_new
    a, b = math.sqrt(info.length_rad / total), math.sqrt(L_new / total)  # F_O over all the runs: one denominator
    J = np.vstack([info.jacobian * a, J_new * b])
    r = np.concatenate([info.residual * a, r_new * b])
    n_old = info.residual.size
    blocks = list(info.blocks) + [slice(sl.start + n_old, sl.stop + n_old) for _, _, sl in obj.residual_layout()]
    cov = residual_covariance(J, r, blocks, _old_noise(info, a) + _new_noise(info, a, obj))[0]
    _, se_si = obj.space.standard_errors(info.x, cov)
    values = obj.values_at(info.x)
    idx = [info.names.index(t) for t in targets]
    return Precision(tuple(targets), tuple(float(values[i]) for i in idx),
                     tuple(float(info.se_si[i]) for i in idx), tuple(float(np.asarray(se_si)[i]) for i in idx))
