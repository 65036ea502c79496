"""Tables: the paper's error and uncertainty tables from stored results, and ours beside the paper's.

Every table is a pandas DataFrame first (tested on its numbers) and LaTeX second, through pandas' Styler
with escaping and booktabs rules. Cells are "median (p5, p95)" over the usable repeats; deterministic
solvers (the power series) have one value.
"""

from __future__ import annotations

import json
import re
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


def problem_phrase(problem) -> str:
    """``n = 2; <description>`` for a caption, without repeating the dimension where the description gives it."""
    stated = f"n = {problem.n}" in problem.description
    return problem.description if stated else f"n = {problem.n}; {problem.description}"


def count(number: int, noun: str) -> str:
    """``1 repeat``, ``4 repeats``."""
    return f"{number} {noun}" + ("" if number == 1 else "s")


def statistics(frame: pd.DataFrame, metric: str) -> tuple[float, float, float] | None:
    """(median, p5, p95) of a metric over the usable repeats, None if there is none."""
    summary = Summary.of(usable(frame)[metric].to_numpy(dtype=float))
    return (summary.median, summary.p5, summary.p95) if summary.count else None


DIVERGED_ABOVE = 1e8  # a value beyond this (an estimate run off to 1e14) is printed as diverged, not as a number


def format_number(value: float) -> str:
    """Three significant digits in one of two styles by magnitude alone, trailing zeros kept: fixed for
    0.01 <= |x| < 1000 (``0.0434``, ``2.06``, ``31.2``), ``5.00e-03`` outside; a whole number below 1000 as one
    (``4``); ``diverged`` beyond DIVERGED_ABOVE."""
    if value is None or not np.isfinite(value):
        return "n/a"
    if value == 0:
        return "0"
    if abs(value) > DIVERGED_ABOVE:
        return "diverged"
    if float(value).is_integer() and abs(value) < 1e3:
        return str(int(value))  # a count (iterations, repeats), not a measurement to three digits
    return f"{value:#.3g}".rstrip(".") if 1e-2 <= abs(value) < 1e3 else f"{value:.2e}"


def format_cell(stats: tuple[float, float, float] | None, deterministic: bool = False) -> str:
    if stats is None:
        return "n/a"
    median, p5, p95 = stats
    if deterministic:
        return format_number(median)
    return f"{format_number(median)} ({format_number(p5)}, {format_number(p95)})"


def values_cell(values, stochastic: bool = True) -> str:
    """median (5th, 95th percentile) of ``values`` in the tables' one format (``format_cell``); a deterministic
    solver's one value alone."""
    summary = Summary.of(np.asarray(values, dtype=np.float64))
    stats = (summary.median, summary.p5, summary.p95) if summary.count else None
    return format_cell(stats, deterministic=not stochastic)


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


# a table wider than the text is scaled down to the text's width, a narrower one left as it is (graphicx)
CAPTION_TO_RULE = "\\par\\medskip"  # between a table's caption and its top rule
FIT_TO_TEXT = "\\resizebox{\\ifdim\\width>\\linewidth\\linewidth\\else\\width\\fi}{!}{%"
TEXT_COLUMN_EM = 14  # the width of a column of wrapping text, in em (about 28 characters)
LATEX_PACKAGES = ("booktabs", "array", "graphicx", "longtable")  # what every table of to_latex needs


def to_latex(
    table: pd.DataFrame,
    caption: str,
    label: str,
    column_format: str | None = None,
    *,
    longtable: bool = False,
    fit_width: bool = False,
) -> str:
    """booktabs LaTeX an author can ``\\input`` unchanged into a one-column article that loads LATEX_PACKAGES:
    numbers in math (``$6.83\\times10^{-4}$``), a cell's percentiles on a second line under its median,
    ``T1``/``Linf`` and the like as ``$T_1$``/``$L_\\infty$`` in cells, headers and the caption
    (``latex_math_text``), everything else escaped. A table wider than the text is scaled to its width (nothing is
    cut); ``column_format`` defaults to one ``l`` per column (give ``p{4cm}`` for a column of long text);
    ``fit_width``: columns of long text wrap, ragged right, at TEXT_COLUMN_EM em; ``longtable`` breaks a long
    table across pages (it cannot be scaled: it is set at \\footnotesize with 3 pt column gaps, and its columns
    must fit the text at that size)."""
    shown = table.drop(columns=[c for c in table.columns if str(c).startswith("_")]).reset_index()
    shown.columns = [_header(str(c), _text_width(shown[c])) for c in shown.columns]
    shown = shown.map(latex_cell)
    styler = shown.style.hide(axis="index")
    placement = {"environment": "longtable"} if longtable else {"position": "htbp", "position_float": "centering"}
    columns = column_format or "l" * len(shown.columns)
    if fit_width and column_format is None:
        wrap = f">{{\\raggedright\\arraybackslash}}p{{{TEXT_COLUMN_EM}em}}"
        columns = "".join(wrap if _is_text_column(shown[c]) else "l" for c in shown.columns)
    latex = styler.to_latex(hrules=True, caption=latex_math_text(caption), label=label, column_format=columns,
                            **placement)  # fmt: skip
    if longtable:  # the head repeated on every later page says "(continued)", not the whole caption again
        latex = latex.replace(f"\\caption[]{{{latex_math_text(caption)}}}", "\\caption[]{(continued)}", 1)
        # its columns narrower, its caption as wide as the text (longtable's own default is 4 in)
        sizes = "\\footnotesize\\setlength{\\tabcolsep}{3pt}\\setlength{\\LTcapwidth}{\\linewidth}"
        return f"{{{sizes}\n{latex}}}\n"
    begin = f"\\begin{{tabular}}{{{columns}}}"
    # a caption above its table gets no space below it from the article class (only \abovecaptionskip above)
    latex = latex.replace(begin, f"{CAPTION_TO_RULE}\n{FIT_TO_TEXT}\n{begin}", 1)
    head, _, tail = latex.rpartition("\\end{tabular}")  # the table's own, after every cell's
    return f"{head}\\end{{tabular}}}}{tail}"


def _text_width(column: pd.Series) -> int:
    """The widest line of a column's cells in characters (a "median (p5, p95)" cell is two lines)."""

    def width(cell) -> int:
        match = _CELL.match(str(cell))
        return max(len(match.group(1)), len(match.group(0)) - len(match.group(1)) - 1) if match else len(str(cell))

    return max((width(cell) for cell in column), default=0)


def _header(text: str, width: int) -> str:
    """A column's header as LaTeX, on as many lines of about the column's width as it needs (a header far wider
    than its cells once pushed the table off the page), bottom-aligned."""
    words, lines = text.split(), []
    for word in words:
        if lines and len(lines[-1]) + 1 + len(word) <= max(width, 10):
            lines[-1] += f" {word}"
        else:
            lines.append(word)
    if len(lines) <= 1:
        return latex_math_text(text)
    return "\\begin{tabular}[b]{@{}l@{}}" + "\\\\ ".join(latex_math_text(line) for line in lines) + "\\end{tabular}"


def _is_text_column(column: pd.Series) -> bool:
    """A column of text long enough to wrap (a setting, a solver's name); not one of numbers."""
    return bool(column.map(lambda cell: "$" not in cell and "\\begin" not in cell and len(cell) > 16).any())


_NUMBER = re.compile(r"^[-+]?(?:\d+\.?\d*|\.\d+)(?:e([-+]?\d+))?$")
_CELL = re.compile(r"^(\S+) \((\S+), (\S+)\)$")  # "median (p5, p95)", format_cell's


def latex_number(text: str) -> str | None:
    """``6.83e-04`` as ``6.83\\times10^{-4}`` (math, without the dollars); None where ``text`` is no number."""
    if not _NUMBER.match(text):
        return None
    mantissa, _, exponent = text.lower().partition("e")
    if not exponent:
        return mantissa
    power = f"10^{{{int(exponent)}}}"
    return power if mantissa in ("1", "1.0") else f"{mantissa}\\times{power}"


def latex_cell(value) -> str:
    """One table cell as LaTeX: a number in math; "median (p5, p95)" as the median over its percentiles on a second
    line (a one-column tabular, so the cell stays one row of the table); anything else as ``latex_math_text``."""
    text = str(value)
    number = latex_number(text)
    if number is not None:
        return f"${number}$"
    if text in ("inf", "-inf"):
        return "$\\infty$" if text == "inf" else "$-\\infty$"
    match = _CELL.match(text)
    if match:
        parts = [latex_number(part) for part in match.groups()]
        if all(part is not None for part in parts):
            median, p5, p95 = parts
            return f"\\begin{{tabular}}[t]{{@{{}}l@{{}}}}${median}$\\\\ (${p5}$, ${p95}$)\\end{{tabular}}"
    return latex_math_text(text)


# ASCII math in the suite's captions and labels, and its LaTeX; the first match at a place wins
_MATH = [
    (r"T_hat\(Phi\(x\)\) - A T_hat\(x\) - b\(h\(x\)\)", r"\hat T(\Phi(x)) - A\hat T(x) - b(h(x))"),
    (r"\|T1_hat - T1\|", r"|\hat T_1 - T_1|"),
    (r"T_hat\^-1\(z\)", r"\hat T^{-1}(z)"),
    (r"T_hat\^-1", r"\hat T^{-1}"),
    (r"T\^-1", r"T^{-1}"),
    (r"T_hat", r"\hat T"),
    (r"\bPhi\b", r"\Phi"),
    (r"y \+ sigma N\(0, 1\)", r"y + \sigma\,\mathcal{N}(0, 1)"),
    (r"\bR = sigma\^2", r"R = \sigma^2"),
    (r"\bsigma\^2\b", r"\sigma^2"),
    (r"\bsigma\b", r"\sigma"),
    (r"\bQ = 1e-6 I\b", r"Q = 10^{-6} I"),
    (r"\bR = 1e-4 I\b", r"R = 10^{-4} I"),
    (r"\bP\(0\) = 0\.1 I\b", r"P(0) = 0.1\,I"),
    (r"\bz\(0\) = 0\b", r"z(0) = 0"),
    (r"\bx_hat\b", r"\hat x"),
    (r"\b(\d+)x(\d+)\b", r"\1\times \2"),
    (r"\b(\d+)\^(\w+)\b", r"\1^{\2}"),
    (r"\b(\d(?:\.\d+)?)e([-+]?\d+)\b", None),  # 1e-3: a number
    (r"\b([TR])(\d)_Linf\b", r"L_\infty(\1_\2)"),
    (r"\b([TR])(\d)_L([12])\b", r"L_\3(\1_\2)"),
    (r"\bL_?inf\(T_?(\d)\)", r"L_\infty(T_\1)"),
    (r"<=", r"\le"),
    (r">=", r"\ge"),
    (r"->", r"\to"),
    (r"\bLinf\b", r"L_\infty"),
    (r"\bL([12])\(T(\d)\)", r"L_\1(T_\2)"),
    (r"\bL([12])\b", r"L_\1"),
    (r"\b([TRxz])(\d)\b", r"\1_\2"),
]
_MATH_PATTERN = re.compile("|".join(f"({pattern})" for pattern, _ in _MATH))


def latex_math_text(text: str) -> str:
    """Plain text as LaTeX, its ASCII math (``T_hat(Phi(x)) - A T_hat(x) - b(h(x))``, ``Linf``, ``T1``, ``20x20``,
    ``5^3``, ``1e-3``, ``sigma``) set in math and the rest escaped (``latex_text``)."""
    out, position = [], 0
    for match in _MATH_PATTERN.finditer(text):
        out.append(latex_text(text[position : match.start()]))
        out.append(f"${_math_of(match)}$")
        position = match.end()
    out.append(latex_text(text[position:]))
    return "".join(out)


def _math_of(match: re.Match) -> str:
    """The LaTeX of the first of _MATH's patterns that matched."""
    offset = 1
    for pattern, replacement in _MATH:
        groups = re.compile(pattern).groups
        if match.group(offset) is not None:
            found = match.group(offset)
            if replacement is None:
                return latex_number(found) or latex_text(found)
            return _expand(replacement, re.compile(pattern).fullmatch(found).groups())
        offset += groups + 1
    raise AssertionError("a match of no pattern")


def _expand(template: str, groups: tuple[str, ...]) -> str:
    """``template`` with \\1, \\2, ... replaced by ``groups``; every other backslash is LaTeX's."""
    return re.sub(r"\\(\d)", lambda reference: groups[int(reference.group(1)) - 1], template)


def latex_text(text: str) -> str:
    """Plain text made safe for LaTeX (underscores, braces, percent signs, ...)."""
    replacements = {
        "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
        "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
        "<": r"\textless{}", ">": r"\textgreater{}",  # the default OT1 font prints < and > as inverted marks
    }  # fmt: skip
    escaped = "".join(replacements.get(ch, ch) for ch in text)
    # a name pair takes an en dash and stays on one line (a column once wrapped it into "Levenberg-/Marquardt")
    return escaped.replace("Levenberg-Marquardt", "\\mbox{Levenberg--Marquardt}")


def to_markdown(table: pd.DataFrame, title: str) -> str:
    """A GitHub-flavoured markdown table under a heading (for reading the results without LaTeX)."""
    shown = table.drop(columns=[c for c in table.columns if str(c).startswith("_")]).reset_index()
    header = "| " + " | ".join(str(c) for c in shown.columns) + " |"
    rule = "|" + "---|" * len(shown.columns)
    rows = ["| " + " | ".join(str(v) for v in row) + " |" for row in shown.itertuples(index=False)]
    heading, rest = markdown_heading(title)
    return "\n".join([f"### {heading}", "", *([rest, ""] if rest else []), header, rule, *rows, ""])


HEADING_CHARACTERS = 100  # a longer caption becomes a short heading with the whole caption as a paragraph under it


def markdown_heading(caption: str) -> tuple[str, str]:
    """A caption as (heading, paragraph): a short caption is the heading alone; a longer one is headed by its
    first clause outside parentheses (up to ": ", "; " or ". "), or its first words, and kept whole below."""
    if len(caption) <= HEADING_CHARACTERS:
        return caption, ""
    depth, cut = 0, None
    for i, character in enumerate(caption[:HEADING_CHARACTERS]):
        depth += {"(": 1, ")": -1}.get(character, 0)
        if depth == 0 and caption[i : i + 2] in (": ", "; ", ". ") and i >= 12:
            cut = i
            break
    if cut is None:
        cut = caption.rfind(" ", 0, HEADING_CHARACTERS)
    return caption[:cut].rstrip(" ,") + ("" if caption[cut] in ":;." else " ..."), caption
