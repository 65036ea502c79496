"""A solver from outside the package: T as a polynomial, fitted by linear least squares to the functional equation
(``obsbench run --plugin examples --solver polyfit ...``).

T_hat(x) = C p(x), with p(x) the monomials x^alpha of degrees 1..``degree`` (no constant: T_hat(0) = 0) and C an
n x M matrix. The equation T_hat(Phi(x_i)) - A T_hat(x_i) = b(h(x_i)) at the points x_i of an equispaced grid on
the domain is linear in C:

    C p(Phi(x_i)) - A C p(x_i) = b(h(x_i))   <=>   (p(Phi(x_i))^T kron I_n - p(x_i)^T kron A) vec(C) = b(h(x_i)),

solved in one least-squares call (ridge ``regularization`` times the identity, if > 0). It needs only Phi at the
grid points, so it takes black-box problems as well as model ones; it is deterministic (one map for every seed).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar

import numpy as np

from problems.base import ProblemBase
from solvers.base import Solution, Solver, Status
from suite.core.errors import ConfigError, require_integer
from suite.core.grids import equispaced_grid


def exponents(n: int, degree: int) -> np.ndarray:
    """The multi-indices alpha with 1 <= |alpha| <= degree, (M, n), by degree then lexicographically."""
    rows = [
        [combo.count(axis) for axis in range(n)]
        for total in range(1, degree + 1)
        for combo in itertools.combinations_with_replacement(range(n), total)
    ]
    return np.array(rows, dtype=np.int64)


class PolynomialMap:
    """x -> C p(x) on numpy arrays, and on torch tensors (differentiably: the observer's Newton steps use it)."""

    def __init__(self, powers: np.ndarray, coefficients: np.ndarray):
        self.powers = powers
        self.coefficients = coefficients  # (n, M)

    def monomials(self, x: np.ndarray) -> np.ndarray:
        return np.prod(np.asarray(x, dtype=np.float64)[..., None, :] ** self.powers, axis=-1)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.monomials(x) @ self.coefficients.T

    def torch(self, x: torch.Tensor) -> torch.Tensor:
        import torch  # here: loading the plug-in (obsbench solvers, runs) then costs no torch import

        powers = torch.as_tensor(self.powers, dtype=x.dtype)
        monomials = torch.prod(x[..., None, :] ** powers, dim=-1)
        return monomials @ torch.as_tensor(self.coefficients, dtype=x.dtype).T


@dataclass(frozen=True)
class PolynomialFit(Solver):
    degree: int = 5
    train_points: int = 15
    regularization: float = 0.0

    name: ClassVar[str] = "polyfit"
    title: ClassVar[str] = "polynomial least squares"
    accepts: ClassVar[tuple[str, ...]] = ("model", "black-box")
    smoke_settings: ClassVar[Mapping[str, str]] = MappingProxyType({"degree": "3", "train_points": "6"})

    def __post_init__(self) -> None:
        require_integer("degree", self.degree, maximum=12, hint=" (total degree of the polynomial)")
        require_integer("train_points", self.train_points, minimum=2, hint=" (grid points per axis)")
        if not (math.isfinite(self.regularization) and self.regularization >= 0):
            raise ConfigError(f"regularization must be a finite number >= 0, got {self.regularization!r}")

    def validate(self, problem: ProblemBase) -> None:
        super().validate(problem)
        unknowns = problem.n * len(exponents(problem.n, self.degree))
        equations = problem.n * self.train_points**problem.n
        if equations < unknowns:
            raise ConfigError(
                f"train_points={self.train_points} gives {equations} equations for {unknowns} coefficients "
                f"(degree {self.degree}): raise train_points or lower the degree"
            )

    def fit(self, problem: ProblemBase) -> tuple[np.ndarray, float]:
        """C (n, M) and the sum of squared residuals at the grid."""
        powers = exponents(problem.n, self.degree)
        basis = PolynomialMap(powers, np.zeros((problem.n, len(powers))))
        grid = equispaced_grid(problem.box, self.train_points)
        at_points, at_images = basis.monomials(grid), basis.monomials(problem.step(grid))
        forcing = problem.injection(problem.output(grid))  # (N, n)
        identity = np.eye(problem.n)
        # rows (point i, component j) of the equation, columns vec(C) in column-major (Fortran) order
        system = np.einsum("im,jk->ijmk", at_images, identity) - np.einsum("im,jk->ijmk", at_points, problem.A)
        system = system.reshape(len(grid) * problem.n, len(powers) * problem.n)
        target = forcing.reshape(-1)
        if self.regularization > 0:
            system = np.vstack([system, math.sqrt(self.regularization) * np.eye(system.shape[1])])
            target = np.concatenate([target, np.zeros(system.shape[1])])
        solution, *_ = np.linalg.lstsq(system, target, rcond=None)
        coefficients = solution.reshape(len(powers), problem.n).T
        residual = system[: len(grid) * problem.n] @ solution - forcing.reshape(-1)
        return coefficients, float(residual @ residual)

    def solve(self, problem: ProblemBase, seeds: Sequence[int]) -> list[Solution]:
        self.validate(problem)
        coefficients, loss = self.fit(problem)
        mapping = PolynomialMap(exponents(problem.n, self.degree), coefficients)
        ok = bool(np.all(np.isfinite(coefficients)))
        status = Status.OK if ok else Status.NON_FINITE
        stats = {"loss": loss, "iterations": 1}
        return [
            Solution(seed, status, mapping if ok else None, "least squares", dict(stats), coefficients.ravel())
            for seed in seeds
        ]

    def load_map(self, problem: ProblemBase, parameters: np.ndarray) -> PolynomialMap:
        powers = exponents(problem.n, self.degree)
        values = np.array(parameters, dtype=np.float64).ravel()
        if values.size != problem.n * len(powers):
            raise ConfigError(
                f"solver 'polyfit' on {problem.name!r}: stored parameters have {values.size} values, degree "
                f"{self.degree} takes {problem.n * len(powers)}: the store belongs to other settings"
            )
        return PolynomialMap(powers, values.reshape(problem.n, len(powers)))


SOLVERS = (PolynomialFit,)
