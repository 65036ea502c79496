"""The Levenberg-Marquardt optimizer's settings and results (solvers/levenberg_marquardt.py runs it): a module of
its own, free of numba and torch, so that the PINN solvers' settings are read without compiling anything."""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import ClassVar

import numpy as np

from suite.core.errors import ConfigError, require_integer


class StopReason(enum.Enum):
    STEP_TOLERANCE = "step tolerance"
    FUNCTION_TOLERANCE = "function tolerance"
    GRADIENT_TOLERANCE = "gradient tolerance"
    MAX_ITERATIONS = "iteration budget"
    MAX_EVALUATIONS = "function-evaluation budget"
    DAMPING_LIMIT = "damping limit"
    NON_FINITE = "non-finite residual"
    RUNNING = "running"
    # last: the compiled LM loop (solvers/levenberg_marquardt.py) takes the members above by their positions
    EARLY_STOPPING = "early stopping on the validation split"

    @property
    def converged(self) -> bool:
        return self in (
            StopReason.STEP_TOLERANCE,
            StopReason.FUNCTION_TOLERANCE,
            StopReason.GRADIENT_TOLERANCE,
            StopReason.EARLY_STOPPING,
        )


@dataclass(frozen=True)
class LMOptions:
    """The optimizer's settings; every PINN solver's own (its ``lm`` field, keys flattened for ``--set``)."""

    max_iterations: int = 50_000
    max_evaluations: int = 500_000
    xtol: float = 1e-12
    ftol: float = 0.0
    gtol: float = 0.0
    damping: str = "identity"
    # Nielsen's gain-ratio damping: at equal iterations it reaches ~100x lower loss than the
    # MATLAB-like multiplicative rule (damping_strategy=multiplicative, damping_initial=1e-2)
    damping_strategy: str = "nielsen"
    damping_initial: float = 1e-3
    damping_up: float = 10.0
    damping_down: float = 10.0
    damping_max: float = 1e16

    option_help: ClassVar[Mapping[str, str]] = MappingProxyType(
        {
            "max_iterations": "LM iterations per stage at most (a stage that ends there is status 'budget')",
            "max_evaluations": "residual evaluations per stage at most (one per Jacobian, exact or not)",
            "xtol": "stop when the step is below xtol (sqrt(eps) + |theta|), MATLAB's StepTolerance (0: off)",
            "ftol": "stop on an accepted step whose relative loss decrease is below ftol (0: off)",
            "gtol": "stop when |J^T r|_inf < gtol (0: off)",
            "damping": "the damping matrix: identity (MATLAB's), marquardt (diag J^T J), minpack (its running max)",
            "damping_strategy": "nielsen (gain ratio, Nielsen 1999) or multiplicative (MATLAB-like)",
            "damping_initial": "the first damping lambda (nielsen: times max diag J^T J)",
            "damping_up": "multiplicative only: lambda *= damping_up after a rejected step",
            "damping_down": "multiplicative only: lambda /= damping_down after an accepted step",
            "damping_max": "stop when lambda exceeds it (no descent left at working precision)",
        }
    )

    def __post_init__(self) -> None:
        for name in ("max_iterations", "max_evaluations"):
            require_integer(name, getattr(self, name))
        for name in ("xtol", "ftol", "gtol"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0 (0 switches the test off), got {value!r}")
        if self.damping not in ("identity", "marquardt", "minpack"):
            raise ConfigError(f"damping must be 'identity', 'marquardt' or 'minpack', got {self.damping!r}")
        if self.damping_strategy not in ("multiplicative", "nielsen"):
            raise ConfigError(f"damping_strategy must be 'multiplicative' or 'nielsen', got {self.damping_strategy!r}")
        for name, low in (("damping_initial", 0.0), ("damping_up", 1.0), ("damping_down", 1.0)):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > low):
                raise ConfigError(f"{name} must be a finite number > {low:g}, got {value!r}")
        defaults = {f.name: f.default for f in fields(LMOptions)}
        for name in ("damping_up", "damping_down"):  # nielsen grows lambda by its own factor, 2, 4, 8, ...
            if self.damping_strategy == "nielsen" and getattr(self, name) != defaults[name]:
                raise ConfigError(
                    f"{name}={getattr(self, name)!r} has no effect with damping_strategy=nielsen (its damping "
                    "follows the gain ratio): set damping_strategy=multiplicative, or leave it out"
                )
        if not (math.isfinite(self.damping_max) and self.damping_max > self.damping_initial):
            raise ConfigError(
                f"damping_max must be a finite number above damping_initial={self.damping_initial!r}, "
                f"got {self.damping_max!r}"
            )


# the loss curve keeps the loss after these many iterations (geometrically spaced), plus the first and the last
CURVE_POINTS = 10


@dataclass
class LMResult:
    theta: np.ndarray  # (S, P)
    loss: np.ndarray  # (S,) sum of squared residuals
    iterations: np.ndarray  # (S,)
    evaluations: np.ndarray  # (S,)
    reasons: list[StopReason]
    # the loss curve: (row, iterations done, loss then) triples, in iteration order per row (see loss_curve)
    curve_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    curve_iterations: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    curve_losses: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def loss_curve(self, row: int) -> list[tuple[int, float]]:
        """Row ``row``'s loss after 0 iterations, after each of the curve's iteration counts it reached, and at
        its end: (iterations, loss) pairs."""
        mine = self.curve_rows == row
        points = list(zip(self.curve_iterations[mine].tolist(), self.curve_losses[mine].tolist()))
        if not points or points[-1][0] != int(self.iterations[row]):
            points.append((int(self.iterations[row]), float(self.loss[row])))
        return points


def curve_iterations(max_iterations: int, points: int = CURVE_POINTS) -> np.ndarray:
    """The iteration counts at which the loss curve samples the loss: 0 and ``points`` geometrically spaced
    counts up to ``max_iterations`` (fewer where they round to the same integer)."""
    return np.unique(np.concatenate([[0], np.geomspace(1, max(max_iterations, 1), points).round()])).astype(np.int64)
