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
    "suite/taylor.py",
    "suite/linearization.py",
    "suite/grids.py",
    "suite/metrics.py",
    "suite/evaluation.py",
    "suite/seeds.py",
    "suite/config.py",
)


@functools.cache
def code_digest(root: Path = ROOT) -> str:
    """sha256 over the numerical code's Python files, 12 hex digits (read once per process)."""
    digest = hashlib.sha256()
    for entry in NUMERICAL_CODE:
        path = root / entry
        for file in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
            digest.update(file.relative_to(root).as_posix().encode() + b"\0" + file.read_bytes())
    return digest.hexdigest()[:12]
