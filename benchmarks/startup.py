"""Start-up cost of the command line: ``python -m benchmarks startup [--rounds 5]``.

Runs each command as a whole process, interleaved over rounds, and reads its CPU time (user + system, from
``getrusage`` of the finished child) beside the interpreter alone and the imports a command may need: numpy (every
command), pyarrow's parquet reader (``runs``), scipy.integrate (duffing-bb's simulator, which ``problems``
linearizes), and the heavy ones a command that trains nothing should not load: torch, numba, pandas. Every
sub-command's ``--help`` is timed too, and each command reports which of the heavy packages it imported.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from benchmarks.harness import RECORDS, Record, children_cpu, command_line, interleaved, median, python_process

HEAVY = ("torch", "numba", "scipy", "pandas", "pyarrow", "mlflow", "dvc", "matplotlib", "seaborn", "joblib")
# name -> the Python statement the process runs
FLOORS = {
    "python (interpreter alone)": "pass",
    "import numpy": "import numpy",
    "import numpy, pyarrow.parquet": "import numpy, pyarrow.parquet",
    "import numpy, scipy.integrate": "import numpy, scipy.integrate",
    "import numpy, scipy.linalg": "import numpy, scipy.linalg",
    "import torch": "import torch",
    "import numba": "import numba",
    "import pandas": "import pandas",
}
SUBCOMMANDS = ("problems", "solvers", "check", "solve", "run", "runs", "sync", "restamp", "observe")
GOAL_S = 0.5  # issue 38's goal 3: a command that trains nothing starts in at most this much CPU
# name -> the command line's arguments
COMMANDS = {
    f"obsbench {line}": line.split()
    for line in (
        "--help",
        *(f"{command} --help" for command in SUBCOMMANDS),
        "solvers",
        "problems",
        "runs --store results/fast",
        "solve --problem bp1 --solver power-series --order 6",
    )
}


def command_statement(arguments: list[str]) -> str:
    """Run the CLI in-process as the console script does, then print the heavy packages it imported."""
    return (
        "import sys, contextlib, io\n"
        "from suite.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):\n"
        "    try:\n"
        f"        main({arguments!r})\n"
        "    except SystemExit:\n"
        "        pass\n"
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--out", type=Path, default=RECORDS)
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error("--rounds must be at least 1")
    statements = {**FLOORS, **{name: command_statement(argv) for name, argv in COMMANDS.items()}}
    imported: dict[str, list[str]] = {}

    def variant(name: str, statement: str):
        def run() -> None:
            printed = python_process(statement)
            if name in COMMANDS:
                imported[name] = printed.splitlines()[-1].split(",") if printed else []

        return run

    times = interleaved({name: variant(name, s) for name, s in statements.items()}, args.rounds, clock=children_cpu)
    medians = {name: median(values) for name, values in times.items()}
    lines = ["| process | CPU s | heavy packages it imported |", "|---|---|---|"]
    for name, values in times.items():
        packages = ", ".join(imported[name]) or "none" if name in imported else ""
        lines.append(f"| `{name}` | {medians[name]:.2f} ({min(values):.2f}-{max(values):.2f}) | {packages} |")
    over = [name for name in COMMANDS if medians[name] > GOAL_S]
    lines += ["", f"Commands over the goal of {GOAL_S} s: " + (", ".join(f"`{n}`" for n in over) or "none") + "."]
    Record(
        "startup",
        "Start-up CPU of the command line",
        command_line("startup"),
        "Each line a whole process, CPU seconds (user + system), median of the interleaved rounds (min-max in "
        "brackets).",
        {"rounds": args.rounds, "cpu_s": medians, "cpu_s_all": times, "imports": imported},
    ).write(lines, args.out)


if __name__ == "__main__":
    main()
