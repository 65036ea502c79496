"""The DVC pipeline's stages: ``python -m suite.pipeline STAGE`` (see dvc.yaml), driven by params.yaml.

params.yaml names the active ``profile`` and holds every profile: the problems, and per solver the
repeats and settings. Stages:

- ``experiment --problem P --solver S``: run the experiment into ``results/P__S/`` (resumable) and log it
  to MLflow (a tracking failure is a warning: the store keeps the results, ``obsbench sync`` logs later).
- ``observer``: the paper's observer runs and the convergence fraction from a grid of initial states.
- ``tables``: LaTeX tables under reports/tables/, headline numbers in reports/metrics.json.
- ``figures``: PNG and PDF under reports/figures/, plot data under reports/plots/.
- ``report``: compile reports/report.tex with pdflatex.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import yaml

from problems import get_problem
from solvers import build_solver
from suite import figures, reporting
from suite.errors import ConfigError, ObsbenchError, require_integer
from suite.experiment import Experiment
from suite.grids import evaluation_grid, training_grid
from suite.metrics import error_norms
from suite.observer import NewtonOptions, convergence_study, run_observer
from suite.provenance import code_digest
from suite.runner import RunOptions, run_experiment
from suite.store import ResultStore, parameter_matrix
from suite.tracking import Tracker, TrackingUnavailable

ROOT = Path(__file__).resolve().parents[1]
SOLVERS = ("power-series", "pinn-single", "pinn-greedy", "pinn-blackbox")
BLACK_BOX = {"pinn-blackbox": "-bb"}
ANALYTIC_CURVE = r"analytic $T^{-1}$ (closed form)"
EXACT_NEWTON_CURVE = r"Newton on the exact $T$"


@dataclass(frozen=True)
class SolverSpec:
    repeats: int
    settings: dict = field(default_factory=dict)
    per_problem: dict = field(default_factory=dict)  # problem -> settings that override ``settings`` there

    def settings_for(self, problem: str) -> dict:
        return {**self.settings, **self.per_problem.get(problem, {})}


@dataclass(frozen=True)
class ObserverSpec:
    networks: int = 10  # repeats whose networks run the convergence study
    grid: int = 7
    horizon: int = 60
    steps: int = 50


@dataclass(frozen=True)
class Profile:
    name: str
    problems: tuple[str, ...]
    solvers: dict[str, SolverSpec]
    observer: ObserverSpec
    n_jobs: int = 2
    uncertainty_counts: tuple[int, ...] = (100, 200, 300, 400)
    best_of: int | None = None  # also report the PINNs with k restarts per repeat, selected by training loss


def load_profile(path: Path = ROOT / "params.yaml", name: str | None = None) -> Profile:
    params = yaml.safe_load(Path(path).read_text())
    name = name or params.get("profile")
    profiles = params.get("profiles", {})
    if name not in profiles:
        raise ConfigError(f"params.yaml: profile {name!r} is not defined; defined: {', '.join(profiles)}")
    spec = profiles[name]
    unknown = set(spec.get("solvers", {})) - set(SOLVERS)
    if unknown:
        raise ConfigError(f"params.yaml profile {name!r}: unknown solver(s) {', '.join(sorted(unknown))}")
    best_of = spec.get("best_of")
    if best_of is not None:
        require_integer(f"params.yaml profile {name!r}: best_of", best_of, hint=" or absent")
    solvers = {}
    for solver, entry in spec["solvers"].items():
        per_problem = entry.get("per_problem") or {}
        stray = set(per_problem) - set(spec["problems"])
        if stray:
            raise ConfigError(
                f"params.yaml profile {name!r}, {solver}.per_problem: {', '.join(sorted(stray))} is not among the "
                f"profile's problems ({', '.join(spec['problems'])})"
            )
        solvers[solver] = SolverSpec(
            int(entry["repeats"]),
            _text_values(entry.get("settings")),
            {problem: _text_values(values) for problem, values in per_problem.items()},
        )
    return Profile(
        name=name,
        problems=tuple(spec["problems"]),
        solvers=solvers,
        observer=ObserverSpec(**spec.get("observer", {})),
        n_jobs=int(spec.get("n_jobs", 2)),
        uncertainty_counts=tuple(spec.get("uncertainty_counts", (100, 200, 300, 400))),
        best_of=best_of,
    )


def _text_values(settings: dict | None) -> dict[str, str]:
    return {key: str(value) for key, value in (settings or {}).items()}


def experiment_for(profile: Profile, problem: str, solver: str) -> Experiment:
    spec = profile.solvers[solver]
    name = problem + BLACK_BOX.get(solver, "")
    return Experiment.create(
        name, solver, spec.repeats, settings=spec.settings_for(problem), code_version=code_digest(name)
    )


def store_for(problem: str, solver: str) -> ResultStore:
    return ResultStore(ROOT / "results" / f"{problem}__{solver}")


class ProfileResults:
    """One stage's view of the stored results: each (problem, solver) experiment is built, validated and read
    once, however many tables and figures use it."""

    def __init__(self, profile: Profile) -> None:
        self.profile = profile
        self._experiments: dict[tuple[str, str], Experiment] = {}
        self._frames: dict[tuple[str, str], pd.DataFrame | None] = {}

    def experiment(self, problem: str, solver: str) -> Experiment:
        key = (problem, solver)
        if key not in self._experiments:
            self._experiments[key] = experiment_for(self.profile, problem, solver)
        return self._experiments[key]

    def frame(self, problem: str, solver: str) -> pd.DataFrame | None:
        """The profile's first ``repeats`` stored repeats, or None where the profile lacks the solver or none ran."""
        key = (problem, solver)
        if key not in self._frames:
            frame = None
            if solver in self.profile.solvers:
                experiment = self.experiment(problem, solver)
                loaded = store_for(problem, solver).load(experiment)
                if len(loaded):
                    frame = loaded[loaded["repeat"] < experiment.repeats].reset_index(drop=True)
            self._frames[key] = frame
        return self._frames[key]

    def networks(self, problem: str, solver: str, limit: int | None = None):
        """(repeats, theta (R, P), architecture) of the stored usable networks, or None."""
        frame = self.frame(problem, solver)
        if frame is None:
            return None
        repeats, theta = parameter_matrix(reporting.usable(frame))
        if not len(repeats):
            return None
        if limit is not None:
            repeats, theta = repeats[:limit], theta[:limit]
        built_problem, built_solver = self.experiment(problem, solver).build()
        return repeats, theta, built_solver.architecture(built_problem)


def copy_working_tree(target: Path, root: Path = ROOT) -> None:
    """The tracked and untracked-but-not-ignored files, as a fresh clone would have them (plus local edits),
    without the pipeline's outputs: for running the pipeline from scratch elsewhere."""
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=root, capture_output=True,
        check=True,
    ).stdout.decode().split("\0")  # fmt: skip
    for name in filter(None, listed):
        source = root / name
        if source.is_file():
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target / name)
    for generated in ("results", "reports/tables", "reports/figures", "reports/observer", "reports/plots"):
        shutil.rmtree(target / generated, ignore_errors=True)
    for stale in ("dvc.lock", "reports/metrics.json", "reports/report.pdf"):
        (target / stale).unlink(missing_ok=True)


# -- stage: experiment ------------------------------------------------------------------------------
def stage_experiment(profile: Profile, problem: str, solver: str, repeats: int | None = None) -> None:
    """``repeats`` computes only the first N of the profile's repeats (a later full run resumes from them)."""
    experiment = experiment_for(profile, problem, solver)
    if repeats is not None:
        experiment = experiment.with_repeats(min(repeats, experiment.repeats))
    store = store_for(problem, solver)
    path = store.path(experiment)
    if path.exists():
        previous = store.read_file(path)
        if set(previous["fingerprint"].astype(str)) != {experiment.fingerprint}:
            stale = path.with_name(path.name + ".stale")
            path.replace(stale)  # the code or a default changed: recompute, keep the old results beside
            print(
                f"{path} was made by other code or settings; moved to {stale.name}, recomputing. If the change "
                f"alters no number, stop here, move it back and run `obsbench restamp --store {store.root}`, which "
                "checks that on a sample of repeats and keeps the results"
            )
    tracker = parent = None
    try:
        tracker = Tracker.connect()
        parent = tracker.begin(experiment)
    except TrackingUnavailable as error:
        print(f"warning: {error}; results are stored, `obsbench sync --store {store.root}` logs them later")
        tracker = None
    report = run_experiment(experiment, store, RunOptions(n_jobs=profile.n_jobs))
    print(
        f"{experiment.label}: {len(report.frame)} repeats ({report.computed} computed), {report.failures} failed, "
        f"{report.seconds:.1f} s"
    )
    if tracker is not None:
        try:
            timing = tracker.log(experiment, report.frame, parent)
            print(f"  MLflow: {timing['children_logged']} repeat runs logged in {timing['seconds']:.1f} s")
        except TrackingUnavailable as error:
            print(f"warning: {error}; `obsbench sync --store {store.root}` logs them later")


# -- maps from the store ------------------------------------------------------------------------------
def evaluate_networks(architecture, theta: np.ndarray, points: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return architecture.forward(torch.as_tensor(theta), torch.as_tensor(points)).numpy()  # (R, M, n)


def power_series_map(profile: Profile, problem: str):
    order = int(profile.solvers.get("power-series", SolverSpec(1, {"order": "6"})).settings.get("order", 6))
    (solution,) = build_solver("power-series", {"order": str(order)}).solve(get_problem(problem), [0])
    return solution.T_hat


# -- stage: observer --------------------------------------------------------------------------------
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
        for solver in ("pinn-single", "pinn-greedy"):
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


# -- stage: tables ----------------------------------------------------------------------------------
def power_series_orders_table(profile: Profile, orders: tuple[int, ...] = (2, 4, 6, 8, 10, 12)) -> pd.DataFrame:
    rows = []
    for problem_name in profile.problems:
        problem = get_problem(problem_name)
        points = evaluation_grid(problem.domain_lower, problem.n)
        for order in orders:
            (solution,) = build_solver("power-series", {"order": str(order)}).solve(problem, [0])
            norms = error_norms(solution.T_hat(points), problem.reference_T(points))
            rows.append({"problem": problem_name, "order": order,
                         **{key: reporting.format_number(value) for key, value in norms.items()}})  # fmt: skip
    return pd.DataFrame(rows).set_index(["problem", "order"])


def profile_statement(profile: Profile) -> str:
    """One LaTeX paragraph for the report's first page: which profile made it, with every solver's settings."""
    parts = []
    for solver, spec in profile.solvers.items():
        settings = ", ".join(f"{k}={v}" for k, v in spec.settings.items()) or "defaults"
        overrides = "; ".join(
            f"on {problem}: " + ", ".join(f"{k}={v}" for k, v in values.items())
            for problem, values in spec.per_problem.items()
        )
        parts.append(f"{solver}: {spec.repeats} repeats ({settings}{'; ' + overrides if overrides else ''})")
    text = (
        f"Made by the profile {profile.name} of params.yaml (problems {', '.join(profile.problems)}; "
        f"{'; '.join(parts)}" + (f"; best of {profile.best_of} by training loss" if profile.best_of else "") + ")."
    )
    return "\\noindent " + reporting.latex_text(text) + "\n"


def stage_tables(profile: Profile, out: Path, metrics_path: Path, observer_dir: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    paper = reporting.load_paper()["problems"]
    metrics: dict = {"profile": profile.name}
    markdown = [
        f"# obsbench tables (profile {profile.name})",
        "",
        "Generated by `dvc repro` (stage tables). Norms on the 20x20 Chebyshev test grid, un-normalised sums; cells"
        " are median (5th, 95th percentile) over the usable repeats. The LaTeX versions are beside this file.",
        "",
    ]
    (out / "profile.tex").write_text(profile_statement(profile))
    labels = {"bp1": ("tab:1", "tab:2"), "bp2": ("tab:NormsS2_Ex2", "tab:4")}
    # the paper's tables by their number in the paper (its LaTeX labels in the order they appear)
    numbers = {"tab:1": 1, "tab:2": 2, "tab:NormsS2_Ex2": 3, "tab:4": 4}

    def in_the_paper(label: str) -> str:
        return f"in the paper's Table {numbers[label]}" if label in numbers else "(no paper table)"

    results = ProfileResults(profile)
    for problem_name in profile.problems:
        problem = get_problem(problem_name)
        frames = {
            reporting.SOLVER_TITLES[s]: f
            for s in ("power-series", "pinn-single", "pinn-greedy")
            if (f := results.frame(problem_name, s)) is not None
        }
        errors_label, uq_label = labels.get(problem_name, (f"tab:{problem_name}", f"tab:{problem_name}-uq"))
        table = reporting.error_table(frames, problem.n, deterministic=(reporting.SOLVER_TITLES["power-series"],))
        caption = (
            f"{problem_name}: errors of the computed T against the closed form on the 20x20 Chebyshev test grid, "
            f"median (5th, 95th percentile) over repeats (profile {profile.name}; "
            f"{reporting.failures_note(frames)}). As {in_the_paper(errors_label)}."
        )
        (out / f"{problem_name}_errors.tex").write_text(reporting.to_latex(table, caption, f"ours:{errors_label}"))
        markdown.append(reporting.to_markdown(table, caption))
        greedy = results.frame(problem_name, "pinn-greedy")
        if greedy is not None:
            counts = tuple(c for c in profile.uncertainty_counts if c <= len(greedy)) or (len(greedy),)
            uq = reporting.uncertainty_table(greedy, counts, problem.n)
            caption = (
                f"{problem_name}: PINN greedy over the first N repeats of one {len(greedy)}-repeat experiment "
                f"({len(greedy) - len(reporting.usable(greedy))} failed). As {in_the_paper(uq_label)}."
            )
            (out / f"{problem_name}_uncertainty.tex").write_text(reporting.to_latex(uq, caption, f"ours:{uq_label}"))
            markdown.append(reporting.to_markdown(uq, caption))
        metrics[problem_name] = {}
        for solver in ("power-series", "pinn-single", "pinn-greedy"):
            frame = results.frame(problem_name, solver)
            if frame is None:
                continue
            cells = paper.get(problem_name, {}).get(reporting.PAPER_COLUMN[solver], {})
            comparison = reporting.comparison_table(frame, cells, problem.n, deterministic=solver == "power-series")
            caption = (
                f"{problem_name}, {reporting.SOLVER_TITLES[solver]}: the paper's value beside ours and the ratio "
                f"of the medians ({len(frame)} repeats, {len(frame) - len(reporting.usable(frame))} failed)."
            )
            name = f"{problem_name}_{solver}_comparison.tex"
            (out / name).write_text(reporting.to_latex(comparison, caption, f"ours:{problem_name}-{solver}-vs-paper"))
            markdown.append(reporting.to_markdown(comparison, caption))
            entry = _linf_metrics(frame, comparison, problem.n)
            entry["failures"] = int(len(frame) - len(reporting.usable(frame)))
            metrics[problem_name][solver] = entry
        if profile.best_of:
            _best_of_tables(profile, results, problem_name, paper, out, markdown, metrics)
        blackbox = results.frame(problem_name, "pinn-blackbox")
        if blackbox is not None:
            table = reporting.error_table(
                {"PINN black-box (greedy)": blackbox, **({"PINN greedy": greedy} if greedy is not None else {})},
                problem.n,
            )
            blackbox_settings = profile.solvers["pinn-blackbox"].settings_for(problem_name)
            exact = str(blackbox_settings.get("jacobian", "finite-difference")) == "exact"
            jacobians = "exact network Jacobians" if exact else "finite-difference Jacobians"
            caption = (
                f"{problem_name}: black-box PINN (simulator calls, {jacobians}) beside the model-"
                "based greedy PINN; the paper has no black-box table "
                f"({reporting.failures_note({'black-box': blackbox})})."
            )
            (out / f"{problem_name}_blackbox.tex").write_text(
                reporting.to_latex(table, caption, f"ours:{problem_name}-bb")
            )
            markdown.append(reporting.to_markdown(table, caption))
            stats = reporting.statistics(blackbox, "T1_Linf")
            if stats is not None:
                metrics[problem_name]["pinn-blackbox"] = {"T1_Linf_median": stats[0]}
    orders_table = power_series_orders_table(profile)
    caption = (
        "Beyond the paper: power-series errors on the test grid against the order (float64 recursion; the paper "
        "reports order 6 only)."
    )
    (out / "power_series_orders.tex").write_text(reporting.to_latex(orders_table, caption, "ours:power-series-orders"))
    markdown.append(reporting.to_markdown(orders_table, caption))
    convergence_path = observer_dir / "convergence.csv"
    if convergence_path.exists():
        convergence = pd.read_csv(convergence_path)
        grouped = convergence.groupby(["problem", "solver"], sort=False)
        summary = grouped.agg(
            networks=("repeat", "count"),
            median_fraction=("converged_fraction", "median"),
            min_fraction=("converged_fraction", "min"),
            max_fraction=("converged_fraction", "max"),
            exact_T_fraction=("exact_T_converged_fraction", "first"),
            left_out=("system_non_finite", "first"),
            trajectories=("trajectories", "first"),
        )
        shown = summary.copy()
        for column in ("median_fraction", "min_fraction", "max_fraction", "exact_T_fraction"):
            shown[column] = shown[column].map(lambda v: f"{100 * v:.1f}%")
        shown = shown.rename(columns={"median_fraction": "median", "min_fraction": "min", "max_fraction": "max",
                                      "exact_T_fraction": "exact T", "left_out": "left out"})  # fmt: skip
        caption = (
            f"Beyond the paper: the fraction of initial true states on a {profile.observer.grid}x"
            f"{profile.observer.grid} grid over the domain from which the observer (z(0) = 0) settles below 1e-3 "
            f"within {profile.observer.horizon} steps, per learned T (median, min, max over networks), and with "
            "the exact T. Trajectories along which the system itself leaves the domain of Phi are left out."
        )
        (out / "observer_convergence.tex").write_text(reporting.to_latex(shown, caption, "ours:observer-convergence"))
        markdown.append(reporting.to_markdown(shown, caption))
        for (problem_name, solver), row in summary.iterrows():
            metrics.setdefault(problem_name, {}).setdefault(solver, {})["observer_converged_fraction"] = float(
                row["median_fraction"]
            )
    (out / "tables.md").write_text("\n".join(markdown))
    metrics_path.parent.mkdir(parents=True, exist_ok=True)
    metrics_path.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    print(json.dumps(metrics, indent=2, sort_keys=True))


def _linf_metrics(frame: pd.DataFrame, comparison: pd.DataFrame, n: int) -> dict:
    """metrics.json's headline numbers: each component's median Linf and, where the paper has it, the ratio."""
    entry = {}
    for component in [f"T{j + 1}" for j in range(n)]:
        stats = reporting.statistics(frame, f"{component}_Linf")
        if stats is not None:
            entry[f"{component}_Linf_median"] = stats[0]
            ratio = comparison.loc[(component, "Linf"), "_ratio"]
            if np.isfinite(ratio):
                entry[f"{component}_Linf_ratio_to_paper"] = float(ratio)
    return entry


def _best_of_tables(profile, results, problem_name, paper, out, markdown, metrics) -> None:
    """The PINNs with ``best_of`` restarts per repeat, each repeat the lowest training loss of k stored ones."""
    k, n = profile.best_of, get_problem(problem_name).n
    selected = {}
    for solver in ("pinn-single", "pinn-greedy"):
        frame = results.frame(problem_name, solver)
        if frame is not None and len(frame) >= k:
            selected[solver] = reporting.best_of(frame, k)
    if not selected:
        return
    titles = {solver: f"{reporting.SOLVER_TITLES[solver]}, best of {k}" for solver in selected}
    table = reporting.error_table({titles[s]: f for s, f in selected.items()}, n)
    caption = (
        f"Beyond the paper: {problem_name}, each repeat the lowest final training loss of {k} consecutive stored "
        f"repeats (restarts chosen without the test grid); {reporting.failures_note(selected)}."
    )
    (out / f"{problem_name}_best_of.tex").write_text(reporting.to_latex(table, caption, f"ours:{problem_name}-best-of"))
    markdown.append(reporting.to_markdown(table, caption))
    if "pinn-greedy" in selected:
        frame = selected["pinn-greedy"]
        cells = paper.get(problem_name, {}).get(reporting.PAPER_COLUMN["pinn-greedy"], {})
        comparison = reporting.comparison_table(frame, cells, n)
        caption = (
            f"{problem_name}, {titles['pinn-greedy']} (by training loss): the paper's greedy value beside ours and "
            f"the ratio of the medians ({len(frame)} selected repeats)."
        )
        name = f"{problem_name}_pinn-greedy_best_of_comparison.tex"
        (out / name).write_text(reporting.to_latex(comparison, caption, f"ours:{problem_name}-best-of-vs-paper"))
        markdown.append(reporting.to_markdown(comparison, caption))
        entry = {"repeats": len(frame), **_linf_metrics(frame, comparison, n)}
        metrics.setdefault(problem_name, {})[f"pinn-greedy-best-of-{k}"] = entry


# -- stage: figures ---------------------------------------------------------------------------------
def stage_figures(profile: Profile, out: Path, plots: Path, observer_dir: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    plots.mkdir(parents=True, exist_ok=True)
    order_curves = {}
    results = ProfileResults(profile)
    for problem_name in profile.problems:
        problem = get_problem(problem_name)
        a = problem.domain_lower
        axis = np.linspace(a, 0.0, 81)
        fine = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
        figures.surfaces(
            axis,
            problem.reference_T(fine),
            f"{problem_name}: closed-form T on [{a}, 0]^2",
            out / f"{problem_name}_T_surfaces",
        )
        maps = {"power series": power_series_map(profile, problem_name)}
        band_sources = {}
        for solver in ("pinn-single", "pinn-greedy", "pinn-blackbox"):
            found = results.networks(problem_name, solver)
            if found is None:
                continue
            repeats, theta, architecture = found
            from solvers.network import NetworkMap

            maps[f"{reporting.SOLVER_TITLES[solver]} (repeat {repeats[0]})"] = NetworkMap(architecture, theta[0])
            band_sources[reporting.SOLVER_TITLES[solver]] = (theta, architecture)
        for grid_name, points in (("test", evaluation_grid(a, 2)), ("train", training_grid(a, 2))):
            reference = problem.reference_T(points)
            errors = {name: mapping(points) - reference for name, mapping in maps.items()}
            figures.error_maps(
                points,
                errors,
                rf"{problem_name}: $|\hat T - T|$ on the {grid_name} grid",
                out / f"{problem_name}_error_maps_{grid_name}",
            )
        s = np.linspace(a, 0.0, 60)
        diagonal = np.stack([s, s], axis=-1)
        reference = problem.reference_T(diagonal)
        bands, table = {}, {"s": s}
        for name, (theta, architecture) in band_sources.items():
            error = np.abs(evaluate_networks(architecture, theta, diagonal) - reference)  # (R, 60, n)
            bands[f"{name}, {len(theta)} repeats"] = np.percentile(error, [5, 50, 95], axis=0)
            for j in range(problem.n):
                for label, q in (("p5", 5), ("median", 50), ("p95", 95)):
                    table[f"{name} T{j + 1} {label}"] = np.percentile(error[:, :, j], q, axis=0)
        if bands:
            figures.error_bands(
                s, bands, f"{problem_name}: error along the diagonal across repeats", out / f"{problem_name}_error_band"
            )
            pd.DataFrame(table).to_csv(plots / f"{problem_name}_error_band.csv", index=False)
        curves = {}
        for solver in ("power-series", "pinn-greedy", "pinn-single"):
            path = observer_dir / f"{problem_name}_{solver}.csv"
            if path.exists():
                record = pd.read_csv(path)
                curves[f"Newton on {reporting.SOLVER_TITLES[solver]}"] = record["error"].to_numpy()
                if "error_analytic" in record and ANALYTIC_CURVE not in curves:
                    curves[ANALYTIC_CURVE] = record["error_analytic"].to_numpy()
                if "error_exact_newton" in record and EXACT_NEWTON_CURVE not in curves:
                    curves[EXACT_NEWTON_CURVE] = record["error_exact_newton"].to_numpy()
        if curves:
            figures.observer_errors(
                curves,
                f"{problem_name}: observer error from x(0) = {tuple(problem.observer_initial_state)}",
                out / f"{problem_name}_observer",
            )
        points = evaluation_grid(a, 2)
        orders_range = np.arange(1, 13)
        linf = []
        for order in orders_range:
            (solution,) = build_solver("power-series", {"order": str(order)}).solve(problem, [0])
            linf.append(error_norms(solution.T_hat(points), problem.reference_T(points))["T1_Linf"])
        order_curves[f"{problem_name} T1"] = (orders_range, np.array(linf))
    figures.orders(order_curves, "Power series: Linf error of T1 vs order (float64)", out / "power_series_orders")
    _attach_figures(results, out)


def _attach_figures(results: ProfileResults, out: Path) -> None:
    """Each problem's figures to the MLflow parent run of every experiment on it (a failure only warns)."""
    try:
        tracker = Tracker.connect()
        for problem_name in results.profile.problems:
            pictures = sorted(out.glob(f"{problem_name}_*.png"))
            for solver in results.profile.solvers:
                if results.frame(problem_name, solver) is not None:
                    tracker.log_figures(results.experiment(problem_name, solver), pictures)
    except TrackingUnavailable as error:
        print(f"warning: figures not attached to MLflow: {error}")


# -- stage: report ----------------------------------------------------------------------------------
def stage_report(tex: Path) -> None:
    if shutil.which("pdflatex") is None:
        raise ObsbenchError("pdflatex is not installed: apt-get install texlive-latex-base texlive-latex-recommended")
    # a fixed date and ID, so that the same tables and figures give the same PDF bytes
    environment = {**os.environ, "SOURCE_DATE_EPOCH": "0", "FORCE_SOURCE_DATE": "1"}
    for _ in range(2):  # the second pass resolves references
        result = subprocess.run(
            ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", tex.name],
            cwd=tex.parent, capture_output=True, text=True, timeout=300, env=environment,
        )  # fmt: skip
        if result.returncode != 0:
            raise ObsbenchError(f"pdflatex failed on {tex}:\n{result.stdout[-3000:]}")
    print(f"wrote {tex.with_suffix('.pdf')}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m suite.pipeline", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("stage", choices=("experiment", "observer", "tables", "figures", "report"))
    parser.add_argument("--problem")
    parser.add_argument("--solver")
    parser.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    parser.add_argument("--profile", help="override params.yaml's profile")
    parser.add_argument("--repeats", type=int, help="experiment stage: run only the first N of the profile's repeats")
    parser.add_argument("--n-jobs", type=int, help="experiment stage: override the profile's n_jobs")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    try:
        profile = load_profile(args.params, args.profile)
        reports = ROOT / "reports"
        if args.stage == "experiment":
            if not args.problem or not args.solver:
                raise ConfigError("the experiment stage needs --problem and --solver")
            if args.solver not in profile.solvers:
                raise ConfigError(f"profile {profile.name!r} defines no {args.solver!r} experiment")
            if args.n_jobs is not None:
                profile = dataclasses.replace(profile, n_jobs=args.n_jobs)
            stage_experiment(profile, args.problem, args.solver, args.repeats)
        elif args.stage == "observer":
            stage_observer(profile, reports / "observer")
        elif args.stage == "tables":
            stage_tables(profile, reports / "tables", reports / "metrics.json", reports / "observer")
        elif args.stage == "figures":
            stage_figures(profile, reports / "figures", reports / "plots", reports / "observer")
        else:
            stage_report(reports / "report.tex")
    except ObsbenchError as error:
        print(f"obsbench pipeline: error: {error}", file=sys.stderr)
        return 2
    print(f"stage {args.stage} took {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
