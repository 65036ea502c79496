"""Carry stored repeats across a change of the numerical code that leaves their numbers unchanged.

A store file is stamped with the fingerprint of the code and settings that made it (``suite.provenance``),
so any edit under solvers/ or problems/ makes every stored result stale, even a new option whose default
keeps the old behaviour. Recomputing is hours on 2 cores; instead ``restamp`` recomputes a sample of the
stored repeats under the current code and, only when every one matches bit for bit (parameters, loss,
iterations, every metric), stamps all rows with the current fingerprint. It is a spot check, not a proof:
a change that alters only some seeds' numbers can pass it, so sample more (``--check``) the riskier the
change. Each repeat's numbers do not depend on its batch, so one repeat recomputed alone is a fair check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from suite.core.errors import require_integer
from suite.core.metrics import metric_names
from suite.experiment import Experiment
from suite.provenance import code_digest, numeric_platform
from suite.runner import run_chunk
from suite.store import PARAMETERS, ResultStore, experiment_of, platforms

COMPARED = ("status", "loss", "iterations")


@dataclass(frozen=True)
class RestampReport:
    path: Path
    label: str
    repeats: int
    checked: tuple[int, ...]
    outcome: str  # "current", "restamped", "mismatch", "would restamp"
    detail: str = ""


def sample_repeats(frame: pd.DataFrame, check: int) -> list[int]:
    """``check`` stored usable repeats spread evenly over the file (the first always among them)."""
    usable = frame.loc[frame[PARAMETERS].map(lambda v: v is not None and len(v) > 0), "repeat"].astype(int)
    candidates = sorted(usable) or sorted(frame["repeat"].astype(int))
    if check >= len(candidates):
        return candidates
    step = len(candidates) / check
    return [candidates[math.floor(i * step)] for i in range(check)]


def _differences(stored: pd.Series, fresh: dict, n: int) -> list[str]:
    found = []
    for key in (*COMPARED, *metric_names(n)):
        old, new = stored[key], fresh[key]
        same = (old == new) or (isinstance(old, float) and math.isnan(old) and math.isnan(new))
        if not same:
            found.append(f"{key} {old!r} -> {new!r}")
    old_theta, new_theta = stored[PARAMETERS], fresh[PARAMETERS]
    if (old_theta is None) != (new_theta is None):
        found.append("parameters present in one and not the other")
    elif old_theta is not None:
        old_theta, new_theta = np.asarray(old_theta), np.asarray(new_theta)
        if old_theta.shape != new_theta.shape:
            found.append(f"parameter count {old_theta.size} -> {new_theta.size}")
        elif not np.array_equal(old_theta, new_theta):
            found.append(f"parameters differ by up to {np.max(np.abs(old_theta - new_theta)):.3g}")
    return found


def _mismatch_advice(stored: pd.DataFrame, path: Path) -> str:
    """Why a recomputed repeat (the one row of ``stored``) may differ: the code, or another numeric platform."""
    (made_on,) = platforms(stored)
    here = numeric_platform()
    if made_on != here:
        return (
            f"The stored repeat was computed on the numeric platform {made_on!r}, this machine is {here!r}: "
            "numbers are reproducible bit for bit on their own platform only, so this check proves nothing here. "
            f"Restamp on a machine of that platform, or recompute (move {path} aside and run again)"
        )
    return f"The current code computes other numbers: recompute (move {path} aside and run again)"


def restamp_file(path: Path, check: int = 1, dry_run: bool = False) -> RestampReport:
    """Verify ``check`` repeats of one store file under the current code; restamp the file if all match."""
    require_integer("check", check, hint=" (repeats recomputed per file)")
    frame = ResultStore.read_file(path)
    stored = experiment_of(frame)
    current = Experiment.create(
        stored.problem,
        stored.solver,
        stored.repeats,
        stored.root_seed,
        dict(stored.settings),
        code_digest(stored.problem),
    )
    if set(frame["fingerprint"].astype(str)) == {current.fingerprint}:
        return RestampReport(path, current.label, len(frame), (), "current")
    checked = sample_repeats(frame, check)
    by_repeat = frame.set_index(frame["repeat"].astype(int))
    n = current.build()[0].n
    for index in checked:
        (fresh,) = run_chunk(current, [index], threads=1)
        problems = _differences(by_repeat.loc[index], fresh, n)
        if problems:
            return RestampReport(
                path,
                current.label,
                len(frame),
                tuple(checked),
                "mismatch",
                f"repeat {index}: {'; '.join(problems)}. " + _mismatch_advice(by_repeat.loc[[index]], path),
            )
    if dry_run:
        return RestampReport(path, current.label, len(frame), tuple(checked), "would restamp")
    ResultStore(path.parent.parent).restamp(path, current)
    return RestampReport(path, current.label, len(frame), tuple(checked), "restamped")
