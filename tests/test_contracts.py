"""Contract tests: every registered problem and every registered solver x problem form it accepts.

A new problem file or solver module gets these for free (parametrised over the registries at collection).
"""

from __future__ import annotations

import dataclasses
import math
import typing

import numpy as np
import pytest
import torch

from problems import problem_registry
from problems.base import BlackBoxProblem, ModelProblem
from solvers import build_solver, solver_registry
from solvers.base import Solution, Status
from suite.core import config
from suite.core.errors import ConfigError
from suite.core.grids import evaluation_grid
from suite.core.linearization import check_assumptions
from suite.core.metrics import metric_names
from suite.experiment import Experiment
from suite.runner import RunOptions, run_chunk, run_experiment
from suite.store import PARAMETERS, ResultStore

PROBLEMS = problem_registry()
SOLVERS = solver_registry()
WITH_T = [name for name, p in PROBLEMS.items() if isinstance(p, ModelProblem) and p.T is not None]
WITH_INVERSE = [name for name in WITH_T if PROBLEMS[name].T_inverse is not None]
TWINS = [name for name, p in PROBLEMS.items() if isinstance(p, BlackBoxProblem) and p.model_form]
PAIRS = [(s, p) for s, cls in SOLVERS.items() for p, problem in PROBLEMS.items() if problem.kind in cls.accepts]
# the cheapest settings each kind of solver can run with: a contract test checks behaviour, not accuracy
TINY = {"power-series": {"order": "3"}}
TINY_PINN = {"max_iterations": "2", "train_points": "6", "widths": "3"}


def tiny_settings(solver: str, problem_name: str) -> dict[str, str]:
    settings = dict(TINY.get(solver, TINY_PINN))
    if "schedule" in config.field_names(SOLVERS[solver]):
        settings["schedule"] = "0.5,1"  # the domain's half, then the domain
    return settings


def scale(values: np.ndarray) -> float:
    return 1.0 + float(np.max(np.abs(values)))


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_every_problem_is_admitted_and_finite_on_its_domain(name):
    problem = PROBLEMS[name]
    report = check_assumptions(problem)
    report.require()  # raises with the failed check if not admitted
    assert np.max(np.abs(np.linalg.eigvals(problem.A))) < 1  # A Schur stable: z - T(x) decays as A^t
    grid = evaluation_grid(problem.box, 9)
    problem.require_finite(grid, where="the contract grid")
    assert problem.step(grid).shape == grid.shape
    assert np.allclose(problem.step(np.zeros((1, problem.n))), 0, atol=1e-14)  # the origin is an equilibrium


@pytest.mark.parametrize("name", WITH_T)
def test_every_closed_form_T_solves_the_functional_equation_on_the_domain(name):
    # an identity in exact arithmetic: 1e-12 relative to the size of T allows float64 rounding of each term
    problem = PROBLEMS[name]
    x = torch.as_tensor(evaluation_grid(problem.box, 11))
    lhs = problem.T(problem.phi(x))
    rhs = problem.T(x) @ torch.as_tensor(problem.A).T + problem.b(problem.h(x))
    size = scale(np.concatenate([lhs.numpy().ravel(), rhs.numpy().ravel()]))
    assert float(torch.max(torch.abs(lhs - rhs))) < 1e-12 * size
    assert float(torch.max(torch.abs(problem.T(torch.zeros(1, problem.n))))) == 0.0


@pytest.mark.parametrize("name", WITH_INVERSE)
def test_every_closed_form_inverse_inverts_T_on_the_domain(name):
    # T_inverse(T(x)) = x up to rounding: 1e-12 relative to the domain's size
    problem = PROBLEMS[name]
    x = torch.as_tensor(evaluation_grid(problem.box, 11))
    assert float(torch.max(torch.abs(problem.T_inverse(problem.T(x)) - x))) < 1e-12 * scale(x.numpy())


@pytest.mark.parametrize("name", TWINS)
def test_every_black_box_twin_agrees_with_its_model_form(name):
    box = PROBLEMS[name]
    model = PROBLEMS[box.model_form]
    assert model.kind == "model" and box.n == model.n and box.box == model.box
    assert np.array_equal(box.A, model.A) and box.greedy_boxes == model.greedy_boxes
    x = evaluation_grid(model.box, 7)
    # the same function (tolerance 0), or a model that discretises what the simulator integrates, to its stated
    # integration error
    assert np.max(np.abs(box.step(x) - model.step(x))) <= box.model_form_tolerance
    assert np.array_equal(box.output(x), model.output(x))
    assert np.array_equal(box.injection(box.output(x)), model.injection(model.output(x)))
    assert box.has_reference == model.has_reference
    if model.has_reference:
        assert np.array_equal(box.reference_T(x), model.reference_T(x))


def _typed_keys(solver: str) -> list[tuple[str, type]]:
    cls = SOLVERS[solver]
    hints: dict[str, typing.Any] = {}
    for klass in [cls, *config.option_groups(cls).values()]:
        hints.update(typing.get_type_hints(klass))
    return [(key, hints[key]) for key in config.field_names(cls) if hints[key] in (int, float, bool)]


@pytest.mark.parametrize("solver", list(SOLVERS))
def test_every_solver_refuses_a_bad_value_of_each_typed_option_by_name(solver):
    keys = _typed_keys(solver)
    assert keys  # every solver has typed options
    for key, kind in keys:
        with pytest.raises(ConfigError, match=key):
            build_solver(solver, {key: "not-a-number"})
        if kind is float:
            with pytest.raises(ConfigError, match=key):
                build_solver(solver, {key: "inf"})  # every float option must be finite
        if kind is int:
            with pytest.raises(ConfigError, match=key):
                build_solver(solver, {key: "-1"})  # every integer option counts something
    with pytest.raises(ConfigError, match="unknown option"):
        build_solver(solver, {"no_such_option": "1"})


@pytest.mark.parametrize("solver, problem_name", PAIRS)
def test_every_solver_gives_a_finite_record_that_survives_the_store(solver, problem_name, tmp_path):
    problem = PROBLEMS[problem_name]
    experiment = Experiment.create(problem_name, solver, 2, settings=tiny_settings(solver, problem_name))
    records = run_chunk(experiment, [0, 1], threads=1)
    names = metric_names(problem.n)
    for record in records:
        assert Status(record["status"]).usable, record["message"]  # status is data, one of the declared values
        assert record["parameters"] is None or all(math.isfinite(v) for v in record[PARAMETERS])
        if problem.has_reference:
            assert all(math.isfinite(record[name]) for name in names)
    architecture = experiment.solver_object.network_architecture(problem)  # the networks the store exports
    if architecture is not None:
        assert all(len(r[PARAMETERS]) == architecture.parameter_count for r in records if r[PARAMETERS] is not None)
    report = run_experiment(experiment, ResultStore(tmp_path), RunOptions(n_jobs=1))
    stored = ResultStore(tmp_path).load(experiment)
    assert len(stored) == 2 and report.computed == 2
    for record, (_, row) in zip(records, stored.iterrows()):
        for key in ("status", "seed", "iterations", *names):
            assert row[key] == record[key] or (np.isnan(row[key]) and np.isnan(record[key])), key
        assert (row[PARAMETERS] is None) == (record[PARAMETERS] is None)
        if record[PARAMETERS] is not None:
            assert np.array_equal(np.asarray(row[PARAMETERS]), np.asarray(record[PARAMETERS]))


@pytest.mark.parametrize("solver, problem_name", PAIRS)
def test_every_solver_loads_the_map_it_stored_back_bit_for_bit(solver, problem_name, tmp_path):
    """The pipeline's observer and figures read maps from the stores (Solver.load_map) instead of solving
    again: the loaded map must evaluate exactly as the solved one, and parameters of the wrong length
    (a store of other settings) are refused by name."""
    problem = PROBLEMS[problem_name]
    experiment = Experiment.create(problem_name, solver, 1, settings=tiny_settings(solver, problem_name))
    run_experiment(experiment, ResultStore(tmp_path), RunOptions(n_jobs=1))
    (row,) = ResultStore(tmp_path).load(experiment).to_dict("records")
    (solution,) = experiment.solver_object.solve(problem, [int(row["seed"])])
    loaded = experiment.solver_object.load_map(problem, np.asarray(row[PARAMETERS]))
    grid = evaluation_grid(problem.box, 5)
    assert np.array_equal(loaded(grid), solution.T_hat(grid))
    # the torch evaluation (the observer's Newton steps use it) is the same map; its kernels may sum in another
    # order than numpy's, by CPU (on an AVX2 machine the power series differs by 1-2 ulp of max|T|, on the
    # machine before bit for bit), so it agrees to 16 ulp of the map's scale
    points = torch.as_tensor(grid)
    expected = solution.T_hat(grid)
    scale = float(np.max(np.abs(expected))) if expected.size else 0.0
    np.testing.assert_allclose(loaded.torch(points).numpy(), expected, rtol=0, atol=16 * np.finfo(float).eps * scale)
    with pytest.raises(ConfigError, match="stored .* have 3 values"):
        experiment.solver_object.load_map(problem, np.ones(3))


@pytest.mark.parametrize("solver, problem_name", PAIRS)
def test_every_solver_gives_a_seed_the_same_numbers_in_any_batch(solver, problem_name):
    problem = PROBLEMS[problem_name]
    settings = tiny_settings(solver, problem_name)
    together = build_solver(solver, settings).solve(problem, [11, 12, 13])
    alone = build_solver(solver, settings).solve(problem, [12])
    assert all(isinstance(s, Solution) and isinstance(s.status, Status) for s in together + alone)
    if together[1].parameters is None:
        grid = evaluation_grid(problem.box, 5)
        assert np.array_equal(together[1].T_hat(grid), alone[0].T_hat(grid))
    else:
        assert np.array_equal(together[1].parameters, alone[0].parameters)
    if SOLVERS[solver].stochastic:
        assert not np.array_equal(together[0].parameters, together[1].parameters)  # seeds do differ


@pytest.mark.parametrize("solver", list(SOLVERS))
def test_every_solver_is_a_frozen_dataclass_whose_defaults_build(solver):
    cls = SOLVERS[solver]
    assert dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen
    assert cls.name == solver and cls.accepts
    defaults = build_solver(solver, {})
    assert config.differing_fields(defaults) == {}


def test_every_registered_solver_is_a_final_class_and_their_shared_bases_are_abstract():
    # PinnGreedy and PinnBlackBox once subclassed the concrete single-domain solver and switched on a flag
    import inspect

    from solvers.pinn import PinnSolver

    classes = list(solver_registry().values())
    for cls in classes:
        assert not inspect.isabstract(cls), cls
        assert not any(issubclass(other, cls) for other in classes if other is not cls), f"{cls} is subclassed"
    assert inspect.isabstract(PinnSolver)
    with pytest.raises(TypeError, match="abstract"):
        PinnSolver()
