"""What MLflow tracking adds to a user's short ``obsbench run``, in wall time (the goal: at most 5%) and CPU.

``python -m benchmarks tracking_short_run [--rounds 3] [--repeats 32] [--iterations 100]``: the command
``obsbench run --problem bp1 --solver pinn-greedy --repeats R --set max_iterations=I`` with its default workers,
tracked (a fresh SQLite ``mlflow.db``) against ``--no-tracking``, each in a fresh folder (fresh store), the two
interleaved over the rounds. Wall seconds of the whole process; CPU seconds of it and its workers (reaped
children). Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.harness import RECORDS, Record, children_cpu, command_line, interleaved, median

GOAL = 0.05


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=32)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--out", type=Path, default=RECORDS)
    args = parser.parse_args()
    obsbench = str(Path(sys.executable).with_name("obsbench"))
    base = [obsbench, "run", "--problem", "bp1", "--solver", "pinn-greedy", "--repeats", str(args.repeats),
            "--set", f"max_iterations={args.iterations}"]  # fmt: skip
    cpu: dict[str, list[float]] = {"tracked": [], "untracked": []}

    def variant(name: str, extra: list[str]):
        def run() -> None:
            with tempfile.TemporaryDirectory() as folder:
                started = children_cpu()
                command = [*base, "--store", str(Path(folder) / "results"), *extra]
                subprocess.run(command, cwd=folder, check=True, capture_output=True)
                cpu[name].append(children_cpu() - started)

        return run

    variants = {
        "tracked": variant("tracked", ["--tracking-uri", "sqlite:///mlflow.db"]),
        "untracked": variant("untracked", ["--no-tracking"]),
    }
    variant("untracked", ["--no-tracking"])()  # warm-up: the compiled kernels' cache and the page cache
    cpu["untracked"].clear()
    wall = interleaved(variants, args.rounds, clock=time.perf_counter)
    added = median(wall["tracked"]) / median(wall["untracked"]) - 1
    cpu_added = median(cpu["tracked"]) / median(cpu["untracked"]) - 1
    lines = [
        "| variant | wall s per round | median wall s | CPU s per round | median CPU s |",
        "|---|---|---|---|---|",
        *(
            f"| {name} | {', '.join(f'{v:.2f}' for v in wall[name])} | {median(wall[name]):.2f} | "
            f"{', '.join(f'{v:.2f}' for v in cpu[name])} | {median(cpu[name]):.2f} |"
            for name in variants
        ),
        "",
        f"Tracking adds {100 * added:+.1f}% wall time (goal: at most {100 * GOAL:.0f}%: "
        f"{'met' if added <= GOAL else 'NOT met'}) and {100 * cpu_added:+.1f}% CPU time.",
    ]
    Record(
        "tracking_short_run",
        "MLflow tracking on a short obsbench run",
        command_line("tracking_short_run"),
        f"`{' '.join(Path(part).name if i == 0 else part for i, part in enumerate(base))}`, tracked against "
        f"--no-tracking, fresh store and database each, {args.rounds} interleaved rounds after one warm-up.",
        {"wall_s": wall, "cpu_s": cpu, "wall_added": added, "cpu_added": cpu_added, "goal": GOAL},
    ).write(lines, args.out)


if __name__ == "__main__":
    main()
