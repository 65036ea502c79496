"""Pluggable solvers of T(Phi(x)) = A T(x) + b(h(x)); each module lists its classes in ``SOLVERS``.

Solvers from outside the package (plug-in files, folders, entry points) join them: see suite.core.registry.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import cache
from typing import Any

from solvers.base import Solution, Solver, Status
from suite.core import config
from suite.core.errors import ConfigError
from suite.core.registry import Kind, PluginSources, Registry, build_registry

__all__ = ["Solution", "Solver", "Status", "build_solver", "solver_registry"]


def _not_a_solver(item: object) -> str | None:
    if not (isinstance(item, type) and issubclass(item, Solver)):
        return "not a solver class (a frozen dataclass subclassing solvers.base.Solver)"
    if not isinstance(getattr(item, "name", None), str) or not item.name:
        return "a solver class needs its name: name: ClassVar[str] = 'my-method'"
    return None


SOLVER_KIND = Kind("solver", "solvers", "SOLVERS", lambda cls: cls.name, _not_a_solver)


def solver_registry(sources: PluginSources | None = None) -> Registry[type[Solver]]:
    """Every solver: the built-in ones and the plug-ins of ``sources`` (default: $OBSBENCH_PLUGINS)."""
    return _registry(sources or PluginSources.from_environment())


@cache
def _registry(sources: PluginSources) -> Registry[type[Solver]]:
    return build_registry(SOLVER_KIND, sources)


def build_solver(name: str, overrides: Mapping[str, Any] | None = None, sources: PluginSources | None = None) -> Solver:
    """The named solver with its settings overridden; unknown names, keys, bad values and settings it takes no
    account of (``Solver.unused_settings``) raise first."""
    cls = solver_registry(sources)[name]
    for key in sorted(set(overrides or {}) & set(cls.unused_settings)):
        raise ConfigError(f"{key} has no effect on {name} ({cls.unused_settings[key]}); leave it out")
    return config.build(cls, dict(overrides or {}))
