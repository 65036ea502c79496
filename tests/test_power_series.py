"""Power series against the Taylor coefficients of the closed-form T, computed independently by sympy."""

import math
import warnings

import numpy as np
import pytest
import sympy

from problems import get_problem
from solvers import build_solver
from solvers.power_series import IllConditionedDegreeWarning, solve_power_series
from suite.core.errors import ConfigError
from suite.evaluation import score

X1, X2, X3, t = sympy.symbols("x1 x2 x3 t")
CLOSED_FORMS = {  # written here by hand from the paper / the problem's docstring, not imported
    "bp1": [sympy.log(1 + X1 + X2), X2],
    "bp2": [X1 / (1 + X1) + sympy.Rational(9, 10) * X2, sympy.Rational(5, 2) * (X1 / (1 + X1) + X2)],
    "tri3": [X1, X2 + X1**2 / 2, sympy.log(1 + X2 + X3)],
}
ORDER = 10


def sympy_taylor(expression, variables, order: int) -> dict[tuple[int, ...], float]:
    scaled = expression.subs({v: t * v for v in variables}, simultaneous=True)
    series = sympy.series(scaled, t, 0, order + 1).removeO()
    polynomial = sympy.Poly(sympy.expand(series.subs(t, 1)), *variables)
    return {monomial: float(coefficient) for monomial, coefficient in polynomial.terms()}


@pytest.fixture(scope="module", params=["bp1", "bp2", "tri3"])
def series_and_reference(request):
    name = request.param
    problem = get_problem(name)
    variables = [X1, X2, X3][: problem.n]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedDegreeWarning)
        series = solve_power_series(problem, ORDER, digits=40)
    reference = [sympy_taylor(component, variables, ORDER) for component in CLOSED_FORMS[name]]
    return name, series, reference


def test_coefficients_equal_closed_form_taylor_to_1e_10(series_and_reference):
    # The recursion is degree by degree, so the order-10 solution holds every order <= 10's coefficients
    # (test_lower_orders_are_prefixes pins that). 40-digit arithmetic: errors ~1e-25 before the float cast.
    name, series, reference = series_and_reference
    for component, exact in enumerate(reference):
        for alpha in series.monomials.exponents:
            expected = exact.get(tuple(int(a) for a in alpha), 0.0)
            assert abs(series.coefficient(component, tuple(alpha)) - expected) <= 1e-10, (name, component, alpha)


def test_lower_orders_are_prefixes_of_higher_orders():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedDegreeWarning)
        high = solve_power_series(get_problem("bp2"), 8, digits=30)
        for order in (1, 3, 6):
            low = solve_power_series(get_problem("bp2"), order, digits=30)
            assert np.array_equal(low.coefficients, high.coefficients[:, : low.monomials.size])


def test_bp1_T2_is_exactly_x2():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedDegreeWarning)
        series = solve_power_series(get_problem("bp1"), ORDER, digits=40)
    expected = np.zeros(series.monomials.size)
    expected[series.monomials.index[(0, 1)]] = 1.0
    assert np.max(np.abs(series.coefficients[1] - expected)) <= 1e-20


def test_float64_order_6_accuracy_and_its_conditioning_limit():
    # float64 loses ~cond(degree 4) * eps ~ 3e-11 per unit at degree 4, amplified ~100x per degree above:
    # the order-6 coefficients are good to 1e-8 (measured 1.5e-9), not to 1e-10.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedDegreeWarning)
        fast = solve_power_series(get_problem("bp1"), 6)
        exact = solve_power_series(get_problem("bp1"), 6, digits=40)
    assert np.max(np.abs(fast.coefficients - exact.coefficients)) < 1e-8


def test_near_resonance_is_reported_and_warned():
    with pytest.warns(IllConditionedDegreeWarning, match="degree 4 .* smallest divisor 1.73e-04"):
        series = solve_power_series(get_problem("bp1"), 5)
    assert [r.degree for r in series.degrees] == [1, 2, 3, 4, 5]
    worst = min(series.degrees, key=lambda r: r.smallest_divisor)
    assert worst.degree == 4 and worst.condition_number > 1e5


def test_solver_scores_on_the_test_grid():
    problem = get_problem("bp1")
    (solution,) = build_solver("power-series", {"order": "6"}).solve(problem, [0])
    norms = score(problem, solution)
    # T2 = x2 is a polynomial: only float64 rounding is left; T1's truncation error is O(1) at the corner
    assert norms["T2_Linf"] < 1e-9
    assert 1.0 < norms["T1_Linf"] < 3.0
    # the truncated series of ln(1+s) at the Chebyshev corner s = 2 * min(node): sum_{k<=6} -|s|^k/k
    s = 2 * (-0.495 / 2 + 0.495 / 2 * math.cos(39 / 40 * math.pi))
    truncation = abs(math.log(1 + s) - sum((-1) ** (k + 1) * s**k / k for k in range(1, 7)))
    assert norms["T1_Linf"] == pytest.approx(truncation, rel=1e-6)


@pytest.mark.parametrize("order", ["0", "-3", "2.5", "x"])
def test_bad_order_is_refused(order):
    with pytest.raises(ConfigError, match="order"):
        build_solver("power-series", {"order": order})


def test_power_series_refuses_black_box_problems():
    solver = build_solver("power-series", {})
    with pytest.raises(ConfigError, match="does not accept black-box problems"):
        solver.solve(get_problem("bp1-bb"), [0])
