"""What a chunk of repeats costs the results store: ``python benchmarks/store_append.py [--rows 256] [--rounds 3]``.

One experiment's ``--rows`` repeats (real rows: a bp1 PINN's records, each with its 57 parameters and its loss
curve) are written in 1, 16 and 256 chunks, two ways interleaved over rounds: ``append`` (``ResultStore.merge``: a
chunk is a file of its own beside the experiment's, folded in once by ``compact`` at the end) and ``rewrite`` (the
store before it: each chunk read the whole file, concatenated and rewrote it, O(chunks x rows)). CPU time of this
process (one thread), the best of the rounds; the last chunk's own cost shows what a late chunk of a large
experiment pays. Writes reports/benchmarks/store_append.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import pandas as pd

from suite.experiment import Experiment
from suite.provenance import machine_description
from suite.runner import run_chunk
from suite.store import ResultStore, _replace_atomically

ROOT = Path(__file__).resolve().parents[1]
CHUNK_COUNTS = (1, 16, 256)


def rewrite_merge(store: ResultStore, experiment: Experiment, rows: pd.DataFrame) -> None:
    """The baseline: the whole file read, the chunk appended, the whole file written again."""
    path = store.path(experiment)
    path.parent.mkdir(parents=True, exist_ok=True)
    current = store.load(experiment) if path.exists() else None
    frame = rows if current is None or current.empty else pd.concat([current, rows], ignore_index=True)
    _replace_atomically(path, frame.drop_duplicates("repeat").sort_values("repeat").reset_index(drop=True))


def timed(way: str, experiment: Experiment, rows: pd.DataFrame, chunks: int) -> tuple[float, float]:
    """(CPU seconds of writing ``rows`` in ``chunks`` chunks, compaction included; the last chunk's own)."""
    size = -(-len(rows) // chunks)
    with tempfile.TemporaryDirectory(prefix="obsbench-append-") as folder:
        store = ResultStore(Path(folder))
        started, last = time.process_time(), 0.0
        for start in range(0, len(rows), size):
            before = time.process_time()
            part = rows.iloc[start : start + size].reset_index(drop=True)
            if way == "append":
                store.merge(experiment, part)
            else:
                rewrite_merge(store, experiment, part)
            last = time.process_time() - before
        if way == "append":
            store.compact(experiment)
        total = time.process_time() - started
        assert len(store.load(experiment)) == len(rows)
    return total, last


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    experiment = Experiment("bp1", "pinn-greedy", args.rows, 0, (("max_iterations", "20"),))
    template = pd.DataFrame(run_chunk(experiment, [0, 1], threads=1))
    rows = pd.concat([template.iloc[[i % 2]] for i in range(args.rows)], ignore_index=True)
    rows["repeat"] = range(args.rows)
    best: dict[tuple[str, int], tuple[float, float]] = {}
    for _ in range(args.rounds):  # interleaved: every variant once per round
        for chunks in CHUNK_COUNTS:
            for way in ("append", "rewrite"):
                total, last = timed(way, experiment, rows, chunks)
                previous = best.get((way, chunks))
                best[(way, chunks)] = (total, last) if previous is None or total < previous[0] else previous
    cases = [
        {"chunks": chunks, "way": way, "cpu_s": round(best[(way, chunks)][0], 4),
         "last_chunk_cpu_s": round(best[(way, chunks)][1], 5),
         "over_append": round(best[(way, chunks)][0] / best[("append", chunks)][0], 2)}
        for chunks in CHUNK_COUNTS for way in ("append", "rewrite")
    ]  # fmt: skip
    record = {"benchmark": "store_append", "machine": machine_description(), "rows": args.rows,
              "rounds": args.rounds, "cases": cases}  # fmt: skip
    out = ROOT / "reports" / "benchmarks"
    (out / "store_append.json").write_text(json.dumps(record, indent=2) + "\n")
    lines = [f"# Store append ({args.rows} repeats of bp1 pinn-greedy; best of {args.rounds} interleaved rounds, CPU)",
             "", f"Machine: {record['machine']}.", "",
             "| chunks | way | CPU s (all, compaction included) | last chunk's CPU s | over append |",
             "|---|---|---|---|---|"]  # fmt: skip
    lines += [f"| {c['chunks']} | {c['way']} | {c['cpu_s']} | {c['last_chunk_cpu_s']} | {c['over_append']} |"
              for c in cases]  # fmt: skip
    (out / "store_append.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
