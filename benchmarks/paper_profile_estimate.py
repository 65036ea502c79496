"""How long the paper profile's `dvc repro` takes on this machine, from the repeats already stored:
``python benchmarks/paper_profile_estimate.py [--profile paper]``.

Training is over 99% of the paper profile (benchmarks/pipeline_timing.py measures the rest on the quick
profile), and every stored repeat records its wall time (its chunk's time over the chunk's repeats, one torch
thread) and its LM iterations. So the projection is sum(repeats x mean seconds per repeat) / n_jobs per
experiment; an experiment with no stored repeat borrows the seconds per repeat of the same solver on
another problem. It also says how many LM iterations fit in 10 minutes at the measured seconds per
seed-iteration: the budget a 10-minute paper profile would have to fit. Writes
reports/benchmarks/pipeline_<profile>_estimate[_<suffix>].{json,md} (``--suffix`` keeps another machine's files).

``--sample N`` measures instead of reading the store: it runs the first N repeats of every experiment of the
profile (the runner's own chunks, ``n_jobs`` workers, a temporary store) and projects from those, so the
projection is of the code as it is now. With it, ``--set KEY=VALUE`` (repeatable) changes a setting of every
experiment whose solver has it (``--set gram_product=syrk``: the paper profile with the fast one's product).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
from pathlib import Path

from solvers import solver_registry
from suite.core import config
from suite.core.errors import ConfigError
from suite.experiment import Experiment
from suite.pipeline import ROOT, ProfileResults, experiment_for, load_profile
from suite.provenance import numeric_platform
from suite.runner import RunOptions, run_experiment
from suite.store import ResultStore

TEN_MINUTES_S = 600.0


def sampled_experiment(profile, problem: str, solver: str, sample: int, overrides: dict[str, str]) -> Experiment:
    """The first ``sample`` repeats of the profile's experiment, with the ``overrides`` its solver has and takes
    (the black-box solver's finite-difference Jacobian refuses the product settings: it keeps its own)."""
    experiment = experiment_for(profile, problem, solver)
    known = set(config.field_names(solver_registry()[solver]))
    changed = {key: value for key, value in overrides.items() if key in known}
    arguments = (experiment.problem, solver, min(sample, experiment.repeats), experiment.root_seed)
    try:
        return Experiment.create(*arguments, {**dict(experiment.settings), **changed}, experiment.code_version)
    except ConfigError as error:
        if not changed:
            raise
        print(f"{problem} {solver}: keeps its own settings ({error})", flush=True)
        return Experiment.create(*arguments, dict(experiment.settings), experiment.code_version)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--profile", default="paper")
    parser.add_argument("--sample", type=int, default=0, help="measure N repeats of every experiment now")
    parser.add_argument("--suffix", default="", help="written as pipeline_<profile>_estimate_<suffix>.*")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="with --sample: a setting")
    args = parser.parse_args()
    try:
        overrides = config.parse_assignments(args.set)
    except ConfigError as error:
        parser.error(str(error))
    if overrides and not args.sample:
        parser.error("--set needs --sample (the stored repeats were made with the profile's own settings)")
    profile = load_profile(name=args.profile)
    results = ProfileResults(profile)
    sample_store = Path(tempfile.mkdtemp(prefix="obsbench-estimate-")) if args.sample else None
    # (problem, solver) -> the sampled experiment, every one built before any training
    samples = (
        {
            (problem, solver): sampled_experiment(profile, problem, solver, args.sample, overrides)
            for problem in profile.problems
            for solver in profile.solvers
        }
        if sample_store is not None
        else {}
    )
    rows = []
    for problem in profile.problems:
        for solver, spec in profile.solvers.items():
            if sample_store is not None:
                sampled = samples[problem, solver]
                frame = run_experiment(sampled, ResultStore(sample_store), RunOptions(n_jobs=profile.n_jobs)).frame
                print(f"{problem} {solver}: {len(frame)} repeats, {frame['wall_time_s'].mean():.2f} s each", flush=True)
            else:
                frame = results.frame(problem, solver)
            row = {"problem": problem, "solver": solver, "repeats": spec.repeats, "stored": 0}
            if frame is not None and len(frame):
                row.update(
                    stored=len(frame),
                    seconds_per_repeat=float(frame["wall_time_s"].mean()),
                    iterations_per_repeat=float(frame["iterations"].mean()),
                )
            rows.append(row)
    for row in rows:  # an experiment that has not run yet borrows a sibling's cost per iteration
        if row["stored"] == 0:
            sibling = next((r for r in rows if r["solver"] == row["solver"] and r["stored"]), None)
            if sibling is not None:
                row.update(
                    seconds_per_repeat=sibling["seconds_per_repeat"],
                    iterations_per_repeat=sibling["iterations_per_repeat"],
                    borrowed_from=sibling["problem"],
                )
    known = [r for r in rows if "seconds_per_repeat" in r]
    for row in known:
        row["projected_s"] = row["repeats"] * row["seconds_per_repeat"] / profile.n_jobs
    iterations = sum(r["repeats"] * r["iterations_per_repeat"] for r in known)
    core_seconds = sum(r["repeats"] * r["seconds_per_repeat"] for r in known)
    seconds_per_iteration = core_seconds / iterations if iterations else float("nan")
    summary = {
        "profile": profile.name,
        "source": f"{args.sample} repeats per experiment measured" if args.sample else "stored repeats",
        "settings_changed": overrides,
        "machine": f"{os.cpu_count()} cores, {numeric_platform() if args.sample else platform.machine()}",
        "n_jobs": profile.n_jobs,
        "experiments": rows,
        "projected_training_s": round(sum(r["projected_s"] for r in known), 1),
        "seed_iterations": iterations,
        "core_ms_per_seed_iteration": round(1e3 * seconds_per_iteration, 3),
        "seed_iterations_in_10_minutes": round(TEN_MINUTES_S * profile.n_jobs / seconds_per_iteration),
    }
    summary["speedup_needed_for_10_minutes"] = round(summary["projected_training_s"] / TEN_MINUTES_S, 1)
    lines = [
        f"# Profile {profile.name}: time projected from "
        + (f"{args.sample} repeats of each experiment measured now" if args.sample else "the stored repeats")
        + (f", with {', '.join(f'{k}={v}' for k, v in overrides.items())}" if overrides else "")
        + f" ({summary['machine']}, n_jobs {profile.n_jobs})",
        "",
        "| problem | solver | repeats | stored | s per repeat | LM iterations per repeat | projected s |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        borrowed = f" (from {row['borrowed_from']})" if "borrowed_from" in row else ""
        lines.append(
            f"| {row['problem']} | {row['solver']} | {row['repeats']} | {row['stored']} | "
            f"{row.get('seconds_per_repeat', float('nan')):.2f}{borrowed} | "
            f"{row.get('iterations_per_repeat', float('nan')):.0f} | {row.get('projected_s', float('nan')):.0f} |"
        )
    lines += [
        "",
        f"Projected training: {summary['projected_training_s'] / 3600:.2f} h; "
        f"{summary['core_ms_per_seed_iteration']} core-ms per seed-iteration on average; "
        f"10 minutes hold {summary['seed_iterations_in_10_minutes']:.3g} seed-iterations against the profile's "
        f"{iterations:.3g}, so a 10-minute paper profile needs {summary['speedup_needed_for_10_minutes']}x "
        "less training time.",
    ]
    suffix = f"_{args.suffix}" if args.suffix else ""
    out = ROOT / "reports" / "benchmarks" / f"pipeline_{profile.name}_estimate{suffix}"
    out.with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
