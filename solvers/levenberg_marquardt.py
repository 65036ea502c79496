"""Levenberg-Marquardt for S independent least-squares problems at once.

Each problem s keeps its own damping, step acceptance and stopping. An iteration is three calls: a compiled
(numba) loop that solves every running problem's damped normal equations and proposes its trial point; the
caller's ``linearise`` at all trial points at once (residuals, J^T r, J^T J: for the PINN solvers one
compiled kernel and one batched matrix product, ``solvers.pinn_kernel``); a compiled loop that accepts or
rejects each step and updates damping and stopping. The Jacobian is taken at every trial point (most steps
are accepted; a rejected step's Jacobian is the work wasted). Each problem runs through the same compiled
code whatever its batch, so its numbers do not depend on the batch.

The step solves (J^T J + lambda D) d = -J^T r with D = I ("identity", MATLAB
lsqnonlin's default), D = diag(J^T J) ("marquardt") or D = the running maximum of diag(J^T J)
("minpack", MINPACK's column scaling). Damping updates:
  * "multiplicative": accepted step lambda /= damping_down, rejected lambda *= damping_up (MATLAB-like,
    lambda_0 = damping_initial);
  * "nielsen": with gain ratio rho = actual / predicted decrease, accepted (rho > 0) lambda *=
    max(1/3, 1 - (2 rho - 1)^3), rejected lambda *= nu, nu *= 2 (Nielsen 1999; Madsen, Nielsen &
    Tingleff, "Methods for non-linear least squares problems"), lambda_0 = damping_initial * max diag(J^T J).

Stopping, per problem: ||d|| < xtol (sqrt(eps) + ||theta||) (MATLAB's StepTolerance rule); an
accepted step whose relative loss decrease is below ftol; ||J^T r||_inf < gtol; the iteration or
function-evaluation budget; lambda above ``damping_max`` (no descent left at working precision).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from numba import njit

from solvers.lm_options import CURVE_POINTS, LMOptions, LMResult, StopReason, curve_iterations

__all__ = ["CURVE_POINTS", "LMOptions", "LMResult", "StopReason", "curve_iterations", "from_jacobian",
           "levenberg_marquardt"]  # fmt: skip

EPS = float(np.finfo(np.float64).eps)


# These take the parameters of some problems (K, P) and which problems they are (K row indices into theta0),
# so that per-problem data (e.g. targets) can be looked up: (K, P), (K,) -> ((K, R), (K, R, P)).
JacobianFn = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
# (K, P), (K,) -> (r (K, R), J^T r (K, P), J^T J (K, P, P))
NormalEquationsFn = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]

_REASONS = list(StopReason)
_CODE = {reason: index for index, reason in enumerate(_REASONS)}
RUNNING = _CODE[StopReason.RUNNING]
_GTOL, _FTOL, _XTOL = (
    _CODE[StopReason.GRADIENT_TOLERANCE],
    _CODE[StopReason.FUNCTION_TOLERANCE],
    _CODE[StopReason.STEP_TOLERANCE],
)
_MAXIT, _MAXEV = _CODE[StopReason.MAX_ITERATIONS], _CODE[StopReason.MAX_EVALUATIONS]
_DAMPING, _NONFINITE = _CODE[StopReason.DAMPING_LIMIT], _CODE[StopReason.NON_FINITE]


def from_jacobian(residual_and_jacobian: JacobianFn) -> NormalEquationsFn:
    """A ``linearise`` for :func:`levenberg_marquardt` from a function returning residuals and Jacobians."""

    def linearise(theta: torch.Tensor, rows: torch.Tensor):
        r, J = residual_and_jacobian(theta, rows)
        return (r, *_normal_equations(r, J))

    return linearise


def levenberg_marquardt(
    theta0: torch.Tensor,
    linearise: NormalEquationsFn,
    options: LMOptions,
    *,
    progress: Callable[[int], None] | None = None,
) -> LMResult:
    """Minimise ||r_s(theta_s)||^2 for every row s of theta0; rows never influence one another.

    ``linearise(theta (K, P), rows (K,))`` returns (r (K, R), J^T r (K, P), J^T J (K, P, P)) at the points
    (see :func:`from_jacobian` for a function that returns r and J)."""
    S, P = theta0.shape
    theta = np.array(theta0.numpy(), dtype=np.float64)
    iterations = np.zeros(S, dtype=np.int64)
    evaluations = np.ones(S, dtype=np.int64)
    reason = np.full(S, RUNNING, dtype=np.int64)
    r, g, N = linearise(torch.as_tensor(theta), torch.arange(S))
    r, gradient, normal = r.numpy(), np.array(g.numpy()), np.array(N.numpy())
    # row by row: numpy's einsum over a batch (S, R) sums a row in another order than over that row alone once R
    # exceeds its 8192-element buffer, which made a network depend on its batch (a regression of ~14000 rows)
    loss = np.array([np.einsum("r,r->", row, row) for row in r])
    scale = np.maximum(np.diagonal(normal, axis1=1, axis2=2), EPS).copy()
    nielsen = options.damping_strategy == "nielsen"
    damping = options.damping_initial * (scale.max(axis=1) if nielsen else np.ones(S))
    growth = np.full(S, 2.0)
    reason[~np.isfinite(loss)] = _NONFINITE
    scaling = {"identity": 0, "marquardt": 1, "minpack": 2}[options.damping]
    trial = np.empty_like(theta)
    step = np.empty_like(theta)
    proposed = np.empty(S, dtype=np.int64)
    sampled = np.zeros(options.max_iterations + 1, dtype=bool)
    sampled[curve_iterations(options.max_iterations)] = True
    curve = [(np.arange(S), np.zeros(S, dtype=np.int64), loss.copy())]
    # the compiled loops' arguments, grouped: per-problem state, counters, damping rule, stopping rule, buffers
    state = (theta, loss, gradient, normal, damping, growth, scale)
    counters = (iterations, evaluations, reason)
    rule = (scaling, nielsen, options.damping_up, options.damping_down, options.damping_max)
    stops = (options.gtol, options.xtol, options.ftol, options.max_iterations, options.max_evaluations)
    buffers = (proposed, trial, step)
    while True:
        count = _propose(state, counters, rule, stops, buffers)
        if count == 0:
            break
        rows = proposed[:count]
        r, g, N = linearise(torch.as_tensor(trial[:count]), torch.as_tensor(rows))
        _update(rows, r.numpy(), g.numpy(), N.numpy(), state, counters, rule, stops, buffers)
        done = iterations[rows]
        kept = sampled[np.minimum(done, options.max_iterations)]
        if kept.any():
            curve.append((rows[kept], done[kept], loss[rows[kept]]))
        if progress is not None:
            progress(int(np.sum(reason != RUNNING)))
    curve_rows, curve_done, curve_losses = (np.concatenate(column) for column in zip(*curve))
    return LMResult(
        theta, loss, iterations, evaluations, [_REASONS[code] for code in reason], curve_rows, curve_done, curve_losses
    )


@njit(cache=True, fastmath={"reassoc", "contract", "nsz"}, error_model="numpy")
def _dot(a, b, n):
    """sum_q a[q] b[q], q < n, vectorised: reassociation lets the compiler keep several partial sums (the same
    order for every problem and batch, so still reproducible)."""
    total = 0.0
    for q in range(n):
        total += a[q] * b[q]
    return total


@njit(cache=True, fastmath={"reassoc", "contract", "nsz"}, error_model="numpy")
def _dot4(L, i, j, sums):
    """sums[k] = sum_q L[i + k, q] L[j, q], q < j, k < 4: four of ``_dot``'s products that share L[j], each
    vectorised as ``_dot`` vectorises one (the same bits, measured; more rows at once do not keep them)."""
    a0 = a1 = a2 = a3 = 0.0
    for q in range(j):
        v = L[j, q]
        a0 += L[i, q] * v
        a1 += L[i + 1, q] * v
        a2 += L[i + 2, q] * v
        a3 += L[i + 3, q] * v
    sums[0], sums[1], sums[2], sums[3] = a0, a1, a2, a3


@njit(cache=True, fastmath=False, error_model="numpy")
def _cholesky_solve(normal, gradient, shift, L, y, step, sums) -> bool:
    """step = -(normal + diag(shift))^-1 gradient by Cholesky L L^T (left-looking: row dot products, four rows
    at a time against each earlier row, which loads it once for four: benchmarks/cholesky.py); False where the
    matrix is not numerically positive definite."""
    P = gradient.shape[0]
    for i0 in range(0, P, 4):
        block = min(4, P - i0)
        if block == 4:
            for j in range(i0):
                _dot4(L, i0, j, sums)
                for k in range(4):
                    L[i0 + k, j] = (normal[i0 + k, j] - sums[k]) / L[j, j]
        for i in range(i0, i0 + block):
            for j in range(i0 if block == 4 else 0, i + 1):
                value = normal[i, j] - _dot(L[i], L[j], j)
                if i == j:
                    value += shift[i]
                    if not value > 0.0:
                        return False
                    L[i, i] = np.sqrt(value)
                else:
                    L[i, j] = value / L[j, j]
    triangular_solves(L, gradient, y, step)
    return True


@njit(cache=True, fastmath=False, error_model="numpy")
def triangular_solves(L, gradient, y, step) -> None:
    """step = -(L L^T)^-1 gradient: L y = -gradient forward (row dot products), then L^T step = y backward."""
    P = gradient.shape[0]
    for i in range(P):
        y[i] = (-gradient[i] - _dot(L[i], y, i)) / L[i, i]
    for i in range(P):
        step[i] = y[i]
    for i in range(P - 1, -1, -1):
        step[i] /= L[i, i]
        value = step[i]
        for q in range(i):
            step[q] -= L[i, q] * value


@njit(cache=True, fastmath=False, error_model="numpy")
def _propose(state, counters, rule, stops, buffers):
    """For every running problem: the gradient test, then the damped step (the damping raised until the damped
    matrix is positive definite) and its trial point, compacted into proposed/trial/step. Returns how many."""
    theta, _, gradient, normal, damping, growth, scale = state
    reason = counters[2]
    scaling, nielsen, damping_up, _, damping_max = rule
    gtol = stops[0]
    proposed, trial, step = buffers
    S, P = theta.shape
    U = np.empty((P, P))
    y = np.empty(P)
    shift = np.empty(P)
    sums = np.empty(4)
    count = 0
    for s in range(S):
        if reason[s] != RUNNING:
            continue
        if gtol > 0:
            largest = 0.0
            for p in range(P):
                largest = max(largest, abs(gradient[s, p]))
            if largest < gtol:
                reason[s] = _GTOL
                continue
        while True:
            for p in range(P):
                shift[p] = damping[s] * (1.0 if scaling == 0 else scale[s, p])
            if _cholesky_solve(normal[s], gradient[s], shift, U, y, step[count], sums):
                break
            if nielsen:
                damping[s] *= growth[s]
                growth[s] *= 2.0
            else:
                damping[s] *= damping_up
            if damping[s] > damping_max:
                reason[s] = _DAMPING
                break
        if reason[s] != RUNNING:
            continue
        for p in range(P):
            trial[count, p] = theta[s, p] + step[count, p]
        proposed[count] = s
        count += 1
    return count


@njit(cache=True, fastmath=False, error_model="numpy")
def _update(rows, r, g, N, state, counters, rule, stops, buffers):
    """Accept or reject each proposed step, update its damping (multiplicative, or Nielsen's gain-ratio rule)
    and its stopping, in the order: function tolerance (accepted), damping limit (rejected), step tolerance,
    iteration budget, evaluation budget."""
    theta, loss, gradient, normal, damping, growth, scale = state
    iterations, evaluations, reason = counters
    scaling, nielsen, damping_up, damping_down, damping_max = rule
    _, xtol, ftol, max_iterations, max_evaluations = stops
    trial, step = buffers[1], buffers[2]
    P = theta.shape[1]
    R = r.shape[1]
    root_eps = np.sqrt(EPS)
    for k in range(rows.shape[0]):
        s = rows[k]
        trial_loss = 0.0
        for i in range(R):
            trial_loss += r[k, i] * r[k, i]
        iterations[s] += 1
        evaluations[s] += 1
        old = loss[s]
        accepted = np.isfinite(trial_loss) and trial_loss < old
        lam = damping[s]
        # predicted decrease of ||r + J d||^2: d^T N d + 2 lambda d^T D d = lambda d^T D d - g^T d,
        # since (N + lambda D) d = -g
        scaled, slope, step_norm, theta_norm = 0.0, 0.0, 0.0, 0.0
        for p in range(P):
            d = step[k, p]
            scaled += d * d * (1.0 if scaling == 0 else scale[s, p])
            slope += gradient[s, p] * d
            step_norm += d * d
            theta_norm += theta[s, p] * theta[s, p]
        step_norm, theta_norm = np.sqrt(step_norm), np.sqrt(theta_norm)
        predicted = lam * scaled - slope
        if accepted:
            if nielsen:
                gain = (old - trial_loss) / max(predicted, EPS * EPS)
                damping[s] = lam * max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
                growth[s] = 2.0
            else:
                damping[s] = lam / damping_down
            if ftol > 0 and old - trial_loss <= ftol * old:
                reason[s] = _FTOL
            loss[s] = trial_loss
            for p in range(P):
                theta[s, p] = trial[k, p]
                gradient[s, p] = g[k, p]
                for q in range(p + 1):  # the lower triangle: all the Cholesky factorisation reads
                    normal[s, p, q] = N[k, p, q]
                fresh = max(N[k, p, p], EPS)
                scale[s, p] = max(scale[s, p], fresh) if scaling == 2 else fresh
        else:
            if nielsen:
                damping[s] = lam * growth[s]
                growth[s] *= 2.0
            else:
                damping[s] = lam * damping_up
            if damping[s] > damping_max:
                reason[s] = _DAMPING
        if reason[s] == RUNNING:
            if step_norm < xtol * (root_eps + theta_norm):
                reason[s] = _XTOL
            elif iterations[s] >= max_iterations:
                reason[s] = _MAXIT
            elif evaluations[s] >= max_evaluations:
                reason[s] = _MAXEV


def _normal_equations(r: torch.Tensor, J: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """J^T r (element-wise products summed per row) and J^T J (``torch.bmm``). At one thread bmm computes
    each problem's matrix product with the same kernel call whatever the batch, so a problem's rounding does
    not depend on its batch; a batched matrix-vector product does not have this property (tested)."""
    J_t = J.transpose(1, 2)
    gradient = (J_t * r.unsqueeze(1)).sum(-1)
    normal = torch.bmm(J_t, J)
    return gradient, normal
