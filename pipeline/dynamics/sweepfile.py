"""Sweeps and parameter maps on disk: HDF5 (everything) and CSV (the table).

The one module that knows the sweep file layout (docs/format.md, "Sweep
files"). Every writer writes a temporary file in the target's directory and
renames it, and refuses to overwrite an existing file unless ``force``.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import h5py
import numpy as np

from model.errors import RigError
from model.files import atomic_path
from model.integrate import Sections
from model.params import params_from_mapping, params_to_toml
from pipeline.dynamics.bifurcation import (Coexistence, Join, ParameterMap, Sweep, SweepPoint,
                                  SweepSettings, params_mapping)
from pipeline.dynamics.orbits import SteadyState
from pipeline.data.recording import library_versions, software_version, utc_now

FORMAT = "pendulum-rig sweep"
FORMAT_VERSION = "1.0"
_STR = h5py.string_dtype()


def _root_attrs(f, kind):
    f.attrs["format"] = FORMAT
    f.attrs["format_version"] = FORMAT_VERSION
    f.attrs["kind"] = kind
    f.attrs["software_version"] = software_version()
    f.attrs["library_versions"] = library_versions()
    f.attrs["created_utc"] = utc_now()


def _settings_json(s: SweepSettings) -> str:
    d = dataclasses.asdict(s)
    d["y0"] = None if s.y0 is None else [float(v) for v in s.y0]
    return json.dumps(d)


def _write_group(g, sw: Sweep) -> None:
    g.attrs["direction"] = sw.direction
    g.attrs["label"] = sw.label
    g.attrs["settings"] = _settings_json(sw.settings)
    g.attrs["params"] = params_to_toml(sw.params)
    g.attrs["params_json"] = json.dumps(params_mapping(sw.params))
    g.attrs["n_segments"] = np.int64(sw.n_segments)
    g.attrs["simulated_s"] = np.float64(sw.simulated_s)
    g.attrs["wall_s"] = np.float64(sw.wall_s)
    pts = sw.points
    g["u0_V"] = sw.u0_V
    g["theta_dot_mean_rad_s"] = np.array([p.theta_dot_mean_rad_s for p in pts])
    g.create_dataset("class", data=np.array(sw.kinds, dtype=object), dtype=_STR)
    g["period"] = np.array([p.period or 0 for p in pts], dtype=np.int64)
    g["K"] = sw.K
    g["confidence"] = np.array([p.confidence for p in pts])
    g["noise_rad"] = np.array([p.state.noise_rad for p in pts])
    g["segment"] = np.array([p.segment for p in pts], dtype=np.int64)
    g.create_dataset("reason", data=np.array([p.reason for p in pts], dtype=object), dtype=_STR)
    width = max((len(p.y_final) for p in pts), default=4)
    g["y_final"] = np.array([p.y_final if len(p.y_final) else (np.nan,) * width for p in pts],
                            dtype=float).reshape(len(pts), width)
    s = g.create_group("sections")
    s["point"] = np.concatenate([np.full(len(p.sections), i, np.int64) for i, p in enumerate(pts)])
    for name, attr in (("t_s", "t"), ("k", "k"), ("phi_rad", "phi"), ("phi_dot_rad_s", "phi_dot"),
                       ("theta_dot_rad_s", "theta_dot")):
        s[name] = np.concatenate([getattr(p.sections, attr) for p in pts])
    j = g.create_group("joins")
    j["segment"] = np.array([x.segment for x in sw.joins], dtype=np.int64)
    j["u0_V"] = np.array([x.u0_V for x in sw.joins], dtype=float)
    j["agree"] = np.array([x.agree for x in sw.joins], dtype=bool)
    j["repaired"] = np.array([x.repaired for x in sw.joins], dtype=bool)
    j.create_dataset("detail", data=np.array([x.detail for x in sw.joins], dtype=object), dtype=_STR)
    c = g.create_group("coexisting")
    c["u0_V"] = np.array([x.u0_V for x in sw.coexisting], dtype=float)
    c.create_dataset("class", data=np.array([x.kind for x in sw.coexisting], dtype=object), dtype=_STR)
    c["period"] = np.array([x.period or 0 for x in sw.coexisting], dtype=np.int64)
    c["K"] = np.array([x.K for x in sw.coexisting], dtype=float)
    c["confirmed"] = np.array([x.confirmed for x in sw.coexisting], dtype=bool)
    c.create_dataset("detail", data=np.array([x.detail for x in sw.coexisting], dtype=object),
                     dtype=_STR)


def _text(a) -> list[str]:
    return [x.decode() if isinstance(x, bytes) else str(x) for x in a[()]]


def _read_group(g, path) -> Sweep:
    try:
        settings = json.loads(g.attrs["settings"])
        if settings.get("y0") is not None:
            settings["y0"] = tuple(settings["y0"])
        settings = SweepSettings(**settings)
        params = params_from_mapping(json.loads(g.attrs["params_json"]), path=path)
        u0 = g["u0_V"][()]
        kinds, reasons = _text(g["class"]), _text(g["reason"])
        period, K, conf = g["period"][()], g["K"][()], g["confidence"][()]
        noise, seg, thd = g["noise_rad"][()], g["segment"][()], g["theta_dot_mean_rad_s"][()]
        s = g["sections"]
        idx = s["point"][()]
        cols = {a: s[n][()] for n, a in (("t_s", "t"), ("k", "k"), ("phi_rad", "phi"),
                                         ("phi_dot_rad_s", "phi_dot"),
                                         ("theta_dot_rad_s", "theta_dot"))}
        j, c = g["joins"], g["coexisting"]
        joins = [Join(int(a), float(b), bool(x), bool(y), d) for a, b, x, y, d in
                 zip(j["segment"][()], j["u0_V"][()], j["agree"][()], j["repaired"][()],
                     _text(j["detail"]))]
        coex = [Coexistence(float(a), k, int(p) or None, float(kk), d, bool(x))
                for a, k, p, kk, d, x in zip(c["u0_V"][()], _text(c["class"]), c["period"][()],
                                             c["K"][()], _text(c["detail"]), c["confirmed"][()])]
        y_final = g["y_final"][()]
        n_segments = int(g.attrs["n_segments"])
        sim, wall = float(g.attrs["simulated_s"]), float(g.attrs["wall_s"])
        label = str(g.attrs["label"])
    except KeyError as exc:
        raise RigError(f"missing in the sweep file: {exc}", path=path, field=g.name) from None
    bounds = np.searchsorted(idx, np.arange(len(u0) + 1))
    points = []
    for i in range(len(u0)):
        a, b = bounds[i], bounds[i + 1]
        sec = Sections(t=cols["t"][a:b], k=cols["k"][a:b], theta=2 * np.pi * cols["k"][a:b],
                       phi=cols["phi"][a:b], theta_dot=cols["theta_dot"][a:b],
                       phi_dot=cols["phi_dot"][a:b])
        p = int(period[i]) or None
        state = SteadyState(kinds[i], p, float(conf[i]), reasons[i], float(K[i]), float(noise[i]))
        points.append(SweepPoint(float(u0[i]), kinds[i], p, float(K[i]), float(conf[i]), reasons[i],
                                 float(thd[i]), sec, state, int(seg[i]), False,
                                 tuple(float(v) for v in y_final[i])))
    return Sweep(settings, params, points, joins, coex, n_segments, sim, wall, label)


def _open_checked(path: Path, kind: str):
    if not path.exists():
        raise RigError("no such file", path=path)
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise RigError("not an HDF5 file", path=path) from None
    tag, k = f.attrs.get("format"), f.attrs.get("kind")
    if tag != FORMAT or k != kind:
        f.close()
        raise RigError(f"not a pendulum-rig {kind} file (format {tag!r}, kind {k!r})", path=path,
                       field="format")
    return f


def write_sweep(path, sweep: Sweep, *, force: bool = False) -> Path:
    """One sweep as HDF5: the table, the section points, the joins, what coexists."""
    with atomic_path(path, force, mkdir=False) as tmp, h5py.File(tmp, "w") as f:
        _root_attrs(f, "sweep")
        _write_group(f.create_group("sweep"), sweep)
    return Path(path)


def read_sweep(path) -> Sweep:
    """Read a sweep written by :func:`write_sweep`."""
    path = Path(path)
    with _open_checked(path, "sweep") as f:
        return _read_group(f["sweep"], path)


def write_map(path, pmap: ParameterMap, *, force: bool = False) -> Path:
    """A parameter map as HDF5: one sweep group per value of the second parameter."""
    with atomic_path(path, force, mkdir=False) as tmp, h5py.File(tmp, "w") as f:
        _root_attrs(f, "map")
        f.attrs["name"] = pmap.name
        f.attrs["unit"] = pmap.unit
        f.attrs["simulated_s"] = np.float64(pmap.simulated_s)
        f.attrs["wall_s"] = np.float64(pmap.wall_s)
        f["values"] = pmap.values
        rows = f.create_group("rows")
        for i, sw in enumerate(pmap.sweeps):
            _write_group(rows.create_group(str(i)), sw)
    return Path(path)


def read_map(path) -> ParameterMap:
    """Read a parameter map written by :func:`write_map`."""
    path = Path(path)
    with _open_checked(path, "map") as f:
        values = f["values"][()]
        sweeps = [_read_group(f["rows"][str(i)], path) for i in range(len(values))]
        return ParameterMap(str(f.attrs["name"]), str(f.attrs["unit"]), values, sweeps,
                            float(f.attrs["simulated_s"]), float(f.attrs["wall_s"]))


def write_table_csv(path, table, *, force: bool = False) -> Path:
    """A pandas DataFrame as CSV (no index), atomically."""
    with atomic_path(path, force, mkdir=False) as tmp:
        table.to_csv(tmp, index=False)
    return Path(path)
