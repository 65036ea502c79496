"""KKL maps learned from simulated trajectories: the method of the public KKL-learning code bases, in this harness.

Data, two recipes (``data``; ``auto``: backward wherever the problem can be inverted; the recipe used is in every
repeat's ``stats["data"]``). Either way a pair (x(t), z(t)) is the observer z(t+1) = A z(t) + b(h(x(t))) run from
z = 0 alongside the system, kept once it has run m steps (the burn-in), so that z(t) - T(x(t)) = -A^m T(x(t - m)).

* backward (the field's: learn_observe_KKL, metakkl): ``samples`` states in the domain (uniform, or a Latin
  hypercube, ``sampling``; seeded by ``data_seed`` and the problem's name) are taken back m steps through Phi^-1
  (the problem's declared inverse, ``phi_inverse`` / ``simulate_backward``, or Newton on a model's Phi), orbits
  that cannot be inverted dropped and counted (``stats["dropped_orbits"]``), then run forward m + ``horizon``
  steps; every initial state is a pair at t = m, the later steps' states in the domain too. z(0) is then the
  series T(x0) = sum_k A^(k-1) b(h(x(-k))) cut after m terms, and each pair's error is estimated by the last
  term (``simulate_backward``); m (``burn_in``, 0: chosen) is the least at which 90% of the orbits meet
  ``burn_in_tolerance``.
* forward (the fallback for a simulator that cannot run backwards): initial states from the domain widened by
  ``cover`` of its width on each side, simulated forward; the pairs in the domain after m steps are kept. The
  burn-in (0: chosen) is the least m with ||A^m||_2 Z <= ``burn_in_tolerance`` (or, where that leaves pairs in
  fewer of the domain's cells than the network has parameters per component, the largest shorter m on a
  geometric ladder that does not), Z the largest |z|_2 met in the cover box by a pilot run (an estimate of
  max |T| there). Near 0 the states that reach the domain in m steps start from a box ~||F^-m||_2 times as wide
  (F = dPhi/dx(0); ``stats["reach"]``), so it covers the domain only where that factor is moderate.

Applicability. Linearised, a pair's error is A^m S F^-m x (S = dT/dx(0)) whichever recipe made it; where
r min_m ||A^m S F^-m||_2 (r: the domain's radius; ``growth``, ``stats["growth"]``) exceeds
``applicability_tolerance``, no burn-in makes exact pairs (A forgets slower than Phi^-1 grows: bp1, tri3) and
the family is reported not applicable, with that figure. ``stats["pair_error_bound"]`` is the data's estimate,
``stats["coverage"]`` the fraction of the 20^n cells of the domain that hold a pair (no closed form is used).

Training. The network is the PINNs' (2x5 sigmoid by default, any ``widths``; ``fixed_linear`` adds the Sylvester
solution as its linear part), trained on the regression residual T_hat(x_i) - z_i by the suite's batched
Levenberg-Marquardt with the compiled kernel's exact Jacobian (``optimizer=lm``) or by Adam (``optimizer=adam``) in
the public codes' recipe (``minibatch_minimise``), pinned at T_hat(0) = 0 (``w_origin``). With
``equation_weight`` > 0 the functional equation's residual on the PINN grid (``train_points``, ``train_grid``) is
added to the loss with that weight: the regression and the PINN families, and their mix, on one axis. One dataset
serves every repeat; the repeats differ by their networks' initialisation.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from abc import abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar

import numpy as np

from problems.base import ProblemBase
from solvers.lm_options import LMOptions, LMResult
from solvers.network import CHUNK, Architecture, as_numpy_map, rms_scale
from solvers.pinn import LossRows, PinnSolver, Stage, _memory_bytes, changed_settings
from solvers.pinn_adam import ADAM_HELP, AdamRecipe, PinnAdam, adam, output_scaled, standardised_adam
from suite.core.box import Box
from suite.core.errors import ConfigError, require_integer
from suite.core.grids import training_grid
from suite.core.lazy import lazy_module
from suite.core.linearization import linearize, sylvester_solution
from suite.core.search import Tunable

torch = lazy_module("torch")  # imported by the first training

OPTIMIZERS = ("lm", "adam")
DATA_RECIPES = ("auto", "backward", "forward")
SAMPLINGS = ("uniform", "lhs")
MAX_BACKWARD = 64  # steps back at most, for the chosen burn-in and the applicability figure
BACKWARD_KEPT = 0.9  # the chosen backward burn-in: the least m at which this fraction of the orbits is exact enough
COVERAGE_CELLS = 20  # cells per axis of the coverage count
MAX_BURN_IN = 10_000


@dataclass(frozen=True)
class Dataset:
    """The regression pairs and how they were made."""

    x: np.ndarray  # (N, n) states in the domain
    z: np.ndarray  # (N, n) the observer's state there, after the burn-in
    burn_in: int
    error_bound: float  # the estimate of every pair's |z - T(x)| (see the module's docstring)
    coverage: float  # the fraction of the domain's cells holding a pair
    reach: float  # ||F^-m||_2 (F = dPhi/dx(0)): how much wider than the domain the box is that reaches it in m steps
    recipe: str = "forward"  # backward (Phi^-1 from states in the domain, then forward) or forward (from the cover box)
    dropped: int = 0  # backward: initial states whose orbit could not be taken back m steps (Phi^-1 failed)
    growth: float = math.inf  # min over m of r ||A^m S F^-m||_2: the applicability figure (``applicability``)


@dataclass(frozen=True)
class TrajectoryRegression(PinnSolver, AdamRecipe):
    """The shared body of ``kkl-regression`` (LM, or Adam by ``optimizer``) and ``kkl-regression-adam``."""

    samples: int = 5000
    horizon: int = 5
    burn_in: int = 0
    burn_in_tolerance: float = 1e-8
    cover: float = 0.5
    data: str = "auto"
    sampling: str = "uniform"
    applicability_tolerance: float = 1e-3
    data_seed: int = 0
    equation_weight: float = 0.0
    scale_targets: bool = False
    optimizer: str = "lm"
    w_jacobian: float = 0.0
    lm: LMOptions = LMOptions(max_iterations=300)  # its budget (reports/benchmarks/families.md), not the PINNs'

    accepts: ClassVar[tuple[str, ...]] = ("model", "black-box")
    smoke_settings: ClassVar[Mapping[str, str]] = MappingProxyType(
        {"max_iterations": "2", "widths": "3", "samples": "400", "horizon": "2", "burn_in": "1", "cover": "1"}
    )
    search_space: ClassVar[Mapping[str, Tunable]] = MappingProxyType(
        {
            "samples": Tunable(300, 6000, log=True, integer=True),
            "horizon": Tunable(1, 5, integer=True),
            "max_iterations": Tunable(50, 1500, log=True, integer=True),
            "widths": Tunable(choices=("5,5", "8,8", "12,12")),
            "fixed_linear": Tunable(choices=("true", "false")),
            "data": Tunable(choices=("auto", "forward")),
        }
    )
    option_help: ClassVar[Mapping[str, str]] = MappingProxyType(
        {
            "samples": "initial states (each a trajectory): in the domain (backward data) or the cover box (forward)",
            "horizon": "steps of each trajectory kept after the burn-in (its states in the domain are pairs)",
            "burn_in": "steps simulated before pairs are kept (backward data: steps taken back through Phi^-1); 0: "
            "the least m whose pairs' error estimate is <= burn_in_tolerance",
            "burn_in_tolerance": "the pairs' error estimate (of |z - T(x)|) that sets the burn-in",
            "cover": "forward data: the box the initial states come from, the domain widened by this many widths "
            "on each side",
            "data": "backward (states in the domain taken back m steps through Phi^-1, then simulated forward from "
            "z = 0: the field's recipe), forward (from the cover box), or auto (backward where the problem can be "
            "inverted: a declared Phi^-1, or Newton on a model's Phi)",
            "sampling": "the initial states: uniform, or lhs (a Latin hypercube)",
            "applicability_tolerance": "the family is reported not applicable where min_m r ||A^m S F^-m|| (the "
            "linearised error of a pair after m steps from z = 0, r the domain's radius) exceeds this",
            "data_seed": "the seed of the initial states (with the problem's name)",
            "equation_weight": "weight of the functional equation's residual on the PINN grid (0: regression only)",
            "scale_targets": "fit the network to z / s (s: each component's RMS over the pairs), then scale its output "
            "layer by s: the public codes' target normalisation (regression only)",
            "optimizer": "lm (the suite's batched Levenberg-Marquardt, exact Jacobian) or adam",
            **ADAM_HELP,
            "max_iterations": "optimizer iterations (LM iterations, or Adam steps)",
            "train_points": "with equation_weight > 0: the equation's grid points per axis",
            "train_grid": "with equation_weight > 0: the equation grid's nodes per axis",
            "w_origin": "weight of T_hat(0) = 0 in the loss",
            "w_jacobian": "weight of dT_hat/dx(0) = dT/dx(0) in the loss (0: the data alone)",
        }
    )
    unused_settings: ClassVar[Mapping[str, str]] = MappingProxyType(
        {
            **dict.fromkeys(
                ("schedule", "candidates", "choose_after", "stage_iterations", "anchor_weight"),
                "the regression trains on one dataset in one stage",
            ),
            **dict.fromkeys(("extra_image_points", "image_radius"), "the regression's points are its data"),
            "w_equation": "the functional equation's weight is equation_weight",
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        # the datasets this solver simulated, per problem (not a field: no setting, not compared, not hashed)
        object.__setattr__(self, "_datasets", {})
        object.__setattr__(self, "_growths", {})  # the applicability figure per problem, likewise
        require_integer("samples", self.samples, maximum=1_000_000, hint=" (initial states)")
        require_integer("horizon", self.horizon, maximum=10_000, hint=" (steps kept after the burn-in)")
        require_integer("burn_in", self.burn_in, minimum=0, maximum=MAX_BURN_IN, hint=" (0: chosen from A)")
        require_integer("data_seed", self.data_seed, minimum=0, hint=" (the initial states' seed)")
        if not (math.isfinite(self.burn_in_tolerance) and self.burn_in_tolerance > 0):
            raise ConfigError(f"burn_in_tolerance must be a finite number > 0, got {self.burn_in_tolerance!r}")
        self.check_adam_recipe()
        for label in ("cover", "equation_weight"):
            value = getattr(self, label)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{label} must be a finite number >= 0, got {value!r}")
        if self.scale_targets and self.equation_weight > 0:
            raise ConfigError(
                "scale_targets rescales the regression's targets only (the mix's functional equation would need A "
                "rescaled too): leave out scale_targets or equation_weight"
            )
        if self.data not in DATA_RECIPES:
            raise ConfigError(f"data must be one of {', '.join(DATA_RECIPES)}, got {self.data!r}")
        if self.sampling not in SAMPLINGS:
            raise ConfigError(f"sampling must be one of {', '.join(SAMPLINGS)}, got {self.sampling!r}")
        if not (math.isfinite(self.applicability_tolerance) and self.applicability_tolerance > 0):
            raise ConfigError(
                f"applicability_tolerance must be a finite number > 0, got {self.applicability_tolerance!r}"
            )
        if self.optimizer not in OPTIMIZERS:
            raise ConfigError(f"optimizer must be one of {', '.join(OPTIMIZERS)}, got {self.optimizer!r}")
        if self.optimizer == "lm":
            changed = self.changed_adam_settings()
        else:
            lm_defaults = LMOptions()
            changed = [
                key
                for key in PinnAdam.unused_settings
                if hasattr(lm_defaults, key) and getattr(self.lm, key) != getattr(lm_defaults, key)
            ] + changed_settings(self, ("gram_product", "gram_row_multiple"))
        if changed:
            raise ConfigError(f"{changed[0]} has no effect {self.optimizer_text()}, or leave it out")

    @abstractmethod
    def optimizer_text(self) -> str:
        """How a refusal names the optimizer in use and the way to the other one."""

    def default_schedule(self, problem: ProblemBase) -> tuple[Box, ...]:
        return (problem.box,)

    def validate(self, problem: ProblemBase) -> None:
        self.check_problem(problem)
        data = self.dataset(problem)
        parameters = self.architecture(problem).parameter_count
        cells = round(data.coverage * COVERAGE_CELLS**problem.n)
        if self.optimizer == "lm" and cells * problem.n < parameters:
            if data.recipe == "backward":
                why = (
                    f"{data.dropped} of the {self.samples} orbits could not be taken back {data.burn_in} steps "
                    "through Phi^-1: raise samples, or lower burn_in"
                )
            else:
                why = (
                    f"near 0 the states that reach the domain in {data.burn_in} steps start from a box "
                    f"~{data.reach:.3g} times as wide (||F^-m||, F = dPhi/dx(0)); cover={self.cover:g} widens it "
                    f"{1 + 2 * self.cover:g} times: raise samples or cover, or lower burn_in (each pair's error "
                    "estimate ||A^m|| Z grows as m falls)"
                )
            raise ConfigError(
                f"{len(data.x)} pairs (samples={self.samples}, horizon={self.horizon}, {data.recipe} data: the states "
                f"in the domain after {data.burn_in} steps) lie in {cells} of the domain's {COVERAGE_CELLS**problem.n} "
                f"cells, too few to determine the network's {parameters} parameters over it by least squares: {why}"
            )
        if self.equation_weight > 0:
            problem.require_finite(training_grid(problem.box, self.train_points, self.train_grid), where="the grid")
        rows = problem.n * (len(data.x) + (self.train_points**problem.n if self.equation_weight > 0 else 0))
        needed = 8 * (CHUNK * (parameters + 1) * rows + 2 * self.batch_size * (parameters + 1) ** 2)
        if needed > _memory_bytes() // 2:
            raise ConfigError(
                f"{len(data.x)} pairs need about {needed / 2**30:.3g} GiB for the LM's normal equations, more than "
                "half of this machine's memory: lower samples or horizon, or batch_size"
            )

    # -- data -------------------------------------------------------------------------------------------------
    def chosen_burn_in(self, norms: np.ndarray, largest: float) -> tuple[int, float]:
        """The burn-in m and the pairs' error estimate ||A^m||_2 Z, from the norms ||A^k||_2 and Z (see the
        module's docstring)."""
        if self.burn_in:
            return self.burn_in, float(norms[min(self.burn_in, len(norms) - 1)] * largest)
        below = np.flatnonzero(norms * largest <= self.burn_in_tolerance)
        if not len(below):
            raise ConfigError(
                f"||A^m|| Z does not fall below burn_in_tolerance={self.burn_in_tolerance:g} within {MAX_BURN_IN} "
                "steps (A's spectral radius near 1): raise burn_in_tolerance or give burn_in"
            )
        m = max(int(below[0]), 1)
        return m, float(norms[m] * largest)

    def dataset(self, problem: ProblemBase) -> Dataset:
        """The pairs (x(t), z(t)), t in [m, m + horizon), of the trajectories from the seeded initial states (made
        once per solver and problem object: the stage, the kernel and the statistics all read it)."""
        if problem not in self._datasets:
            self._datasets[problem] = self.simulate(problem)
        return self._datasets[problem]

    def recipe(self, problem: ProblemBase) -> str:
        """The data recipe this solver uses on ``problem``: ``data``, with auto resolved."""
        if self.data == "auto":
            return "backward" if problem.can_step_back else "forward"
        return self.data

    def initial_states(self, problem: ProblemBase, box: Box) -> np.ndarray:
        """``samples`` states in ``box``, uniform or a Latin hypercube, seeded by data_seed and the problem's name."""
        seed = np.random.SeedSequence([self.data_seed, zlib.crc32(problem.name.encode())])
        if self.sampling == "lhs":
            from scipy.stats import qmc

            unit = qmc.LatinHypercube(d=problem.n, rng=np.random.default_rng(seed)).random(self.samples)
            return np.asarray(box.lower) + unit * box.widths
        return np.random.default_rng(seed).uniform(box.lower, box.upper, size=(self.samples, problem.n))

    def simulate(self, problem: ProblemBase) -> Dataset:
        if self.recipe(problem) == "backward":
            return self.simulate_backward(problem)
        return self.simulate_forward(problem)

    def simulate_backward(self, problem: ProblemBase) -> Dataset:
        """The field's recipe: states x0 in the domain, taken back m steps through Phi^-1 (orbits that cannot be
        inverted dropped and counted), then x and z (from z(-m) = 0) simulated forward. Then z(0) is the series
        T(x0) = sum_k A^(k-1) b(h(x(-k))) cut after its m-th term, and each pair's error is estimated by that last
        term, |A^(m-1) b(h(x(-m)))| (the tail's first term where the series converges geometrically; no T is
        used). The burn-in m (``burn_in``, 0: chosen) is the least m <= MAX_BACKWARD at which at least
        BACKWARD_KEPT of the initial states have an estimate <= burn_in_tolerance (else the m with the most); the
        largest estimate is the data's error bound (every orbit that went back is kept: dropping the inexact
        ones would empty the region they come from, near a pole of T, say)."""
        if not problem.can_step_back:
            problem.step_back(np.zeros((1, problem.n)))  # raises: the problem's own sentence
        x0 = self.initial_states(problem, problem.box)
        A = np.asarray(problem.A, dtype=np.float64)
        alive = np.ones(len(x0), dtype=bool)
        orbit, power = x0.copy(), np.eye(problem.n)
        snapshots: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # per m: alive, x(-m), the estimates
        with np.errstate(all="ignore"):
            for _ in range(self.burn_in or MAX_BACKWARD):
                index = np.flatnonzero(alive)
                back, ok = problem.step_back(orbit[index])
                alive[index[~ok]] = False
                orbit[index[ok]] = back[ok]
                estimate = np.full(len(x0), np.inf)
                terms = problem._raw_injection(problem._raw_output(orbit[alive])) @ power.T
                estimate[alive] = np.linalg.norm(terms, axis=1)
                estimate[~np.isfinite(estimate)] = np.inf
                snapshots.append((alive.copy(), orbit.copy(), estimate))
                power = A @ power
                exact = np.count_nonzero(estimate <= self.burn_in_tolerance)
                if not alive.any() or (not self.burn_in and exact >= BACKWARD_KEPT * len(x0)):
                    break
        if self.burn_in:
            m = len(snapshots)
        else:
            counts = [np.count_nonzero(e <= self.burn_in_tolerance) for _, _, e in snapshots]
            m = next((k for k, c in enumerate(counts, 1) if c >= BACKWARD_KEPT * len(x0)), int(np.argmax(counts)) + 1)
        alive, start, estimate = snapshots[m - 1]
        kept = alive  # an orbit whose estimate exceeds the tolerance stays: its states are often where no other is
        bound = float(np.max(estimate[kept])) if kept.any() else math.inf
        xs, zs, _ = _trajectories(problem, start[kept], m + self.horizon, m, problem.box)
        return Dataset(
            xs, zs, m, bound, _coverage(problem.box, xs), _reach(problem, m), "backward", int((~kept).sum()),
            self.growth(problem),
        )  # fmt: skip

    def growth(self, problem: ProblemBase) -> float:
        """The applicability figure: min over 1 <= m <= MAX_BACKWARD of r ||A^m S F^-m||_2, the linearised error
        |A^m S x(-m)| of a pair whose state x(0) = F^m x(-m) lies at the domain's radius r (the largest |x|_2 of
        its corners), whichever way the data are made: trajectory regression from z = 0 cannot make pairs more
        accurate than this near the origin (inf where F is singular). Computed once per problem object."""
        if problem not in self._growths:
            self._growths[problem] = self._growth(problem)
        return self._growths[problem]

    def _growth(self, problem: ProblemBase) -> float:
        A = np.asarray(problem.A, dtype=np.float64)
        linear = linearize(problem)
        try:
            inverse = np.linalg.inv(np.asarray(linear.F, dtype=np.float64))
        except np.linalg.LinAlgError:
            return math.inf
        S = sylvester_solution(linear, A)
        radius = float(np.max(np.linalg.norm(np.array(np.meshgrid(*problem.box.as_pairs())).reshape(problem.n, -1).T,
                                             axis=1)))  # fmt: skip
        best, left, right = math.inf, np.eye(problem.n), np.eye(problem.n)
        with np.errstate(all="ignore"):
            for _ in range(MAX_BACKWARD):
                left, right = A @ left, right @ inverse
                value = float(np.linalg.norm(left @ S @ right, 2)) * radius
                if not math.isfinite(value):
                    break
                best = min(best, value)
        return best

    def applicable(self, problem: ProblemBase) -> bool:
        return self.growth(problem) <= self.applicability_tolerance

    def simulate_forward(self, problem: ProblemBase) -> Dataset:
        cover = problem.box.widened(self.cover)
        x0 = self.initial_states(problem, cover)
        norms = _power_norms(np.asarray(problem.A, dtype=np.float64))
        # a pilot run: z(t) -> T(x(t)), so the largest |z| met in the cover box estimates Z = max |T| there
        pilot = self.burn_in or max(int(np.flatnonzero(norms <= self.burn_in_tolerance)[:1].sum()), 1)
        largest = _trajectories(problem, x0, pilot + self.horizon, pilot, cover)[2]
        burn_in, bound = self.chosen_burn_in(norms, largest)
        xs, zs, _ = _trajectories(problem, x0, burn_in + self.horizon, burn_in, problem.box)
        if not self.burn_in:  # where the chosen burn-in leaves too few cells, the largest shorter one that does not
            # the parameter count only (the fixed linear part with scale_targets needs these very pairs)
            needed = math.ceil(Architecture(problem.n, self.widths, self.activation).parameter_count / problem.n)
            ladder = sorted({max(1, int(burn_in * 0.8**k)) for k in range(64)}, reverse=True)
            for shorter in ladder[1:]:
                if _cells(problem.box, xs) >= needed:
                    break
                burn_in, bound = shorter, float(norms[shorter] * largest)
                xs, zs, _ = _trajectories(problem, x0, burn_in + self.horizon, burn_in, problem.box)
        return Dataset(
            xs, zs, burn_in, bound, _coverage(problem.box, xs), _reach(problem, burn_in), "forward", 0,
            self.growth(problem),
        )  # fmt: skip

    # -- target scaling ---------------------------------------------------------------------------------------
    def target_scale(self, problem: ProblemBase) -> np.ndarray:
        """s (n,): each component's RMS of z over the pairs (1 where that is 0), the targets' scale with
        ``scale_targets``; ones without it."""
        return rms_scale(self.dataset(problem).z if self.scale_targets else np.zeros((0, problem.n)), problem.n)

    def target_jacobian(self, problem: ProblemBase) -> np.ndarray:
        """dT/dx(0) of what the network is trained to: T's, or T / s row by row with ``scale_targets``."""
        return super().target_jacobian(problem) / self.target_scale(problem)[:, None]

    def network_architecture(self, problem: ProblemBase) -> Architecture:
        """The network each repeat stores: the trained one (``architecture``), or with ``scale_targets`` the one
        whose output is s times it (its fixed linear part, if any, T's own)."""
        if not self.scale_targets:
            return self.architecture(problem)
        linear = tuple(map(tuple, super().target_jacobian(problem))) if self.fixed_linear else None
        return Architecture(problem.n, self.widths, self.activation, linear)

    # -- training ---------------------------------------------------------------------------------------------
    def build_stage(self, problem: ProblemBase, box: Box, anchor_box: Box | None = None) -> Stage:
        """One stage: the regression pairs (as the kernel's points and images, with A = 0 and the pairs' z as the
        forcing), or with equation_weight > 0 the PINN grid's stage with the pairs as anchor points."""
        data = self.dataset(problem)
        if self.equation_weight > 0:
            grid = training_grid(problem.box, self.train_points, self.train_grid)
            points, images = grid, problem.step(grid)
            forcing = problem.injection(problem.output(grid))
        else:
            points, images, forcing = data.x, data.x, data.z / self.target_scale(problem)
        return Stage.of(box, points, images, forcing, data.x if self.equation_weight > 0 else None)

    def loss_rows(self, problem, stage, dT0, anchor=None) -> LossRows:
        """The regression residual T_hat(x_i) - z_i (A = 0, the pairs as points and images), or with
        equation_weight > 0 the functional equation on the PINN grid with the pairs as every network's anchors."""
        mixed = self.equation_weight > 0
        weights = (math.sqrt(self.equation_weight) if mixed else 1.0, math.sqrt(self.w_origin),
                   math.sqrt(self.w_jacobian))  # fmt: skip
        if not mixed:
            zeros = np.zeros((problem.n, problem.n))
            return LossRows(*stage.collocation(), stage.forcing.numpy(), zeros, dT0.numpy(), weights)
        z = self.dataset(problem).z
        shared = np.broadcast_to(z.T[None], (self.batch_size * self.candidates, *z.T.shape))
        return LossRows(
            *stage.collocation(), stage.forcing.numpy(), np.asarray(problem.A, dtype=np.float64), dT0.numpy(),
            weights, stage.anchor_points(), np.ascontiguousarray(shared), 1.0,
        )  # fmt: skip

    def minimise(self, theta, problem, stage, architecture, dT0, anchor) -> LMResult:
        if self.optimizer == "adam" and self.equation_weight > 0:  # the mix: full-batch Adam on the whole loss
            kernel = self.loss_kernel(problem, stage, architecture, dT0, anchor)
            return adam(kernel, theta, self.lm.max_iterations, self.adam_options())
        if self.optimizer == "adam":
            return self.minibatch_minimise(theta, problem, stage, architecture, dT0)
        return super().minimise(theta, problem, stage, architecture, dT0, anchor)

    def minibatch_minimise(self, theta, problem, stage, architecture, dT0) -> LMResult:
        """The public codes' recipe (``solvers.pinn_adam.standardised_adam``, after learn_observe_KKL's
        ``Learner``: Adam on mini-batches over epochs, x standardised, a held-out validation split, a schedule,
        the best checkpoint kept) on the regression residual T_hat(x_i) - z_i (the kernel with A = 0 and the
        pairs as points and images); its targets z / s_z with ``scale_targets`` (kkl-regression-adam's default,
        applied to the dataset: ``target_scale``)."""
        return standardised_adam(architecture, theta.numpy(), self.loss_rows(problem, stage, dT0),
                                 self.adam_options(), self.epoch_options(), self.data_seed)  # fmt: skip

    def diagnosis(self, problem: ProblemBase, solutions) -> str | None:
        """What limits the maps: the data, where its pairs are inexact or miss much of the domain (shown by
        ``obsbench solve`` in place of the iteration budget's hint)."""
        data = self.dataset(problem)
        if data.error_bound <= self.burn_in_tolerance and data.coverage >= 0.5:
            return None
        return (
            f"the data limit these maps: {len(data.x)} pairs after a burn-in of {data.burn_in} steps, each "
            f"exact to ~{data.error_bound:.2g} (||A^m|| Z), in {data.coverage:.0%} of the domain's cells; outside "
            "them T_hat extrapolates (more iterations fit the pairs, not the domain): raise samples or cover, or "
            "add the functional equation (--set equation_weight=1)"
        )

    def _solve(self, problem: ProblemBase, seeds):
        solutions = super()._solve(problem, seeds)
        if self.scale_targets:  # the trained networks fit z / s: each one's output layer times s fits z
            stored, scale = self.network_architecture(problem), self.target_scale(problem)
            solutions = [
                solution
                if solution.T_hat is None
                else _with_parameters(solution, stored, output_scaled(stored, solution.parameters, scale))
                for solution in solutions
            ]
        data = self.dataset(problem)
        for solution in solutions:
            solution.stats.update(
                {"pairs": len(data.x), "burn_in": data.burn_in, "pair_error_bound": data.error_bound,
                 "coverage": data.coverage, "reach": data.reach, "data": data.recipe, "dropped_orbits": data.dropped,
                 "growth": data.growth, "applicable": bool(data.growth <= self.applicability_tolerance)}
            )  # fmt: skip
        return solutions


def _with_parameters(solution, architecture: Architecture, theta: np.ndarray):
    """``solution`` holding the network ``theta`` of ``architecture`` (its map and its stored parameters)."""
    return dataclasses.replace(solution, parameters=theta, T_hat=as_numpy_map(architecture, theta))


def _power_norms(A: np.ndarray) -> np.ndarray:
    """||A^k||_2 for k = 0 .. MAX_BURN_IN (cut where they underflow)."""
    norms, power = [], np.eye(len(A))
    for _ in range(MAX_BURN_IN + 1):
        norms.append(float(np.linalg.norm(power, 2)))
        if norms[-1] < 1e-300:
            break
        power = power @ A
    return np.array(norms)


def _trajectories(
    problem: ProblemBase, x: np.ndarray, steps: int, burn_in: int, box: Box
) -> tuple[np.ndarray, np.ndarray, float]:
    """Simulate the system and the observer (z(0) = 0) from ``x`` for ``steps`` steps: the pairs (x(t), z(t)) with
    t >= burn_in and x(t) in ``box``, and the largest finite |z(t)|_2 (t >= 1) with x(t) in ``box``."""
    z = np.zeros_like(x)
    A_t = np.asarray(problem.A, dtype=np.float64).T
    kept_x, kept_z, largest = [], [], 0.0
    with np.errstate(all="ignore"):
        for t in range(steps):
            inside = box.contains(x) & np.all(np.isfinite(z), axis=1)
            if t >= 1 and inside.any():
                largest = max(largest, float(np.max(np.linalg.norm(z[inside], axis=1))))
            if t >= burn_in:
                kept_x.append(x[inside])
                kept_z.append(z[inside])
            alive = np.all(np.isfinite(x), axis=1)
            x, z = x[alive], z[alive]
            if not len(x):
                break
            z = z @ A_t + problem._raw_injection(problem._raw_output(x))
            x = problem._raw_step(x)
    n = x.shape[1]
    xs = np.vstack(kept_x) if kept_x else np.zeros((0, n))
    zs = np.vstack(kept_z) if kept_z else np.zeros((0, n))
    return xs, zs, largest


def _reach(problem: ProblemBase, steps: int) -> float:
    """||F^-steps||_2 for F = dPhi/dx(0) (inf where F is singular or the power overflows)."""
    F = np.asarray(linearize(problem).F, dtype=np.float64)
    with np.errstate(all="ignore"):
        try:
            inverse = np.linalg.inv(F)
        except np.linalg.LinAlgError:
            return math.inf
        norm = float(np.linalg.norm(np.linalg.matrix_power(inverse, steps), 2))
    return norm if math.isfinite(norm) else math.inf


def _cells(box: Box, points: np.ndarray) -> int:
    """How many of the box's COVERAGE_CELLS^n cells hold at least one of ``points``."""
    if not len(points):
        return 0
    cells = np.floor((points - np.array(box.lower)) / box.widths * COVERAGE_CELLS).astype(np.int64)
    return len(np.unique(np.clip(cells, 0, COVERAGE_CELLS - 1), axis=0))


def _coverage(box: Box, points: np.ndarray) -> float:
    """The fraction of the box's COVERAGE_CELLS^n cells that hold at least one of ``points``."""
    return _cells(box, points) / COVERAGE_CELLS**box.n


@dataclass(frozen=True)
class KKLRegression(TrajectoryRegression):
    name: ClassVar[str] = "kkl-regression"
    title: ClassVar[str] = "KKL regression"

    def optimizer_text(self) -> str:
        other = "adam" if self.optimizer == "lm" else "lm"
        return f"with optimizer={self.optimizer}: set optimizer={other}"


@dataclass(frozen=True)
class KKLRegressionAdam(TrajectoryRegression):
    """``kkl-regression`` with ``optimizer=adam``: registered apart so that a profile can list both optimizers."""

    optimizer: str = "adam"
    scale_targets: bool = True  # the public codes' recipe: scaled targets

    name: ClassVar[str] = "kkl-regression-adam"
    title: ClassVar[str] = "KKL regression (Adam)"
    smoke_settings: ClassVar[Mapping[str, str]] = MappingProxyType(
        {"epochs": "2", "widths": "3", "samples": "400", "horizon": "2", "burn_in": "1", "cover": "1"}
    )
    search_space: ClassVar[Mapping[str, Tunable]] = MappingProxyType(
        {
            "samples": Tunable(300, 6000, log=True, integer=True),
            "learning_rate": Tunable(1e-4, 3e-2, log=True),
            "epochs": Tunable(30, 400, log=True, integer=True),
            "minibatch": Tunable(choices=("16", "32", "64", "128")),
            "widths": Tunable(choices=("5,5", "16,16", "32,32")),
            "activation": Tunable(choices=("sigmoid", "tanh")),
            "fixed_linear": Tunable(choices=("true", "false")),
        }
    )

    def optimizer_text(self) -> str:
        return "with Adam: use kkl-regression for the LM"

    unused_settings: ClassVar[Mapping[str, str]] = MappingProxyType(
        {
            **TrajectoryRegression.unused_settings,
            **PinnAdam.unused_settings,
            "max_iterations": "kkl-regression-adam runs epochs over mini-batches (epochs, minibatch, patience)",
            "optimizer": "kkl-regression-adam is kkl-regression with optimizer=adam (use kkl-regression for lm)",
        }
    )


SOLVERS = (KKLRegression, KKLRegressionAdam)
