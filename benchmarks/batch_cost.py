"""A greedy PINN solve's CPU per seed-iteration against the batch it trains in (the cluster projection's input).

``python -m benchmarks batch_cost [--problem bp2] [--sizes 1,2,4,16] [--seeds 16] [--iterations 100]``: the
paper profile's greedy schedule (every stage, ``--iterations`` LM iterations each) on the same seeds trained in
batches of each size, one thread, interleaved rounds, CPU seconds of this process; every size gives the same
parameters bit for bit (checked). The runner's chunk is a batch, and on many workers the chunks get small.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from benchmarks.harness import RECORDS, Record, command_line, interleaved, median
from problems import get_problem
from solvers import build_solver
from solvers.pinn import single_threaded
from suite.core.seeds import repeat_seeds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--problem", default="bp2")
    parser.add_argument("--sizes", default="1,2,4,16")
    parser.add_argument("--seeds", type=int, default=16, help="seeds per size (a multiple of every size)")
    parser.add_argument("--iterations", type=int, default=100, help="LM iterations per stage")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RECORDS)
    args = parser.parse_args()
    sizes = [int(size) for size in args.sizes.split(",")]
    problem = get_problem(args.problem)
    seeds = repeat_seeds(0, args.problem, "pinn-greedy", args.seeds)
    solved: dict[int, list] = {}

    def variant(size: int):
        solver = build_solver("pinn-greedy", {"max_iterations": str(args.iterations), "batch_size": str(size)})

        def run() -> None:
            with single_threaded():
                solved[size] = solver.solve(problem, seeds)

        return run

    variant(1)()  # compiled and warm before any timing
    cpu = interleaved({size: variant(size) for size in sizes}, args.rounds)
    iterations = {size: sum(int(s.stats["iterations"]) for s in solved[size]) for size in sizes}
    reference = np.stack([s.parameters for s in solved[sizes[-1]]])
    same = all(np.array_equal(np.stack([s.parameters for s in solved[size]]), reference) for size in sizes)
    per = {size: 1e3 * median(cpu[size]) / iterations[size] for size in sizes}
    base = per[16] if 16 in per else per[sizes[-1]]
    rows = [{"batch": size, "cpu_s": cpu[size], "core_ms_per_seed_iteration": per[size],
             "relative_to_16": per[size] / base} for size in sizes]  # fmt: skip

    Record(
        "batch_cost",
        "A greedy PINN solve's CPU time against its batch size",
        command_line("batch_cost"),
        f"{args.problem}, {args.seeds} seeds, every greedy stage at {args.iterations} LM iterations, one thread, "
        f"{args.rounds} interleaved rounds (medians); parameters bit for bit the same at every size: {same}.",
        {"problem": args.problem, "iterations_per_stage": args.iterations, "rows": rows, "same_bits": same},
    ).write(
        [
            "| batch | core-ms per seed-iteration | relative to batch 16 |",
            "|---|---|---|",
            *(f"| {r['batch']} | {r['core_ms_per_seed_iteration']:.4f} | {r['relative_to_16']:.3f} |" for r in rows),
        ],
        args.out,
    )


if __name__ == "__main__":
    main()
