"""What every benchmark case shares: one timing loop, one machine record, one record format.

* ``interleaved(variants, rounds)``: each round runs every variant once, in turn (so a load that comes and goes
  falls on all of them alike), each timing the best of ``best_of`` calls, in CPU seconds of this process and of
  every process it started (``tree_cpu``: the workers of a pool or a cluster count, not the wall clock);
  ``children_cpu`` for a case whose variants are whole processes, ``time.process_time`` for a kernel on one core.
* ``python_process(statement)``: a fresh interpreter running a statement, what it printed (whole-process cases).
* ``Record``: ``reports/benchmarks/<name>.json`` (the command, the machine, the protocol, the results) and
  ``<name>.md`` (the same for a reader), written together.

A case is a module of this folder with a ``main(argv)``; ``python -m benchmarks`` lists them.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RECORDS = ROOT / "reports" / "benchmarks"


def tree_cpu() -> float:
    """CPU seconds (user + system) of this process, of its finished children, and of every live descendant (a
    loky pool's or a LocalCluster's workers): what a variant costs the machine, whichever process does it."""
    import psutil

    own = time.process_time()
    finished = resource.getrusage(resource.RUSAGE_CHILDREN)
    total = own + finished.ru_utime + finished.ru_stime
    for child in psutil.Process().children(recursive=True):
        try:
            times = child.cpu_times()
        except psutil.Error:  # ended between the listing and the reading: counted once it is waited for
            continue
        total += times.user + times.system
    return total


def children_cpu() -> float:
    """CPU seconds (user + system) of this process's finished children only: a whole-process variant's own cost,
    without the parent's fork and wait."""
    finished = resource.getrusage(resource.RUSAGE_CHILDREN)
    return finished.ru_utime + finished.ru_stime


def python_process(statement: str, cwd: Path = ROOT, env: Mapping[str, str] | None = None) -> str:
    """What a fresh interpreter running ``statement`` in ``cwd`` (with ``env``, default this process's
    environment) printed; a failing statement stops the case with its error."""
    done = subprocess.run([sys.executable, "-c", statement], capture_output=True, text=True, cwd=cwd,
                          env=dict(os.environ if env is None else env))  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f"a measured process failed (exit {done.returncode}) in {cwd}:\n{done.stderr[-2000:]}")
    return done.stdout.strip()


def least(call: Callable[[], object], calls: int, clock: Callable[[], float] = time.process_time) -> float:
    """The least ``clock`` seconds of ``calls`` calls of ``call()`` (a kernel's timing on one core)."""
    return interleaved({"call": call}, 1, calls, clock)["call"][0]


def interleaved(
    variants: Mapping[str, Callable[[], object]], rounds: int, best_of: int = 1, clock: Callable[[], float] = tree_cpu
) -> dict[str, list[float]]:
    """Seconds of ``clock`` (CPU of the process tree by default) per variant and round: in each round every variant
    runs ``best_of`` times in turn, the least kept."""
    if rounds < 1 or best_of < 1:
        raise ValueError(f"rounds and best_of must be >= 1, got {rounds} and {best_of}")
    seconds: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(rounds):
        for name, run in variants.items():
            best = np.inf
            for _ in range(best_of):
                started = clock()
                run()
                best = min(best, clock() - started)
            seconds[name].append(float(best))
    return seconds


def median(values: Sequence[float]) -> float:
    return float(np.median(values))


@dataclass(frozen=True)
class Record:
    """One case's record: what ran (``command``), where (the machine), how (``protocol``), what it measured."""

    name: str
    title: str
    command: str
    protocol: str
    results: dict = field(default_factory=dict)

    def write(self, lines: Sequence[str], out: Path = RECORDS) -> None:
        """``<name>.json`` and ``<name>.md`` (the title, the command, machine and protocol, then ``lines``);
        the markdown is printed too."""
        from suite.provenance import machine_description

        machine = machine_description()
        out.mkdir(parents=True, exist_ok=True)
        payload = {"benchmark": self.name, "command": self.command, "machine": machine, "protocol": self.protocol}
        (out / f"{self.name}.json").write_text(json.dumps({**payload, **self.results}, indent=2) + "\n")
        text = [f"# {self.title}", "", f"`{self.command}` on {machine}. {self.protocol}", "", *lines]
        (out / f"{self.name}.md").write_text("\n".join(text) + "\n")
        print("\n".join(text))


def command_line(case: str, argv: Sequence[str] | None = None) -> str:
    """How a case was run, for its record: ``python -m benchmarks <case> <arguments>``."""
    arguments = list(sys.argv[1:] if argv is None else argv)
    return " ".join(["python -m benchmarks", case, *arguments])
