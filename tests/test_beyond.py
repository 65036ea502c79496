"""Problems past the paper's two: the functional-equation residual, the sampled Duffing oscillator's two forms,
and the beyond profile's committed stores and tables."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
import torch
import yaml
from test_committed_results import assert_same_files  # pytest puts tests/ (no __init__.py) on sys.path

from problems import get_problem
from solvers import build_solver
from suite.core.box import Box
from suite.core.grids import evaluation_grid
from suite.core.registry import active_plugins
from suite.evaluation import equation_residual, residual_norms, residual_system
from suite.pipeline import experiment_for, load_profile, store_for
from suite.pipeline.beyond_stage import stage_beyond
from suite.pipeline.profiles import ROOT
from suite.store import ResultStore

BEYOND = load_profile(name="beyond")


def _torch_map(function):
    return lambda x: function(torch.as_tensor(x, dtype=torch.float64)).numpy()


@pytest.mark.parametrize("name", ["bp1", "bp2", "tri3"])
def test_the_exact_T_leaves_only_rounding_in_the_residual(name):
    # T(Phi(x)) = A T(x) + b(h(x)) is an identity: what is left is float64 rounding of each term, 1e-12 of the
    # size of T (|T| <= ~3 on these domains)
    problem = get_problem(name)
    points = evaluation_grid(problem.box, 9)
    norms = residual_norms(problem, _torch_map(problem.T), points)
    assert max(norms[f"R{j + 1}_Linf"] for j in range(problem.n)) < 1e-12 * 10


def test_the_residual_of_a_perturbed_T_is_the_perturbation_pushed_through_the_equation():
    # T + eps * L with L linear: the residual is eps * (L(Phi(x)) - A L(x)) exactly (to rounding), a
    # closed-form oracle for the residual's bookkeeping (which side Phi, which side A)
    problem = get_problem("bp1")
    points = evaluation_grid(problem.box, 7)
    L = np.array([[0.3, -0.2], [0.1, 0.4]])
    eps = 1e-3
    exact = _torch_map(problem.T)
    residual = equation_residual(problem, lambda x: exact(x) + eps * np.asarray(x) @ L.T, points)
    expected = eps * (problem.step(points) @ L.T - points @ L.T @ problem.A.T)
    np.testing.assert_allclose(residual, expected, rtol=0, atol=1e-14)
    images = problem.step(points)  # the caller's images give the same numbers
    assert np.array_equal(residual, equation_residual(problem, lambda x: exact(x) + eps * np.asarray(x) @ L.T,
                                                      points, images))  # fmt: skip


def test_the_sampled_duffing_model_integrates_what_its_simulator_integrates():
    # the torch model (10 RK4 substeps of 0.01) against scipy's DOP853 at rtol 1e-12: RK4's global error over
    # one period is ~(0.01)^4 * 0.1 * |x^(5)| ~ 1e-10 here; the declared tolerance is 1e-8
    model, box = get_problem("duffing"), get_problem("duffing-bb")
    x = evaluation_grid(model.box, 15)
    gap = np.max(np.abs(model.step(x) - box.step(x)))
    assert gap < box.model_form_tolerance == 1e-8 and gap > 0  # two integrators, not one function twice
    assert residual_system("duffing") is box and residual_system("tri3").name == "tri3-bb"


def test_the_power_series_of_the_sampled_system_converges_near_the_origin():
    # no closed-form T, but the Taylor polynomial of order N leaves a residual of degree N + 1 near 0: on a box of
    # half-width 0.05, raising the order from 2 to 6 must shrink it by orders of magnitude
    problem, box = get_problem("duffing"), get_problem("duffing-bb")
    points = evaluation_grid(Box((-0.05, -0.05), (0.0, 0.0)), 9)
    linf = {}
    for order in (2, 4, 6):
        (solution,) = build_solver("power-series", {"order": str(order)}).solve(problem, [0])
        norms = residual_norms(box, solution.T_hat, points)
        linf[order] = max(norms["R1_Linf"], norms["R2_Linf"])
    assert linf[6] < 1e-3 * linf[2] and linf[4] < linf[2]


STUDIES = yaml.safe_load((ROOT / "params.yaml").read_text())["studies"]


def test_every_study_runs_in_the_study_stages_with_its_plugins_as_a_dependency():
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    experiments, tables = stages["study-experiments"], stages["study"]
    assert experiments["foreach"] == tables["foreach"] == "${studies}"
    assert experiments["do"]["cmd"] == "bash scripts/pipeline-stage experiment --profile ${key}"
    assert tables["do"]["cmd"] == "bash scripts/pipeline-stage beyond --profile ${key}"
    assert "${item}" in experiments["do"]["deps"] and "${item}" in tables["do"]["deps"]
    assert [list(out) for out in experiments["do"]["outs"]] == [["results/${key}"]]
    assert STUDIES["beyond"] == "problems" and BEYOND.plugins == ()  # built-in problems: no plug-ins
    assert STUDIES["examples"] == "examples" and load_profile(name="examples").plugins == (str(ROOT / "examples"),)


@pytest.mark.parametrize("name", list(STUDIES))
def test_every_studys_committed_stores_are_complete_current_and_tracked(name):
    study = load_profile(name=name)
    with active_plugins(study.plugins):
        listed = subprocess.run(["git", "ls-files", str(study.results)], cwd=ROOT, capture_output=True, text=True)
        tracked = set(listed.stdout.split()) if listed.returncode == 0 else None
        for problem in study.problems:
            for solver in study.solvers:
                experiment = experiment_for(study, problem, solver)
                path = store_for(study.name, problem, solver).path(experiment)
                assert path.exists(), f"{path}: missing; `dvc repro study-experiments@{name}` makes it"
                frame = ResultStore.read_file(path)
                assert set(frame["fingerprint"]) == {experiment.fingerprint}, path
                assert sorted(frame["repeat"].astype(int)) == list(range(experiment.repeats)), path
                if tracked is not None:
                    assert str(path.relative_to(ROOT)) in tracked, f"{path} is not committed (git add it)"


def test_the_committed_beyond_tables_are_what_the_code_makes(tmp_path):
    stage_beyond(BEYOND, tmp_path)
    assert_same_files(tmp_path / "tables", BEYOND.reports / "tables", "dvc repro beyond")


def test_obsbench_solve_scores_a_problem_without_closed_form_by_its_residual(capsys):
    from suite.cli import main

    assert main(["solve", "--problem", "duffing", "--solver", "power-series", "--order", "4"]) == 0
    out = capsys.readouterr().out
    rows = {tuple(line.split()[:2]): line.split()[2] for line in out.splitlines() if line[:1] in "TR" and "  " in line}
    assert rows[("T1", "Linf")] == "n/a" and "Phi from duffing-bb (black-box)" in out
    assert 0 < float(rows[("R1", "Linf")]) < 1e-2 and 0 < float(rows[("R2", "Linf")]) < 1e-2


def test_a_map_whose_decoder_is_refused_leaves_a_dash_not_a_stopped_stage(monkeypatch, capsys):
    # fit_decoder refuses a map whose Jacobian at 0 is singular (ConfigError); the beyond stage records NaN,
    # prints why, and the table shows "-" for that inverse while Newton's columns keep their numbers
    import pandas as pd

    from suite.core.errors import ConfigError
    from suite.pipeline import beyond_stage

    def refuse(mapping, box):
        raise ConfigError("the map's Jacobian at 0 is singular")

    monkeypatch.setattr(beyond_stage, "fit_decoder", refuse)
    problem = get_problem("bp1")
    settling = beyond_stage._decoder_settling(BEYOND, problem, _torch_map(problem.T), "bp1/exact")
    assert np.isnan(settling["settled_fraction_decoder"]) and np.isnan(settling["median_settle_step_decoder"])
    assert "bp1/exact: no decoder row (the map's Jacobian at 0 is singular)" in capsys.readouterr().out
    row = {"problem": "bp1", "solver": "power-series", "repeat": 0, "repeats": 1, "usable": 1, "R1_Linf": 1e-3,
           "R2_Linf": 2e-3, "T1_Linf": 0.1, "T2_Linf": 0.2, "seconds": 0.5, "settled_fraction": 0.5,
           "median_settle_step": 7.0, **settling}  # fmt: skip
    table = beyond_stage.beyond_table(pd.DataFrame([row]), "bp1")
    entry = table.iloc[0]
    assert entry["settled, decoder (first map)"] == "-" and entry["median settle step, decoder"] == "-"
    assert entry["settled, Newton (first map)"] == "50.0%" and entry["median settle step, Newton"] == "7"
