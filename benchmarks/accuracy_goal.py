"""Check: does a profile's stored PINN results meet issue 15's accuracy goal in every cell of the paper's tables?

The goal: every median >= 10x below the paper's and every 95th percentile below the paper's median, in each
(component, norm) cell of the entire-domain, greedy and greedy-uncertainty (first 100/200/300/400 repeats)
tables. The power series is left out: its cells are the exact Taylor polynomial's truncation error, not a
training outcome (``reports/<profile>/tables/*power-series_comparison.tex`` say how they relate to the paper's).

    python -m benchmarks accuracy_goal --profile fast
    python -m benchmarks accuracy_goal --profile fast --trial bp1/pinn-greedy max_iterations=300

Reads the committed stores (no training), prints one row per cell and the worst cell per criterion, writes the
record accuracy_goal_<profile> (.json, .md); exits 1 when some cell misses. ``--trial PROBLEM/SOLVER
KEY=VALUE ...`` asks whether a cheaper setting would still meet the goal: that experiment's repeats are trained
with the settings changed (into --scratch, so the profile's stores stay as they are), its cells are judged on
them and the other experiments' on the stores, and the record (accuracy_goal_<profile>_trial.md) adds the trial's
LM iterations against the stored ones'.
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from benchmarks.harness import RECORDS, Record, command_line
from suite.core.errors import ConfigError
from suite.core.metrics import NORMS
from suite.experiment import Experiment
from suite.pipeline.profiles import ProfileResults, experiment_for, load_profile
from suite.provenance import machine_description
from suite.reporting import load_paper, paper_column, statistics, usable
from suite.run_options import RunOptions
from suite.runner import run_experiment
from suite.store import ResultStore

SPEEDUP = 10.0  # the median must be this many times below the paper's


def missed(row: dict) -> bool:
    """Whether a cell of :func:`cells` misses the goal."""
    return row["median_below_by"] < SPEEDUP or row["p95_over_paper_median"] >= 1.0


def cells(profile_name: str, frame_of: Callable[[str, str], pd.DataFrame | None] | None = None) -> list[dict]:
    """Every cell's row; ``frame_of(problem, solver)``: the repeats to judge (default the profile's stores)."""
    profile = load_profile(name=profile_name)
    frame_of = frame_of or ProfileResults(profile).frame
    paper = load_paper()["problems"]
    rows = []
    for problem in profile.problems:
        if problem not in paper:
            continue
        for solver in ("pinn-single", "pinn-greedy"):
            frame = frame_of(problem, solver)
            column = paper_column(solver)
            if frame is None or column not in paper[problem]:
                continue
            # the first N repeats, failed ones included, as the uncertainty tables take them (reporting)
            frame = frame.sort_values("repeat")
            tables = {"errors": (paper[problem][column], frame)}
            if solver == "pinn-greedy":
                for count, reference in paper[problem].get(f"{column}_uq", {}).items():
                    tables[f"first {count}"] = (reference, frame.iloc[: int(count)])
            for table, (reference, rows_used) in tables.items():
                for component, norms in reference.items():
                    for norm in NORMS:
                        stats = statistics(rows_used, f"{component}_{norm}")
                        median, p95 = (np.nan, np.nan) if stats is None else (stats[0], stats[2])
                        theirs = norms[norm][0]
                        rows.append(
                            {
                                "problem": problem,
                                "solver": solver,
                                "table": table,
                                "cell": f"{norm}({component})",
                                "repeats": len(usable(rows_used)),
                                "median": median,
                                "p95": p95,
                                "paper_median": theirs,
                                "median_below_by": theirs / median if median > 0 else np.inf,
                                "p95_over_paper_median": p95 / theirs,
                            }
                        )
    return rows


def trial_experiment(profile_name: str, target: str, assignments: list[str]) -> tuple[str, Experiment]:
    """The profile's problem and experiment ``target`` (PROBLEM/SOLVER) with the settings ``assignments``
    (KEY=VALUE) changed, validated before any training."""
    profile = load_profile(name=profile_name)
    problem, _, solver = target.partition("/")
    if problem not in profile.problems or solver not in profile.solvers:
        raise ConfigError(
            f"--trial {target!r}: not an experiment of profile {profile_name!r}; give PROBLEM/SOLVER with a problem "
            f"of {', '.join(profile.problems)} and a solver of {', '.join(profile.solvers)}"
        )
    pairs = [assignment.partition("=") for assignment in assignments]
    if not pairs or any(not key or not equals for key, equals, _ in pairs):
        raise ConfigError(f"--trial {target!r}: give the changed settings as KEY=VALUE (e.g. max_iterations=300)")
    base = experiment_for(profile, problem, solver)
    settings = {**dict(base.settings), **{key: value for key, _, value in pairs}}
    return problem, Experiment.create(
        base.problem, solver, base.repeats, settings=settings, code_version=base.code_version, plugins=base.plugins
    )


def run_trial(profile_name: str, problem: str, experiment: Experiment, scratch: Path) -> tuple[Callable, list[str]]:
    """Train the trial's repeats of the profile's ``problem`` into ``scratch`` on the profile's workers; the frame
    getter that puts them in place of the stored ones, and the record's lines on what the trial cost."""
    profile = load_profile(name=profile_name)
    results, solver = ProfileResults(profile), experiment.solver
    store = ResultStore(scratch / f"{problem}__{solver}")
    report = run_experiment(experiment, store, RunOptions(n_jobs=profile.n_jobs))
    trial, stored = report.frame, results.frame(problem, solver)

    def frame_of(name: str, solver_name: str) -> pd.DataFrame | None:
        return trial if (name, solver_name) == (problem, solver) else results.frame(name, solver_name)

    def iterations_of(frame: pd.DataFrame | None) -> float:
        return float(frame["iterations"].sum()) if frame is not None and "iterations" in frame else float("nan")

    iterations, before = iterations_of(trial), iterations_of(stored)
    changed = {k: v for k, v in experiment.settings if dict(results.experiment(problem, solver).settings).get(k) != v}
    lines = [
        f"Trial: {problem}/{solver} with {', '.join(f'{k}={v}' for k, v in changed.items())}: {len(trial)} repeats "
        f"({report.computed} trained now on {profile.n_jobs} workers in {report.seconds:.1f} s, {report.reused} "
        f"from the scratch store; {machine_description()}), LM iterations {iterations:.0f} against the stored "
        f"repeats' {before:.0f} ({iterations / before:.3f} of them). The other experiments' cells are the stored "
        "ones.",
        "",
    ]
    return frame_of, lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", default="fast")
    parser.add_argument("--out", type=Path, default=RECORDS)
    parser.add_argument(
        "--trial", nargs="+", metavar=("PROBLEM/SOLVER", "KEY=VALUE"),
        help="train this experiment with these settings changed and judge its cells on the trial's repeats",
    )  # fmt: skip
    parser.add_argument("--scratch", type=Path, help="the trial's store (default: a temporary folder)")
    args = parser.parse_args()
    frame_of, trial_lines, name = None, [], f"accuracy_goal_{args.profile}"
    if args.trial:
        try:
            problem, experiment = trial_experiment(args.profile, args.trial[0], args.trial[1:])
        except ConfigError as error:
            parser.error(str(error))
        with tempfile.TemporaryDirectory() as temporary:
            frame_of, trial_lines = run_trial(args.profile, problem, experiment, args.scratch or Path(temporary))
        name += "_trial"
    rows = cells(args.profile, frame_of)
    if not rows:
        raise SystemExit(f"profile {args.profile!r} has no stored PINN results for the paper's problems")
    misses = [r for r in rows if missed(r)]
    worst_median = min(rows, key=lambda r: r["median_below_by"])
    worst_tail = max(rows, key=lambda r: r["p95_over_paper_median"])
    lines = [
        *trial_lines,
        f"{len(rows)} cells, {len(misses)} missed. Worst median: {worst_median['problem']} {worst_median['solver']} "
        f"({worst_median['table']}) {worst_median['cell']}, {worst_median['median']:.3g} against "
        f"{worst_median['paper_median']:.3g} ({worst_median['median_below_by']:.1f}x below). Worst p95: "
        f"{worst_tail['problem']} {worst_tail['solver']} ({worst_tail['table']}) {worst_tail['cell']}, "
        f"{worst_tail['p95']:.3g} against the paper's median {worst_tail['paper_median']:.3g} "
        f"({worst_tail['p95_over_paper_median']:.2f} of it).",
        "",
        "| problem | solver | table | cell | repeats | median | p95 | paper median | median below by "
        "| p95 / paper median |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        flag = " **miss**" if missed(r) else ""
        lines.append(
            f"| {r['problem']} | {r['solver']} | {r['table']} | {r['cell']} | {r['repeats']} | {r['median']:.3g} | "
            f"{r['p95']:.3g} | {r['paper_median']:.3g} | {r['median_below_by']:.1f}x | "
            f"{r['p95_over_paper_median']:.3f}{flag} |"
        )
    Record(
        name,
        f"Accuracy goal, profile {args.profile}: every median >= {SPEEDUP:g}x below the paper's, every p95 below the "
        "paper's median",
        command_line("accuracy_goal"),
        "Read from the stores (no timing); the paper's numbers from reference/paper_tables.json.",
        {"profile": args.profile, "cells": rows, "missed": len(misses)},
    ).write(lines, args.out)
    raise SystemExit(1 if misses else 0)


if __name__ == "__main__":
    main()
