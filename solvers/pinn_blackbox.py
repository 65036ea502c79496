"""PINN from a simulator alone: Phi(x_i) by simulator calls, F, H, B by central differences (for the
pinning condition), and the residual Jacobian by forward differences with step 1e-5 (the paper's
MATLAB setting). Greedy over the problem's schedule by default; ``greedy=false`` trains on the whole
domain at once.

``jacobian=exact`` differentiates the residual exactly instead: the residual depends on the parameters only
through the network, evaluated at the simulator's images Phi(x_i), which are constants of the stage, so
the exact Jacobian needs no derivative of the simulator (only dT/dx(0) does, by central differences).
"""

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar

from problems.base import ProblemBase
from solvers.pinn import PinnSolver, changed_settings
from suite.core.box import Box
from suite.core.errors import ConfigError
from suite.core.search import Tunable

JACOBIANS = ("finite-difference", "exact")


@dataclass(frozen=True)
class PinnBlackBox(PinnSolver):
    greedy: bool = True
    jacobian: str = "finite-difference"

    name: ClassVar[str] = "pinn-blackbox"
    title: ClassVar[str] = "PINN black-box (greedy)"
    accepts: ClassVar[tuple[str, ...]] = ("black-box",)
    option_help: ClassVar[Mapping[str, str]] = MappingProxyType(
        {
            "greedy": "train over the problem's nested domains (false: on the whole domain at once)",
            "jacobian": "finite-difference (the paper's MATLAB setting, step 1e-5) or exact (through the network)",
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.jacobian not in JACOBIANS:
            raise ConfigError(f"jacobian must be one of {', '.join(JACOBIANS)}; got {self.jacobian!r}")
        # J^T J of a finite-difference Jacobian is formed outside the kernel these two settings choose the
        # product of: they would enter the results' settings and change nothing
        changed = changed_settings(self, ("gram_product", "gram_row_multiple"))
        if self.finite_difference_jacobian() and changed:
            key = changed[0]
            raise ConfigError(
                f"{key}={getattr(self, key)} has no effect with jacobian=finite-difference (its J^T J is formed "
                f"outside the PINN kernel): leave {key} out or set jacobian=exact"
            )

    def finite_difference_jacobian(self) -> bool:
        return self.jacobian == "finite-difference"

    # max_iterations is per stage here (the paper's schedules have 18 and 19): a tenth of pinn-single's range
    search_space: ClassVar[Mapping[str, Tunable]] = MappingProxyType(
        {**PinnSolver.search_space, "max_iterations": Tunable(10, 300, log=True, integer=True)}
    )

    def default_schedule(self, problem: ProblemBase) -> tuple[Box, ...]:
        return problem.greedy_boxes if self.greedy else (problem.box,)


SOLVERS = (PinnBlackBox,)
