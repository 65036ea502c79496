"""The layers import downward only: suite/core (the bottom) < problems < solvers < the rest of suite."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = ("suite", "problems", "solvers")
# what each layer may import of ours (a module's own package included)
ALLOWED = {
    "suite/core": ("suite.core",),
    "problems": ("suite.core", "problems"),
    "solvers": ("suite.core", "problems", "solvers"),
}


def imports_of(path: Path) -> list[str]:
    """Every module of ours that ``path`` imports at run time (``if TYPE_CHECKING:`` blocks excluded)."""
    tree = ast.parse(path.read_text())
    skipped: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skipped.update(id(child) for child in ast.walk(node))
    found = []
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found += [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
    return [name for name in found if name.split(".")[0] in OURS]


def layer_files(layer: str) -> list[Path]:
    return sorted((ROOT / layer).rglob("*.py"))


@pytest.mark.parametrize("layer", list(ALLOWED))
def test_every_layer_imports_only_downward(layer):
    allowed = ALLOWED[layer]
    files = layer_files(layer)
    assert files
    upward = {
        f"{path.relative_to(ROOT)} imports {name}"
        for path in files
        for name in imports_of(path)
        # `from suite.core import config` is seen as suite.core and suite.core.config: both allowed
        if not any(name == prefix or name.startswith(prefix + ".") for prefix in allowed) and name != "suite"
    }
    assert not upward, sorted(upward)


def test_the_layer_check_sees_an_upward_import(tmp_path):
    module = tmp_path / "m.py"
    module.write_text(
        "from typing import TYPE_CHECKING\nimport numpy\nfrom suite.core.errors import ConfigError\n"
        "if TYPE_CHECKING:\n    from problems.base import ProblemBase\n"
        "def f():\n    from suite.runner import run_chunk\n"
    )
    assert imports_of(module) == [
        "suite.core.errors",
        "suite.core.errors.ConfigError",
        "suite.runner",
        "suite.runner.run_chunk",
    ]


HEAVY = ("mlflow", "matplotlib", "dvc", "seaborn")
# what a command that trains nothing does without (issue 38's start-up goal): the problems' maps compute on numpy,
# the solvers' settings are read without torch and their compiled kernels
NUMERICAL = ("torch", "numba", "pandas")


@pytest.mark.parametrize(
    ("code", "absent"),
    [
        # the quick look: `obsbench solve` with the power series loads no tracking, plotting, torch, numba or scipy
        (
            "from suite.cli import main; main(['solve', '--problem', 'bp1', '--solver', 'power-series', "
            "'--order', '2'])",
            (*HEAVY, *NUMERICAL, "scipy"),
        ),
        # the catalogues: every solver's settings, every problem's assumption report (duffing-bb's simulator is
        # scipy's solve_ivp, so scipy may load)
        ("from suite.cli import main; main(['solvers'])", (*HEAVY, *NUMERICAL, "scipy")),
        ("from suite.cli import main; main(['problems'])", (*HEAVY, *NUMERICAL)),
        # the store's listing reads parquet with pyarrow alone
        ("from suite.cli import main; main(['runs', '--store', 'results/fast'])", (*HEAVY, *NUMERICAL, "scipy")),
        # a pipeline stage process loads only its own stage: reading the profile loads no numerics (every stage
        # starts with it), and the experiment stages do not load matplotlib
        ("import suite.pipeline.__main__", (*HEAVY, "torch", "numba", "scipy")),
        ("import suite.pipeline.__main__, suite.pipeline.experiment_stage", ("matplotlib", "seaborn", "dvc")),
    ],
)
def test_entry_points_import_only_what_they_need(code, absent):
    script = f"import sys\n{code}\nprint(sorted({{m.split('.')[0] for m in sys.modules}}))"
    result = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, check=True)
    loaded = set(ast.literal_eval(result.stdout.strip().splitlines()[-1]))
    assert {"numpy", "suite"} <= loaded  # the check sees the modules that were imported
    assert not loaded & set(absent), f"{code!r} imported {sorted(loaded & set(absent))}"
