"""``obsbench run``, ``runs``, ``sync``, ``restamp``: seeded repeats into the results store, tracked in MLflow."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from tqdm.auto import tqdm

from problems import get_problem
from solvers.base import USABLE_STATUSES
from suite.cli.common import budget_hint, relative_error, warn
from suite.core import config
from suite.core.grids import evaluation_grid
from suite.core.metrics import Summary, metric_names
from suite.experiment import Experiment
from suite.provenance import code_digest
from suite.reporting import count
from suite.runner import RunOptions, RunReport
from suite.store import ResultStore, experiment_of
from suite.tracked import TrackingLogger, run_tracked
from suite.tracking import Tracker, TrackingUnavailable, check_tracking_uri, first_trained_ms, store_exists


def _print_summary(report: RunReport, problem_n: int) -> None:
    """The run's line, the median (p5, p95) of every norm, the failed repeats, and a hint where repeats stopped on
    their budget far from the solution."""
    frame = report.frame
    usable = frame[frame["status"].isin(USABLE_STATUSES)]
    print(
        f"{report.experiment.label}: {count(len(frame), 'repeat')} ({report.computed} computed, {report.reused} "
        f"reused from the store), {report.failures} failed, {report.seconds:.1f} s"
    )
    single = len(usable) == 1  # a deterministic solver's one repeat: its value, not three equal numbers
    if len(usable):
        heading = "value" if single else f"median (p5, p95) over {count(len(usable), 'usable repeat')}"
        print(f"  {'norm':8} {heading}")
    for name in metric_names(problem_n):
        summary = Summary.of(usable[name].to_numpy(dtype=float))
        if summary.count:
            percentiles = "" if single else f" ({summary.p5:.3e}, {summary.p95:.3e})"
            print(f"  {name:8} {summary.median:.3e}{percentiles}")
    for row in frame[~frame["status"].isin(USABLE_STATUSES)].itertuples():
        print(f"  repeat {row.repeat} (seed {row.seed}) {row.status}: {row.message}")
    problem = get_problem(report.experiment.problem)
    points = evaluation_grid(problem.box)
    errors = [relative_error(problem, record, points) for record in frame.to_dict("records")]
    hint = budget_hint(list(frame["status"]), errors)
    if hint:
        print(f"  note: {hint}")


def command_run(args: argparse.Namespace) -> int:
    if not args.no_tracking:
        check_tracking_uri(args.tracking_uri)  # a typo in a local store's path is refused before any work
    # the logger process starts now, so that its interpreter and imports overlap this one's (torch, the solver)
    with contextlib.ExitStack() as stack:
        logger = None if args.no_tracking else stack.enter_context(TrackingLogger())
        return _run(args, logger)


def _run(args: argparse.Namespace, logger: TrackingLogger | None) -> int:
    experiment = Experiment.create(
        args.problem,
        args.solver,
        args.repeats,
        args.seed,
        config.parse_assignments(args.set),
        code_digest(args.problem, args.solver),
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
    run = run_tracked(experiment, store, options, track=not args.no_tracking, uri=args.tracking_uri, warn=warn,
                      logger=logger)  # fmt: skip
    _print_summary(run.report, get_problem(experiment.problem).n)
    print(f"  stored in {store.path(experiment)}")
    if run.uri is not None:
        runs = count(run.children_logged, "new repeat run")
        print(f"  logged to MLflow ({run.uri}): {runs}, {run.logging_seconds:.1f} s")
    return 0


def command_sync(args: argparse.Namespace) -> int:
    """Every store file of ``--store`` into MLflow; a pipeline profile's files with the plug-ins params.yaml gives
    that profile (its ``plugins:``, or its ``studies:`` entry) loaded too. A file whose problem or solver cannot be
    found is skipped with one line naming what to load; the rest are synced (exit 1 if any was skipped)."""
    from suite.core.errors import ObsbenchError
    from suite.core.registry import active_plugins
    from suite.tracking import TrackingUnavailable

    store = ResultStore(Path(args.store))
    tracker = Tracker.connect(args.tracking_uri)  # unreachable: TrackingUnavailable -> exit 2 below
    files = list(store.files())
    bar = tqdm(files, desc="sync", unit="experiment", disable=None)
    skipped, plugins_of = [], {}
    for path in bar:
        profile = _profile_of(path)
        if profile not in plugins_of:
            plugins_of[profile] = _profile_plugins(profile)
        try:
            with active_plugins(plugins_of[profile]):
                frame = store.read_file(path)
                experiment = experiment_of(frame)
                parent = tracker.begin(experiment, profile, started_ms=first_trained_ms(frame))
                timing = tracker.log(experiment, frame, parent, profile=profile)
        except TrackingUnavailable:
            raise
        except ObsbenchError as error:  # a plug-in not loaded, a damaged file: the others are synced
            skipped.append(path)
            bar.write(f"obsbench: skipped {path}: {error}", file=sys.stderr)
            continue
        logged = timing["children_logged"]
        bar.write(f"{experiment.label} ({profile}): {count(len(frame), 'repeat')}, {logged} newly logged")
    if skipped:
        print(f"obsbench: {count(len(skipped), 'store file')} skipped, {len(files) - len(skipped)} synced; each skip "
              "above says why and what to do, then run sync again (what is logged is not logged twice)",
              file=sys.stderr)  # fmt: skip
        return 1
    return 0


def _profile_plugins(profile: str) -> tuple[str, ...]:
    """The plug-in paths params.yaml gives a pipeline profile (none for a command's own store, or a profile that
    is not in params.yaml)."""
    from suite.core.errors import ObsbenchError
    from suite.pipeline.profiles import load_profile
    from suite.tracking import OWN_PROFILE

    if profile == OWN_PROFILE:
        return ()
    try:
        return load_profile(name=profile).plugins
    except (OSError, ValueError, ObsbenchError):  # not in params.yaml, or unreadable: the files name what is missing
        return ()


def _profile_of(path: Path) -> str:
    """The pipeline profile a store file belongs to (results/<profile>/...), or `own` for a command's store."""
    from suite.provenance import ROOT
    from suite.tracking import OWN_PROFILE

    try:
        parts = Path(path).resolve().relative_to(ROOT / "results").parts
    except ValueError:
        return OWN_PROFILE
    return parts[0] if len(parts) > 1 else OWN_PROFILE


def command_restamp(args: argparse.Namespace) -> int:
    from suite.core.errors import require_integer
    from suite.restamp import CHECK_HINT, old_code, restamp_file

    require_integer("check", args.check, hint=CHECK_HINT)  # before the old code is extracted
    if not args.no_tracking:
        check_tracking_uri(args.tracking_uri)
    store = ResultStore(Path(args.store))
    mismatched = 0
    files = list(store.files())
    if not files:
        print(f"no results in {args.store}/")
    restamped = []
    with old_code(args.against) if args.against else contextlib.nullcontext() as tree:
        for path in files:
            report = restamp_file(path, check=args.check, dry_run=args.dry_run, against=tree)
            checked = f", checked repeats {', '.join(map(str, report.checked))}" if report.checked else ""
            print(f"{report.label}: {count(report.repeats, 'repeat')}, {report.outcome}{checked}  ({path})", flush=True)
            if report.outcome == "mismatch":
                mismatched += 1
                warn(report.detail)
            elif report.outcome == "restamped":
                restamped.append(report)
    if restamped and not args.no_tracking and store_exists(args.tracking_uri):  # no store: no parents to carry
        _carry_parents(restamped, args.tracking_uri)
    return 1 if mismatched else 0


def _carry_parents(reports, uri: str | None) -> None:
    """Re-tag the MLflow parents of the restamped experiments with the current code's fingerprint; a tracking
    failure is a warning (the stores are restamped either way, and the next run logs the parents anew)."""
    try:
        tracker = Tracker.connect(uri)
        carried = sum(tracker.carry_parents(report.problem, report.previous, report.fingerprint) for report in reports)
    except TrackingUnavailable as error:
        warn(f"the stores are restamped, but their MLflow parent runs were not carried to the current code: {error}")
        return
    print(f"MLflow ({tracker.uri}): {count(carried, 'parent run')} carried to the current code")
