"""Stage ``beyond``: problems past the paper's two (``profiles.beyond`` in params.yaml): a three-state problem
with a closed-form T (tri3) and a sampled continuous-time system known by its simulator (duffing), scored by
the functional equation's residual from simulator calls, by the error against T where T is known, and by the
observer's settle fraction from a grid of initial states."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from problems import get_problem
from solvers import solver_registry
from solvers.pinn import single_threaded
from suite import figures, reporting
from suite.core.errors import ConfigError
from suite.core.grids import evaluation_grid
from suite.decoder import fit_decoder
from suite.evaluation import equation_residual, residual_norms, residual_system
from suite.observer import NewtonOptions, convergence_study
from suite.pipeline.figures_stage import write_caption
from suite.pipeline.profiles import Profile, ProfileResults, applicability


def residual_points(n: int) -> int:
    """Test points per axis for the residual: the paper's 20 in 2-D, 10 (1000 points) in 3-D, 6 beyond."""
    return {1: 20, 2: 20, 3: 10}.get(n, 6)


def beyond_rows(profile: Profile) -> pd.DataFrame:
    """One row per (problem, solver, stored usable repeat): its residual norms, and for the first repeat of each
    solver the observer's settle fraction."""
    results = ProfileResults(profile)
    rows = []
    for problem_name in profile.problems:
        model = get_problem(problem_name)
        system = residual_system(problem_name)
        points = evaluation_grid(model.box, residual_points(model.n))
        images = system.step(points)  # the simulator's calls, once per problem
        for solver in profile.solvers:
            frame = results.frame(problem_name, solver)
            if frame is None:
                continue
            metrics = frame.set_index("repeat")
            built_problem, built_solver = results.experiment(problem_name, solver).build()
            figure, applicable = applicability(built_problem, built_solver)
            for index, (repeat, mapping) in enumerate(results.maps(problem_name, solver)):
                row = {"problem": problem_name, "solver": solver, "repeat": repeat, "repeats": len(frame),
                       "usable": len(reporting.usable(frame)), "growth": figure, "applicable": applicable}  # fmt: skip
                row.update(residual_norms(system, mapping, points, images))
                for name in (f"T{j + 1}_Linf" for j in range(model.n)):
                    row[name] = float(metrics.loc[repeat, name])
                row["seconds"] = float(metrics.loc[repeat, "wall_time_s"])
                if index == 0:
                    study = convergence_study(
                        model, mapping, points_per_axis=profile.observer.grid, horizon=profile.observer.horizon,
                        options=NewtonOptions(restarts_per_axis=profile.observer.restarts_per_axis),
                        exact_reference=False,
                    )  # fmt: skip
                    row["settled_fraction"] = study.fraction
                    row["median_settle_step"] = study.median_settle_step
                    row.update(_decoder_settling(profile, model, mapping, f"{problem_name}/{solver}"))
                rows.append(row)
    return pd.DataFrame(rows)


def _decoder_settling(profile: Profile, model, mapping, name: str) -> dict[str, float]:
    """The observer's settle fraction and median settle step with a decoder fitted to ``mapping``'s inverse; NaN
    (a "-" in the table, a printed line) where the decoder is refused (a singular Jacobian at 0)."""
    try:
        decoder = fit_decoder(mapping, model.box)
    except ConfigError as error:
        print(f"beyond: {name}: no decoder row ({error})")
        return {"settled_fraction_decoder": np.nan, "median_settle_step_decoder": np.nan}
    decoded = convergence_study(
        model, mapping, points_per_axis=profile.observer.grid, horizon=profile.observer.horizon,
        exact_reference=False, decoder=decoder,
    )  # fmt: skip
    return {"settled_fraction_decoder": decoded.fraction, "median_settle_step_decoder": decoded.median_settle_step}


def beyond_table(rows: pd.DataFrame, problem_name: str) -> pd.DataFrame:
    """Per solver: the residual's largest component Linf and (where T is known) Linf(T1), median (5th, 95th
    percentile) over the usable repeats; the first map's observer settle fraction."""
    model = get_problem(problem_name)
    part = rows[rows["problem"] == problem_name]
    table = {}
    for solver, group in part.groupby("solver", sort=False):
        stochastic = solver_registry()[solver].stochastic
        title = reporting.solver_title(solver)
        residual = group[[c for c in group.columns if c.startswith("R") and c.endswith("_Linf")]].max(axis=1)
        entry = {"usable / repeats": f"{int(group['usable'].iloc[0])} / {int(group['repeats'].iloc[0])}"}
        entry["residual Linf (largest component)"] = reporting.values_cell(residual.to_numpy(), stochastic)
        if model.has_reference:
            error = group[[f"T{j + 1}_Linf" for j in range(model.n)]].max(axis=1)
            entry["Linf error of T (largest component)"] = reporting.values_cell(error.to_numpy(), stochastic)
        if "applicable" in group and not bool(group["applicable"].iloc[0]):
            note = f"not applicable (min r||A^m S F^-m|| = {float(group['growth'].iloc[0]):.3g}); measured "
            for column in [c for c in entry if c.startswith(("residual", "Linf error"))]:
                entry[column] = note + entry[column]
        first = group.iloc[0]
        entry["seconds per repeat"] = reporting.values_cell(group["seconds"].to_numpy(float), stochastic)
        for inverse, suffix in (("Newton", ""), ("decoder", "_decoder")):
            step = first[f"median_settle_step{suffix}"]
            fraction = first[f"settled_fraction{suffix}"]
            entry[f"settled, {inverse} (first map)"] = "-" if not np.isfinite(fraction) else f"{100 * fraction:.1f}%"
            entry[f"median settle step, {inverse}"] = "-" if not np.isfinite(step) else f"{step:.0f}"
        table[title] = entry
    frame = pd.DataFrame(table).T
    frame.index.name = "solver"
    return frame


def _residual_maps(profile: Profile, problem_name: str, out: Path) -> None:
    """For a 2-d problem: |residual| of each solver's first stored map on the 20 x 20 Chebyshev grid over its
    domain box (Phi from its simulator), one row per solver, one column per component."""
    model = get_problem(problem_name)
    if model.n != 2:
        return
    system = residual_system(problem_name)
    results = ProfileResults(profile)
    points = evaluation_grid(model.box)
    images = system.step(points)
    residuals, first = {}, []
    for solver in profile.solvers:
        stored = results.maps(problem_name, solver, 1)
        if stored:
            (repeat, mapping), title = stored[0], reporting.solver_title(solver)
            residuals[title] = equation_residual(system, mapping, points, images)
            first.append(f"{title} repeat {repeat}")
    if not residuals:
        return
    name = f"{problem_name}_residual_maps"
    figures.error_maps(
        points, residuals, f"{problem_name}: the residual on ${model.box.latex()}$", out / name, quantity="|R_{j}|"
    )
    write_caption(
        out,
        name,
        f"{problem_name}: $|R| = |\\hat T(\\Phi(x)) - A \\hat T(x) - b(h(x))|$ per component on the 20 $\\times$ 20 "
        f"Chebyshev grid over the domain ${model.box.latex()}$, $\\Phi$ from {system.name}, for the first usable "
        f"stored map of each solver ({', '.join(first)}; profile {profile.name}).",
    )


def stage_beyond(profile: Profile, out: Path) -> None:
    tables, figure_folder = out / "tables", out / "figures"
    tables.mkdir(parents=True, exist_ok=True)
    figure_folder.mkdir(parents=True, exist_ok=True)
    with single_threaded():
        rows = beyond_rows(profile)
    rows.to_csv(out / "rows.csv", index=False)
    markdown = []
    for problem_name in profile.problems:
        model = get_problem(problem_name)
        system = residual_system(problem_name)
        table = beyond_table(rows, problem_name)
        against = f"the simulator {system.name!r} ({system.description})" if system is not model else "its own Phi"
        caption = (
            f"Beyond the paper: {problem_name} ({reporting.problem_phrase(model)}). The residual "
            f"T_hat(Phi(x)) - A T_hat(x) - b(h(x)) on the {residual_points(model.n)}^{model.n} Chebyshev test grid, "
            f"Phi from {against}; median (5th, 95th percentile) over the usable repeats"
            + ("; the error against the closed-form T" if model.has_reference else "; there is no closed-form T")
            + f"; seconds per repeat (its batch's time per repeat, one thread). Observer: from a "
            f"{profile.observer.grid}^{model.n} grid of initial states, z(0) = 0, {profile.observer.horizon} steps, "
            "settled below 1e-3, x_hat by Newton with restarts, or by a decoder network fitted to the map's inverse "
            f"over the domain (profile {profile.name})."
        )
        latex = reporting.to_latex(table, caption, f"ours:{problem_name}-beyond", fit_width=True)
        (tables / f"{problem_name}_beyond.tex").write_text(latex)
        markdown.append(reporting.to_markdown(table, caption))
    (tables / "tables.md").write_text("\n\n".join(markdown) + "\n")
    residual_columns = [c for c in rows.columns if c.startswith("R") and c.endswith("_Linf")]
    plotted = rows.assign(
        residual=rows[residual_columns].max(axis=1), solver=rows["solver"].map(reporting.solver_title)
    )
    figures.residual_strips(plotted, figure_folder / "beyond_residuals")
    figures.time_to_accuracy(
        plotted.assign(error=plotted["residual"]), figure_folder / "beyond_time_to_accuracy",
        r"functional-equation residual, $L_\infty$",
    )  # fmt: skip
    write_caption(
        figure_folder,
        "beyond_time_to_accuracy",
        "Beyond the paper: accuracy against cost, every solver: the functional equation's residual $L_\\infty$ "
        "(largest component, on the test grid, $\\Phi$ from each problem's simulator) against the seconds per "
        "repeat; a marker at the medians, bars from the 5th to the 95th percentile on both axes "
        f"(profile {profile.name}).",
    )
    for problem_name in profile.problems:
        _residual_maps(profile, problem_name, figure_folder)
    write_caption(
        figure_folder,
        "beyond_residuals",
        "Beyond the paper: the functional equation's residual $L_\\infty$ (largest component, on the test grid, "
        f"$\\Phi$ from each problem's simulator) of every stored map; a dot per repeat, the bar the median "
        f"(profile {profile.name}).",
    )
    print(rows.groupby(["problem", "solver"])[residual_columns].median().to_string())
