"""Point sets on the box [a, b]^n: the paper's equispaced training grid and Chebyshev test grid."""

from __future__ import annotations

import numpy as np

from suite.core.errors import ConfigError

TRAIN_POINTS_PER_AXIS = 15
TEST_POINTS_PER_AXIS = 20


def _require_size(name: str, size: int, minimum: int) -> None:
    if not isinstance(size, int | np.integer) or size < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {size!r}")


def tensor_grid(axis: np.ndarray, n: int) -> np.ndarray:
    """All points of axis^n as an (len(axis)^n, n) array, first coordinate slowest."""
    mesh = np.meshgrid(*([axis] * n), indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=-1)


def equispaced_grid(lower: float, upper: float, size: int, n: int) -> np.ndarray:
    _require_size("grid size", size, 2)
    return tensor_grid(np.linspace(lower, upper, size), n)


def chebyshev_nodes(lower: float, upper: float, size: int) -> np.ndarray:
    """The paper's eq. ``Cheby``: x_k = (a+b)/2 - (a-b)/2 cos((2k-1)/(2K) pi), k = 1..K (in (a, b))."""
    _require_size("grid size", size, 1)
    k = np.arange(1, size + 1)
    return (lower + upper) / 2 - (lower - upper) / 2 * np.cos((2 * k - 1) / (2 * size) * np.pi)


def chebyshev_grid(lower: float, upper: float, size: int, n: int) -> np.ndarray:
    return tensor_grid(chebyshev_nodes(lower, upper, size), n)


def lobatto_nodes(lower: float, upper: float, size: int) -> np.ndarray:
    """Chebyshev extrema x_k = (a+b)/2 - (b-a)/2 cos(k pi / (K-1)), k = 0..K-1: both ends included, clustered there."""
    _require_size("grid size", size, 2)
    k = np.arange(size)
    nodes = (lower + upper) / 2 - (upper - lower) / 2 * np.cos(k * np.pi / (size - 1))
    nodes[0], nodes[-1] = lower, upper
    return nodes


TRAINING_GRIDS = {
    # name: nodes on one axis; the paper trains on "equispaced"
    "equispaced": lambda lower, upper, size: np.linspace(lower, upper, size),
    "chebyshev": chebyshev_nodes,
    "lobatto": lobatto_nodes,
}


def training_grid(
    domain_lower: float, n: int, size: int = TRAIN_POINTS_PER_AXIS, kind: str = "equispaced"
) -> np.ndarray:
    if kind not in TRAINING_GRIDS:
        raise ConfigError(f"train_grid must be one of {', '.join(TRAINING_GRIDS)}; got {kind!r}")
    _require_size("grid size", size, 2)
    return tensor_grid(TRAINING_GRIDS[kind](domain_lower, 0.0, size), n)


def evaluation_grid(domain_lower: float, n: int, size: int = TEST_POINTS_PER_AXIS) -> np.ndarray:
    return chebyshev_grid(domain_lower, 0.0, size, n)
