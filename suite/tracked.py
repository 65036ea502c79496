"""MLflow logging around a run, one sequence for ``obsbench run``, ``obsbench solve --track`` and the pipeline's
experiment stage.

Tracking never costs a run: connecting and opening the parent run happen before the work, each chunk's child
runs are logged as the chunk is stored (beside the chunks still training), the parent's aggregates and
artifacts after the work, and any tracking failure is one warning (the store keeps every repeat; ``obsbench
sync`` logs later).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import pandas as pd

from suite.experiment import Experiment
from suite.run_options import RunOptions
from suite.runner import RunReport, run_experiment
from suite.store import ResultStore
from suite.tracking import OWN_PROFILE, Tracker, TrackingUnavailable


@dataclass(frozen=True)
class TrackedRun:
    report: RunReport | None
    uri: str | None = None  # where the repeats were logged; None: not logged
    children_logged: int = 0
    logging_seconds: float = 0.0


class TrackingSession:
    """One experiment's parent run: ``begin`` before the work (so a refused run leaves no run behind and an
    unusable tracking backend is known before any training), ``finish`` with the repeats' records after it.
    Every failure is one call of ``warn`` ending in ``later`` (what to do instead); none raises."""

    def __init__(
        self,
        experiment: Experiment,
        uri: str | None,
        warn: Callable[[str], None],
        later: str,
        profile: str = OWN_PROFILE,
    ) -> None:
        self.experiment = experiment
        self.uri = uri
        self.profile = profile  # the pipeline profile the runs belong to (their MLflow tag), or `own`
        self.warn = warn
        self.later = later
        self.tracker: Tracker | None = None
        self.parent: str | None = None
        self.chunk_children = 0  # children logged by ``chunk`` as their chunks finished
        self.chunk_seconds = 0.0

    def begin(self) -> None:
        try:
            tracker = Tracker.connect(self.uri)
            self.parent = tracker.begin(self.experiment, self.profile)
            self.tracker = tracker
        except TrackingUnavailable as error:
            self.warn(f"{error}; {self.later}")

    def chunk(self, rows: pd.DataFrame) -> None:
        """A finished chunk's repeats, logged at once as child runs: the logging overlaps the chunks still
        training, and an interrupted run has logged what it stored. A failure warns once and leaves the rest
        to ``obsbench sync``."""
        if self.tracker is None or self.parent is None:
            return
        started = time.perf_counter()
        try:
            self.chunk_children += self.tracker.log_children(self.experiment, rows, self.parent, profile=self.profile)
        except TrackingUnavailable as error:
            self.warn(f"{error}; {self.later}")
            self.tracker = None
        self.chunk_seconds += time.perf_counter() - started

    def finish(self, frame: pd.DataFrame, report: RunReport | None = None) -> TrackedRun:
        if self.tracker is None or self.parent is None:
            return TrackedRun(report)
        try:
            timing = self.tracker.log(self.experiment, frame, self.parent, profile=self.profile)
        except TrackingUnavailable as error:
            self.warn(f"{error}; {self.later}")
            return TrackedRun(report)
        children = timing["children_logged"] + self.chunk_children
        return TrackedRun(report, self.tracker.uri, children, timing["seconds"] + self.chunk_seconds)


def run_tracked(
    experiment: Experiment,
    store: ResultStore,
    options: RunOptions | None = None,
    *,
    track: bool = True,
    uri: str | None = None,
    warn: Callable[[str], None] = print,
    profile: str = OWN_PROFILE,
) -> TrackedRun:
    """``run_experiment`` into ``store``, logged to MLflow (tagged with ``profile``) unless ``track`` is false."""
    later = f"the results are stored anyway, and `obsbench sync --store {store.root}` logs them later"
    session = TrackingSession(experiment, uri, warn, later, profile)
    report = run_experiment(
        experiment,
        store,
        options,
        on_start=session.begin if track else None,
        on_chunk=session.chunk if track else None,
    )
    return session.finish(report.frame, report) if track else TrackedRun(report)
