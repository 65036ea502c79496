"""The verdict: every method family at its defaults and tuned with the same CPU budget, on every problem of a
profile that declares ``tune: {budget: SECONDS}`` (params.yaml's ``verdict``), and a table per problem that marks
the winner of each criterion.

Stages (dvc.yaml): ``tune`` (``tune-verdict``) runs ``obsbench tune``'s study (suite/tuning.py) for every
applicable (problem, solver) pair with the profile's budget, on top of the profile's settings, and writes
``results/tuning/<profile>/tuned.json`` (each study's Optuna storage beside it, so an interrupted stage resumes);
``experiment`` then runs the profile's repeats at its settings and at the tuned ones (suite/pipeline/
experiment_stage.py), and ``verdict`` tabulates them. A pair where the solver does not take the problem's form
(nor a registered twin's) is left out and named; the trajectory regression on a problem where its pairs cannot be
exact (``TrajectoryRegression.growth`` above its tolerance) is reported "not applicable" with that figure.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from problems import get_problem
from solvers import solver_registry
from suite import reporting
from suite.core.errors import ConfigError
from suite.core.grids import evaluation_grid
from suite.evaluation import equation_residual, residual_system
from suite.experiment import Experiment
from suite.observer import NewtonOptions, convergence_study
from suite.pipeline.profiles import Profile, applicability, experiment_for, problem_for, store_for
from suite.pipeline.tune_stage import applicable_pairs, tuning_folder
from suite.provenance import code_digest

VARIANTS = ("defaults", "tuned")


def tuned_settings(profile: Profile) -> dict[str, dict]:
    path = tuning_folder(profile.name) / "tuned.json"
    if not path.exists():
        raise ConfigError(f"{path} is missing: run the tuning first (dvc repro tune-verdict)")
    return json.loads(path.read_text())


def tuned_experiment(profile: Profile, problem: str, solver: str, tuned: dict) -> Experiment | None:
    """The experiment of ``solver`` on ``problem`` at the tuned settings (on top of the profile's), or None where
    the tuning found none."""
    record = tuned.get(problem, {}).get(solver)
    if not record or not record.get("settings"):
        return None
    spec = profile.solvers[solver]
    name = problem_for(problem, solver, profile.sources)
    return Experiment.create(
        name, solver, spec.repeats, settings={**spec.settings_for(problem), **record["settings"]},
        code_version=code_digest(name, solver, sources=profile.sources), plugins=profile.sources.paths,
    )  # fmt: skip


def verdict_experiments(profile: Profile) -> list[tuple[str, str, Experiment]]:
    """(problem, solver, experiment) for every applicable pair: at the profile's settings, then tuned."""
    pairs, skipped = applicable_pairs(profile)
    print("\n".join(skipped))
    tuned = tuned_settings(profile)
    experiments = []
    for problem, solver in pairs:
        experiments.append((problem, solver, experiment_for(profile, problem, solver)))
        better = tuned_experiment(profile, problem, solver, tuned)
        if better is not None:
            experiments.append((problem, solver, better))
    return experiments


def _residual_points(n: int) -> int:
    return {1: 20, 2: 20, 3: 10}.get(n, 6)


def verdict_rows(profile: Profile) -> pd.DataFrame:
    """One row per (problem, solver, variant): the T error (largest component's Linf, per repeat), the residual's
    Linf over the test grid and over its points whose image stays in the domain, the first map's observer settle
    fraction, seconds per repeat, and the regression's applicability figure."""
    pairs, _ = applicable_pairs(profile)
    tuned = tuned_settings(profile)
    rows = []
    for problem_name, solver in pairs:
        model = get_problem(problem_name)
        system = residual_system(problem_name)
        points = evaluation_grid(model.box, _residual_points(model.n))
        images = system.step(points)
        inside = model.box.contains(images)
        for variant in VARIANTS:
            experiment = (experiment_for(profile, problem_name, solver) if variant == "defaults"
                          else tuned_experiment(profile, problem_name, solver, tuned))  # fmt: skip
            if experiment is None:  # the tuning found no setting with a finite score within the budget
                record = tuned.get(problem_name, {}).get(solver) or {}
                rows.append({"problem": problem_name, "solver": solver, "variant": variant, "repeats": 0, "usable": 0,
                             "settings": {}, "tuning_score": None, "errors": [], "seconds": [], "residual": [],
                             "residual_inside": [], "settled": math.nan, "growth": math.nan, "applicable": True,
                             "note": f"no trial of {record.get('trials', 0)} finished within the budget"})  # fmt: skip
                continue
            frame = store_for(profile.name, problem_name, solver).load(experiment)
            frame = frame[frame["repeat"] < experiment.repeats]
            built_problem, built_solver = experiment.build()
            usable = reporting.usable(frame)
            row = {"problem": problem_name, "solver": solver, "variant": variant, "repeats": len(frame),
                   "usable": len(usable), "settings": dict(experiment.settings),
                   "tuning_score": (tuned.get(problem_name, {}).get(solver) or {}).get("score")}  # fmt: skip
            errors = usable[[f"T{j + 1}_Linf" for j in range(model.n)]].max(axis=1) if model.has_reference else None
            row["errors"] = [] if errors is None else [float(v) for v in errors]
            row["seconds"] = [float(v) for v in pd.to_numeric(usable["wall_time_s"], errors="coerce")]
            residual_all, residual_inside = [], []
            maps = []
            for parameters in usable["parameters"] if "parameters" in usable else []:
                maps.append(built_solver.load_map(built_problem, parameters))
            for mapping in maps:
                residual = np.abs(equation_residual(system, mapping, points, images))
                residual_all.append(float(np.max(residual)) if np.all(np.isfinite(residual)) else math.inf)
                kept = residual[inside]
                residual_inside.append(float(np.max(kept)) if kept.size and np.all(np.isfinite(kept)) else math.inf)
            row["residual"], row["residual_inside"] = residual_all, residual_inside
            row["settled"] = math.nan
            if maps:
                study = convergence_study(
                    model, maps[0], points_per_axis=profile.observer.grid, horizon=profile.observer.horizon,
                    options=NewtonOptions(restarts_per_axis=profile.observer.restarts_per_axis),
                    exact_reference=False,
                )  # fmt: skip
                row["settled"] = float(study.fraction)
            row["growth"], row["applicable"] = applicability(built_problem, built_solver)
            rows.append(row)
    return pd.DataFrame(rows)


def _median(values) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return float(np.median(finite)) if finite else math.inf


SHORT = {
    "Linf error of T": "T",
    "residual (image in the domain)": "R in",
    "residual (whole grid)": "R all",
    "seconds per repeat": "s",
    "settled (first map)": "settled",
}  # the "best in" column's names


def verdict_table(rows: pd.DataFrame, problem_name: str) -> pd.DataFrame:
    """Per family and variant: the criteria's cells, and a last column naming the criteria whose best median
    (lowest error, residuals and seconds; highest settle fraction; among applicable rows) it holds."""
    model = get_problem(problem_name)
    part = rows[rows["problem"] == problem_name].reset_index(drop=True)
    criteria = {"residual (image in the domain)": ("residual_inside", min),
                "residual (whole grid)": ("residual", min), "seconds per repeat": ("seconds", min)}  # fmt: skip
    if model.has_reference:
        criteria = {"Linf error of T": ("errors", min), **criteria}
    ok = [bool(row["applicable"]) and not isinstance(row.get("note"), str) for _, row in part.iterrows()]
    best = {}
    for title, (column, pick) in criteria.items():
        finite = [m for m, usable in zip(map(_median, part[column]), ok) if usable and np.isfinite(m)]
        best[title] = pick(finite) if finite else None
    settled = [v for v, usable in zip(part["settled"], ok) if usable and np.isfinite(v)]
    best_settled = max(settled) if settled else None
    table = {}
    for (_, row), usable in zip(part.iterrows(), ok):
        stochastic = solver_registry()[row["solver"]].stochastic
        name = f"{reporting.solver_title(row['solver'])}, {row['variant']}"
        entry = {"usable / repeats": f"{row['usable']} / {row['repeats']}"}
        if isinstance(row.get("note"), str):
            entry.update({title: row["note"] for title in criteria} | {"settled (first map)": "-", "best in": ""})
            table[name] = entry
            continue
        won = []
        for title, (column, _) in criteria.items():
            if not row["applicable"] and column != "seconds":
                entry[title] = f"not applicable ({row['growth']:.3g})"
                continue
            entry[title] = reporting.values_cell(row[column], stochastic) if len(row[column]) else "n/a"
            if usable and best[title] is not None and _median(row[column]) == best[title]:
                won.append(SHORT[title])
        fraction = row["settled"]
        entry["settled (first map)"] = "-" if not np.isfinite(fraction) else f"{100 * fraction:.1f}%"
        if usable and best_settled is not None and fraction == best_settled:
            won.append(SHORT["settled (first map)"])
        entry["best in"] = ", ".join(won)
        table[name] = entry
    frame = pd.DataFrame(table).T
    frame.index.name = "family, settings"
    return frame


def stage_verdict(profile: Profile, out: Path) -> None:
    from solvers.pinn import single_threaded

    tables = out / "tables"
    tables.mkdir(parents=True, exist_ok=True)
    with single_threaded():
        rows = verdict_rows(profile)
    rows.drop(columns=["settings"]).to_json(out / "rows.json", orient="records", indent=1)
    markdown = []
    budget = profile.tune_budget
    for problem_name in profile.problems:
        if problem_name not in set(rows["problem"]):
            continue
        model = get_problem(problem_name)
        table = verdict_table(rows, problem_name)
        caption = (
            f"Verdict on {problem_name} ({reporting.problem_phrase(model)}): every method family at the profile's "
            f"settings and tuned by Optuna (seeded TPE over the solver's declared search space, the same {budget:g} "
            f"CPU seconds of trials for every family, {profile.tune_repeats} repeats per trial, scored on a "
            "validation grid disjoint from the test grid). Median (5th, 95th percentile) over the usable repeats"
            + (" of the largest component's Linf error of T on the 20^2 Chebyshev test grid;" if model.has_reference
               else "; there is no closed-form T;")
            + " the residual T_hat(Phi(x)) - A T_hat(x) - b(h(x)) (largest component's Linf) over the test grid's "
            "points whose image Phi(x) stays in the domain, and over the whole grid (Phi from the problem's "
            "simulator where it has one); the observer's settle fraction for the first map (z(0) = 0, Newton with "
            "restarts); seconds per repeat; best in: the columns whose best median the row holds (T, R in, R all, s, "
            "settled; among applicable rows). "
            "Not applicable (x): the trajectory regression where its pairs cannot be exact; x is the least over m of "
            "r times the 2-norm of A^m S F^-m, their linearised error after m steps from z = 0 (S = dT/dx(0), "
            f"F = dPhi/dx(0), r the domain's radius) (profile {profile.name})."
        )  # fmt: skip
        columns = "p{3.6cm}" + "l" * len(table.columns)
        latex = reporting.to_latex(table, caption, f"ours:{problem_name}-verdict", column_format=columns)
        # a float resets the font: its 16 two-line rows fit a landscape page at \footnotesize set inside it
        latex = latex.replace("\\centering\n", "\\centering\n\\footnotesize\n", 1)
        (tables / f"{problem_name}_verdict.tex").write_text(latex)
        markdown.append(reporting.to_markdown(table, caption))
    (tables / "tables.md").write_text("\n\n".join(markdown) + "\n")
