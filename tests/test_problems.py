"""Problems: registry behaviour, closed forms solve the functional equation, domain refusals."""

import numpy as np
import pytest
import torch

from problems import get_problem, problem_registry
from problems.base import ModelProblem
from suite.core.errors import ConfigError, NonFiniteMapError, UnknownNameError
from suite.core.grids import evaluation_grid, training_grid
from suite.core.registry import Origin, collect


def test_registry_lists_paper_problems_and_black_box_forms(problems):
    assert {"bp1", "bp2", "bp1-bb", "bp2-bb", "tri3"} <= set(problems)
    assert problems["bp1-bb"].kind == "black-box" and problems["bp1"].kind == "model"
    assert any(p.n == 3 and p.has_reference for p in problems.values())


def test_unknown_problem_lists_known_names():
    with pytest.raises(UnknownNameError, match=r"unknown problem 'nope'.*bp1, bp1-bb, bp2"):
        get_problem("nope")


def test_a_name_declared_twice_keeps_the_first_and_refuses_the_second_naming_both():
    first, second = (Origin(f"problems/{name}.py", f"problems.{name}", "") for name in ("a", "b"))
    registry = collect("problem", [("x", 1, first), ("x", 2, second), ("y", 3, second)])
    assert registry["x"] == 1 and registry["y"] == 3  # the second file's other entries stay
    assert registry.broken == {
        "problems/b.py": "problem name 'x' is declared twice: in problems/a.py and in problems/b.py; rename one "
        "(the one in problems/a.py is kept)"
    }


@pytest.mark.parametrize("name", ["bp1", "bp2", "tri3"])
def test_closed_form_T_solves_the_functional_equation(name):
    # Exact identity in exact arithmetic; 1e-12 allows float64 rounding of O(1) values near the corner.
    problem = problem_registry()[name]
    x = torch.as_tensor(training_grid(problem.box, 9))
    lhs = problem.T(problem.phi(x))
    rhs = problem.T(x) @ torch.as_tensor(problem.A).T + problem.b(problem.h(x))
    assert torch.max(torch.abs(lhs - rhs)) < 1e-12
    assert torch.allclose(problem.T(torch.zeros(1, problem.n)), torch.zeros(1, problem.n), atol=0)


@pytest.mark.parametrize("name", ["bp1", "bp2", "tri3"])
def test_closed_form_inverse_inverts_T(name):
    problem = problem_registry()[name]
    x = torch.as_tensor(evaluation_grid(problem.box, 7))
    assert torch.max(torch.abs(problem.T_inverse(problem.T(x)) - x)) < 1e-12


@pytest.mark.parametrize("name", ["bp1", "bp2"])
def test_black_box_simulator_wraps_the_same_map(name):
    model, box = get_problem(name), get_problem(f"{name}-bb")
    x = evaluation_grid(model.box, 6)
    assert np.array_equal(box.step(x), model.step(x))
    assert np.array_equal(box.output(x), model.output(x))
    assert np.array_equal(box.reference_T(x), model.reference_T(x))
    assert box.A is not None and np.array_equal(box.A, model.A)


def test_bp1_refuses_a_point_where_phi_is_not_finite():
    bp1 = get_problem("bp1")
    with pytest.raises(NonFiniteMapError, match=r"Phi is not finite at x = \(-0.6, -0.6\)"):
        bp1.step(np.array([[-0.1, -0.1], [-0.6, -0.6]]))
    bp1.require_finite(training_grid(bp1.box))  # the paper's domain itself is fine


def test_black_box_refuses_non_finite_points_too():
    with pytest.raises(NonFiniteMapError, match="bp1-bb"):
        get_problem("bp1-bb").step(np.array([[-0.7, -0.7]]))


def test_problem_validation_names_the_parameter():
    bp1 = get_problem("bp1")
    with pytest.raises(ConfigError, match="domain_lower must be negative"):
        ModelProblem(name="x", description="", n=2, A=bp1.A, domain_lower=0.5, phi=bp1.phi, h=bp1.h, b=bp1.b)
    with pytest.raises(ConfigError, match="A must be 2x2"):
        ModelProblem(name="x", description="", n=2, A=np.eye(3), domain_lower=-0.1, phi=bp1.phi, h=bp1.h, b=bp1.b)
    with pytest.raises(ConfigError, match="greedy_schedule must end at the domain"):
        ModelProblem(
            name="x",
            description="",
            n=2,
            A=bp1.A,
            domain_lower=-0.4,
            greedy_schedule=(-0.1, -0.3),
            phi=bp1.phi,
            h=bp1.h,
            b=bp1.b,
        )


def test_paper_greedy_schedules():
    bp1, bp2 = get_problem("bp1").greedy_schedule, get_problem("bp2").greedy_schedule
    assert len(bp1) == 4 + 9 + 5 and bp1[:4] == (-0.1, -0.2, -0.3, -0.4) and bp1[-1] == -0.495
    assert bp1[4] == -0.41 and bp1[13] == -0.491
    assert len(bp2) == 8 + 11 and bp2[7] == -0.8 and bp2[8] == -0.81 and bp2[-1] == -0.91
    assert all(a > b for a, b in zip(bp1, bp1[1:])) and all(a > b for a, b in zip(bp2, bp2[1:]))


def test_a_broken_problem_file_is_named_and_the_others_keep_working(tmp_path, monkeypatch, capsys):
    # one problem file whose A has the wrong shape used to break every command, for every problem, with
    # "problem matrix A must be 2x2": now the registry sets it aside with its file, problem and reason
    import problems as package
    from problems import PROBLEM_KIND
    from suite import cli
    from suite.core.registry import PluginSources, build_registry

    (tmp_path / "zz_broken.py").write_text(
        "import numpy as np\nfrom problems.base import ModelProblem\nfrom problems.bp1 import b, h, phi\n"
        "PROBLEMS = (ModelProblem(name='broken', description='A of the wrong shape', n=2, A=np.eye(3), "
        "domain_lower=-0.1, phi=phi, h=h, b=b),)\n"
    )
    monkeypatch.setattr(package, "__path__", [*package.__path__, str(tmp_path)])
    registry = build_registry(PROBLEM_KIND, PluginSources(entry_points=False))
    assert {"bp1", "bp2", "tri3"} <= set(registry) and "broken" not in registry
    ((file, why),) = registry.broken.items()
    assert file.endswith("zz_broken.py")
    assert why == "ConfigError: problem 'broken': matrix A must be 2x2 (n = 2), got shape (3, 3)"
    with pytest.raises(UnknownNameError, match=r"unknown problem 'broken'.*not loaded: .*zz_broken.py"):
        registry["broken"]
    from suite.cli import catalog

    monkeypatch.setattr(catalog, "problem_registry", lambda: registry)
    assert catalog.command_problems(cli.build_parser().parse_args(["problems"])) == 0
    out = capsys.readouterr().out
    assert (
        "bp1 [model]" in out and "zz_broken.py: REFUSED, the file does not load: ConfigError: problem 'broken'" in out
    )


@pytest.mark.parametrize("name", ["bp1", "bp2", "tri3", "duffing"])
def test_maps_on_the_array_namespace_give_numpy_and_torch_the_same_numbers_to_rounding(name):
    problem = get_problem(name)
    points = training_grid(problem.box, 9)
    tensors = torch.as_tensor(points)
    pairs = [("phi", points, tensors)]
    outputs = problem.output(points)
    pairs.append(("b", outputs, torch.as_tensor(outputs)))
    if problem.has_reference:
        pairs.append(("T", points, tensors))
    for label, values, tensor in pairs:
        on_numpy = problem.evaluate(label, values)
        on_torch = getattr(problem, label)(tensor).numpy()
        # numpy's and torch's exp, log, sqrt and sin differ by at most an ulp or two (measured: up to 2.2e-16 on
        # values of order 1); a map chains a dozen such operations on values of order 1, so 1e-14 holds them
        assert on_numpy.shape == on_torch.shape
        np.testing.assert_allclose(on_numpy, on_torch, rtol=0, atol=1e-14, err_msg=label)


def test_maps_written_with_torch_are_refused_with_the_fix_unless_declared():
    def phi(x):
        return torch.stack([0.5 * torch.sin(x[..., 0]), 0.25 * x[..., 1]], dim=-1)

    def b(y):
        return torch.stack([y, y], dim=-1)

    fields = dict(description="", n=2, A=np.diag([0.3, 0.2]), domain_lower=-0.5, phi=phi, h=lambda x: x[..., 0], b=b)
    undeclared = ModelProblem(name="torch-maps", **fields)
    with pytest.raises(ConfigError, match=r"'torch-maps': its phi calls torch functions.*torch_maps=True"):
        undeclared.step(np.zeros((1, 2)))
    declared = ModelProblem(name="torch-maps", torch_maps=True, **fields)
    points = training_grid(declared.box, 5)
    expected = np.stack([0.5 * np.sin(points[:, 0]), 0.25 * points[:, 1]], axis=-1)
    np.testing.assert_allclose(declared.step(points), expected, rtol=0, atol=1e-16)  # sin: an ulp apart at most
    with pytest.raises(ConfigError, match="torch_maps must be True or False"):
        ModelProblem(name="x", torch_maps="yes", **fields)


def test_maps_written_with_numpy_functions_are_refused_with_the_fix_and_the_listing_goes_on(capsys, monkeypatch):
    from suite import cli
    from suite.cli import catalog
    from suite.core.linearization import check_assumptions

    def phi(x):
        return np.stack([0.5 * np.sin(x[..., 0]), 0.25 * x[..., 1]], axis=-1)  # numpy's own sin: no jets

    numpy_maps = ModelProblem(name="numpy-maps", description="", n=2, A=np.diag([0.3, 0.2]), domain_lower=-0.5,
                              phi=phi, h=lambda x: x[..., 0], b=lambda y: np.stack([y, y], axis=-1))  # fmt: skip
    assert np.allclose(numpy_maps.step(np.zeros((1, 2))), 0)  # the numbers themselves come out
    with pytest.raises(ConfigError, match=r"'numpy-maps': its maps do not run on Taylor jets .*array_namespace"):
        check_assumptions(numpy_maps)
    registry = {"numpy-maps": numpy_maps, "bp2": get_problem("bp2")}
    monkeypatch.setattr(catalog, "problem_registry", lambda: type("R", (dict,), {"broken": {}})(registry))
    assert catalog.command_problems(cli.build_parser().parse_args(["problems"])) == 0
    out = capsys.readouterr().out
    assert "REFUSED: problem 'numpy-maps': its maps do not run on Taylor jets" in out and "bp2 [model]" in out
