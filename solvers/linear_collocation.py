"""Linear collocation: T as a linear combination of fixed features, fitted by least squares to the functional
equation on a grid (``collocation-poly``: monomials; ``collocation-rf``: seeded random features).

T_hat(x) = C p(x), with p(x) (M features, p(0) = 0 so that T_hat(0) = 0) and C an n x M matrix. The equation
T_hat(Phi(x_i)) - A T_hat(x_i) = b(h(x_i)) at the grid points x_i is linear in C:

    C p(Phi(x_i)) - A C p(x_i) = b(h(x_i))   <=>   (p(Phi(x_i))^T kron I_n - p(x_i)^T kron A) vec(C) = b(h(x_i)),

with the PINNs' pin dT_hat/dx(0) = S (the Sylvester solution; weight ``w_jacobian``), C dp/dx(0) = S, as more
rows, solved in one least-squares call (ridge ``regularization`` times the identity, if > 0). The grid's equations
do not determine T in a rich basis: maps N with N(Phi(x)) = A N(x) that are smooth but not analytic at 0 (on a
linear system, homogeneous of degree log(rho_A) / log(rho_F)) fit them too, so random features can meet the
equation to rounding and miss T by 1e-3 (tests/test_linear_collocation.py). It needs only Phi at the grid points
(and its linearisation at 0), so it takes black-box problems as well as model ones. The monomials are
deterministic (one map for every seed); the random features p_k(x) = tanh(w_k . x + c_k) - tanh(c_k), w_k ~
N(0, (feature_scale / width)^2) per axis (width: the domain's along that axis), c_k ~ U(-2, 2), are drawn from
each repeat's seed.
"""

from __future__ import annotations

import itertools
import math
from abc import abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from problems.base import ProblemBase
from solvers.base import Solution, Solver, Status
from suite.core.errors import ConfigError, require_integer
from suite.core.grids import TRAINING_GRIDS, training_grid
from suite.core.linearization import linearize, sylvester_solution
from suite.core.search import Tunable

if TYPE_CHECKING:
    import torch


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
        import torch  # here: loading the solver (obsbench solvers, runs) then costs no torch import

        powers = torch.as_tensor(self.powers, dtype=x.dtype)
        monomials = torch.prod(x[..., None, :] ** powers, dim=-1)
        return monomials @ torch.as_tensor(self.coefficients, dtype=x.dtype).T


class RandomFeatureMap:
    """x -> C (tanh(W x + c) - tanh(c)) on numpy arrays and torch tensors."""

    def __init__(self, weights: np.ndarray, offsets: np.ndarray, coefficients: np.ndarray):
        self.weights, self.offsets, self.coefficients = weights, offsets, coefficients  # (M, n), (M,), (n, M)

    def monomials(self, x: np.ndarray) -> np.ndarray:
        return np.tanh(np.asarray(x, dtype=np.float64) @ self.weights.T + self.offsets) - np.tanh(self.offsets)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.monomials(x) @ self.coefficients.T

    def torch(self, x: torch.Tensor) -> torch.Tensor:
        import torch

        weights, offsets = (torch.as_tensor(a, dtype=x.dtype) for a in (self.weights, self.offsets))
        features = torch.tanh(x @ weights.T + offsets) - torch.tanh(offsets)
        return features @ torch.as_tensor(self.coefficients, dtype=x.dtype).T


@dataclass(frozen=True)
class LinearCollocation(Solver):
    """Least squares of the functional equation on a fixed basis (abstract: the registered solvers name it)."""

    train_points: int = 15
    train_grid: str = "equispaced"
    regularization: float = 0.0
    w_jacobian: float = 1.0

    accepts: ClassVar[tuple[str, ...]] = ("model", "black-box")
    option_help: ClassVar[Mapping[str, str]] = MappingProxyType(
        {
            "train_points": "collocation points per axis of the grid",
            "train_grid": "the grid's nodes per axis: equispaced, chebyshev or lobatto",
            "regularization": "ridge: this times |vec(C)|^2 added to the squared residuals (0: plain least squares)",
            "w_jacobian": "weight of dT_hat/dx(0) = dT/dx(0) (the Sylvester solution) among the equations (0: off)",
        }
    )

    def __post_init__(self) -> None:
        require_integer("train_points", self.train_points, minimum=2, hint=" (grid points per axis)")
        if self.train_grid not in TRAINING_GRIDS:
            raise ConfigError(f"train_grid must be one of {', '.join(TRAINING_GRIDS)}; got {self.train_grid!r}")
        for label in ("regularization", "w_jacobian"):
            value = getattr(self, label)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{label} must be a finite number >= 0, got {value!r}")

    @abstractmethod
    def feature_jacobian(self, basis) -> np.ndarray:
        """dp/dx(0), (M, n)."""

    @abstractmethod
    def feature_count(self, problem: ProblemBase) -> int:
        """M, the number of features."""

    @abstractmethod
    def basis(self, problem: ProblemBase, seed: int | None):
        """The features as a map with zero coefficients (its ``monomials`` evaluate them)."""

    @abstractmethod
    def with_coefficients(self, basis, coefficients: np.ndarray):
        """The map of ``basis`` with coefficients C (n, M)."""

    def validate(self, problem: ProblemBase) -> None:
        super().validate(problem)
        unknowns = problem.n * self.feature_count(problem)
        equations = problem.n * self.train_points**problem.n
        if equations < unknowns and self.regularization == 0:
            raise ConfigError(
                f"train_points={self.train_points} gives {equations} equations for {unknowns} coefficients: raise "
                "train_points, use fewer features, or give regularization > 0"
            )
        problem.require_finite(training_grid(problem.box, self.train_points, self.train_grid), where="the grid")

    def fit(self, problem: ProblemBase, basis) -> tuple[np.ndarray, float]:
        """C (n, M) and the sum of squared residuals at the grid."""
        grid = training_grid(problem.box, self.train_points, self.train_grid)
        at_points, at_images = basis.monomials(grid), basis.monomials(problem.step(grid))
        features = at_points.shape[1]
        forcing = problem.injection(problem.output(grid))  # (N, n)
        identity = np.eye(problem.n)
        # rows (point i, component j) of the equation, columns vec(C) in column-major (Fortran) order
        system = np.einsum("im,jk->ijmk", at_images, identity) - np.einsum("im,jk->ijmk", at_points, problem.A)
        system = system.reshape(len(grid) * problem.n, features * problem.n)
        target = forcing.reshape(-1)
        if self.w_jacobian > 0:  # rows (j, i) of C D - S = 0, D = dp/dx(0): the (i, j) entry is sum_m C[j, m] D[m, i]
            D = self.feature_jacobian(basis)
            S = sylvester_solution(linearize(problem), np.asarray(problem.A, dtype=np.float64))
            pin = np.einsum("mi,jk->ijmk", D, np.eye(problem.n)).reshape(problem.n**2, features * problem.n)
            system = np.vstack([system, math.sqrt(self.w_jacobian) * pin])
            target = np.concatenate([target, math.sqrt(self.w_jacobian) * S.T.reshape(-1)])
        if self.regularization > 0:
            system = np.vstack([system, math.sqrt(self.regularization) * np.eye(system.shape[1])])
            target = np.concatenate([target, np.zeros(system.shape[1])])
        solution, *_ = np.linalg.lstsq(system, target, rcond=None)
        coefficients = solution.reshape(features, problem.n).T
        residual = system[: len(grid) * problem.n] @ solution - forcing.reshape(-1)  # the equation's rows only
        return coefficients, float(residual @ residual)

    def solve_one(self, problem: ProblemBase, seed: int | None) -> Solution:
        basis = self.basis(problem, seed)
        coefficients, loss = self.fit(problem, basis)
        mapping = self.with_coefficients(basis, coefficients)
        ok = bool(np.all(np.isfinite(coefficients)))
        return Solution(
            seed, Status.OK if ok else Status.NON_FINITE, mapping if ok else None, "least squares",
            {"loss": loss, "iterations": 1}, self.stored(mapping),
        )  # fmt: skip

    @abstractmethod
    def stored(self, mapping) -> np.ndarray:
        """The flat parameters ``load_map`` turns back into ``mapping``."""

    def _size_error(self, problem: ProblemBase, got: int, wanted: int) -> ConfigError:
        return ConfigError(
            f"solver {self.name!r} on {problem.name!r}: stored parameters have {got} values, these settings take "
            f"{wanted}: the store belongs to other settings"
        )


@dataclass(frozen=True)
class PolynomialCollocation(LinearCollocation):
    degree: int = 5

    name: ClassVar[str] = "collocation-poly"
    title: ClassVar[str] = "polynomial collocation"
    smoke_settings: ClassVar[Mapping[str, str]] = MappingProxyType({"degree": "3", "train_points": "6"})
    option_help: ClassVar[Mapping[str, str]] = MappingProxyType({"degree": "the monomials' largest total degree"})
    search_space: ClassVar[Mapping[str, Tunable]] = MappingProxyType(
        {
            "degree": Tunable(2, 11, integer=True),
            "train_points": Tunable(8, 30, integer=True),
            "train_grid": Tunable(choices=("equispaced", "chebyshev", "lobatto")),
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        require_integer("degree", self.degree, maximum=12, hint=" (total degree of the polynomial)")

    def feature_count(self, problem: ProblemBase) -> int:
        return len(exponents(problem.n, self.degree))

    def feature_jacobian(self, basis: PolynomialMap) -> np.ndarray:
        return (basis.powers.sum(axis=1) == 1)[:, None] * basis.powers.astype(np.float64)  # x_i's row: e_i

    def basis(self, problem: ProblemBase, seed: int | None) -> PolynomialMap:
        powers = exponents(problem.n, self.degree)
        return PolynomialMap(powers, np.zeros((problem.n, len(powers))))

    def with_coefficients(self, basis: PolynomialMap, coefficients: np.ndarray) -> PolynomialMap:
        return PolynomialMap(basis.powers, coefficients)

    def stored(self, mapping: PolynomialMap) -> np.ndarray:
        return mapping.coefficients.ravel()

    def solve(self, problem: ProblemBase, seeds: Sequence[int]) -> list[Solution]:
        self.validate(problem)
        solution = self.solve_one(problem, None)
        return [Solution(seed, solution.status, solution.T_hat, solution.message, dict(solution.stats),
                         solution.parameters) for seed in seeds]  # fmt: skip

    def load_map(self, problem: ProblemBase, parameters: np.ndarray) -> PolynomialMap:
        powers = exponents(problem.n, self.degree)
        values = np.array(parameters, dtype=np.float64).ravel()
        if values.size != problem.n * len(powers):
            raise self._size_error(problem, values.size, problem.n * len(powers))
        return PolynomialMap(powers, values.reshape(problem.n, len(powers)))


@dataclass(frozen=True)
class RandomFeatureCollocation(LinearCollocation):
    features: int = 200
    feature_scale: float = 2.0
    train_points: int = 20
    regularization: float = 1e-12

    name: ClassVar[str] = "collocation-rf"
    title: ClassVar[str] = "random-feature collocation"
    stochastic: ClassVar[bool] = True
    smoke_settings: ClassVar[Mapping[str, str]] = MappingProxyType({"features": "10", "train_points": "6"})
    option_help: ClassVar[Mapping[str, str]] = MappingProxyType(
        {
            "features": "random tanh features (drawn from each repeat's seed)",
            "feature_scale": "the features' weights' standard deviation times the domain's width per axis",
        }
    )
    search_space: ClassVar[Mapping[str, Tunable]] = MappingProxyType(
        {
            "features": Tunable(20, 400, log=True, integer=True),
            "feature_scale": Tunable(0.2, 10.0, log=True),
            "regularization": Tunable(1e-14, 1e-4, log=True),
            "train_points": Tunable(10, 30, integer=True),
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        require_integer("features", self.features, maximum=20_000, hint=" (random features)")
        if not (math.isfinite(self.feature_scale) and self.feature_scale > 0):
            raise ConfigError(f"feature_scale must be a finite number > 0, got {self.feature_scale!r}")

    def feature_count(self, problem: ProblemBase) -> int:
        return self.features

    def feature_jacobian(self, basis: RandomFeatureMap) -> np.ndarray:
        return (1 - np.tanh(basis.offsets) ** 2)[:, None] * basis.weights

    def basis(self, problem: ProblemBase, seed: int | None) -> RandomFeatureMap:
        rng = np.random.default_rng(seed)
        weights = rng.standard_normal((self.features, problem.n)) * (self.feature_scale / problem.box.widths)
        offsets = rng.uniform(-2.0, 2.0, self.features)
        return RandomFeatureMap(weights, offsets, np.zeros((problem.n, self.features)))

    def with_coefficients(self, basis: RandomFeatureMap, coefficients: np.ndarray) -> RandomFeatureMap:
        return RandomFeatureMap(basis.weights, basis.offsets, coefficients)

    def stored(self, mapping: RandomFeatureMap) -> np.ndarray:
        return np.concatenate([mapping.weights.ravel(), mapping.offsets, mapping.coefficients.ravel()])

    def solve(self, problem: ProblemBase, seeds: Sequence[int]) -> list[Solution]:
        self.validate(problem)
        return [self.solve_one(problem, seed) for seed in seeds]

    def load_map(self, problem: ProblemBase, parameters: np.ndarray) -> RandomFeatureMap:
        n, M = problem.n, self.features
        values = np.array(parameters, dtype=np.float64).ravel()
        if values.size != M * n + M + n * M:
            raise self._size_error(problem, values.size, M * n + M + n * M)
        weights = values[: M * n].reshape(M, n)
        offsets = values[M * n : M * n + M]
        return RandomFeatureMap(weights, offsets, values[M * n + M :].reshape(n, M))


SOLVERS = (PolynomialCollocation, RandomFeatureCollocation)
