"""MLflow logging around a run, one sequence for ``obsbench run``, ``obsbench solve --track`` and the pipeline's
experiment stage.

Tracking never costs a run: every MLflow call happens in a logger process of its own (``TrackingLogger``), in
order, while the work goes on: importing MLflow and opening its store and the parent run as the work starts, each
chunk's child runs as the chunk is stored, the parent's aggregates and artifacts after the work (which ``finish``
waits for). A process, not a thread: MLflow's import and a fresh store's opening are seconds of Python that a
thread would run under the GIL, interleaved with the training loop's; a process runs them on a core the training
does not use (one worker trains in-process by default). One logger serves every session of a stage. Any tracking
failure is one warning (the store keeps every repeat; ``obsbench sync`` logs later).
"""

from __future__ import annotations

import multiprocessing
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import pandas as pd

from suite.experiment import Experiment
from suite.run_options import RunOptions
from suite.store import ResultStore
from suite.tracking import OWN_PROFILE, Tracker, TrackingUnavailable

if TYPE_CHECKING:
    from suite.runner import RunReport


@dataclass(frozen=True)
class TrackedRun:
    report: RunReport | None
    uri: str | None = None  # where the repeats were logged; None: not logged
    children_logged: int = 0
    logging_seconds: float = 0.0


@dataclass(frozen=True)
class Logged:
    """What a session's logging did: where, how many child runs, how long, and its warnings (said by the caller)."""

    uri: str | None
    children_logged: int
    seconds: float
    warnings: tuple[str, ...]


class LoggingSession:
    """One experiment's parent run and its children, logged in this process (the logger's): ``begin``, ``chunk``
    per stored chunk, ``finish``. Every tracking failure becomes one warning and ends the session's logging."""

    def __init__(
        self, experiment: Experiment, uri: str | None, later: str, profile: str = OWN_PROFILE,
        started_ms: int | None = None,
    ) -> None:  # fmt: skip
        self.experiment = experiment
        self.uri = uri
        self.later = later
        self.profile = profile  # the pipeline profile the runs belong to (their MLflow tag), or `own`
        # when the caller started the work: a new parent starts then, not when this process got MLflow imported
        # (seconds later, after a short run's repeats had trained)
        self.started_ms = started_ms
        self.tracker: Tracker | None = None
        self.parent: str | None = None
        self.children = 0  # logged by ``chunk`` as their chunks finished
        self.seconds = 0.0
        self.warnings: list[str] = []

    def _failed(self, error: TrackingUnavailable) -> None:
        self.warnings.append(f"{error}; {self.later}")
        self.tracker = None

    def begin(self) -> None:
        started = time.perf_counter()
        try:
            tracker = Tracker.connect(self.uri)
            self.parent = tracker.begin(self.experiment, self.profile, self.started_ms)
            self.tracker = tracker
        except TrackingUnavailable as error:
            self._failed(error)
        self.seconds += time.perf_counter() - started

    def chunk(self, rows: pd.DataFrame) -> None:
        if self.tracker is None or self.parent is None:
            return
        started = time.perf_counter()
        try:
            self.children += self.tracker.log_children(self.experiment, rows, self.parent, profile=self.profile)
        except TrackingUnavailable as error:
            self._failed(error)
        self.seconds += time.perf_counter() - started

    def finish(self, frame: pd.DataFrame) -> Logged:
        if self.tracker is not None and self.parent is not None:
            try:
                timing = self.tracker.log(self.experiment, frame, self.parent, profile=self.profile)
                self.children += timing["children_logged"]
                self.seconds += timing["seconds"]
            except TrackingUnavailable as error:
                self._failed(error)
        uri = self.tracker.uri if self.tracker is not None else None
        return Logged(uri, self.children, self.seconds, tuple(self.warnings))


def _import_plotting() -> None:
    """matplotlib with its file backend (what a parent's loss-curve figure needs), imported once: in the logger
    while the caller's repeats train, not after them (0.6 s of a short run's critical path)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401


def _serve(pipe) -> None:
    """The logger process: the sessions' commands, in the order sent, until ``close``. A session's unexpected
    error is sent back when its ``finish`` asks (a tracking failure is a warning, not an error)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the caller's: it closes the pipe, which ends this loop
    sessions: dict[str, LoggingSession] = {}
    failed: dict[str, BaseException] = {}
    while True:
        try:
            command, *arguments = pipe.recv()
        except (EOFError, OSError):  # the caller is gone
            return
        if command == "close":
            return
        key = arguments[0]
        try:
            if command == "begin":
                sessions[key] = LoggingSession(*arguments[1:])
                sessions[key].begin()
                if not pipe.poll():  # idle while the repeats train: import the parent's figure's library now
                    _import_plotting()
            elif command == "chunk" and key in sessions:
                sessions[key].chunk(arguments[1])
            elif command == "finish":
                if key in failed:
                    raise failed.pop(key)
                pipe.send(("done", sessions.pop(key).finish(arguments[1])))
        except BaseException as error:  # noqa: BLE001 - the caller's to raise, with its traceback's text
            sessions.pop(key, None)
            if command == "finish":
                pipe.send(("error", error))
            else:
                failed[key] = error


class TrackingLogger:
    """The logger process (spawned: a fresh interpreter, which imports MLflow, not the training stack) and the
    pipe to it; a context manager, closed (the process joined) on exit."""

    def __init__(self) -> None:
        context = multiprocessing.get_context("spawn")
        self._pipe, child = context.Pipe()
        self._process = context.Process(target=_serve, args=(child,), name="obsbench-tracking", daemon=True)
        self._process.start()
        child.close()

    def send(self, *message) -> None:
        self._pipe.send(message)

    def answer(self) -> Logged:
        kind, payload = self._pipe.recv()
        if kind == "error":
            raise payload
        return payload

    def close(self) -> None:
        if self._process.is_alive():
            self._pipe.send(("close",))
            self._process.join(timeout=120)
        self._pipe.close()

    def __enter__(self) -> TrackingLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class TrackingSession:
    """One experiment's parent run: ``begin`` as the work starts, ``chunk`` per stored chunk, ``finish`` with the
    repeats' records after it, each sent to ``logger`` (its own one when None, closed by ``finish``). Every failure
    is one call of ``warn`` ending in ``later`` (what to do instead); none raises."""

    def __init__(
        self,
        experiment: Experiment,
        uri: str | None,
        warn: Callable[[str], None],
        later: str,
        profile: str = OWN_PROFILE,
        logger: TrackingLogger | None = None,
    ) -> None:
        self.experiment = experiment
        self.uri = uri
        self.warn = warn
        self.later = later
        self.profile = profile
        self._own = logger is None
        self._logger = logger
        self._key = uuid.uuid4().hex

    def begin(self) -> None:
        """Start the logging (the logger connects and opens the parent run while the caller starts the work)."""
        if self._logger is None:
            self._logger = TrackingLogger()
        started_ms = int(time.time() * 1000)
        self._logger.send("begin", self._key, self.experiment, self.uri, self.later, self.profile, started_ms)

    def chunk(self, rows: pd.DataFrame) -> None:
        """A finished chunk's repeats, logged as child runs: the logging overlaps the chunks still training, and an
        interrupted run has logged what it stored."""
        if self._logger is not None:
            self._logger.send("chunk", self._key, rows)

    def finish(self, frame: pd.DataFrame, report: RunReport | None = None) -> TrackedRun:
        """The parent's aggregates and artifacts, after everything sent before; waits for all of it."""
        if self._logger is None:
            self.begin()
        try:
            self._logger.send("finish", self._key, frame)
            logged = self._logger.answer()
        finally:
            if self._own:
                self._logger.close()
        for warning in logged.warnings:
            self.warn(warning)
        if logged.uri is None:
            return TrackedRun(report)
        return TrackedRun(report, logged.uri, logged.children_logged, logged.seconds)


def run_tracked(
    experiment: Experiment,
    store: ResultStore,
    options: RunOptions | None = None,
    *,
    track: bool = True,
    uri: str | None = None,
    warn: Callable[[str], None] = print,
    profile: str = OWN_PROFILE,
    logger: TrackingLogger | None = None,
) -> TrackedRun:
    """``run_experiment`` into ``store``, logged to MLflow (tagged with ``profile``) unless ``track`` is false, by
    ``logger`` (a logger process of its own when None)."""
    from suite.runner import run_experiment

    later = f"the results are stored anyway, and `obsbench sync --store {store.root}` logs them later"
    session = TrackingSession(experiment, uri, warn, later, profile, logger)
    report = run_experiment(
        experiment,
        store,
        options,
        on_start=session.begin if track else None,
        on_chunk=session.chunk if track else None,
    )
    return session.finish(report.frame, report) if track else TrackedRun(report)
