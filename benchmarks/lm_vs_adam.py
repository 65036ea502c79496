"""Benchmark: Levenberg-Marquardt (the paper's optimizer) against Adam (the public learned-observer codes'),
time to accuracy on bp1 and bp2.

Run by dvc.yaml's ``lm-vs-adam`` stage, or on purpose: ``python -m benchmarks lm_vs_adam`` (a few minutes; one core
is used). Both train the paper's 2-5-5-2 sigmoid network on the paper's loss over the greedy schedule (``pinn-greedy``,
and ``pinn-adam`` with ``schedule_of=greedy`` both full batch and in the public codes' mini-batch recipe; every
other setting the paper's or the recipe's), on the same seeds, at a ladder of budgets per stage (iterations of the
LM and of full-batch Adam, epochs of the mini-batch recipe, its early stopping on), every cell once per round
(``--rounds``, interleaved). Per budget: the CPU seconds per repeat (``time.process_time`` of the whole solve
divided by the seeds, one torch thread; the median over rounds), the loss evaluations per
repeat (trial points of the LM, gradient evaluations of Adam), and L_inf(T1 - T1_hat) on the 20x20 Chebyshev test
grid (median, 5th and 95th percentile over seeds).

Writes the record lm_vs_adam (.json, .md), lm_vs_adam.tex (a LaTeX table the report inputs) and .png/.pdf.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_variable] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from benchmarks.harness import RECORDS, Record, command_line, interleaved, median  # noqa: E402
from problems import get_problem  # noqa: E402
from solvers import build_solver  # noqa: E402
from suite import reporting  # noqa: E402
from suite.core.seeds import repeat_seeds  # noqa: E402
from suite.evaluation import score  # noqa: E402

# variant -> (solver, the setting its budget sets, other settings, budgets per stage)
VARIANTS = {
    "Levenberg-Marquardt": ("pinn-greedy", "max_iterations", {}, (10, 30, 100, 300)),
    "Adam, full batch": ("pinn-adam", "max_iterations", {"full_batch": "true"}, (30, 100, 300, 1000)),
    "Adam, mini-batch recipe": ("pinn-adam", "epochs", {}, (30, 100, 300, 1000)),
}


def run(problem_name: str, variant: str, budget: int, seeds: list[int]) -> list:
    """The cell's solutions (one per seed)."""
    solver_name, key, settings, _ = VARIANTS[variant]
    return build_solver(solver_name, {**settings, key: str(budget)}).solve(get_problem(problem_name), seeds)


def cell(problem_name: str, variant: str, budget: int, solutions: list, seconds: float) -> dict:
    """The table's row of a cell: its CPU seconds per repeat, evaluations, loss and T1's L_inf error."""
    problem = get_problem(problem_name)
    errors = np.array([score(problem, s)["T1_Linf"] for s in solutions])
    finite = errors[np.isfinite(errors)]
    stats = [float(np.percentile(finite, q)) if len(finite) else float("nan") for q in (50, 5, 95)]
    return {
        "problem": problem_name,
        "optimizer": variant,
        "budget per stage": budget,
        "seeds": len(solutions),
        "cpu_s_per_repeat": seconds / len(solutions),
        "loss_evaluations_per_repeat": float(np.mean([s.stats["evaluations"] for s in solutions])),
        "median_loss": float(np.median([s.stats["loss"] for s in solutions])),
        "T1_Linf_median": stats[0],
        "T1_Linf_p5": stats[1],
        "T1_Linf_p95": stats[2],
    }


def plot(frame: pd.DataFrame, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from suite.figures import colour_of, marker_of

    problems = list(dict.fromkeys(frame["problem"]))
    figure, axes = plt.subplots(2, len(problems), figsize=(5.4 * len(problems), 8.0), squeeze=False,
                                layout="constrained")  # fmt: skip
    for column, problem_name in enumerate(problems):
        for row, (x, label) in enumerate(
            (("cpu_s_per_repeat", "CPU s per repeat (one core)"), ("loss_evaluations_per_repeat", "loss evaluations"))
        ):
            ax = axes[row, column]
            for optimizer, group in frame[frame["problem"] == problem_name].groupby("optimizer", sort=False):
                # the solver's colour and marker in every figure (pinn-greedy, pinn-adam); Adam's two recipes
                # told apart by the line
                title = "PINN greedy" if optimizer.startswith("Levenberg") else "PINN Adam"
                colour, line = colour_of(title), "--" if "full batch" in optimizer else "-"
                ax.plot(group[x], group["T1_Linf_median"], marker=marker_of(title), color=colour, linestyle=line,
                        label=f"{optimizer}: median, 5th-95th percentile")  # fmt: skip
                ax.fill_between(group[x], group["T1_Linf_p5"], group["T1_Linf_p95"], color=colour, alpha=0.2)
            ax.set(xscale="log", yscale="log", xlabel=label, ylabel=r"$L_\infty(\hat T_1 - T_1)$", title=problem_name)
            ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8, frameon=False)
    figure.suptitle("Time to accuracy, greedy schedule: Levenberg-Marquardt against Adam")
    figure.savefig(out / "lm_vs_adam.png", dpi=120)
    figure.savefig(out / "lm_vs_adam.pdf", metadata={"CreationDate": None})  # the same bytes every run
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--problems", default="bp1,bp2")
    parser.add_argument("--rounds", type=int, default=1, help="interleaved rounds (the median CPU time is kept)")
    parser.add_argument("--out", type=Path, default=RECORDS)
    parser.add_argument("--plot-only", action="store_true", help="redraw from the saved JSON")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.plot_only:
        frame = pd.DataFrame(json.loads((args.out / "lm_vs_adam.json").read_text())["rows"])
    else:
        for variant in VARIANTS:  # compile the kernels and warm up before anything is timed
            run("bp1", variant, 2, [0])
        solutions: dict[tuple, list] = {}

        def variant_cell(key: tuple):
            def solve() -> None:
                solutions[key] = run(*key, repeat_seeds(0, key[0], "lm-vs-adam", args.seeds))

            return solve

        keys = [(problem_name, variant, budget) for problem_name in args.problems.split(",")
                for variant, (*_, budgets) in VARIANTS.items() for budget in budgets]  # fmt: skip
        seconds = interleaved({key: variant_cell(key) for key in keys}, args.rounds, clock=time.process_time)
        rows = [cell(*key, solutions[key], median(seconds[key])) for key in keys]
        frame = pd.DataFrame(rows)
    shown = frame.assign(
        **{
            "Linf(T1) median (p5, p95)": [
                reporting.format_cell((r.T1_Linf_median, r.T1_Linf_p5, r.T1_Linf_p95)) for r in frame.itertuples()
            ],
            "CPU s per repeat": frame["cpu_s_per_repeat"].map(reporting.format_number),
            "loss evaluations": frame["loss_evaluations_per_repeat"].map(lambda v: f"{v:.0f}"),
            "median loss": frame["median_loss"].map(reporting.format_number),
        }
    ).set_index(["problem", "optimizer", "budget per stage"])[
        ["CPU s per repeat", "loss evaluations", "median loss", "Linf(T1) median (p5, p95)"]
    ]
    caption = (
        f"Levenberg-Marquardt against Adam on the paper's network, loss and greedy schedule ({int(frame['seeds'][0])} "
        "seeds per cell, the same seeds for both; benchmarks/lm_vs_adam.py, the lm-vs-adam stage, on a "
        "2-core x86_64 machine, one core). Budget per stage: LM and full-batch Adam iterations (learning rate 1e-2 "
        "decaying exponentially to 1e-4 over each stage), or epochs of the mini-batch recipe (inputs and outputs "
        "standardised, mini-batches of 64 rows, cosine schedule from 1e-2 to 1e-4, early stopping after 50 epochs "
        "without a better validation loss, the best iterate kept); its median loss is its own, in the recipe's "
        "standardised variables on its training split, not comparable with the other rows'."
    )
    latex = reporting.to_latex(shown, caption, "ours:lm-vs-adam", fit_width=True, longtable=True)  # 24 rows of 2 lines
    (args.out / "lm_vs_adam.tex").write_text(latex)
    if not args.plot_only:
        Record(
            "lm_vs_adam", "Levenberg-Marquardt against Adam, time to accuracy", command_line("lm_vs_adam"),
            f"One torch thread, CPU time of each cell's whole solve over its seeds, {args.rounds} interleaved "
            "round(s), the median kept.", {"rows": rows},
        ).write([reporting.to_markdown(shown, caption)], args.out)  # fmt: skip
    plot(frame, args.out)


if __name__ == "__main__":
    main()
