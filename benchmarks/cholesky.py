"""Benchmark: the LM's damped Cholesky solve against the row-by-row one it replaced and against LAPACK's factor.

Run on purpose: ``python -m benchmarks cholesky`` (under a minute). One core, CPU time (``time.process_time``),
``--rounds`` interleaved rounds (medians over rounds; in each round the best of 5 timings of ``--calls`` calls).
Each variant solves (J^T J + 1e-3 I) d = -g for J (8P x P) standard normal, at the PINNs' sizes: P = 57 (the paper's
2-5-5-2 network) and P = 114 (bp1's single-domain 2-8-8-2 network of the fast profile):

  * suite: ``solvers.levenberg_marquardt._cholesky_solve``, left-looking, four rows at a time against each earlier
    row (one load of that row for four dot products);
  * row by row: the same factorisation one row's dot products at a time, as the LM computed it before (copied
    here, compiled the same way);
  * LAPACK: numba's ``np.linalg.cholesky`` (LAPACK's dpotrf) on the damped matrix, then the same triangular
    solves: the strongest peer a user of numba would pick;
  * floor: P^3 / 3 + 2 P^2 FLOPs at the best one-thread product rate measured in the same round
    (``lm_throughput.product_rates``).

The suite's and the row-by-row solve's bits are compared on ``--systems`` random systems (1 to 139 parameters,
columns scaled over e^-8 .. e^8, damping 1e-16 .. 1e2): the stored results stay valid only where they agree.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_variable] = "1"  # one core, before numpy loads its BLAS

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

import solvers.levenberg_marquardt as lm  # noqa: E402
from benchmarks.harness import RECORDS, Record, command_line, interleaved, least  # noqa: E402
from benchmarks.lm_throughput import product_rates  # noqa: E402

SIZES = (57, 114)


@njit(cache=True, fastmath=False, error_model="numpy")
def row_by_row(normal, gradient, shift, L, y, step, sums) -> bool:
    """The LM's solve before the four-row factorisation (``sums`` unused, for one signature)."""
    P = gradient.shape[0]
    for i in range(P):
        for j in range(i + 1):
            value = normal[i, j] - lm._dot(L[i], L[j], j)
            if i == j:
                value += shift[i]
                if not value > 0.0:
                    return False
                L[i, i] = np.sqrt(value)
            else:
                L[i, j] = value / L[j, j]
    lm.triangular_solves(L, gradient, y, step)
    return True


@njit(cache=True, fastmath=False, error_model="numpy")
def lapack(normal, gradient, shift, L, y, step, sums) -> bool:
    """dpotrf on the damped matrix, then the suite's triangular solves."""
    damped = normal.copy()
    for i in range(gradient.shape[0]):
        damped[i, i] += shift[i]
    L[:, :] = np.linalg.cholesky(damped)
    lm.triangular_solves(L, gradient, y, step)
    return True


@njit(cache=True)
def _loop(solve, calls, normal, gradient, shift, L, y, step, sums):
    ok = True
    for _ in range(calls):
        ok &= solve(normal, gradient, shift, L, y, step, sums)
    return ok


VARIANTS = {
    "suite (four rows at a time)": lm._cholesky_solve,
    "row by row (before)": row_by_row,
    "LAPACK dpotrf": lapack,
}


def system(P: int, rng: np.random.Generator):
    J = rng.standard_normal((8 * P, P))
    return J.T @ J, rng.standard_normal(P), np.full(P, 1e-3)


def microseconds(solve, arrays, calls: int) -> float:
    P = len(arrays[1])
    buffers = (np.zeros((P, P)), np.empty(P), np.empty(P), np.empty(4))
    _loop(solve, 1, *arrays, *buffers)
    return least(lambda: _loop(solve, calls, *arrays, *buffers), 5) / calls * 1e6


def same_bits(systems: int, seed: int = 1) -> tuple[int, int]:
    """(systems where the suite's and the row-by-row solve agree in every bit of L and the step, systems)."""
    rng = np.random.default_rng(seed)
    agree = 0
    for _ in range(systems):
        P = int(rng.integers(1, 140))
        J = rng.standard_normal((int(rng.integers(P, 8 * P + 2)), P)) * np.exp(rng.uniform(-8, 8, P))
        normal, gradient = J.T @ J, rng.standard_normal(P)
        shift = np.full(P, 10.0 ** rng.uniform(-16, 2))
        results = []
        for solve in (lm._cholesky_solve, row_by_row):
            L, step = np.zeros((P, P)), np.empty(P)
            ok = solve(normal, gradient, shift, L, np.empty(P), step, np.empty(4))
            results.append((ok, np.tril(L), step))
        (ok_a, L_a, d_a), (ok_b, L_b, d_b) = results
        agree += ok_a == ok_b and (not ok_a or (np.array_equal(L_a, L_b) and np.array_equal(d_a, d_b)))
    return agree, systems


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (medians are reported)")
    parser.add_argument("--calls", type=int, default=5000, help="solves per timing")
    parser.add_argument("--systems", type=int, default=1000, help="random systems whose bits are compared")
    parser.add_argument("--out", type=Path, default=RECORDS)
    args = parser.parse_args()
    for name in ("rounds", "calls", "systems"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    rng = np.random.default_rng(0)
    systems = {P: system(P, rng) for P in SIZES}
    rates: list[float] = []
    timings: dict[str, list[float]] = {}

    def variant(name: str, solve, arrays):
        def run() -> None:
            timings.setdefault(name, []).append(microseconds(solve, arrays, args.calls))

        return run

    variants = {"gflops": lambda: rates.append(max(product_rates().values()))}
    variants |= {f"{name}, P = {P}": variant(f"{name}, P = {P}", solve, arrays)
                 for P, arrays in systems.items() for name, solve in VARIANTS.items()}  # fmt: skip
    interleaved(variants, args.rounds, clock=time.process_time)  # each variant times its own best of 5 calls
    medians = {"gflops": float(np.median(rates))} | {key: float(np.median(values)) for key, values in timings.items()}
    agree, compared = same_bits(args.systems)
    floors = {P: (P**3 / 3 + 2 * P**2) / (medians["gflops"] * 1e9) * 1e6 for P in SIZES}
    lines = [
        f"Floor: P^3/3 + 2 P^2 FLOPs at {medians['gflops']:.1f} GFLOP/s (the best one-thread product measured in "
        "the same rounds).",
        "",
        "| variant | " + " | ".join(f"P = {P}: us per solve (x suite, x floor)" for P in SIZES) + " |",
        "|---|" + "---|" * len(SIZES),
    ]
    for name in VARIANTS:
        cells = []
        for P in SIZES:
            value = medians[f"{name}, P = {P}"]
            suite = medians[f"{next(iter(VARIANTS))}, P = {P}"]
            cells.append(f"{value:.2f} ({value / suite:.2f}x, {value / floors[P]:.1f}x)")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += [
        "| floor | " + " | ".join(f"{floors[P]:.2f}" for P in SIZES) + " |",
        "",
        f"The suite's solve and the row-by-row one agree in every bit of the factor and the step on {agree} of "
        f"{compared} random systems (1 to 139 parameters), so the results stored before the change stay valid on "
        "this machine.",
    ]
    Record(
        "cholesky",
        "The LM's damped Cholesky solve",
        command_line("cholesky"),
        f"One core, CPU time. (J^T J + 1e-3 I) d = -g, J (8P x P) standard normal; {args.rounds} interleaved rounds "
        f"(medians), best of 5 timings of {args.calls} solves each.",
        {"medians_us": medians, "floor_us": {str(P): floor for P, floor in floors.items()},
         "same_bits": {"agree": agree, "systems": compared}, "rounds_us": timings, "gflops_rounds": rates},
    ).write(lines, args.out)  # fmt: skip


if __name__ == "__main__":
    main()
