"""Scoring a solution: against the problem's closed-form T on the paper's test grid, and (for problems without
one) by the functional equation's residual from calls of the system's Phi."""

from __future__ import annotations

from collections.abc import Callable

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
    points = evaluation_grid(problem.box, grid_size)
    estimate = np.asarray(solution.T_hat(points), dtype=np.float64)
    if not np.all(np.isfinite(estimate)):
        return dict.fromkeys(names, float("nan"))
    return error_norms(estimate, problem.reference_T(points))


def summarize(records: list[dict[str, float]], names: list[str]) -> dict[str, dict[str, float]]:
    """{metric: {"median", "p5", "p95", "count"}} over the finite values of each metric."""
    return {name: vars(Summary.of([r.get(name, np.nan) for r in records])) for name in names}


def equation_residual(
    system: ProblemBase, T_hat: Callable, points: np.ndarray, images: np.ndarray | None = None
) -> np.ndarray:
    """T_hat(Phi(x)) - A T_hat(x) - b(h(x)) at ``points`` (P, n), Phi, h and b being ``system``'s (a simulator's
    for a black-box problem); ``images``: Phi(points) where the caller has them already (one simulator call
    serves every map)."""
    points = np.asarray(points, dtype=np.float64)
    images = system.step(points) if images is None else np.asarray(images, dtype=np.float64)
    with np.errstate(all="ignore"):
        return (
            np.asarray(T_hat(images), dtype=np.float64)
            - np.asarray(T_hat(points), dtype=np.float64) @ np.asarray(system.A, dtype=np.float64).T
            - system.injection(system.output(points))
        )


def residual_metric_names(n: int) -> list[str]:
    return [name.replace("T", "R", 1) for name in metric_names(n)]


def residual_norms(
    system: ProblemBase, T_hat: Callable, points: np.ndarray, images: np.ndarray | None = None
) -> dict[str, float]:
    """{"R1_L1", "R1_L2", "R1_Linf", ...}: the norms of each component of :func:`equation_residual` (NaN where
    it is not finite), in the sense of ``error_norms``. The exact T gives rounding only (tests/test_evaluation.py)."""
    residual = equation_residual(system, T_hat, points, images)
    names = residual_metric_names(system.n)
    if not np.all(np.isfinite(residual)):
        return dict.fromkeys(names, float("nan"))
    norms = error_norms(residual, np.zeros_like(residual))
    return {name.replace("T", "R", 1): value for name, value in norms.items()}


def residual_system(problem_name: str) -> ProblemBase:
    """The problem the residual is scored on: the registered black-box twin (its simulator) where there is one,
    so that a model form is judged against the system it approximates (duffing against duffing-bb's
    integrator); else the problem itself."""
    from problems import get_problem, problem_registry

    twins = [p for p in problem_registry().values() if p.model_form == problem_name and p.kind == "black-box"]
    return twins[0] if twins else get_problem(problem_name)
