"""PINN trained greedy-wise over nested growing domains (the paper's [a_k, 0]^n), each stage warm-started from
the last.

The default schedule is the problem's own (the paper's for bp1 and bp2); ``schedule=s1,s2,...`` overrides it:
scales in (0, 1] of the domain, or for a domain [a, 0]^n the lower corners a_k, nested and ending at the domain.
"""

from dataclasses import dataclass
from typing import ClassVar

from problems.base import ProblemBase
from solvers.pinn import PinnSolver
from suite.core.box import Box


@dataclass(frozen=True)
class PinnGreedy(PinnSolver):
    name: ClassVar[str] = "pinn-greedy"
    title: ClassVar[str] = "PINN greedy"
    paper_column: ClassVar[str | None] = "pinn_greedy"

    def default_schedule(self, problem: ProblemBase) -> tuple[Box, ...]:
        return problem.greedy_boxes


SOLVERS = (PinnGreedy,)
