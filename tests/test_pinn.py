"""PINN solvers: exact Jacobians, batched LM, seed independence, schedules, black-box FD, save/load."""

import dataclasses

import numpy as np
import pytest
import torch

from problems import get_problem
from solvers import build_solver, solver_registry
from solvers.levenberg_marquardt import LMOptions, from_jacobian, levenberg_marquardt
from solvers.network import Architecture, as_numpy_map, load_networks, save_networks
from suite.core.box import Box
from suite.core.errors import ConfigError
from suite.core.seeds import repeat_seeds
from suite.evaluation import score


def stage_functions(problem_name: str, solver_name: str = "pinn-single", **settings):
    problem = get_problem(problem_name)
    solver = build_solver(solver_name, {k: str(v) for k, v in settings.items()})
    architecture = solver.architecture(problem)
    stage = solver.build_stage(problem, problem.box)
    dT0 = torch.as_tensor(solver.target_jacobian(problem))
    residual = solver.residual_function(problem, stage, architecture, dT0)
    jacobian = solver.jacobian_function(problem, stage, architecture, dT0)
    return problem, solver, architecture, residual, jacobian


def test_paper_network_has_57_parameters():
    assert Architecture(2, (5, 5), "sigmoid").parameter_count == 57


@pytest.mark.parametrize(
    "problem_name, settings",
    [
        ("bp1", {}),
        ("bp2", {"w_equation": 2.0, "w_origin": 3.0, "w_jacobian": 0.5}),
        ("tri3", {"widths": "5,4,3"}),
        ("bp1", {"fixed_linear": "true", "train_grid": "lobatto"}),
        ("bp2", {"fixed_linear": "true", "train_grid": "chebyshev"}),
        ("bp1", {"widths": "4,3,5", "activation": "tanh"}),
        ("bp2", {"widths": "7"}),
    ],
)
def test_analytic_jacobian_equals_autodiff(problem_name, settings):
    # both are exact derivatives evaluated in float64: they agree to rounding (1e-13 for O(1) entries)
    _, solver, architecture, residual, jacobian = stage_functions(problem_name, **settings)
    theta = torch.as_tensor(np.stack([architecture.initial_parameters(s, "normal") for s in range(3)]))
    rows = torch.arange(3)
    r, J = jacobian(theta, rows)
    reference = torch.func.vmap(torch.func.jacfwd(lambda t: residual(t[None], rows[:1])[0]))(theta)
    assert torch.allclose(r, residual(theta, rows), atol=1e-13, rtol=0)
    assert torch.allclose(J, reference, atol=1e-13, rtol=0)


def test_black_box_forward_difference_jacobian_is_close_to_exact():
    # forward differences with step 1e-5: truncation error ~ h |r''| / 2 ~ 1e-5 for O(1) curvature
    _, _, architecture, _, exact = stage_functions("bp1")
    _, _, _, _, approximate = stage_functions("bp1-bb", "pinn-blackbox")
    theta = torch.as_tensor(np.stack([architecture.initial_parameters(s) for s in range(2)]))
    rows = torch.arange(2)
    (r_exact, J_exact), (r_fd, J_fd) = exact(theta, rows), approximate(theta, rows)
    assert torch.allclose(r_exact, r_fd, atol=1e-9)  # the same residuals, Phi and dT/dx(0) by simulator + FD
    assert torch.max(torch.abs(J_exact - J_fd)) < 1e-4
    assert torch.max(torch.abs(J_exact - J_fd)) > 1e-10  # it really is a finite-difference approximation


def test_batched_lm_solves_rosenbrock_from_every_start():
    def residual(theta, rows=None):
        x, y = theta[:, 0], theta[:, 1]
        return torch.stack([10 * (y - x**2), 1 - x], dim=-1)

    def residual_and_jacobian(theta, rows=None):
        x = theta[:, 0]
        J = torch.zeros(theta.shape[0], 2, 2, dtype=theta.dtype)
        J[:, 0, 0], J[:, 0, 1], J[:, 1, 0] = -20 * x, 10.0, -1.0
        return residual(theta), J

    starts = torch.tensor([[-1.2, 1.0], [2.0, -1.0], [0.0, 0.0], [1.0, 1.0]], dtype=torch.float64)
    result = levenberg_marquardt(starts, from_jacobian(residual_and_jacobian), LMOptions(max_iterations=500))
    assert np.allclose(result.theta, 1.0, atol=1e-8)
    assert all(reason.converged for reason in result.reasons)
    assert result.iterations[3] <= result.iterations[0]  # the start at the minimum stops at once


@pytest.mark.parametrize("P", [1, 3, 4, 5, 8, 57, 114])
def test_the_damped_cholesky_solve_agrees_with_lapack_and_refuses_an_indefinite_matrix(P):
    from solvers.levenberg_marquardt import _cholesky_solve

    rng = np.random.default_rng(P)
    J = rng.standard_normal((2 * P, P)) * np.exp(rng.uniform(-3, 3, P))
    normal, gradient, shift = J.T @ J, rng.standard_normal(P), np.full(P, 1e-3)
    L, y, step, sums = np.zeros((P, P)), np.empty(P), np.empty(P), np.empty(4)
    assert _cholesky_solve(normal, gradient, shift, L, y, step, sums)
    expected = np.linalg.solve(normal + np.diag(shift), -gradient)
    # backward stable: the error is ~ eps times the condition number (at most ~1e9 here) relative to the step
    condition = np.linalg.cond(normal + np.diag(shift))
    assert np.max(np.abs(step - expected)) <= 1e-14 * condition * np.max(np.abs(expected))
    factor = np.tril(L)
    assert np.allclose(factor @ factor.T, normal + np.diag(shift), rtol=1e-12, atol=1e-12 * np.abs(normal).max())
    indefinite = normal.copy()
    indefinite[P - 1, P - 1] = -1.0  # the last pivot is negative
    assert not _cholesky_solve(indefinite, gradient, np.zeros(P), L, y, step, sums)


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("xtol", "inf", "xtol must be a finite number >= 0"),
        ("xtol", "1e309", "xtol must be a finite number >= 0"),
        ("ftol", "nan", "ftol must be a finite number >= 0"),
        ("damping_initial", "inf", "damping_initial must be a finite number > 0"),
        ("w_equation", "inf", "w_equation must be a finite number >= 0"),
        ("anchor_weight", "-1", "anchor_weight must be a finite number >= 0"),
    ],
)
def test_non_finite_or_out_of_range_options_are_refused_by_name(key, value, message):
    # each of these once trained and was stored as a good result (or crashed inside PyTorch): refused on build
    with pytest.raises(ConfigError, match=message):
        build_solver("pinn-greedy", {key: value})


def test_a_loss_with_every_weight_zero_is_refused():
    with pytest.raises(ConfigError, match="all 0: the loss would be identically zero"):
        build_solver("pinn-single", {"w_equation": "0", "w_origin": "0", "w_jacobian": "0"})
    build_solver("pinn-single", {"w_origin": "0", "w_jacobian": "0"})  # one positive weight is enough


def test_lm_options_are_validated():
    with pytest.raises(ConfigError, match="max_iterations must be a positive integer"):
        LMOptions(max_iterations=0)
    with pytest.raises(ConfigError, match="damping_max must be a finite number above damping_initial"):
        LMOptions(damping_max=float("inf"))
    with pytest.raises(ConfigError, match="damping must be 'identity', 'marquardt' or 'minpack'"):
        LMOptions(damping="other")
    with pytest.raises(ConfigError, match="damping_strategy must be"):
        LMOptions(damping_strategy="other")


def test_lm_options_are_declared_once_and_set_by_their_flat_keys():
    from dataclasses import fields

    from suite.core import config

    solver = build_solver("pinn-greedy", {"max_iterations": "7", "damping_strategy": "multiplicative",
                                          "damping_up": "4", "widths": "3,3"})  # fmt: skip
    assert solver.lm == LMOptions(max_iterations=7, damping_strategy="multiplicative", damping_up=4.0)
    assert solver.widths == (3, 3)
    lm_keys = [f.name for f in fields(LMOptions)]
    assert not set(lm_keys) & {f.name for f in fields(type(solver))}  # no copy of an LM option on the solver
    assert set(lm_keys) <= set(config.field_names(type(solver)))
    assert config.differing_fields(solver) == {
        "max_iterations": 7, "damping_strategy": "multiplicative", "damping_up": 4.0, "widths": (3, 3)}  # fmt: skip
    assert config.settings(solver)["damping"] == LMOptions().damping
    with pytest.raises(ConfigError, match="damping_up must be a finite number > 1"):
        build_solver("pinn-single", {"damping_up": "0.5"})
    with pytest.raises(ConfigError, match="valid options: .*max_iterations"):
        build_solver("pinn-single", {"lm": "x"})


def test_an_option_key_declared_in_two_groups_is_refused():
    from dataclasses import dataclass

    from suite.core import config

    @dataclass(frozen=True)
    class Clash:
        max_iterations: int = 1
        lm: LMOptions = LMOptions()

    with pytest.raises(TypeError, match="max_iterations declared in more than one option group"):
        config.field_names(Clash)


@pytest.mark.parametrize("threads, gram_product", [(1, "bmm"), (2, "bmm"), (2, "syrk"), (2, "tiled")])
def test_seed_result_does_not_depend_on_its_batch(threads, gram_product):
    # the issue asks for 1e-12; the trainer is built to give bit-identical parameters, so test equality. With
    # "syrk" the kernel passes 4 networks at a time, so 20 seeds cross five chunks
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        problem = get_problem("bp1")
        settings = {"max_iterations": "25", "schedule": "-0.2,-0.35,-0.495", "gram_product": gram_product}
        seeds = repeat_seeds(0, "bp1", "pinn-greedy", 16)
        alone = build_solver("pinn-greedy", {**settings, "batch_size": "1"}).solve(problem, [seeds[5]])[0]
        batch = build_solver("pinn-greedy", {**settings, "batch_size": "16"}).solve(problem, seeds)
        split = build_solver("pinn-greedy", {**settings, "batch_size": "3"}).solve(problem, seeds[4:9])
    finally:
        torch.set_num_threads(previous)
    # 20 seeds are evaluated in two chunks of the compiled kernel (16 + 4): seed 17 sits in the second
    crossing = build_solver("pinn-greedy", {**settings, "batch_size": "20"}).solve(
        problem, repeat_seeds(0, "bp1", "pinn-greedy", 20)
    )
    late = build_solver("pinn-greedy", {**settings, "batch_size": "1"}).solve(problem, [crossing[17].seed])[0]
    assert batch[5].seed == alone.seed == split[1].seed
    assert np.array_equal(batch[5].parameters, alone.parameters)
    assert np.array_equal(split[1].parameters, alone.parameters)
    assert np.array_equal(crossing[5].parameters, alone.parameters)
    assert np.array_equal(crossing[17].parameters, late.parameters)
    assert len({round(float(s.parameters[0]), 12) for s in batch}) == 16  # seeds do differ


def test_each_stage_keeps_its_loss_curve_and_a_seeds_curve_does_not_depend_on_its_batch():
    # the loss curve the store keeps (and MLflow draws): from the stage's start to its end, at the sampled
    # iteration counts, each point the loss then (LM accepts only decreases, so it never rises)
    from solvers.levenberg_marquardt import curve_iterations

    problem = get_problem("bp1")
    settings = {"max_iterations": "30", "schedule": "-0.2,-0.495"}
    seeds = repeat_seeds(0, "bp1", "pinn-greedy", 4)
    batch = build_solver("pinn-greedy", settings).solve(problem, seeds)
    alone = build_solver("pinn-greedy", settings).solve(problem, [seeds[2]])[0]
    sampled = set(curve_iterations(30).tolist())
    assert list(curve_iterations(30)) == sorted(sampled) and {0, 1, 30} <= sampled and len(sampled) <= 11
    for solution in batch:
        assert len(solution.stats["stages"]) == 2
        for stage in solution.stats["stages"]:
            done, losses = zip(*stage["curve"])
            assert done[0] == 0 and done[-1] == stage["iterations"] and list(done) == sorted(set(done))
            assert set(done[:-1]) <= sampled and losses[-1] == stage["loss"]
            assert all(later <= earlier for earlier, later in zip(losses, losses[1:]))
    assert [s["curve"] for s in batch[2].stats["stages"]] == [s["curve"] for s in alone.stats["stages"]]


def test_the_loss_curve_of_a_batched_lm_follows_every_row_to_its_own_end():
    def residual_and_jacobian(theta, rows=None):
        x = theta[:, 0]
        J = torch.zeros(theta.shape[0], 2, 2, dtype=theta.dtype)
        J[:, 0, 0], J[:, 0, 1], J[:, 1, 0] = -20 * x, 10.0, -1.0
        return torch.stack([10 * (theta[:, 1] - x**2), 1 - x], dim=-1), J

    starts = torch.tensor([[-1.2, 1.0], [1.0, 1.0]], dtype=torch.float64)
    result = levenberg_marquardt(starts, from_jacobian(residual_and_jacobian), LMOptions(max_iterations=500))
    far, at_minimum = result.loss_curve(0), result.loss_curve(1)
    assert far[0] == (0, pytest.approx(24.2, rel=1e-14))
    assert far[-1] == (int(result.iterations[0]), float(result.loss[0]))
    assert len(far) > 3 and at_minimum == [(0, 0.0)] + ([(1, 0.0)] if result.iterations[1] else [])


def test_candidates_continue_the_one_with_the_lowest_geometric_mean_stage_loss():
    # k candidates train side by side through `choose_after` stages; the chosen one must then equal, bit for
    # bit, that candidate's initialisation trained alone (choosing perturbs nothing), and it must be the one
    # whose first stages' losses have the lowest geometric mean
    from suite.core.seeds import candidate_seed

    problem = get_problem("bp1")
    settings = {"max_iterations": "15", "schedule": "-0.2,-0.35,-0.495"}
    seeds = repeat_seeds(0, "bp1", "pinn-greedy", 2)
    chosen = build_solver("pinn-greedy", {**settings, "candidates": "3", "choose_after": "2"}).solve(problem, seeds)
    for seed, solution in zip(seeds, chosen):
        alone = [build_solver("pinn-greedy", settings).solve(problem, [candidate_seed(seed, j)])[0] for j in range(3)]
        criterion = [np.mean(np.log([stage["loss"] for stage in a.stats["stages"][:2]])) for a in alone]
        best = int(np.argmin(criterion))
        assert solution.stats["candidate"] == best and solution.seed == seed
        assert np.array_equal(solution.parameters, alone[best].parameters)
        assert solution.stats["candidate_losses"] == [a.stats["stages"][1]["loss"] for a in alone]
    assert candidate_seed(seeds[0], 0) == seeds[0]  # one candidate trains exactly what the seed alone would
    assert len({candidate_seed(seeds[0], j) for j in range(3)}) == 3


def test_choosing_after_a_stage_the_schedule_lacks_is_refused():
    solver = build_solver("pinn-greedy", {"candidates": "2", "choose_after": "19"})
    with pytest.raises(ConfigError, match="choose_after=19 but the schedule has 18 stage"):
        solver.solve(get_problem("bp1"), [0])
    with pytest.raises(ConfigError, match="candidates must be a positive integer"):
        build_solver("pinn-single", {"candidates": "0"})


def test_stage_iterations_budget_the_first_stages_and_leave_the_rest_at_max_iterations():
    # xtol=0: no stage stops before its budget, so each stage's iteration count is its budget exactly; the
    # budgets equal to max_iterations must train bit for bit what max_iterations alone trains
    problem = get_problem("bp1")
    settings = {"max_iterations": "6", "xtol": "0", "schedule": "-0.2,-0.35,-0.495"}
    seeds = repeat_seeds(0, "bp1", "pinn-greedy", 2)
    for name in ("pinn-greedy", "pinn-blackbox"):
        target = problem if name == "pinn-greedy" else get_problem("bp1-bb")
        budgeted = build_solver(name, {**settings, "stage_iterations": "11,3"}).solve(target, seeds)
        for solution in budgeted:
            assert [stage["iterations"] for stage in solution.stats["stages"]] == [11, 3, 6]
        plain = build_solver(name, settings).solve(target, seeds)
        same = build_solver(name, {**settings, "stage_iterations": "6,6,6"}).solve(target, seeds)
        for a, b in zip(plain, same):
            assert np.array_equal(a.parameters, b.parameters)
        assert not np.array_equal(plain[0].parameters, budgeted[0].parameters)


def test_more_stage_budgets_than_stages_or_a_zero_budget_are_refused():
    solver = build_solver("pinn-single", {"stage_iterations": "100,100"})
    with pytest.raises(ConfigError, match="stage_iterations gives 2 budgets but the schedule has 1 stage"):
        solver.solve(get_problem("bp1"), [0])
    with pytest.raises(ConfigError, match="stage_iterations must be a positive integer"):
        build_solver("pinn-greedy", {"stage_iterations": "100,0"})


def test_greedy_training_learns_T_on_a_small_domain():
    # On [-0.2, 0]^2 150 iterations per stage must beat 1 iteration per stage by far: a broken trainer,
    # Jacobian or loss fails this. Measured: median Linf(T1) 1.3e-2 against 9.8e-2.
    problem = dataclasses.replace(get_problem("bp1"), domain_lower=-0.2, greedy_schedule=(-0.1, -0.15, -0.2))
    solver = build_solver("pinn-greedy", {"max_iterations": "150"})
    solutions = solver.solve(problem, repeat_seeds(0, "small", "pinn-greedy", 4))
    errors = [score(problem, s) for s in solutions]
    untrained = build_solver("pinn-greedy", {"max_iterations": "1"}).solve(problem, [solutions[0].seed])[0]
    assert np.median([e["T1_Linf"] for e in errors]) < 2e-2
    assert np.median([e["T2_Linf"] for e in errors]) < 2e-2
    assert score(problem, untrained)["T1_Linf"] > 5 * np.median([e["T1_Linf"] for e in errors])
    assert all(s.stats["loss"] < 1e-5 and len(s.stats["stages"]) == 3 for s in solutions)  # measured 2e-7..1e-6
    assert untrained.stats["loss"] > 10 * max(s.stats["loss"] for s in solutions)


def test_single_domain_uses_one_stage_and_greedy_the_paper_schedule():
    problem = get_problem("bp1")
    single = build_solver("pinn-single", {"max_iterations": "2"})
    greedy = build_solver("pinn-greedy", {"max_iterations": "2"})
    assert single.stages_for(problem) == (Box.corner(-0.495, 2),)
    corners = [Box.corner(a, 2) for a in problem.greedy_schedule]
    assert list(greedy.stages_for(problem)) == corners and len(problem.greedy_schedule) == 18
    solution = greedy.solve(problem, [1])[0]
    assert [stage["box"] for stage in solution.stats["stages"]] == [box.as_pairs() for box in corners]


@pytest.mark.parametrize(
    "schedule, message",
    [
        ("-0.1,-0.3", r"must end at the domain \[-0.495, 0\]\^2; it ends at \[-0.3, 0\]\^2"),
        ("-0.3,-0.1,-0.495", "must be nested"),
        ("0.5,0.25,1", "must be nested"),
        ("1.5,1", r"a scale of the domain must lie in \(0, 1\]"),
        ("0,1", r"a scale of the domain must lie in \(0, 1\]"),
    ],
)
def test_bad_schedules_are_refused_before_training(schedule, message):
    solver = build_solver("pinn-greedy", {"schedule": schedule})
    with pytest.raises(ConfigError, match=message):
        solver.solve(get_problem("bp1"), [0])


def test_an_empty_schedule_is_refused_with_the_fix():
    problem = dataclasses.replace(get_problem("bp1"), greedy_schedule=())
    with pytest.raises(ConfigError, match=r"declares no greedy schedule: give one with --set schedule=.*pinn-single"):
        build_solver("pinn-greedy", {}).solve(problem, [0])


@pytest.mark.parametrize("widths", ["0,5", "5,-1", "a,b", ""])
def test_bad_widths_are_refused(widths):
    with pytest.raises(ConfigError, match="widths"):
        build_solver("pinn-single", {"widths": widths})


def test_black_box_solver_refuses_model_problems_and_model_solvers_refuse_black_box():
    with pytest.raises(ConfigError, match="does not accept model problems"):
        build_solver("pinn-blackbox", {}).solve(get_problem("bp1"), [0])
    with pytest.raises(ConfigError, match="does not accept black-box problems"):
        build_solver("pinn-greedy", {}).solve(get_problem("bp1-bb"), [0])


@pytest.mark.parametrize("key, value", [("gram_product", "syrk"), ("gram_row_multiple", "12")])
def test_black_box_refuses_product_settings_its_finite_difference_jacobian_ignores(key, value):
    with pytest.raises(ConfigError, match=f"{key}={value} has no effect with jacobian=finite-difference"):
        build_solver("pinn-blackbox", {key: value})
    assert getattr(build_solver("pinn-blackbox", {key: value, "jacobian": "exact"}), key) == type(
        getattr(build_solver("pinn-blackbox", {}), key)
    )(value)  # the exact Jacobian goes through the kernel, which takes them


def test_black_box_training_reduces_the_loss():
    problem = get_problem("bp2-bb")
    solver = build_solver("pinn-blackbox", {"greedy": "false", "max_iterations": "40"})
    (solution,) = solver.solve(problem, [3])
    first = build_solver("pinn-blackbox", {"greedy": "false", "max_iterations": "1"}).solve(problem, [3])[0]
    assert solution.stats["loss"] < 1e-2 * first.stats["loss"]
    assert np.isfinite(score(problem, solution)["T2_Linf"])


def test_a_fixed_linear_part_is_the_sylvester_solution_added_to_the_network():
    problem = get_problem("bp1")
    plain = build_solver("pinn-single", {}).architecture(problem)
    solver = build_solver("pinn-single", {"fixed_linear": "true"})
    with_linear = solver.architecture(problem)
    M = solver.target_jacobian(problem)  # [[1, 1], [0, 1]] for bp1, to rounding
    assert np.allclose(M, [[1, 1], [0, 1]], atol=1e-12) and with_linear.parameter_count == plain.parameter_count
    theta = torch.as_tensor(np.stack([plain.initial_parameters(s) for s in range(3)]))
    x = torch.as_tensor(np.random.default_rng(1).uniform(-0.5, 0, (7, 2)))
    # the same parameters: outputs differ by M x exactly (to rounding), the Jacobian at 0 by M
    difference = with_linear.forward(theta, x) - plain.forward(theta, x)
    assert torch.allclose(difference, (x @ torch.as_tensor(M).T).expand(3, 7, 2), atol=1e-15, rtol=0)
    assert torch.allclose(with_linear.jacobian_at_zero(theta) - plain.jacobian_at_zero(theta), torch.as_tensor(M))
    with pytest.raises(ConfigError, match="linear must be a finite 2x2 matrix"):
        Architecture(2, linear=((1.0, 0.0),))


def test_training_grids_are_named_and_checked():
    from suite.core.grids import chebyshev_nodes, lobatto_nodes, training_grid

    nodes = lobatto_nodes(-0.5, 0.0, 5)
    assert nodes[0] == -0.5 and nodes[-1] == 0.0 and np.allclose(nodes + nodes[::-1], -0.5)  # symmetric, ends in
    assert np.allclose(nodes[1], -0.25 - 0.25 * np.cos(np.pi / 4))
    box = Box.corner(-0.3, 2)
    assert np.array_equal(training_grid(box, 4, "chebyshev")[:, 1], np.tile(chebyshev_nodes(-0.3, 0, 4), 4))
    assert np.array_equal(training_grid(box, 4), training_grid(box, 4, "equispaced"))
    with pytest.raises(ConfigError, match="train_grid must be one of equispaced, chebyshev, lobatto"):
        build_solver("pinn-greedy", {"train_grid": "random"})


def test_saved_networks_reload_to_the_same_map(tmp_path):
    problem = get_problem("bp1")
    solver = build_solver("pinn-single", {"max_iterations": "5", "fixed_linear": "true"})
    solutions = solver.solve(problem, [7, 8])
    path = tmp_path / "nets.npz"
    architecture = solver.architecture(problem)
    save_networks(path, architecture, np.stack([s.parameters for s in solutions]), [7, 8], problem="bp1")
    loaded_architecture, parameters, seeds, metadata = load_networks(path)
    assert loaded_architecture == architecture and list(seeds) == [7, 8] and metadata["problem"] == "bp1"
    points = np.random.default_rng(0).uniform(-0.495, 0, size=(30, 2))
    for solution, theta in zip(solutions, parameters):
        assert np.array_equal(as_numpy_map(loaded_architecture, theta)(points), solution.T_hat(points))


def test_anchored_stage_jacobian_is_exact_and_anchor_rows_measure_drift():
    from solvers.pinn import Anchor
    from solvers.pinn_kernel import network_outputs

    problem = get_problem("bp1")
    solver = build_solver("pinn-greedy", {"anchor_weight": "4"})
    architecture = solver.architecture(problem)
    stage = solver.build_stage(problem, Box.corner(-0.3, 2), anchor_box=Box.corner(-0.2, 2))
    assert stage.anchor_count == 225
    dT0 = torch.as_tensor(solver.target_jacobian(problem))
    theta = torch.as_tensor(np.stack([architecture.initial_parameters(s, "normal") for s in range(3)]))
    points = stage.inputs[stage.anchor_start : stage.anchor_start + stage.anchor_count]
    targets = network_outputs(architecture, theta, points)
    # the compiled network's values equal the torch network's to rounding
    assert torch.allclose(targets, architecture.forward(theta, points).transpose(1, 2), atol=1e-14, rtol=0)
    anchor = Anchor(targets)
    residual = solver.residual_function(problem, stage, architecture, dT0, anchor)
    jacobian = solver.jacobian_function(problem, stage, architecture, dT0, anchor)
    rows = torch.arange(3)
    r, J = jacobian(theta, rows)
    assert r.shape[1] == 2 * 225 + 2 + 4 + 2 * 225
    assert torch.all(r[:, -450:] == 0)  # the networks sit exactly on their own targets
    reference = torch.func.vmap(torch.func.jacfwd(lambda t, k: residual(t[None], k[None])[0]))(theta, rows)
    assert torch.allclose(J, reference, atol=1e-13, rtol=0)
    shifted = residual(theta, torch.tensor([1, 2, 0]))  # someone else's targets: the drift is no longer zero
    assert torch.abs(shifted[:, -450:]).max() > 1e-3


def test_vectorised_exp_is_within_one_ulp_of_libm():
    # Cody-Waite reduction and a degree-13 Taylor polynomial: truncation < 1e-17, so the error is rounding,
    # measured below 1 ulp; the test allows 2 ulp of libm's value over the whole finite range
    from solvers.pinn_kernel import exp_vectorised

    rng = np.random.default_rng(0)
    x = np.concatenate([np.linspace(-708, 709, 100_001), rng.uniform(-40, 40, 100_000), [0.0, -0.0, 1e-300]])
    out = np.empty_like(x)
    exp_vectorised(x, out)
    reference = np.exp(x)
    assert np.all(np.abs(out - reference) <= 2 * np.spacing(reference))


def test_black_box_exact_jacobian_equals_the_model_jacobian():
    # the residual depends on the parameters only through the network at the simulator's images, so the exact
    # Jacobian of the black-box twin is the model problem's (to rounding: the images are the same function
    # evaluated in numpy); only dT/dx(0), by central differences, differs (~1e-10), in the residual alone
    _, _, architecture, _, model = stage_functions("bp1")
    _, solver, _, _, exact = stage_functions("bp1-bb", "pinn-blackbox", jacobian="exact")
    assert not solver.finite_difference_jacobian()
    theta = torch.as_tensor(np.stack([architecture.initial_parameters(s) for s in range(3)]))
    rows = torch.arange(3)
    (r_model, J_model), (r_exact, J_exact) = model(theta, rows), exact(theta, rows)
    assert torch.allclose(J_exact, J_model, atol=1e-12, rtol=0)
    assert torch.allclose(r_exact, r_model, atol=1e-8, rtol=0)
    with pytest.raises(ConfigError, match="jacobian must be one of finite-difference, exact"):
        build_solver("pinn-blackbox", {"jacobian": "adjoint"})


def test_grouped_weighted_sum_rounds_exactly_like_one_pass_per_term():
    # the kernel sums a layer's terms four to a pass; the stored results stay valid only if that is bit for bit
    # the sum of one fused multiply-add per term, in order, that the kernel computed before (reference below)
    from numba import njit

    from solvers.pinn_kernel import _weighted_sum

    @njit(fastmath={"contract"}, error_model="numpy")
    def one_pass_per_term(out, start, weights, first, stride, inputs, count, factor, use_factor, Q):
        for m in range(Q):
            out[m] = start
        for j in range(count):
            w = weights[first + j * stride]
            u = inputs[j]
            for m in range(Q):
                out[m] += w * u[m]
        if use_factor:
            for m in range(Q):
                out[m] *= factor[m]

    rng = np.random.default_rng(3)
    Q = 37
    inputs = rng.normal(size=(9, Q))
    weights = rng.normal(size=40)
    factor = rng.uniform(0.1, 0.3, size=Q)
    for count in range(10):
        for start, use_factor, stride in ((0.0, True, 3), (0.7, False, 1), (-1.3, True, 4)):
            grouped, reference = np.empty(Q), np.empty(Q)
            _weighted_sum(grouped, start, weights, 2, stride, inputs, count, factor, use_factor, Q)
            one_pass_per_term(reference, start, weights, 2, stride, inputs, count, factor, use_factor, Q)
            assert np.array_equal(grouped.view(np.int64), reference.view(np.int64)), (count, start, use_factor)


def test_every_image_of_bp1s_box_leaves_it_so_the_equation_alone_does_not_pin_T_there():
    # Phi_1(x) = exp(0.2 x2 / (1 + x2)) sqrt(s) - 1 - 0.4 x2 - 0.5 ln s (s = 1 + x1 + x2) is > 0 on the box
    # x <= 0, x != 0: the equation at x_i ties T_hat(x_i) only to T_hat at a point outside the box
    problem = get_problem("bp1")
    grid = build_solver("pinn-single", {}).build_stage(problem, problem.box).inputs[:225].numpy()
    images = problem.step(grid)
    away = np.any(grid != 0, axis=1)
    assert np.all(images[away, 0] > 0)


@pytest.mark.parametrize("radius", [0.5, 2.0])
def test_image_radius_collocates_at_the_images_that_stay_within_it(radius):
    problem = get_problem("bp1")
    plain = build_solver("pinn-single", {}).build_stage(problem, problem.box)
    solver = build_solver("pinn-single", {"image_radius": str(radius)})
    stage = solver.build_stage(problem, problem.box)
    grid = plain.inputs[: plain.points].numpy()
    images = problem.step(grid)
    near = np.all(np.abs(images) <= radius, axis=1) & np.all(np.abs(problem.step(images)) <= radius, axis=1)
    assert 0 < near.sum() < len(grid)
    assert stage.points == len(grid) + near.sum()
    points = stage.inputs[: stage.points].numpy()
    np.testing.assert_array_equal(points[len(grid) :], images[near])
    # each collocation point's image follows it, and the forcing is b(h(x)) at every point
    np.testing.assert_array_equal(stage.inputs[stage.points : 2 * stage.points].numpy(), problem.step(points))
    np.testing.assert_array_equal(stage.forcing.numpy(), problem.injection(problem.output(points)))


def test_image_radius_jacobian_is_exact():
    # more collocation rows through the same kernel: exact to rounding like the plain stage (1e-13)
    _, _, architecture, residual, jacobian = stage_functions("bp1", image_radius=2.0, widths="4,3")
    theta = torch.as_tensor(np.stack([architecture.initial_parameters(s, "normal") for s in range(2)]))
    rows = torch.arange(2)
    r, J = jacobian(theta, rows)
    reference = torch.func.vmap(torch.func.jacfwd(lambda t: residual(t[None], rows[:1])[0]))(theta)
    assert r.shape[1] > 2 * 225 + 6
    assert torch.allclose(J, reference, atol=1e-13, rtol=0)


@pytest.mark.parametrize("value", ["-1", "inf", "nan"])
def test_image_radius_must_be_finite_and_not_negative(value):
    with pytest.raises(ConfigError, match="image_radius"):
        build_solver("pinn-single", {"image_radius": value})


def _normal_equations_under(reference_settings: dict, settings: dict, networks: int):
    """bp1's last greedy stage, the paper's network: ``networks`` normal-initialised networks' (r, J^T r, J^T J)
    from the kernel of ``reference_settings`` and from that of ``settings``; returns (theta, rows, the second
    kernel, the reference's, the second's)."""
    problem = get_problem("bp1")
    reference_solver = build_solver("pinn-greedy", reference_settings)
    architecture = reference_solver.architecture(problem)
    stage = reference_solver.build_stage(problem, problem.box)
    dT0 = torch.as_tensor(reference_solver.target_jacobian(problem))
    theta = torch.as_tensor(np.stack([architecture.initial_parameters(s, "normal") for s in range(networks)]))
    rows = torch.arange(networks)
    reference = reference_solver.loss_kernel(problem, stage, architecture, dT0).residual_and_normal_equations(
        theta, rows
    )
    kernel = build_solver("pinn-greedy", settings).loss_kernel(problem, stage, architecture, dT0)
    return theta, rows, kernel, reference, kernel.residual_and_normal_equations(theta, rows)


def _assert_equal_to_rounding(mine, reference):
    # the residuals come from the same compiled loop; J^T r and J^T J are the same sums in another order: entries
    # agree to 1e-12 of the matrix's largest entry (sums of 456 products of O(1) entries, each rounded to 1e-16)
    assert torch.equal(mine[0], reference[0])
    for value, expected in zip(mine[1:], reference[1:]):
        assert value.shape == expected.shape
        assert torch.allclose(value, expected, rtol=0, atol=1e-12 * float(expected.abs().max()))


@pytest.mark.parametrize("multiple", [1, 12, 16])
def test_padded_normal_equations_are_the_unpadded_ones_to_rounding_and_the_padding_stays_zero(multiple):
    # the padding rows are zero, so J^T J and J^T r are the same sums; only the BLAS kernel's summation order differs
    settings = {"fixed_linear": "true", "train_grid": "lobatto"}
    theta, rows, kernel, plain, padded = _normal_equations_under(
        settings, {**settings, "gram_row_multiple": str(multiple)}, 20
    )
    P = kernel.P
    assert kernel._buffer.shape[1] == -(-(P + 1) // multiple) * multiple
    _assert_equal_to_rounding(padded, plain)
    assert not kernel._buffer[:, P + 1 :].any()  # the padding rows are never written
    gradient = kernel.residual_and_gradient(theta, rows)[1]
    assert torch.allclose(gradient, plain[1], rtol=0, atol=1e-12 * float(plain[1].abs().max()))


@pytest.mark.parametrize("product", ["syrk", "tiled"])
@pytest.mark.parametrize("multiple", [1, 12])
def test_symmetric_normal_equations_are_the_general_products_to_rounding(multiple, product):
    # syrk and the tiled loop compute one triangle of the same sums as bmm, each in its own order, and mirror it
    settings = {"fixed_linear": "true", "train_grid": "lobatto", "gram_row_multiple": str(multiple)}
    theta, rows, kernel, general, symmetric = _normal_equations_under(
        settings, {**settings, "gram_product": product}, 10
    )
    assert kernel.chunk < 10  # syrk's batch crosses chunks (the tiled product runs the batch in one call)
    _assert_equal_to_rounding(symmetric, general)
    assert torch.equal(symmetric[2], symmetric[2].transpose(1, 2))
    one = kernel.residual_and_normal_equations(theta[7:8], rows[7:8])
    for value, alone in zip(symmetric, one):
        assert torch.equal(value[7:8], alone)  # a network's numbers do not depend on its chunk


@pytest.mark.parametrize("rows", [1, 3, 4, 5, 6, 7, 8, 58])
@pytest.mark.parametrize("columns", [0, 1, 37, 456])
def test_the_tiled_product_is_the_matrix_times_its_transpose_to_rounding(rows, columns):
    # every row count modulo 4 (whole tiles, then the last 1-3 rows) and empty or short rows. Each entry is a sum of
    # `columns` products in another order than numpy's, so it is within 2 columns eps sum_c |a_ic a_jc| of it (the
    # standard bound on a reordered dot product, doubled); both triangles are written, mirrored exactly
    from solvers.pinn_kernel import gram_tiled

    a = np.random.default_rng(rows * 1000 + columns).standard_normal((rows, columns))
    out = np.full((rows, rows), np.nan)
    gram_tiled(a, out)
    bound = 2 * max(columns, 1) * np.finfo(np.float64).eps * (np.abs(a) @ np.abs(a).T)
    assert np.all(np.abs(out - a @ a.T) <= bound)
    assert np.array_equal(out, out.T)


def test_gram_product_must_be_a_known_one():
    with pytest.raises(ConfigError, match="gram_product must be one of bmm, syrk, tiled"):
        build_solver("pinn-greedy", {"gram_product": "gemm"})


@pytest.mark.parametrize("value", ["0", "-12", "65", "1.5"])
def test_gram_row_multiple_must_be_a_small_positive_integer(value):
    with pytest.raises(ConfigError, match="gram_row_multiple"):
        build_solver("pinn-greedy", {"gram_row_multiple": value})


@pytest.mark.parametrize(
    "solver, settings, message",
    [
        ("pinn-greedy", {"choose_after": "99"}, "choose_after=99 has no effect with candidates=1"),
        ("pinn-greedy", {"damping_up": "4"}, "damping_up=4.0 has no effect with damping_strategy=nielsen"),
        ("pinn-single", {"damping_down": "3"}, "damping_down=3.0 has no effect with damping_strategy=nielsen"),
        ("pinn-adam", {"damping_initial": "1e-2"}, r"damping_initial has no effect on pinn-adam \(Adam takes no LM"),
        ("pinn-adam", {"gram_product": "syrk"}, r"gram_product has no effect on pinn-adam \(Adam forms no J\^T J\)"),
    ],
)
def test_a_setting_that_cannot_take_effect_is_refused_by_name(solver, settings, message):
    # `--set choose_after=99` with one candidate ran, changed nothing and was stored as another experiment
    with pytest.raises(ConfigError, match=message):
        build_solver(solver, settings)


def test_an_image_setting_that_adds_no_collocation_point_is_refused_before_training():
    # Chebyshev (Gauss) nodes leave out the origin: no image of bp1's grid lies within 1e-6 of it
    solver = build_solver("pinn-greedy", {"image_radius": "1e-6", "train_grid": "chebyshev", "max_iterations": "1"})
    with pytest.raises(ConfigError, match=r"image_radius=1e-06 adds no collocation point on 'bp1'"):
        solver.validate(get_problem("bp1"))
    build_solver("pinn-greedy", {"image_radius": "0.5"}).validate(get_problem("bp1"))  # the fast profile's: adds


def test_the_solvers_listing_describes_every_option_and_leaves_out_the_unused(capsys):
    from suite.cli import main
    from suite.core import config

    for name, cls in solver_registry().items():
        undescribed = [key for key, text in config.describe(cls).items() if not text]
        assert undescribed == [], f"{name}: options without a line in option_help: {undescribed}"
    assert main(["solvers"]) == 0
    out = capsys.readouterr().out
    adam = out.split("pinn-adam:")[1].split("\n\n")[0]
    assert "--set learning_rate " in adam and "--set damping_initial" not in adam and "Adam steps per stage" in adam
    greedy = out.split("pinn-greedy:")[1].split("\n\n")[0]
    assert "--set damping_initial" in greedy and "the first damping lambda" in greedy
