"""Stage ``figures``: PNG and PDF under reports/<profile>/figures/, plot data under reports/<profile>/plots/."""

from __future__ import annotations

from pathlib import Path

import joblib
import numpy as np
import pandas as pd

from problems import get_problem
from solvers.network import NetworkMap
from solvers.pinn import single_threaded
from suite import figures, reporting
from suite.core.grids import evaluation_grid, tensor_grid, training_grid
from suite.observer import STEADY_TAIL, NewtonOptions
from suite.pipeline.observer_stage import ANALYTIC_CURVE, EXACT_NEWTON_CURVE, evaluate_networks
from suite.pipeline.profiles import Profile, ProfileResults, stage_scheduler
from suite.pipeline.tables_stage import accuracy_rows, power_series_norms
from suite.robustness import summarize
from suite.runner import stage_tasks
from suite.tracking import Tracker, TrackingUnavailable


def write_caption(out: Path, stem: str, text: str) -> None:
    """The figure's LaTeX caption beside it (reports/report.tex inputs figures/<stem>.tex after the image)."""
    (out / f"{stem}.tex").write_text(f"\\caption{{{text}}}\n")


def stage_figures(profile: Profile, out: Path, plots: Path, observer_dir: Path) -> None:
    """Per problem one task (its surfaces, error maps, bands, observer figure and power-series orders), and one
    for the observer studies' figures, in parallel over the profile's n_jobs (joblib: loky, or the profile's Dask
    cluster, ``stage_scheduler``)."""
    out.mkdir(parents=True, exist_ok=True)
    plots.mkdir(parents=True, exist_ok=True)
    tasks = [
        joblib.delayed(_one_thread)(_problem_figures, profile, name, out, plots, observer_dir)
        for name in profile.problems
    ]
    tasks.append(joblib.delayed(_one_thread)(_study_figures, profile, observer_dir, out))
    with stage_tasks(stage_scheduler(profile)) as n_jobs:
        done = joblib.Parallel(n_jobs=n_jobs(max(1, min(profile.n_jobs, len(tasks)))))(tasks)
    order_curves = {
        (problem, component): curve
        for problem, curves in (entry for entry in done if entry is not None)
        for component, curve in curves.items()
    }
    figures.orders(order_curves, "Power series: $L_\\infty$ error of $T_j$ against the order (float64)",
                   out / "power_series_orders")  # fmt: skip
    write_caption(
        out,
        "power_series_orders",
        "The power series (the Taylor polynomial of $T$, float64): $L_\\infty$ error of each component $T_j$ on "
        "the test grid against the order.",
    )
    results = ProfileResults(profile)
    rows = accuracy_rows(profile, results)
    if rows["error"].notna().any():
        figures.time_to_accuracy(rows, out / "time_to_accuracy", r"$L_\infty$ error of $\hat T$ (largest component)")
        write_caption(
            out,
            "time_to_accuracy",
            "Accuracy against cost, every solver of the profile: the largest component's $L_\\infty$ error of the "
            "learned $T$ on the test grid against the seconds per repeat (its batch's time per repeat, one thread "
            "per worker); a marker at the medians, bars from the 5th to the 95th percentile on both axes, the "
            f"number of usable repeats in the legend (profile {profile.name}).",
        )
    _attach_figures(results, out)


def _one_thread(function, *args):
    with single_threaded():  # parallelism is across processes
        return function(*args)


def _study_figures(profile: Profile, observer_dir: Path, out: Path) -> None:
    _basin_figure(profile, observer_dir, out)
    _robustness_figures(profile, observer_dir, out)


def _problem_figures(
    profile: Profile, problem_name: str, out: Path, plots: Path, observer_dir: Path
) -> tuple[str, tuple[np.ndarray, np.ndarray]]:
    """One problem's figures; returns its power-series order curve."""
    results = ProfileResults(profile)
    problem = get_problem(problem_name)
    box = problem.box
    axes = [np.linspace(low, high, 81) for low, high in zip(box.lower, box.upper)]
    fine = tensor_grid(axes)
    figures.surfaces(
        axes,
        problem.reference_T(fine),
        f"{problem_name}: closed-form $T$ on ${box.latex()}$",
        out / f"{problem_name}_T_surfaces",
    )
    write_caption(
        out,
        f"{problem_name}_T_surfaces",
        f"{problem_name}: the closed-form $T_1$ and $T_2$ on the domain ${box.latex()}$ (81 $\\times$ 81 points).",
    )
    first_repeats = []
    seeded = profile.network_solvers()
    maps = {
        reporting.solver_title(solver): stored[0][1]
        for solver in profile.model_solvers()
        if solver not in seeded and (stored := results.maps(problem_name, solver, 1))
    }  # the deterministic solvers' stored maps (the power series)
    band_sources = {}
    for solver in seeded:
        found = results.networks(problem_name, solver)
        if found is None:
            continue
        repeats, theta, architecture = found
        maps[f"{reporting.solver_title(solver)} (repeat {repeats[0]})"] = NetworkMap(architecture, theta[0])
        first_repeats.append(f"{reporting.solver_title(solver)} repeat {repeats[0]}")
        band_sources[reporting.solver_title(solver)] = (theta, architecture)
    for grid_name, points in (("test", evaluation_grid(box)), ("train", training_grid(box))):
        reference = problem.reference_T(points)
        errors = {name: mapping(points) - reference for name, mapping in maps.items()}
        figures.error_maps(
            points,
            errors,
            rf"{problem_name}: $|\hat T - T|$ on the {grid_name} grid",
            out / f"{problem_name}_error_maps_{grid_name}",
        )
        grid_text = "20 $\\times$ 20 Chebyshev test grid" if grid_name == "test" else "training grid"
        write_caption(
            out,
            f"{problem_name}_error_maps_{grid_name}",
            f"{problem_name}: $|\\hat T - T|$ on the {grid_text}, for the power series of order 6 and one "
            f"network of each PINN ({', '.join(first_repeats) or 'none stored'}; the first usable stored repeat).",
        )
    # the diagonal from the lower corner to the upper one (x1 = x2 = s on the paper's [a, 0]^2); s is its x1
    diagonal = np.stack([np.linspace(low, high, 60) for low, high in zip(box.lower, box.upper)], axis=-1)
    s = diagonal[:, 0]
    reference = problem.reference_T(diagonal)
    bands, rows = {}, []
    for name, (theta, architecture) in band_sources.items():
        error = np.abs(evaluate_networks(architecture, theta, diagonal) - reference)  # (R, 60, n)
        bands[f"{name}, {len(theta)} repeats"] = np.percentile(error, [5, 50, 95], axis=0)
        p5, median, p95 = np.clip(np.percentile(error, [5, 50, 95], axis=0), figures.FLOOR, None)  # a log axis
        rows += [
            {"component": f"T{j + 1}", "s": s[k], "solver": name, "median": median[k, j], "p5": p5[k, j],
             "p95": p95[k, j]}
            for j in range(problem.n)
            for k in range(len(s))
        ]  # fmt: skip
    if bands:
        figures.error_bands(
            s, bands, f"{problem_name}: error along the diagonal across repeats", out / f"{problem_name}_error_band"
        )
        # the data of `dvc plots show` (dvc.yaml's plots, the band template): a file per component, long format
        frame = pd.DataFrame(rows)
        for component, part in frame.groupby("component", sort=True):
            part.drop(columns="component").to_csv(plots / f"{problem_name}_{component}_band.csv", index=False)
        write_caption(
            out,
            f"{problem_name}_error_band",
            f"{problem_name}: $|\\hat T - T|$ along the diagonal $x_1 = x_2 = s$: median (line) and 5th--95th "
            f"percentile band over the stored repeats of each PINN ({'; '.join(bands)}).",
        )
    curves, estimates = {}, {}
    for solver in profile.solvers:  # those the observer stage ran (it writes one record each)
        path = observer_dir / f"{problem_name}_{solver}.csv"
        if path.exists():
            record = pd.read_csv(path)
            name = f"Newton on {reporting.solver_title(solver)}"
            curves[name] = record["error"].to_numpy()
            estimates[name] = record[[f"x_hat{j + 1}" for j in range(problem.n)]].to_numpy()
            for label, prefix, error in (
                (ANALYTIC_CURVE, "x_analytic", "error_analytic"),
                (EXACT_NEWTON_CURVE, "x_exact_newton", "error_exact_newton"),
            ):
                if error in record and label not in curves:
                    curves[label] = record[error].to_numpy()
                    estimates[label] = record[[f"{prefix}{j + 1}" for j in range(problem.n)]].to_numpy()
    if curves:
        reference = ANALYTIC_CURVE if ANALYTIC_CURVE in estimates else None
        deviations = {
            name: np.max(np.abs(x_hat - estimates[reference]), axis=1)
            for name, x_hat in estimates.items()
            if reference is not None and name != reference
        }
        figures.observer_errors(
            curves,
            f"{problem_name}: observer error from x(0) = {tuple(problem.observer_initial_state)}",
            out / f"{problem_name}_observer",
            deviations=deviations or None,
            reference="closed-form inverse's estimate",
            tolerance=NewtonOptions().abs_tol,
        )
        write_caption(
            out,
            f"{problem_name}_observer",
            f"{problem_name}: the paper's observer run from $x(0) = {tuple(problem.observer_initial_state)}$ "
            "(the networks: the first usable stored repeat). Left: the estimation error with each inverse; "
            "the curves coincide while the observer's own transient, which decays as $A^t$ whatever the map, "
            "dominates. Right: the distance of each estimate from the closed-form inverse's, the error the map "
            "itself adds. Newton stops at its tolerance $10^{-6}$: below that line a curve shows where "
            "Newton happened to stop, not the map's accuracy.",
        )
    orders_range = np.arange(1, 13)
    norms = power_series_norms(problem, orders_range)
    return problem_name, {
        f"$T_{j}$": (orders_range, np.array([norms[order][f"T{j}_Linf"] for order in orders_range]))
        for j in range(1, problem.n + 1)
    }


def _basin_figure(profile: Profile, observer_dir: Path, out: Path) -> None:
    """The exact T's basin maps (the observer stage's basins.csv): per problem and inverse, which initial
    states settle and when."""
    path = observer_dir / "basins.csv"
    if not path.exists():
        return
    frame = pd.read_csv(path)
    if frame.empty:
        return
    panels = {}
    for (problem_name, inverse), group in frame.groupby(["problem", "inverse"], sort=False):
        states = group[["x1_0", "x2_0"]].to_numpy()
        panels[(problem_name, inverse)] = (
            states, group["settle_step"].to_numpy(), group["leaves_domain"].to_numpy(dtype=bool),
        )  # fmt: skip
    figures.basins(
        panels, profile.observer.horizon, "Observer with the exact T: where it settles", out / "observer_basins"
    )
    grid = profile.observer.basin_grid
    write_caption(
        out,
        "observer_basins",
        f"The observer with the exact $T$ from a {grid}x{grid} grid of initial states ($z(0) = 0$, "
        f"{profile.observer.horizon} steps): the step after which the estimate stays within $10^{{-3}}$ of the "
        "state (grey: never), with the paper's Newton and with the restart set; crosses mark states whose true "
        "trajectory leaves the domain by more than a tenth of its width. On bp2 the unsettled band (Newton) is "
        "$x_2(0) \\le -0.6$, where the true $x_1$ crosses the pole $x_1 = -1$ of $T$.",
    )


def _robustness_figures(profile: Profile, observer_dir: Path, out: Path) -> None:
    """Per problem, the robustness study's steady error against the noise level (the observer stage's
    robustness.csv): inside and outside the domain, every estimator."""
    path = observer_dir / "robustness.csv"
    if not path.exists():
        return
    summary = summarize(pd.read_csv(path))
    spec = profile.observer
    for problem_name, frame in summary.groupby("problem", sort=False):
        panels = {
            start: {
                name: tuple(curve[column].to_numpy() for column in ("noise", "median", "p5", "p95"))
                for name, curve in group.groupby("estimator", sort=False)
            }
            for start, group in frame.groupby("start", sort=False)
        }
        stem = f"{problem_name}_observer_noise"
        figures.noise_robustness(panels, f"{problem_name}: estimation error under measurement noise", out / stem)
        write_caption(
            out,
            stem,
            f"{problem_name}: the steady error (the largest error over the last {STEADY_TAIL} of "
            f"{spec.horizon} steps, median over initial states) against the standard deviation of the noise added to "
            f"$y$; median and 5th--95th percentile over {spec.noise_seeds} noise seeds. Left: a {spec.noise_grid}"
            f"$\\times${spec.noise_grid} grid over the domain; right: the points of that grid over the domain "
            f"widened by {spec.outside_margin:g} of its width on each side that lie outside it. The KKL observer "
            "inverts each map with the restart set (at most 20 Newton iterations and 10 halvings per step); the "
            "extended Kalman filter assumes the noise's variance.",
        )


def _attach_figures(results: ProfileResults, out: Path) -> None:
    """Each problem's figures to the MLflow parent run of every experiment on it (a failure only warns)."""
    try:
        tracker = Tracker.connect()
        for problem_name in results.profile.problems:
            pictures = sorted(out.glob(f"{problem_name}_*.png"))
            for solver in results.profile.solvers:
                if results.frame(problem_name, solver) is not None:
                    tracker.log_figures(results.experiment(problem_name, solver), pictures, results.profile.name)
    except TrackingUnavailable as error:
        print(f"warning: figures not attached to MLflow: {error}")
