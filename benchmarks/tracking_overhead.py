"""How long MLflow logging of an experiment takes beside its training: ``python benchmarks/tracking_overhead.py``.

Trains a cheap experiment (bp1 pinn-greedy, ``max_iterations`` per stage, default 5) with R repeats into a
temporary store, then logs it to a fresh embedded SQLite store (one parent, R child runs, artifacts) and,
a second time, after nothing changed (the idempotent path a resumed run takes); then, to another fresh store,
in chunks of ``--chunk`` repeats as the pipeline logs them while the other chunks train (each chunk's search
for the children already logged is what grew with the children before the searches became incremental), in
wall and CPU time. Writes reports/benchmarks/tracking_overhead.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from suite.experiment import Experiment
from suite.runner import RunOptions, run_experiment
from suite.store import ResultStore
from suite.tracking import Tracker

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=400)
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--n-jobs", type=int, default=2)
    parser.add_argument("--chunk", type=int, default=16, help="repeats per chunk (the pipeline's: 15-16 of 400)")
    args = parser.parse_args()
    if args.chunk < 1:
        parser.error("--chunk must be at least 1")
    experiment = Experiment.create("bp1", "pinn-greedy", args.repeats, settings={"max_iterations": args.iterations})
    with tempfile.TemporaryDirectory() as folder:
        os.chdir(folder)
        started = time.perf_counter()
        report = run_experiment(experiment, ResultStore(Path(folder) / "results"), RunOptions(n_jobs=args.n_jobs))
        training = time.perf_counter() - started
        started = time.perf_counter()
        tracker = Tracker.connect(f"sqlite:///{folder}/mlflow.db")
        parent = tracker.begin(experiment)
        begin = time.perf_counter() - started
        first = tracker.log(experiment, report.frame, parent)
        started = time.perf_counter()
        second = tracker.log(experiment, report.frame, tracker.begin(experiment))
        again = time.perf_counter() - started
        chunked = Tracker.connect(f"sqlite:///{folder}/chunked.db")
        chunk_parent = chunked.begin(experiment)
        frame = report.frame.sort_values("repeat")
        started, cpu = time.perf_counter(), time.process_time()
        for start in range(0, len(frame), args.chunk):
            chunked.log_children(experiment, frame.iloc[start : start + args.chunk], chunk_parent)
        chunked_s, chunked_cpu = time.perf_counter() - started, time.process_time() - cpu
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "repeats": args.repeats,
        "training_s": training,
        "tracking_begin_s (creates the SQLite schema)": begin,
        "tracking_log_s": first["seconds"],
        "tracking_children_s": first["children_s"],
        "ms_per_child_run": 1000 * first["children_s"] / args.repeats,
        "tracking_relog_s (nothing new)": again,
        "relogged_children": second["children_logged"],
        f"chunked_children_s (chunks of {args.chunk})": chunked_s,
        "chunked_children_cpu_s": chunked_cpu,
        "chunked_ms_cpu_per_child_run": 1000 * chunked_cpu / args.repeats,
    }
    out = ROOT / "reports" / "benchmarks" / "tracking_overhead.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
