"""The linear-collocation family (solvers/linear_collocation.py): least squares of the functional equation on a
fixed basis, checked against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from problems import get_problem
from problems.base import ModelProblem, array_namespace
from solvers import build_solver
from suite.core.errors import ConfigError
from suite.core.grids import evaluation_grid
from suite.core.linearization import linearize, sylvester_solution


def _phi(x):
    xp = array_namespace(x)
    return xp.stack([0.6 * x[..., 0] + 0.2 * x[..., 1], 0.7 * x[..., 1]], axis=-1)


def _b(y):
    xp = array_namespace(y)
    return xp.stack([y, 0.5 * y], axis=-1)


def _linear_problem() -> ModelProblem:
    """x+ = F x, y = x1, b(y) = (y, 0.5 y): T(x) = S x with S F - A S = B H (the Sylvester solution)."""
    return ModelProblem(
        name="linear2", description="a linear system", n=2, A=np.diag([0.3, 0.1]), domain=((-1, 1), (-1, 1)),
        phi=_phi, h=lambda x: x[..., 0], b=_b,
    )  # fmt: skip


@pytest.mark.parametrize("name", ["collocation-poly", "collocation-rf"])
def test_a_linear_system_s_T_is_recovered(name):
    problem = _linear_problem()
    S = sylvester_solution(linearize(problem), problem.A)
    settings = {"degree": "1"} if name == "collocation-poly" else {"features": "100", "feature_scale": "0.5"}
    solution = build_solver(name, settings).solve(problem, [7])[0]
    grid = evaluation_grid(problem.box)
    error = np.max(np.abs(solution.T_hat(grid) - grid @ S.T))
    # degree 1 spans T exactly: least squares to rounding (measured 1.6e-15). Random features do not: the grid's
    # equations also admit N with N(F x) = A N(x), homogeneous of degree log 0.3 / log 0.6 = 2.36 (twice
    # differentiable at 0, not analytic: the non-resonance theorem's uniqueness is among analytic maps), so 100
    # features meet the equation to a squared residual of 5e-12 and T only to 1.4e-3 (measured; 1e-2 allowed)
    assert error < (1e-12 if name == "collocation-poly" else 1e-2)


def test_random_features_are_drawn_from_the_seed_and_load_back_bit_for_bit():
    problem = get_problem("bp2")
    solver = build_solver("collocation-rf", {"features": "30"})
    first, again, other = solver.solve(problem, [1])[0], solver.solve(problem, [1])[0], solver.solve(problem, [2])[0]
    np.testing.assert_array_equal(first.parameters, again.parameters)
    assert not np.array_equal(first.parameters, other.parameters)
    loaded = solver.load_map(problem, first.parameters)
    grid = evaluation_grid(problem.box)
    np.testing.assert_array_equal(loaded(grid), first.T_hat(grid))
    with pytest.raises(ConfigError, match="stored parameters have 3 values"):
        solver.load_map(problem, np.zeros(3))


def test_an_underdetermined_fit_is_refused_with_the_fix():
    with pytest.raises(ConfigError, match=r"equations for .* coefficients: raise train_points"):
        build_solver("collocation-rf", {"features": "400", "train_points": "5", "regularization": "0"}).solve(
            get_problem("bp1"), [0]
        )
