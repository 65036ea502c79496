"""Scoring a solution against the problem's closed-form T on the paper's test grid."""

from __future__ import annotations

import numpy as np

from problems.base import ProblemBase
from solvers.base import Solution
from suite.core.grids import TEST_POINTS_PER_AXIS, evaluation_grid
from suite.core.metrics import Summary, error_norms, metric_names


def score(problem: ProblemBase, solution: Solution, *, grid_size: int = TEST_POINTS_PER_AXIS) -> dict[str, float]:
    """The L1/L2/Linf norms per component of T_hat - T on the K^n Chebyshev grid (NaN where unusable)."""
    names = metric_names(problem.n)
    if not solution.status.usable or solution.T_hat is None or not problem.has_reference:
        return dict.fromkeys(names, float("nan"))
    points = evaluation_grid(problem.domain_lower, problem.n, grid_size)
    estimate = np.asarray(solution.T_hat(points), dtype=np.float64)
    if not np.all(np.isfinite(estimate)):
        return dict.fromkeys(names, float("nan"))
    return error_norms(estimate, problem.reference_T(points))


def summarize(records: list[dict[str, float]], names: list[str]) -> dict[str, dict[str, float]]:
    """{metric: {"median", "p5", "p95", "count"}} over the finite values of each metric."""
    return {name: vars(Summary.of([r.get(name, np.nan) for r in records])) for name in names}
