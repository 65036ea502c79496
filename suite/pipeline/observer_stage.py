"""Stage ``observer``: the paper's observer runs and the convergence fraction from a grid of initial states."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import joblib
import numpy as np
import pandas as pd
import torch

from problems import get_problem
from solvers.pinn import single_threaded
from suite import reporting
from suite.core.errors import ConfigError
from suite.decoder import fit_decoder
from suite.filter_kinds import FILTER_TITLES
from suite.kalman import filter_study
from suite.observer import (
    DECODER_INVERSE,
    PAIRS_DECODER_INVERSE,
    ConvergenceSummary,
    NewtonOptions,
    convergence_study,
    exact_map,
    run_observer,
)
from suite.pipeline.profiles import Profile, ProfileResults, experiment_for, stage_scheduler
from suite.robustness import robustness_study, summarize
from suite.runner import stage_tasks

ROBUSTNESS_NEWTON = {"max_iterations": 20, "max_halvings": 10}
ANALYTIC_CURVE = r"analytic $T^{-1}$ (closed form)"


EXACT_NEWTON_CURVE = r"Newton on the exact $T$"


def evaluate_networks(architecture, theta: np.ndarray, points: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return architecture.forward(torch.as_tensor(theta), torch.as_tensor(points)).numpy()  # (R, M, n)


def stage_observer(profile: Profile, out: Path) -> None:
    """Per problem, three independent tasks run in parallel over the profile's n_jobs (joblib: loky, or the
    profile's Dask cluster, ``stage_scheduler``): the paper's
    runs, the convergence studies and the Newton inverses' comparison; the learned inverses (decoders); and the
    filters and the noise study. Each file's rows are gathered per problem in that order of tasks, so the files
    do not depend on the worker count or on the order the tasks ran in."""
    out.mkdir(parents=True, exist_ok=True)
    kinds = {"maps": _observe_with_maps, "decoders": _observe_decoders, "baselines": _observe_baselines}
    workers = max(1, min(profile.n_jobs, len(kinds) * len(profile.problems)))
    order = [(kind, name) for kind in kinds for name in profile.problems]  # the longer tasks first
    with stage_tasks(stage_scheduler(profile)) as n_jobs:
        parts = joblib.Parallel(n_jobs=n_jobs(workers))(
            joblib.delayed(kinds[kind])(profile, name, out) for kind, name in order
        )
    done = dict(zip(order, parts))
    frames = {
        key: pd.DataFrame([row for name in profile.problems for kind in kinds for row in done[kind, name].get(key, [])])
        for key in OBSERVER_FILES
    }
    for key, frame in frames.items():
        frame.to_csv(out / f"{key}.csv", index=False)
    print(frames["paper_runs"].to_string(index=False))
    print(frames["inverses"].to_string(index=False))
    print(frames["filters"].to_string(index=False))
    if not frames["robustness"].empty:
        print(summarize(frames["robustness"]).to_string(index=False))


OBSERVER_FILES = ("convergence", "paper_runs", "inverses", "basins", "filters", "robustness")


def _maps(profile: Profile, problem_name: str) -> dict[str, list]:
    """[(repeat, T_hat)] per model-form solver, loaded from the stores: a deterministic solver's one map (the
    power series), and the first ``observer.networks`` networks of each seeded one."""
    results = ProfileResults(profile)
    seeded = profile.network_solvers(model_only=True)
    maps = {
        solver: results.maps(problem_name, solver, profile.observer.networks if solver in seeded else 1)
        for solver in profile.model_solvers()
    }
    return {solver: entries for solver, entries in maps.items() if entries}


def _inverses(profile: Profile) -> tuple[NewtonOptions, NewtonOptions]:
    return NewtonOptions(), NewtonOptions(restarts_per_axis=profile.observer.restarts_per_axis)


def _observe_with_maps(profile: Profile, problem_name: str, out: Path) -> dict[str, list]:
    """The paper's observer run of each map (its per-step record written to ``out``), the convergence study of
    every network, and the inverse comparison with the basin maps."""
    with single_threaded():
        problem = get_problem(problem_name)
        options = _inverses(profile)[0]
        start = np.array([problem.observer_initial_state])
        analytic = np.array(problem.observer_analytic_start) if problem.observer_analytic_start else None
        maps = _maps(profile, problem_name)
        known: dict[tuple, ConvergenceSummary] = {}  # the paper's Newton on each solver's first map, reused below
        rows, summaries, reference = [], [], None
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
            for index, (repeat, mapping) in enumerate(entries):
                study = convergence_study(
                    problem, mapping, points_per_axis=profile.observer.grid, horizon=profile.observer.horizon,
                    options=options, exact_reference=reference is None,
                )  # fmt: skip
                if index == 0:
                    known[(problem_name, solver, options)] = study
                row = study.as_dict()
                # the exact T's observer does not depend on the map: computed with the problem's first study
                reference = row["exact_T_converged_fraction"] if reference is None else reference
                row["exact_T_converged_fraction"] = reference
                rows.append({"problem": problem_name, "solver": solver, "repeat": repeat, **row})
        first_maps = {problem_name: {solver: entries[0][1] for solver, entries in maps.items()}}
        comparison, basins = compare_inverses(profile, first_maps, _inverses(profile), known)
    return {
        "convergence": rows,
        "paper_runs": summaries,
        "inverses": comparison.to_dict("records"),
        "basins": basins.to_dict("records"),
    }


def _observe_decoders(profile: Profile, problem_name: str, out: Path) -> dict[str, list]:
    """The learned inverses' rows of the inverse comparison (``decoder_rows``), after the Newton ones."""
    with single_threaded():
        first_maps = {solver: entries[0][1] for solver, entries in _maps(profile, problem_name).items()}
        return {"inverses": decoder_rows(profile, get_problem(problem_name), first_maps)}


def _observe_baselines(profile: Profile, problem_name: str, out: Path) -> dict[str, list]:
    """The Kalman filters from the convergence study's grid, and the noise study of every first map."""
    with single_threaded():
        maps = {solver: entries[0][1] for solver, entries in _maps(profile, problem_name).items()}
        filters = compare_filters(profile, (problem_name,))
        robustness = robustness_of(profile, problem_name, maps, _inverses(profile)[-1])
    return {"filters": filters.to_dict("records"), "robustness": robustness.to_dict("records")}


def with_exact_map(exact, maps: dict) -> dict:
    """The maps an observer study compares: the exact T first (where the problem has one), then ``maps``."""
    return {**({"exact T": exact} if exact is not None else {}), **maps}


def robustness_of(profile: Profile, problem_name: str, maps: dict, inverse: NewtonOptions) -> pd.DataFrame:
    """The robustness study (``suite.robustness``) of one problem: the exact T (where known), the power series
    and each solver's first network, inverted with ``inverse`` capped at ROBUSTNESS_NEWTON (the paper's 50
    iterations and 30 halvings per step cost 25x more where a map has no inverse, as bp2's power series, and
    change nothing where it has one), beside the profile's noise filters."""
    problem = get_problem(problem_name)
    titled = {reporting.solver_title(solver): mapping for solver, mapping in maps.items()}
    named = with_exact_map(exact_map(problem), titled)
    spec = profile.observer
    return robustness_study(
        problem,
        named,
        spec.noise_filters,
        noise_levels=spec.noise_levels,
        noise_seeds=spec.noise_seeds,
        points_per_axis=spec.noise_grid,
        outside_margin=spec.outside_margin,
        horizon=spec.horizon,
        inverse=dataclasses.replace(inverse, **ROBUSTNESS_NEWTON),
    )


def _study_row(problem_name: str, name: str, inverse: str, study: ConvergenceSummary) -> dict:
    summary = study.as_dict()
    return {
        "problem": problem_name,
        "map": name,
        "inverse": inverse,
        "settled_fraction": summary["converged_fraction"],
        "median_settle_step": summary["median_settle_step"],
        "inverse_iterations": summary["inverse_iterations"],
        "leaves_domain": int(study.leaves_domain.sum()),
        "trajectories": summary["trajectories"],
        "median_steady_error": study.median_steady_error,
        "inverse_microseconds": summary["inverse_microseconds"],
    }


def compare_filters(profile: Profile, problems: tuple[str, ...] | None = None) -> pd.DataFrame:
    """The classical baselines (``suite.kalman``) on the convergence study's grid and horizon, initial
    estimate the origin: one row per problem and filter, the columns of ``compare_inverses``."""
    spec = profile.observer
    rows = []
    for problem_name in problems or profile.problems:
        problem = get_problem(problem_name)
        for kind in spec.filters:
            study = filter_study(problem, kind, points_per_axis=spec.grid, horizon=spec.horizon)
            rows.append(_study_row(problem_name, FILTER_TITLES[kind], "none (a filter)", study))
    return pd.DataFrame(rows)


def compare_inverses(
    profile: Profile,
    first_maps: dict[str, dict],
    inverses: tuple[NewtonOptions, ...],
    known: dict[tuple, ConvergenceSummary] | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per problem and Newton inverse: the convergence study of the exact T (where known) and of each solver's first
    map on the profile's grid (settled fraction, median settle step, Newton iterations per step), and the
    exact T's basin map on a finer grid (each initial state's settle step, and whether the true trajectory
    leaves the domain). ``known[(problem, map, inverse)]``: studies already made on the same grid."""
    known = known or {}
    spec, rows, basin_rows = profile.observer, [], []
    for problem_name, maps in first_maps.items():
        problem = get_problem(problem_name)
        exact = exact_map(problem)
        candidates = with_exact_map(exact, maps)
        for inverse in inverses if spec.inverse != "decoder" else ():
            for name, mapping in candidates.items():
                study = known.get((problem_name, name, inverse)) or convergence_study(
                    problem, mapping, points_per_axis=spec.grid, horizon=spec.horizon, options=inverse
                )
                rows.append(_study_row(problem_name, name, inverse.name, study))
            if exact is not None:
                basin = convergence_study(
                    problem, exact, points_per_axis=spec.basin_grid, horizon=spec.horizon, options=inverse
                )
                for state, settle, leaves, finite in zip(
                    basin.initial_states, basin.settle_step, basin.leaves_domain, basin.system_finite
                ):
                    basin_rows.append(
                        {
                            "problem": problem_name,
                            "inverse": inverse.name,
                            **{f"x{i + 1}_0": float(v) for i, v in enumerate(state)},
                            "settle_step": int(settle),
                            "leaves_domain": bool(leaves),
                            "system_finite": bool(finite),
                        }
                    )
    return pd.DataFrame(rows), pd.DataFrame(basin_rows)


def decoder_rows(profile: Profile, problem, maps: dict) -> list[dict]:
    """The inverse comparison's learned-inverse rows of one problem (none where the profile's observer inverts by
    Newton only): a decoder of the exact T (where known) and of each solver's first map, fitted on the domain, and
    a trajectory regression's also on its own pairs."""
    spec, rows = profile.observer, []
    if spec.inverse == "newton":
        return rows
    fits = [(name, mapping, None) for name, mapping in with_exact_map(exact_map(problem), maps).items()]
    fits += [(name, maps[name], pairs) for name in maps if (pairs := _regression_pairs(profile, problem, name))]
    for name, mapping, pairs in fits:
        try:
            rows.append(decoder_row(problem, name, mapping, spec, pairs))
        except ConfigError as error:  # a singular Jacobian at 0, or too few pairs: no row, a line in the log
            print(
                f"{problem.name}, {name}: no {DECODER_INVERSE if pairs is None else PAIRS_DECODER_INVERSE} row: {error}"
            )
    return rows


def _regression_pairs(profile: Profile, problem, solver_name: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(z, x): the pairs a trajectory-regression solver (one with a ``dataset``) trained on; None for others."""
    if solver_name not in profile.solvers:
        return None
    _, solver = experiment_for(profile, problem.name, solver_name).build()  # the solver that made the stored maps
    dataset = getattr(solver, "dataset", None)
    if dataset is None:
        return None
    data = dataset(problem)
    return data.z, data.x


def decoder_row(problem, name: str, mapping, spec, pairs: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """The convergence study of one map with its learned inverse (``suite.decoder``, fitted here on the map's
    values over the domain, or on ``pairs`` (z, x)), and the fit's CPU seconds."""
    started = time.process_time()
    decoder = fit_decoder(mapping, problem.box, pairs=pairs)
    fitted = time.process_time() - started
    study = convergence_study(
        problem, mapping, points_per_axis=spec.grid, horizon=spec.horizon, exact_reference=False, decoder=decoder
    )
    inverse = DECODER_INVERSE if pairs is None else PAIRS_DECODER_INVERSE
    return {**_study_row(problem.name, name, inverse, study), "fit_cpu_seconds": fitted}
