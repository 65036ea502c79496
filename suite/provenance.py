"""Which code made a stored result: a digest of the numerical code, stamped into every experiment that the
runner stores (``obsbench run`` and the pipeline alike), so results of other code are never reused; and on which
numeric platform each repeat was computed (``numeric_platform``, stored per row)."""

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


@functools.cache
def numeric_platform() -> str:
    """What decides a repeat's last bits besides the code, the settings and the seed: the CPU model numba
    compiles the LM's loops for (its vector width sets how the reassociated sums round), the instruction set
    torch's kernels and its BLAS dispatch on, and torch's version. Repeats are bit for bit reproducible on one
    platform whatever the batch or worker count; across platforms they agree in the first iterations and then
    drift apart as round-off grows along the LM trajectory (measured: an AVX-512 and an AVX2 machine give the
    same seeds' T errors to 1e-3..1e-5 relative on most repeats, 20% on some single-domain bp1 ones)."""
    import platform

    import numba
    import torch

    cpu = numba.config.CPU_NAME or _host_cpu_name()
    return f"{platform.machine()} {cpu} {torch.backends.cpu.get_cpu_capability()} torch-{torch.__version__}"


def _host_cpu_name() -> str:
    from llvmlite import binding

    return binding.get_host_cpu_name()
