"""Which code made a stored result: a digest of the numerical code, stamped into every experiment that the
runner stores (``obsbench run`` and the pipeline alike), so results of other code are never reused."""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the code a repeat's numbers depend on (also the experiment stages' deps in dvc.yaml)
NUMERICAL_CODE = (
    "solvers",
    "problems",
    "suite/core",
    "suite/evaluation.py",
)


# of problems/, what every problem's numbers depend on; each problem adds its own module
PROBLEM_CORE = ("problems/__init__.py", "problems/base.py")


@functools.cache
def code_digest(problem: str | None = None, root: Path = ROOT) -> str:
    """sha256 over the numerical code's Python files, 12 hex digits (read once per process).

    With ``problem``, problems/ counts only with its shared files and the module that declares that problem,
    so adding or editing another problem's file leaves this problem's stored results current.
    """
    files: list[Path] = []
    for entry in NUMERICAL_CODE:
        if entry == "problems" and problem is not None:
            files += [root / name for name in (*PROBLEM_CORE, problem_module_path(problem))]
            continue
        path = root / entry
        files += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    digest = hashlib.sha256()
    for file in sorted(set(files)):
        digest.update(file.relative_to(root).as_posix().encode() + b"\0" + file.read_bytes())
    return digest.hexdigest()[:12]


def problem_module_path(problem: str) -> str:
    """The file, relative to the project, of the module that declares ``problem`` (e.g. problems/bp1.py)."""
    from problems import problem_registry

    return problem_registry().origin(problem).replace(".", "/") + ".py"
