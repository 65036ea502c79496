"""What running the pipeline's experiments on a Dask cluster costs against loky, on one machine, in CPU time.

``python -m benchmarks dask_overhead [--repeats R] [--rounds K]``: the fast profile's experiments (every problem
and solver, their first R repeats) as the experiment stage runs them, untracked, from an empty store, on the
stage's 2 loky workers and on a ``LocalCluster`` of 2 single-thread worker processes (what ``OBSBENCH_SCHEDULER``
gives the stage), interleaved for K rounds after a warm-up of each (the workers start and load the compiled
kernels once). Timed in CPU seconds of the client and every worker process (``harness.tree_cpu``), the wall
clock beside; checks that both give the same stores bit for bit.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from benchmarks.harness import RECORDS, Record, command_line, interleaved, median
from suite.pipeline import experiment_for, load_profile
from suite.run_options import RunOptions
from suite.runner import run_experiment, stop_workers
from suite.store import ResultStore, computed_differences


def stage(experiments, options: RunOptions) -> dict:
    """Every experiment into a fresh store: its frames by label."""
    with tempfile.TemporaryDirectory() as folder:
        return {e.label: run_experiment(e, ResultStore(Path(folder) / e.problem), options).frame for e in experiments}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=32, help="the first R repeats of each experiment")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RECORDS)
    args = parser.parse_args()
    from dask.distributed import LocalCluster

    profile = load_profile(name="fast")
    experiments = [
        experiment_for(profile, problem, solver).with_repeats(min(args.repeats, spec.repeats))
        for problem in profile.problems
        for solver, spec in profile.solvers.items()
    ]
    frames, walls = {"loky": [], "dask": []}, {"loky": [], "dask": []}
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None) as cluster:
        backends = {
            "loky": RunOptions(n_jobs=2, progress=False),
            "dask": RunOptions(backend="dask", scheduler=cluster.scheduler_address, progress=False),
        }
        for options in backends.values():
            stage([e.with_repeats(2) for e in experiments], options)

        def run(name: str):
            def variant() -> None:
                started = time.perf_counter()
                frames[name].append(stage(experiments, backends[name]))
                walls[name].append(time.perf_counter() - started)

            return variant

        cpu = interleaved({name: run(name) for name in backends}, args.rounds)
    stop_workers()
    same = all(
        computed_differences(dask[label], loky[label]) == []
        for loky, dask in zip(frames["loky"], frames["dask"])
        for label in loky
    )
    overhead = [d / loky - 1 for d, loky in zip(cpu["dask"], cpu["loky"])]
    lines = [
        "| round | loky CPU s | Dask CPU s | Dask / loky - 1 (CPU) | loky wall s | Dask wall s |",
        "|---|---|---|---|---|---|",
        *(
            f"| {i + 1} | {cpu['loky'][i]:.1f} | {cpu['dask'][i]:.1f} | {100 * overhead[i]:+.1f}% | "
            f"{walls['loky'][i]:.1f} | {walls['dask'][i]:.1f} |"
            for i in range(args.rounds)
        ),
        "",
        f"The stores {'are' if same else 'are NOT'} the same bits. Median CPU overhead {100 * median(overhead):+.1f}%.",
    ]
    Record(
        "dask_overhead",
        "The fast profile's experiments on a local Dask cluster against loky",
        command_line("dask_overhead"),
        f"The {len(experiments)} experiments' first {args.repeats} repeats, 2 workers each way, {args.rounds} "
        "interleaved rounds; CPU seconds of the client and its worker processes.",
        {"repeats_each": args.repeats, "cpu_s": cpu, "wall_s": walls, "overhead_cpu": overhead, "same_bits": same},
    ).write(lines, args.out)


if __name__ == "__main__":
    main()
