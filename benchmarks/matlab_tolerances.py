"""Benchmark: would MATLAB's default stopping tolerances have ended the paper's LM stages early?

The paper sets lsqnonlin's iteration and evaluation budgets, the finite-difference step and the step
tolerance, and leaves the rest at MATLAB's defaults: FunctionTolerance 1e-6 and, for Levenberg-Marquardt,
an optimality tolerance of 1e-4 x FunctionTolerance = 1e-10. This trains greedy PINNs with those two
rules switched on (``ftol``, ``gtol``) under an iteration cap and records, stage by stage, which rule
stopped LM. Run on purpose: ``python benchmarks/matlab_tolerances.py [--problem bp1] [--seeds 2]
[--cap 3000]``; writes reports/benchmarks/matlab_tolerances_<problem>.json and .md.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from problems import get_problem
from solvers.pinn_greedy import PinnGreedy
from suite.core.seeds import repeat_seeds
from suite.evaluation import score

ROOT = Path(__file__).resolve().parents[1]
MATLAB_FUNCTION_TOLERANCE = 1e-6
MATLAB_LM_OPTIMALITY_TOLERANCE = 1e-4 * MATLAB_FUNCTION_TOLERANCE


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--problem", default="bp1")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--cap", type=int, default=3000, help="LM iterations per stage at most")
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    args = parser.parse_args()
    torch.set_num_threads(1)
    problem = get_problem(args.problem)
    solver = PinnGreedy(max_iterations=args.cap, ftol=MATLAB_FUNCTION_TOLERANCE, gtol=MATLAB_LM_OPTIMALITY_TOLERANCE)
    seeds = repeat_seeds(0, problem.name, solver.name, args.seeds)
    started = time.perf_counter()
    solutions = solver.solve(problem, seeds)
    seconds = time.perf_counter() - started
    rows = []
    for solution in solutions:
        norms = score(problem, solution)
        stages = solution.stats["stages"]
        rows.append(
            {
                "seed": int(solution.seed),
                "T1_Linf": norms["T1_Linf"],
                "T2_Linf": norms["T2_Linf"],
                "loss": solution.stats["loss"],
                "stage_iterations": [stage["iterations"] for stage in stages],
                "stage_reasons": [stage["reason"] for stage in stages],
            }
        )
    reasons = Counter(reason for row in rows for reason in row["stage_reasons"])
    iterations = np.array([i for row in rows for i in row["stage_iterations"]])
    result = {
        "problem": problem.name,
        "seeds": args.seeds,
        "cap": args.cap,
        "ftol": MATLAB_FUNCTION_TOLERANCE,
        "gtol": MATLAB_LM_OPTIMALITY_TOLERANCE,
        "seconds": seconds,
        "machine": f"{platform.machine()}, torch {torch.__version__}, 1 torch thread",
        "stop_reasons": dict(reasons),
        "stage_iterations_min": int(iterations.min()),
        "stage_iterations_median": float(np.median(iterations)),
        "rows": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.out / f"matlab_tolerances_{problem.name}"
    stem.with_suffix(".json").write_text(json.dumps(result, indent=1))
    lines = [
        f"# MATLAB's default tolerances on {problem.name} greedy training ({args.seeds} seeds, cap {args.cap})",
        "",
        f"ftol {MATLAB_FUNCTION_TOLERANCE:g} (relative loss decrease of an accepted step), gtol "
        f"{MATLAB_LM_OPTIMALITY_TOLERANCE:g} (max |J^T r|); {result['machine']}; {seconds:.0f} s.",
        "",
        f"Stages stopped by: {', '.join(f'{reason} {count}' for reason, count in reasons.most_common())}; "
        f"iterations per stage: min {result['stage_iterations_min']}, median {result['stage_iterations_median']:g}.",
        "",
        "| seed | Linf(T1) | Linf(T2) | final loss |",
        "|---|---|---|---|",
        *(f"| {r['seed']} | {r['T1_Linf']:.3g} | {r['T2_Linf']:.3g} | {r['loss']:.3g} |" for r in rows),
    ]
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
