"""A map's output is checked once per repeat (suite/map_check.py): a plug-in solver whose map returns the wrong
shape is a failed repeat with the reason, in `obsbench run` and `obsbench solve` alike, never an "ok" row."""

from __future__ import annotations

import textwrap

import pandas as pd
from test_plugins import obsbench

WRONG_SHAPE = textwrap.dedent(
    """
    from dataclasses import dataclass
    from typing import ClassVar

    import numpy as np

    from solvers.base import Solution, Solver, Status


    @dataclass(frozen=True)
    class OneColumn(Solver):
        name: ClassVar[str] = "one-column"
        accepts: ClassVar[tuple] = ("model", "black-box")

        def solve(self, problem, seeds):
            return [Solution(seed, Status.OK, lambda x: np.zeros((len(x), 1)), "ok") for seed in seeds]


    SOLVERS = (OneColumn,)
    """
)


def test_a_map_of_the_wrong_shape_is_a_failed_repeat_with_the_reason(tmp_path):
    plugin = tmp_path / "one_column.py"
    plugin.write_text(WRONG_SHAPE)
    reason = "the map returned shape (400, 1) for 400 points"
    for problem in ("bp1", "bp1-bb"):  # a model problem and a simulator: both were tracebacks or "ok" NaN rows
        store = tmp_path / f"store-{problem}"
        run = obsbench("run", "--plugin", str(plugin), "--problem", problem, "--solver", "one-column",
                       "--repeats", "2", "--store", str(store), "--no-tracking", cwd=tmp_path)  # fmt: skip
        assert "Traceback" not in run.stderr, run.stderr
        rows = pd.concat(pd.read_parquet(path) for path in store.rglob("*.parquet"))
        assert set(rows["status"]) == {"failed"} and all(reason in message for message in rows["message"])
        solved = obsbench("solve", "--plugin", str(plugin), "--problem", problem, "--solver", "one-column",
                          cwd=tmp_path)  # fmt: skip
        assert "Traceback" not in solved.stderr and "Traceback" not in solved.stdout, solved.stderr
    observed = obsbench("observe", "--plugin", str(plugin), "--problem", "bp1", "--solver", "one-column", "--grid",
                        "0", "--out", str(tmp_path / "o.csv"), cwd=tmp_path)  # fmt: skip
    assert observed.returncode == 2 and "Traceback" not in observed.stderr and reason in observed.stderr
