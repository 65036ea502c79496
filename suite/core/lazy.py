"""A module imported when first used: ``torch = lazy_module("torch")`` at the top of a solver's file lets the registry
read its settings (``obsbench solvers``, a power-series ``solve``) without paying torch's import (about 2 s of CPU);
the first ``torch.<name>`` a computation reaches imports it."""

from __future__ import annotations

import importlib
import sys
from types import ModuleType


class LazyModule:
    """Stands for the module ``name``: every attribute is looked up on the module, imported on the first."""

    __slots__ = ("_name",)

    def __init__(self, name: str) -> None:
        object.__setattr__(self, "_name", name)

    def __getattr__(self, attribute: str):
        module = sys.modules.get(self._name) or importlib.import_module(self._name)
        return getattr(module, attribute)

    def __setattr__(self, attribute: str, value: object) -> None:
        raise AttributeError(f"lazy module {self._name!r} is read-only")

    def __repr__(self) -> str:
        return f"<lazy module {self._name!r} ({'imported' if self._name in sys.modules else 'not imported yet'})>"


def lazy_module(name: str) -> ModuleType:
    """The module ``name``, imported on its first attribute access (typed as the module for the checkers)."""
    return LazyModule(name)  # type: ignore[return-value]
