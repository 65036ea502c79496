"""PINN trained on the whole domain at once (the paper's "entire domain" column)."""

from dataclasses import dataclass
from typing import ClassVar

from solvers.pinn import PinnSolver


@dataclass(frozen=True)
class PinnSingle(PinnSolver):
    name: ClassVar[str] = "pinn-single"
    title: ClassVar[str] = "PINN entire domain"
    paper_column: ClassVar[str | None] = "pinn_single"


SOLVERS = (PinnSingle,)
