"""The observer inverses' time per step: ``python benchmarks/observer_inverse_timing.py`` (about a minute).

The pipeline's inverse comparison (``reports/<profile>/tables/observer_inverses.tex``) holds the deterministic
columns (settled fraction, settle step, Newton iterations per step); this adds what it cannot hold, the CPU time
per (step, trajectory), for the same maps (the exact T, the stored power series and each PINN's first stored
network of the profile), the same grid and horizon, with plain Newton and with the restart set. One torch
thread, ``time.process_time``, the best of ``--rounds`` interleaved rounds. Writes
reports/benchmarks/observer_inverse_timing.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import pandas as pd
import torch

from problems import get_problem
from suite import reporting
from suite.observer import NewtonOptions, convergence_study, exact_map
from suite.pipeline.profiles import ProfileResults, load_profile

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", default="fast")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "benchmarks")
    args = parser.parse_args()
    torch.set_num_threads(1)
    profile = load_profile(name=args.profile)
    results = ProfileResults(profile)
    spec = profile.observer
    inverses = (NewtonOptions(), NewtonOptions(restarts_per_axis=spec.restarts_per_axis))
    cases = []
    for problem_name in profile.problems:
        problem = get_problem(problem_name)
        maps = {"exact T": exact_map(problem)} if exact_map(problem) is not None else {}
        for solver in profile.model_solvers():
            stored = results.maps(problem_name, solver, 1)
            if stored:
                maps[reporting.solver_title(solver)] = stored[0][1]
        cases += [(problem, name, mapping, inverse) for name, mapping in maps.items() for inverse in inverses]
    best: dict[int, float] = {}
    studies = {}
    for _ in range(args.rounds):  # interleaved: each round times every case once
        for index, (problem, _, mapping, inverse) in enumerate(cases):
            started = time.process_time()
            study = convergence_study(
                problem, mapping, points_per_axis=spec.grid, horizon=spec.horizon, options=inverse,
                exact_reference=False,
            )  # fmt: skip
            best[index] = min(best.get(index, float("inf")), time.process_time() - started)
            studies[index] = study
    rows = []
    for index, (problem, name, _, inverse) in enumerate(cases):
        study = studies[index]
        per_step = best[index] / (spec.horizon * len(study.initial_states))
        rows.append(
            {
                "problem": problem.name,
                "map": name,
                "inverse": inverse.name,
                "settled": study.fraction,
                "newton_iterations_per_step": study.inverse_iterations,
                "cpu_ms_per_step": 1e3 * per_step,
            }
        )
    frame = pd.DataFrame(rows)
    machine = f"{platform.machine()} {os.cpu_count()} cores, one torch thread, CPU time (best of {args.rounds})"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "observer_inverse_timing.json").write_text(json.dumps({"machine": machine, "rows": rows}, indent=2))
    shown = frame.assign(
        settled=frame["settled"].map(lambda v: f"{100 * v:.1f}%"),
        newton_iterations_per_step=frame["newton_iterations_per_step"].map(lambda v: f"{v:.2f}"),
        cpu_ms_per_step=frame["cpu_ms_per_step"].map(lambda v: f"{v:.3f}"),
    ).set_index(["problem", "map", "inverse"])
    caption = (
        f"Observer inverses, time per (step, trajectory): profile {profile.name}'s maps, a {spec.grid}^n grid of "
        f"initial states, {spec.horizon} steps; {machine}; benchmarks/observer_inverse_timing.py."
    )
    (args.out / "observer_inverse_timing.md").write_text(reporting.to_markdown(shown, caption) + "\n")
    print(shown.to_string())


if __name__ == "__main__":
    main()
