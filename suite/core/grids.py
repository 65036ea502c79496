"""Point sets on a box (suite.core.box): the paper's equispaced training grid and Chebyshev test grid, per axis.

On the paper's corner boxes [a, 0]^n every axis has the same nodes, so these are the grids the paper uses,
bit for bit; on any other box each axis gets its own nodes on its own interval.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from suite.core.box import Box
from suite.core.errors import ConfigError

TRAIN_POINTS_PER_AXIS = 15
TEST_POINTS_PER_AXIS = 20


def _require_size(name: str, size: int, minimum: int) -> None:
    if not isinstance(size, int | np.integer) or size < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {size!r}")


def tensor_grid(axes: Sequence[np.ndarray]) -> np.ndarray:
    """All points of axes[0] x ... x axes[n-1] as a (prod len, n) array, first coordinate slowest."""
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=-1)


def equispaced_nodes(lower: float, upper: float, size: int) -> np.ndarray:
    _require_size("grid size", size, 2)
    return np.linspace(lower, upper, size)


def chebyshev_nodes(lower: float, upper: float, size: int) -> np.ndarray:
    """The paper's eq. ``Cheby``: x_k = (a+b)/2 - (a-b)/2 cos((2k-1)/(2K) pi), k = 1..K (in (a, b))."""
    _require_size("grid size", size, 1)
    k = np.arange(1, size + 1)
    return (lower + upper) / 2 - (lower - upper) / 2 * np.cos((2 * k - 1) / (2 * size) * np.pi)


def lobatto_nodes(lower: float, upper: float, size: int) -> np.ndarray:
    """Chebyshev extrema x_k = (a+b)/2 - (b-a)/2 cos(k pi / (K-1)), k = 0..K-1: both ends included, clustered there."""
    _require_size("grid size", size, 2)
    k = np.arange(size)
    nodes = (lower + upper) / 2 - (upper - lower) / 2 * np.cos(k * np.pi / (size - 1))
    nodes[0], nodes[-1] = lower, upper
    return nodes


Nodes = Callable[[float, float, int], np.ndarray]

TRAINING_GRIDS: dict[str, Nodes] = {
    # name: nodes on one axis; the paper trains on "equispaced"
    "equispaced": equispaced_nodes,
    "chebyshev": chebyshev_nodes,
    "lobatto": lobatto_nodes,
}


def box_grid(box: Box, size: int, nodes: Nodes) -> np.ndarray:
    """``nodes`` on each axis of ``box`` (``size`` per axis), as a tensor grid."""
    return tensor_grid([nodes(low, high, size) for low, high in zip(box.lower, box.upper)])


def equispaced_grid(box: Box, size: int) -> np.ndarray:
    return box_grid(box, size, equispaced_nodes)


def chebyshev_grid(box: Box, size: int) -> np.ndarray:
    return box_grid(box, size, chebyshev_nodes)


def training_grid(box: Box, size: int = TRAIN_POINTS_PER_AXIS, kind: str = "equispaced") -> np.ndarray:
    if kind not in TRAINING_GRIDS:
        raise ConfigError(f"train_grid must be one of {', '.join(TRAINING_GRIDS)}; got {kind!r}")
    _require_size("grid size", size, 2)
    return box_grid(box, size, TRAINING_GRIDS[kind])


def evaluation_grid(box: Box, size: int = TEST_POINTS_PER_AXIS) -> np.ndarray:
    """The paper's test grid: ``size`` Chebyshev nodes per axis (20 x 20 in 2-D)."""
    return chebyshev_grid(box, size)
