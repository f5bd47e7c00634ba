"""The packed parameter vector of the compiled code: what :func:`pack` stores where.

The compiled right-hand side takes the parameters as one flat tuple of floats,
in four blocks, every slot named:

    [ the paper's symbols | the effects' parameters | ANY_FORCE | derived combinations ]
      model.params.NAMES    model.effects.CATALOGUE   a flag      DERIVED, below

:data:`FIELDS` lists the names in that order and :data:`SLOT` maps a name to
its index. The module-level ints below (``A = SLOT["a"]``, ...) are what the
compiled functions index with: numba freezes module globals into constants,
so ``p[A]`` costs what ``p[3]`` does. Effects' force terms never index the
vector: ``model.equations`` passes them their arguments by name from
:data:`SLOT`. This is the one place that knows the layout; it is a module of
its own because it needs both the paper's symbols (``model.params``) and the
catalogue (``model.effects``), which must not need it.
"""
from __future__ import annotations

from typing import Callable

from model.effects import CATALOGUE, TWO_OVER_PI, extra_states
from model.params import NAMES, Params

__all__ = ["EFFECT_KEYS", "DERIVED", "FIELDS", "SLOT", "N_PACKED", "pack", "ANY_FORCE", "TAU_E", "DELTA_PHI",
           "DELTA_THETA"]

EFFECT_KEYS: tuple[str, ...] = tuple(p.key for e in CATALOGUE for p in e.params)

def _k(v):
    return v["a"] / v["b"]


def _kb1(v):
    return v["a"] * v["b1"] / (v["b"] * v["b"])


# Combinations of the paper's symbols that the right-hand side needs, computed
# once here and stored after the flag: a division costs as much as the rest of
# a term, and these would otherwise be redone at every evaluation.
DERIVED: dict[str, Callable[[dict[str, float]], float]] = {
    "k": _k,                                                          # a/b
    "k2": lambda v: _k(v) * _k(v),
    "k3": lambda v: _k(v) ** 3,
    "kb1": _kb1,                                                      # a b1 / b^2
    "k2kb1": lambda v: _k(v) * _k(v) * _kb1(v),
    "rod": lambda v: (v["b"] - v["b1"]) ** 2 * v["m_b"],              # kg m^2
    "m_ms": lambda v: v["m"] + v["m_s"],                              # kg
    "am": lambda v: v["a"] * v["m"],                                  # kg m
    "amb": lambda v: v["a"] * v["m_b"],                               # kg m
    "msm": lambda v: 1.0 + v["m_s"] / v["m"],
    "amr": lambda v: v["a"] * v["m"] * v["r"],                        # kg m^2
    "m22": lambda v: v["I"] + v["m"] * v["r"] ** 2,                   # kg m^2
    "w1": lambda v: _k(v) * (v["b"] - v["b1"]) * v["m_b"] * v["g"],   # N m
    "mgr": lambda v: v["m"] * v["g"] * v["r"],                        # N m
    "mo": lambda v: TWO_OVER_PI * v["M_O"],                           # N m
    "ts": lambda v: TWO_OVER_PI * v["T_S"],                           # N
    "mb": lambda v: TWO_OVER_PI * v["M_B"],                           # N m
}

FIELDS: tuple[str, ...] = (*NAMES, *EFFECT_KEYS, "any_force", *(f"derived.{k}" for k in DERIVED))
SLOT: dict[str, int] = {name: i for i, name in enumerate(FIELDS)}
if len(SLOT) != len(FIELDS):
    raise ValueError("a name appears twice in the packed layout (a paper symbol and an effect key?)")
N_PACKED = len(FIELDS)

# the paper's symbols
M_B, M_S, M, A, B, B1 = SLOT["m_b"], SLOT["m_s"], SLOT["m"], SLOT["a"], SLOT["b"], SLOT["b1"]
I_O, I_B, I_P, R = SLOT["I_O"], SLOT["I_b"], SLOT["I"], SLOT["r"]
K_M, C_O, M_O, EPS_O = SLOT["K_M"], SLOT["C_O"], SLOT["M_O"], SLOT["eps_O"]
C_S, T_S, C_B, M_BF = SLOT["c_s"], SLOT["T_S"], SLOT["c_B"], SLOT["M_B"]
EPS_S, EPS_B, GRAV = SLOT["eps_s"], SLOT["eps_B"], SLOT["g"]
# the effects' slots that code outside the force terms reads
TAU_E, DELTA_PHI, DELTA_THETA = SLOT["tau_e"], SLOT["delta_phi"], SLOT["delta_theta"]
ANY_FORCE = SLOT["any_force"]  # 1.0 when any force effect is on, so that one branch skips them all
# the derived combinations
D_K, D_K2, D_K3, D_KB1, D_K2KB1 = (SLOT[f"derived.{k}"] for k in ("k", "k2", "k3", "kb1", "k2kb1"))
D_ROD, D_MMS, D_AM, D_AMB, D_MSM = (SLOT[f"derived.{k}"] for k in ("rod", "m_ms", "am", "amb", "msm"))
D_AMR, D_M22, D_W1, D_MGR = (SLOT[f"derived.{k}"] for k in ("amr", "m22", "w1", "mgr"))
D_MO, D_TS, D_MB = (SLOT[f"derived.{k}"] for k in ("mo", "ts", "mb"))


def pack(params: Params) -> tuple[tuple[float, ...], int]:
    """The parameters as one flat tuple of floats for the compiled code, and the number of states.

    A tuple, not an array: numba passes it by value, without the reference
    counting that an array argument costs on every call of the right-hand side.
    Effects that are off get their neutral value, so their terms vanish.
    """
    values = params.values()
    p = dict(values)
    p["any_force"] = 0.0
    for effect in CATALOGUE:
        on = params.effects.get(effect.name)
        for prm in effect.params:
            p[prm.key] = prm.neutral if on is None else on[prm.key]
        if on is not None and effect.force is not None:
            p["any_force"] = 1.0
    for key, formula in DERIVED.items():
        p[f"derived.{key}"] = formula(values)
    return tuple(float(p[name]) for name in FIELDS), 4 + extra_states(params.effects)
