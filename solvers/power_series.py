"""Kazantzis-Kravaris power-series solution of T(Phi(x)) = A T(x) + b(h(x)), to any order and any n.

Write T = sum_d C_d m_d(x), with m_d the degree-d monomials and C_d an (n, #m_d) matrix, and let
Q[alpha, beta] be the coefficient of x^beta in Phi(x)^alpha (Taylor arithmetic on the problem's own
Phi). Since Phi(0) = 0, Phi^alpha starts at degree |alpha|, so the degree-N part of the equation is

    C_N P_N - A C_N = [b(h(x))]_N - sum_{d<N} C_d Q[d, N],        P_N = Q[N, N],

a Sylvester equation whose operator has eigenvalues prod k^m - lambda_j (|m| = N): the small
divisors of the non-resonance condition, which set each degree's conditioning.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from problems.base import ModelProblem, ProblemBase
from solvers.base import Solution, Solver, Status
from suite.core.errors import ConfigError, require_integer
from suite.core.lazy import lazy_module
from suite.core.linearization import RESONANCE_WARN, sylvester_operator
from suite.core.search import Tunable
from suite.core.taylor import Jet, MonomialBasis, basis, to_multiprecision

if TYPE_CHECKING:
    import torch

mpmath = lazy_module("mpmath")  # imported by a multiprecision solve (digits=...)


class IllConditionedDegreeWarning(UserWarning):
    """A degree of the power series is solved through a near-singular Sylvester operator."""


@dataclass(frozen=True)
class DegreeReport:
    degree: int
    smallest_divisor: float
    condition_number: float


@dataclass(frozen=True)
class PowerSeries:
    """T as a polynomial: ``coefficients`` (n, M) over ``monomials``."""

    coefficients: np.ndarray
    monomials: MonomialBasis
    degrees: tuple[DegreeReport, ...]
    digits: int | None = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.monomials.evaluate(np.atleast_2d(x)) @ self.coefficients.T

    def torch(self, x: torch.Tensor) -> torch.Tensor:
        """The same polynomial on torch tensors (P, n) -> (P, n), differentiable (used by the observer's Newton)."""
        import torch

        exponents = torch.as_tensor(self.monomials.exponents, dtype=torch.float64)
        powers = torch.prod(x.unsqueeze(-2) ** exponents, dim=-1)  # (P, M)
        return powers @ torch.as_tensor(self.coefficients, dtype=torch.float64).T

    def coefficient(self, component: int, alpha: tuple[int, ...]) -> float:
        return float(self.coefficients[component, self.monomials.index[tuple(alpha)]])


def _monomial_powers(phi: Jet, monomials: MonomialBasis) -> np.ndarray:
    """Q: row alpha holds the Taylor coefficients of Phi(x)^alpha, for every |alpha| <= order."""
    one = np.zeros(monomials.size)
    one[0] = 1.0
    jets = [Jet(one, monomials)]
    for alpha in monomials.exponents[1:]:
        i = int(np.flatnonzero(alpha)[0])
        parent = alpha.copy()
        parent[i] -= 1
        jets.append(jets[monomials.index[tuple(int(e) for e in parent)]] * phi[i])
    return np.stack([jet.coeffs for jet in jets])


def _solve_refined(operator, operator_float: np.ndarray, rhs, digits: int | None):
    """Solve operator @ v = rhs: LU in float64 (numpy's LAPACK gesv), refined with residuals in the working
    precision.

    Each refinement step shrinks the error by about cond * eps (2.6e5 * 1.1e-16 for bp1's worst
    degree), so a handful of steps reach ``digits`` digits.
    """
    solution = np.linalg.solve(operator_float, np.asarray(rhs, dtype=np.float64))
    if digits is None:
        return solution
    solution = to_multiprecision(solution)
    target = mpmath.mpf(10) ** (-digits)
    for _ in range(4 * digits):
        residual = rhs - operator @ solution
        size = max(abs(v) for v in residual) if len(residual) else 0
        if size <= target * max(1, max(abs(v) for v in rhs)):
            break
        solution = solution + to_multiprecision(np.linalg.solve(operator_float, residual.astype(np.float64)))
    return solution


def solve_power_series(
    problem: ModelProblem, order: int, *, digits: int | None = None, warn_below: float = RESONANCE_WARN
) -> PowerSeries:
    """Coefficients of T to total degree ``order``; ``digits`` runs the recursion in mpmath arithmetic.

    In float64 the recursion amplifies rounding by roughly |Q| / divisor per degree (bp1: divisor
    1.7e-4 at degree 4, ~1e-2 above), so coefficients carry errors ~1e-9 at order 6 and grow fast
    with the order; ``digits=40`` keeps them at the 1e-25 level to order 10.
    """
    if digits is None:
        return _solve(problem, order, None, warn_below)
    with mpmath.workdps(digits):
        return _solve(problem, order, digits, warn_below)


def _solve(problem: ModelProblem, order: int, digits: int | None, warn_below: float) -> PowerSeries:
    n = problem.n
    monomials = basis(n, order)
    x = Jet.variables(n, order, digits=digits)
    phi = problem.phi(x)
    forcing = problem.b(problem.h(x))
    if not isinstance(phi, Jet) or phi.shape != (n,):
        raise TypeError(f"problem {problem.name!r}: phi must return a state of shape (..., {n})")
    if np.any(np.abs(phi.constant.astype(float)) > 1e-12):
        raise ConfigError(f"problem {problem.name!r}: the origin must be an equilibrium (Phi(0) = {phi.constant})")
    Q = _monomial_powers(phi, monomials)
    A = problem.A if digits is None else to_multiprecision(problem.A)
    coefficients = np.zeros((n, monomials.size)) if digits is None else to_multiprecision(np.zeros((n, monomials.size)))
    reports = []
    for degree in range(1, order + 1):
        block = monomials.degree_slice(degree)
        P = Q[block, block]
        rhs = forcing.coeffs[:, block] - coefficients[:, : block.start] @ Q[: block.start, block]
        size = P.shape[0]
        operator = sylvester_operator(P, A)
        operator_float = operator.astype(float)
        solution = _solve_refined(operator, operator_float, rhs.reshape(-1, order="F"), digits)
        coefficients[:, block] = solution.reshape(n, size, order="F")
        divisor = float(np.min(np.abs(np.linalg.eigvals(operator_float))))
        reports.append(DegreeReport(degree, divisor, float(np.linalg.cond(operator_float))))
        if divisor < warn_below:
            warnings.warn(
                f"{problem.name}: degree {degree} of the power series has smallest divisor {divisor:.2e} "
                f"(condition number {reports[-1].condition_number:.2e}); its coefficients amplify errors",
                IllConditionedDegreeWarning,
                stacklevel=3,
            )
    return PowerSeries(coefficients.astype(np.float64), monomials, tuple(reports), digits)


@dataclass(frozen=True)
class PowerSeriesSolver(Solver):
    """Taylor polynomial of T to total degree ``order``, by the KK recursion."""

    order: int = 6
    digits: int | None = None
    warn_divisor: float = RESONANCE_WARN

    name: ClassVar[str] = "power-series"
    title: ClassVar[str] = "power series"
    paper_column: ClassVar[str | None] = "power_series_6"
    smoke_settings: ClassVar[Mapping[str, str]] = MappingProxyType({"order": "3"})
    search_space: ClassVar[Mapping[str, Tunable]] = MappingProxyType({"order": Tunable(2, 12, integer=True)})
    option_help: ClassVar[Mapping[str, str]] = MappingProxyType(
        {
            "order": "the total degree of the Taylor polynomial (the paper's: 6)",
            "digits": "solve the recursion in mpmath with this many digits (none: float64)",
            "warn_divisor": "warn when a divisor |lambda_A - lambda_F^alpha| is below it (0: never)",
        }
    )

    def __post_init__(self) -> None:
        require_integer("order", self.order, maximum=60, hint=" (the Taylor tables grow as order^(2n))")
        if self.digits is not None:
            require_integer("digits", self.digits, minimum=16, hint=" (mpmath precision) or None for float64")
        if not (math.isfinite(self.warn_divisor) and self.warn_divisor >= 0):
            raise ConfigError(
                f"warn_divisor must be a finite number >= 0 (warn when a divisor |lambda_A - lambda_F^alpha| is "
                f"smaller; 0: never), got {self.warn_divisor!r}"
            )

    def load_map(self, problem: ProblemBase, parameters: np.ndarray) -> PowerSeries:
        """The stored coefficients (n x M, flattened) as the polynomial; ``degrees`` is empty (no solve ran)."""
        monomials = basis(problem.n, self.order)
        values = np.array(parameters, dtype=np.float64).ravel()  # a copy: a store column may be read-only
        if values.size != problem.n * monomials.size:
            raise ConfigError(
                f"power series of order {self.order} on {problem.name!r}: stored coefficients have {values.size} "
                f"values, the polynomial takes {problem.n * monomials.size}: the store belongs to other settings"
            )
        return PowerSeries(values.reshape(problem.n, monomials.size), monomials, (), self.digits)

    def solve(self, problem: ProblemBase, seeds: Sequence[int]) -> list[Solution]:
        self.check_problem(problem)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", IllConditionedDegreeWarning)
            series = solve_power_series(problem, self.order, digits=self.digits, warn_below=self.warn_divisor)
        stats = {
            "order": self.order,
            "arithmetic": "float64" if self.digits is None else f"mpmath {self.digits} digits",
            "smallest_divisor": min(r.smallest_divisor for r in series.degrees),
            "worst_condition": max(r.condition_number for r in series.degrees),
            "degrees": [
                {"degree": r.degree, "smallest_divisor": r.smallest_divisor, "condition_number": r.condition_number}
                for r in series.degrees
            ],
            "warnings": [str(w.message) for w in caught],
        }
        return [
            Solution(seed=seed, status=Status.OK, T_hat=series, stats=stats, parameters=series.coefficients)
            for seed in (seeds or [None])
        ]


SOLVERS = (PowerSeriesSolver,)
