"""Which code made a stored result: a digest of the code its numbers depend on, stamped into every experiment that
the runner stores (``obsbench run`` and the pipeline alike), so results of other code are never reused; and on
which numeric platform each repeat was computed (``numeric_platform``, stored per row).

The digest of an experiment covers the shared numerical core (``SHARED_CORE``: the bottom layer and the scoring),
the module that declares its problem and the one that declares its solver, and every module of the project those
import, followed through their imports (read from the source, not executed). So adding a problem or a solver, or
editing one that an experiment does not use, leaves its stored results current; editing the LM, which every PINN
imports, makes the PINNs' results stale and not the power series'. A plug-in from outside the project counts by
its file's content (not its path) and the project modules it imports.
"""

from __future__ import annotations

import ast
import functools
import hashlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# every file a digest may cover (dvc.yaml's experiment stages depend on all of it)
NUMERICAL_CODE = (
    "solvers",
    "problems",
    "suite/core",
    "suite/evaluation.py",
)
# what every experiment's numbers depend on, whatever its problem and solver (with what these import)
SHARED_CORE = ("suite/core", "suite/evaluation.py")
PROJECT_PACKAGES = ("suite", "solvers", "problems")


def _project_file(module: str, root: Path) -> Path | None:
    """The file of a project module (``solvers.pinn`` -> root/solvers/pinn.py, a package -> its __init__.py)."""
    if module.split(".")[0] not in PROJECT_PACKAGES:
        return None
    base = root.joinpath(*module.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _module_of(file: Path, root: Path) -> str | None:
    try:
        parts = list(file.relative_to(root).with_suffix("").parts)
    except ValueError:
        return None  # a plug-in outside the project
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(file: Path, module: str | None) -> set[str]:
    """The modules a file imports anywhere in it (functions' lazy imports too), as dotted names; ``from a import b``
    also yields ``a.b`` (b may be a submodule)."""
    tree = ast.parse(file.read_bytes(), filename=str(file))
    package = (module or "").split(".")
    if file.name != "__init__.py":
        package = package[:-1]
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                if not module:
                    continue  # a relative import of a plug-in outside the project: not project code
                anchor = package[: len(package) - node.level + 1]
                base = ".".join([*anchor, node.module] if node.module else anchor)
            else:
                base = node.module or ""
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names if alias.name != "*")
    return names


def code_files(entry_files: list[Path], root: Path = ROOT, plugins: frozenset[Path] = frozenset()) -> list[Path]:
    """``entry_files`` and every project file they import, transitively, with the packages' __init__.py files that
    importing them runs; ``plugins``: entry files that are plug-ins (loaded by path, not as project modules, even
    when they lie inside the project folder, as examples/ does)."""
    seen: set[Path] = set()
    pending = [Path(file) for file in entry_files]
    while pending:
        file = pending.pop()
        if file in seen:
            continue
        seen.add(file)
        module = None if file in plugins else _module_of(file, root)
        wanted = set(_imports(file, module))
        if module:
            parts = module.split(".")
            wanted.update(".".join(parts[:i]) for i in range(1, len(parts)))  # its packages' __init__.py
        for name in wanted:
            parts = name.split(".")
            for i in range(1, len(parts) + 1):  # importing a.b.c runs a/__init__.py and a/b/__init__.py first
                found = _project_file(".".join(parts[:i]), root)
                if found is not None and found not in seen:
                    pending.append(found)
    return sorted(seen)


def _shared_core_files(root: Path) -> list[Path]:
    files: list[Path] = []
    for entry in SHARED_CORE:
        path = root / entry
        files += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    return files


def _origin_file(origin, root: Path) -> Path:
    """The source file of a registered plug-in: a built-in's under ``root`` (a copy of the project counts its own
    files), a plug-in's where it lies."""
    if origin.builtin:
        return root / (origin.module.replace(".", "/") + ".py")
    return Path(origin.file)


def code_digest(problem: str, solver: str, root: Path = ROOT, sources=None) -> str:
    """sha256 over the code an experiment of ``problem`` and ``solver`` depends on, 12 hex digits (see the module's
    docstring); ``sources``: the plug-ins (default: $OBSBENCH_PLUGINS)."""
    from problems import problem_registry
    from solvers import solver_registry
    from suite.core.registry import PluginSources

    sources = sources or PluginSources.from_environment()
    origins = (problem_registry(sources).origin(problem), solver_registry(sources).origin(solver))
    plugins = frozenset(_origin_file(origin, root) for origin in origins if not origin.builtin)
    return _digest(tuple(_origin_file(origin, root) for origin in origins), plugins, Path(root))


@functools.cache
def _digest(entry_files: tuple[Path, ...], plugins: frozenset[Path], root: Path) -> str:
    """Read once per process: a digest is asked for per experiment, and the files do not change under a run."""
    files = code_files([*_shared_core_files(root), *entry_files], root, plugins)
    # a plug-in counts by its content, wherever it lies: by its file's name, in the order of the names, not of the
    # absolute paths (which put a plug-in before or after the project's files by where the project lies, so that
    # `restamp --against` in an extracted copy saw another digest); a project file by its path in the project, in
    # the order its parts sort (the order of the digests made so far)
    named = sorted(
        ((f"plug-in {file.name}",) if file in plugins else file.relative_to(root).parts, file) for file in files
    )
    digest = hashlib.sha256()
    for parts, file in named:
        digest.update("/".join(parts).encode() + b"\0" + file.read_bytes())
    return digest.hexdigest()[:12]


def clear_cache() -> None:
    """Forget the digests read so far (a test that edits the code in a copy of the project)."""
    _digest.cache_clear()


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


@functools.cache
def source_revision(root: Path = ROOT) -> str:
    """The git commit of the checkout that runs this code, ``+changes`` where its tracked files differ from that
    commit ("unknown" outside a git checkout): with the code digest, which code computed a stored repeat."""
    import subprocess

    def git(*arguments: str) -> str:
        return subprocess.run(["git", "-C", str(root), *arguments], capture_output=True, text=True, check=True,
                              timeout=10).stdout.strip()  # fmt: skip

    try:
        commit = git("rev-parse", "--short=12", "HEAD")
        changed = bool(git("status", "--porcelain", "--untracked-files=no", "--", "solvers", "problems", "suite"))
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{commit}+changes" if changed else commit


def machine_description() -> str:
    """The machine as the benchmarks' records name it: its cores and its numeric platform."""
    import os

    return f"{os.cpu_count()} cores, {numeric_platform()}"


def _host_cpu_name() -> str:
    from llvmlite import binding

    return binding.get_host_cpu_name()
