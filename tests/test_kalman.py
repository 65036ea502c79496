"""The classical baselines (suite.kalman): exact on linear systems against filterpy's Kalman filter, Jacobians
against autograd, seeded noise, local convergence on the paper's problems, and clear refusals."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from filterpy.kalman import KalmanFilter

from problems import get_problem
from problems.base import ModelProblem
from suite.core.errors import ConfigError
from suite.kalman import KalmanOptions, filter_study, jacobians, run_filter
from suite.observer import estimation_error, settle_steps
from suite.pipeline.profiles import ObserverSpec

F_LINEAR = np.array([[0.9, 0.2], [-0.1, 0.7]])
H_LINEAR = np.array([[1.0, 0.5]])


def linear_problem() -> ModelProblem:
    F, H = torch.as_tensor(F_LINEAR), torch.as_tensor(H_LINEAR)
    return ModelProblem(
        name="linear",
        description="x+ = F x, y = H x",
        n=2,
        A=np.diag([0.5, 0.3]),
        domain_lower=-1.0,
        phi=lambda x: x @ F.T,
        h=lambda x: (x @ H.T)[..., 0],
        b=lambda y: torch.stack([y, y], dim=-1),
        torch_maps=True,  # maps written with torch functions: the legacy form, still taken
    )


def kalman_reference(states: np.ndarray, outputs: np.ndarray, options: KalmanOptions) -> np.ndarray:
    """filterpy's linear Kalman filter, one trajectory at a time: its predictions x(t | t-1)."""
    steps, P, n = states.shape
    predictions = np.empty((steps, P, n))
    for p in range(P):
        kf = KalmanFilter(dim_x=n, dim_z=1)
        kf.x, kf.F, kf.H = np.zeros(n), F_LINEAR.copy(), H_LINEAR.copy()
        kf.P = options.initial_covariance * np.eye(n)
        kf.Q, kf.R = options.process_noise * np.eye(n), options.measurement_noise * np.eye(1)
        for t in range(steps):
            predictions[t, p] = kf.x
            kf.update(outputs[t, p])
            kf.predict()
    return predictions


@pytest.mark.parametrize("kind", ["ekf", "ukf"])
@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_filters_on_a_linear_system_equal_the_kalman_filter(kind, noise):
    # On a linear system the EKF's linearisation and the UKF's unscented transform are exact, so both are
    # the Kalman filter: equal to filterpy's up to rounding (1e-10 on states of size 1 over 40 stable steps;
    # the sigma-point sums round differently from the matrix products, hence not bit for bit).
    options = KalmanOptions(measurement_noise=noise**2 if noise else 1e-4)
    states = np.array([[0.8, -0.6], [-0.3, 0.9], [0.0, 0.0]])
    run = run_filter(linear_problem(), kind, states, 40, options=options, noise=noise, noise_seed=3)
    reference = kalman_reference(run.x, run.y, options)
    np.testing.assert_allclose(run.x_hat, reference, rtol=0, atol=1e-10)
    assert not np.allclose(run.x_hat[1:], 0)  # the filter did move


def test_measurement_noise_is_seeded():
    problem = get_problem("bp1")
    states = np.array([[-0.2, -0.1]])
    one = run_filter(problem, "ekf", states, 10, noise=0.01, noise_seed=7)
    again = run_filter(problem, "ekf", states, 10, noise=0.01, noise_seed=7)
    other = run_filter(problem, "ekf", states, 10, noise=0.01, noise_seed=8)
    clean = run_filter(problem, "ekf", states, 10)
    np.testing.assert_array_equal(one.y, again.y)
    np.testing.assert_array_equal(one.x_hat, again.x_hat)
    assert not np.array_equal(one.y, other.y)
    np.testing.assert_array_equal(one.x, clean.x)  # noise enters the measurements only, never the system
    assert 0.003 < np.std(one.y - clean.y) < 0.03  # sigma = 0.01 over 10 draws


def test_simulator_jacobians_match_autograd():
    # central differences with a relative step 1e-6: truncation ~1e-12 times the third derivative (O(10) on
    # bp1's domain) plus rounding ~eps / 1e-6 ~ 2e-10, so 1e-7 holds with a wide margin
    points = np.array([[-0.3, -0.2], [-0.1, -0.4], [0.0, 0.0]])
    F_model, H_model = jacobians(get_problem("bp1"), points)
    F_box, H_box = jacobians(get_problem("bp1-bb"), points)
    np.testing.assert_allclose(F_box, F_model, rtol=0, atol=1e-7)
    np.testing.assert_allclose(H_box, H_model, rtol=0, atol=1e-7)
    np.testing.assert_allclose(H_model[:, 0], np.tile([0.0, 1.0], (3, 1)))  # y = x2


@pytest.mark.parametrize("kind", ["ekf", "ukf"])
def test_filters_settle_near_the_origin_on_bp1(kind):
    # the EKF and UKF converge locally: from x(0) close to the initial estimate 0 the estimate settles
    run = run_filter(get_problem("bp1"), kind, np.array([[-0.05, -0.05]]), 60)
    error = estimation_error(run.x_hat, run.x)
    assert settle_steps(error)[0] >= 0
    assert error[-1, 0] < 1e-4


def test_filter_study_counts_what_settles():
    study = filter_study(get_problem("bp2"), "ekf", points_per_axis=3, horizon=30)
    assert study.settle_step.shape == (9,)
    assert 0 < study.fraction <= 1
    assert study.steady_error is not None and np.isfinite(study.median_steady_error)
    assert study.as_dict()["newton_failures"] == 0


@pytest.mark.parametrize(
    "field, value", [("initial_covariance", 0.0), ("process_noise", float("inf")), ("measurement_noise", float("nan"))]
)
def test_kalman_options_refuse_bad_values(field, value):
    with pytest.raises(ConfigError, match=field):
        KalmanOptions(**{field: value})


def test_unknown_filter_and_bad_noise_are_refused():
    problem = get_problem("bp1")
    with pytest.raises(ConfigError, match="unknown filter 'kf'"):
        run_filter(problem, "kf", np.zeros((1, 2)), 5)
    with pytest.raises(ConfigError, match="measurement noise"):
        run_filter(problem, "ekf", np.zeros((1, 2)), 5, noise=-1.0)
    with pytest.raises(ConfigError, match="observer.filters"):
        ObserverSpec(filters=("ekf", "particle"))


def test_cli_observe_runs_the_filters_on_the_same_noisy_outputs(tmp_path, capsys):
    import pandas as pd

    from suite.cli import main

    out = tmp_path / "run.csv"
    argv = ["observe", "--problem", "bp1", "--solver", "power-series", "--steps", "25", "--grid", "0"]
    assert main([*argv, "--filter", "ekf", "--noise", "0.001", "--noise-seed", "4", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "noise 0.001 on y (seed 4)" in text and "extended Kalman filter" in text
    frame = pd.read_csv(out)
    assert {"x_ekf1", "x_ekf2", "error_ekf"} <= set(frame.columns)
    problem = get_problem("bp1")
    start = np.array([problem.observer_initial_state])
    expected = run_filter(problem, "ekf", start, 25, noise=0.001, noise_seed=4)
    np.testing.assert_array_equal(frame[["x_ekf1", "x_ekf2"]].to_numpy(), expected.x_hat[:, 0])
    with pytest.raises(SystemExit) as raised:
        main([*argv, "--noise", "inf"])
    assert raised.value.code == 2
    assert "--noise: expected a finite standard deviation" in capsys.readouterr().err
