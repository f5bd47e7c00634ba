"""The figure of a design: the proposed profile, what each model predicts under it, and what it buys."""
from __future__ import annotations

import numpy as np

from pipeline.data.figures import new_figure
from pipeline.design.design import Design

__all__ = ["plot_design"]


def plot_design(design: Design, fig=None):
    """Profile (V over s); the models' pendulum angles under it (rad over s); the separations or the SEs."""
    fig = fig if fig is not None else new_figure(10.0, 8.0)
    ax_u, ax_phi, ax_gain = fig.subplots(3, 1, gridspec_kw=dict(height_ratios=[1, 2, 1.4]))
    t = np.linspace(0.0, design.duration_s, 2000)
    ax_u.plot(t, design.profile(t), color="k")
    ax_u.set_ylabel("u (V)")
    ax_u.set_title(f"proposed run ({design.goal}): {design.description}")
    for name, pred in design.predictions.items():
        s = pred.clean
        ax_phi.plot(s.t_s, s.phi_rad, lw=0.8, label=f"{name} (predictable for "
                    + ("all of the run)" if not np.isfinite(pred.horizon_s) else f"{pred.horizon_s:.1f} s)"))
    ax_phi.set_ylabel("phi (rad)")
    ax_phi.set_xlabel("t (s)")
    ax_phi.legend(loc="upper right", fontsize=8)
    if design.goal == "discriminate":
        pairs = [f"{s.truth} true,\n{s.rival} refitted" for s in design.separations]
        ref = {(s.truth, s.rival): s.z for s in design.reference_separations}
        x = np.arange(len(pairs))
        ax_gain.bar(x - 0.2, [ref.get((s.truth, s.rival), np.nan) for s in design.separations], 0.4,
                    label=f"reference: {design.reference_description}", color="0.6")
        ax_gain.bar(x + 0.2, [s.z for s in design.separations], 0.4, label="proposed", color="tab:blue")
        ax_gain.set_xticks(x, pairs, fontsize=8)
        ax_gain.set_ylabel("separation z\n(noise units)")
        ax_gain.set_yscale("log")
    else:
        p, ref = design.precision, design.reference_precision
        names = list(p.names) if p is not None else []
        x = np.arange(len(names))
        ax_gain.bar(x - 0.27, p.relative_before if p else [], 0.27, label="the runs so far", color="0.3")
        if ref is not None:
            ax_gain.bar(x, ref.relative_after, 0.27, label=f"+ reference: {design.reference_description}",
                        color="0.65")
        ax_gain.bar(x + 0.27, p.relative_after if p else [], 0.27, label="+ proposed run", color="tab:blue")
        ax_gain.set_xticks(x, names)
        ax_gain.set_ylabel("standard error /\n|value|")
        ax_gain.set_yscale("log")
    ax_gain.legend(fontsize=8)
    return fig
