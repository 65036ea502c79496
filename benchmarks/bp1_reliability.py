"""Benchmark: why a fifth or more of bp1's greedy seeds miss, and whether any setting or selection rule fixes it.

Run on purpose: ``python benchmarks/bp1_reliability.py [--seeds 32]`` (about 5 minutes on 2 cores). The
`fast` profile's bp1 greedy PINN (fixed linear part, Lobatto grid, 400 LM iterations per stage) is trained
over the same seeds

1. with one setting changed at a time (the table: median, 95th percentile and the share of seeds with
   Linf(T1) > 0.05, a cut between the two modes of the error);
2. stopped after the stages ending at a = -0.2, -0.4, -0.45 and the full schedule, each scored on its own
   domain [a, 0]^2: whether a missed seed goes wrong early or late;
3. with selection rules that need no closed form, each picking one of 4 consecutive seeds: the final
   training loss, the RMS and the max of the PINN residual on a 61 x 61 grid of the domain, the geometric
   mean of the first 4 stage losses (the rule of the `candidates` option, which applies it inside a repeat).

Writes reports/benchmarks/bp1_reliability.json and .md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

ROOT = Path(__file__).resolve().parents[1]
FAST = {"fixed_linear": "true", "train_grid": "lobatto", "max_iterations": "400"}
MISS = 0.05
VARIANTS = {
    "fast profile (fixed linear, Lobatto, 400 it/stage)": {},
    "600 iterations per stage": {"max_iterations": "600"},
    "20 training points per axis": {"train_points": "20"},
    "equation also at the images Phi(x_i)": {"extra_image_points": "true"},
    "anchor to the previous stage, weight 1": {"anchor_weight": "1"},
    "w_origin = w_jacobian = 10": {"w_origin": "10", "w_jacobian": "10"},
    "normal initialisation": {"init": "normal"},
    "tanh activation": {"activation": "tanh"},
    "2 candidates per repeat, chosen after stage 4": {"candidates": "2", "choose_after": "4"},
    "4 candidates per repeat, chosen after stage 4": {"candidates": "4", "choose_after": "4"},
    "8 stages instead of 18, 800 it/stage": {
        "schedule": "-0.1,-0.2,-0.3,-0.4,-0.45,-0.48,-0.49,-0.495",
        "max_iterations": "800",
    },
}
STAGE_ENDS = (-0.2, -0.4, -0.45, -0.495)


def train(options: dict, seeds: list[int], end: float | None = None) -> list[dict]:
    import torch

    from problems import get_problem
    from solvers import build_solver
    from suite.evaluation import score

    torch.set_num_threads(1)
    problem = get_problem("bp1")
    if end is not None:
        schedule = tuple(a for a in problem.greedy_schedule if a >= end)
        problem = dataclasses.replace(problem, domain_lower=end, greedy_schedule=schedule)
        options = {**options, "schedule": ",".join(map(str, schedule))}
    started = time.process_time()
    solutions = build_solver("pinn-greedy", options).solve(problem, seeds)
    cpu_per_seed = (time.process_time() - started) / len(seeds)
    axis = np.linspace(problem.box.lower[0], 0.0, 61)
    dense = np.stack(np.meshgrid(axis, axis), axis=-1).reshape(-1, 2)
    rows = []
    for solution in solutions:
        T_hat = solution.T_hat
        residual = T_hat(problem.step(dense)) - T_hat(dense) @ problem.A.T - problem.injection(problem.output(dense))
        rows.append(
            {
                "seed": solution.seed,
                "T1_Linf": score(problem, solution)["T1_Linf"],
                "loss": float(solution.stats["loss"]),
                "dense_residual_rms": float(np.sqrt(np.mean(residual**2))),
                "dense_residual_max": float(np.abs(residual).max()),
                "first_4_stages_log_loss": float(np.mean(np.log([s["loss"] for s in solution.stats["stages"][:4]]))),
                "cpu_seconds": cpu_per_seed,
            }
        )
    return rows


def run_split(options: dict, seeds: list[int], n_jobs: int, end: float | None = None) -> list[dict]:
    parts = Parallel(n_jobs=n_jobs)(delayed(train)(options, seeds[i::n_jobs], end) for i in range(n_jobs))
    by_seed = {row["seed"]: row for part in parts for row in part}
    return [by_seed[seed] for seed in seeds]


def summary(errors: np.ndarray) -> dict:
    return {
        "median": float(np.median(errors)),
        "p95": float(np.percentile(errors, 95)),
        "missed_share": float(np.mean(errors > MISS)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=32)
    parser.add_argument("--n-jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    args = parser.parse_args()
    from suite.core.seeds import repeat_seeds

    seeds = [int(s) for s in repeat_seeds(0, "bp1", "reliability", args.seeds)]
    report: dict = {"seeds": args.seeds, "miss_threshold_T1_Linf": MISS, "variants": {}, "stages": {}, "selection": {}}
    fast_rows = None
    for name, change in VARIANTS.items():
        rows = run_split({**FAST, **change}, seeds, args.n_jobs)
        fast_rows = fast_rows or rows
        report["variants"][name] = {
            **summary(np.array([row["T1_Linf"] for row in rows])),
            "cpu_seconds_per_seed": float(np.mean([row["cpu_seconds"] for row in rows])),
        }
        print(name, report["variants"][name], flush=True)
    for end in STAGE_ENDS[:-1]:
        rows = run_split(FAST, seeds, args.n_jobs, end)
        report["stages"][str(end)] = [row["T1_Linf"] for row in rows]
        report["stages"][f"{end} loss"] = [row["loss"] for row in rows]
    report["stages"][str(STAGE_ENDS[-1])] = [row["T1_Linf"] for row in fast_rows]
    report["stages"][f"{STAGE_ENDS[-1]} loss"] = [row["loss"] for row in fast_rows]
    errors = np.array([row["T1_Linf"] for row in fast_rows])
    for key in ("loss", "dense_residual_rms", "dense_residual_max", "first_4_stages_log_loss"):
        criterion = np.array([row[key] for row in fast_rows])
        criterion = np.exp(criterion) if key.endswith("log_loss") else criterion
        groups = len(errors) // 4
        chosen = criterion[: 4 * groups].reshape(groups, 4).argmin(axis=1)
        picked = errors[: 4 * groups].reshape(groups, 4)[np.arange(groups), chosen]
        report["selection"][key] = {
            "log_correlation_with_T1_Linf": float(np.corrcoef(np.log(criterion), np.log(errors))[0, 1]),
            **summary(picked),
        }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bp1_reliability.json").write_text(json.dumps(report, indent=2))
    paper_median = json.loads((ROOT / "reference" / "paper_tables.json").read_text())["problems"]["bp1"]["pinn_greedy"][
        "T1"
    ]["Linf"][0]
    lines = [
        "# bp1 greedy PINN: how often a seed misses, and what does not fix it",
        "",
        f"`python benchmarks/bp1_reliability.py --seeds {args.seeds}`; the same {args.seeds} seeds throughout; "
        f"a seed misses when Linf(T1) > {MISS} on the 20x20 Chebyshev test grid (the paper's greedy median: "
        f"{paper_median}).",
        "",
        "## One setting changed from the fast profile",
        "",
        "| setting | Linf(T1) median | 95th percentile | repeats missed | CPU s per repeat |",
        "|---|---|---|---|---|",
    ]
    for name, row in report["variants"].items():
        lines.append(
            f"| {name} | {row['median']:.3g} | {row['p95']:.3g} | {row['missed_share']:.0%} | "
            f"{row['cpu_seconds_per_seed']:.2f} |"
        )
    lines += [
        "",
        "## When a missed seed goes wrong: Linf(T1) on [a, 0]^2 after the stage ending at a",
        "",
        "| seed | " + " | ".join(f"a = {end}" for end in STAGE_ENDS) + " |",
        "|---|" + "---|" * len(STAGE_ENDS),
    ]
    for index in range(len(seeds)):
        cells = [f"{report['stages'][str(end)][index]:.1e}" for end in STAGE_ENDS]
        lines.append(f"| {index} | " + " | ".join(cells) + " |")
    correlations = [
        float(np.corrcoef(np.log(report["stages"][f"{end} loss"]), np.log(report["stages"][str(end)]))[0, 1])
        for end in STAGE_ENDS
    ]
    lines += [
        "| log-correlation of loss and error | " + " | ".join(f"{c:.2f}" for c in correlations) + " |",
        "",
        "## Choosing one of 4 seeds without the closed form",
        "",
        "| criterion | log-correlation with Linf(T1) | chosen: median | 95th percentile | missed |",
        "|---|---|---|---|---|",
    ]
    for key, row in report["selection"].items():
        lines.append(
            f"| {key.replace('_', ' ')} | {row['log_correlation_with_T1_Linf']:.2f} | {row['median']:.3g} | "
            f"{row['p95']:.3g} | {row['missed_share']:.0%} |"
        )
    lines.append("")
    (args.out / "bp1_reliability.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
