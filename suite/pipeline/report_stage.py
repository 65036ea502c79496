"""Stage ``report``: compile reports/report.tex with pdflatex into a profile's reports folder."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

from suite.core.errors import ObsbenchError

# what pdflatex's log says when something does not fit: a line wider than the text (by more than TeX's rounding of
# a point or two), a float or page taller than the page, a float pushed past the page's foot
_OVERFLOW = re.compile(
    r"^(Overfull \\hbox \((\d+(?:\.\d+)?)pt too wide\).*|Overfull \\vbox .*|LaTeX Warning: Float too large.*)$",
    re.M,
)


def stage_report(tex: Path, folder: Path, output: Path | None = None, passes: int = 2) -> Path:
    """``tex`` (the template, shared by every profile) compiled in ``folder``: its ``tables/`` and ``figures/``
    first on TeX's search path, then the template's folder (the benchmarks' ``pinn_accuracy/`` inputs), so
    ``folder/report.pdf`` is the profile's report (or ``output/report.pdf``, given ``output``). Whatever does
    not fit the page is printed as a warning (``layout_overflows``); returns the log's path."""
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
    if output is not None:  # the PDF and the log elsewhere (a check of a committed report leaves it untouched)
        command.append(f"-output-directory={output.resolve()}")
    for _ in range(passes):  # the second pass resolves references
        result = subprocess.run(
            [*command, os.path.relpath(tex, folder)],
            cwd=folder, capture_output=True, text=True, timeout=300, env=environment,
        )  # fmt: skip
        if result.returncode != 0:
            raise ObsbenchError(f"pdflatex failed on {tex} in {folder}:\n{result.stdout[-3000:]}")
    written = output or folder
    log = written / tex.with_suffix(".log").name
    for line in layout_overflows(log.read_text(errors="replace")) if log.exists() else ():
        print(f"warning: {tex.name} in {folder}: {line} (see {log.name})")
    print(f"wrote {written / tex.with_suffix('.pdf').name}")
    return log


def layout_overflows(log: str, tolerance_pt: float = 2.0) -> list[str]:
    """pdflatex's complaints in ``log`` about something that does not fit the page: a line wider than the text
    by more than ``tolerance_pt``, a float or page too tall."""
    found = []
    for match in _OVERFLOW.finditer(log):
        width = match.group(2)
        if width is None or float(width) > tolerance_pt:
            found.append(match.group(1))
    return found
