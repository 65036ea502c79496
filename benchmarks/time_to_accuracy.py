"""Benchmark: time to accuracy of greedy PINN training, the measurement the `fast` profile's budgets come from.

Run on purpose: ``python benchmarks/time_to_accuracy.py [--seeds 16] [--budgets 100,200,300,400,600]`` (a few
minutes on 2 cores). For bp1 and bp2, pinn-greedy with the `fast` profile's options (fixed linear part,
Chebyshev-Lobatto training grid, the paper's schedule) is trained at each budget of LM iterations per stage
over the same seeds; each network is scored on the paper's 20x20 Chebyshev test grid. Reported per budget:
the median and the 5th/95th percentiles of Linf(T1) and Linf(T2), and the CPU seconds per seed (one torch
thread per worker, 2 workers), beside the paper's greedy median and a tenth of it.

Writes reports/benchmarks/time_to_accuracy.json, .md and .png.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

ROOT = Path(__file__).resolve().parents[1]
OPTIONS = {"fixed_linear": "true", "train_grid": "lobatto"}


def train(problem_name: str, budget: int, seeds: list[int]) -> dict:
    import torch

    from problems import get_problem
    from solvers import build_solver
    from suite.evaluation import score

    torch.set_num_threads(1)
    problem = get_problem(problem_name)
    solver = build_solver("pinn-greedy", {**OPTIONS, "max_iterations": str(budget)})
    started = time.process_time()
    solutions = solver.solve(problem, seeds)
    seconds = time.process_time() - started
    scores = [score(problem, solution) for solution in solutions]
    return {
        "T1_Linf": [s["T1_Linf"] for s in scores],
        "T2_Linf": [s["T2_Linf"] for s in scores],
        "loss": [solution.stats["loss"] for solution in solutions],
        "cpu_seconds": seconds,
        "seeds": len(seeds),
    }


def plot(report: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(2, 2, figsize=(10, 7), sharey="row")
    for column, problem in enumerate(report["problems"]):
        rows = report["problems"][problem]
        budgets = [row["iterations_per_stage"] for row in rows]
        seconds = [row["cpu_seconds_per_seed"] for row in rows]
        for line, component in enumerate(("T1", "T2")):
            axis = axes[line, column]
            key = f"{component}_Linf"
            median = [row[key]["median"] for row in rows]
            low = [row[key]["p5"] for row in rows]
            high = [row[key]["p95"] for row in rows]
            axis.fill_between(budgets, low, high, alpha=0.25, label="5th-95th percentile")
            axis.plot(budgets, median, "o-", label="median")
            paper = report["paper_median"][problem][key]
            axis.axhline(paper, color="k", ls="--", lw=1, label="paper's greedy median")
            axis.axhline(paper / 10, color="k", ls=":", lw=1, label="paper / 10")
            axis.set(
                yscale="log", xlabel="LM iterations per stage", title=f"{problem}: $L_\\infty$ error of {component}"
            )
            if column == 0:
                axis.set_ylabel(f"$L_\\infty(\\hat T_{component[1]} - T_{component[1]})$")
            top = axis.secondary_xaxis(
                "top",
                functions=(
                    lambda b, x=tuple(budgets), y=tuple(seconds): np.interp(b, x, y),
                    lambda t, x=tuple(budgets), y=tuple(seconds): np.interp(t, y, x),
                ),
            )
            if line == 0:
                top.set_xlabel("CPU seconds per seed")
            if line == 0 and column == 0:
                axis.legend(fontsize=7)
    figure.suptitle(report["protocol"], fontsize=8)
    figure.tight_layout()
    figure.savefig(out / "time_to_accuracy.png", dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--budgets", default="100,200,300,400,600")
    parser.add_argument("--n-jobs", type=int, default=2)
    parser.add_argument("--plot-only", action="store_true")
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    args = parser.parse_args()
    if args.plot_only:
        plot(json.loads((args.out / "time_to_accuracy.json").read_text()), args.out)
        return
    from suite.core.seeds import repeat_seeds

    budgets = [int(b) for b in args.budgets.split(",")]
    paper = json.loads((ROOT / "reference" / "paper_tables.json").read_text())["problems"]
    report = {
        "protocol": f"pinn-greedy, fixed_linear=true, train_grid=lobatto, the paper's schedule; {args.seeds} seeds "
        f"per budget (the same seeds); CPU time per seed at one torch thread",
        "paper_median": {},
        "problems": {},
    }
    for problem in ("bp1", "bp2"):
        seeds = repeat_seeds(0, problem, "time-to-accuracy", args.seeds)
        halves = [seeds[i :: args.n_jobs] for i in range(args.n_jobs)]
        jobs = [(budget, half) for budget in budgets for half in halves]
        outputs = Parallel(n_jobs=args.n_jobs)(delayed(train)(problem, budget, half) for budget, half in jobs)
        rows = []
        for budget in budgets:
            parts = [out for (b, _), out in zip(jobs, outputs) if b == budget]
            row = {"iterations_per_stage": budget}
            for key in ("T1_Linf", "T2_Linf"):
                values = np.concatenate([part[key] for part in parts])
                row[key] = {
                    "median": float(np.median(values)),
                    "p5": float(np.percentile(values, 5)),
                    "p95": float(np.percentile(values, 95)),
                }
            row["cpu_seconds_per_seed"] = sum(p["cpu_seconds"] for p in parts) / sum(p["seeds"] for p in parts)
            rows.append(row)
            print(problem, row, flush=True)
        report["problems"][problem] = rows
        report["paper_median"][problem] = {
            f"{c}_Linf": paper[problem]["pinn_greedy"][c]["Linf"][0] for c in ("T1", "T2")
        }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "time_to_accuracy.json").write_text(json.dumps(report, indent=2))
    lines = ["# Time to accuracy: greedy PINN (fixed linear part, Lobatto grid)", "", report["protocol"] + ".", ""]
    for problem, rows in report["problems"].items():
        medians = report["paper_median"][problem]
        lines += [
            f"## {problem} (paper's greedy median: Linf(T1) {medians['T1_Linf']}, Linf(T2) {medians['T2_Linf']})",
            "",
            "| iterations per stage | CPU s per seed | Linf(T1) median (p5, p95) | x below paper | "
            "Linf(T2) median (p5, p95) | x below paper |",
            "|---|---|---|---|---|---|",
        ]
        for row in rows:
            cells = []
            for key in ("T1_Linf", "T2_Linf"):
                value = row[key]
                cells += [
                    f"{value['median']:.3g} ({value['p5']:.3g}, {value['p95']:.3g})",
                    f"{medians[key] / value['median']:.0f}",
                ]
            lines.append(
                f"| {row['iterations_per_stage']} | {row['cpu_seconds_per_seed']:.2f} | " + " | ".join(cells) + " |"
            )
        lines.append("")
    (args.out / "time_to_accuracy.md").write_text("\n".join(lines))
    print("\n".join(lines))
    plot(report, args.out)


if __name__ == "__main__":
    main()
