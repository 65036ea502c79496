"""PINN trained greedy-wise over nested growing domains (the paper's [a_k, 0]^n), each stage warm-started from
the last.

The default schedule is the problem's own (the paper's for bp1 and bp2); ``schedule=s1,s2,...`` overrides it:
scales in (0, 1] of the domain, or for a domain [a, 0]^n the lower corners a_k, nested and ending at the domain.
"""

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar

from problems.base import ProblemBase
from solvers.pinn import PinnSolver
from suite.core.box import Box
from suite.core.search import Tunable


@dataclass(frozen=True)
class PinnGreedy(PinnSolver):
    name: ClassVar[str] = "pinn-greedy"
    title: ClassVar[str] = "PINN greedy"
    paper_column: ClassVar[str | None] = "pinn_greedy"

    # max_iterations is per stage here (the paper's schedules have 18 and 19): a tenth of pinn-single's range
    search_space: ClassVar[Mapping[str, Tunable]] = MappingProxyType(
        {**PinnSolver.search_space, "max_iterations": Tunable(10, 300, log=True, integer=True)}
    )

    def default_schedule(self, problem: ProblemBase) -> tuple[Box, ...]:
        return problem.greedy_boxes


SOLVERS = (PinnGreedy,)
