"""Pluggable solvers of T(Phi(x)) = A T(x) + b(h(x)); each module lists its classes in ``SOLVERS``."""

from __future__ import annotations

from collections.abc import Mapping
from functools import cache
from typing import Any

from solvers.base import Solution, Solver, Status
from suite.core import config
from suite.core.registry import Registry, load_registry

__all__ = ["Solution", "Solver", "Status", "build_solver", "solver_registry"]


@cache
def solver_registry() -> Registry[type[Solver]]:
    return load_registry("solver", "solvers", "SOLVERS", lambda cls: cls.name)


def build_solver(name: str, overrides: Mapping[str, Any] | None = None) -> Solver:
    """The named solver with its settings overridden; unknown names, keys or bad values raise first."""
    return config.build(solver_registry()[name], dict(overrides or {}))
