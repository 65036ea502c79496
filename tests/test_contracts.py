"""Contract tests: every registered problem and every registered solver x problem form it accepts.

The checks are suite.contracts' (the ones `obsbench check` runs on a user's plug-ins), one test per check and
subject, so that a new problem file or solver module gets them for free (parametrised over the registries at
collection); each failure says what failed and where.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import pytest

from problems import problem_registry
from solvers import solver_registry
from suite import contracts

PROBLEMS = problem_registry()
SOLVERS = solver_registry()
PROBLEM_CHECKS = [(name, check) for name, problem in PROBLEMS.items() for check, _ in contracts.problem_checks(problem)]
SOLVER_CHECKS = [(name, check) for name, cls in SOLVERS.items() for check, _ in contracts.solver_checks(cls, [])]
PAIRS = [(solver, problem) for solver, cls in SOLVERS.items() for problem in contracts.smoke_problems(cls)]


def run(checks, name: str) -> None:
    try:
        print(dict(checks)[name]())
    except contracts.ContractViolation as violation:
        pytest.fail(f"{name}: {violation}")


@pytest.mark.parametrize("problem, check", PROBLEM_CHECKS)
def test_every_problem_meets_its_contract(problem, check):
    run(contracts.problem_checks(PROBLEMS[problem]), check)


def test_the_checks_that_apply_to_some_problems_apply_where_they_should():
    checked = set(PROBLEM_CHECKS)
    assert ("bp1", "the closed-form T solves the equation") in checked and ("bp1", "T_inverse inverts T") in checked
    assert ("duffing-bb", "the simulator agrees with its model form") in checked
    assert ("duffing", "the closed-form T solves the equation") not in checked
    assert all(("bp1", check) in checked for check in ("A is Schur stable", "Phi, h, b finite on the domain"))


@pytest.mark.parametrize("solver, check", SOLVER_CHECKS)
def test_every_solver_meets_its_contract(solver, check):
    run(contracts.solver_checks(SOLVERS[solver], []), check)


@pytest.mark.parametrize("solver, problem", PAIRS)
def test_every_solver_runs_on_every_problem_it_accepts(solver, problem):
    # finite, usable records that survive the store, the stored map loaded back bit for bit (and its torch
    # evaluation within 16 ulp), the same numbers for a seed in any batch, different maps for different seeds
    run([(problem, lambda: contracts.check_smoke_solve(solver, problem))], problem)


def test_the_checks_can_fail_and_say_where():
    # a Schur-unstable A, a Phi that is not finite on the box, a closed form that does not solve the equation
    bp1 = PROBLEMS["bp1"]
    unstable = dataclasses.replace(bp1, name="unstable", A=bp1.A * 2)
    with pytest.raises(contracts.ContractViolation, match=r"spectral radius is 1.681 >= 1"):
        contracts.check_schur_stable(unstable)
    wide = dataclasses.replace(bp1, name="wide", domain_lower=-0.6, greedy_schedule=())
    with pytest.raises(contracts.ContractViolation, match=r"Phi is not finite at x = \("):
        contracts.check_finite_on_the_domain(wide)
    wrong = dataclasses.replace(bp1, name="wrong", T=lambda x: 2 * bp1.T(x))
    with pytest.raises(contracts.ContractViolation, match=r"T\(Phi\(x\)\) - A T\(x\) - b\(h\(x\)\) reaches"):
        contracts.check_reference_solves_the_equation(wrong)
    check = partial(contracts.check_schur_stable, unstable)
    result = contracts.run_check("problem unstable", "A is Schur stable", check)
    assert not result.passed and result.line().startswith("FAIL  problem unstable: A is Schur stable: A's spectral")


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
