"""Tables: the paper's error and uncertainty tables from stored results, and ours beside the paper's.

Every table is a pandas DataFrame first (tested on its numbers) and LaTeX second, through pandas' Styler
with escaping and booktabs rules. Cells are "median (p5, p95)" over the usable repeats; deterministic
solvers (the power series) have one value.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from solvers import solver_registry
from solvers.base import USABLE_STATUSES
from suite.core.errors import require_integer
from suite.core.metrics import NORMS, Summary

PAPER_TABLES = Path(__file__).resolve().parents[1] / "reference" / "paper_tables.json"
NORM_LABELS = {"L1": "L1", "L2": "L2", "Linf": "Linf"}


def solver_title(solver: str) -> str:
    """How tables and figures name a solver: its class's ``title`` (solvers/*.py), so a new one needs no edit."""
    return solver_registry()[solver].display_title()


def paper_column(solver: str) -> str | None:
    """The solver's column in reference/paper_tables.json, None if the paper has none."""
    return solver_registry()[solver].paper_column


def load_paper(path: Path = PAPER_TABLES) -> dict:
    return json.loads(Path(path).read_text())


def usable(frame: pd.DataFrame) -> pd.DataFrame:
    return frame[frame["status"].isin(USABLE_STATUSES)]


def best_of(frame: pd.DataFrame, k: int) -> pd.DataFrame:
    """k restarts per repeat, selected by the training loss: the repeats taken k at a time in repeat order
    (0..k-1, k..2k-1, ...), each group kept as its usable repeat of lowest final loss. Nothing but the training
    loss chooses, so the test grid stays unseen. Rows are renumbered ``repeat`` = group, with ``selected_from``
    (the repeat kept) and ``restarts`` (the group's usable repeats); a trailing group of fewer than k repeats is
    left out, and a group with no usable repeat keeps its first record (a failure, counted as one)."""
    require_integer("best_of: k", k)
    ordered = frame.sort_values("repeat").reset_index(drop=True)
    groups = len(ordered) // k
    rows = []
    for group in range(groups):
        members = ordered.iloc[group * k : (group + 1) * k]
        candidates = usable(members)
        candidates = candidates[np.isfinite(candidates["loss"].to_numpy(dtype=float))]
        chosen = candidates.loc[candidates["loss"].idxmin()] if len(candidates) else members.iloc[0]
        rows.append(chosen.to_dict() | {"repeat": group, "selected_from": int(chosen["repeat"]),
                                        "restarts": len(candidates)})  # fmt: skip
    return pd.DataFrame(rows, columns=[*ordered.columns, "selected_from", "restarts"])


def count(number: int, noun: str) -> str:
    """``1 repeat``, ``4 repeats``."""
    return f"{number} {noun}" + ("" if number == 1 else "s")


def statistics(frame: pd.DataFrame, metric: str) -> tuple[float, float, float] | None:
    """(median, p5, p95) of a metric over the usable repeats, None if there is none."""
    summary = Summary.of(usable(frame)[metric].to_numpy(dtype=float))
    return (summary.median, summary.p5, summary.p95) if summary.count else None


def format_number(value: float) -> str:
    if value is None or not np.isfinite(value):
        return "n/a"
    if value == 0:
        return "0"
    return f"{value:.3g}" if 1e-3 <= abs(value) < 1e4 else f"{value:.2e}"


def format_cell(stats: tuple[float, float, float] | None, deterministic: bool = False) -> str:
    if stats is None:
        return "n/a"
    median, p5, p95 = stats
    if deterministic:
        return format_number(median)
    return f"{format_number(median)} ({format_number(p5)}, {format_number(p95)})"


def _rows(n: int) -> list[tuple[str, str]]:
    return [(f"T{j + 1}", norm) for j in range(n) for norm in NORMS]


def error_table(columns: Mapping[str, pd.DataFrame], n: int = 2, deterministic: tuple[str, ...] = ()) -> pd.DataFrame:
    """Rows T_j x norm, one column per named result frame (the paper's tab:1 / tab:NormsS2_Ex2 layout)."""
    data = {
        title: [format_cell(statistics(frame, f"{c}_{norm}"), title in deterministic) for c, norm in _rows(n)]
        for title, frame in columns.items()
    }
    index = pd.MultiIndex.from_tuples(_rows(n), names=["component", "norm"])
    return pd.DataFrame(data, index=index)


def uncertainty_table(frame: pd.DataFrame, counts: tuple[int, ...] = (100, 200, 300, 400), n: int = 2) -> pd.DataFrame:
    """The paper's tab:2 / tab:4: the first N repeats of one experiment, for every N available."""
    frame = frame.sort_values("repeat")
    columns = {f"{count} repeats": frame.iloc[:count] for count in counts if len(frame) >= count}
    return error_table(columns, n)


def comparison_table(
    frame: pd.DataFrame, paper_cells: Mapping, n: int = 2, deterministic: bool = False
) -> pd.DataFrame:
    """Each cell's paper value beside ours, and the ratio of the medians ours / paper."""
    rows = []
    for component, norm in _rows(n):
        ours = statistics(frame, f"{component}_{norm}")
        paper = paper_cells.get(component, {}).get(norm)
        paper_median = None if paper is None else (paper if isinstance(paper, int | float) else paper[0])
        if paper is None:
            paper_text = "n/a"
        elif isinstance(paper, int | float):
            paper_text = format_number(paper)
        else:
            paper_text = f"{format_number(paper[0])} ({format_number(paper[1])}, {format_number(paper[2])})"
        if ours is None or paper_median is None:
            ratio = float("nan")
        elif paper_median == 0:
            ratio = 1.0 if ours[0] == 0 else float("inf")
        else:
            ratio = ours[0] / paper_median
        rows.append(
            {
                "component": component,
                "norm": norm,
                "paper": paper_text,
                "ours": format_cell(ours, deterministic),
                "ours / paper": "n/a" if not np.isfinite(ratio) else f"{ratio:.3g}",
                "_ratio": ratio,
            }
        )
    return pd.DataFrame(rows).set_index(["component", "norm"])


def failures_note(frames: Mapping[str, pd.DataFrame]) -> str:
    parts = []
    for title, frame in frames.items():
        failed = len(frame) - len(usable(frame))
        parts.append(f"{title}: {count(len(frame), 'repeat')}, {failed} failed")
    return "; ".join(parts)


def to_latex(
    table: pd.DataFrame,
    caption: str,
    label: str,
    column_format: str | None = None,
    *,
    longtable: bool = False,
    fit_width: bool = False,
) -> str:
    """booktabs LaTeX with every cell and header escaped; ``caption`` is escaped too. ``column_format``
    defaults to one ``l`` per column (give ``p{4cm}`` for a column of long text); ``longtable`` breaks a long
    table across pages (the document needs the longtable package); ``fit_width`` shrinks a table wider than
    the text to its width (the document needs graphicx)."""
    shown = table.drop(columns=[c for c in table.columns if str(c).startswith("_")]).reset_index()
    styler = shown.style.hide(axis="index").format(escape="latex").format_index(escape="latex", axis=1)
    placement = {"environment": "longtable"} if longtable else {"position": "htbp", "position_float": "centering"}
    latex = styler.to_latex(
        hrules=True,
        caption=latex_text(caption),
        label=label,
        column_format=column_format or "l" * len(shown.columns),
        **placement,
    )
    if fit_width and not longtable:
        shrink = "\\resizebox{\\ifdim\\width>\\linewidth\\linewidth\\else\\width\\fi}{!}{"
        latex = latex.replace("\\begin{tabular}", shrink + "\\begin{tabular}", 1).replace(
            "\\end{tabular}", "\\end{tabular}}", 1
        )
    return latex


def latex_text(text: str) -> str:
    """Plain text made safe for LaTeX (underscores, braces, percent signs, ...)."""
    replacements = {
        "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
        "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
        "<": r"\textless{}", ">": r"\textgreater{}",  # the default OT1 font prints < and > as inverted marks
    }  # fmt: skip
    return "".join(replacements.get(ch, ch) for ch in text)


def to_markdown(table: pd.DataFrame, title: str) -> str:
    """A GitHub-flavoured markdown table under a heading (for reading the results without LaTeX)."""
    shown = table.drop(columns=[c for c in table.columns if str(c).startswith("_")]).reset_index()
    header = "| " + " | ".join(str(c) for c in shown.columns) + " |"
    rule = "|" + "---|" * len(shown.columns)
    rows = ["| " + " | ".join(str(v) for v in row) + " |" for row in shown.itertuples(index=False)]
    return "\n".join([f"### {title}", "", header, rule, *rows, ""])
