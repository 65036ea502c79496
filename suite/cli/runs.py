"""``obsbench runs``: what a results store holds, one line per experiment (read with pyarrow alone: no pandas,
no torch, so that it answers at once)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from suite.cli.common import aligned, warn
from suite.core.errors import StoreError
from suite.store import ResultStore


def command_runs(args: argparse.Namespace) -> int:
    store = ResultStore(Path(args.store))
    broken = 0
    rows = []
    for path in store.files():
        try:
            summary = store.read_summary(path)
        except StoreError as error:
            warn(str(error))
            broken += 1
            continue
        error = summary.median_T1_Linf
        rows.append(
            [
                summary.label,
                str(summary.repeats),
                str(summary.failed),
                f"{error:.3e}" if math.isfinite(error) else "–",  # no closed-form T: no error to show
                str(path),
            ]
        )
    if not rows and not broken:
        print(f"no results in {args.store}/")
    elif rows:
        print("\n".join(aligned([["experiment", "repeats", "failed", "median Linf(T1)", "file"], *rows], {1, 2, 3})))
    return 1 if broken else 0
