"""What a chunk of repeats costs the results store: ``python -m benchmarks store_append [--rows 256] [--rounds 3]``.

One experiment's ``--rows`` repeats (real rows: a bp1 PINN's records, each with its 57 parameters and its loss
curve) are written in 1, 16 and 256 chunks, two ways interleaved over rounds: ``append`` (``ResultStore.merge``: a
chunk is a file of its own beside the experiment's, folded in once by ``compact`` at the end) and ``rewrite`` (the
store before it: each chunk read the whole file, concatenated and rewrote it, O(chunks x rows)). CPU time of this
process (one thread), the best of the rounds; the last chunk's own cost shows what a late chunk of a large
experiment pays.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import pandas as pd

from benchmarks.harness import RECORDS, Record, command_line, interleaved
from suite.experiment import Experiment
from suite.runner import run_chunk
from suite.store import ResultStore, _replace_atomically

CHUNK_COUNTS = (1, 16, 256)


def rewrite_merge(store: ResultStore, experiment: Experiment, rows: pd.DataFrame) -> None:
    """The baseline: the whole file read, the chunk appended, the whole file written again."""
    path = store.path(experiment)
    path.parent.mkdir(parents=True, exist_ok=True)
    current = store.load(experiment) if path.exists() else None
    frame = rows if current is None or current.empty else pd.concat([current, rows], ignore_index=True)
    _replace_atomically(path, frame.drop_duplicates("repeat").sort_values("repeat").reset_index(drop=True))


def write(way: str, experiment: Experiment, rows: pd.DataFrame, chunks: int) -> float:
    """``rows`` written in ``chunks`` chunks into a fresh store (compacted at the end where appended); the CPU
    seconds of the last chunk's own write."""
    size = -(-len(rows) // chunks)
    with tempfile.TemporaryDirectory(prefix="obsbench-append-") as folder:
        store, last = ResultStore(Path(folder)), 0.0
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
        if len(store.load(experiment)) != len(rows):
            raise SystemExit(f"{way} in {chunks} chunks lost rows")
    return last


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=RECORDS)
    args = parser.parse_args()
    experiment = Experiment("bp1", "pinn-greedy", args.rows, 0, (("max_iterations", "20"),))
    template = pd.DataFrame(run_chunk(experiment, [0, 1], threads=1))
    rows = pd.concat([template.iloc[[i % 2]] for i in range(args.rows)], ignore_index=True)
    rows["repeat"] = range(args.rows)
    last_chunk: dict[str, list[float]] = {}

    def variant(way: str, chunks: int):
        def run() -> None:
            last_chunk.setdefault(f"{way}, {chunks}", []).append(write(way, experiment, rows, chunks))

        return run

    variants = {f"{way}, {chunks}": variant(way, chunks) for chunks in CHUNK_COUNTS for way in ("append", "rewrite")}
    seconds = interleaved(variants, args.rounds, clock=time.process_time)
    best = {name: min(values) for name, values in seconds.items()}
    cases = [
        {"chunks": chunks, "way": way, "cpu_s": round(best[f"{way}, {chunks}"], 4),
         "last_chunk_cpu_s": round(min(last_chunk[f"{way}, {chunks}"]), 5),
         "over_append": round(best[f"{way}, {chunks}"] / best[f"append, {chunks}"], 2)}
        for chunks in CHUNK_COUNTS for way in ("append", "rewrite")
    ]  # fmt: skip
    lines = ["| chunks | way | CPU s (all, compaction included) | last chunk's CPU s | over append |",
             "|---|---|---|---|---|"]  # fmt: skip
    lines += [f"| {c['chunks']} | {c['way']} | {c['cpu_s']} | {c['last_chunk_cpu_s']} | {c['over_append']} |"
              for c in cases]  # fmt: skip
    Record(
        "store_append",
        f"Store append ({args.rows} repeats of bp1 pinn-greedy)",
        command_line("store_append"),
        f"CPU seconds of this process (one thread), the best of {args.rounds} interleaved rounds; the last chunk's "
        "own write the least over the rounds.",
        {"rows": args.rows, "rounds": args.rounds, "cases": cases},
    ).write(lines, args.out)


if __name__ == "__main__":
    main()
