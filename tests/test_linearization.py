"""Linearization and the theorem's checks, against the paper's matrices."""

import dataclasses

import numpy as np
import pytest

from problems import get_problem
from suite.core.errors import AssumptionError
from suite.core.linearization import check_assumptions, linearize, sylvester_solution


def test_bp1_linearization_matches_the_paper():
    lin = linearize(get_problem("bp1"))
    assert np.allclose(lin.F, [[0.0, -0.2], [0.5, 0.9]], atol=1e-14)
    assert np.allclose(lin.H, [[0.0, 1.0]]) and np.allclose(lin.B.ravel(), [-0.1, 0.0], atol=1e-14)


@pytest.mark.parametrize(
    "name, expected",
    [("bp1", [[1, 1], [0, 1]]), ("bp2", [[1, 0.9], [2.5, 2.5]]), ("tri3", [[1, 0, 0], [0, 1, 0], [0, 1, 1]])],
)
def test_sylvester_solution_is_the_closed_form_jacobian(name, expected):
    problem = get_problem(name)
    assert np.allclose(sylvester_solution(linearize(problem), problem.A), expected, atol=1e-12)


@pytest.mark.parametrize("name", ["bp1", "bp2"])
def test_black_box_finite_differences_agree_with_autodiff(name):
    # central differences with step eps^(1/3): truncation + rounding ~1e-10 for these maps
    exact, approx = linearize(get_problem(name)), linearize(get_problem(f"{name}-bb"))
    assert approx.method.startswith("central differences")
    for a, b in [(exact.F, approx.F), (exact.H, approx.H), (exact.B, approx.B)]:
        assert np.allclose(a, b, atol=1e-9, rtol=0)


def test_bp1_is_admitted_by_poincare_with_the_degree_4_near_resonance():
    report = check_assumptions(get_problem("bp1"))
    assert report.spectrum_condition == "Poincare" and not report.failures()
    assert np.allclose(sorted(report.eigenvalues_F.real), [0.1298, 0.7702], atol=1e-4)
    assert np.allclose(sorted(report.eigenvalues_A.real), [0.0595, 0.8405], atol=1e-4)  # not 0.0515
    divisor = report.smallest_divisor
    assert divisor.degree == 4 and divisor.value == pytest.approx(1.73e-4, rel=0.01)
    assert any("near resonance" in w for w in report.warnings)


def test_bp2_is_admitted_by_the_siegel_type_condition():
    report = check_assumptions(get_problem("bp2"))
    assert report.spectrum_condition == "Siegel-type" and not report.failures()
    assert np.isclose(np.abs(report.eigenvalues_F).max(), 1.0)
    assert "Siegel-type" in report.text() and "admitted" in report.text()


def test_unobservable_problem_is_refused_with_the_check_named():
    bp1 = get_problem("bp1")
    blind = dataclasses.replace(bp1, name="blind", h=lambda x: 0 * x[..., 0])
    with pytest.raises(AssumptionError, match="observability"):
        check_assumptions(blind).require()


def test_resonant_choice_of_A_is_refused_with_the_numbers():
    bp1 = get_problem("bp1")
    k = np.sort(np.linalg.eigvals(linearize(bp1).F).real)
    resonant = dataclasses.replace(bp1, name="resonant", A=np.diag([k[0] * k[1], 0.5]))
    with pytest.raises(AssumptionError, match=r"non-resonance: \|prod k\^m - lambda_1\| = .* at m = \(1, 1\)"):
        check_assumptions(resonant).require()


def test_a_design_matrix_that_is_not_schur_stable_is_refused_before_any_work():
    # with an eigenvalue 1.5 the solvers ran and the observer diverged (z grows as A^t); the check, which
    # `obsbench solve`, `observe`, `run` and the pipeline make before any work, now names A
    bp1 = get_problem("bp1")
    unstable = dataclasses.replace(bp1, name="unstable", A=np.diag([1.5, 0.5]))
    assert check_assumptions(bp1).schur_stable and not check_assumptions(unstable).schur_stable
    with pytest.raises(AssumptionError, match=r"design matrix A: eigenvalues .* include \|lambda\| >= 1"):
        check_assumptions(unstable).require()


def test_a_domain_where_phi_is_not_finite_is_refused_for_every_solver(monkeypatch):
    # the power series used to run (and be scored on NaN) where the PINNs refused, and `obsbench problems`
    # said "admitted": the assumption report now checks the domain's test and training grids for every solver
    from solvers import solver_registry
    from suite.core.errors import ObsbenchError
    from suite.experiment import Experiment

    bp1 = get_problem("bp1")
    beyond = dataclasses.replace(bp1, name="beyond", domain_lower=-0.6, greedy_schedule=())
    report = check_assumptions(beyond)
    assert report.domain_failure.startswith("problem 'beyond': Phi is not finite at x = (")
    assert "verdict: REFUSED: domain: problem 'beyond': Phi is not finite" in report.text()
    assert check_assumptions(bp1).domain_failure == ""
    monkeypatch.setattr("suite.experiment.get_problem", lambda name, sources=None: beyond)
    solvers = [name for name, cls in solver_registry().items() if "model" in cls.accepts]
    assert "power-series" in solvers
    for solver in solvers:
        with pytest.raises(ObsbenchError, match=r"Phi is not finite at x = \("):
            Experiment.create("beyond", solver, 1)


@pytest.mark.parametrize("n, m", [(2, 2), (2, 3), (3, 6)])
def test_the_sylvester_operator_maps_vec_c_to_vec_of_c_p_minus_a_c(n, m):
    # the power series solves each degree's block with it (C of n rows and m columns): column-major vec
    from suite.core.linearization import sylvester_operator

    rng = np.random.default_rng(n * 10 + m)
    P, A, C = rng.standard_normal((m, m)), rng.standard_normal((n, n)), rng.standard_normal((n, m))
    operator = sylvester_operator(P, A)
    assert operator.shape == (n * m, n * m)
    expected = (C @ P - A @ C).reshape(-1, order="F")
    assert np.allclose(operator @ C.reshape(-1, order="F"), expected, rtol=1e-13, atol=1e-13)
