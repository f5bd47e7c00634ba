"""The numbers of docs/effects.md: how big each effect looks on the paper's runs, and what the baseline absorbs.

    python docs/make_effect_sizes.py            # prints the tables, writes docs/effect_sizes.json

For the paper's three identification runs (steps to u0 = -10.8, -8.0, -6.5 V
from rest, 60 s, 3.124 kHz) it computes, in the angle domain of Eq. 8 (phi
and the filtered crank speed omega_f on a 0.01 rad grid of crank angle):

1. the encoder noise: the same runs quantised to 4096 and 2000 counts per
   revolution against the exact ones (RMS with the floor's half-count bias,
   and the standard deviation without it);
2. each effect's size: RMS of (with effect - paper's model) over the three
   runs at a ladder of magnitudes, both started where the recording starts
   (the baseline from the effect run's first reading, at rest);
3. the threshold magnitude: where that RMS reaches 3 x the noise RMS, for
   phi and for omega_f (log-log interpolation on the ladder);
4. what the paper's 14 fitted parameters absorb, refit-free:
   a. in the inverse-dynamics residual: the share of each effect's column
      outside the span of the baseline's own columns dr/dp (on the paper's
      motion, 200 Hz);
   b. in the angle domain: the share of the effect's (phi, omega_f)
      difference outside the span of the outputs' sensitivities to the 14
      parameters (central differences), i.e. what a linearised refit of the
      baseline cannot take up. The thresholds divided by this share are the
      sizes that survive a baseline refit.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.effects import CATALOGUE  # noqa: E402
from model.integrate import simulate, simulate_batch  # noqa: E402
from model.params import paper_params  # noqa: E402
from model.signatures import Motion, motion_from_result, residual, signature  # noqa: E402
from pipeline.data.recording import EncoderResolution  # noqa: E402
from pipeline.data.signals import angle_series  # noqa: E402
from pipeline.data.simulation import recording_from_simulation  # noqa: E402

RUNS_V = (-10.8, -8.0, -6.5)
T_S = 60.0
RATE_HZ = 3124.0
COUNTS = (4096, 2000)
FACTOR = 3.0          # "clearly above the noise": RMS >= FACTOR x noise RMS
FITTED = ("K_M", "C_O", "M_O", "I_O", "I_b", "b1", "c_s", "T_S", "I", "r", "c_B", "M_B", "eps_s", "eps_B")
REL_STEP = 1e-3       # relative step of the parameter sensitivities

# (label, effect, fixed shape values, magnitudes of the headline)
# (label, effect, fixed shape values, magnitudes of the headline; the TYPICAL-th is the catalogue's typical one)
TYPICAL = 2
LADDERS = [
    ("motor-inductance", "motor-inductance", {}, (5e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1)),
    ("air-drag", "air-drag", {"r_a": 0.1}, (5e-7, 1.5e-6, 5e-6, 1.5e-5, 5e-5)),
    ("crank-imbalance (delta = 0)", "crank-imbalance", {"delta": 0.0}, (3e-5, 1e-4, 5e-4, 1e-3, 3e-3)),
    ("crank-imbalance (delta = pi/2)", "crank-imbalance", {"delta": math.pi / 2}, (3e-5, 1e-4, 5e-4, 1e-3, 3e-3)),
    ("pivot-stribeck (v_st = 1)", "pivot-stribeck", {"v_st": 1.0}, (3e-5, 3e-4, 1e-3, 3e-3, 1e-2)),
    ("pivot-stribeck (v_st = 0.3)", "pivot-stribeck", {"v_st": 0.3}, (3e-5, 3e-4, 1e-3, 3e-3, 1e-2)),
    ("guide-tilt", "guide-tilt", {}, (3e-4, 1e-3, 1e-2, 3e-2, 0.1)),
    ("phi-offset", "phi-offset", {}, (3e-4, 1e-3, 3e-2, 1e-1, 0.3)),
    ("theta-offset", "theta-offset", {}, (3e-4, 1e-3, 2e-2, 1e-1, 0.3)),
    ("slider-load-friction", "slider-load-friction", {}, (1e-3, 1e-2, 3e-2, 6.6e-2, 0.2)),
]


def run(params, u0, y0=None):
    return simulate(params, u0, y0=y0, t_span=(0.0, T_S), rate_hz=RATE_HZ, sections=False)


GRID_SHARE = 0.97     # every comparison covers this share of the baseline's travel, so all grids match


def series(res, like=None, theta=None, phi=None, n_points=None):
    th = res.theta if theta is None else theta
    ph = res.phi if phi is None else phi
    if like is None:
        return angle_series(res.t, th, ph, n_points=n_points)
    return angle_series(res.t, th, ph, theta0_rad=like.theta0_rad, direction=like.direction, n_points=len(like))


def stacked(a, b):
    """(phi, omega_f) differences a - b on one grid."""
    return a.phi_rad - b.phi_rad, a.omega_f_rad_s - b.omega_f_rad_s


def fmt_list(xs):
    return "[" + ", ".join(f"{x:.1e}" for x in xs) + "]"


def rms(parts):
    x = np.concatenate(parts)
    return float(np.sqrt(np.mean(x * x)))


def noise(bases):
    out = {}
    for counts in COUNTS:
        enc = EncoderResolution(counts, counts)
        dphi, dom = [], []
        half = math.pi / counts  # the floor reads half a count low on average: read count centres
        bias = []
        for res, s in bases:
            rec = recording_from_simulation(res, enc)
            q = series(res, like=s, theta=rec.theta_rad + half, phi=rec.phi_rad + half)
            a, b = stacked(q, s)
            dphi.append(a)
            dom.append(b)
            bias.append(stacked(series(res, like=s, theta=rec.theta_rad, phi=rec.phi_rad), s)[0])
        out[counts] = dict(phi_rms=rms(dphi), omega_rms=rms(dom), phi_floor_bias=float(np.mean(np.concatenate(bias))),
                           phi_floor_rms=rms(bias), count_rad=2 * math.pi / counts)
    return out


def effect_runs(P, name, shape, magnitude, n_points):
    effect = next(e for e in CATALOGUE if e.name == name)
    q = P.with_effect(name, **shape, **{effect.headline: magnitude})
    jobs = [dict(params=q, u=u0, t_span=(0.0, T_S), rate_hz=RATE_HZ, sections=False) for u0 in RUNS_V]
    with_effect = simulate_batch(jobs)
    # the baseline starts where the recording starts: its first reading, at rest
    jobs = [dict(params=P, u=u0, y0=(r.theta[0], r.phi[0], 0.0, 0.0), t_span=(0.0, T_S), rate_hz=RATE_HZ,
                 sections=False) for u0, r in zip(RUNS_V, with_effect)]
    base = simulate_batch(jobs)
    dphi, dom = [], []
    for e, b, n in zip(with_effect, base, n_points):
        se = series(e, n_points=n)
        a, c = stacked(se, series(b, like=se))
        dphi.append(a)
        dom.append(c)
    return dphi, dom


def unabsorbed(Q, dphi, dom):
    """The (phi, omega_f) differences minus their projection on the parameters' sensitivities."""
    x = np.concatenate([z for pair in zip(dphi, dom) for z in pair])
    x = x - Q @ (Q.T @ x)
    out_phi, out_om, k = [], [], 0
    for a, b in zip(dphi, dom):
        out_phi.append(x[k:k + len(a)])
        k += len(a)
        out_om.append(x[k:k + len(b)])
        k += len(b)
    return out_phi, out_om


def threshold(mags, sizes, level):
    """The magnitude where size(magnitude) reaches level, log-log between ladder points (None: never)."""
    mags, sizes = np.asarray(mags), np.asarray(sizes)
    above = np.flatnonzero(sizes >= level)
    if not len(above):
        return None
    j = above[0]
    if j == 0:
        return float(mags[0] * level / sizes[0])  # linear below the ladder
    x0, x1, y0, y1 = np.log(mags[j - 1]), np.log(mags[j]), np.log(sizes[j - 1]), np.log(sizes[j])
    return float(np.exp(x0 + (np.log(level) - y0) * (x1 - x0) / (y1 - y0)))


def sensitivities(P, bases):
    """Columns d(phi, omega_f)/d ln p_j over the three runs' grids, for the 14 fitted parameters."""
    cols = []
    for name in FITTED:
        v = getattr(P, name)
        jobs = []
        for sgn in (1, -1):
            q = P.replace(**{name: v * (1 + sgn * REL_STEP)})
            jobs += [dict(params=q, u=u0, t_span=(0.0, T_S), rate_hz=RATE_HZ, sections=False) for u0 in RUNS_V]
        res = simulate_batch(jobs)
        parts = []
        for i, (_, s) in enumerate(bases):
            up, down = series(res[i], like=s), series(res[3 + i], like=s)
            parts += [(up.phi_rad - down.phi_rad) / (2 * REL_STEP)]
            parts += [(up.omega_f_rad_s - down.omega_f_rad_s) / (2 * REL_STEP)]
        cols.append(np.concatenate(parts))
    return np.column_stack(cols)


def outside_share(B, x):
    """||x - P_B x|| / ||x||: the part of x no combination of B's columns reproduces."""
    Q, _ = np.linalg.qr(B)
    return float(np.linalg.norm(x - Q @ (Q.T @ x)) / np.linalg.norm(x))


def residual_absorption(P):
    """Share of each effect's residual column outside the span of dr/dp of the 14 parameters."""
    parts = []
    for u0 in RUNS_V:
        m = motion_from_result(simulate(P, u0, t_span=(0.0, T_S), rate_hz=200.0, sections=False))
        keep = m.t >= 0.5
        parts.append(Motion(*(getattr(m, f)[keep] for f in
                              ("t", "theta", "phi", "theta_dot", "phi_dot", "theta_ddot", "phi_ddot", "u"))))
    cols = []
    for name in FITTED:
        v = getattr(P, name)
        up = [np.concatenate(residual(P.replace(**{name: v * (1 + REL_STEP)}), m)) for m in parts]
        down = [np.concatenate(residual(P.replace(**{name: v * (1 - REL_STEP)}), m)) for m in parts]
        cols.append(np.concatenate([(a - b) / (2 * REL_STEP) for a, b in zip(up, down)]))
    B = np.column_stack(cols)
    out = {}
    unabsorbed = {}
    for label, name, shape, _ in LADDERS:
        grid = None
        if name == "air-drag":
            grid = [shape["r_a"]]
        if name == "pivot-stribeck":
            grid = [shape["v_st"]]
        sigs = [signature(name, P, m, grid=grid) for m in parts]
        mat = np.vstack([np.vstack([s.q_theta, s.q_phi]) for s in sigs])
        if name == "crank-imbalance":
            # delta = 0: -g cos theta (the first column); delta = pi/2: g sin theta (the second)
            col = mat[:, 0] if shape["delta"] == 0.0 else mat[:, 1]
        else:
            col = mat[:, 0]
        out[label] = outside_share(B, col)
        Q, _ = np.linalg.qr(B)
        unabsorbed[label] = col - Q @ (Q.T @ col)
    labels = list(unabsorbed)
    overlap = {}
    for i, a in enumerate(labels):
        for b in labels[i + 1:]:
            x, y = unabsorbed[a], unabsorbed[b]
            overlap[f"{a} | {b}"] = float(abs(x @ y) / (np.linalg.norm(x) * np.linalg.norm(y)))
    return out, overlap


def main():
    t_start = time.perf_counter()
    P = paper_params()
    bases = []
    for u0 in RUNS_V:
        res = run(P, u0)
        bases.append((res, series(res, n_points=int(GRID_SHARE * len(series(res))))))
    n_points = [len(s) for _, s in bases]
    nz = noise(bases)
    print("encoder noise in the angle domain (RMS over the three runs):")
    for c, v in nz.items():
        print(f"  {c} counts ({v['count_rad']:.2e} rad), read at count centres: phi {v['phi_rms']:.2e} rad, "
              f"omega_f {v['omega_rms']:.2e} rad/s; floor reading: phi bias {v['phi_floor_bias']:.2e} rad, "
              f"RMS {v['phi_floor_rms']:.2e} rad")

    B = sensitivities(P, bases)
    print(f"sensitivities of the angle-domain outputs to {len(FITTED)} parameters: {B.shape}")

    res_share, overlap = residual_absorption(P)

    Q, _ = np.linalg.qr(B)
    table = {}
    typical_unabsorbed = {}
    for label, name, shape, mags in LADDERS:
        row = dict(effect=name, shape=shape, magnitudes=list(mags), rms_phi=[], rms_omega=[], unabsorbed_phi=[],
                   unabsorbed_omega=[], residual_unabsorbed=res_share[label], thresholds={})
        for k, mag in enumerate(mags):
            dphi, dom = effect_runs(P, name, shape, mag, n_points)
            uphi, uom = unabsorbed(Q, dphi, dom)
            row["rms_phi"].append(rms(dphi))
            row["rms_omega"].append(rms(dom))
            row["unabsorbed_phi"].append(rms(uphi))
            row["unabsorbed_omega"].append(rms(uom))
            if k == TYPICAL:
                typical_unabsorbed[label] = np.concatenate([z for pair in zip(uphi, uom) for z in pair])
        for c in COUNTS:
            lv_phi, lv_om = FACTOR * nz[c]["phi_rms"], FACTOR * nz[c]["omega_rms"]
            raw = dict(phi=threshold(mags, row["rms_phi"], lv_phi), omega=threshold(mags, row["rms_omega"], lv_om))
            ref = dict(phi=threshold(mags, row["unabsorbed_phi"], lv_phi),
                       omega=threshold(mags, row["unabsorbed_omega"], lv_om))
            # conservative: the unabsorbed share kept at its value for the smallest magnitude (a
            # nonlinear refit may take up part of what the linearised one leaves at larger ones)
            s_phi = row["unabsorbed_phi"][0] / row["rms_phi"][0]
            s_om = row["unabsorbed_omega"][0] / row["rms_omega"][0]
            cons = dict(phi=threshold(mags, s_phi * np.asarray(row["rms_phi"]), lv_phi),
                        omega=threshold(mags, s_om * np.asarray(row["rms_omega"]), lv_om))
            for d in (raw, ref, cons):
                both = [x for x in (d["phi"], d["omega"]) if x is not None]
                d["either"] = min(both) if both else None
            row["thresholds"][c] = dict(raw=raw, after_refit=ref, conservative=cons)
        table[label] = row
        print(f"{label} at {list(mags)}:\n  rms phi {fmt_list(row['rms_phi'])} rad, omega_f "
              f"{fmt_list(row['rms_omega'])} rad/s\n  unabsorbed phi {fmt_list(row['unabsorbed_phi'])} rad, "
              f"omega_f {fmt_list(row['unabsorbed_omega'])} rad/s; residual column unabsorbed "
              f"{res_share[label]:.2f}")

    fmt = lambda x: "-" if x is None else f"{x:.1e}"  # noqa: E731
    print("\n| effect | headline (unit) | typical: RMS phi, omega_f | 4096: raw | 4096: after a refit | 4096: "
          "conservative | 2000: raw | 2000: after a refit | 2000: conservative |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, row in table.items():
        effect = next(e for e in CATALOGUE if e.name == row["effect"])
        t4, t2 = row["thresholds"][4096], row["thresholds"][2000]
        k = TYPICAL
        pair = lambda d: f"{fmt(d['phi'])} / {fmt(d['omega'])}"  # noqa: E731
        print(f"| {label} | {effect.headline} ({effect.param(effect.headline).unit}) | "
              f"{row['magnitudes'][k]:g}: {row['rms_phi'][k]:.1e} rad, {row['rms_omega'][k]:.1e} rad/s | "
              f"{pair(t4['raw'])} | {pair(t4['after_refit'])} | {pair(t4['conservative'])} | "
              f"{pair(t2['raw'])} | {pair(t2['after_refit'])} | {pair(t2['conservative'])} |")
    print("\n| effect | residual column outside the span | angle domain unabsorbed, phi / omega_f: smallest "
          "magnitude -> typical |")
    print("|---|---|---|")
    for label, row in table.items():
        sh = lambda i: (f"{row['unabsorbed_phi'][i] / row['rms_phi'][i]:.2f} / "  # noqa: E731
                        f"{row['unabsorbed_omega'][i] / row['rms_omega'][i]:.2f}")
        print(f"| {label} | {row['residual_unabsorbed']:.2f} | {sh(0)} ({row['magnitudes'][0]:g}) -> {sh(k)} "
              f"({row['magnitudes'][k]:g}) |")
    labels = list(typical_unabsorbed)
    angle_overlap = {}
    for i, a in enumerate(labels):
        for b in labels[i + 1:]:
            x, y = typical_unabsorbed[a], typical_unabsorbed[b]
            angle_overlap[f"{a} | {b}"] = float(abs(x @ y) / (np.linalg.norm(x) * np.linalg.norm(y)))
    print("\nangle-domain differences after the baseline's span, pairwise |cos| at the typical magnitudes:")
    for k_, v in sorted(angle_overlap.items(), key=lambda kv: -kv[1])[:10]:
        print(f"  {v:.2f}  {k_}")
    print("\nresidual columns after the baseline's span, pairwise |cos|:")
    for k, v in sorted(overlap.items(), key=lambda kv: -kv[1])[:10]:
        print(f"  {v:.2f}  {k}")
    out = dict(noise={str(k): v for k, v in nz.items()}, factor=FACTOR, runs_V=RUNS_V, duration_s=T_S,
               effects=table, residual_overlap=overlap, angle_domain_overlap=angle_overlap)
    (ROOT / "docs" / "effect_sizes.json").write_text(json.dumps(out, indent=1, default=str) + "\n")
    print(f"\n{time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
