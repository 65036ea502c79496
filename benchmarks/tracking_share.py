"""What MLflow tracking costs an experiment stage: ``python -m benchmarks tracking_share [--repeats R] [--rounds K]``.

Runs the fast profile's greedy experiments (bp1 and bp2, their first R repeats; the chunking is the stage's, so
the share does not depend on R beyond a few chunks per worker) as the experiment stage runs them, on 2 workers,
from an empty store, once untracked and once tracked into an empty ``mlflow.db``, alternating for K rounds after
a warm-up (so that a slow phase of the machine falls on both). Reports per round the wall time of each, the
difference (tracked - untracked) / tracked, and the parent process's wall time in MLflow calls over the tracked
stage's wall time: the direct measure (the parent logs while the workers train, on the same cores), which a
difference of two runs bounds only within the machine's run-to-run spread.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from benchmarks.harness import RECORDS, Record, command_line, interleaved
from suite.pipeline import experiment_for, load_profile
from suite.runner import RunOptions, stop_workers
from suite.store import ResultStore
from suite.tracked import run_tracked
from suite.tracking import Tracker

PROBLEMS = ("bp1", "bp2")
GOAL = 0.05  # issue 38's goal 1: tracking at most 5% of an experiment stage's time


def one_stage(experiments, folder: Path, tracked: bool) -> dict:
    """The experiments one after the other as the stage runs them; wall seconds, and the parent's time in MLflow:
    opening the store (importing MLflow, creating the database: once per stage process) and logging."""
    os.chdir(folder)  # the embedded store's artifacts land in ./mlruns
    started, logging, opening = time.perf_counter(), 0.0, 0.0
    if tracked:
        Tracker.connect(f"sqlite:///{folder / 'mlflow.db'}").client.search_experiments()  # the stage pays it once
        opening = time.perf_counter() - started
    for experiment in experiments:
        store = ResultStore(folder / "results" / experiment.problem)
        run = run_tracked(
            experiment, store, RunOptions(n_jobs=2, progress=False), track=tracked,
            uri=f"sqlite:///{folder / 'mlflow.db'}", warn=print, profile="fast",
        )  # fmt: skip
        logging += run.logging_seconds
    return {"wall_s": time.perf_counter() - started, "parent_mlflow_s": opening + logging, "opening_s": opening}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=96, help="the first R repeats of each experiment (of 400)")
    parser.add_argument("--rounds", type=int, default=2, help="untracked/tracked pairs, alternating")
    parser.add_argument("--out", type=Path, default=RECORDS)
    args = parser.parse_args()
    if args.repeats < 1 or args.rounds < 1:
        parser.error("--repeats and --rounds must be at least 1")
    profile = load_profile(name="fast")
    experiments = [experiment_for(profile, problem, "pinn-greedy").with_repeats(args.repeats) for problem in PROBLEMS]
    stages: dict[str, list[dict]] = {"untracked": [], "tracked": []}

    def variant(tracked: bool):
        def run() -> None:
            with tempfile.TemporaryDirectory(prefix="obsbench-tracking-") as folder:
                stages["tracked" if tracked else "untracked"].append(one_stage(experiments, Path(folder), tracked))

        return run

    here = Path.cwd()
    try:
        with tempfile.TemporaryDirectory(prefix="obsbench-tracking-") as folder:  # workers started, kernels loaded
            one_stage([e.with_repeats(4) for e in experiments], Path(folder), False)
        interleaved({"untracked": variant(False), "tracked": variant(True)}, args.rounds, clock=time.perf_counter)
    finally:
        os.chdir(here)
        stop_workers()
    runs = args.repeats * len(experiments)
    rounds = [
        {"untracked": untracked, "tracked": tracked, "difference": 1 - untracked["wall_s"] / tracked["wall_s"],
         "share": tracked["parent_mlflow_s"] / tracked["wall_s"],
         "parent_mlflow_ms_per_run": 1000 * tracked["parent_mlflow_s"] / runs}
        for untracked, tracked in zip(stages["untracked"], stages["tracked"], strict=True)
    ]  # fmt: skip
    worst = max(r["share"] for r in rounds)
    lines = [
        "| round | untracked s | tracked s | difference | parent's MLflow wall / tracked wall | per repeat's run |",
        "|---|---|---|---|---|---|",
    ]
    for index, r in enumerate(rounds, start=1):
        lines.append(
            f"| {index} | {r['untracked']['wall_s']:.1f} | {r['tracked']['wall_s']:.1f} | {100 * r['difference']:.1f}% "
            f"| {100 * r['share']:.1f}% | {r['parent_mlflow_ms_per_run']:.1f} ms |"
        )
    spread = max(abs(r["difference"]) for r in rounds)
    lines += [
        "",
        f"Worst share {100 * worst:.1f}% against the goal of {100 * GOAL:.0f}%: "
        f"{'met' if worst <= GOAL else 'missed'}. "
        f"The two runs of a round differ by up to {100 * spread:.1f}% either way: the machine's run-to-run spread, "
        "which hides a cost this small.",
    ]
    Record(
        "tracking_share",
        "Tracking's share of an experiment stage",
        command_line("tracking_share"),
        f"The fast profile's greedy experiments (bp1, bp2; the first {args.repeats} repeats of each) on 2 workers, "
        f"untracked and tracked into an empty mlflow.db, {args.rounds} interleaved rounds after a warm-up; wall "
        "seconds.",
        {"experiments": [e.label for e in experiments], "repeats_each": args.repeats, "rounds": rounds,
         "worst_share": worst, "goal": GOAL},
    ).write(lines, args.out)  # fmt: skip


if __name__ == "__main__":
    main()
