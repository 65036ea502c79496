"""The pipeline on a Dask cluster, projected: ``python benchmarks/cluster_projection.py [--profile paper]``.

From the profile's committed stores (each repeat's measured training time on one worker thread, and the machine
it was measured on), the time of the profile's experiment stage on P workers, for P = 1, 2, 16, 64, 256: the
stage runs its experiments one after the other; each splits its repeats into chunks as the runner does for P
workers (at most 16 repeats a chunk, a multiple of P chunks of sizes within one), and the chunks go to the
earliest free worker in order (the cluster's own queue). Assumed: the cluster's workers are as fast as the
machine that measured the repeats, one thread each; a chunk costs the sum of its repeats' times (a repeat's time
does not depend on its batch: benchmarks/batch_size_cost.py); each worker compiles the LM kernel once
(COMPILE_S, measured on a cold cache) and each chunk pays SCHEDULER_S of round trip; the parent's MLflow logging
runs beside the chunks (reports/benchmarks/tracking_share.md) and is left out. Writes
reports/benchmarks/cluster_projection_<profile>.{json,md}.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
from pathlib import Path

import numpy as np

from suite.pipeline import experiment_for, load_profile, store_for
from suite.run_options import DEFAULT_CHUNK
from suite.store import ResultStore, platforms

ROOT = Path(__file__).resolve().parents[1]
WORKERS = (1, 2, 16, 64, 256)
COMPILE_S = 19.0  # numba compiling the kernel with no cache, per worker (measured: a first repeat 20.6 s, then 1.0)
SCHEDULER_S = 0.05  # a Dask task's round trip on a LAN, per chunk


def chunk_sizes(repeats: int, workers: int, batch: int) -> list[int]:
    """The runner's split of ``repeats`` for ``workers`` (suite.runner._chunks)."""
    size = max(1, min(DEFAULT_CHUNK, batch))
    count = math.ceil(repeats / size)
    count = min(repeats, math.ceil(count / workers) * workers)
    return [len(part) for part in np.array_split(np.arange(repeats), count)]


def makespan(times: np.ndarray, workers: int, batch: int, deterministic: bool) -> float:
    """The experiment's wall time on ``workers``: its chunks, in order, each to the earliest free worker."""
    if deterministic:
        return float(times[0]) + SCHEDULER_S  # one solve serves every repeat
    free = [0.0] * workers
    start = 0
    for size in chunk_sizes(len(times), workers, batch):
        cost = float(np.sum(times[start : start + size])) + SCHEDULER_S
        start += size
        heapq.heappush(free, heapq.heappop(free) + cost)
    return max(free)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--profile", default="paper")
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    args = parser.parse_args()
    profile = load_profile(name=args.profile)
    rows, machines = [], set()
    for problem in profile.problems:
        for solver in profile.solvers:
            experiment = experiment_for(profile, problem, solver)
            frame = ResultStore.read_file(store_for(profile.name, problem, solver).path(experiment))
            built = experiment.solver_object
            times = frame.sort_values("repeat")["wall_time_s"].to_numpy(float)
            machines.update(platforms(frame))
            rows.append(
                {
                    "experiment": experiment.label,
                    "repeats": len(frame),
                    "seconds_per_repeat": float(np.median(times)),
                    "hours_of_one_worker": float(times.sum()) / 3600 if type(built).stochastic else times[0] / 3600,
                    **{f"P={p}": makespan(times, p, built.batch_size, not type(built).stochastic) for p in WORKERS},
                }
            )
    totals = {f"P={p}": sum(row[f"P={p}"] for row in rows) + COMPILE_S for p in WORKERS}
    result = {
        "profile": profile.name,
        "measured_on": sorted(machines),
        "assumptions": {"compile_s_per_worker": COMPILE_S, "scheduler_s_per_chunk": SCHEDULER_S},
        "experiments": rows,
        "stage_s": totals,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"cluster_projection_{profile.name}.json").write_text(json.dumps(result, indent=2) + "\n")
    header = "| experiment | repeats | s/repeat | " + " | ".join(f"{p} workers" for p in WORKERS) + " |"
    lines = [
        f"# The {profile.name} profile's experiment stage on a Dask cluster, projected",
        "",
        f"`python benchmarks/cluster_projection.py --profile {profile.name}`, from the committed stores' per-repeat "
        f"training times (measured on {', '.join(sorted(machines))}); minutes of wall time. Assumptions: the "
        "module's docstring.",
        "",
        header,
        "|" + "---|" * (3 + len(WORKERS)),
    ]
    for row in rows:
        cells = " | ".join(f"{row[f'P={p}'] / 60:.1f}" for p in WORKERS)
        lines.append(f"| {row['experiment']} | {row['repeats']} | {row['seconds_per_repeat']:.2f} | {cells} |")
    lines.append("| **the stage** | | | " + " | ".join(f"**{totals[f'P={p}'] / 60:.1f}**" for p in WORKERS) + " |")
    (args.out / f"cluster_projection_{profile.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
