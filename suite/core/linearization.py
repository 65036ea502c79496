"""Linearization at the origin and the existence theorem's assumptions, as a readable report.

F = dPhi/dx(0), H = dh/dx(0), B = b'(0): for model problems the first-order coefficients of their maps'
Taylor jets (suite.core.taylor: exact derivatives in float64 arithmetic); by central differences
for black-box ones, with step s = eps^(1/3) ~ 6e-6, whose error is O(s^2 |f'''|/6 + eps |f| / s),
about 1e-10 for the paper's maps (|f'''| = O(1) near 0).

Checks (Kazantzis & Kravaris 2001, Theorem 1; Xiao et al. 2003 for the Siegel-type relaxation):
observability rank of (F, H); controllability of (A, B); F's spectrum in the Poincare domain
(0 < |k_i| < 1) or, failing that, the Siegel-type condition as this suite reads it: |lambda_j| < 1,
0 < |k_i| <= 1, and the relative divisors |prod k^m - lambda_j| / |prod k^m| bounded away from 0 up
to the checked order (for F invertible, the functional equation is then the contracting one
T(x) = A T(Phi^-1(x)) + ...); non-resonance |prod k_i^m_i - lambda_j| > 0 for 1 <= |m| <= N.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from suite.core.errors import AssumptionError, ConfigError, NonFiniteMapError
from suite.core.grids import TRAIN_POINTS_PER_AXIS, evaluation_grid, training_grid
from suite.core.taylor import Jet, JetNamespace

if TYPE_CHECKING:  # for the annotations only: the bottom layer imports nothing above it at run time
    from problems.base import ProblemBase

FD_STEP = float(np.finfo(np.float64).eps ** (1 / 3))
RANK_TOLERANCE = 1e-9
RESONANCE_REFUSE = 1e-10
RESONANCE_WARN = 1e-3
DEFAULT_CHECK_ORDER = 10


@dataclass(frozen=True)
class Linearization:
    F: np.ndarray
    H: np.ndarray  # (1, n)
    B: np.ndarray  # (n, 1)
    method: str


def _central_difference(function, x0: np.ndarray, step: float = FD_STEP) -> np.ndarray:
    columns = []
    for i in range(len(x0)):
        e = np.zeros_like(x0)
        e[i] = step
        columns.append((np.asarray(function(x0 + e)) - np.asarray(function(x0 - e))) / (2 * step))
    return np.stack(columns, axis=-1)


def _first_order(value: object, variables: int, shape: tuple[int, ...]) -> np.ndarray:
    """d value / d variables at 0 from a map's jet, shape (*shape, variables); zero where the map returned a
    constant that is not a jet."""
    if isinstance(value, Jet):
        return np.asarray(value.coeffs[..., value.basis.degree_slice(1)], dtype=np.float64).reshape(*shape, variables)
    return np.zeros((*shape, variables))


def linearize(problem: ProblemBase) -> Linearization:
    n = problem.n
    # by the problem's declared kind (problems/base.py): the jets of its maps, or differences of its simulator
    if problem.kind == "model":
        x = Jet.variables(n, 1)
        y = Jet.variables(1, 1)[0]
        try:
            F = _first_order(problem.phi(x), n, (n,))
            H = _first_order(problem.h(x), n, ()).reshape(1, n)
            B = _first_order(problem.b(y), 1, (n,))
        except (TypeError, AttributeError) as error:  # e.g. np.exp(jet): a map written with numpy's functions
            raise ConfigError(
                f"problem {problem.name!r}: its maps do not run on Taylor jets ({type(error).__name__}: {error}); "
                "write them with the namespace of their argument, xp = array_namespace(x) (problems.base), not "
                f"with numpy's own functions, and with what a jet supports: {', '.join(JetNamespace.supported())}"
            ) from None
        return Linearization(F=F, H=H, B=B, method="Taylor jets (exact first-order coefficients)")
    if problem.kind == "black-box":
        F = _central_difference(lambda v: problem.simulate(v[None])[0], np.zeros(n))
        H = _central_difference(lambda v: problem.measure(v[None]).reshape(-1), np.zeros(n)).reshape(1, n)
        B = _central_difference(lambda y: problem.b_numpy(y).reshape(-1), np.zeros(1)).reshape(n, 1)
        return Linearization(F=F, H=H, B=B, method=f"central differences, step {FD_STEP:.1e}")
    raise TypeError(f"cannot linearize {type(problem).__name__}")


def sylvester_solution(linear: Linearization, A: np.ndarray) -> np.ndarray:
    """dT/dx(0) = X solving X F - A X = B H (the paper's eq. ``pinning``), by Bartels-Stewart (scipy)."""
    import scipy.linalg  # here: the assumption report (every command that lists problems) does without it

    return scipy.linalg.solve_sylvester(-A, linear.F, linear.B @ linear.H)


def sylvester_by_kronecker(linear: Linearization, A: np.ndarray) -> np.ndarray:
    """The same X from the n^2 x n^2 system (F^T kron I - I kron A) vec(X) = vec(B H) (column-major vec), with
    numpy alone: the assumption report's, which must not cost scipy's import; it differs from
    sylvester_solution's in rounding only (the solvers' linear part is sylvester_solution's)."""
    n = len(A)
    operator = sylvester_operator(linear.F, A)
    return np.linalg.solve(operator, (linear.B @ linear.H).reshape(-1, order="F")).reshape(n, n, order="F")


def sylvester_operator(P: np.ndarray, A: np.ndarray) -> np.ndarray:
    """The matrix of C -> C P - A C (C with A's rows and P's columns) on column-major vec(C):
    P^T kron I - I kron A. Object arrays (mpmath entries) stay object arrays."""
    return np.kron(P.T, np.eye(len(A))) - np.kron(np.eye(len(P)), A)


@dataclass(frozen=True)
class Divisor:
    degree: int
    value: float
    multi_index: tuple[int, ...]
    target: int  # index j of A's eigenvalue


@dataclass(frozen=True)
class AssumptionReport:
    problem: str
    linearization: Linearization
    observability_singular_values: np.ndarray
    controllability_singular_values: np.ndarray
    eigenvalues_F: np.ndarray
    eigenvalues_A: np.ndarray
    spectrum_condition: str  # "Poincare", "Siegel-type" or "none"
    smallest_divisor: Divisor
    smallest_relative_divisor: Divisor
    divisors_by_degree: tuple[Divisor, ...]
    dT0: np.ndarray
    check_order: int
    warnings: tuple[str, ...] = field(default=())
    # why Phi, h or b(h) is not finite somewhere on the domain's test and training grids ("" where it is)
    domain_failure: str = ""

    @property
    def observable(self) -> bool:
        return bool(self.observability_singular_values.min() > RANK_TOLERANCE)

    @property
    def controllable(self) -> bool:
        return bool(self.controllability_singular_values.min() > RANK_TOLERANCE)

    @property
    def non_resonant(self) -> bool:
        return self.smallest_divisor.value > RESONANCE_REFUSE

    @property
    def schur_stable(self) -> bool:
        """Every eigenvalue of the design matrix A inside the unit circle: the observer error z - T(x) decays
        as A^t only then."""
        return bool(np.all(np.abs(self.eigenvalues_A) < 1))

    def failures(self) -> list[str]:
        out = [f"domain: {self.domain_failure}"] if self.domain_failure else []
        if not self.observable:
            out.append(
                f"observability: rank of [H; HF; ...] is below n = {len(self.eigenvalues_F)} "
                f"(smallest singular value {self.observability_singular_values.min():.3g})"
            )
        if not self.schur_stable:
            out.append(
                f"design matrix A: eigenvalues {_fmt(self.eigenvalues_A)} include |lambda| >= 1; the observer "
                "z(t+1) = A z + b(y) needs every |lambda(A)| < 1 (a Schur-stable A), or its error grows as A^t"
            )
        if not self.controllable:
            out.append(
                f"controllability of (A, B): smallest singular value of [B, AB, ...] is "
                f"{self.controllability_singular_values.min():.3g}; choose A or b so that (A, B) is controllable"
            )
        if self.spectrum_condition == "none":
            out.append(
                f"spectrum: F's eigenvalues {_fmt(self.eigenvalues_F)} are neither in the Poincare domain "
                "(0 < |k| < 1) nor admitted by the Siegel-type condition"
            )
        if not self.non_resonant:
            d = self.smallest_divisor
            out.append(
                f"non-resonance: |prod k^m - lambda_{d.target + 1}| = {d.value:.3g} at m = {d.multi_index} "
                f"(degree {d.degree}); choose A's eigenvalues away from products of F's"
            )
        return out

    def require(self) -> None:
        failures = self.failures()
        if failures:
            raise AssumptionError(f"problem {self.problem!r} is refused: " + "; ".join(failures))

    def text(self) -> str:
        lin = self.linearization
        d, r = self.smallest_divisor, self.smallest_relative_divisor
        lines = [
            f"problem {self.problem}: linearization by {lin.method}",
            f"  F = {_fmt(lin.F)}   H = {_fmt(lin.H)}   B = {_fmt(lin.B.ravel())}",
            f"  eig(F) = {_fmt(self.eigenvalues_F)}   eig(A) = {_fmt(self.eigenvalues_A)}",
            f"  observability of (F, H): {'yes' if self.observable else 'NO'} "
            f"(singular values {_fmt(self.observability_singular_values)})",
            f"  controllability of (A, B): {'yes' if self.controllable else 'NO'} "
            f"(singular values {_fmt(self.controllability_singular_values)})",
            f"  spectrum condition: {self.spectrum_condition}",
            f"  non-resonance to order {self.check_order}: smallest |prod k^m - lambda_j| = {d.value:.3g} "
            f"at m = {d.multi_index}, j = {d.target + 1} (degree {d.degree}); smallest relative "
            f"{r.value:.3g} at m = {r.multi_index}, j = {r.target + 1}",
            f"  dT/dx(0) (Sylvester) = {_fmt(self.dT0)}",
        ]
        lines += [f"  warning: {w}" for w in self.warnings]
        failures = self.failures()
        if failures:
            verdict = "REFUSED: " + "; ".join(failures)
        elif self.spectrum_condition != "Poincare":
            verdict = f"admitted by the {self.spectrum_condition} condition (the Poincare condition fails)"
        else:
            verdict = "admitted"
        if self.warnings and not failures:
            verdict += f", with {len(self.warnings)} warning{'s' if len(self.warnings) > 1 else ''} above"
        lines.append(f"  verdict: {verdict}")
        return "\n".join(lines)


def _fmt(value) -> str:
    array = np.asarray(value)
    if np.iscomplexobj(array) and np.allclose(array.imag, 0):
        array = array.real
    return np.array2string(array, precision=4, suppress_small=True, separator=", ").replace("\n", "")


def divisors(eig_F: np.ndarray, eig_A: np.ndarray, max_order: int) -> list[tuple[int, tuple, int, complex]]:
    """All (degree, m, j, prod k^m) for 1 <= |m| <= max_order."""
    n = len(eig_F)
    out = []
    for degree in range(1, max_order + 1):
        for combo in itertools.combinations_with_replacement(range(n), degree):
            m = tuple(combo.count(i) for i in range(n))
            product = complex(np.prod([eig_F[i] ** m[i] for i in range(n)]))
            for j in range(len(eig_A)):
                out.append((degree, m, j, product))
    return out


def check_assumptions(problem: ProblemBase, *, order: int = DEFAULT_CHECK_ORDER) -> AssumptionReport:
    linear = linearize(problem)
    n = problem.n
    A = problem.A
    F, H, B = linear.F, linear.H, linear.B
    observability = np.vstack([H @ np.linalg.matrix_power(F, k) for k in range(n)])
    controllability = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n)])
    eig_F = np.linalg.eigvals(F)
    eig_A = np.linalg.eigvals(A)

    all_divisors = divisors(eig_F, eig_A, order)
    absolute = [(abs(p - eig_A[j]), deg, m, j) for deg, m, j, p in all_divisors]
    relative = [(abs(p - eig_A[j]) / abs(p) if abs(p) > 0 else np.inf, deg, m, j) for deg, m, j, p in all_divisors]
    smallest = min(absolute)
    smallest_relative = min(relative)
    by_degree = []
    for degree in range(1, order + 1):
        best = min(a for a in absolute if a[1] == degree)
        by_degree.append(Divisor(degree, float(best[0]), best[2], best[3]))

    moduli = np.abs(eig_F)
    if np.all((moduli > 0) & (moduli < 1)):
        spectrum = "Poincare"
    elif (
        np.all((moduli > 0) & (moduli <= 1 + 1e-12))
        and np.all(np.abs(eig_A) < 1)
        and smallest_relative[0] > RESONANCE_REFUSE
    ):
        spectrum = "Siegel-type"
    else:
        spectrum = "none"

    warnings = []
    if smallest[0] < RESONANCE_WARN:
        warnings.append(
            f"near resonance: |prod k^m - lambda_{smallest[3] + 1}| = {smallest[0]:.2e} at m = {smallest[2]} "
            f"(degree {smallest[1]}); that degree of T is ill-conditioned"
        )
    if np.any(np.isclose(moduli, 1.0)):
        warnings.append("F has an eigenvalue on the unit circle: Poincare condition fails")

    try:
        dT0 = sylvester_by_kronecker(linear, A)
    except np.linalg.LinAlgError:
        dT0 = np.full((n, n), np.nan)
    # every solver is scored on the Chebyshev test grid and the PINNs train on grids that include the
    # domain's corners: the maps must be finite on both (the power series would otherwise be scored on NaN)
    grid = np.vstack([evaluation_grid(problem.box), training_grid(problem.box, TRAIN_POINTS_PER_AXIS)])
    try:
        problem.require_finite(grid, where="the domain's test and training grids")
        domain_failure = ""
    except NonFiniteMapError as error:
        domain_failure = str(error)
    return AssumptionReport(
        problem=problem.name,
        linearization=linear,
        observability_singular_values=np.linalg.svd(observability, compute_uv=False),
        controllability_singular_values=np.linalg.svd(controllability, compute_uv=False),
        eigenvalues_F=eig_F,
        eigenvalues_A=eig_A,
        spectrum_condition=spectrum,
        smallest_divisor=Divisor(smallest[1], float(smallest[0]), smallest[2], smallest[3]),
        smallest_relative_divisor=Divisor(
            smallest_relative[1], float(smallest_relative[0]), smallest_relative[2], smallest_relative[3]
        ),
        divisors_by_degree=tuple(by_degree),
        dT0=dT0,
        check_order=order,
        warnings=tuple(warnings),
        domain_failure=domain_failure,
    )
