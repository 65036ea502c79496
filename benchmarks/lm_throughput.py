"""Benchmark: greedy PINN training throughput on bp1, batched LM against MINPACK's LM.

Run on purpose: ``python benchmarks/lm_throughput.py``. Both sides train the paper's 2-5-5-2 sigmoid
network over bp1's 18-stage greedy schedule on the 15x15 grid, from the same initial parameters, with
the same budget per stage (``--iterations`` LM iterations; scipy's 'lm' counts only the function calls,
not the finite-difference Jacobian's, so MINPACK gets max_nfev = iterations, which allows at most that
many iterations and Jacobians, and reports how many Jacobians it used) and xtol = 1e-12.

Baselines, measured in the same run:
  * ``minpack-torch``: scipy.optimize.least_squares(method="lm", jac="2-point") on this suite's own
    residual code for one network (the very function the batched trainer evaluates);
  * ``minpack-numpy``: the same with a hand-written numpy residual (cheaper per call).
Also profiles one LM iteration of the batched trainer against its normal-equation FLOP count.
Writes reports/benchmarks/lm_throughput.json and .md, and a figure where matplotlib is installed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import scipy.optimize
import torch
from scipy.optimize._numdiff import approx_derivative

from problems import get_problem
from solvers import build_solver
from solvers.levenberg_marquardt import _normal_equations, _solve_spd
from suite.seeds import repeat_seeds

ROOT = Path(__file__).resolve().parents[1]
ROW0 = torch.arange(1)


def numpy_residual(architecture, stage, A, dT0):
    inputs = stage.inputs.numpy()
    forcing = stage.forcing.numpy()
    M = stage.points

    def residual(theta: np.ndarray) -> np.ndarray:
        layers = architecture.unflatten(torch.as_tensor(theta))
        h = inputs
        jac = np.eye(architecture.n)
        z = np.zeros(architecture.n)
        for index, (W, c) in enumerate(layers):
            W, c = W.numpy(), c.numpy()
            h = h @ W.T + c
            a0 = W @ z + c
            jac = W @ jac
            if index < len(layers) - 1:
                h = 1 / (1 + np.exp(-h))
                s = 1 / (1 + np.exp(-a0))
                jac = (s * (1 - s))[:, None] * jac
                z = s
        equation = h[M : 2 * M] - h[:M] @ A.T - forcing
        return np.concatenate([equation.T.ravel(), h[2 * M], (jac - dT0).ravel()])

    return residual


def minpack_train(solver, problem, seed, iterations, flavour):
    architecture = solver.architecture(problem)
    dT0 = solver.target_jacobian(problem)
    theta = architecture.initial_parameters(seed, solver.init)
    jacobians = 0
    for lower in solver.stages_for(problem):
        stage = solver.build_stage(problem, lower)
        if flavour == "torch":
            torch_residual = solver.residual_function(problem, stage, architecture, torch.as_tensor(dT0))

            def fun(t, torch_residual=torch_residual):
                return torch_residual(torch.as_tensor(t)[None], ROW0)[0].numpy()
        else:
            fun = numpy_residual(architecture, stage, problem.A, dT0)
        counter = [0]

        def jac(t, fun=fun, counter=counter):
            counter[0] += 1
            return approx_derivative(fun, t, method="2-point")  # what jac="2-point" runs

        result = scipy.optimize.least_squares(
            fun, theta, method="lm", jac=jac, xtol=1e-12, ftol=1e-15, gtol=1e-15, max_nfev=iterations
        )
        theta = result.x
        jacobians += counter[0]
    return float(np.sum(fun(theta) ** 2)), jacobians


def profile_iteration(solver, problem, seeds: int) -> dict:
    architecture = solver.architecture(problem)
    stage = solver.build_stage(problem, problem.domain_lower)
    dT0 = torch.as_tensor(solver.target_jacobian(problem))
    residual = solver.residual_function(problem, stage, architecture, dT0)
    jacobian = solver.jacobian_function(problem, stage, architecture, dT0)
    theta = torch.as_tensor(np.stack([architecture.initial_parameters(s) for s in range(seeds)]))
    timings = {"jacobian": [], "normal_equations": [], "solve": [], "trial_residual": []}
    for _ in range(10):
        t0 = time.perf_counter()
        r, J = jacobian(theta, torch.arange(seeds))
        t1 = time.perf_counter()
        g, N = _normal_equations(r, J)
        t2 = time.perf_counter()
        step = _solve_spd(N + 1e-2 * torch.eye(N.shape[-1], dtype=N.dtype), -g)
        t3 = time.perf_counter()
        residual(theta + step, torch.arange(seeds))
        t4 = time.perf_counter()
        for key, value in zip(timings, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            timings[key].append(value)
    R, P = J.shape[1], J.shape[2]
    best = {key: min(values) for key, values in timings.items()}
    total = sum(best.values())
    flops = 2 * seeds * R * P * P
    return {
        "seeds": seeds,
        "residuals": R,
        "parameters": P,
        "ms_per_seed": {key: 1e3 * value / seeds for key, value in best.items()},
        "ms_per_seed_iteration": 1e3 * total / seeds,
        "normal_equation_flops": flops,
        "normal_equation_gflops_achieved": flops / best["normal_equations"] / 1e9,
        "whole_iteration_gflops_equivalent": flops / total / 1e9,
    }


def plot(report: dict, out: Path) -> None:
    """Throughput bars (log scale) and the batched iteration's time breakdown by batch size."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    names = ["batched LM"] + list(report["baselines"])
    rates = [report["batched"]["seeds_per_second"]] + [b["seeds_per_second"] for b in report["baselines"].values()]
    bars = left.bar(names, rates, color=["tab:blue", "tab:gray", "tab:olive"])
    left.set_yscale("log")
    left.set(ylabel="greedy bp1 seeds trained per second", title=report["protocol"].split(",")[1].strip())
    for bar, rate in zip(bars, rates):
        left.annotate(f"{rate:.3g}/s", (bar.get_x() + bar.get_width() / 2, rate), ha="center", va="bottom")
    parts = ["jacobian", "normal_equations", "solve", "trial_residual"]
    sizes = [str(row["seeds"]) for row in report["profile"]]
    bottom = np.zeros(len(sizes))
    for part in parts:
        values = np.array([row["ms_per_seed"][part] for row in report["profile"]])
        right.bar(sizes, values, bottom=bottom, label=part.replace("_", " "))
        bottom += values
    right.set(xlabel="seeds per batch", ylabel="ms per seed per LM iteration", title="One batched LM iteration")
    right.legend()
    figure.suptitle(report["machine"], fontsize=9)
    figure.tight_layout()
    figure.savefig(out / "lm_throughput.png", dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--plot-only", action="store_true", help="redraw the figure from the saved JSON")
    parser.add_argument("--iterations", type=int, default=100, help="LM iterations per greedy stage")
    parser.add_argument("--seeds", type=int, default=64, help="seeds for the batched trainer")
    parser.add_argument("--baseline-seeds", type=int, default=3, help="seeds for each MINPACK baseline")
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    args = parser.parse_args()
    if args.plot_only:
        plot(json.loads((args.out / "lm_throughput.json").read_text()), args.out)
        return
    problem = get_problem("bp1")
    solver = build_solver("pinn-greedy", {"max_iterations": str(args.iterations), "batch_size": str(args.seeds)})
    seeds = repeat_seeds(0, "bp1", "benchmark", args.seeds)

    started = time.perf_counter()
    solutions = solver.solve(problem, seeds)
    batched_seconds = time.perf_counter() - started
    batched_losses = [s.stats["loss"] for s in solutions]
    batched_iterations = sum(s.stats["iterations"] for s in solutions)

    baselines = {}
    for flavour in ("torch", "numpy"):
        losses, jacobians, started = [], 0, time.perf_counter()
        for seed in seeds[: args.baseline_seeds]:
            loss, used = minpack_train(solver, problem, seed, args.iterations, flavour)
            losses.append(loss)
            jacobians += used
        seconds = time.perf_counter() - started
        baselines[f"minpack-{flavour}"] = {
            "seeds": args.baseline_seeds,
            "seconds": seconds,
            "seeds_per_second": args.baseline_seeds / seconds,
            "ms_per_seed_jacobian_iteration": 1e3 * seconds / max(jacobians, 1),
            "jacobians_per_seed": jacobians / args.baseline_seeds,
            "final_losses": losses,
            "batched_losses_same_seeds": batched_losses[: args.baseline_seeds],
        }
    batched = {
        "iterations_per_seed": batched_iterations / args.seeds,
        "seeds": args.seeds,
        "seconds": batched_seconds,
        "seeds_per_second": args.seeds / batched_seconds,
        "ms_per_seed_iteration": 1e3 * batched_seconds / batched_iterations,
        "median_final_loss": float(np.median(batched_losses)),
    }
    report = {
        "machine": f"{platform.machine()} {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{torch.get_num_threads()} torch threads",
        "protocol": f"bp1 pinn-greedy, 18 stages x {args.iterations} LM iterations, 15x15 grid, xtol 1e-12",
        "batched": batched,
        "baselines": baselines,
        "throughput_ratio": {
            name: batched["seeds_per_second"] / value["seeds_per_second"] for name, value in baselines.items()
        },
        "profile": [profile_iteration(solver, problem, s) for s in (1, 16, 64, 256)],
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "lm_throughput.json").write_text(json.dumps(report, indent=2))
    lines = [
        "# LM throughput: batched trainer vs MINPACK (bp1, greedy)",
        "",
        f"Machine: {report['machine']}. Protocol: {report['protocol']}.",
        "",
        "| trainer | seeds | seconds | seeds/s | iterations per seed | ms per seed-iteration | ratio (batched / this) "
        "| final losses |",
        "|---|---|---|---|---|---|---|---|",
        f"| batched LM (this suite) | {args.seeds} | {batched_seconds:.1f} | {batched['seeds_per_second']:.3f} "
        f"| {batched['iterations_per_seed']:.0f} | {batched['ms_per_seed_iteration']:.3f} | 1 "
        f"| median {batched['median_final_loss']:.2e} |",
    ]
    for name, value in baselines.items():
        lines.append(
            f"| {name} | {value['seeds']} | {value['seconds']:.1f} | {value['seeds_per_second']:.4f} | "
            f"{value['jacobians_per_seed']:.0f} | {value['ms_per_seed_jacobian_iteration']:.2f} | "
            f"{report['throughput_ratio'][name]:.1f} | "
            + ", ".join(f"{x:.2e}" for x in value["final_losses"])
            + " (batched, same seeds: "
            + ", ".join(f"{x:.2e}" for x in value["batched_losses_same_seeds"])
            + ") |"
        )
    lines += [
        "",
        "Final loss at the same budget, seed by seed (the baseline's seeds are the batched run's first ones):",
        "",
    ]
    for name, value in baselines.items():
        ratios = np.array(value["batched_losses_same_seeds"]) / np.array(value["final_losses"])
        lower = int(np.sum(ratios <= 1))
        lines.append(
            f"* {name}: batched / MINPACK loss, geometric mean over {len(ratios)} seeds "
            f"{float(np.exp(np.mean(np.log(ratios)))):.3g} (range {ratios.min():.3g} to {ratios.max():.3g}); "
            f"the batched loss is the lower on {lower} of {len(ratios)}"
        )
    lines += [
        "",
        "One LM iteration of the batched trainer (best of 10), per seed:",
        "",
        "| seeds | Jacobian ms | J^T J ms | solve ms | trial ms | total ms | normal-eq GFLOP/s |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in report["profile"]:
        ms = row["ms_per_seed"]
        lines.append(
            f"| {row['seeds']} | {ms['jacobian']:.3f} | {ms['normal_equations']:.3f} | {ms['solve']:.3f} | "
            f"{ms['trial_residual']:.3f} | {row['ms_per_seed_iteration']:.3f} | "
            f"{row['normal_equation_gflops_achieved']:.2f} |"
        )
    (args.out / "lm_throughput.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    plot(report, args.out)


if __name__ == "__main__":
    main()
