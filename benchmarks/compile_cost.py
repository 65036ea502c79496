"""First-call cost of the compiled (numba) loops: ``python -m benchmarks compile_cost [--rounds 3] [--against TREE]``.

A fresh clone has no numba cache, so each process of a first run compiles the loops it calls: in ``dvc repro``
both workers of the experiment stage compile the training kernel and the LM at once, and both workers of the
observer stage the observer's Newton. Each workload runs as a whole process, interleaved over rounds, with
NUMBA_CACHE_DIR a new empty folder ("cold") and again on the cache that run left ("warm": loading it), and the
CPU time (user + system, ``getrusage`` of the finished child) is read:

  * ``training``: ``obsbench solve`` of bp1's greedy PINN (the fast profile's settings) for 2 LM iterations:
    the PINN kernel, the symmetric J^T J product, the damped Cholesky solve and the acceptance loop;
  * ``observer Newton``: a network's and a power series' compiled map (``suite.newton_kernel.CompiledMap``),
    built as the observer builds them (the constructor loads or compiles the Newton loops).

``--against TREE`` times a checkout of another revision (a ``git worktree``) in the same rounds, each of its
processes with TREE first on the import path, so that a change's effect is a ratio measured in one run. One extra
cold run per workload (outside the rounds) lists the functions that took the longest to compile, from numba's
compile events (time inside a function's own compilation, its callees' compilations subtracted).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.harness import RECORDS, ROOT, Record, children_cpu, command_line, interleaved, python_process
from benchmarks.pipeline_timing import code_revision

TRAINING = (
    "from suite.cli import main\n"
    "import contextlib, io\n"
    "with contextlib.redirect_stdout(io.StringIO()):\n"
    "    main(['solve', '--problem', 'bp1', '--solver', 'pinn-greedy', '--json', '--set', 'max_iterations=2',\n"
    "          '--set', 'fixed_linear=true', '--set', 'train_grid=lobatto', '--set', 'gram_product=tiled',\n"
    "          '--set', 'image_radius=0.5', '--set', 'train_points=12'])\n"
)
NEWTON = (
    "import numpy as np\n"
    "from solvers.network import Architecture\n"
    "from suite.newton_kernel import CompiledMap\n"
    "architecture = Architecture(2, (5, 5))\n"
    "CompiledMap.of_network(architecture, np.linspace(-1, 1, architecture.parameter_count))\n"
    "CompiledMap.of_polynomial(np.ones((2, 3)), np.array([[1, 0], [0, 1], [1, 1]]))\n"
)
WORKLOADS = {"training": TRAINING, "observer Newton": NEWTON}
# run before a workload in the breakdown run: the compile events, each function's own time (callees subtracted)
LISTENER = """
import atexit, collections, json, time
from numba.core import event
own, stack = collections.defaultdict(float), []
class Timer(event.Listener):
    def on_start(self, ev):
        stack.append([ev.data["dispatcher"], time.perf_counter(), 0.0])
    def on_end(self, ev):
        dispatcher, start, inner = stack.pop()
        spent = time.perf_counter() - start
        function = dispatcher.py_func
        own[f"{function.__module__}.{function.__qualname__}"] += spent - inner
        if stack:
            stack[-1][2] += spent
event.register("numba:compile", Timer())
atexit.register(lambda: print("COMPILE " + json.dumps(own)))
"""


def in_tree(statement: str, tree: Path, cache: Path) -> str:
    """``python_process(statement)`` run in ``tree`` (first on the import path) on the numba cache ``cache``."""
    return python_process(statement, tree, {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(tree)})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--against", type=Path, help="a checkout of another revision, timed in the same rounds")
    parser.add_argument("--top", type=int, default=12, help="functions listed per workload (default 12)")
    parser.add_argument("--out", type=Path, default=RECORDS)
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error("--rounds must be at least 1")
    trees = {"this tree": ROOT}
    if args.against is not None:
        against = args.against.resolve()
        if not (against / "suite" / "newton_kernel.py").is_file():
            parser.error(f"--against {args.against}: not a checkout of obsbench (no suite/newton_kernel.py)")
        trees["against"] = against
    with tempfile.TemporaryDirectory() as scratch:
        latest_cache: dict[tuple[Path, str], Path] = {}
        fresh_names = itertools.count()

        def variant(tree: Path, statement: str, fresh: bool):
            # cold: a new empty cache each call; warm: the cache that the same workload's last cold call left
            def run() -> None:
                if fresh:
                    latest_cache[tree, statement] = Path(scratch) / str(next(fresh_names))
                in_tree(statement, tree, latest_cache[tree, statement])

            return run

        variants = {
            f"{tree} / {workload} / {state}": variant(path, statement, state == "cold")
            for tree, path in trees.items() for workload, statement in WORKLOADS.items() for state in ("cold", "warm")
        }  # fmt: skip
        times = interleaved(variants, args.rounds, clock=children_cpu)
        breakdown = {}
        for workload, statement in WORKLOADS.items():
            printed = in_tree(LISTENER + statement, ROOT, Path(scratch) / f"events-{workload}".replace(" ", "_"))
            own = json.loads(printed.split("COMPILE ", 1)[1])
            breakdown[workload] = dict(sorted(own.items(), key=lambda item: -item[1])[: args.top])
    medians = {key: float(np.median(values)) for key, values in times.items()}
    revisions = {tree: code_revision(path) for tree, path in trees.items()}
    lines = [
        "Revisions: " + ", ".join(f"{tree} {revision}" for tree, revision in revisions.items()) + ".",
        "",
        "| tree | workload | cold | warm | compiling (cold - warm) |",
        "|---|---|---|---|---|",
    ]
    for tree in trees:
        for workload in WORKLOADS:
            cold, warm = times[f"{tree} / {workload} / cold"], times[f"{tree} / {workload} / warm"]
            lines.append(
                f"| {tree} | {workload} | {np.median(cold):.2f} ({min(cold):.2f}-{max(cold):.2f}) | "
                f"{np.median(warm):.2f} ({min(warm):.2f}-{max(warm):.2f}) | {np.median(cold) - np.median(warm):.2f} |"
            )
    if "against" in trees:
        lines.append("")
        for workload in WORKLOADS:
            ours = medians[f"this tree / {workload} / cold"] - medians[f"this tree / {workload} / warm"]
            theirs = medians[f"against / {workload} / cold"] - medians[f"against / {workload} / warm"]
            lines.append(f"- {workload}: compiling takes {ours / theirs:.2f}x the other revision's time.")
    for workload, own in breakdown.items():
        lines += [
            "",
            f"Longest compilations, {workload} (one cold run, seconds of wall time in the function's own compilation):",
            "",
        ]
        lines += [f"- `{name}`: {seconds:.2f}" for name, seconds in own.items()]
    Record(
        "compile_cost",
        "First-call cost of the compiled loops",
        command_line("compile_cost"),
        "Each line a whole process, CPU seconds (user + system), median of the interleaved rounds (min-max in "
        "brackets): cold on an empty numba cache, warm on the cache the cold run just before it left.",
        {"code_revision": revisions["this tree"], "against_revision": revisions.get("against"),
         "rounds": args.rounds, "cpu_s": medians, "cpu_s_all": times, "compile_s_by_function": breakdown},
    ).write(lines, args.out)  # fmt: skip


if __name__ == "__main__":
    main()
