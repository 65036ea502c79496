"""Benchmark: restarts chosen by training loss (the greedy PINN's `candidates` option) against bimodal seeds.

Run on purpose: ``python benchmarks/greedy_candidates.py [--seeds 64] [--problems bp1,bp2] [--only TEXT]``
(about 30 minutes on 2 cores; a run of some problems, or of the variants whose names contain ``--only``, keeps
the other committed rows). Each variant trains the greedy PINN over the first N repeat seeds of the fast
profile's experiment (the seeds its store holds, `suite.core.seeds.repeat_seeds`), with the fast profile's
settings (fixed linear part, Chebyshev-Lobatto nodes) and one change (candidates, longer first stages or
shorter late ones: ``stage_iterations``; fewer, coarser stages: ``schedule``). Reported
per variant: the median and 95th percentile of every cell of the paper's table, the largest share of seeds
above the paper's greedy median in any cell (goal 3 of issue 15 needs it below 5%: every 95th percentile
below the paper's median), the largest ratio of a median to the paper's (goal 3 needs <= 0.1), and the CPU
seconds per repeat (process time of the training, summed over workers).

Writes reports/benchmarks/greedy_candidates.json and .md.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

from suite.provenance import numeric_platform

ROOT = Path(__file__).resolve().parents[1]
FAST = {"fixed_linear": "true", "train_grid": "lobatto"}


def _candidates(iterations: str, candidates: int, choose_after: int) -> dict:
    return {"max_iterations": iterations, "candidates": str(candidates), "choose_after": str(choose_after)}


FIRST_FOUR = "400,400,400,400"
# bp1's fast-profile collocation (params.yaml), beside which its coarser schedules are measured
BP1_IMAGES = {"max_iterations": "400", "image_radius": "0.5", "train_points": "12"}
BP2_RESTARTS = _candidates("200", 2, 5)
VARIANTS = {
    "bp1": {
        "400 it/stage (fast profile before image collocation)": {"max_iterations": "400"},
        "300 it/stage": {"max_iterations": "300"},
        "600 it/stage": {"max_iterations": "600"},
        "400 it/stage, 2 candidates chosen after stage 4": _candidates("400", 2, 4),
        "400 it/stage, 4 candidates chosen after stage 8": _candidates("400", 4, 8),
        "400 it/stage, stage 1 at 3000": {"max_iterations": "400", "stage_iterations": "3000"},
        "400 it/stage, stages 1-2 at 4000": {"max_iterations": "400", "stage_iterations": "4000,4000"},
        "400 it/stage, stage 1 at 3000, 2 candidates chosen after stage 2": {
            **_candidates("400", 2, 2),
            "stage_iterations": "3000",
        },
        # cheaper late stages, the saving spent on candidates: do the last 14 stages need 400?
        "stages 1-4 at 400, then 200": {"max_iterations": "200", "stage_iterations": FIRST_FOUR},
        "stages 1-4 at 400, then 150": {"max_iterations": "150", "stage_iterations": FIRST_FOUR},
        "stages 1-4 at 400, then 150, 4 candidates chosen after stage 4": {
            **_candidates("150", 4, 4),
            "stage_iterations": FIRST_FOUR,
        },
        "stages 1-4 at 400, then 150, 8 candidates chosen after stage 4": {
            **_candidates("150", 8, 4),
            "stage_iterations": FIRST_FOUR,
        },
        "stage 1 at 3000, 2-4 at 400, then 150, 4 candidates chosen after stage 4": {
            **_candidates("150", 4, 4),
            "stage_iterations": "3000,400,400,400",
        },
        # fewer greedy stages (issue 15): the paper's 18 end in steps of 0.01 and 0.001
        "images within 0.5, 12 nodes, 400 it/stage, the paper's 18 stages (fast profile)": BP1_IMAGES,
        "images within 0.5, 12 nodes, 400 it/stage, 7 stages (-0.1 .. -0.4, -0.45, -0.48, -0.495)": {
            **BP1_IMAGES,
            "schedule": "-0.1,-0.2,-0.3,-0.4,-0.45,-0.48,-0.495",
        },
        "images within 0.5, 12 nodes, 400 it/stage, 5 stages (-0.1 .. -0.4, -0.495)": {
            **BP1_IMAGES,
            "schedule": "-0.1,-0.2,-0.3,-0.4,-0.495",
        },
    },
    "bp2": {
        "200 it/stage (fast profile before this benchmark)": {"max_iterations": "200"},
        "400 it/stage": {"max_iterations": "400"},
        "200 it/stage, 2 candidates chosen after stage 5": _candidates("200", 2, 5),
        "200 it/stage, 3 candidates chosen after stage 5": _candidates("200", 3, 5),
        "150 it/stage, 2 candidates chosen after stage 5": _candidates("150", 2, 5),
        # fewer greedy stages (issue 15): the paper's 19 end in 11 steps of 0.01
        "200 it/stage, 2 candidates chosen after stage 5, the paper's 19 stages (fast profile)": BP2_RESTARTS,
        "200 it/stage, 2 candidates chosen after stage 5, 10 stages (-0.1 .. -0.8, -0.85, -0.91)": {
            **BP2_RESTARTS,
            "schedule": "-0.1,-0.2,-0.3,-0.4,-0.5,-0.6,-0.7,-0.8,-0.85,-0.91",
        },
        "300 it/stage, 2 candidates chosen after stage 5, 10 stages (-0.1 .. -0.8, -0.85, -0.91)": {
            **_candidates("300", 2, 5),
            "schedule": "-0.1,-0.2,-0.3,-0.4,-0.5,-0.6,-0.7,-0.8,-0.85,-0.91",
        },
        "200 it/stage, 2 candidates chosen after stage 2, 5 stages (-0.2, -0.4, -0.6, -0.8, -0.91)": {
            **_candidates("200", 2, 2),
            "schedule": "-0.2,-0.4,-0.6,-0.8,-0.91",
        },
    },
}


def train(problem_name: str, options: dict, seeds: list[int]) -> tuple[list[dict], float]:
    import torch

    from problems import get_problem
    from solvers import build_solver
    from suite.evaluation import score

    torch.set_num_threads(1)
    problem = get_problem(problem_name)
    started = time.process_time()
    solutions = build_solver("pinn-greedy", options).solve(problem, seeds)
    cpu = time.process_time() - started
    return [score(problem, solution) for solution in solutions], cpu


def measure(problem_name: str, options: dict, seeds: list[int], n_jobs: int, cells: list[str]) -> dict:
    parts = Parallel(n_jobs=n_jobs)(delayed(train)(problem_name, options, seeds[i::n_jobs]) for i in range(n_jobs))
    rows = [row for part, _ in parts for row in part]
    cpu = sum(seconds for _, seconds in parts)
    return {
        "cells": {
            cell: {
                "median": float(np.median([row[cell] for row in rows])),
                "p95": float(np.percentile([row[cell] for row in rows], 95)),
                "values": [row[cell] for row in rows],
            }
            for cell in cells
        },
        "cpu_seconds_per_repeat": cpu / len(seeds),
        "machine": numeric_platform(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=64)
    parser.add_argument("--problems", default="bp1,bp2")
    parser.add_argument("--only", default="", help="run only the variants whose names contain this text")
    parser.add_argument("--n-jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    args = parser.parse_args()
    from suite.core.metrics import metric_names
    from suite.core.seeds import repeat_seeds
    from suite.reporting import load_paper

    paper = load_paper()["problems"]
    report: dict = {"seeds": args.seeds, "settings": FAST, "problems": {}}
    committed = args.out / "greedy_candidates.json"
    if committed.exists():  # a run of some problems keeps the others' committed results (same seeds only)
        previous = json.loads(committed.read_text())
        if previous.get("seeds") == args.seeds:
            report["problems"] = previous["problems"]
    for problem_name in args.problems.split(","):
        seeds = [int(s) for s in repeat_seeds(0, problem_name, "pinn-greedy", args.seeds)]
        cells = metric_names(2)
        greedy = paper[problem_name]["pinn_greedy"]
        medians = {cell: greedy[cell.split("_")[0]][cell.split("_")[1]][0] for cell in cells}
        kept = report["problems"].get(problem_name, {}).get("variants", {}) if args.only else {}
        results = {name: result for name, result in kept.items() if name in VARIANTS[problem_name]}
        for name, change in VARIANTS[problem_name].items():
            if args.only not in name:
                continue
            result = measure(problem_name, {**FAST, **change}, seeds, args.n_jobs, cells)
            above = {cell: float(np.mean(np.array(result["cells"][cell]["values"]) > medians[cell])) for cell in cells}
            result["share_above_paper_median"] = above
            result["worst_share_above_paper_median"] = max(above.values())
            result["worst_median_over_paper"] = max(result["cells"][c]["median"] / medians[c] for c in cells)
            results[name] = result
            share = result["worst_share_above_paper_median"]
            print(problem_name, name, f"{result['cpu_seconds_per_repeat']:.2f} s/repeat, above {share:.3f}", flush=True)
        ordered = {name: results[name] for name in VARIANTS[problem_name] if name in results}
        report["problems"][problem_name] = {"paper_median": medians, "variants": ordered}
    report["problems"] = {name: report["problems"][name] for name in VARIANTS if name in report["problems"]}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "greedy_candidates.json").write_text(json.dumps(report, indent=1))
    lines = [
        "# Greedy PINN: restarts chosen by training loss against bimodal seeds",
        "",
        f"`python benchmarks/greedy_candidates.py --seeds {args.seeds}`: the fast profile's first {args.seeds} "
        "repeat seeds, fixed linear part and Chebyshev-Lobatto nodes, one change per row. `above` is the largest "
        "share of seeds whose error exceeds the paper's greedy median in any of the six cells (every 95th "
        "percentile is below the paper's median when it is under 5%); `worst median / paper` the largest ratio "
        "of our median to the paper's (10x below: <= 0.1). CPU seconds per repeat, training only, on the "
        "row's machine (its numeric platform; rows without one were measured on the machine of 2026-12-15): "
        "compare CPU times within one machine only.",
        "",
    ]
    for problem_name, entry in report["problems"].items():
        lines += [
            f"## {problem_name}",
            "",
            "| variant | CPU s per repeat | machine | above | worst median / paper | Linf(T1) median (p95) "
            "| L1(T2) median (p95) |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, result in entry["variants"].items():
            t1, t2 = result["cells"]["T1_Linf"], result["cells"]["T2_L1"]
            lines.append(
                f"| {name} | {result['cpu_seconds_per_repeat']:.2f} | {result.get('machine', 'not recorded')} | "
                f"{result['worst_share_above_paper_median']:.1%} | "
                f"{result['worst_median_over_paper']:.3g} | {t1['median']:.3g} ({t1['p95']:.3g}) | "
                f"{t2['median']:.3g} ({t2['p95']:.3g}) |"
            )
        lines.append("")
    (args.out / "greedy_candidates.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
