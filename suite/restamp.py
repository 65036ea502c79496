"""Carry stored repeats across a change of the numerical code that leaves their numbers unchanged.

A store file is stamped with the fingerprint of the code and settings that made it (``suite.provenance``),
so any edit under solvers/ or problems/ makes every stored result stale, even a new option whose default
keeps the old behaviour. Recomputing is hours on 2 cores; instead ``restamp`` recomputes a sample of the
stored repeats under the current code and, only when every one matches bit for bit (parameters, loss,
iterations, every metric), stamps all rows with the current fingerprint. It is a spot check, not a proof:
a change that alters only some seeds' numbers can pass it, so sample more (``--check``) the riskier the
change. Each repeat's numbers do not depend on its batch, so one repeat recomputed alone is a fair check.

Stored numbers are bit for bit reproducible on their own numeric platform only (``numeric_platform``). On
another machine, ``against`` names the code that made them (a git revision, or a folder holding that code):
the sample is recomputed under it and under the current code, both here, and the file is restamped when the
two agree bit for bit. The old code must be the one that made the rows (its digest equals their stamp), so the
check still says whether the change moved any number, only on this machine's platform instead of theirs.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import pickle
import subprocess
import sys
import tarfile
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from suite.core.errors import ConfigError, require_integer
from suite.core.metrics import metric_names
from suite.experiment import Experiment
from suite.provenance import ROOT, code_digest, numeric_platform
from suite.runner import run_chunk
from suite.store import PARAMETERS, ResultStore, experiment_of, platforms

COMPARED = ("status", "loss", "iterations")
CHECK_HINT = " (repeats recomputed per file)"
# what an old tree needs to train a repeat (its numerical code and the engine that runs it)
OLD_CODE_PATHS = ("solvers", "problems", "suite")

# Run in a subprocess on the old code's folder: recompute the given repeats there, write their records.
_OLD_CODE_DRIVER = """
import json, pickle, sys
from suite.experiment import Experiment
from suite.provenance import code_digest
from suite.runner import run_chunk
job = json.loads(sys.argv[1])
import inspect
# the old code's digest, by its own definition (per problem before per-experiment digests, per problem and solver since)
per_solver = "solver" in inspect.signature(code_digest).parameters
digest = code_digest(job["problem"], job["solver"]) if per_solver else code_digest(job["problem"])
if digest != job["code_version"]:
    print(json.dumps({"digest": digest}))
    sys.exit(3)
experiment = Experiment(job["problem"], job["solver"], job["repeats"], job["root_seed"],
                        tuple(tuple(pair) for pair in job["settings"]), job["code_version"])
records = [run_chunk(experiment, [index], 1)[0] for index in job["indices"]]
with open(job["output"], "wb") as handle:
    pickle.dump(records, handle)
"""


@dataclass(frozen=True)
class RestampReport:
    path: Path
    label: str
    repeats: int
    checked: tuple[int, ...]
    outcome: str  # "current", "restamped", "mismatch", "would restamp"
    detail: str = ""
    problem: str = ""
    previous: frozenset[str] = frozenset()  # the rows' fingerprints before a restamp
    fingerprint: str = ""  # the current code's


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
            "Restamp with --against <the git revision that made them> (it recomputes the sample under that code "
            "and the current one, both here), on a machine of that platform, or recompute (move "
            f"{path} aside and run again)"
        )
    return f"The current code computes other numbers: recompute (move {path} aside and run again)"


@contextlib.contextmanager
def old_code(against: str, root: Path = ROOT) -> Iterator[Path]:
    """A folder holding the code ``against`` names: that folder itself, or a git revision of the project
    extracted (its solvers/, problems/ and suite/) into a temporary folder."""
    folder = Path(against)
    if folder.is_dir():
        if not (folder / "suite").is_dir():
            raise ConfigError(f"--against {against}: the folder has no suite/; give the project folder of the old code")
        yield folder.resolve()
        return
    found = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "--verify", "--quiet", f"{against}^{{commit}}"],
        capture_output=True,
        text=True,
    )
    if found.returncode != 0:
        raise ConfigError(
            f"--against {against!r} is neither a folder nor a git revision of {root} (give the commit that made "
            "the stored results, e.g. HEAD before the change)"
        )
    commit = found.stdout.strip()
    with tempfile.TemporaryDirectory(prefix="obsbench-old-code-") as temporary:
        archive = Path(temporary) / "code.tar"
        subprocess.run(
            ["git", "-C", str(root), "archive", "--format=tar", "-o", str(archive), commit, *OLD_CODE_PATHS],
            check=True,
            capture_output=True,
        )
        tree = Path(temporary) / commit[:12]
        with tarfile.open(archive) as tar:
            tar.extractall(tree, filter="data")
        yield tree


def _old_code_records(tree: Path, stored: Experiment, indices: list[int]) -> list[dict]:
    """The repeats ``indices`` of ``stored`` recomputed here by the code in ``tree``, which must be the code that
    made them (its digest equals their stamp)."""
    with tempfile.TemporaryDirectory(prefix="obsbench-old-run-") as temporary:
        output = Path(temporary) / "records.pickle"
        job = {
            "problem": stored.problem,
            "solver": stored.solver,
            "repeats": stored.repeats,
            "root_seed": stored.root_seed,
            "settings": [list(pair) for pair in stored.settings],
            "code_version": stored.code_version,
            "indices": indices,
            "output": str(output),
        }
        environment = {**os.environ, "PYTHONPATH": str(tree)}
        done = subprocess.run(
            [sys.executable, "-c", _OLD_CODE_DRIVER, json.dumps(job)],
            cwd=tree,
            env=environment,
            capture_output=True,
            text=True,
        )
        if done.returncode == 3:
            digest = json.loads(done.stdout.strip().splitlines()[-1])["digest"]
            raise ConfigError(
                f"--against {tree}: that code's digest for {stored.problem} is {digest}, the stored rows were made "
                f"by code {stored.code_version}: give the revision that made them"
            )
        if done.returncode != 0:
            last = (done.stderr.strip().splitlines() or ["no output"])[-1]
            raise ConfigError(f"--against {tree}: the old code failed to recompute the repeats: {last}")
        with output.open("rb") as handle:
            return pickle.load(handle)


def restamp_file(path: Path, check: int = 1, dry_run: bool = False, against: Path | None = None) -> RestampReport:
    """Verify ``check`` repeats of one store file under the current code; restamp the file if all match.

    With ``against`` (a folder of the code that made the file, see :func:`old_code`) the reference is that
    code's recomputation on this machine instead of the stored rows."""
    require_integer("check", check, hint=CHECK_HINT)
    frame = ResultStore.read_file(path)
    stored = experiment_of(frame)
    current = Experiment.create(
        stored.problem,
        stored.solver,
        stored.repeats,
        stored.root_seed,
        dict(stored.settings),
        code_digest(stored.problem, stored.solver),
    )
    if set(frame["fingerprint"].astype(str)) == {current.fingerprint}:
        return RestampReport(path, current.label, len(frame), (), "current")
    checked = sample_repeats(frame, check)
    by_repeat = frame.set_index(frame["repeat"].astype(int))
    if against is not None:
        old = _old_code_records(against, stored, checked)
        by_repeat = pd.DataFrame(old, index=checked)
    n = current.build()[0].n
    for index in checked:
        (fresh,) = run_chunk(current, [index], threads=1)
        problems = _differences(by_repeat.loc[index], fresh, n)
        if problems:
            if against is not None:
                detail = (
                    f"repeat {index}: {'; '.join(problems)}. The current code computes other numbers than the code "
                    f"in {against} on this machine: recompute (move {path} aside and run again)"
                )
                return RestampReport(path, current.label, len(frame), tuple(checked), "mismatch", detail)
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
    previous = frozenset(frame["fingerprint"].astype(str))
    ResultStore(path.parent.parent).restamp(path, current)
    return RestampReport(
        path,
        current.label,
        len(frame),
        tuple(checked),
        "restamped",
        problem=stored.problem,
        previous=previous,
        fingerprint=current.fingerprint,
    )
