"""The designed observer: z(t+1) = A z(t) + b(y(t)), x_hat(t) = T_hat^{-1}(z(t)) by Newton's method.

Everything is batched over P trajectories at once (arrays (P, n)), so the paper's single runs and the
convergence study over a grid of initial states are the same code. Time is indexed from 0 here: the
paper's z(1) = 0 is our z(0) = 0.

Newton solves T_hat(x) = z for x. A trained network or a power series runs the whole iteration in compiled
loops (``suite.newton_kernel``, its Jacobian by the chain rule); any other map runs it here, batched, its
Jacobian from autograd when the map offers a torch form (``map.torch``: closed forms) and from central
differences otherwise. A step that does not lower the residual is halved (backtracking); where no halving
helps, a steepest-descent step on |T_hat(x) - z|^2 is tried; a point that still does not converge is
recorded with its residual, never raised.

Newton from the previous estimate (the paper's observer) cannot reach a state across a pole of T: the
residual is infinite there, so no safeguarded step crosses it. bp2's T has the pole x1 = -1, and its true
trajectories from x2 <= -0.6 cross it and settle at x1 = -2.6 .. -11.9, where the closed-form inverse follows
them and Newton runs off to x1 -> +inf (where T1 comes closest to z). ``restarts_per_axis`` adds a restart
set: where Newton from the warm start does not converge, it is run again from every point of an equispaced
grid over the domain widened by ``restart_margin`` domain widths on each side, and the converged solution
nearest the warm start is kept.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import torch

from problems.base import ModelProblem, ProblemBase
from solvers.base import DifferentiableMap
from solvers.network import NetworkMap
from solvers.power_series import PowerSeries
from suite.core.box import Box
from suite.core.errors import ConfigError, require_integer
from suite.core.grids import equispaced_grid
from suite.newton_kernel import CompiledMap

SETTLE_THRESHOLD = 1e-3
OUTSIDE_SLACK = 0.1  # a trajectory leaves the domain when it goes further out than this fraction of its width
STEADY_TAIL = 10  # the steady error: the largest estimation error over the horizon's last this many steps


def estimation_error(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """|estimate - truth|_inf over the last axis; inf where either is not finite."""
    with np.errstate(invalid="ignore"):
        error = np.max(np.abs(estimate - truth), axis=-1)
    return np.where(np.isfinite(error), error, np.inf)


def settle_steps(error: np.ndarray, threshold: float = SETTLE_THRESHOLD) -> np.ndarray:
    """Per trajectory of an error (steps, P): the first step after which it stays below ``threshold`` to the
    horizon; -1 for never."""
    below = error < threshold
    # stays below from t on <=> every later step is below: a reversed cumulative AND
    stays = np.flip(np.logical_and.accumulate(np.flip(below, axis=0), axis=0), axis=0)
    return np.where(stays.any(axis=0), np.argmax(stays, axis=0), -1)


def check_noise(noise: float) -> None:
    if not (isinstance(noise, int | float) and np.isfinite(noise) and noise >= 0):
        raise ConfigError(f"measurement noise must be a finite number >= 0 (a standard deviation), got {noise!r}")


def add_noise(y: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray:
    """y + noise * N(0, 1), one draw per output value in C order (the observer and the filters draw alike, so
    that one seed gives them the same noise)."""
    return y + noise * rng.standard_normal(np.shape(y)) if noise > 0 else y


def steady_errors(error: np.ndarray, tail: int = STEADY_TAIL) -> np.ndarray:
    """Per trajectory of an error (steps, P): its largest value over the last ``tail`` steps."""
    return np.max(error[-tail:], axis=0)


@dataclass(frozen=True)
class NewtonOptions:
    """The paper's settings by default: tolerance 1e-6 relative and absolute, initial guess (0.1, ..., 0.1)."""

    abs_tol: float = 1e-6
    rel_tol: float = 1e-6
    max_iterations: int = 50
    max_halvings: int = 30
    initial_guess: float = 0.1
    restarts_per_axis: int = 0  # 0: the paper's Newton, warm-started only; k: a k^n restart grid where it fails
    restart_margin: float = 1.0  # the restart grid spans the domain widened by this many widths on each side
    restart_max_iterations: int = 10  # per restart: from a grid point Newton either converges fast or not
    restart_max_halvings: int = 10
    restart_patience: int = 3  # an observer stops restarting a trajectory after this many futile restart sets

    def __post_init__(self) -> None:
        for label in ("abs_tol", "rel_tol"):
            if not getattr(self, label) >= 0:
                raise ConfigError(f"Newton {label} must be >= 0, got {getattr(self, label)!r}")
        if self.abs_tol == 0 and self.rel_tol == 0:
            raise ConfigError("Newton abs_tol and rel_tol cannot both be 0: the iteration could never stop")
        for label in (
            "max_iterations",
            "max_halvings",
            "restart_max_iterations",
            "restart_max_halvings",
            "restart_patience",
        ):
            value = getattr(self, label)
            require_integer(f"Newton {label}", value)
        if self.restarts_per_axis != 0:
            require_integer("Newton restarts_per_axis", self.restarts_per_axis, hint=" or 0 for no restarts")
        if not (np.isfinite(self.restart_margin) and self.restart_margin >= 0):
            raise ConfigError(f"Newton restart_margin must be finite and >= 0, got {self.restart_margin!r}")

    @property
    def name(self) -> str:
        """How the report names this inverse."""
        if not self.restarts_per_axis:
            return "Newton"
        return f"Newton + restarts ({self.restarts_per_axis} per axis)"

    def restart_points(self, domain: Box) -> np.ndarray | None:
        """The restart grid (K^n, n) over the domain widened by restart_margin of its width on each side, or
        None without restarts."""
        if not self.restarts_per_axis:
            return None
        return equispaced_grid(domain.widened(self.restart_margin), self.restarts_per_axis)


@dataclass(frozen=True)
class NewtonResult:
    """Per point: the estimate, whether |T(x) - z|_inf <= abs_tol + rel_tol |z|_inf, iterations, residual."""

    x: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    damped: np.ndarray  # iterations that needed a halved or steepest-descent step
    restarted: np.ndarray | None = None  # rows that ran the restart set (None: no restart set given)


def dense(T: Callable) -> Callable:
    """``T`` as the observer evaluates it: a trained network or a power series as a ``CompiledMap`` (values,
    Jacobian and Newton in compiled loops), anything else as it is."""
    if isinstance(T, NetworkMap):
        return CompiledMap.of_network(T.architecture, T.params)
    if isinstance(T, PowerSeries):
        return CompiledMap.of_polynomial(np.asarray(T.coefficients, dtype=np.float64), T.monomials.exponents)
    return T


def _values(T: Callable, x: np.ndarray) -> np.ndarray:
    with np.errstate(all="ignore"):
        if isinstance(T, DifferentiableMap):
            with torch.no_grad():
                return T.torch(torch.as_tensor(x, dtype=torch.float64)).numpy()
        return np.asarray(T(x), dtype=np.float64)


def values_and_jacobian(T: Callable, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """T at points (P, n) and its Jacobian (P, n, n), J[p, i, j] = dT_i/dx_j (x_p)."""
    P, n = x.shape
    if isinstance(T, CompiledMap):
        with np.errstate(all="ignore"):
            return T.values_and_jacobian(x)
    if isinstance(T, DifferentiableMap):
        point = torch.as_tensor(x, dtype=torch.float64).clone().requires_grad_(True)
        values = T.torch(point)
        rows = []
        for i in range(n):
            (grad,) = torch.autograd.grad(values[:, i].sum(), point, retain_graph=i < n - 1)
            rows.append(grad)  # T is pointwise, so the sum's gradient is each point's row i
        return values.detach().numpy(), torch.stack(rows, dim=1).numpy()
    values = _values(T, x)
    step = np.finfo(np.float64).eps ** (1 / 3) * np.maximum(1.0, np.abs(x))
    jacobian = np.empty((P, n, n))
    for j in range(n):
        offset = np.zeros_like(x)
        offset[:, j] = step[:, j]
        jacobian[:, :, j] = (_values(T, x + offset) - _values(T, x - offset)) / (2 * step[:, j : j + 1])
    return values, jacobian


def _residual_norms(T: Callable, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|T(x) - z| in the max norm (the stopping test) and the 2-norm (the merit a step must lower: the max norm
    would reject a step that improves every coordinate but the worst one)."""
    with np.errstate(all="ignore"):
        r = _values(T, x) - z
        worst, merit = np.max(np.abs(r), axis=1), np.linalg.norm(r, axis=1)
    finite = np.isfinite(merit)
    return np.where(finite, worst, np.inf), np.where(finite, merit, np.inf)


def _first_improving(
    T: Callable, base: np.ndarray, direction: np.ndarray, scales: np.ndarray, z: np.ndarray, current: np.ndarray
):
    """Per row p, the first scale s (in order) with |T(base_p + s direction_p) - z_p|_2 < current_p, every scale
    evaluated in one call of T. Returns (found (P,), and for the found rows the point, max-norm and 2-norm)."""
    H, (P, n) = len(scales), base.shape
    candidates = base[None] + scales[:, None, None] * direction[None]  # (H, P, n)
    worst, norm = _residual_norms(T, candidates.reshape(H * P, n), np.tile(z, (H, 1)))
    worst, norm = worst.reshape(H, P), norm.reshape(H, P)
    better = norm < current[None]
    found = better.any(axis=0)
    first = better.argmax(axis=0)[found]
    columns = np.flatnonzero(found)
    return found, candidates[first, columns], worst[first, columns], norm[first, columns]


def newton_inverse(
    T: Callable,
    z: np.ndarray,
    x0: np.ndarray,
    options: NewtonOptions = NewtonOptions(),
    restarts: np.ndarray | None = None,
    may_restart: np.ndarray | None = None,
) -> NewtonResult:
    """Solve T(x) = z at every row of z (P, n), starting from x0 (P, n); where that does not converge and
    ``restarts`` (K, n) are given, from each restart point too (all failed rows x K restarts in one batch;
    only rows where ``may_restart`` (P,) is true, if given), keeping the converged solution nearest x0.
    Iterations count every run a row needed."""
    T = dense(T)
    result = _newton_from(T, z, x0, options)
    if restarts is None or not len(restarts):
        return result
    retry = ~result.converged if may_restart is None else ~result.converged & may_restart
    if not retry.any():
        return dataclasses.replace(result, restarted=retry)
    z = np.atleast_2d(np.asarray(z, dtype=np.float64))
    start = np.array(np.broadcast_to(np.asarray(x0, dtype=np.float64), z.shape))
    failed = np.flatnonzero(retry)
    F, K = len(failed), len(restarts)
    restart_options = dataclasses.replace(
        options, max_iterations=options.restart_max_iterations, max_halvings=options.restart_max_halvings
    )
    again = _newton_from(T, np.repeat(z[failed], K, axis=0), np.tile(restarts, (F, 1)), restart_options)
    solutions = again.x.reshape(F, K, -1)
    with np.errstate(invalid="ignore", over="ignore"):  # a diverged restart's distance is inf: never chosen
        distance = np.linalg.norm(np.where(np.isfinite(start[failed]), start[failed], 0)[:, None] - solutions, axis=2)
    score = np.where(again.converged.reshape(F, K) & np.isfinite(distance), distance, np.inf)
    best = score.argmin(axis=1)
    found = np.isfinite(score[np.arange(F), best])
    x, converged, residual = result.x.copy(), result.converged.copy(), result.residual.copy()
    rows, picked = failed[found], best[found]
    x[rows] = solutions[found, picked]
    converged[rows] = True
    residual[rows] = again.residual.reshape(F, K)[found, picked]
    iterations, damped = result.iterations.copy(), result.damped.copy()
    iterations[failed] += again.iterations.reshape(F, K).sum(axis=1)
    damped[failed] += again.damped.reshape(F, K).sum(axis=1)
    return NewtonResult(x, converged, iterations, residual, damped, retry)


def _newton_from(T: Callable, z: np.ndarray, x0: np.ndarray, options: NewtonOptions) -> NewtonResult:
    """Safeguarded Newton from x0 (P, n) for every row of z (P, n) (a ``CompiledMap``'s in its compiled loop,
    the same iteration point by point)."""
    z = np.atleast_2d(np.asarray(z, dtype=np.float64))
    if isinstance(T, CompiledMap):
        with np.errstate(all="ignore"):
            solved = T.newton(z, x0, options.abs_tol, options.rel_tol, options.max_iterations, options.max_halvings)
        return NewtonResult(*solved)
    x = np.array(np.broadcast_to(np.asarray(x0, dtype=np.float64), z.shape))
    P = len(z)
    tolerance = options.abs_tol + options.rel_tol * np.max(np.abs(z), axis=1)
    iterations = np.zeros(P, dtype=np.int64)
    damped = np.zeros(P, dtype=np.int64)
    residual, merit = _residual_norms(T, x, z)
    converged = residual <= tolerance
    stalled = np.zeros(P, dtype=bool)
    for _ in range(options.max_iterations):
        active = ~converged & ~stalled
        if not active.any():
            break
        index = np.flatnonzero(active)
        xa, za = x[index], z[index]
        values, jacobian = values_and_jacobian(T, xa)
        r = values - za
        with np.errstate(all="ignore"):
            try:
                step = np.linalg.solve(jacobian, -r[..., None])[..., 0]
            except np.linalg.LinAlgError:
                step = np.full_like(xa, np.nan)
            singular = ~np.all(np.isfinite(step), axis=1)
            if singular.any():
                step[singular] = (-np.linalg.pinv(jacobian[singular]) @ r[singular][..., None])[..., 0]
        current = merit[index]
        trial_x, trial_worst, trial_merit = xa.copy(), residual[index].copy(), current.copy()
        worst, norm = _residual_norms(T, xa + step, za)
        accepted = norm < current
        trial_x[accepted], trial_worst[accepted], trial_merit[accepted] = (
            (xa + step)[accepted],
            worst[accepted],
            norm[accepted],
        )
        rows = np.flatnonzero(~accepted)
        if len(rows):  # halved Newton steps, 1/2 .. 1/2^max_halvings, all tried in one call
            scales = 0.5 ** np.arange(1, options.max_halvings + 1)
            found, candidate, worst, norm = _first_improving(T, xa[rows], step[rows], scales, za[rows], current[rows])
            kept = rows[found]
            trial_x[kept], trial_worst[kept], trial_merit[kept] = candidate, worst, norm
            accepted[kept] = True
            damped[index[kept]] += 1
        rows = np.flatnonzero(~accepted)
        if len(rows):
            # steepest descent on |T(x) - z|^2 / 2 with a backtracked length, for points Newton could not improve
            gradient = np.einsum("pij,pi->pj", jacobian[rows], r[rows])
            length = current[rows] / np.maximum(np.linalg.norm(gradient, axis=1), 1e-300)
            scales = 0.5 ** np.arange(options.max_halvings)
            found, candidate, worst, norm = _first_improving(
                T, xa[rows], -length[:, None] * gradient, scales, za[rows], current[rows]
            )
            kept = rows[found]
            trial_x[kept], trial_worst[kept], trial_merit[kept] = candidate, worst, norm
            accepted[kept] = True
            damped[index[kept]] += 1
        iterations[index] += 1
        x[index], residual[index], merit[index] = trial_x, trial_worst, trial_merit
        stalled[index[~accepted]] = True
        converged = residual <= tolerance
    return NewtonResult(x, converged, iterations, residual, damped)


def initial_state_array(problem: ProblemBase, initial_states: np.ndarray) -> np.ndarray:
    """The initial states as a float64 array (P, n), refused where they do not have the problem's n coordinates."""
    x = np.atleast_2d(np.asarray(initial_states, dtype=np.float64))
    if x.shape[1] != problem.n:
        raise ConfigError(f"initial states must have {problem.n} coordinates for {problem.name!r}, got {x.shape[1]}")
    return x


def leaves_domain(problem: ProblemBase, x: np.ndarray) -> np.ndarray:
    """Per trajectory of states x (steps, P, n): whether it goes further out of the domain box than
    OUTSIDE_SLACK of its width (trajectories that only graze the box's edge stay in)."""
    return ~np.all(problem.box.contains(x, slack=OUTSIDE_SLACK), axis=0)


def step_system(problem: ProblemBase, x: np.ndarray) -> np.ndarray:
    """Phi without the finiteness refusal: a trajectory that leaves the maps' domain turns non-finite and is
    recorded as such."""
    with np.errstate(all="ignore"):
        return problem._raw_step(x)


@dataclass(frozen=True)
class ObserverRun:
    """Trajectories (steps, P, n) of the system, the observer and its estimates; Newton's record (steps, P)."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    x_hat: np.ndarray
    newton_converged: np.ndarray
    newton_iterations: np.ndarray
    newton_residual: np.ndarray
    newton_damped: np.ndarray
    x_exact_newton: np.ndarray | None = None  # Newton on the exact T, same z: the inversion's own error
    x_analytic: np.ndarray | None = None  # T^{-1} of the analytic observer's z, started at T(analytic_start)
    inverse_seconds: float = 0.0  # CPU seconds spent inverting T_hat (Newton, or evaluating the decoder)
    extra: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return self.x.shape[0]

    @property
    def error(self) -> np.ndarray:
        """|x_hat(t) - x(t)|_inf, (steps, P); inf where either is not finite."""
        return estimation_error(self.x_hat, self.x)

    def settle_step(self, threshold: float = SETTLE_THRESHOLD, estimate: np.ndarray | None = None) -> np.ndarray:
        """First step after which the error stays below ``threshold`` to the horizon; -1 for never."""
        return settle_steps(estimation_error(self.x_hat if estimate is None else estimate, self.x), threshold)

    def records(self) -> pd.DataFrame:
        """One row per (trajectory, step)."""
        steps, P, n = self.x.shape
        frame = {"trajectory": np.repeat(np.arange(P), steps), "t": np.tile(np.arange(steps), P)}

        def columns(label: str, values: np.ndarray) -> None:
            for i in range(n):
                frame[f"{label}{i + 1}"] = values[:, :, i].T.ravel()

        columns("x", self.x)
        columns("z", self.z)
        columns("x_hat", self.x_hat)
        frame["error"] = self.error.T.ravel()
        frame["newton_iterations"] = self.newton_iterations.T.ravel()
        frame["newton_residual"] = self.newton_residual.T.ravel()
        frame["newton_converged"] = self.newton_converged.T.ravel()
        frame["newton_damped"] = self.newton_damped.T.ravel()
        for label, values in (("x_exact_newton", self.x_exact_newton), ("x_analytic", self.x_analytic)):
            if values is not None:
                columns(label, values)
                frame[f"error_{label.removeprefix('x_')}"] = estimation_error(values, self.x).T.ravel()
        return pd.DataFrame(frame)


def exact_map(problem: ProblemBase) -> ClosedForm | None:
    """The problem's closed-form T in the map interface, or None where it has none."""
    if isinstance(problem, ModelProblem) and problem.T is not None:
        return ClosedForm(problem.T)
    return None


@dataclass(frozen=True)
class ClosedForm:
    """A torch function (the problem's own T) in the map interface Newton uses."""

    function: Callable[[torch.Tensor], torch.Tensor]

    def torch(self, x: torch.Tensor) -> torch.Tensor:
        return self.function(x)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.function(torch.as_tensor(np.asarray(x, dtype=np.float64))).numpy()


DECODER_INVERSE = "decoder (learned inverse)"  # how the reports name the learned inverse (suite.decoder)
PAIRS_DECODER_INVERSE = "decoder on the pairs (z, x)"  # a trajectory regression's decoder, fitted on its own data


def decoded(T_hat: Callable, x: np.ndarray, z: np.ndarray) -> NewtonResult:
    """A decoder's estimate x = decoder(z) as a NewtonResult: no iterations; 'converged' where it is finite; the
    residual |T_hat(x) - z|_inf says how well the decoder inverts T_hat there."""
    with np.errstate(all="ignore"):
        residual = np.max(np.abs(np.asarray(T_hat(x), dtype=np.float64) - z), axis=1)
    finite = np.all(np.isfinite(x), axis=1)
    zeros = np.zeros(len(z), dtype=np.int64)
    return NewtonResult(x, finite, zeros, np.where(finite, residual, np.inf), zeros)


def run_observer(
    problem: ProblemBase,
    T_hat: Callable,
    initial_states: np.ndarray,
    steps: int,
    *,
    z0: np.ndarray | None = None,
    analytic_start: np.ndarray | None = None,
    options: NewtonOptions = NewtonOptions(),
    noise: float = 0.0,
    noise_seed: int = 0,
    exact_reference: bool = True,
    decoder: Callable | None = None,
) -> ObserverRun:
    """Simulate P trajectories from ``initial_states`` (P, n) for ``steps`` steps; z(0) = z0 (default 0).

    ``noise``: the observer (and the analytic one) is fed y + noise * N(0, 1), seeded by ``noise_seed``; the
    system is not disturbed. ``exact_reference``: also invert each z with the exact T and run the analytic
    observer (where the problem has them). ``decoder``: estimate x_hat = decoder(z) (a learned inverse,
    suite.decoder) instead of inverting T_hat by Newton's method."""
    require_integer("steps", steps)
    check_noise(noise)
    T_hat, decoder = dense(T_hat), None if decoder is None else dense(decoder)
    rng = np.random.default_rng(noise_seed)
    x = initial_state_array(problem, initial_states)
    P, n = x.shape
    z = np.zeros((P, n)) if z0 is None else np.array(np.broadcast_to(z0, (P, n)), dtype=np.float64)
    exact = exact_map(problem) if exact_reference else None
    inverse = getattr(problem, "T_inverse", None)
    z_analytic = None
    if inverse is not None and exact is not None:
        start = np.zeros((P, n)) if analytic_start is None else np.broadcast_to(analytic_start, (P, n))
        z_analytic = exact(np.array(start, dtype=np.float64))
    guess = np.full((P, n), options.initial_guess)
    guess_exact = guess.copy()
    restarts = options.restart_points(problem.box)
    futile = np.zeros(P, dtype=np.int64)  # consecutive restart sets that did not converge, per trajectory
    futile_exact = futile.copy()

    def count_futile(counter: np.ndarray, result: NewtonResult) -> np.ndarray:
        if result.restarted is None:
            return counter
        return np.where(result.converged, 0, counter + result.restarted)

    record = {key: [] for key in ("x", "y", "z", "x_hat", "conv", "its", "res", "damped", "exact", "analytic")}
    inverse_seconds = 0.0  # CPU time in T_hat's inverse (Newton, or the decoder's evaluation)
    for _ in range(steps):
        with np.errstate(all="ignore"):
            y = add_noise(problem._raw_output(x), noise, rng)
        started = time.process_time()
        if decoder is None:
            result = newton_inverse(T_hat, z, guess, options, restarts, futile < options.restart_patience)
        else:
            with np.errstate(all="ignore"):
                estimate = np.asarray(decoder(z), dtype=np.float64)
        inverse_seconds += time.process_time() - started
        if decoder is not None:
            result = decoded(T_hat, estimate, z)
        futile = count_futile(futile, result)
        record["x"].append(x)
        record["y"].append(y)
        record["z"].append(z)
        record["x_hat"].append(result.x)
        record["conv"].append(result.converged)
        record["its"].append(result.iterations)
        record["res"].append(result.residual)
        record["damped"].append(result.damped)
        guess = np.where(np.isfinite(result.x), result.x, options.initial_guess)
        if exact is not None:
            exact_result = newton_inverse(
                exact, z, guess_exact, options, restarts, futile_exact < options.restart_patience
            )
            futile_exact = count_futile(futile_exact, exact_result)
            inverted = exact_result.x
            record["exact"].append(inverted)
            guess_exact = np.where(np.isfinite(inverted), inverted, options.initial_guess)
        if z_analytic is not None:
            with torch.no_grad(), np.errstate(all="ignore"):
                record["analytic"].append(inverse(torch.as_tensor(z_analytic)).numpy())
        with np.errstate(all="ignore"):
            injection = problem._raw_injection(y)
            z = z @ problem.A.T + injection
            if z_analytic is not None:
                z_analytic = z_analytic @ problem.A.T + injection
            x = step_system(problem, x)
    stacked = {key: np.stack(values) if values else None for key, values in record.items()}
    return ObserverRun(
        x=stacked["x"],
        y=stacked["y"],
        z=stacked["z"],
        x_hat=stacked["x_hat"],
        newton_converged=stacked["conv"],
        newton_iterations=stacked["its"],
        newton_residual=stacked["res"],
        newton_damped=stacked["damped"],
        x_exact_newton=stacked["exact"],
        x_analytic=stacked["analytic"],
        inverse_seconds=inverse_seconds,
    )


@dataclass(frozen=True)
class ConvergenceSummary:
    """From a grid of initial true states, observer at z = 0: which trajectories' estimates settle."""

    initial_states: np.ndarray
    settle_step: np.ndarray  # -1 for never within the horizon
    system_finite: np.ndarray  # False where the true trajectory itself leaves where Phi is defined
    horizon: int
    threshold: float
    newton_failures: int  # (step, trajectory) pairs where Newton did not converge
    reference_settle_step: np.ndarray | None = None  # the same with the exact T (Newton), where it is known
    inverse_iterations: float = float("nan")  # Newton iterations per (step, trajectory), restarts included
    leaves_domain: np.ndarray | None = None  # True where the true trajectory leaves the domain (OUTSIDE_SLACK)
    steady_error: np.ndarray | None = None  # per trajectory, the largest error over the last STEADY_TAIL steps
    inverse_microseconds: float = float("nan")  # CPU time of the inverse per (step, trajectory)

    @property
    def median_steady_error(self) -> float:
        """Over the trajectories along which the system stays finite."""
        if self.steady_error is None or not self.system_finite.any():
            return float("nan")
        return float(np.median(self.steady_error[self.system_finite]))

    @property
    def fraction(self) -> float:
        """Among trajectories along which the system stays finite (the observer cannot track the others)."""
        kept = self.settle_step[self.system_finite]
        return float(np.mean(kept >= 0)) if len(kept) else float("nan")

    @property
    def median_settle_step(self) -> float:
        """The median step at which the settling trajectories (the system finite along them) settle; NaN if none."""
        settled = self.settle_step[self.system_finite & (self.settle_step >= 0)]
        return float(np.median(settled)) if len(settled) else float("nan")

    def as_dict(self) -> dict:
        reference = None
        if self.reference_settle_step is not None and self.system_finite.any():
            reference = float(np.mean(self.reference_settle_step[self.system_finite] >= 0))
        return {
            "trajectories": int(len(self.settle_step)),
            "system_non_finite": int((~self.system_finite).sum()),
            "converged_fraction": self.fraction,
            "median_settle_step": self.median_settle_step,
            "horizon": self.horizon,
            "threshold": self.threshold,
            "newton_failures": self.newton_failures,
            "exact_T_converged_fraction": reference,
            "inverse_iterations": self.inverse_iterations,
            "inverse_microseconds": self.inverse_microseconds,
        }


def convergence_study(
    problem: ProblemBase,
    T_hat: Callable,
    *,
    points_per_axis: int = 7,
    horizon: int = 60,
    threshold: float = SETTLE_THRESHOLD,
    options: NewtonOptions = NewtonOptions(),
    exact_reference: bool = True,
    decoder: Callable | None = None,
) -> ConvergenceSummary:
    """Run the observer from every point of an equispaced grid over the domain and count what settles
    (``decoder``: inverting each z with that learned inverse instead of Newton, see ``run_observer``).

    ``exact_reference``: also with the exact T (where known); it does not depend on T_hat, so a caller that
    studies several maps of one problem on one grid needs it once.

    A true trajectory that reaches a point where Phi is not finite (bp1: 1 + x1 + x2 = 0) is counted apart,
    in ``system_non_finite``, and left out of the fractions."""
    states = equispaced_grid(problem.box, points_per_axis)
    run = run_observer(
        problem, T_hat, states, horizon, options=options, exact_reference=exact_reference, decoder=decoder
    )
    return ConvergenceSummary(
        initial_states=states,
        settle_step=run.settle_step(threshold),
        system_finite=np.all(np.isfinite(run.x), axis=(0, 2)),
        horizon=horizon,
        threshold=threshold,
        newton_failures=int((~run.newton_converged).sum()),
        reference_settle_step=None if run.x_exact_newton is None else run.settle_step(threshold, run.x_exact_newton),
        inverse_iterations=float(run.newton_iterations.mean()),
        leaves_domain=leaves_domain(problem, run.x),
        steady_error=steady_errors(run.error),
        inverse_microseconds=1e6 * run.inverse_seconds / max(run.newton_iterations.size, 1),
    )
