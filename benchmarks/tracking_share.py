"""What MLflow tracking costs an experiment stage: ``python -m benchmarks tracking_share [--repeats R] [--rounds K]``.

Runs the fast profile's greedy experiments (bp1 and bp2, their first R repeats; the chunking is the stage's, so
the share does not depend on R beyond a few chunks per worker) as the experiment stage runs them, on 2 workers,
from an empty store, once untracked and once tracked into an empty ``mlflow.db``, alternating for K rounds after
a warm-up (so that a slow phase of the machine falls on both). Reports per round the wall time of each and the
difference (tracked - untracked) / tracked: what tracking costs the stage; beside it the logger process's busy
wall time over the tracked stage's (it logs while the workers train, on the same cores: an upper bound of the
cost, which the difference of two runs measures only within the machine's run-to-run spread).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
import time
from pathlib import Path

from benchmarks.harness import RECORDS, Record, command_line, interleaved
from suite.pipeline import experiment_for, load_profile
from suite.runner import RunOptions, stop_workers
from suite.store import ResultStore
from suite.tracked import TrackingLogger, run_tracked

PROBLEMS = ("bp1", "bp2")
GOAL = 0.05  # issue 38's goal 1: tracking at most 5% of an experiment stage's time


def one_stage(experiments, folder: Path, tracked: bool) -> dict:
    """The experiments one after the other as the experiment stage runs them (tracked: through one logger process
    for the whole stage, ``TrackingLogger``); wall seconds, and the logger's busy seconds (its MLflow import and
    store opening, each experiment's child runs as chunks arrive, the parents' artifacts), which overlap the
    training but share its cores."""
    os.chdir(folder)  # the embedded store's artifacts land in ./mlruns
    started, logging = time.perf_counter(), 0.0
    with contextlib.ExitStack() as stack:
        logger = stack.enter_context(TrackingLogger()) if tracked else None
        for experiment in experiments:
            store = ResultStore(folder / "results" / experiment.problem)
            run = run_tracked(
                experiment, store, RunOptions(n_jobs=2, progress=False), track=tracked,
                uri=f"sqlite:///{folder / 'mlflow.db'}", warn=print, profile="fast", logger=logger,
            )  # fmt: skip
            logging += run.logging_seconds
    return {"wall_s": time.perf_counter() - started, "logger_busy_s": logging}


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
         "logger_busy": tracked["logger_busy_s"] / tracked["wall_s"],
         "logger_ms_per_run": 1000 * tracked["logger_busy_s"] / runs}
        for untracked, tracked in zip(stages["untracked"], stages["tracked"], strict=True)
    ]  # fmt: skip
    worst = max(r["difference"] for r in rounds)
    lines = [
        "| round | untracked s | tracked s | difference | logger's busy wall / tracked wall | logger per repeat |",
        "|---|---|---|---|---|---|",
    ]
    for index, r in enumerate(rounds, start=1):
        lines.append(
            f"| {index} | {r['untracked']['wall_s']:.1f} | {r['tracked']['wall_s']:.1f} | {100 * r['difference']:.1f}% "
            f"| {100 * r['logger_busy']:.1f}% | {r['logger_ms_per_run']:.1f} ms |"
        )
    lines += [
        "",
        f"Worst difference {100 * worst:.1f}% against the goal of {100 * GOAL:.0f}%: "
        f"{'met' if worst <= GOAL else 'missed'} (a difference of two runs: the machine's run-to-run spread is in "
        "it too).",
    ]
    Record(
        "tracking_share",
        "Tracking's share of an experiment stage",
        command_line("tracking_share"),
        f"The fast profile's greedy experiments (bp1, bp2; the first {args.repeats} repeats of each) on 2 workers, "
        f"untracked and tracked into an empty mlflow.db, {args.rounds} interleaved rounds after a warm-up; wall "
        "seconds.",
        {"experiments": [e.label for e in experiments], "repeats_each": args.repeats, "rounds": rounds,
         "worst_difference": worst, "goal": GOAL},
    ).write(lines, args.out)  # fmt: skip


if __name__ == "__main__":
    main()
