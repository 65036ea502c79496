"""Shared PINN machinery: the paper's loss (eq. ``loss1``) over a schedule of nested domains, trained by
batched Levenberg-Marquardt. The registered solvers (pinn_single, pinn_greedy, pinn_blackbox) differ
only in their schedule and in how Phi, dT/dx(0) and the residual Jacobian are obtained.

Residuals for one network on grid points x_i (M of them):
  r1_i = T_hat(Phi(x_i)) - A T_hat(x_i) - b(h(x_i))   (M n values, weight w_equation)
  r2   = T_hat(0)                                      (n values,   weight w_origin)
  r3   = dT_hat/dx(0) - dT/dx(0)                      (n^2 values, weight w_jacobian)
The loss is the sum of the weighted squares; the paper uses equal weights.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
import time
from abc import abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from threadpoolctl import threadpool_limits

from problems.base import ProblemBase
from solvers.base import Solution, Solver, Status
from solvers.lm_options import LMOptions, LMResult, StopReason
from solvers.network import (
    CHUNK,
    GRAM_PRODUCTS,
    INITIALIZATIONS,
    INVARIANT_BLOCK,
    Architecture,
    as_numpy_map,
    small_matmul,
)
from suite.core.box import Box, schedule_boxes
from suite.core.errors import ConfigError, require_integer
from suite.core.grids import TRAINING_GRIDS, training_grid
from suite.core.lazy import lazy_module
from suite.core.linearization import linearize, sylvester_solution
from suite.core.search import Tunable
from suite.core.seeds import candidate_seed

if TYPE_CHECKING:
    from solvers.pinn_kernel import PinnLossKernel

# torch and the compiled kernels (numba) are imported by the first training, not by reading the settings
torch = lazy_module("torch")

FD_PARAMETER_STEP = 1e-5


@dataclass(frozen=True)
class Stage:
    """One domain of the schedule with everything the residual needs, precomputed."""

    box: Box
    inputs: torch.Tensor  # grid points, their images Phi(x_i), the origin (+ padding), anchor points (+ padding)
    forcing: torch.Tensor  # (M, n): b(h(x_i))
    points: int
    anchor_start: int = 0
    anchor_count: int = 0

    @classmethod
    def of(cls, box: Box, points, images, forcing, anchors=None) -> Stage:
        """The stage's inputs in one array: the points, their images and the origin, padded with further copies
        of the origin to a multiple of INVARIANT_BLOCK rows (so that activations vectorise identically for every
        batch size), then the anchor points (if any), padded likewise."""
        n = points.shape[1]
        blocks = [points, images, np.zeros((1 + (-(2 * len(points) + 1)) % INVARIANT_BLOCK, n))]
        start = sum(len(block) for block in blocks)
        count = 0 if anchors is None else len(anchors)
        if count:
            blocks += [anchors, np.zeros(((-count) % INVARIANT_BLOCK, n))]
        return cls(box, torch.as_tensor(np.vstack(blocks)), torch.as_tensor(forcing), len(points), start, count)

    def collocation(self) -> tuple[np.ndarray, np.ndarray]:
        """The points and their images, as arrays into ``inputs``."""
        M = self.points
        return self.inputs[:M].numpy(), self.inputs[M : 2 * M].numpy()

    def anchor_points(self) -> np.ndarray:
        return self.inputs[self.anchor_start : self.anchor_start + self.anchor_count].numpy()


@dataclass(frozen=True)
class LossRows:
    """The rows of a stage's loss, T_hat(images) - A T_hat(points) - forcing, with the pins at 0 (dT_hat/dx(0) =
    dT0) and the anchors' targets (S, n, K), each part weighted as the compiled kernel weighs it."""

    points: np.ndarray
    images: np.ndarray
    forcing: np.ndarray
    A: np.ndarray
    dT0: np.ndarray
    weights: tuple[float, float, float]  # the square roots of the equation's, T_hat(0)'s and dT_hat/dx(0)'s
    anchor_points: np.ndarray | None = None
    anchor_targets: np.ndarray | None = None
    anchor_weight: float = 0.0

    def kernel(self, architecture: Architecture, **products) -> PinnLossKernel:
        """The compiled kernel of these rows (``products``: its gram_product and gram_row_multiple)."""
        from solvers.pinn_kernel import PinnLossKernel

        targets = None if self.anchor_targets is None else torch.as_tensor(self.anchor_targets)
        return PinnLossKernel(
            architecture, self.points, self.images, self.forcing, self.A, self.dT0, self.weights,
            anchor_points=self.anchor_points, anchor_targets=targets, anchor_weight=self.anchor_weight, **products,
        )  # fmt: skip


@dataclass(frozen=True)
class Anchor:
    """Targets T_prev(x_j) (S, n, K) of every network at the stage's anchor points (the previous grid)."""

    targets: torch.Tensor


@dataclass(frozen=True)
class PinnSolver(Solver):
    """Settings shared by every PINN solver (fields are the CLI's --set keys); abstract: the registered
    solvers (pinn_single, pinn_greedy, pinn_blackbox) each say how they schedule the domain."""

    # the LM's normal equations (J^T J per network): their memory and a residual per parameter, checked by validate
    forms_normal_equations: ClassVar[bool] = True

    widths: tuple[int, ...] = (5, 5)
    activation: str = "sigmoid"
    init: str = "glorot"
    train_points: int = 15
    train_grid: str = "equispaced"
    extra_image_points: bool = False
    # collocate also at the images Phi(x_i), inside the stage's box or not, that lie with their own images within
    # this max-norm radius of the origin (0: off). Where Phi maps the box out of itself (bp1: every image has
    # x1 > 0), the equation at x_i only ties T_hat(x_i) to T_hat at a point no other equation sees, so the loss
    # does not determine T_hat on the box; the equation at the images closes that gap
    image_radius: float = 0.0
    # T_hat(x) = dT/dx(0) x + network(x): the Sylvester solution as a fixed linear part, the network learns the rest
    fixed_linear: bool = False
    # the optimizer's settings (max_iterations, xtol, damping_strategy, ...), set by their own keys: --set xtol=1e-10
    lm: LMOptions = LMOptions()
    w_equation: float = 1.0
    w_origin: float = 1.0
    w_jacobian: float = 1.0
    anchor_weight: float = 0.0
    # restarts chosen by training loss inside a repeat: `candidates` networks from different initialisations
    # train through the first `choose_after` stages; the one whose stage losses so far have the lowest
    # geometric mean trains on alone (benchmarks/bp1_reliability.py: it separates bp1's missed seeds better
    # than the last stage's loss)
    candidates: int = 1
    choose_after: int = 1
    # LM iteration budgets of the first stages (the rest get max_iterations): on bp1 the first stage's
    # convergence decides many missed seeds (benchmarks/greedy_candidates.py)
    stage_iterations: tuple[int, ...] = ()
    batch_size: int = 64
    # the nested domains, overriding the solver's default: scales in (0, 1] of the domain, or for a domain
    # [a, 0]^n the lower corners a_k (suite.core.box.schedule_boxes)
    schedule: tuple[float, ...] = ()
    # the J^T J product's rows ([J r]^T: P + 1) padded with zero rows to a multiple of this (1: none). Its BLAS
    # kernel runs edge code on other row counts: on AMD EPYC (znver3, znver5) the paper's network's 58 rows cost
    # 1.29x 60 (benchmarks/gram_padding.py). The value of J^T J is the same, its rounding is not
    gram_row_multiple: int = 1
    # how J^T J is computed (solvers/pinn_kernel.py, GRAM_PRODUCTS): "bmm" torch's general batched product, "syrk"
    # BLAS's symmetric product per network (half the FLOPs), "tiled" the compiled symmetric product in the kernel's
    # loop (half the FLOPs, no BLAS call). The value of J^T J is the same, its rounding is not
    gram_product: str = "tiled"

    stochastic: ClassVar[bool] = True
    option_help: ClassVar[Mapping[str, str]] = MappingProxyType(
        {
            "widths": "hidden layer widths (5,5: the paper's 2x5 network)",
            "activation": "the hidden layers' activation function",
            "init": "the initial weights: glorot (uniform, Glorot) or normal",
            "train_points": "collocation points per axis of each stage's grid",
            "train_grid": "the grid's nodes per axis: equispaced (the paper's), chebyshev or lobatto (ends included)",
            "extra_image_points": "also collocate at the images Phi(x_i) that fall inside the stage's box",
            "image_radius": "also collocate at the images within this max-norm radius of 0 whose images are too "
            "(0: off)",
            "fixed_linear": "T_hat(x) = dT/dx(0) x + network(x): the linear part held at the Sylvester solution",
            "w_equation": "weight of the functional equation's residuals in the loss",
            "w_origin": "weight of T_hat(0) = 0 in the loss",
            "w_jacobian": "weight of dT_hat/dx(0) = dT/dx(0) in the loss",
            "anchor_weight": "weight keeping T_hat near the previous stage's on its grid (0: off)",
            "candidates": "networks trained per repeat through the first choose_after stages (1: no restarts)",
            "choose_after": "with candidates >= 2: the stage after which the lowest-loss candidate goes on alone",
            "stage_iterations": "LM iterations of each of the first stages (the rest: max_iterations)",
            "batch_size": "networks trained together (each one's numbers do not depend on it)",
            "schedule": "the nested domains: scales in (0, 1] of the domain, or for [a, 0]^n the corners a_k",
            "gram_row_multiple": "pad J^T J's rows with zeros to a multiple of this (a BLAS speed setting; 1: none)",
            "gram_product": "how J^T J is computed: bmm (torch's batched product), syrk (BLAS's symmetric one) or "
            "tiled (the compiled symmetric one, the fastest)",
        }
    )
    search_space: ClassVar[Mapping[str, Tunable]] = MappingProxyType(
        {
            "max_iterations": Tunable(50, 2000, log=True, integer=True),
            "train_points": Tunable(8, 20, integer=True),
            "widths": Tunable(choices=("5,5", "8,8", "12,12", "5,5,5")),
            "train_grid": Tunable(choices=("equispaced", "lobatto")),
            "fixed_linear": Tunable(choices=("true", "false")),
        }
    )
    # two iterations of a 2x3 network on a 6^n grid, over the domain's half and then the domain
    smoke_settings: ClassVar[Mapping[str, str]] = MappingProxyType(
        {"max_iterations": "2", "train_points": "6", "widths": "3", "schedule": "0.5,1"}
    )

    def __post_init__(self) -> None:
        Architecture(2, self.widths, self.activation)  # validates widths and activation
        if self.train_grid not in TRAINING_GRIDS:
            raise ConfigError(f"train_grid must be one of {', '.join(TRAINING_GRIDS)}; got {self.train_grid!r}")
        if self.init not in INITIALIZATIONS:
            raise ConfigError(f"init must be one of {', '.join(INITIALIZATIONS)}; got {self.init!r}")
        require_integer("train_points", self.train_points, minimum=2, hint=" (points per axis)")
        require_integer("batch_size", self.batch_size)
        require_integer("gram_row_multiple", self.gram_row_multiple, maximum=64, hint=" (1: none; 12 on AMD EPYC)")
        if self.gram_product not in GRAM_PRODUCTS:
            raise ConfigError(f"gram_product must be one of {', '.join(GRAM_PRODUCTS)}; got {self.gram_product!r}")
        require_integer("candidates", self.candidates, hint=" (networks trained per repeat; 1: no restarts)")
        require_integer("choose_after", self.choose_after, hint=" (the stage after which one candidate goes on)")
        if self.candidates == 1 and self.choose_after != 1:
            raise ConfigError(
                f"choose_after={self.choose_after} has no effect with candidates=1 (one network per repeat: nothing "
                "to choose from); set candidates >= 2, or leave choose_after out"
            )
        for budget in self.stage_iterations:
            require_integer("stage_iterations", budget, hint=" (LM iterations of each of the first stages)")
        for name in ("w_equation", "w_origin", "w_jacobian", "anchor_weight", "image_radius"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.w_equation + self.w_origin + self.w_jacobian == 0:
            raise ConfigError(
                "w_equation, w_origin and w_jacobian are all 0: the loss would be identically zero; give at least "
                "one a positive weight (the paper's: all 1)"
            )

    def finite_difference_jacobian(self) -> bool:
        """Whether the residual Jacobian is taken by forward differences (the paper's MATLAB setting)."""
        return False

    def network_architecture(self, problem: ProblemBase) -> Architecture:
        return self.architecture(problem)

    def architecture(self, problem: ProblemBase) -> Architecture:
        linear = tuple(map(tuple, self.target_jacobian(problem))) if self.fixed_linear else None
        return Architecture(problem.n, self.widths, self.activation, linear)

    # -- schedule -------------------------------------------------------------------------------
    @abstractmethod
    def default_schedule(self, problem: ProblemBase) -> tuple[Box, ...]:
        """The nested domains, growing to the problem's, when ``schedule`` is not given: what tells the
        registered PINN solvers apart (each a final subclass)."""

    def stages_for(self, problem: ProblemBase) -> tuple[Box, ...]:
        schedule = schedule_boxes(problem.box, self.schedule) if self.schedule else self.default_schedule(problem)
        if not schedule:
            corner = problem.box.corner_lower
            example = f"a1,a2,...,{corner:g}" if corner is not None else "0.25,0.5,0.75,1"
            raise ConfigError(
                f"schedule is empty and problem {problem.name!r} declares no greedy schedule: give one with "
                f"--set schedule={example} (nested, ending at the domain {problem.box.text()}), or train on the "
                "whole domain with pinn-single"
            )
        return schedule

    def validate(self, problem: ProblemBase) -> None:
        """Every refusal that needs the problem, before any training."""
        self.check_problem(problem)
        if not self.forms_normal_equations:  # Adam: no J^T J to fit in memory, any number of residuals
            return
        n, parameters = problem.n, self.architecture(problem).parameter_count
        residuals = self.train_points**n * n + n + n * n
        # the Jacobians of one kernel chunk ([J r], CHUNK x (P+1) x R; forward differences: the whole batch at
        # once) and the normal equations of the batch ((P+1)^2 each); images and anchors at most double R
        rows = 2 * max(residuals, parameters)
        networks = self.batch_size * self.candidates
        at_once = networks if self.finite_difference_jacobian() else CHUNK
        needed = 8 * (at_once * (parameters + 1) * rows + 2 * networks * (parameters + 1) ** 2)
        available = _memory_bytes() // 2
        if needed > available:
            raise ConfigError(
                f"train_points={self.train_points}, widths={','.join(map(str, self.widths))}, batch_size="
                f"{self.batch_size}: the LM's normal equations need about {needed / 2**30:.3g} GiB ({parameters} "
                f"parameters, up to {rows} residuals per network), more than half of this machine's memory "
                f"({available / 2**30:.3g} GiB): use fewer train_points, narrower widths or a smaller batch_size"
            )
        if residuals < parameters:
            needed = next(k for k in range(2, 10_000) if k**n * n + n + n * n >= parameters)  # memory bounds P
            raise ConfigError(
                f"train_points={self.train_points} gives {self.train_points**n} collocation points and {residuals} "
                f"residuals, fewer than the network's {parameters} parameters: Levenberg-Marquardt needs at least "
                f"as many residuals as parameters; use train_points >= {needed} (or a smaller network)"
            )
        stages = self.stages_for(problem)
        if len(self.stage_iterations) > len(stages):
            raise ConfigError(
                f"stage_iterations gives {len(self.stage_iterations)} budgets but the schedule has {len(stages)} "
                f"stage(s): give at most {len(stages)} (the later stages get max_iterations={self.lm.max_iterations})"
            )
        if self.candidates > 1 and self.choose_after > len(stages):
            raise ConfigError(
                f"choose_after={self.choose_after} but the schedule has {len(stages)} stage(s): choose the "
                f"candidate after one of stages 1..{len(stages)}"
            )
        for box in stages:
            problem.require_finite(
                training_grid(box, self.train_points, self.train_grid), where=f"the grid on {box.text()}"
            )
        self._require_image_points(problem, stages)

    def _require_image_points(self, problem: ProblemBase, stages: tuple[Box, ...]) -> None:
        """Refuse extra_image_points or image_radius where they add no collocation point on any stage: set, they
        would change nothing but the experiment's identity."""
        wanted = {"extra_image_points": self.extra_image_points, "image_radius": self.image_radius > 0}
        if not any(wanted.values()):
            return
        added = {key: 0 for key, on in wanted.items() if on}
        for box in stages:
            grid = training_grid(box, self.train_points, self.train_grid)
            images = problem.step(grid)
            if "extra_image_points" in added:
                added["extra_image_points"] += int(box.contains(images).sum())
            near = np.all(np.abs(images) <= self.image_radius, axis=1)
            if "image_radius" in added and near.any():
                further = problem.step(images[near])
                added["image_radius"] += int(np.all(np.abs(further) <= self.image_radius, axis=1).sum())
        for key, count in added.items():
            if count == 0:
                value = getattr(self, key)
                raise ConfigError(
                    f"{key}={value} adds no collocation point on {problem.name!r} (no image Phi(x_i) of any stage's "
                    "grid qualifies): it would change nothing; leave it out"
                    + (", or raise it" if key == "image_radius" else "")
                )

    # -- residuals ------------------------------------------------------------------------------
    def target_jacobian(self, problem: ProblemBase) -> np.ndarray:
        return sylvester_solution(linearize(problem), problem.A)

    def build_stage(self, problem: ProblemBase, box: Box, anchor_box: Box | None = None) -> Stage:
        """The stage on ``box``; with ``anchor_box`` also the previous stage's grid as anchor points."""
        grid = training_grid(box, self.train_points, self.train_grid)
        images = problem.step(grid)
        forcing = problem.injection(problem.output(grid))
        points = grid
        if self.extra_image_points or self.image_radius > 0:
            # collocate also at the images that fall inside the stage's box (they constrain T_hat there too), or
            # at those within image_radius of the origin whose own images are too
            keep = np.zeros(len(images), dtype=bool)
            if self.extra_image_points:
                keep |= box.contains(images)
            near = np.all(np.abs(images) <= self.image_radius, axis=1)
            if self.image_radius > 0 and near.any():  # a stage with no image near the origin adds none
                keep[near] |= np.all(np.abs(problem.step(images[near])) <= self.image_radius, axis=1)
            extra = images[keep]
            points = np.vstack([grid, extra])
            images = np.vstack([images, problem.step(extra)])
            forcing = np.vstack([forcing, problem.injection(problem.output(extra))])
        anchors = None if anchor_box is None else training_grid(anchor_box, self.train_points, self.train_grid)
        return Stage.of(box, points, images, forcing, anchors)

    def residual_function(
        self,
        problem: ProblemBase,
        stage: Stage,
        architecture: Architecture,
        dT0: torch.Tensor,
        anchor: Anchor | None = None,
    ):
        A_transpose = torch.as_tensor(problem.A).T.contiguous()
        weights = [float(np.sqrt(w)) for w in (self.w_equation, self.w_origin, self.w_jacobian)]
        M = stage.points
        K, start = stage.anchor_count, stage.anchor_start

        def residual(theta: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
            out = architecture.forward(theta, stage.inputs)
            at_points, at_images, at_origin = out[:, :M], out[:, M : 2 * M], out[:, 2 * M]
            equation = at_images - small_matmul(at_points, A_transpose) - stage.forcing
            pinning = architecture.jacobian_at_zero(theta) - dT0
            parts = [
                # rows ordered (component, point), as in the Jacobian below
                weights[0] * equation.transpose(1, 2).reshape(theta.shape[0], -1),
                weights[1] * at_origin,
                weights[2] * pinning.reshape(theta.shape[0], -1),
            ]
            if anchor is not None and K:
                drift = out[:, start : start + K].transpose(1, 2) - anchor.targets[rows]
                parts.append(float(np.sqrt(self.anchor_weight)) * drift.reshape(theta.shape[0], -1))
            return torch.cat(parts, dim=-1)

        return residual

    def jacobian_function(self, problem, stage, architecture, dT0, anchor=None):  # residual_function's arguments
        """Residuals and their Jacobian: exact (the compiled kernel, ``solvers.pinn_kernel``) for model problems,
        forward differences of the residual for the black-box solver."""
        kernel = self.loss_kernel(problem, stage, architecture, dT0, anchor)
        if self.finite_difference_jacobian():
            return _forward_difference_jacobian(kernel.residual)
        return kernel.residual_and_jacobian

    def linearise_function(self, problem, stage, architecture, dT0, anchor=None):  # residual_function's arguments
        """(theta, rows) -> (r, J^T r, J^T J) for the LM: the compiled kernel and one batched product, or
        forward differences of the compiled residual (black-box)."""
        if self.finite_difference_jacobian():
            from solvers.levenberg_marquardt import from_jacobian

            return from_jacobian(self.jacobian_function(problem, stage, architecture, dT0, anchor))
        return self.loss_kernel(problem, stage, architecture, dT0, anchor).residual_and_normal_equations

    def loss_rows(self, problem: ProblemBase, stage: Stage, dT0: torch.Tensor, anchor: Anchor | None = None):
        """The stage's loss: the functional equation at its points, the pins at 0, the anchors (if any)."""
        anchored = anchor is not None and stage.anchor_count > 0
        return LossRows(
            *stage.collocation(), stage.forcing.numpy(), np.asarray(problem.A, dtype=np.float64), dT0.numpy(),
            tuple(math.sqrt(w) for w in (self.w_equation, self.w_origin, self.w_jacobian)),
            stage.anchor_points() if anchored else None, anchor.targets.numpy() if anchored else None,
            math.sqrt(self.anchor_weight),
        )  # fmt: skip

    def loss_kernel(self, problem, stage, architecture, dT0, anchor=None) -> PinnLossKernel:  # residual_function's
        rows = self.loss_rows(problem, stage, dT0, anchor)
        return rows.kernel(architecture, gram_row_multiple=self.gram_row_multiple, gram_product=self.gram_product)

    # -- training -------------------------------------------------------------------------------
    def minimise(
        self,
        theta: torch.Tensor,
        problem: ProblemBase,
        stage: Stage,
        architecture: Architecture,
        dT0: torch.Tensor,
        anchor: Anchor | None,
    ) -> LMResult:
        """One stage's training of every network from theta (S, P): Levenberg-Marquardt on the stage's loss."""
        from solvers.levenberg_marquardt import levenberg_marquardt

        return levenberg_marquardt(theta, self.linearise_function(problem, stage, architecture, dT0, anchor), self.lm)

    def train(self, problem: ProblemBase, seeds: Sequence[int]) -> tuple[np.ndarray, list[dict]]:
        """Train one network per seed through the schedule; returns parameters (S, P) and per-seed stats.

        With ``candidates`` k > 1, k networks per seed train through the first ``choose_after`` stages and
        the one with the lowest geometric-mean stage loss goes on (its stats say which, and every candidate's).
        """
        from solvers.pinn_kernel import network_outputs

        architecture = self.architecture(problem)
        dT0 = torch.as_tensor(self.target_jacobian(problem))
        k = self.candidates
        starts = [candidate_seed(seed, j) for seed in seeds for j in range(k)]
        theta = torch.as_tensor(np.stack([architecture.initial_parameters(start, self.init) for start in starts]))
        stats = [{"stages": [], "iterations": 0, "evaluations": 0} for _ in starts]
        schedule = self.stages_for(problem)
        from tqdm.auto import tqdm  # here: it imports asyncio, 70 ms of every command's start-up

        bar = tqdm(
            schedule,
            desc=f"{self.name} {problem.name} ({len(seeds)} seeds)",
            unit="stage",
            disable=not sys.stderr.isatty(),
            leave=False,
        )
        previous = None
        for index, box in enumerate(bar, start=1):
            anchored = self.anchor_weight > 0 and previous is not None
            stage = self.build_stage(problem, box, anchor_box=previous if anchored else None)
            anchor = None
            if anchored:
                # continuation with memory: keep T_hat near the previous stage's T_hat on the previous grid
                anchor = Anchor(network_outputs(architecture, theta, torch.as_tensor(stage.anchor_points())))
            result = self.for_stage(index).minimise(theta, problem, stage, architecture, dT0, anchor)
            theta = torch.as_tensor(result.theta)
            previous = box
            for s, record in enumerate(stats):
                record["stages"].append(
                    {
                        "box": box.as_pairs(),
                        "loss": float(result.loss[s]),
                        "iterations": int(result.iterations[s]),
                        "reason": result.reasons[s].value,
                        "curve": result.loss_curve(s),  # (iterations, loss) pairs: the stage's loss curve
                    }
                )
                record["iterations"] += int(result.iterations[s])
                record["evaluations"] += int(result.evaluations[s])
                record["loss"] = float(result.loss[s])
                record["reason"] = result.reasons[s]
            if k > 1 and index == self.choose_after:
                theta, stats = _choose_candidates(theta, stats, k)
        return theta.numpy(), stats

    def for_stage(self, index: int) -> PinnSolver:
        """These settings with stage ``index``'s (1-based) iteration budget as max_iterations."""
        if index > len(self.stage_iterations):
            return self
        budget = self.stage_iterations[index - 1]
        return dataclasses.replace(self, lm=dataclasses.replace(self.lm, max_iterations=budget))

    def solve(self, problem: ProblemBase, seeds: Sequence[int]) -> list[Solution]:
        self.validate(problem)
        with single_threaded():
            return self._solve(problem, seeds)

    def _solve(self, problem: ProblemBase, seeds: Sequence[int]) -> list[Solution]:
        seeds = list(seeds)
        architecture = self.architecture(problem)
        solutions: list[Solution] = []
        for start in range(0, len(seeds), self.batch_size):
            chunk = seeds[start : start + self.batch_size]
            started = time.perf_counter()
            thetas, stats = self.train(problem, chunk)
            elapsed = (time.perf_counter() - started) / len(chunk)
            for seed, theta, record in zip(chunk, thetas, stats):
                reason: StopReason = record.pop("reason")
                finite = np.all(np.isfinite(theta)) and np.isfinite(record["loss"])
                if not finite or reason is StopReason.NON_FINITE:
                    status, message = Status.NON_FINITE, "training produced non-finite parameters or loss"
                elif reason in (StopReason.MAX_ITERATIONS, StopReason.MAX_EVALUATIONS):
                    status, message = Status.BUDGET, f"last stage stopped on the {reason.value}"
                else:
                    status, message = Status.OK, f"last stage stopped on the {reason.value}"
                record.update(
                    {"stop_reason": reason.value, "seconds_per_seed": elapsed, "stage_count": len(record["stages"])}
                )
                solutions.append(
                    Solution(
                        seed=seed,
                        status=status,
                        T_hat=as_numpy_map(architecture, theta) if finite else None,
                        message=message,
                        stats=record,
                        parameters=theta,
                    )
                )
        return solutions


def changed_settings(settings, names: Sequence[str]) -> list[str]:
    """Those of the fields ``names`` of the dataclass ``settings`` whose value differs from its class's default."""
    defaults = {f.name: f.default for f in dataclasses.fields(settings)}
    return [name for name in names if getattr(settings, name) != defaults[name]]


def _choose_candidates(theta: torch.Tensor, stats: list[dict], k: int) -> tuple[torch.Tensor, list[dict]]:
    """Of each seed's k consecutive candidates keep the one whose stage losses so far have the lowest
    geometric mean (a non-finite loss counts as worst, a zero one as the smallest positive float)."""
    tiny = np.finfo(np.float64).tiny
    with np.errstate(invalid="ignore"):
        scores = np.array(
            [np.mean(np.log(np.maximum([stage["loss"] for stage in record["stages"]], tiny))) for record in stats]
        )
    chosen = np.argmin(np.where(np.isfinite(scores), scores, np.inf).reshape(-1, k), axis=1)
    rows = np.arange(len(chosen)) * k + chosen
    kept = []
    for seed_index, row in enumerate(rows):
        record = stats[row]
        candidates = stats[seed_index * k : (seed_index + 1) * k]
        record["candidate"] = int(chosen[seed_index])
        record["candidate_losses"] = [c["loss"] for c in candidates]
        record["candidate_iterations"] = sum(c["iterations"] for c in candidates)  # all candidates', to the choice
        kept.append(record)
    return theta[torch.as_tensor(rows)], kept


def _memory_bytes() -> int:
    """This machine's physical memory (POSIX; 16 GiB assumed where it cannot be read)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 16 * 2**30


@contextlib.contextmanager
def single_threaded():
    """Training runs on one torch thread and one BLAS thread whatever the caller set (parallelism is across
    processes): at one thread each network's products are computed by one kernel call, so its numbers do not
    depend on its batch, and small batched linear algebra is faster than split across threads."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(previous)


def _forward_difference_jacobian(residual, step: float = FD_PARAMETER_STEP):
    """J[:, :, p] = (r(theta + h e_p) - r(theta)) / h, all P perturbations of all S networks in one call."""

    def residual_and_jacobian(theta: torch.Tensor, rows: torch.Tensor):
        S, P = theta.shape
        base = residual(theta, rows)
        perturbed = theta[:, None, :] + step * torch.eye(P, dtype=theta.dtype)[None]
        values = residual(perturbed.reshape(S * P, P), rows.repeat_interleave(P)).reshape(S, P, -1)
        return base, ((values - base[:, None, :]) / step).transpose(-1, -2)

    return residual_and_jacobian
