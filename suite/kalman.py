"""The classical observer baselines: the extended and the unscented Kalman filter on the problem's own Phi and h.

They run on the same true trajectories as the KKL observer (``suite.observer``) and are scored the same way
(settle step, steady error). The KKL estimate x_hat(t) = T^-1(z(t)) uses the outputs y(0), ..., y(t-1), so
the filters' estimate at t is their prediction x(t | t-1), which uses the same outputs; the first is the
filter's initial mean (default the origin, where the KKL observer's z(0) = 0 puts its estimate).

The extended filter is batched over trajectories (arrays (P, n)), with the Jacobians of Phi and h by autograd
for a model problem and by central differences for a simulator. The unscented filter is filterpy's
``UnscentedKalmanFilter`` with Van der Merwe's scaled sigma points, one filter per trajectory. The extended
filter updates its covariance in Joseph form. A trajectory whose estimate turns non-finite (Phi is not defined
there, or the covariance is no longer positive definite) stays non-finite: recorded, never raised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from problems.base import ModelProblem, ProblemBase
from suite.core.errors import ConfigError, require_integer
from suite.core.grids import equispaced_grid
from suite.filter_kinds import FILTERS
from suite.observer import (
    SETTLE_THRESHOLD,
    ConvergenceSummary,
    add_noise,
    check_noise,
    estimation_error,
    initial_state_array,
    leaves_domain,
    settle_steps,
    steady_errors,
    step_system,
)

FD_STEP = 1e-6  # central differences of a simulator: relative step, error O(step^2) against rounding O(eps/step)


@dataclass(frozen=True)
class KalmanOptions:
    """The filters' tuning: P(0) = initial_covariance I, Q = process_noise I, R = measurement_noise I.

    The true systems have no process noise; a small Q keeps the filter from trusting its model so much
    that it stops listening to y. R is the variance of the measurement noise the filter assumes (the noise
    study sets it to the injected sigma^2)."""

    initial_covariance: float = 0.1
    process_noise: float = 1e-6
    measurement_noise: float = 1e-4
    # UKF sigma points (Van der Merwe): spread alpha, prior knowledge beta (2: Gaussian), kappa
    alpha: float = 0.5
    beta: float = 2.0
    kappa: float = 0.0

    def __post_init__(self) -> None:
        for label in ("initial_covariance", "process_noise", "measurement_noise", "alpha"):
            value = getattr(self, label)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"Kalman {label} must be a finite number > 0, got {value!r}")
        for label in ("beta", "kappa"):
            value = getattr(self, label)
            if not (isinstance(value, int | float) and math.isfinite(value)):
                raise ConfigError(f"Kalman {label} must be a finite number, got {value!r}")


@dataclass(frozen=True)
class FilterRun:
    """True states x (steps, P, n), outputs y (steps, P, m) as the filter saw them, and its predictions
    x_hat (steps, P, n): x_hat[t] uses y[0 .. t-1]."""

    x: np.ndarray
    y: np.ndarray
    x_hat: np.ndarray


def _outputs(problem: ProblemBase, x: np.ndarray) -> np.ndarray:
    with np.errstate(all="ignore"):
        return np.asarray(problem._raw_output(x), dtype=np.float64).reshape(len(x), -1)


def _step(problem: ProblemBase, x: np.ndarray) -> np.ndarray:
    return np.asarray(step_system(problem, x), dtype=np.float64).reshape(x.shape)


def _jacobian(problem: ProblemBase, x: np.ndarray, model_map: str, values) -> np.ndarray:
    """d values / dx (P, k, n) at the points x (P, n): autograd of the model problem's torch function
    ``model_map`` ("phi" or "h"), or central differences of ``values(problem, x) -> (P, k)`` for a simulator."""
    if isinstance(problem, ModelProblem):
        function = getattr(problem, model_map)
        points = torch.as_tensor(x, dtype=torch.float64)
        with np.errstate(all="ignore"):
            return torch.func.vmap(torch.func.jacrev(lambda p: function(p).reshape(-1)))(points).numpy()
    columns = []
    for j in range(x.shape[1]):
        step = FD_STEP * np.maximum(1.0, np.abs(x[:, j]))
        up, down = x.copy(), x.copy()
        up[:, j] += step
        down[:, j] -= step
        columns.append((values(problem, up) - values(problem, down)) / (2 * step[:, None]))
    return np.stack(columns, axis=-1)


def state_jacobian(problem: ProblemBase, x: np.ndarray) -> np.ndarray:
    """dPhi/dx (P, n, n) at the points x (P, n)."""
    return _jacobian(problem, x, "phi", _step)


def output_jacobian(problem: ProblemBase, x: np.ndarray) -> np.ndarray:
    """dh/dx (P, m, n) at the points x (P, n)."""
    return _jacobian(problem, x, "h", _outputs)


def jacobians(problem: ProblemBase, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dPhi/dx (P, n, n) and dh/dx (P, m, n) at the points x (P, n)."""
    return state_jacobian(problem, x), output_jacobian(problem, x)


def _measurements(
    problem: ProblemBase, initial_states: np.ndarray, steps: int, noise: float, noise_seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """The true trajectories (steps, P, n) and their outputs (steps, P, m) plus noise * N(0, 1), seeded."""
    require_integer("steps", steps)
    x = initial_state_array(problem, initial_states)
    check_noise(noise)
    rng = np.random.default_rng(noise_seed)
    states, outputs = [], []
    for _ in range(steps):
        y = _outputs(problem, x)
        outputs.append(add_noise(y, noise, rng))
        states.append(x)
        x = _step(problem, x)
    return np.stack(states), np.stack(outputs)


def run_filter(
    problem: ProblemBase,
    kind: str,
    initial_states: np.ndarray,
    steps: int,
    *,
    options: KalmanOptions = KalmanOptions(),
    initial_estimate: np.ndarray | None = None,
    noise: float = 0.0,
    noise_seed: int = 0,
) -> FilterRun:
    """Run the ``kind`` filter ("ekf" or "ukf") along P trajectories from ``initial_states`` (P, n)."""
    if kind not in FILTERS:
        raise ConfigError(f"unknown filter {kind!r}: choose one of {', '.join(FILTERS)}")
    x, y = _measurements(problem, initial_states, steps, noise, noise_seed)
    P, n = x.shape[1:]
    mean = np.zeros((P, n)) if initial_estimate is None else np.array(np.broadcast_to(initial_estimate, (P, n)))
    run = _ekf if kind == "ekf" else _ukf
    return FilterRun(x=x, y=y, x_hat=run(problem, y, mean, options))


def _ekf(problem: ProblemBase, y: np.ndarray, mean: np.ndarray, options: KalmanOptions) -> np.ndarray:
    P, n = mean.shape
    m = y.shape[2]
    eye = np.eye(n)
    covariance = np.broadcast_to(options.initial_covariance * eye, (P, n, n)).copy()
    Q, R = options.process_noise * eye, options.measurement_noise * np.eye(m)
    predictions = []
    for t in range(y.shape[0]):
        predictions.append(mean.copy())
        alive = np.all(np.isfinite(mean), axis=1) & np.all(np.isfinite(covariance), axis=(1, 2))
        mean[~alive], covariance[~alive] = np.nan, np.nan
        if not alive.any():
            continue
        xs, Ps = mean[alive], covariance[alive]
        H = output_jacobian(problem, xs)
        innovation = y[t, alive] - _outputs(problem, xs)
        S = H @ Ps @ H.transpose(0, 2, 1) + R
        with np.errstate(all="ignore"):
            gain = np.linalg.solve(S, H @ Ps).transpose(0, 2, 1)  # P H^T S^-1 (S and P symmetric)
        updated = xs + np.einsum("pij,pj->pi", gain, innovation)
        joseph = eye - gain @ H
        Ps = joseph @ Ps @ joseph.transpose(0, 2, 1) + gain @ R @ gain.transpose(0, 2, 1)
        F = state_jacobian(problem, updated)
        mean[alive] = _step(problem, updated)
        covariance[alive] = F @ Ps @ F.transpose(0, 2, 1) + Q
    return np.stack(predictions)


def _ukf(problem: ProblemBase, y: np.ndarray, mean: np.ndarray, options: KalmanOptions) -> np.ndarray:
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    P, n = mean.shape
    m = y.shape[2]
    predictions = np.full((y.shape[0], P, n), np.nan)
    for p in range(P):
        points = MerweScaledSigmaPoints(n, alpha=options.alpha, beta=options.beta, kappa=options.kappa)
        ukf = UnscentedKalmanFilter(
            dim_x=n,
            dim_z=m,
            dt=1.0,
            fx=lambda state, dt: _step(problem, state[None])[0],
            hx=lambda state: _outputs(problem, state[None])[0],
            points=points,
        )
        ukf.x = mean[p].copy()
        ukf.P = options.initial_covariance * np.eye(n)
        ukf.Q = options.process_noise * np.eye(n)
        ukf.R = options.measurement_noise * np.eye(m)
        ukf.sigmas_f = points.sigma_points(ukf.x, ukf.P)  # the prior's sigma points, as predict() leaves them
        for t in range(y.shape[0]):
            if not (np.all(np.isfinite(ukf.x)) and np.all(np.isfinite(ukf.P))):
                break
            predictions[t, p] = ukf.x
            try:
                with np.errstate(all="ignore"):
                    ukf.update(y[t, p])
                    ukf.predict()
            except (np.linalg.LinAlgError, ValueError):  # the covariance is no longer positive definite, or finite
                break
    return predictions


def filter_study(
    problem: ProblemBase,
    kind: str,
    *,
    points_per_axis: int = 7,
    horizon: int = 60,
    threshold: float = SETTLE_THRESHOLD,
    options: KalmanOptions = KalmanOptions(),
) -> ConvergenceSummary:
    """``suite.observer.convergence_study`` for a filter: from every point of the same grid over the domain,
    initial estimate the origin, which predictions settle below ``threshold`` (no inverse: no Newton counts)."""
    states = equispaced_grid(problem.box, points_per_axis)
    run = run_filter(problem, kind, states, horizon, options=options)
    error = estimation_error(run.x_hat, run.x)
    return ConvergenceSummary(
        initial_states=states,
        settle_step=settle_steps(error, threshold),
        system_finite=np.all(np.isfinite(run.x), axis=(0, 2)),
        horizon=horizon,
        threshold=threshold,
        newton_failures=0,
        leaves_domain=leaves_domain(problem, run.x),
        steady_error=steady_errors(error),
    )
