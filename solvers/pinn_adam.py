"""PINN trained with Adam: the baseline of the public learned-observer codes, against the paper's Levenberg-Marquardt.

The same network, loss (residuals and exact gradient J^T r from the compiled kernel, ``solvers.pinn_kernel``)
and schedules as the LM solvers: ``schedule_of="greedy"`` trains over the problem's nested domains,
``"single"`` on the whole domain at once. Each stage is trained in the public codes' recipe (``standardised_adam``,
after learn_observe_KKL's ``Learner``; HyperKKL's ``train.py`` does the same, with warmup and gradient clipping
besides): inputs and outputs standardised, Adam on
mini-batches of the stage's collocation rows (its points and, greedy, its anchor points) over ``epochs``, a cosine
or reduce-on-plateau schedule, early stopping on a held-out split with the best iterate kept. ``full_batch=true``
is the earlier baseline instead: ``max_iterations`` full-batch steps (``torch.optim.Adam``) from fresh moments,
the learning rate decaying exponentially from ``learning_rate`` to ``learning_rate_final``, the stage ending at
its last iterate. Adam is element-wise, so every network's iterates are independent of its batch. A network whose
loss turns non-finite stops there.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar

import numpy as np

from problems.base import ProblemBase
from solvers.lm_options import LMOptions, LMResult, StopReason
from solvers.network import Architecture, rms_scale
from solvers.pinn import LossRows, PinnSolver
from suite.core.box import Box
from suite.core.errors import ConfigError, require_integer
from suite.core.lazy import lazy_module
from suite.core.search import Tunable

torch = lazy_module("torch")  # imported by the first training

SCHEDULES = ("greedy", "single")
LR_SCHEDULES = ("cosine", "plateau")
ADAM_EPSILON = 1e-8  # torch.optim.Adam's


@dataclass(frozen=True)
class AdamOptions:
    """One Adam run's rates and moment decays (``AdamRecipe.adam_options``)."""

    learning_rate: float
    learning_rate_final: float
    beta1: float
    beta2: float


@dataclass(frozen=True)
class EpochOptions:
    """The mini-batch recipe of the public KKL codes: ``epochs`` passes over the training split in mini-batches
    of ``minibatch`` rows, the learning rate on a cosine from learning_rate to learning_rate_final over the
    epochs (or halved after patience // 2 epochs without a better validation loss, ``plateau``), and early
    stopping after ``patience`` epochs without one, keeping the best validation iterate."""

    epochs: int
    minibatch: int
    lr_schedule: str
    patience: int
    validation_fraction: float


ADAM_HELP = MappingProxyType(
    {
        "learning_rate": "adam: the first step's learning rate",
        "learning_rate_final": "adam: the last step's learning rate (cosine, or exponential with full_batch)",
        "beta1": "adam: the first-moment decay",
        "beta2": "adam: the second-moment decay",
        "epochs": "adam: passes over the training split (mini-batches; early stopping on the validation one)",
        "minibatch": "adam: rows per mini-batch",
        "lr_schedule": "adam: cosine (learning_rate to learning_rate_final over the epochs) or plateau (halved "
        "after patience // 2 epochs without a better validation loss)",
        "patience": "adam: epochs without a better validation loss before a network stops (its best kept)",
        "validation_fraction": "adam: the rows held out for early stopping",
    }
)


@dataclass(frozen=True)
class AdamRecipe:
    """The Adam settings of pinn-adam and the trajectory regression (fields are --set keys)."""

    learning_rate: float = 1e-2
    learning_rate_final: float = 1e-4
    beta1: float = 0.9
    beta2: float = 0.999
    epochs: int = 200
    minibatch: int = 64
    lr_schedule: str = "cosine"
    patience: int = 20
    validation_fraction: float = 0.1

    def check_adam_recipe(self) -> None:
        for label in ("learning_rate", "learning_rate_final"):
            value = getattr(self, label)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{label} must be a finite number > 0, got {value!r}")
        for label in ("beta1", "beta2"):
            value = getattr(self, label)
            if not (math.isfinite(value) and 0 <= value < 1):
                raise ConfigError(f"{label} must be in [0, 1), got {value!r}")
        require_integer("epochs", self.epochs, maximum=100_000, hint=" (passes over the training rows)")
        require_integer("minibatch", self.minibatch, maximum=1_000_000, hint=" (rows per Adam step)")
        require_integer("patience", self.patience, hint=" (epochs without a better validation loss)")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got {self.lr_schedule!r}")
        if not (0 < self.validation_fraction < 1):
            raise ConfigError(f"validation_fraction must be in (0, 1), got {self.validation_fraction!r}")

    def adam_options(self) -> AdamOptions:
        return AdamOptions(self.learning_rate, self.learning_rate_final, self.beta1, self.beta2)

    def epoch_options(self) -> EpochOptions:
        return EpochOptions(self.epochs, self.minibatch, self.lr_schedule, self.patience, self.validation_fraction)

    def changed_adam_settings(self) -> list[str]:
        """The Adam settings set away from their defaults (refused where the optimizer is not Adam)."""
        return [f.name for f in dataclasses.fields(AdamRecipe) if getattr(self, f.name) != f.default]


@dataclass(frozen=True)
class PinnAdam(PinnSolver, AdamRecipe):
    name: ClassVar[str] = "pinn-adam"
    title: ClassVar[str] = "PINN Adam"
    option_help: ClassVar[Mapping[str, str]] = MappingProxyType(
        {
            **ADAM_HELP,
            "max_iterations": "full_batch only: Adam steps per stage",
            "stage_iterations": "full_batch only: Adam steps of each of the first stages (the rest: max_iterations)",
            "full_batch": "true: the earlier baseline (max_iterations full-batch steps, exponential decay) instead "
            "of the public codes' mini-batch recipe",
            "batch_seed": "the seed of the held-out split and the mini-batches' order (the same for every repeat)",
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
    smoke_settings: ClassVar[Mapping[str, str]] = MappingProxyType({"epochs": "2", "train_points": "5"})
    forms_normal_equations: ClassVar[bool] = False
    search_space: ClassVar[Mapping[str, Tunable]] = MappingProxyType(
        {
            "learning_rate": Tunable(1e-4, 3e-2, log=True),
            "epochs": Tunable(30, 600, log=True, integer=True),
            "minibatch": Tunable(choices=("16", "32", "64", "128")),
            "train_points": Tunable(8, 24, integer=True),
            "widths": Tunable(choices=("5,5", "8,8", "16,16")),
            "fixed_linear": Tunable(choices=("true", "false")),
        }
    )

    # longer than the regression's (200, 20): the equation's loss on a stage's few hundred rows improves slowly
    epochs: int = 500
    patience: int = 50
    full_batch: bool = False
    batch_seed: int = 0
    schedule_of: str = "greedy"  # whose schedule of domains: pinn-greedy's (the problem's) or pinn-single's

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_adam_recipe()
        require_integer("batch_seed", self.batch_seed, minimum=0, hint=" (the mini-batches' seed)")
        if self.schedule_of not in SCHEDULES:
            raise ConfigError(f"schedule_of must be one of {', '.join(SCHEDULES)}, got {self.schedule_of!r}")
        if self.finite_difference_jacobian():
            raise ConfigError("pinn-adam takes exact gradients only")
        if not self.full_batch and self.lm.max_iterations != LMOptions().max_iterations:
            raise ConfigError(
                "max_iterations has no effect on pinn-adam's mini-batch recipe (it runs epochs, minibatch, "
                "patience): set epochs, or full_batch=true for max_iterations full-batch steps"
            )

    def default_schedule(self, problem: ProblemBase) -> tuple[Box, ...]:
        return problem.greedy_boxes if self.schedule_of == "greedy" else (problem.box,)

    def minimise(self, theta, problem, stage, architecture, dT0, anchor) -> LMResult:
        if self.full_batch:
            kernel = self.loss_kernel(problem, stage, architecture, dT0, anchor)
            return adam(kernel, theta, self.lm.max_iterations, self.adam_options())
        rows = self.loss_rows(problem, stage, dT0, anchor)
        output = rms_scale(rows.points @ rows.dT0.T, problem.n)  # the outputs' scale: T's linearisation's RMS
        return standardised_adam(architecture, theta.numpy(), rows, self.adam_options(), self.epoch_options(),
                                 self.batch_seed, output_scale=output)  # fmt: skip


def first_layer_scaled(architecture: Architecture, theta: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Networks ``theta`` (S, P) with their first layer's weights times ``scale`` per input: N(x) -> N(x / scale)
    for scale's inverse, the network of x / s from the network of x and back."""
    theta = np.array(theta, dtype=np.float64)
    width, n = architecture.layer_sizes[0]
    block = theta[:, : width * n].reshape(len(theta), width, n) * scale  # the first layer's W, (S, width, n)
    theta[:, : width * n] = block.reshape(len(theta), width * n)
    return theta


def output_scaled(architecture: Architecture, theta: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``theta`` (P,) or (S, P) with its last layer's rows (weights and bias) times ``scale``: the network
    s * N(x) (its fixed linear part, which is not a parameter, apart)."""
    theta = np.array(theta, dtype=np.float64)
    for row in theta.reshape(-1, theta.shape[-1]):  # 1-D rows: unflatten's layers are views into them
        weights, bias = architecture.unflatten(row)[-1]
        weights *= scale[:, None]
        bias *= scale
    return theta


def standardised_adam(architecture: Architecture, theta: np.ndarray, loss: LossRows, adam_options: AdamOptions,
                      epochs: EpochOptions, seed: int, output_scale: np.ndarray | None = None) -> LMResult:  # fmt: skip
    """``minibatch_adam`` on the ``loss`` in standardised variables, the public codes' recipe: the network sees x / s_x
    (s_x: each coordinate's RMS over ``points``; scaled about the origin, not centred as their StandardScaler
    does, so that T_hat(0) = 0 stays the pin at 0) and fits T / s_T (``output_scale``; ones if None), which
    satisfies the equation with A -> D^-1 A D and forcing -> forcing / s_T (D = diag(s_T)). A mini-batch is a
    sample of the loss's rows: its points and its anchor points. The networks ``theta`` (S, P) of
    ``architecture`` go in and come out in the original variables (first layer times s_x, last layer times
    s_T and back)."""
    points, images, forcing, A, dT0 = loss.points, loss.images, loss.forcing, loss.A, loss.dT0
    n, M = architecture.n, len(points)
    scale = rms_scale(points, n)
    out = np.ones(n) if output_scale is None else np.asarray(output_scale, dtype=np.float64)
    linear = architecture.linear
    if linear is not None:
        linear = tuple(map(tuple, np.array(linear) / out[:, None] * scale[None, :]))
    scaled = Architecture(n, architecture.widths, architecture.activation, linear)
    scaled_points, scaled_images = points / scale, images / scale
    scaled_forcing, scaled_A = forcing / out, A / out[:, None] * out[None, :]
    target = dT0 / out[:, None] * scale[None, :]
    anchors = np.zeros((0, n)) if loss.anchor_points is None else loss.anchor_points / scale
    targets = None if loss.anchor_targets is None else loss.anchor_targets / out[None, :, None]

    def kernel_of(rows: np.ndarray):
        at, held = rows[rows < M], rows[rows >= M] - M
        return LossRows(
            scaled_points[at], scaled_images[at], scaled_forcing[at], scaled_A, target, loss.weights,
            anchors[held] if len(held) else None, np.ascontiguousarray(targets[:, :, held]) if len(held) else None,
            loss.anchor_weight,
        ).kernel(scaled, gram_product="bmm")  # fmt: skip

    start = output_scaled(architecture, first_layer_scaled(architecture, theta, scale), 1 / out)
    result = minibatch_adam(kernel_of, M + len(anchors), start, adam_options, epochs, seed)
    trained = output_scaled(architecture, first_layer_scaled(architecture, result.theta, 1 / scale), out)
    return dataclasses.replace(result, theta=trained)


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
