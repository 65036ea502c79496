"""Accuracy study: the paper's protocol (train 15x15, test Chebyshev 20x20) over many seeds, and variants.

Run on purpose: ``python benchmarks/pinn_accuracy.py [--only NAME ...]``. Every finished batch of
seeds is appended to reports/pinn_accuracy/records.csv, so an interrupted study resumes where it
stopped; reports/pinn_accuracy.md is rewritten from the records after each batch: the protocol runs
cell by cell beside paper_tables.json, then every variant's medians.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from problems import get_problem
from solvers import build_solver
from solvers.base import LEGACY_STATUSES
from solvers.network import NetworkMap
from suite.core.grids import equispaced_grid
from suite.core.metrics import NORMS, Summary
from suite.core.seeds import repeat_seeds
from suite.evaluation import score
from suite.observer import convergence_study
from suite.reporting import best_of, statistics, to_latex
from suite.reporting import usable as usable_repeats

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "reference" / "paper_tables.json"  # a copy of ../shared/reference/paper_tables.json
DENSE_POINTS = 300  # the dense check: an equispaced 300x300 grid, corners included; neither training nor test grid
OBSERVER_NETWORKS = 10  # as the pipeline's paper profile: 10 networks, a 7x7 grid of initial states, 60 steps
RESTARTS = 4  # the restarts section's k, as the pipeline's paper profile `best_of`
PAPER_COLUMNS = {"pinn-single": "pinn_single", "pinn-greedy": "pinn_greedy", "pinn-blackbox": "pinn_greedy"}


@dataclass(frozen=True)
class Study:
    name: str
    problem: str
    solver: str
    seeds: int
    settings: dict = field(default_factory=dict)
    protocol: bool = False  # one of the runs set beside the paper's table
    note: str = ""
    observer_networks: int = 0  # the first k imported networks also run the observer convergence study


BEYOND = {"fixed_linear": "true", "train_grid": "lobatto"}
STUDIES = [
    # the paper's protocol, >= 100 seeds; iteration budgets per stage are ours (the paper's 50000 would take
    # days on 2 cores; see the variants for what more iterations give)
    Study("bp1-single", "bp1", "pinn-single", 100, {"max_iterations": "5000"}, True),
    Study("bp1-greedy", "bp1", "pinn-greedy", 100, {"max_iterations": "500"}, True),
    Study("bp2-single", "bp2", "pinn-single", 100, {"max_iterations": "5000"}, True),
    Study("bp2-greedy", "bp2", "pinn-greedy", 100, {"max_iterations": "500"}, True),
    # greedy converged hard at every stage: 2000 iterations per stage (its first 16 seeds ran as a variant first)
    Study("bp1-greedy-it2000", "bp1", "pinn-greedy", 100, {"max_iterations": "2000"}, True),
    Study("bp2-greedy-it2000", "bp2", "pinn-greedy", 100, {"max_iterations": "2000"}, True),
    # bp2 needs more: 5000 iterations per stage (its first 16 seeds ran as a variant first; the rest come from
    # `obsbench run ... --set max_iterations=5000 --store results/variants`, imported with --import-store)
    Study("bp2-greedy-it5000", "bp2", "pinn-greedy", 100, {"max_iterations": "5000"}, True),
    Study("bp1-blackbox", "bp1-bb", "pinn-blackbox", 100, {"max_iterations": "100"}, True),
    # 50 iterations per stage: at 100 the finite-difference run takes ~27 min on 2 cores (bp1-blackbox: 16 s/seed)
    Study("bp2-blackbox", "bp2-bb", "pinn-blackbox", 100, {"max_iterations": "50"}, True),
    # the pipeline's paper profile budget for the black-box solver on bp2 (its repeats come from `--import-store`)
    Study("bp2-blackbox-it100", "bp2-bb", "pinn-blackbox", 100, {"max_iterations": "100"}, True),
    # beyond the paper: the Sylvester solution as a fixed linear part (the network learns only the nonlinear
    # remainder) and Chebyshev-Lobatto training nodes (15x15, ends included, clustered at the singular corner);
    # from `obsbench run ... --store results/beyond`, imported with --import-store
    Study(
        "bp1-greedy-beyond",
        "bp1",
        "pinn-greedy",
        100,
        BEYOND | {"max_iterations": "2000"},
        True,
        observer_networks=OBSERVER_NETWORKS,
    ),
    Study("bp1-single-beyond", "bp1", "pinn-single", 100, BEYOND | {"max_iterations": "5000"}, True),
    Study(
        "bp2-greedy-beyond",
        "bp2",
        "pinn-greedy",
        100,
        BEYOND | {"max_iterations": "2000"},
        True,
        observer_networks=OBSERVER_NETWORKS,
    ),
    Study("bp2-single-beyond", "bp2", "pinn-single", 100, BEYOND | {"max_iterations": "5000"}, True),
    # what each of the two changes does alone, at 2000 per stage
    Study(
        "v-bp1-it2000-fixed-linear",
        "bp1",
        "pinn-greedy",
        16,
        {"fixed_linear": "true", "max_iterations": "2000"},
        note="2000 per stage, fixed linear part, equispaced training grid",
    ),
    Study(
        "v-bp1-it2000-lobatto",
        "bp1",
        "pinn-greedy",
        8,
        {"max_iterations": "2000", "train_grid": "lobatto"},
        note="2000 per stage, Lobatto training grid, no fixed linear part",
    ),
    Study(
        "v-bp1-it2000-fl-chebyshev",
        "bp1",
        "pinn-greedy",
        8,
        {"fixed_linear": "true", "max_iterations": "2000", "train_grid": "chebyshev"},
        note="2000 per stage, fixed linear part, Chebyshev-Gauss training nodes (no corner point)",
    ),
    # how small a budget the two changes need
    Study(
        "v-bp1-beyond-it300",
        "bp1",
        "pinn-greedy",
        16,
        BEYOND | {"max_iterations": "300"},
        note="fixed linear part, Lobatto grid, 300 per stage",
    ),
    Study(
        "v-bp2-beyond-it300",
        "bp2",
        "pinn-greedy",
        16,
        BEYOND | {"max_iterations": "300"},
        note="bp2: fixed linear part, Lobatto grid, 300 per stage",
    ),
    # variants on bp1 greedy, 16 seeds each
    Study(
        "v-bp1-anchor1",
        "bp1",
        "pinn-greedy",
        16,
        {"max_iterations": "300", "anchor_weight": "1"},
        note="anchored continuation, weight 1, 300 iterations per stage",
    ),
    Study(
        "v-bp1-anchor100",
        "bp1",
        "pinn-greedy",
        16,
        {"max_iterations": "300", "anchor_weight": "100"},
        note="anchored continuation, weight 100, 300 iterations per stage",
    ),
    Study(
        "v-bp1-matlab",
        "bp1",
        "pinn-greedy",
        16,
        {"max_iterations": "500", "damping_strategy": "multiplicative", "damping_initial": "1e-2"},
        note="MATLAB-like damping (x10 / /10 from 1e-2), 500 iterations per stage",
    ),
    Study("v-bp1-it100", "bp1", "pinn-greedy", 16, {"max_iterations": "100"}, note="100 iterations per stage"),
    # from `obsbench run ... --set max_iterations=5000 --store results/variants`, stopped after 8 seeds: on
    # those seeds it is no better than 2000 per stage (median Linf(T1) 0.047 vs 0.057) at 2.6x the time
    Study("v-bp1-it5000", "bp1", "pinn-greedy", 16, {"max_iterations": "5000"}, note="5000 iterations per stage"),
    # at the paper profile's bp1 budget, 2000 per stage (from `obsbench run ... --store results/variants`)
    Study(
        "v-bp1-it2000-image",
        "bp1",
        "pinn-greedy",
        16,
        {"max_iterations": "2000", "extra_image_points": "true"},
        note="2000 per stage, also collocating at the images Phi(x_i) inside the stage's box",
    ),
    Study(
        "v-bp1-it2000-w10",
        "bp1",
        "pinn-greedy",
        16,
        {"max_iterations": "2000", "widths": "10,10"},
        note="2000 per stage, 10-10 network",
    ),
    Study(
        "v-bp1-it2000-tanh",
        "bp1",
        "pinn-greedy",
        16,
        {"max_iterations": "2000", "activation": "tanh"},
        note="2000 per stage, tanh",
    ),
    Study("v-bp1-w10", "bp1", "pinn-greedy", 16, {"max_iterations": "500", "widths": "10,10"}, note="10-10 network"),
    Study("v-bp1-tanh", "bp1", "pinn-greedy", 16, {"max_iterations": "500", "activation": "tanh"}, note="tanh"),
]


def records_path(out: Path) -> Path:
    return out / "pinn_accuracy" / "records.csv"


def dense_linf(problem, T_hat) -> dict[str, float]:
    """Linf per component of T_hat - T on the dense check grid: does the test grid's number hold between its
    points (a network can fit a grid and err between its points)?"""
    names = [f"T{k + 1}_Linf_dense" for k in range(problem.n)]
    if T_hat is None or not problem.has_reference:
        return dict.fromkeys(names, float("nan"))
    points = equispaced_grid(problem.box, DENSE_POINTS)
    error = np.abs(np.asarray(T_hat(points), dtype=np.float64) - problem.reference_T(points)).max(axis=0)
    return dict(zip(names, map(float, error)))


def observer_fraction(problem, T_hat) -> dict[str, float]:
    """The observer convergence study of the pipeline's paper profile for one network."""
    study = convergence_study(problem, T_hat, points_per_axis=7, horizon=60).as_dict()
    return {"observer_converged": study["converged_fraction"], "observer_exact_T": study["exact_T_converged_fraction"]}


def append_records(path: Path, frame: pd.DataFrame) -> None:
    """Append rows to records.csv; a new column (e.g. the dense check) rewrites the file with the union."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        header = pd.read_csv(path, nrows=0).columns.tolist()
        if set(frame.columns) - set(header):
            pd.concat([pd.read_csv(path), frame], ignore_index=True).to_csv(path, index=False)
            return
        frame = frame.reindex(columns=header)
    frame.to_csv(path, mode="a", header=not path.exists(), index=False)


def run_study(study: Study, out: Path, batch: int) -> None:
    path = records_path(out)
    done = set()
    if path.exists():
        existing = pd.read_csv(path)
        done = set(existing.loc[existing["study"] == study.name, "seed"].astype(np.int64))
    problem = get_problem(study.problem)
    solver = build_solver(study.solver, {**study.settings, "batch_size": str(batch)})
    seeds = [s for s in repeat_seeds(0, problem.name, solver.name, study.seeds) if s not in done]
    for start in range(0, len(seeds), batch):
        chunk = seeds[start : start + batch]
        started = time.perf_counter()
        solutions = solver.solve(problem, chunk)
        seconds = time.perf_counter() - started
        rows = []
        for solution in solutions:
            row = {
                "study": study.name,
                "problem": problem.name,
                "solver": solver.name,
                "seed": solution.seed,
                "status": solution.status.value,
                "loss": solution.stats.get("loss", np.nan),
                "iterations": solution.stats.get("iterations", 0),
                "seconds_per_seed": seconds / len(chunk),
            }
            row.update(score(problem, solution))
            row.update(dense_linf(problem, solution.T_hat if solution.status.usable else None))
            rows.append(row)
        append_records(path, pd.DataFrame(rows))
        print(
            f"{study.name}: {len(done) + start + len(chunk)}/{study.seeds} seeds, {seconds:.1f} s for this batch",
            flush=True,
        )
        write_summary(out)


def cell(values: np.ndarray) -> tuple[float, float, float]:
    summary = Summary.of(values)
    return summary.median, summary.p5, summary.p95


def write_summary(out: Path) -> None:
    records = pd.read_csv(records_path(out))
    records["status"] = records["status"].replace(LEGACY_STATUSES)  # records written before `budget` existed
    paper = json.loads(PAPER.read_text())["problems"] if PAPER.exists() else {}
    lines = [
        "# PINN accuracy: the paper's protocol over seeded repeats",
        "",
        f"Generated by `python benchmarks/pinn_accuracy.py` on {platform.machine()}, {os.cpu_count()} cores, "
        f"torch {torch.__version__}. Train 15x15 (equispaced, the paper's, unless a study sets train_grid), "
        "test 20x20 Chebyshev; norms are un-normalised sums over the 400 test points (paper_tables.json "
        "`conventions`). Cells: median (5th, 95th percentile).",
        "",
    ]
    studies = {s.name: s for s in STUDIES}
    for name, group in records.groupby("study", sort=False):
        study = studies.get(name)
        if study is None or not study.protocol:
            continue
        usable = usable_repeats(group)
        base = study.problem.removesuffix("-bb")
        reference = paper.get(base, {}).get(PAPER_COLUMNS[study.solver], {})
        lines += [
            f"## {name}: {study.solver} on {study.problem} ({len(usable)} of {len(group)} seeds usable; "
            f"settings {study.settings or 'defaults'}; {group['seconds_per_seed'].mean():.2f} s per seed)",
            "",
            "| component | norm | ours | paper | ours / paper (median) |",
            "|---|---|---|---|---|",
        ]
        for component in ("T1", "T2"):
            for norm in NORMS:
                values = usable[f"{component}_{norm}"].dropna().to_numpy()
                if len(values) == 0:
                    continue
                median, p5, p95 = cell(values)
                ref = reference.get(component, {}).get(norm)
                ref_text = f"{ref[0]:.3g} ({ref[1]:.3g}, {ref[2]:.3g})" if ref else "n/a"
                ratio = f"{median / ref[0]:.3g}" if ref else "n/a"
                lines.append(f"| {component} | {norm} | {median:.3g} ({p5:.3g}, {p95:.3g}) | {ref_text} | {ratio} |")
        dense = usable.get("T1_Linf_dense")
        if dense is not None and dense.notna().any():
            medians = [usable[f"{c}_Linf_dense"].median() for c in ("T1", "T2")]
            lines += [
                "",
                f"Dense check ({usable['T1_Linf_dense'].notna().sum()} seeds): median Linf on an equispaced "
                f"{DENSE_POINTS}x{DENSE_POINTS} grid with the corners, T1 {medians[0]:.3g}, T2 {medians[1]:.3g} "
                f"(test grid: T1 {usable['T1_Linf'].median():.3g}, T2 {usable['T2_Linf'].median():.3g}).",
            ]
        observed = group["observer_converged"].dropna() if "observer_converged" in group else pd.Series(dtype=float)
        if len(observed):
            exact = group["observer_exact_T"].dropna()
            lines += [
                "",
                f"Observer ({len(observed)} networks, the pipeline's convergence study: 7x7 initial states, z(0) = 0, "
                f"60 steps, settled below 1e-3): median {observed.median():.1%} (min {observed.min():.1%}, "
                f"max {observed.max():.1%}) of the trajectories settle; with the exact T {exact.median():.1%}.",
            ]
        if study.solver == "pinn-blackbox":
            lines.append("")
            lines.append("The paper reports no separate black-box table; its greedy column is shown for scale.")
        lines.append("")
    lines += restarts_section(records, studies, paper)
    lines += [
        "## Variants tried (bp1, pinn-greedy unless stated)",
        "",
        "| variant | what changed | seeds | median Linf(T1) | median Linf(T2) | dense Linf(T1) | median loss "
        "| s per seed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, group in records.groupby("study", sort=False):
        study = studies.get(name)
        if study is None:
            continue
        usable = usable_repeats(group)
        lines.append(
            f"| {name} | {study.note or study.settings} | {len(usable)} | {usable['T1_Linf'].median():.3g} | "
            f"{usable['T2_Linf'].median():.3g} | {_dense_text(usable)} | {usable['loss'].median():.2e} | "
            f"{group['seconds_per_seed'].mean():.2f} |"
        )
    (out / "pinn_accuracy.md").write_text("\n".join(lines) + "\n")
    write_latex_summary(records, studies, out / "pinn_accuracy" / "studies.tex")
    write_latex_beyond(records, studies, paper, out / "pinn_accuracy" / "beyond.tex")


def _dense_text(usable: pd.DataFrame) -> str:
    values = usable["T1_Linf_dense"].dropna() if "T1_Linf_dense" in usable else pd.Series(dtype=float)
    return f"{values.median():.3g}" if len(values) else "-"


def restarts_section(records: pd.DataFrame, studies: dict, paper: dict, k: int = RESTARTS) -> list[str]:
    """Each protocol study with k restarts per repeat: consecutive seeds taken k at a time, the lowest final
    training loss kept (suite.reporting.best_of); the ratio to the paper per cell."""
    lines = [
        f"## Restarts: best of {k} by training loss",
        "",
        f"Each repeat below is the seed of lowest final training loss among {k} consecutive seeds of the study "
        "(`suite.reporting.best_of`, the pipeline's `best_of`); the test grid plays no part in the choice. "
        "Cells are ours / paper (median), as in every table of the report: below 1 means ours is lower.",
        "",
        "| study | selected repeats | " + " | ".join(f"{c} {n}" for c in ("T1", "T2") for n in NORMS) + " |",
        "|---|---|" + "---|" * (2 * len(NORMS)),
    ]
    for name, group in records.groupby("study", sort=False):
        study = studies.get(name)
        if study is None or not study.protocol or study.solver == "pinn-blackbox" or len(group) < k:
            continue
        selected = best_of(group.assign(repeat=range(len(group))), k)
        reference = paper.get(study.problem, {}).get(PAPER_COLUMNS[study.solver], {})
        cells = []
        for component in ("T1", "T2"):
            for norm in NORMS:
                ref = reference.get(component, {}).get(norm)
                stats = statistics(selected, f"{component}_{norm}")
                cells.append(f"{stats[0] / ref[0]:.3g}" if ref and stats and ref[0] > 0 else "n/a")
        lines.append(f"| {name} | {len(selected)} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def write_latex_summary(records: pd.DataFrame, studies: dict, path: Path) -> None:
    """Every study in one table, for reports/report.tex (the pipeline does not rerun the study)."""
    rows = []
    for name, group in records.groupby("study", sort=False):
        study = studies.get(name)
        if study is None:
            continue
        usable = usable_repeats(group)
        row = {"study": name, "settings": f"{study.solver} on {study.problem}: "
               + (study.note or ", ".join(f"{k}={v}" for k, v in study.settings.items())),
               "seeds": f"{len(usable)}/{len(group)}"}  # fmt: skip
        for component in ("T1", "T2"):
            values = usable[f"{component}_Linf"].dropna().to_numpy()
            median, p5, p95 = cell(values) if len(values) else (float("nan"),) * 3
            row[f"Linf({component})"] = f"{median:.2g} ({p5:.2g}, {p95:.2g})"
        row["s per seed"] = f"{group['seconds_per_seed'].mean():.1f}"
        rows.append(row)
    table = pd.DataFrame(rows).set_index("study")
    caption = (
        "Beyond the paper: the PINN accuracy study (benchmarks/pinn_accuracy.py, reports/pinn_accuracy.md), "
        "median (5th, 95th percentile) of Linf over seeds; budgets are LM iterations per stage. Measured on "
        f"{platform.machine()}, {os.cpu_count()} cores."
    )
    path.write_text(
        to_latex(
            table,
            caption,
            "ours:pinn-accuracy-study",
            column_format=r"l>{\raggedright\arraybackslash}p{3.6cm}lllr",
            longtable=True,
        )
    )


def write_latex_beyond(records: pd.DataFrame, studies: dict, paper: dict, path: Path) -> None:
    """Per problem, the paper's greedy cells beside the ``<problem>-greedy-beyond`` study's, with ours / paper."""
    rows = []
    for name, group in records.groupby("study", sort=False):
        study = studies.get(name)
        if study is None or not name.endswith("-greedy-beyond"):
            continue
        usable = usable_repeats(group)
        reference = paper.get(study.problem, {}).get("pinn_greedy", {})
        for component in ("T1", "T2"):
            for norm in NORMS:
                values = usable[f"{component}_{norm}"].dropna().to_numpy()
                ref = reference.get(component, {}).get(norm)
                if not len(values) or not ref:
                    continue
                median, p5, p95 = cell(values)
                rows.append(
                    {
                        "problem": f"{study.problem} ({len(usable)} seeds)",
                        "T": component,
                        "norm": norm,
                        "paper greedy": f"{ref[0]:.3g} ({ref[1]:.3g}, {ref[2]:.3g})",
                        "ours, beyond": f"{median:.3g} ({p5:.3g}, {p95:.3g})",
                        "ours / paper": f"{median / ref[0]:.3g}" if ref[0] > 0 else "n/a",
                    }
                )
    if not rows:
        return
    caption = (
        "Beyond the paper: greedy PINN with the Sylvester solution as a fixed linear part and 15x15 "
        "Chebyshev-Lobatto training nodes (fixed_linear=true, train_grid=lobatto, 2000 LM iterations per stage), "
        "against the paper's greedy column; median (5th, 95th percentile) over seeds, test grid 20x20 Chebyshev."
    )
    path.write_text(to_latex(pd.DataFrame(rows).set_index("problem"), caption, "ours:pinn-beyond"))


def import_store(out: Path, store_root: Path) -> None:
    """Add to the records the repeats a results store holds for a study's exact (problem, solver, settings).

    The runner trains with one torch thread and the same per-repeat seeds as this script, so its repeats
    are this study's seeds; the overlap is checked to agree before anything is added.
    """
    from suite.store import ResultStore, experiment_of

    path = records_path(out)
    existing = pd.read_csv(path) if path.exists() else pd.DataFrame(columns=["study", "seed"])
    for file in ResultStore(store_root).files():
        frame = ResultStore.read_file(file)
        experiment = experiment_of(frame)
        settings = dict(experiment.settings)
        for study in STUDIES:
            if (study.problem, study.solver, study.settings) != (experiment.problem, experiment.solver, settings):
                continue
            done = existing[existing["study"] == study.name].set_index("seed")
            overlap = frame[frame["seed"].isin(done.index)]
            if len(overlap):
                drift = np.max(np.abs(overlap.set_index("seed")["T1_Linf"] - done.loc[overlap["seed"], "T1_Linf"]))
                print(f"{study.name}: {len(overlap)} seeds in both; largest |T1_Linf| difference {drift:.1e}")
            new = frame[~frame["seed"].isin(done.index)].sort_values("repeat").head(study.seeds - len(done))
            if new.empty:
                continue
            problem, solver = experiment.build()
            architecture = solver.architecture(problem) if hasattr(solver, "architecture") else None
            maps = [
                None
                if architecture is None or theta is None
                else NetworkMap(architecture, np.array(theta, dtype=np.float64))
                for theta in new["parameters"]
            ]
            dense = [dense_linf(problem, mapping) for mapping in maps]
            already = len(done)
            observed = [
                observer_fraction(problem, mapping)
                if mapping is not None and already + i < study.observer_networks
                else {}
                for i, mapping in enumerate(maps)
            ]
            columns = [c for c in existing.columns if c in new.columns or c in ("study", "seconds_per_seed")]
            rows = pd.concat(
                [
                    new.assign(study=study.name, seconds_per_seed=new["wall_time_s"])[columns].reset_index(drop=True),
                    pd.DataFrame(dense),
                    pd.DataFrame(observed, index=range(len(observed))),
                ],
                axis=1,
            )
            append_records(path, rows)
            existing = pd.concat([existing, rows], ignore_index=True)
            print(f"{study.name}: imported {len(rows)} repeats from {file}")
    write_summary(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--only", nargs="*", help="study names to run (default: all)")
    parser.add_argument("--batch", type=int, default=50, help="seeds trained together")
    parser.add_argument("--out", type=Path, default=ROOT / "reports")
    parser.add_argument(
        "--import-store",
        type=Path,
        metavar="DIR",
        help="take the repeats a results store holds "
        "for a study's settings (e.g. results/, written by `dvc repro` or `obsbench run`), then stop",
    )
    parser.add_argument("--tables-only", action="store_true", help="rewrite the reports from the stored records")
    args = parser.parse_args()
    if args.tables_only:
        write_summary(args.out)
        return
    if args.import_store:
        import_store(args.out, args.import_store)
        return
    for study in STUDIES:
        if args.only and study.name not in args.only:
            continue
        run_study(study, args.out, args.batch)


if __name__ == "__main__":
    main()
