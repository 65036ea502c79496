"""A solver's tunable settings (``Solver.search_space``): each a range or a list of choices, checked before any
tuning (``check_space``), sampled by ``obsbench tune`` (suite/tuning.py, Optuna)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from suite.core.errors import ConfigError


@dataclass(frozen=True)
class Tunable:
    """A setting's search range [low, high] (``log``: sampled on a log scale; ``integer``: whole numbers), or its
    ``choices`` (their ``--set`` text)."""

    low: float | None = None
    high: float | None = None
    log: bool = False
    integer: bool = False
    choices: tuple[str, ...] = ()

    def problem(self) -> str | None:
        """What is wrong with this range, or None."""
        if self.choices:
            if self.low is not None or self.high is not None:
                return "give choices or a range (low, high), not both"
            if len(set(map(str, self.choices))) != len(self.choices):
                return f"its choices repeat: {list(self.choices)}"
            return None
        if self.low is None or self.high is None:
            return "give a range (low, high) or choices"
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in (self.low, self.high)):
            return f"its range must be finite numbers, got ({self.low!r}, {self.high!r})"
        if not self.low < self.high:
            return f"its range needs low < high, got ({self.low!r}, {self.high!r})"
        if self.log and self.low <= 0:
            return f"a log-scale range needs low > 0, got low={self.low!r}"
        if self.integer and (self.low != int(self.low) or self.high != int(self.high)):
            return f"an integer range needs whole bounds, got ({self.low!r}, {self.high!r})"
        return None


def check_space(solver: str, space: Mapping[str, Tunable], options: set[str]) -> None:
    """Refuse a search space with a setting the solver does not take or a bad range, naming the setting."""
    if not space:
        raise ConfigError(f"solver {solver!r} declares no search space (search_space): it has nothing to tune")
    for key, tunable in space.items():
        if key not in options:
            raise ConfigError(
                f"solver {solver!r}: search_space names {key!r}, not one of its settings ({', '.join(sorted(options))})"
            )
        if not isinstance(tunable, Tunable):
            raise ConfigError(f"solver {solver!r}: search_space[{key!r}] must be a suite.core.search.Tunable")
        wrong = tunable.problem()
        if wrong:
            raise ConfigError(f"solver {solver!r}: search_space[{key!r}]: {wrong}")
