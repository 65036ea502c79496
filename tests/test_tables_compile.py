"""Every committed table (reports/*/tables/*.tex) compiles unchanged in a one-column article that loads the
packages the README names (suite.reporting.LATEX_PACKAGES), with no box more than 1 pt wider than the text: an
author pastes them in as they are."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from suite.reporting import LATEX_PACKAGES

ROOT = Path(__file__).resolve().parents[1]
TABLES = sorted((ROOT / "reports").glob("*/tables/*.tex"))
MARK = "OBSBENCH-TABLE"
SLACK_PT = 1.0  # TeX reports overfull boxes to 0.1 pt; a point is invisible at 10 pt type


def overfull_boxes(log: str) -> list[tuple[str, float]]:
    """(table, how far too wide in pt) for every overfull \\hbox of the log, by the table that caused it."""
    found, current = [], "(preamble)"
    for line in log.splitlines():
        marked = re.search(rf"{MARK} (\S+)", line)
        if marked:
            current = marked.group(1)
        overfull = re.search(r"Overfull \\hbox \((\d+(?:\.\d+)?)pt too wide\)", line)
        if overfull and float(overfull.group(1)) > SLACK_PT:
            found.append((current, float(overfull.group(1))))
    return found


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="needs pdflatex (scripts/install_latex.sh)")
def test_every_table_fits_a_one_column_article_unchanged(tmp_path):
    assert TABLES, "no committed tables"
    body = "\n".join(
        f"\\typeout{{{MARK} {path.relative_to(ROOT)}}}\\input{{{path}}}\\clearpage" for path in TABLES
    )  # fmt: skip
    document = (
        "\\documentclass{article}\n\\usepackage[T1]{fontenc}\n"
        + "".join(f"\\usepackage{{{package}}}\n" for package in LATEX_PACKAGES)
        + f"\\begin{{document}}\n{body}\n\\end{{document}}\n"
    )
    (tmp_path / "tables.tex").write_text(document)
    done = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "tables.tex"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    log = (tmp_path / "tables.log").read_text(errors="replace")
    assert done.returncode == 0, done.stdout[-3000:]
    wide = sorted({(table, round(points, 1)) for table, points in overfull_boxes(log)})
    assert wide == [], wide
