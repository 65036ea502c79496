"""Problem definitions, one file per problem; each module lists what it declares in ``PROBLEMS``.

Problems from outside the package (plug-in files, folders, entry points) join them: see suite.core.registry.
"""

from __future__ import annotations

from functools import cache

from problems.base import BlackBoxProblem, ModelProblem, ProblemBase
from suite.core.registry import Kind, PluginSources, Registry, build_registry

__all__ = ["BlackBoxProblem", "ModelProblem", "ProblemBase", "get_problem", "problem_registry"]


def _not_a_problem(item: object) -> str | None:
    if isinstance(item, ProblemBase):
        return None
    return "not a problem (a ModelProblem or BlackBoxProblem object: problems.base)"


PROBLEM_KIND = Kind("problem", "problems", "PROBLEMS", lambda problem: problem.name, _not_a_problem)


def problem_registry(sources: PluginSources | None = None) -> Registry[ProblemBase]:
    """Every problem: the built-in ones and the plug-ins of ``sources`` (default: $OBSBENCH_PLUGINS)."""
    return _registry(sources or PluginSources.from_environment())


@cache
def _registry(sources: PluginSources) -> Registry[ProblemBase]:
    return build_registry(PROBLEM_KIND, sources)


def get_problem(name: str, sources: PluginSources | None = None) -> ProblemBase:
    return problem_registry(sources)[name]
