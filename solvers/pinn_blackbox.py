"""PINN from a simulator alone: Phi(x_i) by simulator calls, F, H, B by central differences (for the
pinning condition), and the residual Jacobian by forward differences with step 1e-5 (the paper's
MATLAB setting). Greedy over the problem's schedule by default; ``greedy=false`` trains on the whole
domain at once.

``jacobian=exact`` differentiates the residual exactly instead: the residual depends on the parameters only
through the network, evaluated at the simulator's images Phi(x_i), which are constants of the stage, so
the exact Jacobian needs no derivative of the simulator (only dT/dx(0) does, by central differences).
"""

from dataclasses import dataclass
from typing import ClassVar

from problems.base import ProblemBase
from solvers.pinn import PinnSolver
from suite.core.errors import ConfigError

JACOBIANS = ("finite-difference", "exact")


@dataclass(frozen=True)
class PinnBlackBox(PinnSolver):
    greedy: bool = True
    jacobian: str = "finite-difference"

    name: ClassVar[str] = "pinn-blackbox"
    title: ClassVar[str] = "PINN black-box (greedy)"
    accepts: ClassVar[tuple[str, ...]] = ("black-box",)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.jacobian not in JACOBIANS:
            raise ConfigError(f"jacobian must be one of {', '.join(JACOBIANS)}; got {self.jacobian!r}")

    def finite_difference_jacobian(self) -> bool:
        return self.jacobian == "finite-difference"

    def default_schedule(self, problem: ProblemBase) -> tuple[float, ...]:
        return problem.greedy_schedule if self.greedy else (problem.domain_lower,)


SOLVERS = (PinnBlackBox,)
