"""The measured motion of a run and the ranking of candidate effects by their signature in it.

The paper's inverse-dynamics residual r = M q'' + N q'^2 + w + r_e - f_e on the
measured motion (velocities and accelerations from a Savitzky-Golay filter) is
what the model's equations leave unexplained; each candidate effect's columns
(``model.signatures``) are regressed on it (docs/diagnose.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import signal

from model.effects import effect_by_name
from model.params import Params
from model.signatures import Motion, model_residual, signature
from pipeline.data.runs import Run

__all__ = ["measured_motion", "SignatureScore", "signature_scores", "hf_weight"]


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


def hf_weight(r: np.ndarray) -> float:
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
    exactly, docs/diagnose.md.) With effects already in ``params`` (a later
    round of the search), the residual is that of the extended model. Each
    row (theta, phi) of each run is weighted by its high-frequency noise.
    """
    rows, cands, sigs = [], {c: [] for c in candidates}, {}
    for mo in motions:
        r1, r2 = model_residual(params, mo)
        w1, w2 = hf_weight(r1), hf_weight(r2)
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
