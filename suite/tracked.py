"""The runner with MLflow logging, as ``obsbench run`` and the pipeline's experiment stage both use it.

Tracking never costs a run: connecting and opening the parent run happen before the work, logging after
it, and any tracking failure is one warning (the store keeps every repeat; ``obsbench sync`` logs later).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from suite.experiment import Experiment
from suite.run_options import RunOptions
from suite.runner import RunReport, run_experiment
from suite.store import ResultStore
from suite.tracking import Tracker, TrackingUnavailable


@dataclass(frozen=True)
class TrackedRun:
    report: RunReport
    uri: str | None = None  # where the repeats were logged; None: not logged
    children_logged: int = 0
    logging_seconds: float = 0.0


def run_tracked(
    experiment: Experiment,
    store: ResultStore,
    options: RunOptions | None = None,
    *,
    track: bool = True,
    uri: str | None = None,
    warn: Callable[[str], None] = print,
) -> TrackedRun:
    later = f"the results are stored anyway, and `obsbench sync --store {store.root}` logs them later"
    opened: dict = {}

    def begin() -> None:
        """The parent run, opened once the store and the backend are known to work (so a refused run leaves
        no run behind in MLflow) and before any training."""
        try:
            tracker = Tracker.connect(uri)
            opened["parent"] = tracker.begin(experiment)
            opened["tracker"] = tracker
        except TrackingUnavailable as error:
            warn(f"{error}; {later}")

    report = run_experiment(experiment, store, options, on_start=begin if track else None)
    tracker = opened.get("tracker")
    if tracker is None:
        return TrackedRun(report)
    try:
        timing = tracker.log(experiment, report.frame, opened["parent"])
    except TrackingUnavailable as error:
        warn(f"{error}; {later}")
        return TrackedRun(report)
    return TrackedRun(report, tracker.uri, timing["children_logged"], timing["seconds"])
