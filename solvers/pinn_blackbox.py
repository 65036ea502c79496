"""PINN from a simulator alone: Phi(x_i) by simulator calls, F, H, B by central differences (for the
pinning condition), and the residual Jacobian by forward differences with step 1e-5 (the paper's
MATLAB setting). Greedy over the problem's schedule by default; ``greedy=false`` trains on the whole
domain at once.
"""

from dataclasses import dataclass
from typing import ClassVar

from problems.base import ProblemBase
from solvers.pinn import PinnSolver


@dataclass(frozen=True)
class PinnBlackBox(PinnSolver):
    greedy: bool = True

    name: ClassVar[str] = "pinn-blackbox"
    accepts: ClassVar[tuple[str, ...]] = ("black-box",)
    finite_difference_jacobian: ClassVar[bool] = True

    def default_schedule(self, problem: ProblemBase) -> tuple[float, ...]:
        return problem.greedy_schedule if self.greedy else (problem.domain_lower,)


SOLVERS = (PinnBlackBox,)
