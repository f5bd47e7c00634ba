"""The figure functions write readable PNGs, atomically, and never overwrite silently."""
from __future__ import annotations

from types import SimpleNamespace

import matplotlib.image as mpimg
import numpy as np
import pytest

from model.errors import RigError
from pipeline.dynamics.chaos import zero_one_test
from pipeline.dynamics.orbits import power_spectrum
from pipeline.dynamics.plots import (plot_k_vs_length, plot_k_vs_step, plot_kc, plot_phase_portrait,
                            plot_pq, plot_spectrum)


def logistic(r, n, x=0.3):
    out = np.empty(n)
    for i in range(n):
        x = r * x * (1 - x)
        out[i] = x
    return out


@pytest.fixture(scope="module")
def inputs():
    t = np.arange(0, 20, 0.01)
    phi = 4.0 * np.sin(1.3 * t)                 # wide swings: wraps across +-pi
    phi_dot = 5.2 * np.cos(1.3 * t)
    sec = SimpleNamespace(phi=phi[::97], phi_dot=phi_dot[::97])
    res = zero_one_test(logistic(3.97, 2000), n_c=20)
    return t, phi, phi_dot, sec, res


def figures(tmp, inputs):
    t, phi, phi_dot, sec, res = inputs
    return {
        "portrait.png": lambda p, **kw: plot_phase_portrait(p, phi, phi_dot, sections=sec, **kw),
        "spectrum.png": lambda p, **kw: plot_spectrum(p, power_spectrum(phi, 100.0), **kw),
        "pq.png": lambda p, **kw: plot_pq(p, res, **kw),
        "kc.png": lambda p, **kw: plot_kc(p, {"chaotic": res}, **kw),
        "klen.png": lambda p, **kw: plot_k_vs_length(p, [100, 1000], {"a": [0.1, 0.9]}, **kw),
        "kstep.png": lambda p, **kw: plot_k_vs_step(p, [0.1, 1.0], {"a": [0.1, 0.9]}, **kw),
    }


def test_each_figure_is_a_png_and_is_not_overwritten(tmp_path, inputs):
    for name, draw in figures(tmp_path, inputs).items():
        path = tmp_path / name
        draw(path)
        img = mpimg.imread(path)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
        assert img[..., :3].std() > 0.01            # not a blank canvas
        before = path.read_bytes()
        with pytest.raises(RigError, match="force"):
            draw(path)
        assert path.read_bytes() == before
        draw(path, force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(figures(tmp_path, inputs))


def test_missing_directory_is_a_rig_error(tmp_path, inputs):
    with pytest.raises(RigError, match="directory"):
        plot_pq(tmp_path / "nope" / "pq.png", inputs[4])
