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


def test_the_jet_namespace_and_torch_functions_expand_alike():
    from suite.core.arrays import array_namespace

    x = Jet.variables(2, 6)
    xp = array_namespace(x)
    by_namespace = xp.stack([xp.exp(x[0]) * xp.sqrt(1 + x[1]), xp.sin(x[0] - x[1]) / (2 + xp.cos(x[1]))], axis=-1)
    by_torch = torch.stack([torch.exp(x[0]) * torch.sqrt(1 + x[1]), torch.sin(x[0] - x[1]) / (2 + torch.cos(x[1]))])
    assert np.array_equal(by_namespace.coeffs, by_torch.coeffs)  # the same jet arithmetic behind both
    # numpy scalars defer to the jet (a numpy scalar times a jet is a jet, not an object array of jets)
    assert isinstance(np.float64(2.0) * x[0], Jet) and isinstance(x[0] * np.float64(2.0), Jet)
    assert array_namespace(np.zeros(2)) is np and array_namespace(1.0, np.zeros(1)) is np


def test_an_unsupported_namespace_function_is_named_with_the_supported_ones():
    from suite.core.arrays import array_namespace

    x = Jet.variables(2, 3)
    with pytest.raises(AttributeError, match=r"does not support xp.tanh; write the problem with: .*exp.*sqrt"):
        array_namespace(x).tanh(x[0])
    with pytest.raises(TypeError, match="not an array"):
        array_namespace("x")
