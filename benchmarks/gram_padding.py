"""Benchmark: the cost of the LM's J^T J product (``torch.bmm`` of [J r]^T with itself) against its row count.

Run on purpose: ``python benchmarks/gram_padding.py [--profile fast] [--suffix NAME]`` (about a minute, one
core). The product is most of a Levenberg-Marquardt iteration (``benchmarks/lm_breakdown.py``), and BLAS
kernels work in register tiles: a row count that is not a multiple of the tile runs edge code. This times the
product for each PINN experiment of the profile at its last stage's shape, (P + 1) x R per network, 16 networks
per call (the kernel's chunk), with the rows padded by zeros to P + 1 + k for k = 0..12; one torch thread, CPU
time, interleaved rounds (medians). It also says whether the padded product's top-left block equals the
unpadded one bit for bit: padding is free of numerical change only if it does (it does not where measured, so
adopting it changes every stored number and needs every store recomputed).

With ``--train-seeds N`` (default 8; 0: off) it also trains each experiment's first N repeat seeds whole, with
``gram_row_multiple`` 1 and ``--multiple`` (default 12) in interleaved rounds, one core each, and reports the
CPU seconds per repeat and the two variants' median errors (the padding changes round-off, not the method).

Writes reports/benchmarks/gram_padding[_<suffix>].{json,md}.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_variable] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from solvers import build_solver  # noqa: E402
from solvers.pinn import PinnSolver  # noqa: E402
from solvers.pinn_kernel import CHUNK  # noqa: E402
from suite.evaluation import score  # noqa: E402
from suite.experiment import Experiment  # noqa: E402
from suite.pipeline import experiment_for, load_profile  # noqa: E402
from suite.provenance import numeric_platform  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
EXTRA_ROWS = range(13)


def shape_of(problem, solver: PinnSolver) -> tuple[int, int]:
    """(P + 1, R) of the solver's product at its last stage on ``problem``."""
    stage = solver.build_stage(problem, solver.stages_for(problem)[-1])
    n = problem.n
    return solver.architecture(problem).parameter_count + 1, n * stage.points + n + n * n


def product_time(rows: int, residuals: int, rounds: int, repeats: int) -> list[float]:
    """Microseconds per network of the product with ``rows`` rows, one per round."""
    generator = np.random.default_rng(0)
    jt = torch.as_tensor(generator.standard_normal((CHUNK, rows, residuals)))
    gram = torch.empty(CHUNK, rows, rows, dtype=torch.float64)
    times = []
    for _ in range(rounds):
        torch.bmm(jt, jt.transpose(1, 2), out=gram)
        started = time.process_time()
        for _ in range(repeats):
            torch.bmm(jt, jt.transpose(1, 2), out=gram)
        times.append((time.process_time() - started) / repeats / CHUNK * 1e6)
    return times


def same_bits(rows: int, residuals: int, extra: int) -> bool:
    generator = np.random.default_rng(1)
    jt = torch.as_tensor(generator.standard_normal((CHUNK, rows, residuals)))
    padded = torch.zeros(CHUNK, rows + extra, residuals, dtype=torch.float64)
    padded[:, :rows] = jt
    plain = torch.bmm(jt, jt.transpose(1, 2))
    return bool(torch.equal(torch.bmm(padded, padded.transpose(1, 2))[:, :rows, :rows], plain))


def training_time(experiment: Experiment, multiple: int, seeds: list[int]) -> tuple[float, list[float]]:
    """CPU seconds per repeat of ``experiment``'s solver with ``gram_row_multiple`` set, and each seed's
    L_inf(T1)."""
    problem = experiment.build()[0]
    settings = {**dict(experiment.settings), "gram_row_multiple": str(multiple)}
    solver = build_solver(experiment.solver, settings)
    started = time.process_time()
    solutions = solver.solve(problem, seeds)
    seconds = (time.process_time() - started) / len(seeds)
    return seconds, [score(problem, solution)["T1_Linf"] for solution in solutions]


def compare_training(profile, multiple: int, seeds_per_experiment: int, rounds: int) -> list[dict]:
    rows = []
    for problem_name in profile.problems:
        for solver_name in profile.network_solvers():
            experiment = experiment_for(profile, problem_name, solver_name)
            seeds = [experiment.seed(index) for index in range(seeds_per_experiment)]
            times = {1: [], multiple: []}
            errors = {}
            for _ in range(rounds):  # interleaved: both variants once per round
                for variant in times:
                    seconds, errors[variant] = training_time(experiment, variant, seeds)
                    times[variant].append(seconds)
            plain, padded = float(np.median(times[1])), float(np.median(times[multiple]))
            rows.append(
                {
                    "experiment": experiment.label,
                    "cpu_s_per_repeat": {"1": plain, str(multiple): padded},
                    "speedup": plain / padded,
                    "median_T1_Linf": {
                        "1": float(np.median(errors[1])),
                        str(multiple): float(np.median(errors[multiple])),
                    },
                }
            )
            print(
                f"{experiment.label}: {plain:.3f} -> {padded:.3f} CPU s per repeat ({plain / padded:.2f}x)", flush=True
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--profile", default="fast")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=200, help="products per round")
    parser.add_argument("--suffix", default="", help="written as gram_padding_<suffix>.*")
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    parser.add_argument("--train-seeds", type=int, default=8, help="seeds per experiment trained whole (0: off)")
    parser.add_argument("--train-rounds", type=int, default=2)
    parser.add_argument("--multiple", type=int, default=12, help="the gram_row_multiple the training compares")
    args = parser.parse_args()
    torch.set_num_threads(1)
    profile = load_profile(name=args.profile)
    shapes: dict[tuple[int, int], list[str]] = {}
    for problem_name in profile.problems:
        for solver_name in profile.network_solvers():
            problem, solver = experiment_for(profile, problem_name, solver_name).build()
            shapes.setdefault(shape_of(problem, solver), []).append(f"{problem_name} {solver_name}")
    rows_out = []
    for (rows, residuals), users in sorted(shapes.items()):
        timings = {extra: [] for extra in EXTRA_ROWS}
        for _ in range(args.rounds):  # interleaved: every padding once per round
            for extra in EXTRA_ROWS:
                timings[extra] += product_time(rows + extra, residuals, 1, args.repeats)
        medians = {extra: float(np.median(values)) for extra, values in timings.items()}
        best = min(medians, key=medians.get)
        rows_out.append(
            {
                "experiments": users,
                "rows": rows,
                "residuals": residuals,
                "us_per_network": {str(rows + extra): value for extra, value in zip(EXTRA_ROWS, medians.values())},
                "fastest_rows": rows + best,
                "speedup_at_fastest": medians[0] / medians[best],
                "fastest_equals_unpadded_bitwise": same_bits(rows, residuals, best) if best else True,
            }
        )
        print(f"{rows} x {residuals}: fastest at {rows + best} rows, {medians[0] / medians[best]:.2f}x", flush=True)
    training = compare_training(profile, args.multiple, args.train_seeds, args.train_rounds) if args.train_seeds else []
    report = {
        "machine": f"{os.cpu_count()} cores, {numeric_platform()}",
        "profile": args.profile,
        "shapes": rows_out,
        "training": training,
    }
    suffix = f"_{args.suffix}" if args.suffix else ""
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"gram_padding{suffix}.json").write_text(json.dumps(report, indent=2) + "\n")
    lines = [
        "# The J^T J product against its row count (zero rows padded)",
        "",
        f"`python benchmarks/gram_padding.py --profile {args.profile}`; {report['machine']}; one thread, CPU time, "
        f"{CHUNK} networks per call, medians of {args.rounds} interleaved rounds. Microseconds per network.",
        "",
        "| shape (P + 1) x R | experiments | unpadded | fastest padding | x faster | same bits |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows_out:
        times = row["us_per_network"]
        lines.append(
            f"| {row['rows']} x {row['residuals']} | {', '.join(row['experiments'])} | {times[str(row['rows'])]:.1f} "
            f"| {row['fastest_rows']} rows: {times[str(row['fastest_rows'])]:.1f} | {row['speedup_at_fastest']:.2f} "
            f"| {'yes' if row['fastest_equals_unpadded_bitwise'] else 'no'} |"
        )
    lines += ["", "Every padding measured (rows: us per network):", ""]
    for row in rows_out:
        cells = ", ".join(f"{rows}: {value:.0f}" for rows, value in row["us_per_network"].items())
        lines.append(f"- {row['rows']} x {row['residuals']}: {cells}")
    if training:
        lines += [
            "",
            f"Whole training, the first {args.train_seeds} repeat seeds of each experiment, gram_row_multiple 1 "
            f"against {args.multiple} (the rest of the experiment's settings the profile's), one core, CPU s per "
            f"repeat, medians of {args.train_rounds} interleaved rounds:",
            "",
            f"| experiment | 1 | {args.multiple} | x faster | median Linf(T1), 1 | median Linf(T1), {args.multiple} |",
            "|---|---|---|---|---|---|",
        ]
        for row in training:
            cpu, error = row["cpu_s_per_repeat"], row["median_T1_Linf"]
            lines.append(
                f"| {row['experiment']} | {cpu['1']:.3f} | {cpu[str(args.multiple)]:.3f} | {row['speedup']:.2f} "
                f"| {error['1']:.3g} | {error[str(args.multiple)]:.3g} |"
            )
    (args.out / f"gram_padding{suffix}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
