"""Stage ``observer``: the paper's observer runs and the convergence fraction from a grid of initial states."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import torch

from problems import get_problem
from solvers import build_solver
from suite.observer import NewtonOptions, convergence_study, run_observer
from suite.pipeline.profiles import Profile, ProfileResults, SolverSpec

ANALYTIC_CURVE = r"analytic $T^{-1}$ (closed form)"


EXACT_NEWTON_CURVE = r"Newton on the exact $T$"


def evaluate_networks(architecture, theta: np.ndarray, points: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return architecture.forward(torch.as_tensor(theta), torch.as_tensor(points)).numpy()  # (R, M, n)


def power_series_map(profile: Profile, problem: str):
    order = int(profile.solvers.get("power-series", SolverSpec(1, {"order": "6"})).settings.get("order", 6))
    (solution,) = build_solver("power-series", {"order": str(order)}).solve(get_problem(problem), [0])
    return solution.T_hat


def stage_observer(profile: Profile, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    options = NewtonOptions()
    rows, summaries = [], []
    results = ProfileResults(profile)
    for problem_name in profile.problems:
        problem = get_problem(problem_name)
        start = np.array([problem.observer_initial_state])
        analytic = np.array(problem.observer_analytic_start) if problem.observer_analytic_start else None
        maps = {"power-series": [(0, power_series_map(profile, problem_name))]}
        for solver in profile.network_solvers(model_only=True):
            found = results.networks(problem_name, solver, profile.observer.networks)
            if found is not None:
                repeats, theta, architecture = found
                from solvers.network import NetworkMap

                maps[solver] = [(int(r), NetworkMap(architecture, t)) for r, t in zip(repeats, theta)]
        for solver, entries in maps.items():
            repeat, first = entries[0]
            run = run_observer(problem, first, start, profile.observer.steps, analytic_start=analytic, options=options)
            run.records().to_csv(out / f"{problem_name}_{solver}.csv", index=False)

            summaries.append(
                {
                    "problem": problem_name,
                    "solver": solver,
                    "repeat": repeat,
                    "settle_step_newton": int(run.settle_step()[0]),
                    "settle_step_exact_newton": int(run.settle_step(estimate=run.x_exact_newton)[0]),
                    "settle_step_analytic": int(run.settle_step(estimate=run.x_analytic)[0]),
                    "max_newton_iterations": int(run.newton_iterations.max()),
                    "newton_failures": int((~run.newton_converged).sum()),
                    "final_error": float(run.error[-1, 0]),
                }
            )
            for repeat, mapping in entries:
                study = convergence_study(
                    problem, mapping, points_per_axis=profile.observer.grid, horizon=profile.observer.horizon,
                    options=options,
                ).as_dict()  # fmt: skip
                rows.append({"problem": problem_name, "solver": solver, "repeat": repeat, **study})
    pd.DataFrame(rows).to_csv(out / "convergence.csv", index=False)
    pd.DataFrame(summaries).to_csv(out / "paper_runs.csv", index=False)
    print(pd.DataFrame(summaries).to_string(index=False))
