"""``obsbench`` command line: list problems with their assumption reports, solve and score."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from problems import get_problem, problem_registry
from solvers import build_solver, solver_registry
from solvers.network import NetworkMap, as_numpy_map, load_networks, save_networks
from suite import config
from suite.errors import ConfigError, ObsbenchError, StoreError
from suite.evaluation import score, summarize
from suite.experiment import Experiment
from suite.linearization import check_assumptions
from suite.metrics import NORMS, metric_names
from suite.observer import NewtonOptions, convergence_study, run_observer
from suite.provenance import code_digest
from suite.runner import BACKENDS, RunOptions, RunReport, run_experiment
from suite.seeds import repeat_seeds
from suite.store import DEFAULT_STORE, ResultStore, experiment_of
from suite.tracking import Tracker, TrackingUnavailable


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

    run = commands.add_parser(
        "run", help="run an experiment's seeded repeats into the results store and log them to MLflow"
    )
    run.add_argument("--problem", required=True, help="problem name (see `obsbench problems`)")
    run.add_argument("--solver", required=True, help="solver name (see `obsbench solvers`)")
    run.add_argument(
        "--repeats",
        type=_positive_int,
        default=1,
        help="seeded repeats 0..N-1 (default 1); "
        "stored repeats are reused, so asking for more computes only the new ones",
    )
    run.add_argument("--seed", type=_nonnegative_int, default=0, help="root seed of the repeats (default 0)")
    run.add_argument("--set", action="append", metavar="KEY=VALUE", help="solver option (repeatable)")
    run.add_argument(
        "--n-jobs",
        type=_positive_int,
        default=1,
        help="parallel workers, one torch thread each (default 1; use the core count)",
    )
    run.add_argument("--backend", choices=BACKENDS, default="loky", help="joblib backend (default loky)")
    run.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler address for --backend dask")
    run.add_argument("--chunk-size", type=_positive_int, help="repeats per task (default: min(16, an even split))")
    run.add_argument("--store", default=str(DEFAULT_STORE), help="results folder (default results/)")
    run.add_argument("--tracking-uri", help="MLflow tracking URI (default $MLFLOW_TRACKING_URI or sqlite:///mlflow.db)")
    run.add_argument("--no-tracking", action="store_true", help="store the results without logging to MLflow")
    run.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar (default: only on a terminal)",
    )

    runs = commands.add_parser("runs", help="list the experiments the results store holds")
    runs.add_argument("--store", default=str(DEFAULT_STORE), help="results folder (default results/)")

    sync = commands.add_parser("sync", help="log every stored experiment to MLflow (what a failed tracking missed)")
    sync.add_argument("--store", default=str(DEFAULT_STORE), help="results folder (default results/)")
    sync.add_argument(
        "--tracking-uri", help="MLflow tracking URI (default $MLFLOW_TRACKING_URI or sqlite:///mlflow.db)"
    )

    restamp = commands.add_parser(
        "restamp",
        help="after a code change that should not change numbers: recompute a sample of each stored experiment "
        "and, where all match bit for bit, stamp it as the current code's",
    )
    restamp.add_argument("--store", default=str(DEFAULT_STORE), help="results folder (default results/)")
    restamp.add_argument("--check", type=int, default=1, help="repeats recomputed per file (default 1)")
    restamp.add_argument("--dry-run", action="store_true", help="check only; write nothing")

    observe = commands.add_parser(
        "observe", help="simulate the observer z+ = A z + b(y), x_hat = T_hat^-1(z) with a trained or loaded T_hat"
    )
    observe.add_argument("--problem", required=True, help="problem name (see `obsbench problems`)")
    observe.add_argument("--solver", help="solver that trains T_hat (see `obsbench solvers`); or give --load")
    observe.add_argument("--seed", type=_nonnegative_int, default=0, help="root seed; the first repeat's is used")
    observe.add_argument("--set", action="append", metavar="KEY=VALUE", help="solver option (repeatable)")
    observe.add_argument("--load", metavar="NPZ", help="networks saved by --save-networks (or the runner)")
    observe.add_argument("--index", type=_nonnegative_int, default=0, help="which network of --load (default 0)")
    observe.add_argument("--save-networks", metavar="NPZ", help="write the trained network here")
    observe.add_argument("--steps", type=_positive_int, default=50, help="simulated steps (default 50)")
    observe.add_argument(
        "--initial-state", metavar="X1,X2,...", help="true initial state (default: the problem's paper experiment)"
    )
    observe.add_argument(
        "--grid",
        type=_nonnegative_int,
        default=7,
        help="initial states per axis for the convergence fraction (default 7; 0 skips it)",
    )
    observe.add_argument("--horizon", type=_positive_int, default=60, help="steps of the convergence study")
    observe.add_argument("--newton-max-iterations", type=_positive_int, default=50, help="Newton cap per step")
    observe.add_argument("--out", metavar="CSV", help="per-step record (default reports/observer/<label>.csv)")
    return parser


def _format_cell(summary: dict[str, float], deterministic: bool) -> str:
    if summary["count"] == 0:
        return "n/a"
    if deterministic:
        return f"{summary['median']:.3e}"
    return f"{summary['median']:.3e} ({summary['p5']:.3e}, {summary['p95']:.3e})"


def command_problems(args: argparse.Namespace) -> int:
    registry = problem_registry()
    for name, problem in registry.items():
        print(
            f"{name} [{problem.kind}] n={problem.n} domain=[{problem.domain_lower}, 0]^{problem.n}: "
            f"{problem.description}"
        )
        print(check_assumptions(problem, order=args.order).text())
        print()
    for file, why in registry.broken.items():
        print(f"{file}: REFUSED, the file does not load: {why}\n")
    return 0


def command_solvers(_: argparse.Namespace) -> int:
    for name, cls in solver_registry().items():
        options = ", ".join(f"{key}={value!r}" for key, value in config.settings(cls()).items())
        print(f"{name} (accepts {', '.join(cls.accepts)} problems): {options}")
    for file, why in solver_registry().broken.items():
        print(f"{file}: REFUSED, the file does not load: {why}")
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
            "settings": config.settings(solver),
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


def _parse_state(text: str, n: int) -> np.ndarray:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != n or not all(np.isfinite(values)):
        raise ConfigError(f"--initial-state must be {n} finite numbers separated by commas, got {text!r}")
    return np.array(values)


def _observer_map(args: argparse.Namespace, problem):
    """T_hat from --load (a saved network) or by training --solver on the first repeat's seed."""
    if args.load:
        architecture, parameters, seeds, metadata = load_networks(args.load)
        if args.index >= len(parameters):
            raise ConfigError(f"--index {args.index} is out of range: {args.load} holds {len(parameters)} networks")
        if metadata.get("problem") not in (None, problem.name, problem.name.removesuffix("-bb")):
            raise ConfigError(f"{args.load} was trained on {metadata['problem']!r}, not on {problem.name!r}")
        return as_numpy_map(architecture, parameters[args.index]), f"loaded-{int(seeds[args.index])}"
    if not args.solver:
        raise ConfigError("observe needs --solver NAME (to train T_hat) or --load NPZ (a saved network)")
    solver = build_solver(args.solver, config.parse_assignments(args.set))
    solver.check_problem(problem)
    check_assumptions(problem).require()
    (seed,) = repeat_seeds(args.seed, problem.name, solver.name, 1)
    (solution,) = solver.solve(problem, [seed])
    if not solution.status.usable:
        raise ObsbenchError(f"training failed for seed {seed}: {solution.status.value}: {solution.message}")
    if args.save_networks:
        if not isinstance(solution.T_hat, NetworkMap):
            raise ConfigError(f"--save-networks needs a network solver; {solver.name!r} does not train one")
        mapping = solution.T_hat
        save_networks(args.save_networks, mapping.architecture, mapping.params[None], [seed], problem=problem.name)
    return solution.T_hat, solver.name if not type(solver).stochastic else f"{solver.name}-seed{seed}"


def _warn(message: str) -> None:
    print(f"obsbench: warning: {message}", file=sys.stderr)


def _print_summary(report: RunReport, problem_n: int) -> None:
    frame = report.frame
    usable = frame[frame["status"].isin(["ok", "not_converged"])]
    print(
        f"{report.experiment.label}: {len(frame)} repeats ({report.computed} computed, {report.reused} reused from "
        f"the store), {report.failures} failed, {report.seconds:.1f} s"
    )
    for name in metric_names(problem_n):
        values = usable[name].to_numpy(dtype=float)
        values = values[np.isfinite(values)]
        if len(values):
            p5, median, p95 = np.percentile(values, [5, 50, 95])
            print(f"  {name:8} {median:.3e} ({p5:.3e}, {p95:.3e})")
    for row in frame[~frame["status"].isin(["ok", "not_converged"])].itertuples():
        print(f"  repeat {row.repeat} (seed {row.seed}) {row.status}: {row.message}")


def _connect(uri: str | None):
    try:
        return Tracker.connect(uri)
    except TrackingUnavailable as error:
        _warn(f"{error}; the results are stored anyway, and `obsbench sync` logs them later")
        return None


def command_run(args: argparse.Namespace) -> int:
    experiment = Experiment.create(
        args.problem,
        args.solver,
        args.repeats,
        args.seed,
        config.parse_assignments(args.set),
        code_digest(args.problem),
    )
    options = RunOptions(
        n_jobs=args.n_jobs,
        backend=args.backend,
        scheduler=args.scheduler,
        chunk_size=args.chunk_size,
        progress=args.progress,
    )
    store = ResultStore(Path(args.store))
    store.load(experiment)  # a corrupt or foreign results file is refused before any work
    tracker, parent = (None, None) if args.no_tracking else (_connect(args.tracking_uri), None)
    if tracker is not None:
        try:
            parent = tracker.begin(experiment)
        except TrackingUnavailable as error:
            _warn(f"{error}; the results are stored anyway, and `obsbench sync` logs them later")
            tracker = None
    report = run_experiment(experiment, store, options)
    _print_summary(report, get_problem(experiment.problem).n)
    print(f"  stored in {store.path(experiment)}")
    if tracker is not None:
        try:
            timing = tracker.log(experiment, report.frame, parent)
            print(
                f"  logged to MLflow ({tracker.uri}): {timing['children_logged']} new repeat runs, "
                f"{timing['seconds']:.1f} s"
            )
        except TrackingUnavailable as error:
            _warn(f"{error}; the results are stored, and `obsbench sync` logs them later")
    return 0


def command_runs(args: argparse.Namespace) -> int:
    store = ResultStore(Path(args.store))
    broken = 0
    rows = []
    for path in store.files():
        try:
            frame = store.read_file(path)
        except StoreError as error:
            _warn(str(error))
            broken += 1
            continue
        usable = frame[frame["status"].isin(["ok", "not_converged"])]
        rows.append(
            f"{frame['label'].iloc[0]:50} {len(frame):5d} repeats {len(frame) - len(usable):4d} failed   "
            f"median Linf(T1) {usable['T1_Linf'].median():.3e}   {path}"
        )
    if not rows and not broken:
        print(f"no results in {args.store}/")
    print("\n".join(rows))
    return 1 if broken else 0


def command_sync(args: argparse.Namespace) -> int:
    store = ResultStore(Path(args.store))
    tracker = Tracker.connect(args.tracking_uri)  # unreachable: TrackingUnavailable -> exit 2 below
    for path in store.files():
        frame = store.read_file(path)
        experiment = experiment_of(frame)
        timing = tracker.log(experiment, frame, tracker.begin(experiment))
        print(f"{experiment.label}: {len(frame)} repeats, {timing['children_logged']} newly logged")
    return 0


def command_restamp(args: argparse.Namespace) -> int:
    from suite.restamp import restamp_file

    store = ResultStore(Path(args.store))
    mismatched = 0
    files = list(store.files())
    if not files:
        print(f"no results in {args.store}/")
    for path in files:
        report = restamp_file(path, check=args.check, dry_run=args.dry_run)
        checked = f", checked repeats {', '.join(map(str, report.checked))}" if report.checked else ""
        print(f"{report.label}: {report.repeats} repeats, {report.outcome}{checked}  ({path})", flush=True)
        if report.outcome == "mismatch":
            mismatched += 1
            _warn(report.detail)
    return 1 if mismatched else 0


def _format_state(values) -> str:
    return "(" + ", ".join(f"{float(v):g}" for v in values) + ")"


def command_observe(args: argparse.Namespace) -> int:
    problem = get_problem(args.problem)
    if args.initial_state:
        start = _parse_state(args.initial_state, problem.n)
    elif problem.observer_initial_state:
        start = np.array(problem.observer_initial_state, dtype=np.float64)
    else:
        raise ConfigError(f"problem {problem.name!r} has no default observer experiment; give --initial-state")
    options = NewtonOptions(max_iterations=args.newton_max_iterations)
    T_hat, label = _observer_map(args, problem)
    analytic_start = np.array(problem.observer_analytic_start) if problem.observer_analytic_start else None
    run = run_observer(problem, T_hat, start[None], args.steps, analytic_start=analytic_start, options=options)
    records = run.records()
    out = Path(args.out) if args.out else Path("reports") / "observer" / f"{problem.name}_{label}.csv"
    out.parent.mkdir(parents=True, exist_ok=True)
    records.to_csv(out, index=False)

    def settle(estimate=None) -> str:
        step = int(run.settle_step(estimate=estimate)[0])
        return "never" if step < 0 else str(step)

    print(f"{problem.name} observer with {label}: x(0) = {_format_state(start)}, z(0) = 0, {args.steps} steps -> {out}")
    print(
        f"  Newton-T_hat: final error {run.error[-1, 0]:.3e}, settles below 1e-3 after step {settle()}; "
        f"Newton iterations max {int(run.newton_iterations.max())}, "
        f"{int((~run.newton_converged).sum())} steps not converged "
        f"(largest residual {float(run.newton_residual.max()):.2e})"
    )
    if run.x_exact_newton is not None:
        print(f"  Newton-exact-T (same z): settles after step {settle(run.x_exact_newton)}")
    if run.x_analytic is not None:
        print(
            f"  analytic T^-1 observer (x_hat(0) = {_format_state(problem.observer_analytic_start)}): "
            f"settles after step {settle(run.x_analytic)}"
        )
    if args.grid:
        study = convergence_study(
            problem, T_hat, points_per_axis=args.grid, horizon=args.horizon, options=options
        ).as_dict()
        exact = study["exact_T_converged_fraction"]
        print(
            f"  from a {args.grid}^{problem.n} grid of initial states over the domain "
            f"(z(0) = 0, {args.horizon} steps): "
            f"{study['converged_fraction']:.1%} settle below 1e-3"
            + ("" if exact is None else f" (exact T: {exact:.1%})")
            + (
                f"; {study['system_non_finite']} trajectories where the system itself leaves Phi's domain are left out"
                if study["system_non_finite"]
                else ""
            )
        )
    return 0


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple | list):
        return list(value)
    return str(value)


COMMANDS = {
    "problems": command_problems,
    "solvers": command_solvers,
    "solve": command_solve,
    "observe": command_observe,
    "run": command_run,
    "runs": command_runs,
    "sync": command_sync,
    "restamp": command_restamp,
}


VALUE_OPTIONS_THAT_MAY_START_WITH_MINUS = ("--initial-state",)


def _join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--initial-state -0.8,-0.4`` as ``--initial-state=-0.8,-0.4``: argparse would take a value starting with
    '-' that is not one plain number for an option, and every point of an [a, 0]^n domain is negative."""
    out, items = [], list(argv)
    index = 0
    while index < len(items):
        item = items[index]
        if item in VALUE_OPTIONS_THAT_MAY_START_WITH_MINUS and index + 1 < len(items):
            out.append(f"{item}={items[index + 1]}")
            index += 2
        else:
            out.append(item)
            index += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(_join_negative_values(sys.argv[1:] if argv is None else argv))
    # one torch thread per process for every command (parallelism is --n-jobs worker processes): on 2 cores
    # 8 seeds x 300 iterations took 84 s with torch's default threads on a loaded machine, 3.6 s with one
    import torch

    torch.set_num_threads(1)
    try:
        return COMMANDS[args.command](args)
    except (ObsbenchError, TrackingUnavailable) as error:
        print(f"obsbench: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
