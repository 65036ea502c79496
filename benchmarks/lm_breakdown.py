"""Benchmark: where one Levenberg-Marquardt iteration's time goes, beside its FLOP floor.

Run on purpose: ``python benchmarks/lm_breakdown.py`` (under a minute). One core (one torch thread, one BLAS
thread), CPU time (``time.process_time``), bp1's last greedy stage with the paper's 2-5-5-2 network (P = 57,
R = 456, the protocol of ``benchmarks/lm_throughput.py``), S seeds per batch, ``--rounds`` interleaved rounds
(medians over rounds).

  * whole LM: ``levenberg_marquardt`` for ``--iterations`` iterations, with its three calls timed inside it:
    ``_propose`` (damped Cholesky solve and trial point), the linearisation (the compiled kernel, then
    the J^T J product for [J r]^T [J r] (``--gram-product``: ``syrk``, the profiles', or ``bmm``) and the
    buffer's copies) and ``_update`` (acceptance and state copy);
  * the kernel's parts, each in a compiled loop over one network: forward pass, pinning derivative,
    back-propagation, Jacobian fill;
  * the floor: 2 P^2 R + 2 P R + P^3 / 3 + 2 P^2 FLOPs at the round's best product rate
    (``lm_throughput.product_rates``: torch.bmm and numpy's matmul over 57-64 rows, the tiled symmetric product
    at its own FLOPs; lm_throughput's floor), and the same with J^T J at the symmetric P (P + 1) R FLOPs;
  * with ``--gram-product tiled`` the product runs inside the compiled kernel, each network's right after its
    Jacobian: its share is ``gram_tiled`` timed on one network alone, and the kernel's the rest of the call;
  * the fair peer of ``lm_throughput.py`` (scipy's MINPACK ``lm`` with the exact Jacobian, ``--peer-seeds``
    seeds looped), in the same rounds: the budget per seed-iteration that being 10x faster than it leaves,
    set against what the iteration spends outside the J^T J product.

Writes reports/benchmarks/lm_breakdown.json and .md.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_variable] = "1"  # one core, before numpy and torch load their BLAS

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from numba import njit  # noqa: E402

import solvers.levenberg_marquardt as lm  # noqa: E402
import solvers.pinn_kernel as pk  # noqa: E402
from suite.provenance import machine_description  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lm_throughput import best_cpu_seconds, iteration_flops, product_rates, run_peer, stage_kernel  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 2000  # kernel-part calls per timing
PEER = "scipy-lm-exact"
SPEED_UP_GOAL = 10  # issue 15's goal 2: at least 10x the fair peer at S >= 16
PRODUCT_PART = "J^T J product and copies"
TILED_PART = "J^T J tiled product"  # with --gram-product tiled, timed alone (it runs inside the kernel's call)


@njit
def _time_forward(reps, theta, sizes, offsets, code, linear, hs, slopes, out, bits, poly):
    for _ in range(reps):
        pk._forward(theta, sizes, offsets, code, linear, hs, slopes, out, bits, poly)


@njit
def _time_pinning(reps, theta, sizes, offsets, code, D, dD, buffers):
    for _ in range(reps):
        pk._pinning(theta, sizes, offsets, code, D, dD, True, buffers)


@njit
def _time_backpropagation(reps, theta, sizes, offsets, slopes, G):
    for _ in range(reps):
        pk._backpropagate(theta, sizes, offsets, slopes, G)


@njit
def _time_gram(reps, jt, gram):
    for _ in range(reps):
        pk.gram_tiled(jt, gram)


@njit
def _time_fill(reps, sizes, offsets, A, G, GA, hs, dD, weights, M, K, jt):
    for _ in range(reps):
        pk._fill_jacobian(sizes, offsets, A, G, GA, hs, dD, weights, M, K, jt)


def kernel_parts(kernel, theta: np.ndarray) -> dict[str, float]:
    """Microseconds per network of each part of the compiled kernel (one network, its buffers hot)."""
    k = kernel
    n, P, L = k.n, k.P, len(k.sizes) - 1
    hs, slopes, bits, poly = pk._layer_buffers(k.sizes, k.X)
    width, Q = hs.shape[1], k.X.shape[0]
    out, G, GA = np.zeros((n, Q)), np.zeros((L, n, width, Q)), np.zeros((n, width, k.M))
    for q in range(n):
        G[L - 1, q, q] = 1.0
    D, dD, buffers = np.zeros((n, n)), np.zeros((n, n, P)), pk._pinning_buffers(k.sizes, P)
    jt = np.zeros((P + 1, k.R))
    pk._forward(theta, k.sizes, k.offsets, k.code, k.linear, hs, slopes, out, bits, poly)
    layout = (k.sizes, k.offsets, k.code, k.linear)
    cases = {
        "forward pass": (_time_forward, (theta, *layout, hs, slopes, out, bits, poly)),
        "pinning derivative": (_time_pinning, (theta, k.sizes, k.offsets, k.code, D, dD, buffers)),
        "back-propagation": (_time_backpropagation, (theta, k.sizes, k.offsets, slopes, G)),
        "Jacobian fill": (_time_fill, (k.sizes, k.offsets, k.A, G, GA, hs, dD, k.weights, k.M, k.K, jt)),
    }
    if k.gram_product == "tiled":
        rows = np.random.default_rng(0).standard_normal((P + 1, k.R))
        cases[TILED_PART] = (_time_gram, (rows, np.empty((P + 1, P + 1))))
    result = {}
    for name, (loop, arguments) in cases.items():
        loop(1, *arguments)
        best = best_cpu_seconds(lambda loop=loop, arguments=arguments: loop(REPEATS, *arguments), 5)
        result[f"kernel part, one network alone: {name}"] = best / REPEATS * 1e6
    return result


def whole_lm(kernel, options, theta0: np.ndarray, iterations: int) -> dict[str, float]:
    """Microseconds per seed-iteration of the whole LM and of the calls inside it."""
    spent = {"propose": 0.0, "kernel": 0.0, "linearise": 0.0, "update": 0.0}

    def timed(function, key):
        def wrapper(*arguments):
            started = time.process_time()
            value = function(*arguments)
            spent[key] += time.process_time() - started
            return value

        return wrapper

    original = (lm._propose, lm._update, kernel._call)
    lm._propose, lm._update = timed(lm._propose, "propose"), timed(lm._update, "update")
    kernel._call = timed(kernel._call, "kernel")
    linearise = timed(kernel.residual_and_normal_equations, "linearise")
    try:
        opts = dataclasses.replace(options, max_iterations=iterations, xtol=1e-300)
        started = time.process_time()
        lm.levenberg_marquardt(torch.as_tensor(theta0), linearise, opts)
        total = time.process_time() - started
    finally:
        lm._propose, lm._update = original[0], original[1]
        del kernel._call  # the instance attribute; the class's method shows through again
    scale = 1e6 / (len(theta0) * iterations)
    return {
        "whole LM": total * scale,
        "kernel (residuals and J)": spent["kernel"] * scale,
        PRODUCT_PART: (spent["linearise"] - spent["kernel"]) * scale,
        "damped Cholesky solve (_propose)": spent["propose"] * scale,
        "acceptance (_update)": spent["update"] * scale,
        "the rest (Python)": (total - sum(spent[key] for key in ("propose", "linearise", "update"))) * scale,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=64, help="seeds per batch S")
    parser.add_argument("--iterations", type=int, default=100, help="LM iterations per seed")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (medians are reported)")
    parser.add_argument(
        "--gram-product",
        choices=pk.GRAM_PRODUCTS,
        default="syrk",
        help="the suite's J^T J product (the fast profile's is tiled, the paper profile's syrk)",
    )
    parser.add_argument("--peer-seeds", type=int, default=6, help="seeds the peer (scipy lm, exact J) runs each round")
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    args = parser.parse_args()
    for name in ("seeds", "iterations", "rounds", "peer_seeds"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    torch.set_num_threads(1)
    _, kernel, options = stage_kernel(gram_product=args.gram_product)
    P, R = kernel.P, kernel.R
    theta0 = np.random.default_rng(0).normal(scale=0.5, size=(args.seeds, P))
    whole_lm(kernel, options, theta0, 2)  # compile and warm up
    rounds = []
    for _ in range(args.rounds):
        rate = max(product_rates().values())  # lm_throughput's floor: the best product
        lm_parts = whole_lm(kernel, options, theta0, args.iterations)
        parts = kernel_parts(kernel, theta0[0])
        if args.gram_product == "tiled":  # the product ran inside the kernel's call: move its share
            tiled = parts.pop(f"kernel part, one network alone: {TILED_PART}")
            lm_parts["kernel (residuals and J)"] -= tiled
            lm_parts[PRODUCT_PART] += tiled
        rounds.append({"gflops": rate, **lm_parts, **parts})
        rounds[-1][f"peer: {PEER}"] = 1e6 * run_peer(kernel, PEER, theta0[: args.peer_seeds], args.iterations)[0]
    medians = {key: float(np.median([row[key] for row in rounds])) for key in rounds[0]}
    flops, symmetric_flops = iteration_flops(P, R), iteration_flops(P, R, symmetric=True)
    floor_us = flops / (medians["gflops"] * 1e9) * 1e6
    symmetric_floor_us = symmetric_flops / (medians["gflops"] * 1e9) * 1e6
    report = {
        "machine": f"{machine_description()}; one core, CPU time",
        "protocol": f"bp1 last greedy stage, P = {P}, R = {R}, S = {args.seeds}, {args.iterations} iterations, "
        f"J^T J by {args.gram_product}; the peer {PEER} on {min(args.peer_seeds, args.seeds)} seeds, "
        f"{args.rounds} interleaved rounds (medians)",
        "gram_product": args.gram_product,
        "floor_us_per_seed_iteration": floor_us,
        "symmetric_floor_us_per_seed_iteration": symmetric_floor_us,
        "medians_us": medians,
        "rounds": rounds,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    peer_us = medians[f"peer: {PEER}"]
    budget_us = peer_us / SPEED_UP_GOAL
    # what an iteration spends besides the J^T J product: whole_lm's parts but the whole and the product
    outside_us = sum(medians[key] for key in lm_parts if key not in ("whole LM", PRODUCT_PART))
    report["goal_2"] = {
        "peer_us": peer_us,
        "budget_us": budget_us,
        "outside_product_us": outside_us,
        "left_for_the_product_us": budget_us - outside_us,
    }
    (args.out / "lm_breakdown.json").write_text(json.dumps(report, indent=2) + "\n")
    lines = [
        "# Where one Levenberg-Marquardt iteration's time goes",
        "",
        f"Machine: {report['machine']}. Protocol: {report['protocol']}.",
        "",
        f"FLOP floor: {flops / 1e6:.2f} MFLOP per iteration at {medians['gflops']:.1f} GFLOP/s (the best product) = "
        f"**{floor_us:.1f} us per seed-iteration**.",
        "",
        "| part | us per seed-iteration | x floor |",
        "|---|---|---|",
    ]
    for key, value in medians.items():
        if key != "gflops":
            lines.append(f"| {key} | {value:.1f} | {value / floor_us:.2f} |")
    symmetric_us = P * (P + 1) * R / (medians["gflops"] * 1e9) * 1e6
    lines += [
        "",
        f"**Against the fair peer** ({PEER}, in the same rounds): {peer_us:.1f} us per seed-iteration, "
        f"{peer_us / medians['whole LM']:.1f}x the suite's whole LM. Being {SPEED_UP_GOAL}x faster than it leaves "
        f"{budget_us:.1f} us per seed-iteration. Outside the J^T J product the iteration spends {outside_us:.1f} us "
        f"(kernel, Cholesky solve, acceptance, Python), so {budget_us - outside_us:.1f} us would be left for the "
        f"product, whose symmetric FLOPs (P (P + 1) R) take {symmetric_us:.1f} us at the floor's rate (the "
        "rounds' median).",
        "",
        f"**Against the symmetric floor** ({symmetric_flops / 1e6:.2f} MFLOP per iteration, J^T J at P (P + 1) R, at "
        f"the same rate: {symmetric_floor_us:.1f} us): the whole LM is {medians['whole LM'] / symmetric_floor_us:.2f}x "
        "it.",
    ]
    (args.out / "lm_breakdown.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
