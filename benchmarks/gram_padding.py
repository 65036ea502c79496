"""Benchmark: the cost of the LM's J^T J product (``torch.bmm`` of [J r]^T with itself) against its row count.

Run on purpose: ``python benchmarks/gram_padding.py [--profile fast] [--suffix NAME]`` (about a minute, one
core). The product is most of a Levenberg-Marquardt iteration (``benchmarks/lm_breakdown.py``), and BLAS
kernels work in register tiles: a row count that is not a multiple of the tile runs edge code. This times the
product for each PINN experiment of the profile at its last stage's shape, (P + 1) x R per network, 16 networks
per call (the kernel's chunk), with the rows padded by zeros to P + 1 + k for k = 0..12; one torch thread, CPU
time, interleaved rounds (medians). It also says whether the padded product's top-left block equals the
unpadded one bit for bit: padding is free of numerical change only if it does (it does not where measured, so
adopting it changes every stored number and needs every store recomputed).

Beside the padded general products it times the symmetric one (BLAS syrk through numpy, one network per call: the
kernel's ``gram_product=syrk``) on the unpadded rows.

With ``--train-seeds N`` (default 8; 0: off) it also trains each experiment's first N repeat seeds whole under each
of ``--train-variants`` (default: gram_row_multiple 1, 12, and gram_product=syrk) in interleaved rounds, one core,
and reports the CPU seconds per repeat and the variants' median errors (they change round-off, not the method).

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
from suite.core import config  # noqa: E402
from suite.core.errors import ConfigError  # noqa: E402
from suite.evaluation import score  # noqa: E402
from suite.experiment import Experiment  # noqa: E402
from suite.pipeline import experiment_for, load_profile  # noqa: E402
from suite.provenance import machine_description  # noqa: E402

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


def parse_variant(text: str) -> dict[str, str]:
    """``gram_product=syrk,gram_row_multiple=1`` -> the settings it overrides."""
    try:
        return config.parse_assignments(text.split(","))
    except ConfigError as error:
        raise SystemExit(f"--train-variants {text!r}: {error}") from None


def training_time(experiment: Experiment, overrides: dict[str, str], seeds: list[int]) -> tuple[float, list[float]]:
    """CPU seconds per repeat of ``experiment``'s solver with ``overrides`` on its settings, and each seed's
    L_inf(T1)."""
    problem = experiment.build()[0]
    solver = build_solver(experiment.solver, {**dict(experiment.settings), **overrides})
    started = time.process_time()
    solutions = solver.solve(problem, seeds)
    seconds = (time.process_time() - started) / len(seeds)
    return seconds, [score(problem, solution)["T1_Linf"] for solution in solutions]


def compare_training(
    profile, variants: dict[str, dict[str, str]], seeds_per_experiment: int, rounds: int
) -> list[dict]:
    """Each PINN experiment's first seeds trained whole under every variant (its name -> the settings it
    overrides) its solver takes, interleaved; the speed-ups are against the first variant it takes. A variant a
    solver refuses (the black-box's finite-difference Jacobian takes no product setting) is left out of that
    experiment with the reason, found before any training."""
    plans = []
    for problem_name in profile.problems:
        for solver_name in profile.network_solvers():
            experiment = experiment_for(profile, problem_name, solver_name)
            taken, refused = {}, {}
            for variant, overrides in variants.items():
                try:
                    build_solver(experiment.solver, {**dict(experiment.settings), **overrides})
                    taken[variant] = overrides
                except ConfigError as error:
                    refused[variant] = str(error)
                    print(f"{experiment.label}: {variant} refused: {error}", flush=True)
            plans.append((experiment, taken, refused))
    rows = []
    for experiment, taken, refused in plans:
        row = {"experiment": experiment.label, "cpu_s_per_repeat": {}, "speedup": {}, "median_T1_Linf": {}}
        row["refused"] = refused
        rows.append(row)
        if not taken:
            continue
        seeds = [experiment.seed(index) for index in range(seeds_per_experiment)]
        times = {variant: [] for variant in taken}
        errors = {}
        for _ in range(rounds):  # interleaved: every variant once per round
            for variant, overrides in taken.items():
                seconds, errors[variant] = training_time(experiment, overrides, seeds)
                times[variant].append(seconds)
        cpu = {variant: float(np.median(values)) for variant, values in times.items()}
        first = next(iter(taken))
        row["cpu_s_per_repeat"] = cpu
        row["speedup"] = {variant: cpu[first] / cpu[variant] for variant in taken}
        row["median_T1_Linf"] = {variant: float(np.median(errors[variant])) for variant in taken}
        print(f"{experiment.label}: " + ", ".join(f"{v} {cpu[v]:.3f}" for v in taken), flush=True)
    return rows


def syrk_time(rows: int, residuals: int, rounds: int, repeats: int) -> list[float]:
    """Microseconds per network of the symmetric product (numpy's BLAS syrk, one network per call, as the
    kernel's gram_product=syrk does), one per round."""
    generator = np.random.default_rng(0)
    jt = generator.standard_normal((CHUNK, rows, residuals))
    gram = np.empty((CHUNK, rows, rows))
    times = []
    for _ in range(rounds):
        started = time.process_time()
        for _ in range(repeats):
            for network in range(CHUNK):
                np.dot(jt[network], jt[network].T, out=gram[network])
        times.append((time.process_time() - started) / repeats / CHUNK * 1e6)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--profile", default="fast")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=200, help="products per round")
    parser.add_argument("--suffix", default="", help="written as gram_padding_<suffix>.*")
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    parser.add_argument("--train-seeds", type=int, default=8, help="seeds per experiment trained whole (0: off)")
    parser.add_argument("--train-rounds", type=int, default=2)
    parser.add_argument(
        "--train-variants",
        nargs="+",
        default=["gram_row_multiple=1", "gram_row_multiple=12", "gram_product=syrk,gram_row_multiple=1"],
        help="settings the training compares (key=value[,key=value] on the experiment's own; speed-ups against "
        "the first)",
    )
    args = parser.parse_args()
    variants = {variant: parse_variant(variant) for variant in args.train_variants}  # refused before any work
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
        symmetric = []
        for _ in range(args.rounds):  # interleaved: every padding once per round, and the symmetric product
            for extra in EXTRA_ROWS:
                timings[extra] += product_time(rows + extra, residuals, 1, args.repeats)
            symmetric += syrk_time(rows, residuals, 1, args.repeats)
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
                "syrk_us_per_network": float(np.median(symmetric)),
            }
        )
        print(f"{rows} x {residuals}: fastest at {rows + best} rows, {medians[0] / medians[best]:.2f}x", flush=True)
    training = compare_training(profile, variants, args.train_seeds, args.train_rounds) if args.train_seeds else []
    report = {
        "machine": machine_description(),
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
        "| shape (P + 1) x R | experiments | unpadded | fastest padding | x faster | same bits | syrk, unpadded |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows_out:
        times = row["us_per_network"]
        lines.append(
            f"| {row['rows']} x {row['residuals']} | {', '.join(row['experiments'])} | {times[str(row['rows'])]:.1f} "
            f"| {row['fastest_rows']} rows: {times[str(row['fastest_rows'])]:.1f} | {row['speedup_at_fastest']:.2f} "
            f"| {'yes' if row['fastest_equals_unpadded_bitwise'] else 'no'} | {row['syrk_us_per_network']:.1f} |"
        )
    lines += ["", "Every padding measured (rows: us per network):", ""]
    for row in rows_out:
        cells = ", ".join(f"{rows}: {value:.0f}" for rows, value in row["us_per_network"].items())
        lines.append(f"- {row['rows']} x {row['residuals']}: {cells}")
    if training:
        variants = args.train_variants
        lines += [
            "",
            f"Whole training, the first {args.train_seeds} repeat seeds of each experiment under each variant of its "
            f"settings (the rest the profile's), one core, CPU s per repeat (x faster than the first variant its "
            f"solver takes) and median Linf(T1), medians of {args.train_rounds} interleaved rounds:",
            "",
            "| experiment | " + " | ".join(variants) + " |",
            "|---|" + "---|" * len(variants),
        ]
        for row in training:
            cells = " | ".join(
                f"{row['cpu_s_per_repeat'][v]:.3f} s ({row['speedup'][v]:.2f}x), {row['median_T1_Linf'][v]:.3g}"
                if v in row["cpu_s_per_repeat"]
                else "refused by the solver"
                for v in variants
            )
            lines.append(f"| {row['experiment']} | {cells} |")
    (args.out / f"gram_padding{suffix}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
