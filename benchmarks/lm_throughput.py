"""Benchmark: the batched Levenberg-Marquardt against its FLOP floor and against scipy's LM and TRF.

Run on purpose: ``python -m benchmarks lm_throughput`` (a few minutes). Everything runs on one
core (one torch thread, one BLAS thread) and is timed in CPU time (``time.process_time``), in interleaved
rounds (every configuration once per round; the tables give the median over rounds).

Protocol: bp1, the paper's 2-5-5-2 sigmoid network (P = 57 parameters), the greedy schedule's last stage
([-0.495, 0]^2, 15x15 equispaced grid, R = 456 residuals), Glorot initial parameters of the same seeds for
every trainer, ``--iterations`` LM iterations (trial points) per seed and no other stopping rule.

  * suite: ``solvers.levenberg_marquardt`` on S seeds at once (S = 1, 16, 64, 256), with the compiled
    residual/Jacobian kernel (``solvers.pinn_kernel``) and one batched product for [J r]^T [J r].
  * scipy-lm-exact / scipy-trf-exact: ``scipy.optimize.least_squares(method='lm' | 'trf', x_scale=1)``, looped
    over seeds, with the *same* exact Jacobian (the suite's compiled kernel for one network, the fastest exact
    Jacobian we have): the strongest peer, differing only in the optimizer. max_nfev = iterations + 1, so it
    evaluates as many trial points as the suite; tolerances 1e-15 (scipy's 'lm' refuses smaller).
  * scipy-lm-fd (secondary, labelled for what it is): MINPACK's own forward-difference Jacobian of the same
    compiled residual, the paper's MATLAB setting.
  * floor: the FLOPs of one accepted iteration, 2 P^2 R (J^T J) + 2 P R (J^T r) + P^3 / 3 (Cholesky) + 2 P^2
    (triangular solves), at this machine's best one-thread product rate measured in the same round
    (``product_rates``: ``torch.bmm`` and numpy's matmul on (64, m, 456) x (64, 456, m), each at its own m^2
    FLOPs, for m = 57, 58, 60 and 64 (BLAS kernels run edge code on some row counts, so the rate at 57 alone
    flatters a suite that pads its rows), and the compiled ``gram_tiled`` at its symmetric FLOPs); beside it the
    same floor with J^T J at the symmetric product's P (P + 1) R FLOPs.

Writes the record lm_throughput[_<suffix>] and its figure (.png). ``--variants tiled:1,syrk:1,bmm:1`` times the
suite with each J^T J product in the same rounds (``gram_product:gram_row_multiple``; the first is compared with the
peers): the fast profile's product, the paper profile's, the default.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_variable] = "1"  # one core for every side, before numpy and torch load their BLAS

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy  # noqa: E402
import scipy.optimize  # noqa: E402
import torch  # noqa: E402

from benchmarks.harness import RECORDS, Record, command_line, interleaved, least  # noqa: E402
from problems import get_problem  # noqa: E402
from solvers import build_solver  # noqa: E402
from solvers.levenberg_marquardt import levenberg_marquardt  # noqa: E402
from solvers.pinn_kernel import gram_tiled  # noqa: E402
from suite.core.seeds import repeat_seeds  # noqa: E402

SUITE_BATCHES = (1, 16, 64, 256)
PEERS = ("scipy-lm-exact", "scipy-trf-exact", "scipy-lm-fd")


def stage_kernel(gram_row_multiple: int = 1, gram_product: str = "tiled"):
    problem = get_problem("bp1")
    solver = build_solver("pinn-greedy", {"gram_row_multiple": str(gram_row_multiple), "gram_product": gram_product})
    architecture = solver.architecture(problem)
    stage = solver.build_stage(problem, problem.box)
    dT0 = torch.as_tensor(solver.target_jacobian(problem))
    kernel = solver.loss_kernel(problem, stage, architecture, dT0)
    options = dataclasses.replace(solver.lm, max_iterations=1)
    return architecture, kernel, options


RATE_ROWS = (57, 58, 60, 64)


def iteration_flops(P: int, R: int, symmetric: bool = False) -> float:
    """FLOPs of one accepted LM iteration: J^T J (2 P^2 R, or the symmetric product's one triangle, P (P + 1) R),
    J^T r (2 P R), the Cholesky factor (P^3 / 3) and its two triangular solves (2 P^2)."""
    product = P * (P + 1) * R if symmetric else 2 * P * P * R
    return product + 2 * P * R + P**3 / 3 + 2 * P * P


def matmul_rate(rows: int = 57, reps: int = 30) -> float:
    """Best float64 GFLOP/s of torch.bmm on (64, rows, 456) x (64, 456, rows), counted at its own FLOPs."""
    Jt = torch.randn(64, rows, 456, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    out = torch.empty(64, rows, rows, dtype=torch.float64)
    best = least(lambda: torch.bmm(Jt, Jt.transpose(1, 2), out=out), reps)
    return 2 * 64 * rows * rows * 456 / best / 1e9


def numpy_matmul_rate(rows: int = 64, reps: int = 30) -> float:
    """Best float64 GFLOP/s of numpy's matmul (its BLAS) on (64, rows, 456) x (64, 456, rows), at its own FLOPs."""
    Jt = np.random.default_rng(0).standard_normal((64, rows, 456))
    out = np.empty((64, rows, rows))
    best = least(lambda: np.matmul(Jt, Jt.transpose(0, 2, 1), out=out), reps)
    return 2 * 64 * rows * rows * 456 / best / 1e9


def product_rates(reps: int = 30) -> dict[str, float]:
    """GFLOP/s of every one-thread product of [J r]^T with itself we have, on 64 networks of (rows, 456): torch.bmm
    and numpy's matmul (MKL and OpenBLAS, general, at 2 m^2 R FLOPs) at each of ``RATE_ROWS``, and the compiled
    ``gram_tiled`` at the paper's 58 rows counted at the symmetric product's m (m + 1) R FLOPs. The floor takes the
    best: a faster product is a faster floor."""
    rates = {f"torch.bmm, {rows} rows": matmul_rate(rows, reps) for rows in RATE_ROWS}
    rates |= {f"numpy matmul, {rows} rows": numpy_matmul_rate(rows, reps) for rows in RATE_ROWS}
    Jt = np.random.default_rng(0).standard_normal((64, 58, 456))
    out = np.empty((58, 58))
    gram_tiled(Jt[0], out)  # compiled before timing
    best = least(lambda: [gram_tiled(network, out) for network in Jt], reps)
    rates["gram_tiled (symmetric), 58 rows"] = 64 * 58 * 59 * 456 / best / 1e9
    return rates


def run_suite(kernel, options, theta0: np.ndarray, iterations: int) -> np.ndarray:
    """The final losses of ``iterations`` LM iterations (trial points) from each of ``theta0``, all at once."""
    opts = dataclasses.replace(options, max_iterations=iterations, xtol=1e-300)
    return levenberg_marquardt(torch.as_tensor(theta0), kernel.residual_and_normal_equations, opts).loss


def run_peer(kernel, peer: str, theta0: np.ndarray, iterations: int) -> tuple[np.ndarray, int]:
    """The final losses of scipy's ``peer`` from each of ``theta0``, one after the other, and its trial points."""
    row = torch.zeros(1, dtype=torch.int64)

    def fun(t):
        return kernel.residual(torch.as_tensor(t)[None], row)[0].numpy()

    def jac(t):
        return kernel.residual_and_jacobian(torch.as_tensor(t)[None], row)[1][0].numpy()

    method = "trf" if "trf" in peer else "lm"
    losses, trials = [], 0
    for theta in theta0:
        result = scipy.optimize.least_squares(
            fun,
            theta,
            jac="2-point" if peer.endswith("fd") else jac,
            method=method,
            x_scale=1.0,
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
            max_nfev=iterations + 1,
            **({"tr_solver": "exact"} if method == "trf" else {}),
        )
        losses.append(2 * result.cost)
        trials += max(result.nfev - 1, 1)
    return np.array(losses), trials


def plot(report: dict, out: Path, name: str = "lm_throughput") -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    figure, axis = plt.subplots(figsize=(9.5, 4.2))
    sizes = sorted({row["seeds"] for row in report["suite"]})
    for variant in dict.fromkeys(row.get("variant", "") for row in report["suite"]):
        rows = [row for row in report["suite"] if row.get("variant", "") == variant]
        label = f"suite ({variant})" if variant else "suite (batched LM)"
        axis.plot([row["seeds"] for row in rows], [row["ms_per_seed_iteration"] for row in rows], "o-", label=label)
    styles = {"scipy-lm-exact": "--", "scipy-trf-exact": "-.", "scipy-lm-fd": ":"}
    for peer, row in report["peers"].items():
        axis.axhline(row["ms_per_seed_iteration"], ls=styles[peer], color="gray", label=f"{peer} (per seed)")
    floor = report["floor"]["ms_per_seed_iteration"]
    axis.axhline(floor, color="k", lw=1, label="FLOP floor")
    axis.axhline(2 * floor, color="k", lw=1, ls="--", label="2 x floor")
    if "symmetric_ms_per_seed_iteration" in report["floor"]:
        axis.axhline(
            report["floor"]["symmetric_ms_per_seed_iteration"], color="k", lw=1, ls=":", label="symmetric floor"
        )
    axis.set(
        xscale="log",
        yscale="log",
        xlabel="seeds per batch S",
        ylabel="CPU ms per seed-iteration (one core)",
        title="bp1, 2-5-5-2 network, R = 456, P = 57",
    )
    axis.set_xticks(sizes, [str(s) for s in sizes])
    axis.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    figure.tight_layout()
    figure.savefig(out / f"{name}.png", dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--plot-only", action="store_true", help="redraw the figure from the saved JSON")
    parser.add_argument("--iterations", type=int, default=150, help="LM iterations (trial points) per seed")
    parser.add_argument("--peer-seeds", type=int, default=6, help="seeds for each scipy peer")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (medians are reported)")
    parser.add_argument("--out", type=Path, default=RECORDS)
    parser.add_argument("--suffix", default="", help="written as lm_throughput_<suffix>.* (another machine's)")
    parser.add_argument(
        "--variants",
        default="tiled:1",
        help="the suite's J^T J products, timed in the same rounds: comma-separated gram_product:gram_row_multiple "
        "(default tiled:1, every profile's; syrk:1 and bmm:1 the others)",
    )
    args = parser.parse_args()
    name = f"lm_throughput_{args.suffix}" if args.suffix else "lm_throughput"
    if args.plot_only:
        plot(json.loads((args.out / f"{name}.json").read_text()), args.out, name)
        return
    variants = []
    for spec in args.variants.split(","):
        product, _, multiple = spec.partition(":")
        variants.append((product, int(multiple or 1)))
    torch.set_num_threads(1)
    kernels = {variant: stage_kernel(variant[1], variant[0]) for variant in variants}
    architecture, kernel, options = kernels[variants[0]]
    labels = {variant: f"{variant[0]}, rows to a multiple of {variant[1]}" for variant in variants}
    seeds = repeat_seeds(0, "bp1", "lm-benchmark", max(SUITE_BATCHES))
    theta_all = np.stack([architecture.initial_parameters(seed) for seed in seeds])
    for _, variant_kernel, _ in kernels.values():
        run_suite(variant_kernel, options, theta_all[:2], 2)  # compile and warm up
    run_peer(kernel, "scipy-lm-exact", theta_all[:1], 2)
    suite_keys = [(variant, S) for variant in variants for S in SUITE_BATCHES]
    product_rounds: dict[str, list[float]] = {}
    losses: dict = {}
    peer_trials: dict[str, int] = {}

    def measure_rates() -> None:
        for source, value in product_rates().items():
            product_rounds.setdefault(source, []).append(value)

    def suite_variant(variant, S: int):
        def run() -> None:
            losses[(variant, S)] = run_suite(kernels[variant][1], options, theta_all[:S], args.iterations)

        return run

    def peer_variant(peer: str):
        def run() -> None:
            losses[peer], peer_trials[peer] = run_peer(kernel, peer, theta_all[: args.peer_seeds], args.iterations)

        return run

    seconds = interleaved(
        {"rates": measure_rates, **{key: suite_variant(*key) for key in suite_keys},
         **{peer: peer_variant(peer) for peer in PEERS}},
        args.rounds, clock=time.process_time,
    )  # fmt: skip
    times = {key: [t / (key[1] * args.iterations) for t in seconds[key]] for key in suite_keys}
    times |= {peer: [t / peer_trials[peer] for t in seconds[peer]] for peer in PEERS}
    P, R = kernel.P, kernel.R
    flops, symmetric_flops = iteration_flops(P, R), iteration_flops(P, R, symmetric=True)
    rates = {source: float(np.median(values)) for source, values in product_rounds.items()}
    rate_source = max(rates, key=rates.get)
    rate = rates[rate_source]
    floor_ms = flops / (rate * 1e9) * 1e3
    symmetric_floor_ms = symmetric_flops / (rate * 1e9) * 1e3
    suite = []
    for variant, S in suite_keys:
        ms = 1e3 * float(np.median(times[(variant, S)]))
        suite.append(
            {
                "variant": labels[variant],
                "gram_product": variant[0],
                "gram_row_multiple": variant[1],
                "seeds": S,
                "ms_per_seed_iteration": ms,
                "rounds_ms": [1e3 * t for t in times[(variant, S)]],
                "times_floor": ms / floor_ms,
                "times_symmetric_floor": ms / symmetric_floor_ms,
                "median_final_loss": float(np.median(losses[(variant, S)])),
            }
        )
    headline = [
        row for row in suite if row["gram_product"] == variants[0][0] and row["gram_row_multiple"] == variants[0][1]
    ]
    reference = losses[(variants[0], max(SUITE_BATCHES))][: args.peer_seeds]
    peers = {}
    for peer in PEERS:
        ms = 1e3 * float(np.median(times[peer]))
        ratio = reference / losses[peer]
        peers[peer] = {
            "seeds": args.peer_seeds,
            "ms_per_seed_iteration": ms,
            "rounds_ms": [1e3 * t for t in times[peer]],
            "trial_points_per_seed": peer_trials[peer] / args.peer_seeds,
            "final_losses": losses[peer].tolist(),
            "suite_losses_same_seeds": reference.tolist(),
            "suite_over_peer_loss_geomean": float(np.exp(np.mean(np.log(ratio)))),
            "suite_loss_lower_or_equal": int(np.sum(ratio <= 1 + 1e-9)),
            "speedup_by_batch": {str(row["seeds"]): ms / row["ms_per_seed_iteration"] for row in headline},
        }
    protocol = (
        f"bp1 last greedy stage [-0.495, 0]^2, 15x15 grid, P = {P}, R = {R}, {args.iterations} LM iterations per "
        f"seed, {args.rounds} interleaved rounds (medians), one core, CPU time, scipy {scipy.__version__}, numpy "
        f"{np.__version__}; the suite's J^T J product: "
        + "; ".join(f"{labels[v]} ({kernels[v][1].gram_rows} rows)" for v in variants)
        + f" (the peer comparison against {labels[variants[0]]})"
    )
    report = {
        "floor": {
            "flops_per_iteration": flops,
            "symmetric_flops_per_iteration": symmetric_flops,
            "gflops": rate,
            "gflops_source": rate_source,
            "gflops_by_source": rates,
            "gflops_rounds": product_rounds,
            "ms_per_seed_iteration": floor_ms,
            "symmetric_ms_per_seed_iteration": symmetric_floor_ms,
        },
        "suite": suite,
        "peers": peers,
    }
    lines = [
        f"FLOP floor: {flops / 1e6:.2f} MFLOP per iteration at {rate:.1f} GFLOP/s ({rate_source}, the best "
        f"one-thread product of [J r]^T with itself measured in each round: "
        f"{', '.join(f'{source} {value:.1f}' for source, value in rates.items())}) = **{floor_ms:.4f} ms per "
        f"seed-iteration**; counting J^T J at the symmetric product's P (P + 1) R FLOPs, {symmetric_flops / 1e6:.2f} "
        f"MFLOP = {symmetric_floor_ms:.4f} ms.",
        "",
        "| trainer | seeds | ms per seed-iteration | x floor | x symmetric floor | median final loss |",
        "|---|---|---|---|---|---|",
    ]
    for row in suite:
        lines.append(
            f"| suite ({row['variant']}), batch S = {row['seeds']} | {row['seeds']} | "
            f"{row['ms_per_seed_iteration']:.4f} | {row['times_floor']:.2f} | {row['times_symmetric_floor']:.2f} | "
            f"{row['median_final_loss']:.3e} |"
        )
    for peer, row in peers.items():
        lines.append(
            f"| {peer} | {row['seeds']} | {row['ms_per_seed_iteration']:.4f} | "
            f"{row['ms_per_seed_iteration'] / floor_ms:.1f} | "
            f"{row['ms_per_seed_iteration'] / symmetric_floor_ms:.1f} | "
            f"{np.median(row['final_losses']):.3e} |"
        )
    lines += [
        "",
        f"Speed-up of the suite ({labels[variants[0]]}) over each peer (peer ms / suite ms, per seed-iteration):",
        "",
    ]
    lines.append("| peer | " + " | ".join(f"S = {S}" for S in SUITE_BATCHES) + " | final loss suite / peer |")
    lines.append("|---|" + "---|" * (len(SUITE_BATCHES) + 1))
    for peer, row in peers.items():
        cells = " | ".join(f"{row['speedup_by_batch'][str(S)]:.1f}x" for S in SUITE_BATCHES)
        lines.append(
            f"| {peer} | {cells} | geometric mean {row['suite_over_peer_loss_geomean']:.3g}, suite lower or equal on "
            f"{row['suite_loss_lower_or_equal']} of {row['seeds']} seeds |"
        )
    Record(
        name, "Levenberg-Marquardt throughput: the suite against its FLOP floor and scipy",
        command_line("lm_throughput"), protocol + ".", report,
    ).write(lines, args.out)  # fmt: skip
    plot(report, args.out, name)


if __name__ == "__main__":
    main()
