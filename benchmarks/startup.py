"""Start-up cost of the command line: ``python benchmarks/startup.py [--rounds 5]``.

Runs each command as a whole process, interleaved over rounds, and reads its CPU time (user + system, from
``getrusage`` of the finished child) beside the interpreter alone and the imports a command may need: numpy (every
command), pyarrow's parquet reader (``runs``), scipy.integrate (duffing-bb's simulator, which ``problems``
linearizes), and the heavy ones a command that trains nothing should not load: torch, numba, pandas. Every
sub-command's ``--help`` is timed too, and each command reports which of the heavy packages it imported. Writes
reports/benchmarks/startup.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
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


def cpu_seconds(statement: str, cwd: Path = ROOT, env: dict[str, str] | None = None) -> tuple[float, str]:
    """CPU seconds (user + system) of a fresh interpreter running ``statement`` in ``cwd`` (with ``env``, default
    this process's environment), and what it printed."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run(
        [sys.executable, "-c", statement], capture_output=True, text=True, cwd=cwd, env=env, check=True
    )
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), done.stdout.strip()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error("--rounds must be at least 1")
    statements = {**FLOORS, **{name: command_statement(argv) for name, argv in COMMANDS.items()}}
    times = {name: [] for name in statements}
    imported = {}
    for _ in range(args.rounds):  # interleaved: every statement once per round
        for name, statement in statements.items():
            seconds, printed = cpu_seconds(statement)
            times[name].append(seconds)
            if name in COMMANDS:
                imported[name] = printed.splitlines()[-1].split(",") if printed else []
    from suite.provenance import machine_description

    report = {
        "machine": machine_description(),
        "rounds": args.rounds,
        "cpu_s": {name: float(np.median(values)) for name, values in times.items()},
        "cpu_s_all": times,
        "imports": imported,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "startup.json").write_text(json.dumps(report, indent=2) + "\n")
    lines = [
        "# Start-up CPU of the command line",
        "",
        f"`python benchmarks/startup.py --rounds {args.rounds}`; {report['machine']}. Each line a whole process, CPU "
        "seconds (user + system), median of the interleaved rounds (min-max in brackets).",
        "",
        "| process | CPU s | heavy packages it imported |",
        "|---|---|---|",
    ]
    for name, values in times.items():
        packages = ", ".join(imported[name]) or "none" if name in imported else ""
        lines.append(f"| `{name}` | {report['cpu_s'][name]:.2f} ({min(values):.2f}-{max(values):.2f}) | {packages} |")
    over = [name for name in COMMANDS if report["cpu_s"][name] > GOAL_S]
    lines += [
        "",
        f"Commands over the goal of {GOAL_S} s: " + (", ".join(f"`{name}`" for name in over) or "none") + ".",
    ]
    (args.out / "startup.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
