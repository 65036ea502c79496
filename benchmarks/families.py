"""Benchmark: the two families of KKL learning, time to accuracy on the same problems, grids and seeds.

Run on purpose: ``python benchmarks/families.py [--seeds 8] [--scales 0.25,0.5,1,2]`` (about 10 minutes on 2
cores). The functional-equation family (the paper's: power series, single-domain and greedy PINNs, LM) and the
trajectory-regression family (``kkl-regression`` by LM and by Adam, as the public KKL-learning codes) are
trained on bp1 and bp2 with the ``fast`` profile's settings and on duffing with the ``beyond`` profile's
(params.yaml), each at its budget (``max_iterations``) times every scale, over the same seeds. Each map is scored
on the test grid: the largest component's Linf error of T where T has a closed form (bp1, bp2), the largest
component's Linf of the functional equation's residual (Phi from the simulator) everywhere. CPU seconds per
repeat: ``time.process_time`` of the whole solve (the regression's simulation included) divided by the seeds,
one torch thread per worker, 2 workers.

Writes reports/benchmarks/families.json (the machine a field), .md and .png/.pdf.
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
from joblib import Parallel, delayed  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "reports" / "benchmarks"
CASES = {"bp1": "fast", "bp2": "fast", "duffing": "beyond"}  # problem -> the profile whose settings it uses
SOLVERS = ("power-series", "pinn-single", "pinn-greedy", "kkl-regression", "kkl-regression-adam")


def _largest(norms: dict, prefix: str) -> float:
    values = [v for k, v in norms.items() if k.startswith(prefix) and k.endswith("_Linf")]
    return float(max(values)) if values and np.all(np.isfinite(values)) else float("nan")


def train(problem_name: str, solver_name: str, settings: dict, seeds: list[int]) -> dict:
    import torch

    from problems import get_problem
    from solvers import build_solver
    from suite.core.grids import evaluation_grid
    from suite.evaluation import residual_norms, residual_system, score

    torch.set_num_threads(1)
    problem = get_problem(problem_name)
    solver = build_solver(solver_name, settings)
    system = residual_system(problem_name)
    points = evaluation_grid(problem.box, 20 if problem.n == 2 else 10)
    images = system.step(points)
    started = time.process_time()
    solver.validate(problem)
    solutions = solver.solve(problem, seeds)
    seconds = (time.process_time() - started) / len(seeds)
    errors, residuals = [], []
    for solution in solutions:
        usable = solution.status.usable
        errors.append(_largest(score(problem, solution), "T") if usable and problem.has_reference else float("nan"))
        norms = residual_norms(system, solution.T_hat, points, images) if usable else {}
        residuals.append(_largest(norms, "R"))
    return {"error": errors, "residual": residuals, "cpu_seconds_per_repeat": seconds, "seeds": len(seeds)}


def _band(values: list[float]) -> dict:
    finite = np.asarray([v for v in values if np.isfinite(v)], dtype=np.float64)
    if not len(finite):
        return {"median": None, "p5": None, "p95": None, "finite": 0}
    p5, median, p95 = np.percentile(finite, [5, 50, 95])
    return {"median": float(median), "p5": float(p5), "p95": float(p95), "finite": int(len(finite))}


def tasks(seeds: int, scales: list[float]) -> list[tuple]:
    from solvers import solver_registry
    from suite.core.seeds import repeat_seeds
    from suite.pipeline.profiles import load_profile

    out = []
    for problem_name, profile_name in CASES.items():
        profile = load_profile(name=profile_name)
        for solver_name in SOLVERS:
            spec = profile.solvers[solver_name]
            settings = {
                k: str(v).lower() if isinstance(v, bool) else str(v) for k, v in spec.settings_for(problem_name).items()
            }
            stochastic = solver_registry()[solver_name].stochastic
            repeat = repeat_seeds(0, problem_name, solver_name, seeds if stochastic else 1)
            for scale in scales if stochastic else [1.0]:
                budget = settings.get("max_iterations")
                scaled = dict(settings)
                if budget is not None:
                    scaled["max_iterations"] = str(max(1, round(float(budget) * scale)))
                out.append((problem_name, solver_name, scale, scaled, list(repeat)))
    return out


def plot(report: dict, stem: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    problems = list(CASES)
    figure, axes = plt.subplots(1, len(problems), figsize=(4.8 * len(problems), 4.2), squeeze=False)
    for ax, problem in zip(axes[0], problems):
        quantity = "error" if problem != "duffing" else "residual"
        for index, solver in enumerate(SOLVERS):
            rows = [r for r in report["rows"] if r["problem"] == problem and r["solver"] == solver]
            rows = [r for r in rows if r[quantity]["median"] is not None]
            if not rows:
                continue
            x = [r["cpu_seconds_per_repeat"] for r in rows]
            y = [r[quantity]["median"] for r in rows]
            ax.plot(x, y, marker="o", color=f"C{index}", label=solver)
            ax.fill_between(x, [r[quantity]["p5"] for r in rows], [r[quantity]["p95"] for r in rows],
                            color=f"C{index}", alpha=0.15)  # fmt: skip
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.set_xlabel("CPU seconds per repeat (one thread)")
        ax.set_ylabel(r"$L_\infty$ error of $\hat T$" if quantity == "error" else r"residual $L_\infty$")
        ax.set_title(f"{problem} ({CASES[problem]} profile's settings)")
        ax.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(stem.with_suffix(".png"), dpi=140, bbox_inches="tight")
    figure.savefig(stem.with_suffix(".pdf"), bbox_inches="tight", metadata={"CreationDate": None})


def markdown(report: dict) -> str:
    lines = [
        "# The two families: time to accuracy (benchmarks/families.py)",
        "",
        f"Machine: {report['machine']}. {report['seeds']} seeds; median (5th, 95th percentile).",
        "",
        "| problem | solver | budget scale | max_iterations | CPU s per repeat | Linf error of T | residual Linf |",
        "|---|---|---|---|---|---|---|",
    ]

    def cell(band: dict) -> str:
        if band["median"] is None:
            return "n/a"
        return f"{band['median']:.3g} ({band['p5']:.3g}, {band['p95']:.3g})"

    for r in report["rows"]:
        lines.append(
            f"| {r['problem']} | {r['solver']} | {r['scale']:g} | {r['settings'].get('max_iterations', '-')} | "
            f"{r['cpu_seconds_per_repeat']:.3g} | {cell(r['error'])} | {cell(r['residual'])} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--scales", default="0.25,0.5,1,2", help="multiples of each solver's max_iterations")
    parser.add_argument("--n-jobs", type=int, default=2)
    args = parser.parse_args()
    scales = [float(v) for v in args.scales.split(",")]
    work = tasks(args.seeds, scales)
    results = Parallel(n_jobs=args.n_jobs, verbose=5)(delayed(train)(p, s, st, seeds) for p, s, _, st, seeds in work)
    rows = []
    for (problem, solver, scale, settings, seeds), result in zip(work, results):
        rows.append(
            {"problem": problem, "solver": solver, "scale": scale, "settings": settings,
             "cpu_seconds_per_repeat": result["cpu_seconds_per_repeat"], "seeds": len(seeds),
             "error": _band(result["error"]), "residual": _band(result["residual"]),
             "error_values": result["error"], "residual_values": result["residual"]}
        )  # fmt: skip
    cpu = platform.processor() or platform.machine()
    try:
        model = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        model = cpu
    report = {"machine": f"{model}, {os.cpu_count()} cores, one torch thread per worker, {args.n_jobs} workers",
              "seeds": args.seeds, "scales": scales, "rows": rows}  # fmt: skip
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "families.json").write_text(json.dumps(report, indent=1) + "\n")
    (OUT / "families.md").write_text(markdown(report))
    plot(report, OUT / "families")
    print(markdown(report))


if __name__ == "__main__":
    main()
