"""``obsbench`` command line: list problems with their assumption reports, solve and score."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence

import numpy as np

from problems import get_problem, problem_registry
from solvers import build_solver, solver_registry
from suite import config
from suite.errors import ObsbenchError
from suite.evaluation import score, summarize
from suite.linearization import check_assumptions
from suite.metrics import NORMS, metric_names
from suite.seeds import repeat_seeds


def _integer_at_least(minimum: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            label = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
            raise argparse.ArgumentTypeError(f"expected {label}, got {text!r}")
        return value

    return parse


_positive_int = _integer_at_least(1)
_nonnegative_int = _integer_at_least(0)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="obsbench", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    listing = commands.add_parser("problems", help="list registered problems with their assumption reports")
    listing.add_argument("--order", type=_positive_int, default=10, help="non-resonance check order (default 10)")

    commands.add_parser("solvers", help="list registered solvers and their options")

    solve = commands.add_parser("solve", help="solve one problem with one solver and print the error table")
    solve.add_argument("--problem", required=True, help="problem name (see `obsbench problems`)")
    solve.add_argument("--solver", required=True, help="solver name (see `obsbench solvers`)")
    solve.add_argument("--order", type=_positive_int, help="power-series order (same as --set order=N)")
    solve.add_argument("--repeats", type=_positive_int, default=1, help="seeded repeats (default 1)")
    solve.add_argument("--seed", type=_nonnegative_int, default=0, help="root seed (default 0)")
    solve.add_argument("--grid-size", type=_positive_int, default=20, help="Chebyshev test points per axis")
    solve.add_argument("--set", action="append", metavar="KEY=VALUE", help="solver option (repeatable)")
    solve.add_argument("--json", action="store_true", help="print the numbers as JSON instead of a table")
    return parser


def _format_cell(summary: dict[str, float], deterministic: bool) -> str:
    if summary["count"] == 0:
        return "n/a"
    if deterministic:
        return f"{summary['median']:.3e}"
    return f"{summary['median']:.3e} ({summary['p5']:.3e}, {summary['p95']:.3e})"


def command_problems(args: argparse.Namespace) -> int:
    for name, problem in problem_registry().items():
        print(
            f"{name} [{problem.kind}] n={problem.n} domain=[{problem.domain_lower}, 0]^{problem.n}: "
            f"{problem.description}"
        )
        print(check_assumptions(problem, order=args.order).text())
        print()
    return 0


def command_solvers(_: argparse.Namespace) -> int:
    for name, cls in solver_registry().items():
        defaults = cls()
        options = ", ".join(f"{key}={getattr(defaults, key)!r}" for key in config.field_names(cls))
        print(f"{name} (accepts {', '.join(cls.accepts)} problems): {options}")
    return 0


def command_solve(args: argparse.Namespace) -> int:
    problem = get_problem(args.problem)
    overrides = config.parse_assignments(args.set)
    if args.order is not None:
        overrides["order"] = str(args.order)
    solver = build_solver(args.solver, overrides)
    solver.check_problem(problem)
    check_assumptions(problem).require()
    seeds = repeat_seeds(args.seed, problem.name, solver.name, args.repeats)
    started = time.perf_counter()
    solutions = solver.solve(problem, seeds)
    elapsed = time.perf_counter() - started
    records = []
    for solution in solutions:
        record = {"seed": solution.seed, "status": solution.status.value, "message": solution.message}
        record.update(score(problem, solution, grid_size=args.grid_size))
        record.update({k: v for k, v in solution.stats.items() if isinstance(v, int | float | str | list)})
        records.append(record)
    names = metric_names(problem.n)
    summary = summarize(records, names)
    deterministic = not type(solver).stochastic
    if args.json:
        payload = {
            "problem": problem.name,
            "solver": solver.name,
            "settings": {key: getattr(solver, key) for key in config.field_names(type(solver))},
            "grid": f"chebyshev {args.grid_size}^{problem.n}",
            "wall_time_s": elapsed,
            "summary": summary,
            "records": records,
        }
        print(json.dumps(payload, indent=2, default=_json_default))
        return 0
    failures = sum(1 for s in solutions if not s.status.usable)
    label = "value" if deterministic else f"median (p5, p95) over {len(solutions) - failures} repeats"
    print(
        f"{problem.name} / {solver.name}: errors of T_hat - T on the {args.grid_size}^{problem.n} "
        f"Chebyshev test grid ({label}; {elapsed:.2f} s)"
    )
    width = 40 if not deterministic else 12
    print(f"{'':4} {'norm':5} {'':>2}{label[:width]}")
    for j in range(problem.n):
        for norm in NORMS:
            key = f"T{j + 1}_{norm}"
            print(f"T{j + 1:<3} {norm:5} {_format_cell(summary[key], deterministic)}")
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


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple | list):
        return list(value)
    return str(value)


COMMANDS = {"problems": command_problems, "solvers": command_solvers, "solve": command_solve}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except ObsbenchError as error:
        print(f"obsbench: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
