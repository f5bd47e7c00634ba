"""Every plot function draws into a given Axes or Figure, or a Figure of its own, and writes nothing;
save_figure writes a readable PNG, atomically, and never overwrites silently."""
from __future__ import annotations

import math
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")   # the pyplot figures below stand for a notebook's; no display here

import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from model.errors import RigError  # noqa: E402
from pipeline.data.figures import save_figure, save_figures  # noqa: E402
from pipeline.data.recording import Recording, RecordingMeta  # noqa: E402
from pipeline.data.signals import angle_series  # noqa: E402
from pipeline.diagnosis import plots as dp  # noqa: E402
from pipeline.diagnosis.profile import MagnitudeProfile  # noqa: E402
from pipeline.diagnosis.residuals import noise_level, run_residuals  # noqa: E402
from pipeline.dynamics import plots as yp  # noqa: E402
from pipeline.dynamics.chaos import zero_one_test  # noqa: E402
from pipeline.dynamics.orbits import power_spectrum  # noqa: E402
from pipeline.fit import plots as fp  # noqa: E402

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def logistic(r, n, x=0.3):
    out = np.empty(n)
    for i in range(n):
        x = r * x * (1 - x)
        out[i] = x
    return out


def _diagnosis():
    """A recording, a model that misses an offset, a crank-phase term and a wobble of the crank, and the
    records of a diagnosis that the plots read."""
    t = np.arange(0, 10, 1 / 500)
    theta = -9.0 * t
    phi = 0.7 * np.sin(7.0 * t)
    measured = phi + 0.03 + 0.002 * np.cos(3 * theta)
    exp = angle_series(t, theta, measured)
    sim = angle_series(t, theta + 1e-3 * np.sin(2 * t), phi, direction=exp.direction, theta0_rad=exp.theta0_rad,
                       n_points=len(exp))
    rec = Recording(time_s=t, theta_rad=theta, phi_rad=measured, voltage_V=np.full_like(t, -9.0),
                    meta=RecordingMeta(source="import", sample_rate_hz=500.0))
    res = run_residuals("run1", exp, sim, noise_level(rec), skip_rad=2 * math.pi)
    leftover = SimpleNamespace(run="run1", phi_systematic_rad=0.03, omega_systematic_rad_s=1e-3,
                               phi_noise_rad=1e-4, omega_noise_rad_s=1e-4)
    d = SimpleNamespace(
        residuals=[res], cause="phi_offset", ambiguous=[], z_critical=2.5, unexplained=False,
        signatures=[SimpleNamespace(effect="phi_offset", explained=0.8),
                    SimpleNamespace(effect="guide_tilt", explained=0.1)],
        screens=[SimpleNamespace(gain=0.5), SimpleNamespace(gain=-0.1)],
        candidates=[SimpleNamespace(effect="phi_offset", z=9.0, gain=0.6),
                    SimpleNamespace(effect="guide_tilt", z=float("inf"), gain=0.01)],
        leftovers=[leftover],
        causes=[SimpleNamespace(profile=MagnitudeProfile("phi-offset", "delta_phi", "rad", (0.005, 0.01, 0.02),
                                                         (3e-6, 1e-6, 4e-6), 0.01, 1e-6, 1e-7, 2.0))])
    run = SimpleNamespace(series=exp, source="runs/run1.h5")
    return d, [run], [sim], [exp], [leftover], (exp, sim)


@pytest.fixture(scope="module")
def inputs():
    t = np.arange(0, 20, 0.01)
    phi = 4.0 * np.sin(1.3 * t)                 # wide swings: wraps across +-pi
    phi_dot = 5.2 * np.cos(1.3 * t)
    sec = SimpleNamespace(phi=phi[::97], phi_dot=phi_dot[::97])
    spec = power_spectrum(phi, 100.0)
    res = zero_one_test(logistic(3.97, 2000), n_c=20)
    u = np.round(np.arange(-10.6, -10.29, 0.05), 10)
    sw = SimpleNamespace(u0_V=u, K=np.r_[np.nan, np.linspace(0, 1, u.size - 1)],
                         section_u0_V=np.repeat(u, 20), section_phi_rad=np.sin(np.arange(20 * u.size)),
                         direction="up", label="", kinds=["periodic", "quasi-periodic"] * 3 + ["chaotic"],
                         coexisting=[SimpleNamespace(u0_V=-10.4, confirmed=True),
                                     SimpleNamespace(u0_V=-10.35, confirmed=False)])
    pmap = SimpleNamespace(name="r", unit="m", values=np.array([0.05, 0.06]), u0_V=u[:3],
                           kinds=[["periodic", "chaotic", "quasi-periodic"]] * 2,
                           periods=np.array([[1, 0, 0], [3, 0, 0]]), K=np.array([[np.nan, 0.9, 0.1]] * 2))
    orbit = SimpleNamespace(phi_rad=phi, phi_dot_rad_s=phi_dot, sections=sec, spectrum=spec)
    d, runs, base, ext, left, pair = _diagnosis()
    k = np.arange(5)
    f = np.array([3.0, 2.0, np.inf, 1.5, 1.2])
    return SimpleNamespace(phi=phi, phi_dot=phi_dot, sec=sec, spec=spec, res=res, sweep=sw, pmap=pmap,
                           orbit=orbit, d=d, runs=runs, base=base, ext=ext, left=left, pair=pair,
                           history=("stage 1", k, f, np.minimum.accumulate(np.where(np.isfinite(f), f, 9.0))))


# name: (what it takes, how to draw it from the inputs with **target)
DRAWINGS = {
    "portrait": ("ax", lambda i, **kw: yp.plot_phase_portrait(i.phi, i.phi_dot, sections=i.sec, **kw)),
    "spectrum": ("ax", lambda i, **kw: yp.plot_spectrum(i.spec, peaks_hz=[0.2], **kw)),
    "pq": ("ax", lambda i, **kw: yp.plot_pq(i.res, **kw)),
    "kc": ("ax", lambda i, **kw: yp.plot_kc({"chaotic": i.res}, **kw)),
    "klen": ("ax", lambda i, **kw: yp.plot_k_vs_length([100, 1000], {"a": [0.1, 0.9]}, **kw)),
    "kstep": ("ax", lambda i, **kw: yp.plot_k_vs_step([0.1, 1.0], {"a": [0.1, 0.9]},
                                                      flagged={"a": [True, False]}, **kw)),
    "orbit": ("fig", lambda i, **kw: yp.plot_orbit(i.phi, i.phi_dot, i.sec, i.spec, title="t", **kw)),
    "bifurcation": ("fig", lambda i, **kw: yp.plot_bifurcation([i.sweep, i.sweep], title="t", **kw)),
    "map": ("fig", lambda i, **kw: yp.plot_parameter_map(i.pmap, **kw)),
    "portraits": ("fig", lambda i, **kw: yp.plot_orbit_grid([i.orbit] * 4, titles="abcd", **kw)),
    "spectra_grid": ("fig", lambda i, **kw: yp.plot_orbit_grid([i.orbit] * 2, what="spectrum", **kw)),
    "strips": ("fig", lambda i, **kw: yp.plot_class_strips([i.sweep], reference=[(-10.6, -10.4, "regular")],
                                                           **kw)),
    "fit": ("fig", lambda i, **kw: fp.plot_fit([i.pair], ["run1"], title="t", **kw)),
    "restarts": ("fig", lambda i, **kw: fp.plot_restart_history([i.history, i.history], **kw)),
    "fit_spectra": ("ax", lambda i, **kw: fp.plot_spectra({"recording": i.spec, "simulation": i.spec}, **kw)),
    "sections": ("fig", lambda i, **kw: fp.plot_section_points({"recording": i.sec, "simulation": i.sec}, **kw)),
    "residuals": ("fig", lambda i, **kw: dp.plot_residuals(i.d, **kw)),
    "signatures": ("fig", lambda i, **kw: dp.plot_signatures(i.d, **kw)),
    "harmonics": ("fig", lambda i, **kw: dp.plot_harmonics(i.d, **kw)),
    "candidates": ("fig", lambda i, **kw: dp.plot_candidates(i.d, **kw)),
    "models": ("fig", lambda i, **kw: dp.plot_models(i.d, i.runs, i.base, i.ext, **kw)),
    "leftovers": ("fig", lambda i, **kw: dp.plot_leftovers(i.d, i.left, **kw)),
    "profiles": ("fig", lambda i, **kw: dp.plot_profiles(i.d, **kw)),
}


def test_every_plot_function_is_covered():
    # the plot_* names each lambda above calls
    covered = {n for _, f in DRAWINGS.values() for n in f.__code__.co_names if n.startswith("plot_")}
    for module in (yp, fp, dp):
        assert set(module.__all__) <= covered, set(module.__all__) - covered


@pytest.mark.parametrize("name", DRAWINGS)
def test_it_draws_where_it_is_told_and_writes_nothing(name, inputs, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    takes, draw = DRAWINGS[name]
    if takes == "ax":
        fig, ax = plt.subplots()                    # as in a notebook
        try:
            assert draw(inputs, ax=ax) is fig
            assert ax.has_data()
            assert fig.axes[0] is ax
        finally:
            plt.close(fig)
    else:
        fig = plt.figure()
        try:
            assert draw(inputs, fig=fig) is fig
            assert fig.axes and any(a.has_data() for a in fig.axes)
        finally:
            plt.close(fig)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", DRAWINGS)
def test_without_a_target_it_returns_a_figure_of_its_own(name, inputs, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    before = plt.get_fignums()
    fig = DRAWINGS[name][1](inputs)
    assert isinstance(fig, Figure) and any(a.has_data() for a in fig.axes)
    assert plt.get_fignums() == before              # object API: pyplot knows nothing of it
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", DRAWINGS)
def test_save_figure_writes_a_png_and_refuses_a_second_write(name, inputs, tmp_path):
    fig = DRAWINGS[name][1](inputs)
    path = save_figure(fig, tmp_path / f"{name}.png")
    assert path == tmp_path / f"{name}.png"
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    assert img[..., :3].std() > 0.01            # not a blank canvas
    before = path.read_bytes()
    with pytest.raises(RigError, match="exists.*force"):
        save_figure(fig, path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [path.name]     # no temporary file left


def test_a_figure_drawn_into_a_subfigure_saves_the_whole_figure(inputs, tmp_path):
    fig = Figure(figsize=(12, 4))
    left, right = fig.subfigures(1, 2)
    assert yp.plot_orbit(inputs.phi, inputs.phi_dot, inputs.sec, inputs.spec, fig=left) is left
    yp.plot_pq(inputs.res, ax=right.add_subplot())
    img = mpimg.imread(save_figure(left, tmp_path / "both.png"))
    assert img.shape[1] == 12 * fig.dpi


def test_missing_directory_is_a_rig_error(tmp_path, inputs):
    with pytest.raises(RigError, match="directory"):
        save_figure(yp.plot_pq(inputs.res), tmp_path / "nope" / "pq.png")
    assert not (tmp_path / "nope").exists()


def test_save_figures_checks_every_target_before_writing_any(tmp_path, inputs):
    figures = {"a.png": yp.plot_pq(inputs.res), "b.png": yp.plot_kc({"x": inputs.res})}
    (tmp_path / "b.png").write_bytes(b"earlier")
    with pytest.raises(RigError, match="exists"):
        save_figures(figures, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.png"]
    paths = save_figures(figures, tmp_path, force=True)
    assert [p.name for p in paths] == ["a.png", "b.png"]
    assert all(p.read_bytes()[:8] == PNG_SIGNATURE for p in paths)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png"]     # no temporary file left
