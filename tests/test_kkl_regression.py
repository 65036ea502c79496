"""KKL maps learned from simulated trajectories (solvers/kkl_regression.py) and the learned inverse
(suite/decoder.py), checked against the closed-form T of bp2 and against independent computations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from problems import get_problem
from solvers import build_solver
from solvers.network import NetworkMap
from suite.core.errors import ConfigError
from suite.core.grids import evaluation_grid
from suite.core.seeds import repeat_seeds
from suite.decoder import DecoderOptions, fit_decoder
from suite.observer import convergence_study, exact_map

# bp2, forward data (the recipe before backward sampling), a burn-in of 8 steps: A's eigenvalues are 0 and 0.1,
# so ||A^8|| Z ~ 1e-5 (measured), and 20000 trajectories leave about 70 pairs in the domain
BP2_DATA = {"samples": "20000", "burn_in": "8", "cover": "1", "horizon": "5", "data": "forward"}


def _pairs_error(problem, data) -> float:
    return float(np.max(np.abs(problem.reference_T(data.x) - data.z)))


def test_pairs_lie_in_the_domain_and_their_error_is_within_the_stated_bound():
    problem = get_problem("bp2")
    solver = build_solver("kkl-regression", BP2_DATA)
    data = solver.dataset(problem)
    assert len(data.x) >= 30 and problem.box.contains(data.x).all()
    assert data.burn_in == 8
    # z(m) - T(x(m)) = -A^m T(x(0)): the stated estimate ||A^m||_2 Z (Z the largest |z|_2 met in the cover box,
    # estimating max |T|_2 there) holds with room at m = 8 (measured 2.3e-5 against 3.4e-4); at the chosen burn-in
    # (m = 14 for tolerance 1e-8) it is an estimate that holds narrowly (measured 1.83e-9 against 1.85e-9)
    assert _pairs_error(problem, data) <= data.error_bound < 1e-3
    # the chosen burn-in: the least m meeting the tolerance 1e-8 is 14, whose pairs lie in 7 cells, fewer than the
    # 29 that 57 parameters in 2 components need, so the ladder's largest shorter m that leaves enough is taken
    # (measured m = 8: 398 pairs in 116 cells, error 6.7e-5 against the estimate 1.9e-3)
    chosen = build_solver("kkl-regression", {**BP2_DATA, "burn_in": "0", "samples": "100000"}).dataset(problem)
    assert 1 <= chosen.burn_in < 14 and round(chosen.coverage * 400) >= 29
    assert _pairs_error(problem, chosen) <= chosen.error_bound
    # where the flow is slow (duffing, F's eigenvalues ~0.975) the least m meeting the tolerance leaves enough
    wide = build_solver("kkl-regression", {}).dataset(get_problem("duffing"))
    assert wide.error_bound <= 1e-8 and round(wide.coverage * 400) >= 29
    assert 0 < data.coverage < 1


def test_the_dataset_is_seeded_by_data_seed_and_the_problem_alone():
    problem = get_problem("bp2")
    first = build_solver("kkl-regression", BP2_DATA).dataset(problem)
    again = build_solver("kkl-regression", {**BP2_DATA, "max_iterations": "7"}).dataset(problem)
    other = build_solver("kkl-regression", {**BP2_DATA, "data_seed": "1"}).dataset(problem)
    np.testing.assert_array_equal(first.x, again.x)
    np.testing.assert_array_equal(first.z, again.z)
    assert first.x.shape != other.x.shape or not np.array_equal(first.x, other.x)


def test_the_regression_kernel_is_the_residual_of_the_network_at_the_pairs():
    """The kernel trick (points = images = x, A = 0, forcing = z): its residual rows are T_hat(x_i) - z_i,
    component-major, then T_hat(0); checked against the network evaluated directly."""
    problem = get_problem("bp2")
    solver = build_solver("kkl-regression", BP2_DATA)
    data = solver.dataset(problem)
    stage = solver.build_stage(problem, problem.box)
    architecture = solver.architecture(problem)
    dT0 = torch.as_tensor(solver.target_jacobian(problem))
    kernel = solver.loss_kernel(problem, stage, architecture, dT0)
    theta = np.stack([architecture.initial_parameters(seed, "glorot") for seed in (1, 2)])
    residual = kernel.residual(torch.as_tensor(theta), torch.arange(2)).numpy()
    for row, parameters in zip(residual, theta):
        T_hat = NetworkMap(architecture, parameters)
        expected = (T_hat(data.x) - data.z).T.reshape(-1)  # (component, pair)
        np.testing.assert_allclose(row[: expected.size], expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            row[expected.size : expected.size + problem.n], T_hat(np.zeros((1, 2)))[0], atol=1e-12
        )


@pytest.mark.parametrize("solver_name", ["kkl-regression", "kkl-regression-adam"])
def test_training_fits_the_pairs_and_the_seeds_do_not_depend_on_the_batch(solver_name):
    problem = get_problem("bp2")
    budget = (
        {"max_iterations": "300"}
        if solver_name == "kkl-regression"
        else {"epochs": "2000", "minibatch": "16", "patience": "400"}
    )
    solver = build_solver(solver_name, {**BP2_DATA, **budget})
    seeds = repeat_seeds(0, "bp2", solver_name, 3)
    batch = solver.solve(problem, seeds)
    alone = solver.solve(problem, seeds[1:2])[0]
    np.testing.assert_array_equal(batch[1].T_hat.params, alone.T_hat.params)
    data = solver.dataset(problem)
    scale = np.max(np.abs(data.z))  # 19.1: T2 of bp2 grows towards its pole
    for solution in batch:
        assert solution.stats["pairs"] == len(data.x) and solution.stats["burn_in"] == 8
        fitted = np.abs(solution.T_hat(data.x) - data.z).max()
        # LM's 300 iterations fit the 67 pairs to 1e-3 (measured 8e-5..3.5e-4); Adam's mini-batch recipe (scaled
        # inputs and targets, mini-batches of 16, early stopping after 400 epochs without progress) stays far from
        # it on the paper's 2x5 network (measured 0.54 and 0.94)
        assert fitted < (1e-3 if solver_name == "kkl-regression" else 0.5 * scale)


def test_black_box_problems_take_the_simulator_alone():
    model = get_problem("bp2").reference_T
    solver = build_solver("kkl-regression", {**BP2_DATA, "max_iterations": "5"})
    data = solver.dataset(get_problem("bp2-bb"))
    assert len(data.x) > 0
    # the simulator's pairs are the model's up to the burn-in's error (measured 7.5e-5 against the estimate 2.6e-4)
    np.testing.assert_allclose(data.z, model(data.x), rtol=0, atol=data.error_bound)


def test_settings_that_cannot_take_effect_are_refused_by_name():
    with pytest.raises(ConfigError, match="learning_rate has no effect with optimizer=lm"):
        build_solver("kkl-regression", {"learning_rate": "0.1"})
    with pytest.raises(ConfigError, match="damping_initial has no effect with optimizer=adam: set optimizer=lm"):
        build_solver("kkl-regression", {"optimizer": "adam", "damping_initial": "0.1"})
    with pytest.raises(ConfigError, match="optimizer has no effect on kkl-regression-adam"):
        build_solver("kkl-regression-adam", {"optimizer": "lm"})
    with pytest.raises(ConfigError, match="candidates has no effect on kkl-regression"):
        build_solver("kkl-regression", {"candidates": "2"})
    with pytest.raises(ConfigError, match="optimizer must be one of lm, adam"):
        build_solver("kkl-regression", {"optimizer": "sgd"})


def test_a_domain_the_trajectories_do_not_reach_is_refused_before_training_with_the_reason():
    """bp1's Phi contracts by 0.13 along one direction: at the burn-in the tolerance asks (~130 steps) the states
    that reach the domain start ~1e116 times farther out and the pairs left lie in one cell; the ladder falls to
    m = 1, where 1000 trajectories of 2 steps still leave pairs in only 18 of the 400 cells (29 needed)."""
    problem = get_problem("bp1")
    solver = build_solver("kkl-regression", {"samples": "1000", "horizon": "2", "data": "forward"})
    refusal = r"pairs .* lie in 18 of the domain's 400 cells.* times as\s+wide .* lower burn_in"
    with pytest.raises(ConfigError, match=refusal):
        solver.validate(problem)
    assert solver.dataset(problem).burn_in == 1
    # forward data from 5000 trajectories of 5 steps suffice
    build_solver("kkl-regression", {"data": "forward"}).validate(problem)


def test_the_decoder_inverts_the_exact_T_of_bp1_and_the_observer_settles_with_it():
    problem = get_problem("bp1")
    T = exact_map(problem)
    decoder = fit_decoder(T, problem.box, DecoderOptions(iterations=200))
    x = evaluation_grid(problem.box, 20)
    # a 10x10 network for T^-1 on bp1's domain, where T is smooth (T1 = ln(1 + x1 + x2) with 1 + x1 + x2 >= 0.01):
    # 200 LM iterations reach 1e-4 on the test grid (measured 3e-6 at 400)
    assert np.max(np.abs(decoder(T(x)) - x)) < 1e-4
    study = convergence_study(problem, T, points_per_axis=4, horizon=60, exact_reference=False, decoder=decoder)
    newton = convergence_study(problem, T, points_per_axis=4, horizon=60, exact_reference=False)
    assert study.fraction == newton.fraction == 1.0
    assert study.inverse_iterations == 0 and study.inverse_microseconds > 0


def test_the_decoder_refuses_a_map_with_a_singular_linear_part():
    with pytest.raises(ConfigError, match="singular"):
        fit_decoder(lambda x: np.stack([x[:, 0], 0 * x[:, 1]], axis=1), get_problem("bp1").box)


def test_solve_names_the_data_as_what_limits_the_maps(capsys):
    """In place of "raise max_iterations": bp2's pairs at m = 8 cover 8% of the domain's cells."""
    from suite.cli import main

    argv = ["solve", "--problem", "bp2", "--solver", "kkl-regression", "--repeats", "2"]
    assert main([*argv, *[f"--set={k}={v}" for k, v in {**BP2_DATA, "max_iterations": "20"}.items()]]) == 0
    note = capsys.readouterr().out.split("note: ")[-1]
    assert note.startswith("the data limit these maps: 67 pairs after a burn-in of 8 steps") and "8% of" in note
    assert "raise max_iterations" not in note


def test_a_regression_decoder_fitted_on_its_own_pairs_inverts_them():
    """For kkl-regression the decoder can be fitted on the data (z, x) directly (the observer stage's
    "decoder on the pairs" row). On duffing's pairs (1000 trajectories: 1109 pairs after 39 steps, each z
    within ~1e-8 of T(x)) 200 LM iterations map z back to x on the pairs to 2e-3 (measured 6.5e-4); its linear part
    is the inverse of the map's Jacobian at 0. Too few pairs for its parameters are refused."""
    problem = get_problem("bp2")
    with pytest.raises(ConfigError, match="67 pairs are too few for a decoder of 162 parameters"):
        few = build_solver("kkl-regression", BP2_DATA).dataset(problem)
        fit_decoder(exact_map(problem), problem.box, pairs=(few.z, few.x))
    duffing = get_problem("duffing")
    solver = build_solver("kkl-regression", {"samples": "1000", "max_iterations": "50"})
    data = solver.dataset(duffing)
    (solution,) = solver.solve(duffing, [1])
    decoder = fit_decoder(solution.T_hat, duffing.box, DecoderOptions(iterations=200), pairs=(data.z, data.x))
    measured = float(np.max(np.abs(decoder(data.z) - data.x)))
    assert len(data.x) > 1000 and measured < 2e-3, measured
    step = 1e-6 * np.eye(2)
    jacobian = (solution.T_hat(step) - solution.T_hat(-step)) / 2e-6  # row i: dT_hat/dx_i
    np.testing.assert_allclose(decoder.architecture.linear, np.linalg.inv(jacobian.T), rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("fixed_linear", ["false", "true"])
def test_scaled_targets_train_on_z_over_s_and_store_the_network_that_fits_z(fixed_linear):
    # scale_targets: the network is trained on z / s (s: each component's RMS over the pairs), its fixed linear
    # part (if any) dT/dx(0) / s; the stored network is the trained one with its output rows times s, so it is
    # s * (trained map) exactly (to rounding of one product per weight: 1e-14 of |T| ~ 1-20 here)
    problem = get_problem("bp2")
    settings = {**BP2_DATA, "scale_targets": "true", "fixed_linear": fixed_linear, "max_iterations": "20"}
    solver = build_solver("kkl-regression", settings)
    data = solver.dataset(problem)
    scale = solver.target_scale(problem)
    np.testing.assert_allclose(scale, np.sqrt(np.mean(data.z**2, axis=0)), rtol=1e-15)
    assert scale.max() > 2 * scale.min()  # bp2's two components differ in size: the scaling does something
    stage = solver.build_stage(problem, problem.box)
    np.testing.assert_array_equal(stage.forcing.numpy(), data.z / scale)
    (solution,) = solver.solve(problem, [7])
    trained = solver.architecture(problem)
    raw = np.array(solution.parameters)
    from solvers.pinn_adam import output_scaled

    inverse = output_scaled(trained, raw, 1 / scale)  # the network as trained, before its output was scaled
    trained_map = NetworkMap(trained, inverse)
    np.testing.assert_allclose(solution.T_hat(data.x), scale * trained_map(data.x), rtol=0, atol=1e-13)
    # what the store gives back is that map (load_map rebuilds network_architecture from the parameters)
    np.testing.assert_array_equal(solver.load_map(problem, solution.parameters)(data.x), solution.T_hat(data.x))
    if fixed_linear == "true":
        stored = solver.network_architecture(problem)
        np.testing.assert_allclose(np.array(stored.linear), np.array(trained.linear) * scale[:, None], rtol=1e-15)


def test_scaled_targets_leave_an_unscaled_regression_bit_for_bit_as_it_was():
    problem = get_problem("bp2")
    plain = build_solver("kkl-regression", {**BP2_DATA, "max_iterations": "10"})
    np.testing.assert_array_equal(plain.target_scale(problem), np.ones(2))
    assert plain.network_architecture(problem) == plain.architecture(problem)
    with pytest.raises(ConfigError, match="scale_targets rescales the regression's targets only"):
        build_solver("kkl-regression", {**BP2_DATA, "scale_targets": "true", "equation_weight": "1"})


def test_a_regression_of_more_rows_than_numpys_buffer_does_not_depend_on_its_batch():
    # duffing's pairs give ~14000 residual rows; numpy's einsum over a batch (S, R) summed a row in another order
    # than over that row alone past its 8192-element buffer, so the LM's first loss, and from there a network's
    # last bits, depended on the batch (seen: 7 of 12 seeds differed by up to 3e-9 in their parameters)
    problem = get_problem("duffing")
    solver = build_solver("kkl-regression", {"samples": "4000", "cover": "1", "max_iterations": "15"})
    rows = problem.n * len(solver.dataset(problem).x)
    assert rows > 8192
    seeds = repeat_seeds(0, "duffing", "kkl-regression", 6)
    together = solver.solve(problem, seeds)
    for seed, solution in zip(seeds, together):
        (alone,) = solver.solve(problem, [seed])
        np.testing.assert_array_equal(alone.parameters, solution.parameters)


# -- the field's data recipe: backward through Phi^-1, then forward from z = 0 ------------------------------------


def test_backward_pairs_from_the_closed_form_inverse_lie_in_the_domain_within_their_stated_error():
    problem = get_problem("bp2")
    for burn_in in ("5", "8", "0"):
        data = build_solver("kkl-regression", {"samples": "2000", "horizon": "3", "burn_in": burn_in}).dataset(problem)
        assert data.recipe == "backward" and data.dropped == 0
        assert problem.box.contains(data.x).all() and len(data.x) >= 2000  # every initial state is a pair at t = m
        # z(0) - T(x0) = -sum_{k > m} A^(k-1) b(h(x(-k))): the stated estimate is that tail's first term,
        # |A^(m-1) b(h(x(-m)))|, which bounds the tail where it converges geometrically (A = diag(0, 0.1): each
        # further term is <= 0.1 of the last, so the tail is <= 1.12 times the next term, itself below the
        # estimate); measured at m = 5: 1.1e-5 against 5.0e-4
        assert _pairs_error(problem, data) <= data.error_bound
    chosen = build_solver("kkl-regression", {"samples": "2000", "horizon": "1"}).dataset(problem)
    # the chosen m: the least at which 90% of the orbits' estimates are <= burn_in_tolerance (1e-8): m = 14 here,
    # every pair then exact to 1e-8 (measured 4.7e-9)
    assert chosen.burn_in >= 8 and _pairs_error(problem, chosen) <= 1e-8


def test_a_model_problem_without_a_declared_inverse_is_inverted_by_newton_as_the_closed_form():
    closed = get_problem("bp2")
    newton = dataclasses.replace(closed, phi_inverse=None)
    points = np.random.default_rng(5).uniform(closed.box.lower, closed.box.upper, size=(500, 2))
    exact, found = closed.step_back(points)
    solved, converged = newton.step_back(points)
    assert found.all() and converged.all()
    # Newton stops at |Phi(x) - y| <= 2^-48 (1 + |y|); Phi^-1's Lipschitz constant on the domain's preimages is
    # below 1e3 (x1 = 2q / (1 - 2q) steepens near q = 1/2), so the preimages agree to 1e-11
    np.testing.assert_allclose(solved, exact, rtol=0, atol=1e-11)
    np.testing.assert_allclose(closed.step(solved), points, rtol=0, atol=1e-13)


def test_the_regression_on_bp1_is_not_applicable_with_its_figure_and_bp2_is():
    solver = build_solver("kkl-regression", {"samples": "500"})
    # bp1: A's slow eigenvalue (0.84) outlasts F's (0.13, 0.77), so r ||A^m S F^-m|| never falls below 1 (it grows
    # with m after its minimum, measured 1.02 at m = 1); bp2: A = diag(0, 0.1) forgets faster than F^-1 grows
    assert solver.growth(get_problem("bp1")) > 1.0 and not solver.applicable(get_problem("bp1"))
    assert solver.growth(get_problem("bp2")) < 1e-12 and solver.applicable(get_problem("bp2"))
    solutions = build_solver("kkl-regression", {"samples": "500", "max_iterations": "2"}).solve(get_problem("bp1"), [1])
    assert solutions[0].stats["applicable"] is False and solutions[0].stats["data"] == "backward"


def test_a_simulator_without_a_backward_map_gets_forward_data_and_backward_is_refused_by_name():
    problem = get_problem("duffing-bb")
    assert not problem.can_step_back
    assert build_solver("kkl-regression", {"samples": "400"}).dataset(problem).recipe == "forward"
    with pytest.raises(ConfigError, match=r"declares no inverse of Phi \(phi_inverse .* simulate_backward"):
        build_solver("kkl-regression", {"samples": "400", "data": "backward"}).dataset(problem)


def test_bp2_regression_at_the_fast_profiles_settings_is_within_the_goal():
    # the fast profile's settings: 2000 backward-then-forward pairs, the fixed linear part, 600 LM iterations;
    # the goal is a median largest-component Linf error of T <= 5e-4 (8 seeds here measured 1.2e-4 median)
    settings = {"samples": "2000", "horizon": "1", "fixed_linear": "true", "max_iterations": "600",
                "gram_product": "tiled"}  # fmt: skip
    problem = get_problem("bp2")
    solutions = build_solver("kkl-regression", settings).solve(problem, repeat_seeds(0, "bp2", "kkl-regression", 4))
    grid = evaluation_grid(problem.box)
    errors = [float(np.max(np.abs(s.T_hat(grid) - problem.reference_T(grid)))) for s in solutions]
    assert np.median(errors) <= 5e-4, errors


def test_minibatch_adam_gives_a_network_the_same_numbers_in_any_batch_and_keeps_its_best_validation_iterate():
    problem = get_problem("bp2")
    solver = build_solver("kkl-regression-adam", {"samples": "300", "horizon": "1", "epochs": "6", "patience": "2"})
    seeds = repeat_seeds(0, "bp2", "kkl-regression-adam", 3)
    together = solver.solve(problem, seeds)
    alone = solver.solve(problem, seeds[1:2])
    np.testing.assert_array_equal(together[1].parameters, alone[0].parameters)
    for solution in together:
        curve = [loss for _, loss in solution.stats["stages"][0]["curve"]]
        assert solution.stats["stop_reason"] in ("early stopping on the validation split", "iteration budget")
        assert len(curve) >= 2 and np.isfinite(curve).all()


def test_scaled_targets_with_a_fixed_linear_part_on_forward_data_build_their_pairs_once():
    # the fixed linear part is scaled by the pairs' RMS, and forward data's burn-in ladder counted the network's
    # parameters through that same architecture: an endless recursion on the verdict's pendulum (a simulator)
    problem = get_problem("duffing-bb")
    solver = build_solver("kkl-regression-adam", {"samples": "400", "fixed_linear": "true", "epochs": "2"})
    assert solver.dataset(problem).recipe == "forward"
    (solution,) = solver.solve(problem, [3])
    assert solution.status.usable and solution.stats["data"] == "forward"
