"""The solver contract: a frozen dataclass of settings with ``solve(problem, seeds) -> [Solution]``."""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from problems.base import ProblemBase
from solvers.network import NetworkMap
from suite.core.errors import ConfigError

if TYPE_CHECKING:
    import torch

ArrayMap = Callable[[np.ndarray], np.ndarray]


@runtime_checkable
class DifferentiableMap(Protocol):
    """A T_hat that also evaluates on torch tensors, differentiably (the observer's Newton takes its Jacobian
    by autograd): the power series' polynomial and the PINNs' networks are; a plain ArrayMap is not."""

    def __call__(self, x: np.ndarray) -> np.ndarray: ...

    def torch(self, x: torch.Tensor) -> torch.Tensor: ...


class Status(enum.Enum):
    """What became of one repeat. ``budget`` is not a failure: the optimizer used the iteration or evaluation
    budget it was given (every repeat of a fixed-budget protocol such as the paper's ends so) and the result
    is scored like any other; ``non_finite`` and ``failed`` carry no usable map."""

    OK = "ok"
    BUDGET = "budget"
    NON_FINITE = "non_finite"
    FAILED = "failed"

    @property
    def usable(self) -> bool:
        return self in (Status.OK, Status.BUDGET)


USABLE_STATUSES = tuple(status.value for status in Status if status.usable)
# stored by earlier versions, read as today's value (suite.store translates on every read)
LEGACY_STATUSES = {"not_converged": Status.BUDGET.value}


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
    title: ClassVar[str] = ""  # how tables and figures name it ("PINN greedy"); the name where empty
    # its column in reference/paper_tables.json (problems -> problem -> column), if the paper has one
    paper_column: ClassVar[str | None] = None
    stochastic: ClassVar[bool] = False
    accepts: ClassVar[tuple[str, ...]] = ("model",)
    # repeats the runner hands one solve() at most (a deterministic solver solves once for all repeats)
    batch_size: ClassVar[int] = 16
    # the cheapest settings it runs with (--set text), for the contract checks' smoke solves (`obsbench check`):
    # they check behaviour, not accuracy
    smoke_settings: ClassVar[Mapping[str, str]] = MappingProxyType({})
    # a line per --set option saying what it does (`obsbench solvers` prints them), merged along the class's
    # bases and its option groups (suite.core.config.describe)
    option_help: ClassVar[Mapping[str, str]] = MappingProxyType({})
    # settings it inherits but takes no account of, with why: `obsbench solvers` leaves them out and --set refuses
    # them (set, they would change nothing but the experiment's identity)
    unused_settings: ClassVar[Mapping[str, str]] = MappingProxyType({})
    # the settings `obsbench tune` searches and their ranges (suite.core.search.Tunable), beside the options
    search_space: ClassVar[Mapping[str, Any]] = MappingProxyType({})

    @classmethod
    def display_title(cls) -> str:
        return cls.title or cls.name

    def network_architecture(self, problem: ProblemBase):
        """The network whose parameters this solver stores per repeat (solvers.network.Architecture), or None
        for a solver that trains none: the store exports the networks of solvers that have one."""
        return None

    def load_map(self, problem: ProblemBase, parameters: np.ndarray) -> DifferentiableMap:
        """The map one stored repeat describes (its ``parameters`` column, as ``Solution.parameters`` was
        flattened), without solving again: the pipeline's observer and figures read stored maps this way.
        The default rebuilds the solver's network; a solver that stores another kind of map overrides it."""
        architecture = self.network_architecture(problem)
        if architecture is None:
            raise ConfigError(f"solver {self.name!r} stores no map that can be loaded back")
        values = np.array(parameters, dtype=np.float64).ravel()  # a copy: a store column may be read-only
        if values.size != architecture.parameter_count:
            raise ConfigError(
                f"solver {self.name!r} on {problem.name!r}: stored parameters have {values.size} values, its network "
                f"takes {architecture.parameter_count}: the store belongs to other settings"
            )
        return NetworkMap(architecture, values)

    def validate(self, problem: ProblemBase) -> None:
        """Every refusal that needs the problem, before any work; subclasses add theirs to this one."""
        self.check_problem(problem)

    def check_problem(self, problem: ProblemBase) -> None:
        if problem.kind not in self.accepts:
            raise ConfigError(
                f"solver {self.name!r} does not accept {problem.kind} problems such as {problem.name!r}; "
                f"it accepts: {', '.join(self.accepts)}"
            )

    @abstractmethod
    def solve(self, problem: ProblemBase, seeds: Sequence[int]) -> list[Solution]:
        """One Solution per seed (deterministic solvers return the same map for every seed)."""
