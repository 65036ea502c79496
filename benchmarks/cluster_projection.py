"""A profile's pipeline on P Dask workers, projected from measured quantities only, and checked where it can be.

``python -m benchmarks cluster_projection [--profile paper]`` (the DVC stage cluster-projection@<profile>):

* each repeat's own share of its batch's training time, and each batch's measured start and wall time, from the
  profile's stores (``suite.runner.BatchClock``; a store written before the clocks were kept cannot be projected);
* a repeat's cost against the size of the batch it trains in, from ``batch_cost.json`` (``python -m benchmarks
  batch_cost``): the chunks get small on many workers (400 repeats on 256 workers: chunks of 1 or 2);
* compiling the kernels on a fresh worker, from ``compile_cost.json`` (cold less warm, once per worker);
* a chunk's round trip through a Dask scheduler, measured here on a LocalCluster of 2 workers;
* the stages after the experiments (observer, tables, figures, report) and the parent's MLflow logging, from the
  profile's last timed run (``pipeline_<profile>.json``), counted whole: the observer's and figures' few tasks
  per problem can go to the cluster too, but their times per task are not measured, so the projection keeps
  their 2-worker time as an upper bound.

The experiments run one after another; each splits its repeats as the runner does for P workers
(``suite.runner.repeat_chunks``) and hands its chunks, in order, to the earliest free worker. The check: projected
against measured for the profile's own workers, experiment by experiment, the measured time being the span of its
stored batches (first start to last end).
"""

from __future__ import annotations

import argparse
import heapq
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from benchmarks.harness import RECORDS, Record, command_line
from suite.pipeline import experiment_for, load_profile, store_for
from suite.run_options import RunOptions
from suite.runner import repeat_chunks
from suite.store import ResultStore, platforms

WORKERS = (1, 2, 16, 64, 256)
LOCAL_STAGES = ("observer", "tables", "figures", "report")
TOLERANCE = 0.10  # projected against measured, for the profile's own workers


def batch_factor(record: dict):
    """size -> a repeat's cost in a batch of that size relative to batch 16 (measured sizes, interpolated in log
    size between them, the nearest beyond them)."""
    rows = sorted(record["rows"], key=lambda row: row["batch"])
    sizes = np.log([row["batch"] for row in rows])
    relative = [row["relative_to_16"] for row in rows]
    return lambda size: float(np.interp(np.log(max(size, 1)), sizes, relative))


def round_trip_s(tasks: int = 200) -> float:
    """One chunk's round trip through a Dask scheduler (submit, run nothing, gather), measured on a LocalCluster."""
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None) as cluster:
        with Client(cluster) as client:
            client.gather([client.submit(int, i) for i in range(20)])  # warm
            started = time.perf_counter()
            for i in range(tasks):
                client.submit(int, i, pure=False).result()
            return (time.perf_counter() - started) / tasks


def makespan(chunks: list[list[int]], shares: pd.Series, sizes: pd.Series, factor, workers: int, trip: float) -> float:
    """The experiment's wall time: its chunks, in order, each to the earliest free worker, each costing its repeats'
    measured shares rescaled from the batch size they were measured in to the chunk's."""
    free = [0.0] * workers
    for chunk in chunks:
        scale = [factor(len(chunk)) / factor(int(sizes[i])) for i in chunk]
        cost = float(np.sum(shares[chunk].to_numpy() * np.array(scale))) + trip
        heapq.heappush(free, heapq.heappop(free) + cost)
    return max(free)


def measured_span(frame: pd.DataFrame) -> float:
    """The experiment's measured wall time: its first batch's start to its last batch's end."""
    return float((frame["trained_at"] + frame["batch_wall_s"]).max() - frame["trained_at"].min())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--profile", default="paper")
    parser.add_argument("--records", type=Path, default=RECORDS, help="where the measured inputs' records are")
    parser.add_argument("--out", type=Path, default=RECORDS)
    args = parser.parse_args()
    profile = load_profile(name=args.profile)
    factor = batch_factor(json.loads((args.records / "batch_cost.json").read_text()))
    compiled = json.loads((args.records / "compile_cost.json").read_text())["cpu_s"]
    compile_s = compiled["this tree / training / cold"] - compiled["this tree / training / warm"]
    timed = json.loads((args.records / f"pipeline_{profile.name}.json").read_text())
    local_s = sum(timed["stages"].get(f"{stage}@{profile.name}", {}).get("stage_s", 0.0) for stage in LOCAL_STAGES)
    trip = round_trip_s()
    rows, machines = [], set()
    for problem in profile.problems:
        for solver in profile.solvers:
            experiment = experiment_for(profile, problem, solver)
            frame = ResultStore.read_file(store_for(profile.name, problem, solver).path(experiment))
            frame = frame.sort_values("repeat").set_index("repeat")
            clocked = "trained_at" in frame and frame["trained_at"].notna().all()
            if not clocked and not type(experiment.solver_object).stochastic:  # one solve serves every repeat
                frame = frame.assign(trained_at=0.0, batch_wall_s=frame["wall_time_s"].iloc[0], batch_size=1)
            elif not clocked:
                raise SystemExit(f"{experiment.label}: its store keeps no batch clocks (written before them): "
                                 "recompute it to project it")  # fmt: skip
            machines.update(platforms(frame.reset_index()))
            repeats = list(frame.index)
            args_of = (frame["wall_time_s"], frame["batch_size"], factor)
            chunks = repeat_chunks(experiment, repeats, RunOptions(), profile.n_jobs)
            own = makespan(chunks, *args_of, profile.n_jobs, 0.0)
            rows.append({"experiment": experiment.label, "repeats": len(frame), "measured_s": measured_span(frame),
                         "own_s": own,  # the stage's own loky workers: no scheduler between
                         **{f"P={p}": makespan(repeat_chunks(experiment, repeats, RunOptions(), p), *args_of, p, trip)
                            for p in WORKERS}})  # fmt: skip
    measured = sum(row["measured_s"] for row in rows)
    check = sum(row["own_s"] for row in rows) / measured - 1
    stage = {p: sum(row[f"P={p}"] for row in rows) + compile_s + local_s + timed.get("mlflow_s", 0.0) for p in WORKERS}
    lines = [
        "| experiment | repeats | measured s | " + " | ".join(f"{p} workers" for p in WORKERS) + " |",
        "|" + "---|" * (3 + len(WORKERS)),
        *(
            f"| {row['experiment']} | {row['repeats']} | {row['measured_s']:.0f} | "
            + " | ".join(f"{row[f'P={p}']:.0f}" for p in WORKERS)
            + " |"
            for row in rows
        ),
        "| **the pipeline, minutes** | | "
        + f"{(measured + compile_s + local_s) / 60:.1f} | "
        + " | ".join(f"**{stage[p] / 60:.1f}**" for p in WORKERS)
        + " |",
        "",
        f"Check: on the profile's own {profile.n_jobs} workers the projection is {100 * check:+.1f}% off the "
        f"measured spans of the stored batches (tolerance {100 * TOLERANCE:.0f}%: "
        f"{'within' if abs(check) <= TOLERANCE else 'NOT within'}). Inputs: a chunk's round trip {1e3 * trip:.1f} ms "
        f"(measured here); compiling {compile_s:.1f} s per fresh worker; the local stages {local_s:.0f} s and MLflow "
        f"{timed.get('mlflow_s', 0.0):.0f} s (the last timed run); batch costs from batch_cost.json. Seconds per "
        f"experiment; the stores were measured on {', '.join(sorted(machines))}.",
    ]
    Record(
        f"cluster_projection_{profile.name}",
        f"The {profile.name} profile's pipeline on P Dask workers, projected from measurements",
        command_line("cluster_projection"),
        "Projected from the stores' measured batch clocks and the records named below (the module's docstring).",
        {
            "profile": profile.name,
            "experiments": rows,
            "pipeline_s": {str(p): stage[p] for p in WORKERS},
            "check": {"workers": profile.n_jobs, "relative_error": check, "tolerance": TOLERANCE},
            "inputs": {
                "round_trip_s": trip,
                "compile_s": compile_s,
                "local_stages_s": local_s,
                "mlflow_s": timed.get("mlflow_s", 0.0),
            },
        },  # fmt: skip
    ).write(lines, args.out)


if __name__ == "__main__":
    main()
