"""Helpers shared by the commands: warnings on stderr, a ticker on long work, JSON for numpy values."""

from __future__ import annotations

import contextlib
import sys
import threading

import numpy as np


def warn(message: str) -> None:
    print(f"obsbench: warning: {message}", file=sys.stderr)


@contextlib.contextmanager
def working(description: str, interval_s: float = 0.5):
    """A line on a terminal's stderr that says what runs and for how long (``solving bp1 / pinn-greedy: 00:12``),
    redrawn every ``interval_s`` while the block runs and removed after it; nothing where stderr is not a
    terminal (a log, a pipe), so that output stays clean."""
    if not sys.stderr.isatty():
        yield
        return
    from tqdm.auto import tqdm

    bar = tqdm(desc=description, bar_format="{desc}: {elapsed}", file=sys.stderr, leave=False)
    stop = threading.Event()

    def tick() -> None:
        while not stop.wait(interval_s):
            bar.refresh()

    thread = threading.Thread(target=tick, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        bar.close()


def finite_or_null(value):
    """``value`` with every non-finite float (NaN, inf) as None: JSON has no NaN or Infinity, so the CLI's
    JSON writes them as null."""
    if isinstance(value, dict):
        return {key: finite_or_null(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [finite_or_null(item) for item in value]
    if isinstance(value, float | np.floating):
        return float(value) if np.isfinite(value) else None
    return value


def json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple | list):
        return list(value)
    return str(value)


# a repeat that ended on its iteration budget with an error this large against the map's own scale (Linf of
# T_hat - T over max |T| on the test grid; without a closed form, the equation's residual over max |b(h(x))|, to
# the smaller RESIDUAL_FAR) did not get where more iterations take it: the run says so, with the fix
ERROR_FAR = 0.1
RESIDUAL_FAR = 1e-3


def relative_error(problem, record: dict, points: np.ndarray) -> float:
    """The larger of a repeat's Linf errors against the closed form, over max |T| on ``points``; NaN without T."""
    if not problem.has_reference:
        return float("nan")
    scale = np.max(np.abs(problem.reference_T(points)), axis=0)
    errors = [float(record.get(f"T{j + 1}_Linf", np.nan)) / max(float(scale[j]), 1e-300) for j in range(problem.n)]
    return max(errors) if errors else float("nan")


def budget_hint(statuses: list[str], errors: list[float], residuals: list[float] | None = None) -> str | None:
    """One line for the repeats that stopped on their iteration budget far from the solution (``errors``:
    ``relative_error`` per repeat; ``residuals``: the residual's Linf over max |b(h(x))|, where there is no closed
    form), with the fix; None where there are none."""
    residuals = residuals or [float("nan")] * len(statuses)
    far = sum(
        1
        for status, error, residual in zip(statuses, errors, residuals)
        if status == "budget" and (error > ERROR_FAR or (not np.isfinite(error) and residual > RESIDUAL_FAR))
    )
    if not far:
        return None
    return (
        f"{far} of {len(statuses)} repeats stopped on their iteration budget far from the solution (error above "
        f"{ERROR_FAR:g} of max |T|, or residual above {RESIDUAL_FAR:g} of max |b(h(x))|): raise max_iterations "
        "(--set max_iterations=N)"
    )


def aligned(rows: list[list[str]], right: set[int] = frozenset()) -> list[str]:
    """Rows of cells as lines of aligned columns (the columns in ``right`` right-aligned)."""
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))] if rows else []
    return [
        "  ".join(cell.rjust(widths[i]) if i in right else cell.ljust(widths[i]) for i, cell in enumerate(row)).rstrip()
        for row in rows
    ]
