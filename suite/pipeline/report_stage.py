"""Stage ``report``: compile reports/report.tex with pdflatex."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

from suite.core.errors import ObsbenchError


def stage_report(tex: Path) -> None:
    if shutil.which("pdflatex") is None:
        raise ObsbenchError("pdflatex is not installed: apt-get install texlive-latex-base texlive-latex-recommended")
    # a fixed date and ID, so that the same tables and figures give the same PDF bytes
    environment = {**os.environ, "SOURCE_DATE_EPOCH": "0", "FORCE_SOURCE_DATE": "1"}
    for _ in range(2):  # the second pass resolves references
        result = subprocess.run(
            ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", tex.name],
            cwd=tex.parent, capture_output=True, text=True, timeout=300, env=environment,
        )  # fmt: skip
        if result.returncode != 0:
            raise ObsbenchError(f"pdflatex failed on {tex}:\n{result.stdout[-3000:]}")
    print(f"wrote {tex.with_suffix('.pdf')}")
