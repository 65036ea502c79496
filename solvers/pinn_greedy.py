"""PINN trained greedy-wise over nested growing domains [a_k, 0]^n, each stage warm-started from the last.

The default schedule is the problem's own (the paper's for bp1 and bp2); ``schedule=a1,a2,...``
overrides it and must be strictly decreasing and end at the problem's domain.
"""

from dataclasses import dataclass
from typing import ClassVar

from problems.base import ProblemBase
from solvers.pinn import PinnSolver


@dataclass(frozen=True)
class PinnGreedy(PinnSolver):
    name: ClassVar[str] = "pinn-greedy"
    title: ClassVar[str] = "PINN greedy"
    paper_column: ClassVar[str | None] = "pinn_greedy"

    def default_schedule(self, problem: ProblemBase) -> tuple[float, ...]:
        return problem.greedy_schedule


SOLVERS = (PinnGreedy,)
