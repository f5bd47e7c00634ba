"""Lazy exports: a package's public names, each loaded from its submodule on first use (PEP 562).

Every package's ``__init__`` uses it, so ``import pipeline.dynamics`` stays
cheap (no numba compilation, no matplotlib) while ``from pipeline.dynamics
import zero_one_test`` still works::

    __all__, __getattr__, __dir__ = lazy_exports(__name__, {"chaos": ("zero_one_test",), ...})
"""
from __future__ import annotations

import importlib
import sys
from typing import Callable, Mapping, Sequence

__all__ = ["lazy_exports"]


def lazy_exports(package: str, where: Mapping[str, Sequence[str]]) -> tuple[list[str], Callable, Callable]:
    """``(__all__, __getattr__, __dir__)`` for ``package``; ``where`` maps a submodule to the names it exports.

    A submodule is named relative to the package (``"chaos"``) or in full
    (``"model.integrate"``). A name is imported once, then kept in the
    package's namespace.
    """
    module_of = {name: (m if "." in m else f"{package}.{m}") for m, names in where.items() for name in names}

    def __getattr__(name: str):
        if name not in module_of:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module_of[name]), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(module_of))

    return list(module_of), __getattr__, __dir__
