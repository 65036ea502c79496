"""Check: does a profile's stored PINN results meet issue 15's accuracy goal in every cell of the paper's tables?

The goal: every median >= 10x below the paper's and every 95th percentile below the paper's median, in each
(component, norm) cell of the entire-domain, greedy and greedy-uncertainty (first 100/200/300/400 repeats)
tables. The power series is left out: its cells are the exact Taylor polynomial's truncation error, not a
training outcome (``reports/<profile>/tables/*power-series_comparison.tex`` say how they relate to the paper's).

    python benchmarks/accuracy_goal.py --profile fast

Reads the committed stores (no training), prints one row per cell and the worst cell per criterion, writes
reports/benchmarks/accuracy_goal_<profile>.md; exits 1 when some cell misses.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from suite.core.metrics import NORMS
from suite.pipeline.profiles import ProfileResults, load_profile
from suite.reporting import load_paper, paper_column, statistics, usable

ROOT = Path(__file__).resolve().parents[1]
SPEEDUP = 10.0  # the median must be this many times below the paper's


def missed(row: dict) -> bool:
    """Whether a cell of :func:`cells` misses the goal."""
    return row["median_below_by"] < SPEEDUP or row["p95_over_paper_median"] >= 1.0


def cells(profile_name: str) -> list[dict]:
    profile = load_profile(name=profile_name)
    results = ProfileResults(profile)
    paper = load_paper()["problems"]
    rows = []
    for problem in profile.problems:
        if problem not in paper:
            continue
        for solver in ("pinn-single", "pinn-greedy"):
            frame = results.frame(problem, solver)
            column = paper_column(solver)
            if frame is None or column not in paper[problem]:
                continue
            # the first N repeats, failed ones included, as the uncertainty tables take them (reporting)
            frame = frame.sort_values("repeat")
            tables = {"errors": (paper[problem][column], frame)}
            if solver == "pinn-greedy":
                for count, reference in paper[problem].get(f"{column}_uq", {}).items():
                    tables[f"first {count}"] = (reference, frame.iloc[: int(count)])
            for table, (reference, rows_used) in tables.items():
                for component, norms in reference.items():
                    for norm in NORMS:
                        stats = statistics(rows_used, f"{component}_{norm}")
                        median, p95 = (np.nan, np.nan) if stats is None else (stats[0], stats[2])
                        theirs = norms[norm][0]
                        rows.append(
                            {
                                "problem": problem,
                                "solver": solver,
                                "table": table,
                                "cell": f"{norm}({component})",
                                "repeats": len(usable(rows_used)),
                                "median": median,
                                "p95": p95,
                                "paper_median": theirs,
                                "median_below_by": theirs / median if median > 0 else np.inf,
                                "p95_over_paper_median": p95 / theirs,
                            }
                        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", default="fast")
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    args = parser.parse_args()
    rows = cells(args.profile)
    if not rows:
        raise SystemExit(f"profile {args.profile!r} has no stored PINN results for the paper's problems")
    misses = [r for r in rows if missed(r)]
    worst_median = min(rows, key=lambda r: r["median_below_by"])
    worst_tail = max(rows, key=lambda r: r["p95_over_paper_median"])
    lines = [
        f"# Accuracy goal, profile {args.profile}: every median >= {SPEEDUP:g}x below the paper's, every p95 below "
        "the paper's median",
        "",
        f"{len(rows)} cells, {len(misses)} missed. Worst median: {worst_median['problem']} {worst_median['solver']} "
        f"({worst_median['table']}) {worst_median['cell']}, {worst_median['median']:.3g} against "
        f"{worst_median['paper_median']:.3g} ({worst_median['median_below_by']:.1f}x below). Worst p95: "
        f"{worst_tail['problem']} {worst_tail['solver']} ({worst_tail['table']}) {worst_tail['cell']}, "
        f"{worst_tail['p95']:.3g} against the paper's median {worst_tail['paper_median']:.3g} "
        f"({worst_tail['p95_over_paper_median']:.2f} of it).",
        "",
        "| problem | solver | table | cell | repeats | median | p95 | paper median | median below by "
        "| p95 / paper median |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        flag = " **miss**" if missed(r) else ""
        lines.append(
            f"| {r['problem']} | {r['solver']} | {r['table']} | {r['cell']} | {r['repeats']} | {r['median']:.3g} | "
            f"{r['p95']:.3g} | {r['paper_median']:.3g} | {r['median_below_by']:.1f}x | "
            f"{r['p95_over_paper_median']:.3f}{flag} |"
        )
    text = "\n".join(lines) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"accuracy_goal_{args.profile}.md").write_text(text)
    print(text)
    raise SystemExit(1 if misses else 0)


if __name__ == "__main__":
    main()
