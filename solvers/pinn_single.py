"""PINN trained on the whole domain at once (the paper's "entire domain" column)."""

from dataclasses import dataclass
from typing import ClassVar

from problems.base import ProblemBase
from solvers.pinn import PinnSolver
from suite.core.box import Box


@dataclass(frozen=True)
class PinnSingle(PinnSolver):
    name: ClassVar[str] = "pinn-single"
    title: ClassVar[str] = "PINN entire domain"
    paper_column: ClassVar[str | None] = "pinn_single"

    def default_schedule(self, problem: ProblemBase) -> tuple[Box, ...]:
        return (problem.box,)


SOLVERS = (PinnSingle,)
