"""dvc.yaml's report-making stages depend on the code they run: an edit of any module a stage imports reruns it.

The observer stage once listed suite/observer.py but not the decoder, the Kalman filters or the noise study it
also runs, so an edit of those left committed reports that the code no longer made. The experiment stages are
held to the code digest instead (tests/test_runner.py): their stores' validity is the digest's business."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("suite", "solvers", "problems")
STAGES = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
# the pipeline's stage names (scripts/pipeline-stage STAGE) -> their modules under suite/pipeline/
STAGE_MODULES = {
    "observer": "observer_stage",
    "tables": "tables_stage",
    "figures": "figures_stage",
    "beyond": "beyond_stage",
    "report": "report_stage",
    "plots-page": "plots_page",
    "tune": "tune_stage",
    "verdict": "verdict_stage",
}
DIGEST_HELD = ("experiments", "study-experiments", "verdict-experiments")


def module_file(name: str) -> Path | None:
    path = ROOT.joinpath(*name.split("."))
    if path.with_suffix(".py").is_file():
        return path.with_suffix(".py")
    return path / "__init__.py" if (path / "__init__.py").is_file() else None


def imported_names(file: Path, top_level_only: bool = False) -> list[str]:
    """Every module name an import statement of ``file`` names (inside functions too, unless
    ``top_level_only``), with ``from a import b`` also as ``a.b`` (b may be a module)."""
    tree = ast.parse(file.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    package = file.relative_to(ROOT).parent.parts
    names = []
    for node in nodes:
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the file's package up level - 1
                parent = package[: len(package) - node.level + 1]
                base = ".".join([*parent, base] if base else parent)
            names += [base, *(f"{base}.{alias.name}" for alias in node.names)]
    return names


def project_imports(file: Path, top_level_only: bool = False) -> set[Path]:
    """``file`` and the project's modules it imports, transitively (with the packages' __init__ files they run);
    ``top_level_only``: of ``file`` itself only its module-level imports are followed."""

    def targets(current: Path, top: bool = False) -> list[Path]:
        parts = current.relative_to(ROOT).parts
        inits = [init for i in range(1, len(parts)) if (init := ROOT.joinpath(*parts[:i], "__init__.py")).is_file()]
        named = [module_file(name) for name in imported_names(current, top) if name.split(".")[0] in PACKAGES]
        return inits + [target for target in named if target is not None]

    seen = {file}
    todo = targets(file, top_level_only)
    while todo:
        current = todo.pop()
        if current not in seen:
            seen.add(current)
            todo += targets(current)
    return seen


def stage_code(command: str) -> set[Path]:
    """What a stage's command runs: a script and its imports, or suite.pipeline's entry point (its module-level
    imports; it imports the stage's module only) and the stage's module with its imports."""
    words = command.split()
    assert words[:2] == ["bash", "scripts/pipeline-stage"], command
    if words[2].endswith(".py"):
        return project_imports(ROOT / words[2])
    entry = project_imports(ROOT / "suite" / "pipeline" / "__main__.py", top_level_only=True)
    return entry | project_imports(ROOT / "suite" / "pipeline" / f"{STAGE_MODULES[words[2]]}.py")


def test_the_import_walk_sees_imports_inside_functions_and_relative_ones():
    # the walk itself, on files whose imports are known: the observer stage imports the decoder inside its module
    # body and the Kalman filters; the entry point imports its stage modules only inside a function
    observer = {str(p.relative_to(ROOT)) for p in stage_code("bash scripts/pipeline-stage observer --profile x")}
    assert {"suite/decoder.py", "suite/kalman.py", "suite/robustness.py", "solvers/pinn_kernel.py"} <= observer
    assert "suite/pipeline/figures_stage.py" not in observer and "suite/cli/run.py" not in observer
    tables = {str(p.relative_to(ROOT)) for p in stage_code("bash scripts/pipeline-stage tables --profile x")}
    assert "suite/pipeline/tables_stage.py" in tables and "suite/pipeline/observer_stage.py" not in tables


@pytest.mark.parametrize("name", [name for name in STAGES if name not in DIGEST_HELD])
def test_every_report_making_stage_depends_on_every_module_it_imports(name):
    body = STAGES[name].get("do", STAGES[name])
    deps = [str(entry).rstrip("/") for entry in body.get("deps", [])]

    def covered(path: Path) -> bool:
        relative = str(path.relative_to(ROOT))
        return any(relative == entry or relative.startswith(f"{entry}/") for entry in deps)

    missing = sorted(str(path.relative_to(ROOT)) for path in stage_code(body["cmd"]) if not covered(path))
    assert not missing, f"dvc.yaml stage {name!r} runs code it does not depend on; add to its deps: {missing}"


def test_no_stage_depends_on_the_whole_results_folder():
    # a stage that depends on results/ goes stale when any study is added or rerun (its rerun rewriting nothing):
    # each depends on the stores it reads, results/<profile>

    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    for name, stage in stages.items():
        body = stage.get("do", stage)
        deps = [str(dep).rstrip("/") for dep in body.get("deps", [])]
        assert "results" not in deps and "results/tuning" not in deps, (name, deps)
        assert all(dep.count("/") >= 1 for dep in deps if dep.startswith("results")), (name, deps)
