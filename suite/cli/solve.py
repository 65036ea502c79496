"""``obsbench solve``: solve one problem with one solver and print the error table."""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from suite.cli.common import budget_hint, finite_or_null, json_default, relative_error, warn, working
from suite.core import config
from suite.core.grids import evaluation_grid
from suite.core.metrics import NORMS, metric_names
from suite.evaluation import residual_metric_names, residual_norms, residual_system, score, summarize
from suite.experiment import Experiment
from suite.map_check import checked
from suite.provenance import code_digest


def _format_cell(summary: dict[str, float], deterministic: bool) -> str:
    if summary["count"] == 0:
        return "n/a"
    if deterministic:
        return f"{summary['median']:.3e}"
    return f"{summary['median']:.3e} ({summary['p5']:.3e}, {summary['p95']:.3e})"


def _log(session, experiment: Experiment, problem, solutions, elapsed: float) -> None:
    """The solve's repeats as MLflow child runs of the experiment's parent (what `obsbench run` logs)."""
    import pandas as pd

    from suite.reporting import count
    from suite.runner import record_of

    per_repeat = elapsed / max(1, len(solutions))
    frame = pd.DataFrame([record_of(experiment, problem, i, s, per_repeat) for i, s in enumerate(solutions)])
    tracked = session.finish(frame)
    if tracked.uri is not None:
        print(
            f"logged to MLflow ({tracked.uri}): {count(tracked.children_logged, 'new repeat run')}, "
            f"{tracked.logging_seconds:.1f} s",
            file=sys.stderr,
        )


def _record(problem, solution, system, points, images, grid_size: int) -> dict:
    """A repeat's row: its seed and status, its errors against T, its residual from calls of Phi, its stats."""
    record = {"seed": solution.seed, "status": solution.status.value, "message": solution.message}
    record.update(score(problem, solution, grid_size=grid_size))
    usable = solution.status.usable and solution.T_hat is not None
    residual = residual_norms(system, solution.T_hat, points, images) if usable else {}
    record.update({name: residual.get(name, float("nan")) for name in residual_metric_names(problem.n)})
    record.update({k: v for k, v in solution.stats.items() if isinstance(v, int | float | str | list)})
    return record


def command_solve(args: argparse.Namespace) -> int:
    if args.track:
        from suite.tracking import check_tracking_uri

        check_tracking_uri(args.tracking_uri)  # a typo in a local store's path is refused before any work
    overrides = config.parse_assignments(args.set)
    if args.order is not None:
        overrides["order"] = str(args.order)
    # the same validation and the same seeds as `obsbench run` (repeat i of root seed --seed); the code's digest
    # (parsing every file the experiment imports) only where MLflow gets the repeats
    digest = code_digest(args.problem, args.solver) if args.track else ""
    experiment = Experiment.create(args.problem, args.solver, args.repeats, args.seed, overrides, digest)
    problem, solver = experiment.build()
    seeds = [experiment.seed(i) for i in range(experiment.repeats)]
    session = None
    if args.track:
        from suite.tracked import TrackingSession

        later = "the solve goes on untracked (`obsbench run` with the same settings stores and logs these repeats)"
        session = TrackingSession(experiment, args.tracking_uri, warn, later)
        session.begin()
    started = time.perf_counter()
    with working(f"solving {problem.name} / {solver.name}, {experiment.repeats} repeat(s)"):
        solutions = [checked(problem, solution) for solution in solver.solve(problem, seeds)]
    elapsed = time.perf_counter() - started
    if session is not None:
        _log(session, experiment, problem, solutions, elapsed)
    # the functional equation's residual from calls of the system's Phi (its simulator where it has one): the
    # score of a problem without a closed-form T, and a check of any map
    system = residual_system(problem.model_form or problem.name)
    points = evaluation_grid(problem.box, args.grid_size)
    images = system.step(points)
    with working(f"scoring {len(solutions)} map(s) on the {args.grid_size}^{problem.n} test grid"):
        records = [_record(problem, solution, system, points, images, args.grid_size) for solution in solutions]
    names = metric_names(problem.n) + residual_metric_names(problem.n)
    summary = summarize(records, names)
    deterministic = not type(solver).stochastic
    if args.json:
        payload = {
            "problem": problem.name,
            "solver": solver.name,
            "settings": config.settings(solver),
            "grid": f"chebyshev {args.grid_size}^{problem.n}",
            "wall_time_s": elapsed,
            "summary": summary,
            "records": records,
        }
        print(json.dumps(finite_or_null(payload), indent=2, default=json_default, allow_nan=False))
        return 0
    failures = sum(1 for s in solutions if not s.status.usable)
    label = "value" if deterministic else f"median (p5, p95) over {len(solutions) - failures} repeats"
    reference = "T_hat - T" if problem.has_reference else "T_hat - T (no closed-form T: n/a)"
    print(
        f"{problem.name} / {solver.name}: errors of {reference} on the {args.grid_size}^{problem.n} "
        f"Chebyshev test grid ({label}; {elapsed:.2f} s)"
    )
    width = 40 if not deterministic else 12
    print(f"{'':4} {'norm':5} {'':>2}{label[:width]}")
    for j in range(problem.n):
        for norm in NORMS:
            key = f"T{j + 1}_{norm}"
            print(f"T{j + 1:<3} {norm:5} {_format_cell(summary[key], deterministic)}")
    print(f"residual T_hat(Phi(x)) - A T_hat(x) - b(h(x)), Phi from {system.name} ({system.kind}), same grid:")
    for j in range(problem.n):
        for norm in NORMS:
            key = f"R{j + 1}_{norm}"
            print(f"R{j + 1:<3} {norm:5} {_format_cell(summary[key], deterministic)}")
    forcing = float(np.max(np.abs(system.injection(system.output(points))))) or 1.0
    residuals = [max(r.get(f"R{j + 1}_Linf", np.nan) for j in range(problem.n)) / forcing for r in records]
    errors = [relative_error(problem, record, points) for record in records]
    # a solver may say what limits its maps better than the iteration budget does (``diagnosis``, optional)
    diagnosis = getattr(solver, "diagnosis", None)
    hint = (diagnosis(problem, solutions) if diagnosis else None) or budget_hint(
        [s.status.value for s in solutions], errors, residuals
    )
    if hint:
        print(f"note: {hint}")
    if failures:
        print(f"{failures} of {len(solutions)} repeats failed:")
        for solution in solutions:
            if not solution.status.usable:
                print(f"  seed {solution.seed}: {solution.status.value}: {solution.message}")
    degrees = solutions[0].stats.get("degrees")
    if degrees:
        print("conditioning per degree (smallest |prod k^m - lambda_j|, condition number of the Sylvester operator):")
        print(
            "  " + "  ".join(f"{d['degree']}: {d['smallest_divisor']:.1e}/{d['condition_number']:.1e}" for d in degrees)
        )
    for warning in solutions[0].stats.get("warnings", []):
        print(f"warning: {warning}")
    return 0
