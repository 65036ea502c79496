"""What running the pipeline's experiments on a Dask cluster costs against loky, on one machine:
``python benchmarks/dask_overhead.py [--repeats R] [--rounds K]``.

The fast profile's experiments (every problem and solver, their first R repeats) as the experiment stage runs
them, untracked, from an empty store, once on the stage's 2 loky workers and once on a ``LocalCluster`` of 2
single-thread worker processes (what ``OBSBENCH_SCHEDULER`` gives the stage), alternating for K rounds after a
warm-up of each (the clusters' workers and loky's start and load the compiled kernel once). Checks that both give
the same stores bit for bit and writes reports/benchmarks/dask_overhead.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from suite.pipeline import experiment_for, load_profile
from suite.provenance import machine_description
from suite.run_options import RunOptions
from suite.runner import run_experiment, stop_workers
from suite.store import ResultStore, computed_differences

ROOT = Path(__file__).resolve().parents[1]


def stage(experiments, folder: Path, options: RunOptions) -> tuple[float, dict]:
    started, frames = time.perf_counter(), {}
    for experiment in experiments:
        frames[experiment.label] = run_experiment(experiment, ResultStore(folder / experiment.problem), options).frame
    return time.perf_counter() - started, frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=32, help="the first R repeats of each experiment")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    args = parser.parse_args()
    from dask.distributed import LocalCluster

    profile = load_profile(name="fast")
    experiments = [
        experiment_for(profile, problem, solver).with_repeats(min(args.repeats, spec.repeats))
        for problem in profile.problems
        for solver, spec in profile.solvers.items()
    ]
    loky = RunOptions(n_jobs=2, progress=False)
    rounds, same = [], True
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None) as cluster:
        dask = RunOptions(backend="dask", scheduler=cluster.scheduler_address, progress=False)
        warm = [e.with_repeats(2) for e in experiments]
        for options in (loky, dask):
            with tempfile.TemporaryDirectory() as folder:
                stage(warm, Path(folder), options)
        for index in range(args.rounds):
            pair, frames = {}, {}
            order = (("loky", loky), ("dask", dask))
            for name, options in order if index % 2 == 0 else order[::-1]:
                with tempfile.TemporaryDirectory() as folder:
                    pair[f"{name}_s"], frames[name] = stage(experiments, Path(folder), options)
            same &= all(computed_differences(frames["dask"][k], frames["loky"][k]) == [] for k in frames["loky"])
            pair["overhead"] = pair["dask_s"] / pair["loky_s"] - 1
            rounds.append(pair)
            print(json.dumps(pair), flush=True)
    stop_workers()
    result = {
        "machine": machine_description(),
        "repeats_each": args.repeats,
        "experiments": len(experiments),
        "rounds": rounds,
        "same_bits": same,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "dask_overhead.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# The fast profile's experiments on a local Dask cluster against loky",
        "",
        f"`python benchmarks/dask_overhead.py --repeats {args.repeats} --rounds {args.rounds}` on {result['machine']}: "
        f"the {len(experiments)} experiments' first {args.repeats} repeats, 2 workers each way, alternating; the "
        f"stores {'are' if same else 'are NOT'} the same bits.",
        "",
        "| round | loky s | Dask s | Dask / loky - 1 |",
        "|---|---|---|---|",
        *(
            f"| {i} | {r['loky_s']:.1f} | {r['dask_s']:.1f} | {100 * r['overhead']:+.1f}% |"
            for i, r in enumerate(rounds, start=1)
        ),
    ]
    (args.out / "dask_overhead.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
