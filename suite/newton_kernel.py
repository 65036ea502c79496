"""The observer's maps in compiled loops (numba): a trained network or a polynomial (the power series),
evaluated point by point with its Jacobian, and Newton's method for T(x) = z run to the end for each point
in one call.

The Newton iteration is ``suite.observer``'s, step for step (the same safeguards, in the same order), per
point instead of over a batch: the full Newton step; where it does not lower |T(x) - z|_2, the halved steps
1/2 .. 1/2^max_halvings, the first that lowers it; then steepest descent on |T(x) - z|^2 / 2 from length
|T(x) - z|_2 / |J^T r|_2, halved likewise; a point where none lowers it stops (stalled). The Newton step
solves J d = -r by Gaussian elimination with partial pivoting; where that meets a zero pivot or gives a
non-finite step, by the pseudo-inverse (numpy's rcond 1e-15) if J is finite. The batched numpy loop it
replaces spent ~1 ms of Python per call and iteration; here a point's whole solve costs microseconds.

A network's layout is the training kernel's (``solvers.pinn_kernel``): per layer W (out x in, row-major),
then the bias. Called on points, a network runs the training kernel's forward pass over all of them at once (its
vectorised exponential); inside Newton, where each point takes its own steps, it is evaluated point by point
with libm's exp, the same function to rounding, which the observer's tolerances (1e-6) do not see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from solvers.pinn_kernel import _layout, _outputs

NETWORK, POLYNOMIAL = 0, 1


@njit(cache=True, fastmath=False, error_model="numpy")
def _network_point(theta, layout, code, linear, x, value, jacobian, want_jacobian, h, h_next, D, D_next):
    """value = T(x) (n,) and, if asked, jacobian = dT/dx (n, n) of one network at one point; D holds d h / d x
    for the current layer's input h (layout: row 0 the sizes n, N_1, ..., n; row 1 each layer's offset)."""
    L = layout.shape[1] - 1
    n = layout[0, 0]
    for j in range(n):
        h[j] = x[j]
        for q in range(n):
            D[j, q] = 1.0 if j == q else 0.0
    for l in range(L):
        out_width, in_width, base = layout[0, l + 1], layout[0, l], layout[1, l]
        for i in range(out_width):
            a = theta[base + out_width * in_width + i]
            for j in range(in_width):
                a += theta[base + i * in_width + j] * h[j]
            if l < L - 1:
                if code == 0:
                    s = 1.0 / (1.0 + np.exp(-a))
                    slope = s * (1.0 - s)
                else:
                    s = np.tanh(a)
                    slope = 1.0 - s * s
                h_next[i] = s
            else:
                value[i] = a
                slope = 1.0
            if want_jacobian:
                for q in range(n):
                    d = 0.0
                    for j in range(in_width):
                        d += theta[base + i * in_width + j] * D[j, q]
                    if l < L - 1:
                        D_next[i, q] = slope * d
                    else:
                        jacobian[i, q] = d
        if l < L - 1:
            for i in range(out_width):
                h[i] = h_next[i]
                if want_jacobian:
                    for q in range(n):
                        D[i, q] = D_next[i, q]
    for i in range(n):
        for q in range(n):
            value[i] += linear[i, q] * x[q]
            if want_jacobian:
                jacobian[i, q] += linear[i, q]


@njit(cache=True, fastmath=False, error_model="numpy")
def _polynomial_point(coefficients, exponents, x, value, jacobian, want_jacobian, powers):
    """value = sum_m C[:, m] x^e_m and, if asked, its Jacobian, at one point (powers: scratch (n, max e + 1))."""
    M, n = exponents.shape
    top = powers.shape[1]
    for j in range(n):
        powers[j, 0] = 1.0
        for e in range(1, top):
            powers[j, e] = powers[j, e - 1] * x[j]
    for i in range(n):
        value[i] = 0.0
        if want_jacobian:
            for q in range(n):
                jacobian[i, q] = 0.0
    for m in range(M):
        monomial = 1.0
        for j in range(n):
            monomial *= powers[j, exponents[m, j]]
        for i in range(n):
            value[i] += coefficients[i, m] * monomial
        if not want_jacobian:
            continue
        for q in range(n):
            e = exponents[m, q]
            if e == 0:
                continue
            d = e * powers[q, e - 1]
            for j in range(n):
                if j != q:
                    d *= powers[j, exponents[m, j]]
            for i in range(n):
                jacobian[i, q] += coefficients[i, m] * d


@njit(cache=True, fastmath=False, error_model="numpy")
def _scratch(form):
    """Scratch arrays for one point's evaluation: (h, h_next, D, D_next) for a network, powers for a polynomial."""
    kind, _, _, _, integers = form
    if kind == NETWORK:
        width = 0
        for l in range(integers.shape[1]):
            width = max(width, integers[0, l])
        n = integers[0, 0]
        return np.zeros(width), np.zeros(width), np.zeros((width, n)), np.zeros((width, n)), np.zeros((1, 1))
    top = 0
    for m in range(integers.shape[0]):
        for j in range(integers.shape[1]):
            top = max(top, integers[m, j])
    return np.zeros(1), np.zeros(1), np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((integers.shape[1], top + 1))


@njit(cache=True, fastmath=False, error_model="numpy")
def _point(form, x, value, jacobian, want_jacobian, scratch):
    """T(x) and, if asked, its Jacobian at one point of the map form = (kind, code, reals, matrix, integers)."""
    kind, code, reals, matrix, integers = form
    h, h_next, D, D_next, powers = scratch
    if kind == NETWORK:
        _network_point(reals, integers, code, matrix, x, value, jacobian, want_jacobian, h, h_next, D, D_next)
    else:
        _polynomial_point(matrix, integers, x, value, jacobian, want_jacobian, powers)


@njit(cache=True, fastmath=False, error_model="numpy")
def _evaluate(form, X, values, jacobians, want_jacobian):
    """values (P, n) and, if asked, jacobians (P, n, n) at the points X (P, n)."""
    scratch = _scratch(form)
    n = X.shape[1]
    unused = np.zeros((n, n))
    for p in range(X.shape[0]):
        _point(form, X[p], values[p], jacobians[p] if want_jacobian else unused, want_jacobian, scratch)


@njit(cache=True, fastmath=False, error_model="numpy")
def _norms(form, x, z, value, jacobian, scratch):
    """(|T(x) - z|_inf, |T(x) - z|_2), both inf where the residual is not finite (or its square overflows);
    jacobian is left as it is."""
    _point(form, x, value, jacobian, False, scratch)
    worst, total = 0.0, 0.0
    for i in range(z.shape[0]):
        r = value[i] - z[i]
        worst = max(worst, abs(r))
        total += r * r
    merit = np.sqrt(total)
    if not np.isfinite(merit):
        return np.inf, np.inf
    return worst, merit


@njit(cache=True, fastmath=False, error_model="numpy")
def _newton_step(jacobian, r, step, lu, rhs) -> None:
    """step = -J^-1 r by Gaussian elimination with partial pivoting; by -pinv(J) r where that meets a zero pivot
    or gives a non-finite step; NaN where J is not finite."""
    n = r.shape[0]
    for i in range(n):
        rhs[i] = -r[i]
        for j in range(n):
            lu[i, j] = jacobian[i, j]
    regular = True
    for k in range(n):
        pivot = k
        for i in range(k + 1, n):
            if abs(lu[i, k]) > abs(lu[pivot, k]):
                pivot = i
        if lu[pivot, k] == 0.0 or not np.isfinite(lu[pivot, k]):
            regular = False
            break
        if pivot != k:
            for j in range(n):
                lu[k, j], lu[pivot, j] = lu[pivot, j], lu[k, j]
            rhs[k], rhs[pivot] = rhs[pivot], rhs[k]
        for i in range(k + 1, n):
            factor = lu[i, k] / lu[k, k]
            for j in range(k, n):
                lu[i, j] -= factor * lu[k, j]
            rhs[i] -= factor * rhs[k]
    if regular:
        for i in range(n - 1, -1, -1):
            total = rhs[i]
            for j in range(i + 1, n):
                total -= lu[i, j] * step[j]
            step[i] = total / lu[i, i]
        for i in range(n):
            if not np.isfinite(step[i]):
                regular = False
    if regular:
        return
    if not np.all(np.isfinite(jacobian)):
        step[:] = np.nan
        return
    inverse = np.linalg.pinv(np.ascontiguousarray(jacobian))
    for i in range(n):
        total = 0.0
        for j in range(n):
            total += inverse[i, j] * r[j]
        step[i] = -total


@njit(cache=True, fastmath=False, error_model="numpy")
def _backtrack(form, x, direction, first, last, target, current, trial, value, jacobian, scratch):
    """The first of x + 2^-k direction, k = first .. last, whose |T - z|_2 is below current, into trial: (found,
    its |T - z|_inf, its |T - z|_2)."""
    n = x.shape[0]
    for k in range(first, last + 1):
        scale = 0.5**k
        for i in range(n):
            trial[i] = x[i] + scale * direction[i]
        worst, merit = _norms(form, trial, target, value, jacobian, scratch)
        if merit < current:
            return True, worst, merit
    return False, np.inf, np.inf


@njit(cache=True, fastmath=False, error_model="numpy")
def _newton(
    form, z, x0, abs_tol, rel_tol, max_iterations, max_halvings,
    x_out, converged, iterations, residual, damped,
):  # fmt: skip
    """Newton for T(x) = z at every row of z (P, n) from x0 (P, n): the estimates in x_out, and per row whether
    |T(x) - z|_inf <= abs_tol + rel_tol |z|_inf, the iterations, that residual and the damped iterations."""
    P, n = z.shape
    scratch = _scratch(form)
    value = np.empty(n)
    jacobian = np.empty((n, n))
    r = np.empty(n)
    step = np.empty(n)
    trial = np.empty(n)
    direction = np.empty(n)
    lu = np.empty((n, n))
    rhs = np.empty(n)
    for p in range(P):
        x = x_out[p]
        target = z[p]
        for i in range(n):  # loops, not slice copies: numba's broadcast check compiles its error text
            x[i] = x0[p, i]
        tolerance = abs_tol + rel_tol * np.max(np.abs(target))  # NaN where z is: never met, as in the numpy loop
        worst, merit = _norms(form, x, target, value, jacobian, scratch)
        count, halved = 0, 0
        for _ in range(max_iterations):
            if worst <= tolerance:
                break
            _point(form, x, value, jacobian, True, scratch)
            for i in range(n):
                r[i] = value[i] - target[i]
            _newton_step(jacobian, r, step, lu, rhs)
            current = merit
            for i in range(n):
                trial[i] = x[i] + step[i]
            trial_worst, trial_merit = _norms(form, trial, target, value, jacobian, scratch)
            accepted = trial_merit < current
            if not accepted:  # the halved Newton steps 1/2 .. 1/2^max_halvings, then steepest descent
                accepted, trial_worst, trial_merit = _backtrack(
                    form, x, step, 1, max_halvings, target, current, trial, value, jacobian, scratch
                )
                if not accepted:  # on |T(x) - z|^2 / 2, from length |r|_2 / |J^T r|_2, halved likewise
                    size = 0.0
                    for j in range(n):
                        g = 0.0
                        for i in range(n):
                            g += jacobian[i, j] * r[i]
                        direction[j] = g
                        size += g * g
                    length = current / max(np.sqrt(size), 1e-300)
                    for j in range(n):
                        direction[j] = -length * direction[j]
                    accepted, trial_worst, trial_merit = _backtrack(
                        form, x, direction, 0, max_halvings - 1, target, current, trial, value, jacobian, scratch
                    )
                if accepted:
                    halved += 1
            count += 1
            if not accepted:
                break  # stalled: no step lowers the residual
            for i in range(n):
                x[i] = trial[i]
            worst, merit = trial_worst, trial_merit
        converged[p] = worst <= tolerance
        iterations[p] = count
        residual[p] = worst
        damped[p] = halved


@dataclass(frozen=True, eq=False)
class CompiledMap:
    """A map R^n -> R^n that compiled loops evaluate, differentiate and invert: a network (``of_network``: the
    parameters, the layout, the activation's code, the fixed linear part) or a polynomial (``of_polynomial``:
    coefficients (n, M) over integer exponents (M, n))."""

    kind: int
    code: int
    reals: np.ndarray
    matrix: np.ndarray
    integers: np.ndarray
    n: int

    @classmethod
    def of_network(cls, architecture, params: np.ndarray) -> CompiledMap:
        sizes, offsets, code, linear = _layout(architecture)
        layout = np.zeros((2, len(sizes)), dtype=np.int64)
        layout[0], layout[1, : len(offsets)] = sizes, offsets
        theta = np.ascontiguousarray(params, dtype=np.float64).ravel()
        if len(theta) != architecture.parameter_count:
            raise ValueError(f"a network of {architecture.parameter_count} parameters got {len(theta)}")
        return cls(NETWORK, int(code), theta, np.ascontiguousarray(linear, dtype=np.float64), layout, architecture.n)

    @classmethod
    def of_polynomial(cls, coefficients: np.ndarray, exponents: np.ndarray) -> CompiledMap:
        coefficients = np.ascontiguousarray(coefficients, dtype=np.float64)
        exponents = np.ascontiguousarray(exponents, dtype=np.int64)
        if coefficients.shape[1] != exponents.shape[0] or (exponents < 0).any():
            raise ValueError("a polynomial needs coefficients (n, M) over M rows of exponents >= 0")
        return cls(POLYNOMIAL, 0, np.zeros(1), coefficients, exponents, coefficients.shape[0])

    def __post_init__(self) -> None:
        # load (or compile) the loops now, not inside a caller's timing of its first inverse
        origin = np.zeros((1, self.n))
        self(origin)
        self.newton(origin, origin, 1.0, 1.0, 1, 1)

    @property
    def _form(self):
        return self.kind, self.code, self.reals, self.matrix, self.integers

    def _points(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(np.atleast_2d(np.asarray(x, dtype=np.float64)))
        if x.shape[1] != self.n:
            raise ValueError(f"points must have {self.n} coordinates, got {x.shape[1]}")
        return x

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = self._points(x)
        if self.kind == NETWORK:  # all points at once, layer by layer: the training kernel's vectorised forward
            layout = self.integers
            values = np.empty((1, self.n, len(x)))
            _outputs(self.reals[None], x, layout[0], layout[1, :-1], self.code, self.matrix, values)
            return values[0].T.copy()
        values = np.empty_like(x)
        _evaluate(self._form, x, values, np.zeros((1, 1, 1)), False)
        return values

    def values_and_jacobian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values (P, n) and J[p, i, j] = dT_i/dx_j (x_p) (P, n, n)."""
        x = self._points(x)
        values, jacobians = np.empty_like(x), np.empty((len(x), self.n, self.n))
        _evaluate(self._form, x, values, jacobians, True)
        return values, jacobians

    def newton(self, z: np.ndarray, x0: np.ndarray, abs_tol: float, rel_tol: float, max_iterations: int,
               max_halvings: int):  # fmt: skip
        """(x, converged, iterations, residual, damped) of Newton for T(x) = z from x0, every row of z (P, n)."""
        z = self._points(z)
        start = np.ascontiguousarray(np.broadcast_to(np.asarray(x0, dtype=np.float64), z.shape))
        P = len(z)
        x, residual = np.empty_like(z), np.empty(P)
        converged = np.empty(P, dtype=np.bool_)
        iterations, damped = np.empty(P, dtype=np.int64), np.empty(P, dtype=np.int64)
        _newton(
            self._form, z, start, float(abs_tol), float(rel_tol), int(max_iterations), int(max_halvings),
            x, converged, iterations, residual, damped,
        )  # fmt: skip
        return x, converged, iterations, residual, damped
