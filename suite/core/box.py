"""Boxes around the origin: a problem's domain, the nested domains of a greedy schedule, the grids on them.

A box is [lo_1, hi_1] x ... x [lo_n, hi_n] with lo_i <= 0 <= hi_i and lo_i < hi_i. The paper's domains are
the corner boxes [a, 0]^n (``Box.corner``); systems studied around an equilibrium usually live on symmetric
boxes such as [-0.8, 0.8]^2. A greedy schedule is a sequence of nested boxes ending at the domain, each entry
given as a scale s in (0, 1] (the domain shrunk towards the origin by s), as a box, or, for a corner domain, as
the lower corner a < 0 of [a, 0]^n (the paper's way of writing its schedules).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from suite.core.errors import ConfigError


def _number(value, what: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ConfigError(f"{what} must be finite, got {value!r}")
    return number


@dataclass(frozen=True)
class Box:
    """The box [lower_1, upper_1] x ... x [lower_n, upper_n], which contains the origin."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.lower) != len(self.upper) or not self.lower:
            raise ConfigError(f"a box needs one lower and one upper bound per axis; got {self.lower}, {self.upper}")
        object.__setattr__(self, "lower", tuple(_number(v, "a box's lower bound") for v in self.lower))
        object.__setattr__(self, "upper", tuple(_number(v, "a box's upper bound") for v in self.upper))
        for axis, (low, high) in enumerate(zip(self.lower, self.upper), start=1):
            if not low < high:
                raise ConfigError(f"the box {self.text()} is empty along axis {axis} ([{low:g}, {high:g}])")
            if not low <= 0 <= high:
                raise ConfigError(
                    f"the box {self.text()} does not contain the origin along axis {axis} ([{low:g}, {high:g}]): "
                    "the observer is designed around the equilibrium x = 0, so every domain must contain it"
                )

    @classmethod
    def corner(cls, a: float, n: int) -> Box:
        """[a, 0]^n, the paper's domains."""
        return cls((a,) * n, (0.0,) * n)

    @classmethod
    def of(cls, bounds, n: int, what: str = "domain") -> Box:
        """A box from per-axis (lo, hi) pairs (or a Box), refusing a wrong number of axes by name."""
        if isinstance(bounds, Box):
            box = bounds
        else:
            shape = f"{what} must be a sequence of (lower, upper) pairs, one per axis; got {bounds!r}"
            try:
                pairs = [tuple(pair) for pair in bounds]
            except TypeError:
                raise ConfigError(shape) from None
            if any(len(pair) != 2 for pair in pairs):
                raise ConfigError(shape)
            try:
                box = cls(tuple(low for low, _ in pairs), tuple(high for _, high in pairs))
            except ConfigError as error:
                raise ConfigError(f"{what}: {error}") from None
        if box.n != n:
            raise ConfigError(f"{what} {box.text()} has {box.n} axes, the state has n = {n}")
        return box

    @property
    def n(self) -> int:
        return len(self.lower)

    @property
    def widths(self) -> np.ndarray:
        return np.subtract(self.upper, self.lower)

    @property
    def corner_lower(self) -> float | None:
        """a where the box is [a, 0]^n, else None."""
        first = self.lower[0]
        if all(v == first for v in self.lower) and all(v == 0 for v in self.upper):
            return first
        return None

    def scaled(self, factor: float) -> Box:
        """The box shrunk (factor < 1) towards the origin: every bound times ``factor``."""
        return Box(tuple(factor * v for v in self.lower), tuple(factor * v for v in self.upper))

    def widened(self, margin: float) -> Box:
        """The box grown by ``margin`` of its width on every side (it still contains the origin)."""
        widths = self.widths
        return Box(
            tuple(float(v) for v in np.subtract(self.lower, margin * widths)),
            tuple(float(v) for v in np.add(self.upper, margin * widths)),
        )

    def contains(self, points: np.ndarray, slack: float = 0.0) -> np.ndarray:
        """Which of ``points`` (P, n) lie in the box, each side widened by ``slack`` of its width."""
        points = np.asarray(points, dtype=np.float64)
        margin = slack * self.widths
        with np.errstate(invalid="ignore"):  # a non-finite point is outside
            inside = (points >= np.subtract(self.lower, margin)) & (points <= np.add(self.upper, margin))
        return np.all(inside, axis=-1)

    def includes(self, other: Box) -> bool:
        """Whether ``other`` lies inside this box."""
        return all(a <= b for a, b in zip(self.lower, other.lower)) and all(
            a >= b for a, b in zip(self.upper, other.upper)
        )

    def isclose(self, other: Box) -> bool:
        return self.n == other.n and bool(
            np.allclose(self.lower, other.lower, rtol=1e-9, atol=1e-12)
            and np.allclose(self.upper, other.upper, rtol=1e-9, atol=1e-12)
        )

    def text(self) -> str:
        """``[-0.495, 0]^2`` for a cube, ``[-0.8, 0.8] x [-1, 1]`` otherwise."""
        sides = [f"[{low:g}, {high:g}]" for low, high in zip(self.lower, self.upper)]
        if len(set(sides)) == 1:
            return sides[0] + (f"^{self.n}" if self.n > 1 else "")
        return " x ".join(sides)

    def latex(self) -> str:
        """:meth:`text` in LaTeX math (without the dollars)."""
        return self.text().replace(" x ", r" \times ")

    def as_pairs(self) -> tuple[tuple[float, float], ...]:
        return tuple(zip(self.lower, self.upper))


def schedule_boxes(domain: Box, entries: Sequence, what: str = "schedule") -> tuple[Box, ...]:
    """The nested boxes a schedule's entries describe, checked: each a scale s in (0, 1] of the domain, a box
    ((lo, hi) per axis), or for a corner domain [a', 0]^n the lower corner a < 0 of [a, 0]^n; strictly growing,
    ending at the domain."""
    boxes = []
    for entry in entries:
        if isinstance(entry, Box) or (isinstance(entry, Sequence) and not isinstance(entry, str)):
            boxes.append(Box.of(entry, domain.n, f"{what} entry {entry!r}"))
            continue
        value = _number(entry, f"{what} entry")
        if value < 0:
            if domain.corner_lower is None:
                raise ConfigError(
                    f"{what} entry {value:g} is a lower corner a of [a, 0]^n, which only a domain [a, 0]^n takes; the "
                    f"domain is {domain.text()}: give scales in (0, 1] of the domain (e.g. 0.25,0.5,0.75,1) instead"
                )
            boxes.append(Box.corner(value, domain.n))
        elif 0 < value <= 1:
            boxes.append(domain if value == 1 else domain.scaled(value))
        else:
            raise ConfigError(
                f"{what} entry {value:g}: a scale of the domain must lie in (0, 1] (or, for a domain [a, 0]^n, a "
                "lower corner a < 0)"
            )
    if not boxes:
        return ()
    texts = ", ".join(box.text() for box in boxes)
    for earlier, later in zip(boxes, boxes[1:]):
        if not later.includes(earlier) or later.isclose(earlier):
            raise ConfigError(f"{what} must be nested (each box strictly inside the next), got {texts}")
    if not boxes[-1].isclose(domain):
        raise ConfigError(f"{what} must end at the domain {domain.text()}; it ends at {boxes[-1].text()}")
    return tuple(boxes)
