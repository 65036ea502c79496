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


def levenberg_marquardt(
    theta0: torch.Tensor,
    residual: ResidualFn,
    residual_and_jacobian: JacobianFn,
    options: LMOptions,
    *,
    progress: Callable[[int], None] | None = None,
) -> LMResult:
    """Minimise ||r_s(theta_s)||^2 for every row s of theta0; rows never influence one another."""
    theta = theta0.clone()
    S, P = theta.shape
    dtype = theta.dtype
    iterations = np.zeros(S, dtype=np.int64)
    evaluations = np.zeros(S, dtype=np.int64)
    reasons = [StopReason.RUNNING] * S

    r, J = residual_and_jacobian(theta, torch.arange(S))
    evaluations += 1
    loss = (r * r).sum(-1)
    gradient, normal = _normal_equations(r, J)
    scale = torch.diagonal(normal, dim1=-2, dim2=-1).clamp_min(EPS).clone()
    if options.damping_strategy == "nielsen":
        damping = options.damping_initial * scale.max(dim=-1).values
    else:
        damping = torch.full((S,), options.damping_initial, dtype=dtype)
    growth = torch.full((S,), 2.0, dtype=dtype)
    for s in np.flatnonzero(~torch.isfinite(loss).numpy()):
        reasons[s] = StopReason.NON_FINITE
    need_jacobian = torch.zeros(S, dtype=torch.bool)

    while True:
        active = np.array([reason is StopReason.RUNNING for reason in reasons])
        if not active.any():
            break
        # refresh J where the last step was accepted
        refresh = np.flatnonzero(active & need_jacobian.numpy())
        if len(refresh):
            index = torch.as_tensor(refresh)
            r_new, J_new = residual_and_jacobian(theta[index], index)
            gradient[index], normal[index] = _normal_equations(r_new, J_new)
            diagonal = torch.diagonal(normal[index], dim1=-2, dim2=-1).clamp_min(EPS)
            scale[index] = torch.maximum(scale[index], diagonal) if options.damping == "minpack" else diagonal
            need_jacobian[index] = False
        idx = np.flatnonzero(active)
        index = torch.as_tensor(idx)
        g = gradient[index]
        for k, s in enumerate(idx):
            if options.gtol > 0 and float(g[k].abs().max()) < options.gtol:
                reasons[s] = StopReason.GRADIENT_TOLERANCE
        keep = np.array([reasons[s] is StopReason.RUNNING for s in idx])
        idx, index, g = idx[keep], index[torch.as_tensor(keep)], g[torch.as_tensor(keep)]
        if len(idx) == 0:
            break
        N = normal[index]
        lam = damping[index]
        D = torch.ones(len(idx), P, dtype=dtype) if options.damping == "identity" else scale[index]
        system = N + lam[:, None, None] * torch.diag_embed(D)
        step = _solve_spd(system, -g)
        trial = theta[index] + step
        r_trial = residual(trial, index)
        evaluations[idx] += 1
        iterations[idx] += 1
        loss_trial = (r_trial * r_trial).sum(-1)
        old = loss[index]
        accepted = torch.isfinite(loss_trial) & (loss_trial < old)
        # predicted decrease of ||r + J d||^2 for the damped step: d^T N d + 2 lambda d^T D d
        curvature = torch.stack([torch.dot(step[k], torch.mv(N[k], step[k])) for k in range(len(idx))])
        predicted = curvature + 2 * lam * (D * step * step).sum(-1)
        gain = (old - loss_trial) / predicted.clamp_min(EPS * EPS)
        step_norm = torch.linalg.vector_norm(step, dim=-1)
        theta_norm = torch.linalg.vector_norm(theta[index], dim=-1)
        for k, s in enumerate(idx):
            if bool(accepted[k]):
                theta[s] = trial[k]
                loss[s] = loss_trial[k]
                if options.damping_strategy == "nielsen":
                    damping[s] = damping[s] * max(1 / 3, 1 - (2 * float(gain[k]) - 1) ** 3)
                    growth[s] = 2.0
                else:
                    damping[s] = damping[s] / options.damping_down
                need_jacobian[s] = True
                decrease = float(old[k] - loss_trial[k])
                if options.ftol > 0 and decrease <= options.ftol * float(old[k]):
                    reasons[s] = StopReason.FUNCTION_TOLERANCE
            else:
                if options.damping_strategy == "nielsen":
                    damping[s] = damping[s] * growth[s]
                    growth[s] = growth[s] * 2
                else:
                    damping[s] = damping[s] * options.damping_up
                if float(damping[s]) > options.damping_max:
                    reasons[s] = StopReason.DAMPING_LIMIT
            if reasons[s] is StopReason.RUNNING:
                if float(step_norm[k]) < options.xtol * (EPS**0.5 + float(theta_norm[k])):
                    reasons[s] = StopReason.STEP_TOLERANCE
                elif iterations[s] >= options.max_iterations:
                    reasons[s] = StopReason.MAX_ITERATIONS
                elif evaluations[s] >= options.max_evaluations:
                    reasons[s] = StopReason.MAX_EVALUATIONS
        if progress is not None:
            progress(int(sum(reason is not StopReason.RUNNING for reason in reasons)))
    return LMResult(theta.numpy(), loss.numpy(), iterations, evaluations, reasons)


def _normal_equations(r: torch.Tensor, J: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """J^T r and J^T J, one matrix product per problem: a batched product's threading splits work by the
    batch's shape, which would make a problem's rounding depend on the batch it is in."""
    gradient = torch.stack([torch.mv(J[s].T, r[s]) for s in range(J.shape[0])])
    normal = torch.stack([torch.mm(J[s].T, J[s]) for s in range(J.shape[0])])
    return gradient, normal


def _solve_spd(system: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """Cholesky solve of the damped normal equations, falling back to LU where Cholesky fails."""
    factor, info = torch.linalg.cholesky_ex(system)
    solution = torch.cholesky_solve(rhs.unsqueeze(-1), factor).squeeze(-1)
    bad = info != 0
    if bool(bad.any()):
        solution[bad] = torch.linalg.lstsq(system[bad], rhs[bad].unsqueeze(-1)).solution.squeeze(-1)
    return solution
