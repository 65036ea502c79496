"""What MLflow tracking costs an experiment stage: ``python benchmarks/tracking_share.py [--repeats R] [--rounds K]``.

Runs the fast profile's greedy experiments (bp1 and bp2, their first R repeats; the chunking is the stage's, so
the share does not depend on R beyond a few chunks per worker) as the experiment stage runs them, on 2 workers,
from an empty store, once untracked and once tracked into an empty ``mlflow.db``, alternating for K rounds after
a warm-up (so that a slow phase of the machine falls on both). Reports per round the wall time of each, the
difference (tracked - untracked) / tracked, and the parent process's wall time in MLflow calls over the tracked
stage's wall time: the direct measure (the parent logs while the workers train, on the same cores), which a
difference of two runs bounds only within the machine's run-to-run spread. Writes
reports/benchmarks/tracking_share.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from suite.pipeline import experiment_for, load_profile
from suite.provenance import machine_description
from suite.runner import RunOptions, stop_workers
from suite.store import ResultStore
from suite.tracked import run_tracked
from suite.tracking import Tracker

ROOT = Path(__file__).resolve().parents[1]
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
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    args = parser.parse_args()
    if args.repeats < 1 or args.rounds < 1:
        parser.error("--repeats and --rounds must be at least 1")
    profile = load_profile(name="fast")
    experiments = [experiment_for(profile, problem, "pinn-greedy").with_repeats(args.repeats) for problem in PROBLEMS]
    rounds = []
    here = Path.cwd()
    try:
        with tempfile.TemporaryDirectory(prefix="obsbench-tracking-") as folder:  # workers started, kernels loaded
            one_stage([e.with_repeats(4) for e in experiments], Path(folder), False)
        for index in range(args.rounds):
            pair = {}
            for tracked in (False, True) if index % 2 == 0 else (True, False):
                with tempfile.TemporaryDirectory(prefix="obsbench-tracking-") as folder:
                    pair["tracked" if tracked else "untracked"] = one_stage(experiments, Path(folder), tracked)
            runs = args.repeats * len(experiments)
            pair.update(
                {
                    "difference": 1 - pair["untracked"]["wall_s"] / pair["tracked"]["wall_s"],
                    "share": pair["tracked"]["parent_mlflow_s"] / pair["tracked"]["wall_s"],
                    "parent_mlflow_ms_per_run": 1000 * pair["tracked"]["parent_mlflow_s"] / runs,
                }
            )
            rounds.append(pair)
            print(json.dumps(pair), flush=True)
    finally:
        os.chdir(here)
        stop_workers()
    result = {
        "machine": machine_description(),
        "experiments": [experiment.label for experiment in experiments],
        "repeats_each": args.repeats,
        "rounds": rounds,
        "worst_share": max(r["share"] for r in rounds),
        "goal": GOAL,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "tracking_share.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# Tracking's share of an experiment stage",
        "",
        f"`python benchmarks/tracking_share.py --repeats {args.repeats} --rounds {args.rounds}` on "
        f"{result['machine']}: "
        f"the fast profile's greedy experiments (bp1, bp2; the first {args.repeats} repeats of each) on 2 workers, "
        "untracked and tracked into an empty mlflow.db, alternating.",
        "",
        "| round | untracked s | tracked s | difference | parent's MLflow wall / tracked wall | per repeat's run |",
        "|---|---|---|---|---|---|",
    ]
    for index, r in enumerate(rounds, start=1):
        lines.append(
            f"| {index} | {r['untracked']['wall_s']:.1f} | {r['tracked']['wall_s']:.1f} | {100 * r['difference']:.1f}% "
            f"| {100 * r['share']:.1f}% | {r['parent_mlflow_ms_per_run']:.1f} ms |"
        )
    verdict = "met" if result["worst_share"] <= GOAL else "missed"
    spread = max(abs(r["difference"]) for r in rounds)
    lines += [
        "",
        f"Worst share {100 * result['worst_share']:.1f}% against the goal of {100 * GOAL:.0f}%: {verdict}. The two "
        f"runs of a round differ by up to {100 * spread:.1f}% either way: the machine's run-to-run spread, which "
        "hides a cost this small.",
    ]
    (args.out / "tracking_share.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
