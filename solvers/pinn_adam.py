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


LR_SCHEDULES = ("cosine", "plateau")
ADAM_EPSILON = 1e-8  # torch.optim.Adam's


@dataclass(frozen=True)
class EpochOptions:
    """The mini-batch recipe of the public KKL codes: ``epochs`` passes over the training split in mini-batches
    of ``minibatch`` rows, the learning rate on a cosine from learning_rate to learning_rate_final over the
    epochs (or halved after patience // 2 epochs without a better validation loss, ``plateau``), and early
    stopping after ``patience`` epochs without one, keeping the best validation iterate."""

    epochs: int = 200
    minibatch: int = 64
    lr_schedule: str = "cosine"
    patience: int = 20
    validation_fraction: float = 0.1


def minibatch_adam(kernel_of, rows: int, theta: np.ndarray, adam_options: AdamOptions, epochs: EpochOptions,
                   seed: int) -> LMResult:  # fmt: skip
    """Adam over mini-batches of ``rows`` data rows (``kernel_of(indices)``: the loss kernel on those rows), for
    every network of ``theta`` (S, P) at once; each network's learning rate, moments and stopping are its own
    (Adam written out element-wise, so a network's iterates do not depend on its batch). The split and the
    epochs' orders come from ``seed`` alone: the same for every network. Returns the best validation iterate
    of each network, its training loss, and the validation loss per epoch as the loss curve."""
    S, P = theta.shape
    order = np.random.default_rng(seed).permutation(rows)
    held = max(1, int(round(epochs.validation_fraction * rows))) if rows > 1 else 0
    validation, train = order[:held], order[held:]
    if not len(train):
        train, validation = order, order
    validate, network_rows = kernel_of(validation), torch.arange(S)
    params = np.array(theta, dtype=np.float64)
    first, second = np.zeros((S, P)), np.zeros((S, P))
    rate = np.full(S, adam_options.learning_rate)
    best, best_loss, since = params.copy(), np.full(S, np.inf), np.zeros(S, dtype=np.int64)
    stopped, steps = np.zeros(S, dtype=bool), np.zeros(S, dtype=np.int64)
    curve_rows, curve_steps, curve_losses = [], [], []
    shuffle = np.random.default_rng([seed, 1])
    for epoch in range(epochs.epochs):
        if epochs.lr_schedule == "cosine":
            cosine = 0.5 * (1 + math.cos(math.pi * epoch / max(epochs.epochs - 1, 1)))
            low, high = adam_options.learning_rate_final, adam_options.learning_rate
            rate[:] = low + (high - low) * cosine
        batches = shuffle.permutation(train)
        for start in range(0, len(batches), epochs.minibatch):
            batch = batches[start : start + epochs.minibatch]
            r, gradient = kernel_of(batch).residual_and_gradient(torch.as_tensor(params), network_rows)
            g = 2.0 * gradient.numpy() / len(batch)
            running = ~stopped & np.all(np.isfinite(g), axis=1)
            steps += running
            # the bias corrections as Python floats per network (numpy's vectorised power may round by position)
            bias1 = np.array([1 - adam_options.beta1 ** int(k) if k else 1.0 for k in steps])[:, None]
            bias2 = np.array([1 - adam_options.beta2 ** int(k) if k else 1.0 for k in steps])[:, None]
            b1, b2 = adam_options.beta1, adam_options.beta2
            first = np.where(running[:, None], b1 * first + (1 - b1) * g, first)
            second = np.where(running[:, None], b2 * second + (1 - b2) * g * g, second)
            corrected = (first / bias1) / (np.sqrt(second / bias2) + ADAM_EPSILON)
            params = np.where(running[:, None], params - rate[:, None] * corrected, params)
        held_r = validate.residual(torch.as_tensor(params), network_rows).numpy()
        loss = np.sum(held_r * held_r, axis=1) / len(validation)
        improved = ~stopped & np.isfinite(loss) & (loss < best_loss)
        best[improved], best_loss[improved] = params[improved], loss[improved]
        since = np.where(improved, 0, since + 1)
        for row in np.flatnonzero(~stopped):
            curve_rows.append(row), curve_steps.append(int(steps[row])), curve_losses.append(float(loss[row]))
        if epochs.lr_schedule == "plateau":
            halve = ~stopped & (since > 0) & (since % max(epochs.patience // 2, 1) == 0)
            rate = np.where(halve, np.maximum(rate / 2, adam_options.learning_rate_final), rate)
        stopped |= since >= epochs.patience
        stopped |= ~np.isfinite(loss) & ~np.isfinite(best_loss)
        if stopped.all():
            break
    r = kernel_of(train).residual(torch.as_tensor(best), network_rows).numpy()
    train_loss = np.sum(r * r, axis=1)
    reasons = [
        StopReason.NON_FINITE
        if not (math.isfinite(value) and np.isfinite(best_loss[row]))
        else StopReason.EARLY_STOPPING
        if since[row] >= epochs.patience
        else StopReason.MAX_ITERATIONS
        for row, value in enumerate(train_loss)
    ]
    return LMResult(
        best, train_loss, steps.copy(), steps + len(curve_losses), reasons,
        np.array(curve_rows, dtype=np.int64), np.array(curve_steps, dtype=np.int64), np.array(curve_losses),
    )  # fmt: skip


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
