"""PINN trained with Adam: the baseline of the public learned-observer codes, against the paper's Levenberg-Marquardt.

The same network, loss (residuals and exact gradient J^T r from the compiled kernel, ``solvers.pinn_kernel``)
and schedules as the LM solvers: ``schedule_of="greedy"`` trains over the problem's nested domains,
``"single"`` on the whole domain at once. Each stage runs ``max_iterations`` full-batch Adam steps
(``torch.optim.Adam``) from fresh moments, the learning rate decaying exponentially from ``learning_rate`` to
``learning_rate_final`` over the stage; the stage ends at its last iterate. Adam is element-wise, so every
network's iterates are independent of its batch. A network whose loss turns non-finite stops there.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar

import numpy as np

from problems.base import ProblemBase
from solvers.lm_options import LMResult, StopReason
from solvers.network import Architecture
from solvers.pinn import Anchor, PinnSolver, Stage
from suite.core.box import Box
from suite.core.errors import ConfigError
from suite.core.lazy import lazy_module

torch = lazy_module("torch")  # imported by the first training

SCHEDULES = ("greedy", "single")


@dataclass(frozen=True)
class PinnAdam(PinnSolver):
    name: ClassVar[str] = "pinn-adam"
    title: ClassVar[str] = "PINN Adam"
    option_help: ClassVar[Mapping[str, str]] = MappingProxyType(
        {
            "max_iterations": "Adam steps per stage",
            "learning_rate": "the first step's learning rate",
            "learning_rate_final": "the last step's learning rate (an exponential decay between)",
            "beta1": "Adam's first-moment decay",
            "beta2": "Adam's second-moment decay",
            "schedule_of": "greedy (the problem's nested domains) or single (the whole domain at once)",
        }
    )
    # the LM's settings that Adam takes no account of (it runs max_iterations steps, forms no J^T J)
    unused_settings: ClassVar[Mapping[str, str]] = MappingProxyType(
        {
            **dict.fromkeys(
                (
                    "max_evaluations",
                    "xtol",
                    "ftol",
                    "gtol",
                    "damping",
                    "damping_strategy",
                    "damping_initial",
                    "damping_up",
                    "damping_down",
                    "damping_max",
                ),
                "Adam takes no LM damping, tolerance or evaluation budget: it runs max_iterations steps",
            ),  # fmt: skip
            **dict.fromkeys(("gram_product", "gram_row_multiple"), "Adam forms no J^T J"),
        }
    )

    learning_rate: float = 1e-2
    learning_rate_final: float = 1e-4
    beta1: float = 0.9
    beta2: float = 0.999
    schedule_of: str = "greedy"  # whose schedule of domains: pinn-greedy's (the problem's) or pinn-single's

    def __post_init__(self) -> None:
        super().__post_init__()
        for label in ("learning_rate", "learning_rate_final"):
            value = getattr(self, label)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{label} must be a finite number > 0, got {value!r}")
        for label in ("beta1", "beta2"):
            value = getattr(self, label)
            if not (math.isfinite(value) and 0 <= value < 1):
                raise ConfigError(f"{label} must be in [0, 1), got {value!r}")
        if self.schedule_of not in SCHEDULES:
            raise ConfigError(f"schedule_of must be one of {', '.join(SCHEDULES)}, got {self.schedule_of!r}")
        if self.finite_difference_jacobian():
            raise ConfigError("pinn-adam takes exact gradients only")

    def default_schedule(self, problem: ProblemBase) -> tuple[Box, ...]:
        return problem.greedy_boxes if self.schedule_of == "greedy" else (problem.box,)

    def minimise(
        self,
        theta: torch.Tensor,
        problem: ProblemBase,
        stage: Stage,
        architecture: Architecture,
        dT0: torch.Tensor,
        anchor: Anchor | None,
    ) -> LMResult:
        kernel = self.loss_kernel(problem, stage, architecture, dT0, anchor)
        return adam(kernel, theta, self.lm.max_iterations, AdamOptions(*self.adam_settings()))

    def adam_settings(self) -> tuple[float, float, float, float]:
        return self.learning_rate, self.learning_rate_final, self.beta1, self.beta2


@dataclass(frozen=True)
class AdamOptions:
    learning_rate: float = 1e-2
    learning_rate_final: float = 1e-4
    beta1: float = 0.9
    beta2: float = 0.999


def adam(kernel, theta: torch.Tensor, steps: int, options: AdamOptions) -> LMResult:
    """``steps`` full-batch Adam steps on every network of ``theta`` (S, P) from fresh moments, the learning rate
    decaying exponentially from ``learning_rate`` to ``learning_rate_final``; the kernel's residuals and exact
    gradients (``residual_and_gradient``). A network whose loss turns non-finite stops there. As an LMResult."""
    S = theta.shape[0]
    rows = torch.arange(S)
    parameters = theta.clone().requires_grad_(False)
    parameters.grad = torch.zeros_like(parameters)
    optimizer = torch.optim.Adam(
        [parameters], lr=options.learning_rate, betas=(options.beta1, options.beta2), foreach=False
    )
    decay = (options.learning_rate_final / options.learning_rate) ** (1.0 / max(steps - 1, 1))
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=decay)
    stopped = np.zeros(S, dtype=bool)
    iterations = np.zeros(S, dtype=np.int64)
    for _ in range(steps):
        r, gradient = kernel.residual_and_gradient(parameters.detach(), rows)
        loss = (r * r).sum(-1).numpy()
        stopped |= ~np.isfinite(loss)
        running = torch.as_tensor(~stopped)
        parameters.grad.copy_(torch.where(running[:, None], 2.0 * gradient, 0.0))
        frozen = parameters.detach().clone()
        optimizer.step()
        scheduler.step()
        with torch.no_grad():
            parameters.copy_(torch.where(running[:, None], parameters, frozen))
        iterations += ~stopped
    r = kernel.residual(parameters.detach(), rows)
    loss = (r * r).sum(-1).numpy()
    reasons = [
        StopReason.NON_FINITE if stop or not math.isfinite(value) else StopReason.MAX_ITERATIONS
        for stop, value in zip(stopped, loss)
    ]
    return LMResult(parameters.detach().numpy().copy(), loss, iterations, iterations + 1, reasons)


SOLVERS = (PinnAdam,)
