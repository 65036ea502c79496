"""Levenberg-Marquardt for S independent least-squares problems at once.

Each problem s keeps its own damping, step acceptance and stopping; the batched linear algebra only
shares the calls. The step solves (J^T J + lambda D) d = -J^T r with D = I ("identity", MATLAB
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

import enum
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from suite.errors import ConfigError

EPS = float(np.finfo(np.float64).eps)


class StopReason(enum.Enum):
    STEP_TOLERANCE = "step tolerance"
    FUNCTION_TOLERANCE = "function tolerance"
    GRADIENT_TOLERANCE = "gradient tolerance"
    MAX_ITERATIONS = "iteration budget"
    MAX_EVALUATIONS = "function-evaluation budget"
    DAMPING_LIMIT = "damping limit"
    NON_FINITE = "non-finite residual"
    RUNNING = "running"

    @property
    def converged(self) -> bool:
        return self in (StopReason.STEP_TOLERANCE, StopReason.FUNCTION_TOLERANCE, StopReason.GRADIENT_TOLERANCE)


@dataclass(frozen=True)
class LMOptions:
    max_iterations: int = 50_000
    max_evaluations: int = 500_000
    xtol: float = 1e-12
    ftol: float = 0.0
    gtol: float = 0.0
    damping: str = "identity"
    damping_strategy: str = "multiplicative"
    damping_initial: float = 1e-2
    damping_up: float = 10.0
    damping_down: float = 10.0
    damping_max: float = 1e16

    def __post_init__(self) -> None:
        for name in ("max_iterations", "max_evaluations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        for name in ("xtol", "ftol", "gtol"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.damping not in ("identity", "marquardt", "minpack"):
            raise ConfigError(f"damping must be 'identity', 'marquardt' or 'minpack', got {self.damping!r}")
        if self.damping_strategy not in ("multiplicative", "nielsen"):
            raise ConfigError(f"damping_strategy must be 'multiplicative' or 'nielsen', got {self.damping_strategy!r}")
        if not (self.damping_initial > 0 and self.damping_up > 1 and self.damping_down > 1):
            raise ConfigError("damping_initial must be > 0 and damping_up, damping_down > 1")


@dataclass
class LMResult:
    theta: np.ndarray  # (S, P)
    loss: np.ndarray  # (S,) sum of squared residuals
    iterations: np.ndarray  # (S,)
    evaluations: np.ndarray  # (S,)
    reasons: list[StopReason]


# Both take the parameters of some problems (K, P) and which problems they are (K row indices into theta0),
# so that per-problem data (e.g. targets) can be looked up: (K, P), (K,) -> (K, R) or ((K, R), (K, R, P)).
ResidualFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
JacobianFn = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
# (K, P), (K,) -> (r (K, R), J^T r (K, P), J^T J (K, P, P))
NormalEquationsFn = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]


def levenberg_marquardt(
    theta0: torch.Tensor,
    residual: ResidualFn,
    residual_and_jacobian: JacobianFn,
    options: LMOptions,
    *,
    progress: Callable[[int], None] | None = None,
    speculative_jacobian: bool = False,
    normal_equations: NormalEquationsFn | None = None,
) -> LMResult:
    """Minimise ||r_s(theta_s)||^2 for every row s of theta0; rows never influence one another.

    Every per-problem decision (acceptance, damping, stopping) is a vectorised ``torch.where`` over the
    running problems. With ``speculative_jacobian`` the Jacobian is evaluated at every trial point together
    with its residual (one pass per iteration, the work wasted on rejected steps); otherwise the residual
    first and the Jacobian only where the step was accepted. Both give the same iterates. ``normal_equations``,
    where given, returns (r, J^T r, J^T J) in place of ``residual_and_jacobian`` (e.g. from one product)."""

    def linearise(point: torch.Tensor, rows: torch.Tensor):
        if normal_equations is not None:
            return normal_equations(point, rows)
        r_point, J_point = residual_and_jacobian(point, rows)
        return (r_point, *_normal_equations(r_point, J_point))

    theta = theta0.clone()
    S, P = theta.shape
    dtype = theta.dtype
    iterations = torch.zeros(S, dtype=torch.int64)
    evaluations = torch.zeros(S, dtype=torch.int64)
    reason = torch.full((S,), _RUNNING, dtype=torch.int64)

    r, gradient, normal = linearise(theta, torch.arange(S))
    evaluations += 1
    loss = (r * r).sum(-1)
    scale = torch.diagonal(normal, dim1=-2, dim2=-1).clamp_min(EPS).clone()
    if options.damping_strategy == "nielsen":
        damping = options.damping_initial * scale.max(dim=-1).values
    else:
        damping = torch.full((S,), options.damping_initial, dtype=dtype)
    growth = torch.full((S,), 2.0, dtype=dtype)
    reason[~torch.isfinite(loss)] = _code(StopReason.NON_FINITE)
    identity_scaling = options.damping == "identity"

    while True:
        index = torch.nonzero(reason == _RUNNING).squeeze(1)
        if options.gtol > 0 and len(index):
            small = gradient[index].abs().amax(-1) < options.gtol
            reason[index[small]] = _code(StopReason.GRADIENT_TOLERANCE)
            index = index[~small]
        if len(index) == 0:
            break
        everything = len(index) == S
        N = normal if everything else normal[index]
        g = gradient if everything else gradient[index]
        lam = damping[index]
        D = None if identity_scaling else scale[index]
        step = _damped_step(N, g, lam, D)
        trial = theta[index] + step
        if speculative_jacobian:
            r_trial, g_trial, N_trial = linearise(trial, index)
        else:
            r_trial = residual(trial, index)
        evaluations[index] += 1
        iterations[index] += 1
        loss_trial = (r_trial * r_trial).sum(-1)
        old = loss[index]
        accepted = torch.isfinite(loss_trial) & (loss_trial < old)
        # predicted decrease of ||r + J d||^2: d^T N d + 2 lambda d^T D d = lambda d^T D d - g^T d,
        # since (N + lambda D) d = -g
        step_squares = step * step
        scaled = step_squares.sum(-1) if D is None else (D * step_squares).sum(-1)
        predicted = lam * scaled - (g * step).sum(-1)
        gain = (old - loss_trial) / predicted.clamp_min(EPS * EPS)
        if options.damping_strategy == "nielsen":
            shrink = torch.clamp_min(1 - (2 * gain - 1) ** 3, 1 / 3)
            damping[index] = torch.where(accepted, lam * shrink, lam * growth[index])
            growth[index] = torch.where(accepted, torch.full_like(lam, 2.0), growth[index] * 2)
        else:
            damping[index] = torch.where(accepted, lam / options.damping_down, lam * options.damping_up)
        new_reason = torch.full_like(index, _RUNNING)
        if options.ftol > 0:
            flat = accepted & ((old - loss_trial) <= options.ftol * old)
            new_reason = torch.where(flat, _code(StopReason.FUNCTION_TOLERANCE), new_reason)
        new_reason = torch.where(
            ~accepted & (damping[index] > options.damping_max), _code(StopReason.DAMPING_LIMIT), new_reason
        )
        step_norm = torch.linalg.vector_norm(step, dim=-1)
        theta_norm = torch.linalg.vector_norm(theta[index], dim=-1)
        running = new_reason == _RUNNING
        for condition, stop in (
            (step_norm < options.xtol * (EPS**0.5 + theta_norm), StopReason.STEP_TOLERANCE),
            (iterations[index] >= options.max_iterations, StopReason.MAX_ITERATIONS),
            (evaluations[index] >= options.max_evaluations, StopReason.MAX_EVALUATIONS),
        ):
            new_reason = torch.where(running & condition, _code(stop), new_reason)
            running = new_reason == _RUNNING
        reason[index] = new_reason
        if bool(accepted.any()):
            moved = index[accepted]
            theta[moved] = trial[accepted]
            loss[moved] = loss_trial[accepted]
            # the Jacobian at the new point, where the problem goes on
            refresh = accepted & running
            if bool(refresh.all()) and everything and speculative_jacobian:
                gradient, normal = g_trial, N_trial
                fresh = torch.diagonal(normal, dim1=-2, dim2=-1).clamp_min(EPS)
                scale = torch.maximum(scale, fresh) if options.damping == "minpack" else fresh
            elif bool(refresh.any()):
                rows = index[refresh]
                if speculative_jacobian:
                    gradient[rows], normal[rows] = g_trial[refresh], N_trial[refresh]
                else:
                    _, gradient[rows], normal[rows] = linearise(trial[refresh], rows)
                fresh = torch.diagonal(normal[rows], dim1=-2, dim2=-1).clamp_min(EPS)
                scale[rows] = torch.maximum(scale[rows], fresh) if options.damping == "minpack" else fresh
        if progress is not None:
            progress(int((reason != _RUNNING).sum()))
    reasons = [_REASONS[int(code)] for code in reason]
    return LMResult(theta.numpy(), loss.numpy(), iterations.numpy(), evaluations.numpy(), reasons)


_REASONS = list(StopReason)
_RUNNING = _REASONS.index(StopReason.RUNNING)


def _code(reason: StopReason) -> int:
    return _REASONS.index(reason)


def _normal_equations(r: torch.Tensor, J: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """J^T r (element-wise products summed per row) and J^T J (``torch.bmm``). At one thread bmm computes
    each problem's matrix product with the same kernel call whatever the batch, so a problem's rounding does
    not depend on its batch; a batched matrix-vector product does not have this property (tested)."""
    J_t = J.transpose(1, 2)
    gradient = (J_t * r.unsqueeze(1)).sum(-1)
    normal = torch.bmm(J_t, J)
    return gradient, normal


def _damped_step(normal, gradient, damping, scale) -> torch.Tensor:
    """-(N + lambda D)^-1 g for every problem (D = I where ``scale`` is None)."""
    system = normal.clone()
    diagonal = torch.diagonal(system, dim1=-2, dim2=-1)
    diagonal += damping[:, None] if scale is None else damping[:, None] * scale
    return _solve_spd(system, -gradient)


def _solve_spd(system: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """Cholesky solve of the damped normal equations, falling back to least squares where Cholesky fails."""
    factor, info = torch.linalg.cholesky_ex(system)
    solution = torch.cholesky_solve(rhs.unsqueeze(-1), factor).squeeze(-1)
    bad = info != 0
    if bool(bad.any()):
        solution[bad] = torch.linalg.lstsq(system[bad], rhs[bad].unsqueeze(-1)).solution.squeeze(-1)
    return solution
