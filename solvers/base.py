"""The solver contract: a frozen dataclass of settings with ``solve(problem, seeds) -> [Solution]``."""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from problems.base import ProblemBase
from suite.core.errors import ConfigError

ArrayMap = Callable[[np.ndarray], np.ndarray]


class Status(enum.Enum):
    OK = "ok"
    NOT_CONVERGED = "not_converged"
    NON_FINITE = "non_finite"
    FAILED = "failed"

    @property
    def usable(self) -> bool:
        return self in (Status.OK, Status.NOT_CONVERGED)


@dataclass(frozen=True)
class Solution:
    """One solve's outcome. ``T_hat`` maps (P, n) points to (P, n); failures carry a message instead."""

    seed: int | None
    status: Status
    T_hat: ArrayMap | None = field(default=None, repr=False)
    message: str = ""
    stats: dict[str, Any] = field(default_factory=dict)
    parameters: np.ndarray | None = field(default=None, repr=False)


class Solver(ABC):
    """Subclasses are frozen dataclasses; their fields are the solver's settings (validated on build)."""

    name: ClassVar[str]
    stochastic: ClassVar[bool] = False
    accepts: ClassVar[tuple[str, ...]] = ("model",)

    def check_problem(self, problem: ProblemBase) -> None:
        if problem.kind not in self.accepts:
            raise ConfigError(
                f"solver {self.name!r} does not accept {problem.kind} problems such as {problem.name!r}; "
                f"it accepts: {', '.join(self.accepts)}"
            )

    @abstractmethod
    def solve(self, problem: ProblemBase, seeds: Sequence[int]) -> list[Solution]:
        """One Solution per seed (deterministic solvers return the same map for every seed)."""
