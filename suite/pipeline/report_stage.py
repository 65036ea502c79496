"""Stage ``report``: compile reports/report.tex with pdflatex into a profile's reports folder."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

from suite.core.errors import ObsbenchError


def stage_report(tex: Path, folder: Path) -> None:
    """``tex`` (the template, shared by every profile) compiled in ``folder``: its ``tables/`` and ``figures/``
    first on TeX's search path, then the template's folder (the benchmarks' ``pinn_accuracy/`` inputs), so
    ``folder/report.pdf`` is the profile's report."""
    if shutil.which("pdflatex") is None:
        raise ObsbenchError("pdflatex is not installed: apt-get install texlive-latex-base texlive-latex-recommended")
    folder.mkdir(parents=True, exist_ok=True)
    # a fixed date and ID, so that the same tables and figures give the same PDF bytes; the trailing separator
    # keeps TeX's own search path after ours
    environment = {
        **os.environ,
        "SOURCE_DATE_EPOCH": "0",
        "FORCE_SOURCE_DATE": "1",
        "TEXINPUTS": os.pathsep.join((".", os.path.relpath(tex.parent, folder), "")),
    }
    command = ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", f"-jobname={tex.stem}"]
    for _ in range(2):  # the second pass resolves references
        result = subprocess.run(
            [*command, os.path.relpath(tex, folder)],
            cwd=folder, capture_output=True, text=True, timeout=300, env=environment,
        )  # fmt: skip
        if result.returncode != 0:
            raise ObsbenchError(f"pdflatex failed on {tex} in {folder}:\n{result.stdout[-3000:]}")
    print(f"wrote {folder / tex.with_suffix('.pdf').name}")
