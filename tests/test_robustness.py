"""The robustness study (suite.robustness): initial-state sets, paired noise, and what noise does to the error."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from problems import get_problem
from suite.core.errors import ConfigError
from suite.kalman import run_filter
from suite.observer import NewtonOptions, exact_map, run_observer
from suite.robustness import STARTS, initial_states, percentile, robustness_study, summarize


def test_initial_state_sets_lie_inside_and_outside_the_domain():
    problem = get_problem("bp1")
    sets = initial_states(problem, 3, 0.5)
    inside, outside = sets[STARTS[0]], sets[STARTS[1]]
    assert inside.shape == (9, 2) and outside.shape == (8, 2)  # the widened 3x3 grid less its centre
    a = problem.box.corner_lower
    assert np.all((inside >= a) & (inside <= 0))
    assert np.all(np.any((outside < a) | (outside > 0), axis=1))
    assert np.isclose(outside.min(), a - 0.5 * abs(a)) and np.isclose(outside.max(), 0.5 * abs(a))
    with pytest.raises(ConfigError, match="outside_margin"):
        initial_states(problem, 3, 0.0)


def test_observer_and_filter_see_the_same_noise():
    problem = get_problem("bp2")
    states = np.array([[-0.2, -0.1], [-0.4, -0.3]])
    observed = run_observer(problem, exact_map(problem), states, 12, noise=0.02, noise_seed=5, exact_reference=False)
    filtered = run_filter(problem, "ekf", states, 12, noise=0.02, noise_seed=5)
    np.testing.assert_array_equal(observed.y.reshape(filtered.y.shape), filtered.y)
    clean = run_observer(problem, exact_map(problem), states, 12, exact_reference=False)
    np.testing.assert_array_equal(observed.x, clean.x)
    assert not np.array_equal(observed.y, clean.y)


def test_robustness_study_rows_and_the_effect_of_noise():
    problem = get_problem("bp1")
    frame = robustness_study(
        problem,
        {"exact T": exact_map(problem)},
        ("ekf",),
        noise_levels=(0.0, 0.01),
        noise_seeds=2,
        points_per_axis=2,
        horizon=90,
        inverse=NewtonOptions(restarts_per_axis=3),
    )
    # 2 estimators x 2 start sets x (1 noiseless + 2 noisy seeds)
    assert len(frame) == 2 * 2 * 3
    assert set(frame["estimator"]) == {"KKL, exact T", "extended Kalman filter"}
    summary = summarize(frame)
    assert set(summary["seeds"]) == {1, 2}
    kkl = summary[(summary["estimator"] == "KKL, exact T") & (summary["start"] == STARTS[0])].set_index("noise")
    # without noise the exact T's error is the transient A^t over t = 80 .. 89 (A's largest eigenvalue 0.84:
    # ~1e-6 of an initial error below 1); sigma = 0.01 on y keeps it at the noise's scale (~1e-3)
    assert kkl.loc[0.0, "median"] < 1e-4
    assert kkl.loc[0.01, "median"] > 10 * kkl.loc[0.0, "median"]
    assert np.all(frame["trajectories"] + frame["system_non_finite"] > 0)


def test_robustness_study_refuses_bad_noise():
    problem = get_problem("bp1")
    with pytest.raises(ConfigError, match="measurement noise"):
        robustness_study(problem, {}, ("ekf",), noise_levels=(float("nan"),), noise_seeds=1)


def test_percentile_between_infinite_errors_is_infinite():
    assert percentile(np.array([1.0, np.inf, np.inf]), 95) == math.inf
    assert percentile(np.array([1.0, 2.0, 3.0]), 50) == 2.0
    frame = pd.DataFrame(
        {
            "problem": "p",
            "estimator": "e",
            "start": STARTS[0],
            "noise": 0.1,
            "seed": [0, 1, 2],
            "median_steady_error": [np.inf, np.inf, 1.0],
        }
    )
    row = summarize(frame).iloc[0]
    assert row["median"] == math.inf and row["p95"] == math.inf and row["seeds"] == 3
