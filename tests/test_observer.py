"""The observer: exact-T identities, Newton's accuracy, and failures recorded as data."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from problems import get_problem
from solvers import build_solver
from solvers.network import Architecture, as_numpy_map, save_networks
from suite.cli import main
from suite.core.box import Box
from suite.core.errors import ConfigError
from suite.core.grids import evaluation_grid
from suite.observer import (
    ClosedForm,
    NewtonOptions,
    ObserverRun,
    convergence_study,
    newton_inverse,
    run_observer,
    values_and_jacobian,
)

MODEL_PROBLEMS = ("bp1", "bp2", "tri3")


@pytest.mark.parametrize("name", MODEL_PROBLEMS)
def test_exact_T_observer_error_in_z_decays_as_A_power_t(name):
    # T(Phi(x)) = A T(x) + b(h(x)) holds exactly, so e(t) = z(t) - T(x(t)) obeys e(t+1) = A e(t): e(t) = A^t e(0).
    # Only rounding separates the two sides; 1e-10 leaves room for 30 steps of it at |T| <= ~5. The states
    # are taken in the inner half of the domain: from some outer states (bp1, (-0.476, -0.342)) the true
    # trajectory passes within 2e-9 of T's singular set 1 + x1 + x2 = 0, where T(x(t)) itself loses ~1e-8.
    problem = get_problem(name)
    T = ClosedForm(problem.T)
    states = evaluation_grid(problem.box.scaled(0.5), 4)
    run = run_observer(problem, T, states, 30)
    error = run.z - np.stack([T(run.x[t]) for t in range(run.steps)])
    expected = np.stack([(-T(states)) @ np.linalg.matrix_power(problem.A, t).T for t in range(run.steps)])
    assert np.max(np.abs(error - expected)) < 1e-10


@pytest.mark.parametrize("name", MODEL_PROBLEMS)
def test_newton_on_exact_T_recovers_x_inside_the_domain(name):
    # With residual tolerance 1e-12 and |dT^-1/dz| <= ~1e2 on these domains, |x - x_true| <= ~1e-10 < 1e-8.
    problem = get_problem(name)
    T = ClosedForm(problem.T)
    points = evaluation_grid(problem.box, 10)
    options = NewtonOptions(abs_tol=1e-12, rel_tol=1e-12)
    result = newton_inverse(T, T(points), np.full_like(points, 0.1), options)
    assert result.converged.all()
    assert np.max(np.abs(result.x - points)) < 1e-8


def test_newton_at_the_papers_tolerance_is_within_its_tolerance_times_the_inverse_slope():
    problem = get_problem("bp1")
    T = ClosedForm(problem.T)
    points = evaluation_grid(problem.box, 10)
    result = newton_inverse(T, T(points), np.full_like(points, 0.1))
    assert result.converged.all()
    assert result.residual.max() <= 1e-6 + 1e-6 * np.abs(T(points)).max()
    # dT1^-1/dz1 = exp(z1) <= 1 and x2 = z2: the state error is at most twice the residual tolerance
    assert np.max(np.abs(result.x - points)) < 2 * (1e-6 + 1e-6 * np.abs(T(points)).max()) + 1e-12


def test_a_newton_solve_without_solution_is_recorded_not_raised():
    def square(x: torch.Tensor) -> torch.Tensor:
        return x**2

    result = newton_inverse(ClosedForm(square), np.array([[-1.0, 4.0]]), np.array([[0.5, 0.5]]))
    assert not result.converged[0]
    assert np.isfinite(result.residual[0]) and result.residual[0] >= 1.0  # x1^2 = -1 has no real root
    assert abs(result.x[0, 1] - 2.0) < 1e-5  # the solvable coordinate is still found


def test_an_observer_with_a_degenerate_T_hat_records_every_failed_step():
    problem = get_problem("bp1")

    def flat(x: torch.Tensor) -> torch.Tensor:
        return 0.0 * x + torch.tensor([1.0, 1.0], dtype=torch.float64)  # T_hat(x) = (1, 1): never equals z

    run = run_observer(problem, ClosedForm(flat), np.array([[-0.2, -0.1]]), 5)
    assert not run.newton_converged.any()
    assert np.all(run.newton_residual >= 0.5)
    records = run.records()
    assert len(records) == 5 and not records["newton_converged"].any()
    assert (run.settle_step() == -1).all()


def test_autograd_and_central_difference_jacobians_agree():
    problem = get_problem("bp2")
    T = ClosedForm(problem.T)
    points = evaluation_grid(problem.box, 5)
    _, exact = values_and_jacobian(T, points)
    _, approximate = values_and_jacobian(lambda x: T(x), points)  # a plain function: no torch form
    # central differences with step eps^(1/3) have error ~ eps^(2/3) |T'''| ~ 1e-10 |T'''|; |T'''| <= ~1e3 here
    assert np.max(np.abs(exact - approximate)) < 1e-6


def test_solver_maps_offer_a_torch_form_equal_to_their_numpy_form():
    problem = get_problem("bp1")
    points = evaluation_grid(problem.box, 6)
    (series,) = build_solver("power-series").solve(problem, [0])
    architecture = Architecture(2)
    network = as_numpy_map(architecture, architecture.initial_parameters(3))
    for mapping in (series.T_hat, network):
        with torch.no_grad():
            via_torch = mapping.torch(torch.as_tensor(points)).numpy()
        assert np.max(np.abs(via_torch - mapping(points))) < 1e-13


def test_settle_step_is_the_first_step_after_which_the_error_stays_below():
    x = np.zeros((6, 3, 1))
    estimate = np.zeros((6, 3, 1))
    estimate[:, 0, 0] = [1, 1e-4, 1, 1e-4, 1e-4, 1e-4]  # dips, comes back, settles at 3
    estimate[:, 1, 0] = 1.0  # never
    estimate[:, 2, 0] = 0.0  # from the start
    flags = np.ones((6, 3), dtype=bool)
    run = ObserverRun(x, x[..., 0], x, estimate, flags, flags.astype(int), 0 * x[..., 0], 0 * flags.astype(int))
    assert run.settle_step().tolist() == [3, -1, 0]


def test_every_state_of_bp1s_domain_settles_with_the_exact_T():
    problem = get_problem("bp1")
    summary = convergence_study(problem, ClosedForm(problem.T), points_per_axis=5, horizon=60)
    assert summary.fraction == 1.0
    assert summary.as_dict()["exact_T_converged_fraction"] == 1.0
    # from (-0.37125, -0.37125) the system itself reaches 1 + x1 + x2 = 0 at step 5 and blows up
    assert summary.as_dict()["system_non_finite"] == 1
    assert not summary.system_finite[6]


def test_observer_options_are_validated():
    with pytest.raises(ConfigError, match="max_iterations"):
        NewtonOptions(max_iterations=0)
    with pytest.raises(ConfigError, match="both be 0"):
        NewtonOptions(abs_tol=0, rel_tol=0)
    with pytest.raises(ConfigError, match="steps"):
        run_observer(get_problem("bp1"), ClosedForm(get_problem("bp1").T), np.zeros((1, 2)), 0)
    with pytest.raises(ConfigError, match="coordinates"):
        run_observer(get_problem("bp1"), ClosedForm(get_problem("bp1").T), np.zeros((1, 3)), 5)


def test_cli_observe_writes_the_per_step_record(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default record path is runs/observer/ below the working directory
    out = tmp_path / "run.csv"
    code = main(["observe", "--problem", "bp1", "--solver", "power-series", "--steps", "30", "--grid", "3"])
    code_out = main(["observe", "--problem", "bp1", "--solver", "power-series", "--steps", "30", "--out", str(out)])
    assert code == 0 and code_out == 0
    text = capsys.readouterr().out
    assert "settles below 1e-3 after step" in text and "grid of initial states" in text
    records = pd.read_csv(out)
    assert len(records) == 30
    assert {"x1", "x_hat1", "error", "newton_iterations", "newton_residual", "error_analytic"} <= set(records)
    assert records["x1"].iloc[0] == -0.495 and records["x2"].iloc[0] == 0.35  # the paper's initial state
    # not into reports/<profile>/observer/ (the pipeline's, which DVC deletes), and named by its settings and start
    assert not (tmp_path / "reports").exists()
    assert (tmp_path / "runs" / "observer" / "bp1_power-series_x0=-0.495,0.35_steps=30.csv").exists()
    assert main(["observe", "--problem", "bp1", "--solver", "power-series", "--steps", "30", "--set", "order=4"]) == 0
    assert (tmp_path / "runs" / "observer" / "bp1_power-series__order=4_x0=-0.495,0.35_steps=30.csv").exists()


def test_cli_observe_loads_a_saved_network(tmp_path, capsys):
    architecture = Architecture(2)
    path = tmp_path / "nets.npz"
    save_networks(path, architecture, architecture.initial_parameters(1)[None], [1], problem="bp1")
    out = tmp_path / "run.csv"
    code = main(["observe", "--problem", "bp1", "--load", str(path), "--grid", "0", "--out", str(out), "--steps", "5"])
    assert code == 0 and len(pd.read_csv(out)) == 5
    assert main(["observe", "--problem", "bp2", "--load", str(path), "--grid", "0"]) == 2
    assert "trained on 'bp1'" in capsys.readouterr().err


def test_cli_observe_refuses_a_bad_initial_state(capsys):
    assert main(["observe", "--problem", "bp1", "--solver", "power-series", "--initial-state", "0.1"]) == 2
    assert "--initial-state must be 2 finite numbers" in capsys.readouterr().err
    assert main(["observe", "--problem", "bp1"]) == 2
    assert "--solver" in capsys.readouterr().err


def _saved(tmp_path, name, **arrays):
    import json

    from solvers.network import Architecture

    architecture = Architecture(2, (5, 5), "sigmoid")
    fields = {
        "parameters": np.zeros((2, architecture.parameter_count)),
        "seeds": np.array([1, 2]),
        "architecture": json.dumps({"n": 2, "widths": [5, 5], "activation": "sigmoid", "linear": None}),
        "metadata": json.dumps({"problem": "bp1"}),
    }
    fields.update(arrays)
    path = tmp_path / f"{name}.npz"
    np.savez(path, **{key: value for key, value in fields.items() if value is not None})
    return path


@pytest.mark.parametrize(
    "name, arrays, reason",
    [
        ("missing", {"seeds": None}, "it lacks seeds"),
        ("one_dimensional", {"parameters": np.zeros(57)}, "parameters have shape (57,)"),
        (
            "other_n",
            {"architecture": '{"n": 3, "widths": [5, 5], "activation": "sigmoid"}', "parameters": np.zeros((2, 68))},
            "holds networks for n = 3",
        ),  # fmt: skip
        ("bad_metadata", {"metadata": "{not json"}, "JSONDecodeError"),
        ("no_seeds", {"seeds": np.array([], dtype=np.int64), "parameters": np.zeros((0, 57))}, "one integer seed"),
        ("nan", {"parameters": np.full((2, 57), np.nan)}, "not all finite"),
        ("pickle", {"metadata": np.array([{"a": 1}], dtype=object)}, "allow_pickle"),
    ],
)
def test_observe_load_refuses_a_malformed_networks_file_by_name(tmp_path, capsys, name, arrays, reason):
    # each of these was a traceback (safely: np.load never unpickles here)
    path = _saved(tmp_path, name, **arrays)
    assert (
        main(["observe", "--problem", "bp1", "--load", str(path), "--steps", "3", "--out", str(tmp_path / "o.csv")])
        == 2
    )
    err = capsys.readouterr().err
    assert reason in err and str(path) in err and "Traceback" not in err


def test_with_the_restart_set_the_exact_T_observer_settles_wherever_the_closed_form_inverse_does():
    # bp2's true state crosses T's pole x1 = -1 from x2(0) <= -0.6 (and settles at x1 = -2.6 .. -11.9): Newton
    # from the previous estimate cannot cross the pole (the residual is infinite there), so the paper's observer
    # settles from only 4 of the 7 rows of initial states; the closed-form inverse of the same z settles from all
    problem = get_problem("bp2")
    states = np.array([[x1, x2] for x1 in np.linspace(-0.91, 0, 7) for x2 in np.linspace(-0.91, 0, 7)])
    plain = run_observer(problem, ClosedForm(problem.T), states, 60)
    analytic = plain.settle_step(estimate=plain.x_analytic) >= 0
    assert analytic.all()
    crossed = plain.x[-1, :, 0] < -1
    assert crossed.sum() == 21 and np.all(states[crossed, 1] < -0.6)
    assert np.array_equal(plain.settle_step() >= 0, ~crossed)  # exactly the crossed ones fail
    restarted = run_observer(problem, ClosedForm(problem.T), states, 60, options=NewtonOptions(restarts_per_axis=3))
    assert np.all(restarted.settle_step()[analytic] >= 0)
    # where the paper's observer settled, both end at the same root: within Newton's residual tolerance 2e-6
    # times |dT^-1/dz| <= 10 (1 + x1)^2 + 4 < 30 there, so 1e-4
    assert np.max(np.abs(restarted.x_hat[-1, ~crossed] - plain.x_hat[-1, ~crossed])) < 1e-4


def test_the_restart_set_keeps_the_converged_solution_nearest_the_warm_start():
    def pole(x: torch.Tensor) -> torch.Tensor:  # x1 / (1 + x1) has a pole at x1 = -1; T = z1 = 2 is x1 = -2
        return torch.stack([x[:, 0] / (1 + x[:, 0]), x[:, 1]], dim=1)

    z, warm = np.array([[2.0, 0.3]]), np.array([[0.1, 0.1]])
    assert not newton_inverse(ClosedForm(pole), z, warm).converged[0]  # cannot cross the pole from x1 = 0.1
    restarts = NewtonOptions(restarts_per_axis=3).restart_points(Box.corner(-1.0, 2))  # a grid over [-2, 1]^2
    result = newton_inverse(ClosedForm(pole), z, warm, restarts=restarts)
    assert result.converged[0] and result.restarted[0]
    assert np.allclose(result.x[0], [-2.0, 0.3], atol=1e-5)

    def square(x: torch.Tensor) -> torch.Tensor:  # not injective: z = 4 has x = 2 and x = -2
        return torch.stack([x[:, 0] ** 2, x[:, 1]], dim=1)

    far = newton_inverse(ClosedForm(square), np.array([[4.0, 0.0]]), np.array([[-1.5, 0.0]]), restarts=restarts)
    assert far.converged[0] and far.x[0, 0] < 0  # from the warm start -1.5: the root -2, not 2
    refused = newton_inverse(ClosedForm(pole), z, warm, restarts=restarts, may_restart=np.array([False]))
    assert not refused.converged[0] and not refused.restarted[0]


def test_restart_options_are_checked():
    with pytest.raises(ConfigError, match="restarts_per_axis must be a positive integer"):
        NewtonOptions(restarts_per_axis=-2)
    with pytest.raises(ConfigError, match="restart_margin must be finite"):
        NewtonOptions(restart_margin=float("inf"))
    assert NewtonOptions().restart_points(Box.corner(-1.0, 2)) is None
    assert NewtonOptions(restarts_per_axis=4).restart_points(Box.corner(-1.0, 2)).shape == (16, 2)


def test_cli_observe_runs_the_decoder_inverse_beside_newton(tmp_path, capsys):
    """--inverse both: the same trajectory through Newton on T_hat and through a decoder fitted to T_hat's inverse;
    on bp1's order-6 power series both settle at the same step (the decoder fits T_hat's inverse over the domain
    to about 1e-5, far below the 1e-3 settle threshold)."""
    out = tmp_path / "run.csv"
    argv = ["observe", "--problem", "bp1", "--solver", "power-series", "--steps", "30", "--grid", "3"]
    assert main([*argv, "--inverse", "both", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("bp1 observer with power-series (Newton and a learned decoder)")  # not "(Newton)"
    assert "decoder-T_hat (a learned inverse of T_hat)" in text and "us per step" in text
    assert "newton inverse" in text and "decoder inverse" in text
    records = pd.read_csv(out)
    assert {"x_hat1", "x_decoder1", "x_decoder2", "error_decoder"} <= set(records)
    settle = (records["error"] < 1e-3).idxmax(), (records["error_decoder"] < 1e-3).idxmax()
    assert settle[0] == settle[1] and records["error"].iloc[-1] < 1e-3
    np.testing.assert_allclose(records["x_decoder1"], records["x_hat1"], rtol=0, atol=1e-3)


@pytest.mark.parametrize("activation", ["sigmoid", "tanh"])
@pytest.mark.parametrize("linear", [None, ((0.5, 0.1), (0.2, -0.3))])
def test_the_compiled_network_is_the_trained_network_and_its_jacobian_is_autograds(activation, linear):
    # the observer evaluates a NetworkMap in compiled loops (suite.newton_kernel): against the network's own torch
    # forward and torch autograd's Jacobian, on random normal parameters (pre-activations of O(1-10)); both are the
    # same arithmetic to rounding: values within 1e-14 (|T| ~ 1-10, a few ulps of sums of ~10 products), Jacobian
    # within 1e-13 (tanh' = 1 - t^2 cancels to ~1e-15 absolute)
    from solvers.network import NetworkMap
    from suite.newton_kernel import CompiledMap
    from suite.observer import dense

    architecture = Architecture(2, (5, 4), activation, linear)
    network = NetworkMap(architecture, architecture.initial_parameters(3, "normal"))
    compiled = dense(network)
    assert isinstance(compiled, CompiledMap)
    x = np.random.default_rng(0).uniform(-1.5, 1.5, (49, 2))
    values, jacobian = values_and_jacobian(network, x)  # the torch path: autograd
    compiled_values, compiled_jacobian = compiled.values_and_jacobian(x)
    np.testing.assert_allclose(compiled_values, values, rtol=0, atol=1e-14)
    np.testing.assert_allclose(compiled(x), network(x), rtol=0, atol=1e-14)
    np.testing.assert_allclose(compiled_jacobian, jacobian, rtol=0, atol=1e-13)
    assert compiled_jacobian.shape == (49, 2, 2) and not np.allclose(compiled_jacobian, 0)


def test_the_compiled_power_series_is_the_polynomial_and_its_jacobian_is_autograds():
    # bp1's order-6 series and tri3's (n = 3) order 4 at points up to 1.5 (|x^e| <= 11, coefficients <= ~10):
    # products of <= 6 factors against torch's pow, within 1e-12 absolute
    from solvers.power_series import solve_power_series
    from suite.newton_kernel import CompiledMap
    from suite.observer import dense

    for name, order in (("bp1", 6), ("tri3", 4)):
        problem = get_problem(name)
        series = solve_power_series(problem, order, warn_below=0.0)  # bp1 degree 4 is ill-conditioned: known
        compiled = dense(series)
        assert isinstance(compiled, CompiledMap)
        x = np.random.default_rng(1).uniform(-1.5, 1.5, (40, problem.n))
        values, jacobian = values_and_jacobian(ClosedForm(series.torch), x)
        compiled_values, compiled_jacobian = compiled.values_and_jacobian(x)
        np.testing.assert_allclose(compiled_values, values, rtol=0, atol=1e-12)
        np.testing.assert_allclose(compiled_values, series(x), rtol=0, atol=1e-12)
        np.testing.assert_allclose(compiled_jacobian, jacobian, rtol=0, atol=1e-12)


def _cubic_series():
    """T(x) = (x1^3 - 2 x1 + x2, x2 + x1 x2) as a PowerSeries: Newton from 0.1 meets the cubic's turning points,
    so that halved and steepest-descent steps are taken."""
    from solvers.power_series import PowerSeries
    from suite.core.taylor import basis

    monomials = basis(2, 3)
    coefficients = np.zeros((2, monomials.size))
    for component, alpha, value in ((0, (3, 0), 1.0), (0, (1, 0), -2.0), (0, (0, 1), 1.0), (1, (0, 1), 1.0),
                                    (1, (1, 1), 1.0)):  # fmt: skip
        coefficients[component, monomials.index[alpha]] = value
    return PowerSeries(coefficients, monomials, ())


def test_compiled_newton_takes_the_python_newtons_steps():
    # the compiled Newton (suite.newton_kernel) is the batched numpy iteration point by point: on the same
    # polynomial (the numpy loop through its torch form) the same convergence, iterations and damped
    # iterations at every point, and the same solutions to rounding (1e-12: the two evaluate the polynomial in
    # other orders, and Newton's last step is below 1e-6 where the inverse's slope is <= ~10)
    from suite.observer import _newton_from, dense

    series = _cubic_series()
    grid = np.stack(np.meshgrid(np.linspace(-2, 2, 9), np.linspace(-0.8, 0.8, 7)), axis=-1).reshape(-1, 2)
    z = series(grid)
    options = NewtonOptions(max_iterations=30, max_halvings=20)
    start = np.full_like(grid, 0.1)
    compiled = _newton_from(dense(series), z, start, options)
    reference = _newton_from(ClosedForm(series.torch), z, start, options)
    assert compiled.damped.sum() > 0 and not compiled.converged.all()  # the safeguards are exercised
    np.testing.assert_array_equal(compiled.converged, reference.converged)
    np.testing.assert_array_equal(compiled.iterations, reference.iterations)
    np.testing.assert_array_equal(compiled.damped, reference.damped)
    kept = compiled.converged
    np.testing.assert_allclose(compiled.x[kept], reference.x[kept], rtol=0, atol=1e-12)
    assert compiled.residual[kept].max() <= 1e-6 + 1e-6 * np.abs(z).max()


def test_compiled_newton_steps_through_a_singular_jacobian_and_records_non_finite_targets():
    # T = (x1^2, x2) from x1 = 0: J is singular there (a zero pivot), the pseudo-inverse step moves x2 only and
    # the iteration stalls at x1 = 0 instead of raising; a NaN target never converges; an inf one is met at once
    # (its tolerance is inf, as in the numpy loop)
    from solvers.power_series import PowerSeries
    from suite.core.taylor import basis
    from suite.observer import dense

    monomials = basis(2, 2)
    coefficients = np.zeros((2, monomials.size))
    coefficients[0, monomials.index[(2, 0)]] = coefficients[1, monomials.index[(0, 1)]] = 1.0
    square = dense(PowerSeries(coefficients, monomials, ()))
    z = np.array([[4.0, 3.0], [np.nan, 1.0], [np.inf, 0.0]])
    result = newton_inverse(square, z, np.array([[0.0, 0.0], [0.5, 0.5], [0.5, 0.5]]))
    assert not result.converged[0] and abs(result.x[0, 1] - 3.0) < 1e-9 and result.x[0, 0] == 0.0
    assert not result.converged[1] and result.converged[2] and result.iterations[2] == 0
