"""Benchmark: power-series time and test-grid error against the order N, on bp1 and bp2.

Run on purpose (not a test): ``python benchmarks/power_series_orders.py``. Writes
reports/power_series_orders.csv and, where matplotlib is installed, reports/benchmarks/power_series_orders.png.
Each timing is the best of ``--repeats`` runs of the float64 recursion (Taylor expansion included).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings
from pathlib import Path

import pandas as pd

from problems import get_problem
from solvers.power_series import IllConditionedDegreeWarning, solve_power_series
from suite.core.grids import evaluation_grid
from suite.core.metrics import error_norms

ROOT = Path(__file__).resolve().parents[1]


def measure(problem_name: str, order: int, repeats: int) -> dict:
    problem = get_problem(problem_name)
    best = float("inf")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedDegreeWarning)
        for _ in range(repeats):
            started = time.perf_counter()
            series = solve_power_series(problem, order)
            best = min(best, time.perf_counter() - started)
    points = evaluation_grid(problem.box)
    row = {
        "problem": problem_name,
        "order": order,
        "seconds": best,
        "smallest_divisor": min(r.smallest_divisor for r in series.degrees),
        "worst_condition": max(r.condition_number for r in series.degrees),
    }
    row.update(error_norms(series(points), problem.reference_T(points)))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--max-order", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "reports")
    args = parser.parse_args()
    rows = [measure(name, order, args.repeats) for name in ("bp1", "bp2") for order in range(2, args.max_order + 1)]
    table = pd.DataFrame(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out / "power_series_orders.csv", index=False)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print(table[["problem", "order", "seconds", "T1_Linf", "T2_Linf", "worst_condition"]].to_string(index=False))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    figure, axes = plt.subplots(1, 2, figsize=(10, 4))
    for name, group in table.groupby("problem"):
        axes[0].semilogy(group["order"], group["seconds"], marker="o", label=name)
        for component in ("T1", "T2"):
            axes[1].semilogy(group["order"], group[f"{component}_Linf"], marker=".", label=f"{name} {component}")
    axes[0].set(xlabel="order N", ylabel="wall time [s] (float64, best of repeats)", title="Power series: cost")
    axes[1].set(xlabel="order N", ylabel=r"$L_\infty$ error on 20x20 Chebyshev grid", title="Power series: error")
    for axis in axes:
        axis.grid(True, which="both", alpha=0.3)
        axis.legend()
    figure.tight_layout()
    (args.out / "benchmarks").mkdir(exist_ok=True)
    figure.savefig(args.out / "benchmarks" / "power_series_orders.png", dpi=120)


if __name__ == "__main__":
    main()
