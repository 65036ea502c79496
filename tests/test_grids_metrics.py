import numpy as np
import pytest

from suite.core.box import Box
from suite.core.errors import ConfigError
from suite.core.grids import chebyshev_nodes, evaluation_grid, training_grid
from suite.core.metrics import error_norms, metric_names


def test_training_grid_is_15_by_15_equispaced_on_the_box():
    grid = training_grid(Box.corner(-0.495, 2))
    assert grid.shape == (225, 2)
    assert set(np.round(grid[:, 0], 12)) == set(np.round(np.linspace(-0.495, 0, 15), 12))
    assert grid.min() == -0.495 and grid.max() == 0.0


def test_chebyshev_nodes_follow_the_paper_formula():
    a, b, K = -0.495, 0.0, 20
    nodes = chebyshev_nodes(a, b, K)
    k = np.arange(1, K + 1)
    assert np.allclose(nodes, (a + b) / 2 - (a - b) / 2 * np.cos((2 * k - 1) / (2 * K) * np.pi), atol=0, rtol=0)
    assert np.all((nodes > a) & (nodes < b)) and np.all(np.diff(nodes) < 0)  # k = 1 lies next to b
    assert evaluation_grid(Box.corner(a, 2)).shape == (400, 2)
    assert evaluation_grid(Box.corner(a, 3), 5).shape == (125, 3)


def test_grid_size_below_minimum_is_refused():
    with pytest.raises(ConfigError, match="grid size must be an integer >= 2"):
        training_grid(Box.corner(-0.4, 2), 1)


def test_norms_are_unnormalised_sums_per_component():
    reference = np.zeros((4, 2))
    estimate = np.array([[1.0, 0.0], [-2.0, 0.0], [0.0, 3.0], [0.0, 0.0]])
    norms = error_norms(estimate, reference)
    assert norms["T1_L1"] == 3.0 and norms["T1_L2"] == pytest.approx(np.sqrt(5)) and norms["T1_Linf"] == 2.0
    assert norms["T2_L1"] == 3.0 and norms["T2_L2"] == 3.0 and norms["T2_Linf"] == 3.0
    assert list(norms) == metric_names(2)


def test_one_summary_of_repeats_for_every_table_log_and_printout():
    # the median and percentiles were computed in five places (cli, evaluation, reporting, tracking, a benchmark)
    from suite.core.metrics import Summary

    summary = Summary.of([np.nan, 3.0, 1.0, np.inf, 2.0])
    assert (summary.median, summary.count) == (2.0, 3)  # only the finite values count
    assert summary.p5 == np.percentile([1.0, 2.0, 3.0], 5) and summary.p95 == np.percentile([1.0, 2.0, 3.0], 95)
    empty = Summary.of([np.nan])
    assert empty.count == 0 and np.isnan(empty.median)
