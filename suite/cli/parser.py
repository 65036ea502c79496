"""obsbench: benchmark observer designs for x(t+1) = Phi(x), y = h(x): solve T(Phi(x)) = A T(x) + b(h(x)) with a power
series or PINNs (or your own method), score the maps, and run the observer z(t+1) = A z + b(y), x_hat = T^-1(z).

Start with `obsbench problems` and `obsbench solvers`; `obsbench COMMAND --help` says more. Your own problems and
solvers load with --plugin PATH (see `obsbench check`)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence

from suite.run_options import BACKENDS, DEFAULT_STORE, DEFAULT_TUNING_STORE, MAX_REPEATS, PIPELINE_STORES


def _integer_at_least(minimum: int, maximum: int | None = None, why: str = ""):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum or (maximum is not None and value > maximum):
            label = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
            if maximum is not None:
                label += f" at most {maximum:,}{why}"
            raise argparse.ArgumentTypeError(f"expected {label}, got {text!r}")
        return value

    return parse


_positive_int = _integer_at_least(1)
_nonnegative_int = _integer_at_least(0)
_repeats = _integer_at_least(1, MAX_REPEATS, " (split a larger study over root seeds)")
_check_order = _integer_at_least(1, 60, " (the divisors to check grow as order^n)")
_steps = _integer_at_least(1, 1_000_000, " (one Newton solve per step and trajectory)")


def _noise(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite standard deviation >= 0, got {text!r}")
    return value


def _cpu_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number of CPU seconds, got {text!r}")
    return value


def _folder(text: str) -> str:
    """A folder path; an empty one (`--store ""`) once wrote into the current folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"expected a folder path, got an empty string (default: {DEFAULT_STORE}/)")
    return text


def _set_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="a solver option (repeatable; `obsbench solvers` lists all)"
    )


def _store_option(parser: argparse.ArgumentParser, default, what: str) -> None:
    parser.add_argument("--store", default=str(default), type=_folder, help=what)


TRACKING_DEFAULT = "(default $MLFLOW_TRACKING_URI or sqlite:///mlflow.db)"


def _tracking_options(parser: argparse.ArgumentParser, untracked: str | None = None) -> None:
    """--tracking-uri, and --no-tracking saying what the command does without MLflow (``untracked``)."""
    parser.add_argument("--tracking-uri", help=f"MLflow tracking URI {TRACKING_DEFAULT}")
    if untracked is not None:
        parser.add_argument("--no-tracking", action="store_true", help=untracked)


class _DefaultsShown(argparse.HelpFormatter):
    """Every option's default in its help line, unless the line states it already or there is none."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        absent = action.default is None or action.default is False or action.default is argparse.SUPPRESS
        shown = not absent and "default" not in text
        return f"{text} (default: %(default)s)" if shown and action.option_strings else text


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="obsbench", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    add_parser = commands.add_parser

    def command(name: str, **kwargs) -> argparse.ArgumentParser:
        """A subcommand whose help page describes it (its one-line help) and shows every default; every one takes
        plug-ins (problems and solvers from outside the package)."""
        sub = add_parser(name, description=kwargs.get("help"), formatter_class=_DefaultsShown, **kwargs)
        sub.add_argument(
            "--plugin",
            action="append",
            metavar="PATH",
            help="a .py file or a folder of them declaring PROBLEMS and/or SOLVERS, loaded beside the built-in ones "
            "(repeatable; also $OBSBENCH_PLUGINS, paths separated by ':')",
        )
        return sub

    commands.add_parser = command

    listing = commands.add_parser("problems", help="list registered problems with their assumption reports")
    listing.add_argument("--order", type=_check_order, default=10, help="non-resonance check order (default 10)")

    commands.add_parser("solvers", help="list registered solvers and their options")

    check = commands.add_parser(
        "check",
        help="check plug-ins before running them: each problem's contract and each solver's, with a 2-repeat "
        "smoke solve; one line per check, exit 1 if any fails",
    )
    check.add_argument(
        "paths", nargs="*", metavar="PLUGIN", help="plug-in files or folders (default: every registered plug-in)"
    )
    check.add_argument(
        "--builtin", action="store_true", help="also check the built-in problems and solvers (slow: minutes)"
    )

    solve = commands.add_parser("solve", help="solve one problem with one solver and print the error table")
    solve.add_argument("--problem", required=True, help="problem name (see `obsbench problems`)")
    solve.add_argument("--solver", required=True, help="solver name (see `obsbench solvers`)")
    solve.add_argument("--order", type=_positive_int, help="power-series order (same as --set order=N)")
    solve.add_argument("--repeats", type=_repeats, default=1, help="seeded repeats (default 1)")
    solve.add_argument("--seed", type=_nonnegative_int, default=0, help="root seed (default 0)")
    solve.add_argument("--grid-size", type=_positive_int, default=20, help="Chebyshev test points per axis")
    _set_option(solve)
    solve.add_argument(
        "--track",
        action="store_true",
        help="log the repeats to MLflow as `obsbench run` does (default: off; nothing is stored either way)",
    )
    _tracking_options(solve)
    solve.add_argument("--json", action="store_true", help="print the numbers as JSON instead of a table")

    run = commands.add_parser(
        "run", help="run an experiment's seeded repeats into the results store and log them to MLflow"
    )
    run.add_argument("--problem", required=True, help="problem name (see `obsbench problems`)")
    run.add_argument("--solver", required=True, help="solver name (see `obsbench solvers`)")
    run.add_argument(
        "--repeats",
        type=_repeats,
        default=1,
        help="seeded repeats 0..N-1 (default 1); "
        "stored repeats are reused, so asking for more computes only the new ones",
    )
    run.add_argument("--seed", type=_nonnegative_int, default=0, help="root seed of the repeats (default 0)")
    _set_option(run)
    run.add_argument(
        "--n-jobs",
        type=_positive_int,
        default=None,
        help="worker processes for the repeats, one thread each: give the core count (default: 1; with "
        "--backend dask, the cluster's worker threads)",
    )
    run.add_argument(
        "--backend",
        choices=BACKENDS,
        default="loky",
        help="where the repeats run: loky (worker processes here) or dask (a cluster, at --scheduler)",
    )
    run.add_argument("--scheduler", metavar="ADDRESS", help="the Dask scheduler's address, for --backend dask")
    run.add_argument(
        "--chunk-size",
        type=_positive_int,
        help="repeats per task (default: at most 16, split into a multiple of --n-jobs chunks of sizes within one)",
    )
    _store_option(run, DEFAULT_STORE, "the results folder")
    _tracking_options(run, "store the results without logging to MLflow")
    run.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar (default: only on a terminal); --progress also splits the repeats into at least 4 "
        "chunks per worker so that the bar moves (the numbers do not depend on the chunks)",
    )

    runs = commands.add_parser("runs", help="list the experiments the results store holds")
    _store_option(runs, DEFAULT_STORE, "the results folder")

    sync = commands.add_parser("sync", help="log every stored experiment to MLflow (what a failed tracking missed)")
    _store_option(sync, DEFAULT_STORE, "the results folder")
    _tracking_options(sync)

    restamp = commands.add_parser(
        "restamp",
        help="after a code change that should not change numbers: recompute a sample of each stored experiment "
        "and, where all match bit for bit, stamp it as the current code's",
    )
    _store_option(restamp, PIPELINE_STORES, "the results folder (the pipeline's stores)")
    restamp.add_argument("--check", type=int, default=1, help="repeats recomputed per file (default 1)")
    restamp.add_argument("--dry-run", action="store_true", help="check only; write nothing")
    restamp.add_argument(
        "--against",
        metavar="REVISION",
        help="the git revision (or folder) of the code that made the results: compare the current code with it "
        "on this machine instead of with the stored numbers (results made on another CPU)",
    )
    restamp.add_argument(
        "--tracking-uri",
        help="MLflow tracking URI whose parent runs of the restamped experiments are carried to the current code, "
        "so that the next run does not log them again (default $MLFLOW_TRACKING_URI or sqlite:///mlflow.db)",
    )
    restamp.add_argument("--no-tracking", action="store_true", help="restamp the stores only; leave MLflow alone")

    tune = commands.add_parser(
        "tune",
        help="search a solver's declared settings (its search_space) with Optuna's seeded TPE within a CPU budget, "
        "on a validation score that never reads the test grid; prints the best settings",
    )
    tune.add_argument("--problem", required=True, help="problem name (see `obsbench problems`)")
    tune.add_argument("--solver", required=True, help="solver name (see `obsbench solvers`)")
    tune.add_argument("--budget", type=_cpu_seconds, required=True, help="CPU seconds the trials may spend")
    tune.add_argument("--seed", type=_nonnegative_int, default=0, help="root seed of the sampler and the repeats")
    tune.add_argument("--trial-repeats", type=_positive_int, default=2, help="seeded repeats scored per trial")
    tune.add_argument(
        "--parallel", type=_positive_int, default=None,
        help="trials proposed together and run side by side, each capped at that share of the budget left "
        "(default 1; with --scheduler the cluster's worker threads)",
    )  # fmt: skip
    tune.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler: each batch of trials on its workers")
    tune.add_argument("--no-pruning", action="store_true", help="run every trial's repeats to the end (no median rule)")
    _set_option(tune)
    _store_option(tune, DEFAULT_TUNING_STORE, "the folder of the study's storage (tuning.db)")
    _tracking_options(tune, "store the study without logging to MLflow")

    observe = commands.add_parser(
        "observe", help="simulate the observer z+ = A z + b(y), x_hat = T_hat^-1(z) with a trained or loaded T_hat"
    )
    observe.add_argument("--problem", required=True, help="problem name (see `obsbench problems`)")
    observe.add_argument("--solver", help="solver that trains T_hat (see `obsbench solvers`); or give --load")
    observe.add_argument("--seed", type=_nonnegative_int, default=0, help="root seed; the first repeat's is used")
    _set_option(observe)
    observe.add_argument("--load", metavar="NPZ", help="networks saved by --save-networks (or the runner)")
    observe.add_argument("--index", type=_nonnegative_int, default=0, help="which network of --load (default 0)")
    observe.add_argument("--save-networks", metavar="NPZ", help="write the trained network here")
    observe.add_argument("--steps", type=_steps, default=50, help="simulated steps (default 50)")
    observe.add_argument(
        "--initial-state", metavar="X1,X2,...", help="true initial state (default: the problem's paper experiment)"
    )
    observe.add_argument(
        "--grid",
        type=_nonnegative_int,
        default=7,
        help="initial states per axis for the convergence fraction (default 7; 0 skips it)",
    )
    observe.add_argument("--horizon", type=_steps, default=60, help="steps of the convergence study")
    observe.add_argument("--newton-max-iterations", type=_positive_int, default=50, help="Newton cap per step")
    observe.add_argument(
        "--restarts",
        type=_nonnegative_int,
        default=0,
        help="restart grid per axis for Newton where the warm start fails (0: the paper's Newton; 3: a 3^n grid "
        "over the domain widened by its width each side)",
    )
    observe.add_argument(
        "--inverse",
        choices=("newton", "decoder", "both"),
        default="newton",
        help="how x_hat = T_hat^-1(z) is computed: Newton's method on T_hat at every step (the paper's), a decoder "
        "network fitted to T_hat's inverse over the domain (the KKL-learning codes'), or both side by side "
        "(default newton)",
    )
    observe.add_argument(
        "--noise", type=_noise, default=0.0, help="standard deviation of the Gaussian noise added to y (0: none)"
    )
    observe.add_argument("--noise-seed", type=_nonnegative_int, default=0, help="seed of the measurement noise")
    observe.add_argument(
        "--filter",
        action="append",
        choices=("ekf", "ukf"),
        help="also run this Kalman filter on the same trajectory and noise (repeatable: --filter ekf --filter ukf)",
    )
    observe.add_argument(
        "--outside-domain",
        action="store_true",
        help="accept an --initial-state outside the problem's domain, where T_hat was not fitted (a robustness run)",
    )
    observe.add_argument(
        "--out",
        metavar="CSV",
        help="per-step record (default runs/observer/<problem>_<solver, settings>_x0=..._steps=N.csv)",
    )
    return parser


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
