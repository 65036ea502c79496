"""Problem definitions, one file per problem; each module lists what it declares in ``PROBLEMS``."""

from __future__ import annotations

from functools import cache

from problems.base import BlackBoxProblem, ModelProblem, ProblemBase
from suite.core.registry import Registry, load_registry

__all__ = ["BlackBoxProblem", "ModelProblem", "ProblemBase", "get_problem", "problem_registry"]


@cache
def problem_registry() -> Registry[ProblemBase]:
    return load_registry("problem", "problems", "PROBLEMS", lambda p: p.name)


def get_problem(name: str) -> ProblemBase:
    return problem_registry()[name]
