"""Benchmark: a whole PINN solve's CPU time per seed-iteration against the batch it runs in.

Run on purpose: ``python benchmarks/batch_size_cost.py`` (a few minutes on one core). The runner splits an
experiment's repeats into chunks, and each chunk trains as one batch; a seed's numbers do not depend on its batch
(tests/test_pinn.py), so the chunk size is a free choice of speed. This measures what it costs: the paper
profile's greedy schedule (all stages, ``--iterations`` LM iterations per stage) on ``--seeds`` seeds, trained as
batches of each size, one torch thread, CPU time (``time.process_time``), interleaved rounds (every size once
per round; the table gives the median over rounds). Everything a chunk does is inside the timing: the stages'
grids and Phi images, the kernel, the LM's Python loop.

Writes reports/benchmarks/batch_size_cost.json and .md.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_variable] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from problems import get_problem  # noqa: E402
from solvers import build_solver  # noqa: E402
from suite.core.seeds import repeat_seeds  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--problem", default="bp2")
    parser.add_argument("--sizes", default="8,16,25,32,50,64")
    parser.add_argument("--seeds", type=int, default=200, help="seeds per size (a multiple of every size is best)")
    parser.add_argument("--iterations", type=int, default=100, help="LM iterations per stage")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    args = parser.parse_args()
    torch.set_num_threads(1)
    sizes = [int(s) for s in args.sizes.split(",")]
    problem = get_problem(args.problem)
    seeds = repeat_seeds(0, args.problem, "pinn-greedy", args.seeds)
    times: dict[int, list[float]] = {size: [] for size in sizes}
    iterations: dict[int, int] = {}
    parameters: dict[int, np.ndarray] = {}
    build_solver("pinn-greedy", {"max_iterations": 2, "batch_size": 4}).solve(problem, seeds[:4])  # compile, warm
    for round_index in range(args.rounds):
        for size in sizes:
            solver = build_solver("pinn-greedy", {"max_iterations": args.iterations, "batch_size": size})
            started = time.process_time()
            solutions = solver.solve(problem, seeds)
            times[size].append(time.process_time() - started)
            iterations[size] = sum(int(s.stats["iterations"]) for s in solutions)
            parameters[size] = np.stack([s.parameters for s in solutions])
            print(f"round {round_index + 1}: batch {size}: {times[size][-1]:.1f} s CPU", flush=True)
    reference = parameters[sizes[0]]
    rows = []
    for size in sizes:
        median = float(np.median(times[size]))
        rows.append(
            {
                "batch": size,
                "cpu_s": median,
                "core_ms_per_seed_iteration": 1e3 * median / iterations[size],
                f"same_parameters_as_batch_{sizes[0]}": bool(np.array_equal(parameters[size], reference)),
            }
        )
    base = rows[[row["batch"] for row in rows].index(16)] if 16 in sizes else rows[0]
    for row in rows:
        row["relative_to_16"] = row["cpu_s"] / base["cpu_s"]
    record = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}",
        "problem": args.problem,
        "seeds": args.seeds,
        "iterations_per_stage": args.iterations,
        "stages": len(build_solver("pinn-greedy", {}).stages_for(problem)),
        "rounds": args.rounds,
        "rows": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "batch_size_cost.json").write_text(json.dumps(record, indent=2) + "\n")
    lines = [
        f"# A whole greedy solve's CPU time against its batch size ({args.problem}, {args.seeds} seeds, "
        f"{record['stages']} stages x {args.iterations} LM iterations, one thread, median of {args.rounds} "
        f"interleaved rounds; {record['machine']})",
        "",
        "| batch | CPU s | core-ms per seed-iteration | relative to batch 16 | parameters bit for bit |",
        "|---|---|---|---|---|",
    ]
    for row in rows:
        same = row[f"same_parameters_as_batch_{sizes[0]}"]
        lines.append(
            f"| {row['batch']} | {row['cpu_s']:.1f} | {row['core_ms_per_seed_iteration']:.4f} | "
            f"{row['relative_to_16']:.3f} | {'yes' if same else 'NO'} |"
        )
    (args.out / "batch_size_cost.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
