"""Taylor arithmetic against nested autodiff (an independent oracle) on the problems' own maps."""

import math

import numpy as np
import pytest
import torch

from problems import get_problem
from suite.core.taylor import Jet, basis


def autodiff_taylor(function, n: int, order: int) -> dict[tuple[int, ...], np.ndarray]:
    """Taylor coefficients d^alpha f(0) / alpha! by repeated torch.func.jacfwd."""
    derivatives = {}
    current = lambda v: function(v[None])[0]  # noqa: E731
    x0 = torch.zeros(n)
    tensors = [current(x0)]
    for _ in range(order):
        current = torch.func.jacfwd(current)
        tensors.append(current(x0))
    for alpha in basis(n, order).exponents:
        d = int(alpha.sum())
        index = tuple(i for i in range(n) for _ in range(alpha[i]))
        value = tensors[d][(Ellipsis, *index)] if d else tensors[0]
        derivatives[tuple(alpha)] = value.numpy() / np.prod([math.factorial(a) for a in alpha])
    return derivatives


@pytest.mark.parametrize("name", ["bp1", "bp2", "tri3"])
def test_jet_of_phi_matches_nested_autodiff(name):
    problem = get_problem(name)
    order = 4
    jet = problem.phi(Jet.variables(problem.n, order))
    oracle = autodiff_taylor(problem.phi, problem.n, order)
    monomials = basis(problem.n, order)
    for alpha, value in oracle.items():
        # both are float64 evaluations of the same derivatives; 1e-11 covers rounding of O(10) terms
        assert np.allclose(jet.coeffs[:, monomials.index[alpha]], value, atol=1e-11, rtol=1e-11), alpha


def test_elementary_series_match_known_expansions():
    x = Jet.variables(1, 8)[0]
    exp = torch.exp(x).coeffs
    assert np.allclose(exp, [1 / math.factorial(k) for k in range(9)], atol=1e-15)
    log = torch.log(1 + x).coeffs
    assert np.allclose(log, [0] + [(-1) ** (k + 1) / k for k in range(1, 9)], atol=1e-15)
    inverse = (1 / (1 - x)).coeffs
    assert np.allclose(inverse, np.ones(9), atol=1e-15)
    assert np.allclose((torch.sin(x) ** 2 + torch.cos(x) ** 2).coeffs, [1] + [0] * 8, atol=1e-15)


def test_unsupported_torch_function_is_named():
    with pytest.raises(TypeError, match="does not support torch.tanh"):
        torch.tanh(Jet.variables(2, 3)[0])
