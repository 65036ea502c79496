"""MLflow tracking: one MLflow experiment per problem, a parent run per obsbench experiment, a child per repeat.

Only the parent process talks to MLflow, before the parallel work (to resolve the parent run) and after it.
The embedded default is SQLite ``mlflow.db`` in the working directory; ``MLFLOW_TRACKING_URI`` or an
explicit URI points at a server instead. Logging is idempotent: the parent run is found again by the
experiment's fingerprint tag, and only repeats without a child run are logged, so a resumed or synced
experiment updates its runs and never duplicates them. A tracking failure never loses results: the
store has them, and ``obsbench sync`` logs them later.
"""

from __future__ import annotations

import contextlib
import logging
import os
import platform
import subprocess
import tempfile
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from filelock import FileLock, Timeout

from solvers.base import USABLE_STATUSES
from suite.core.errors import ConfigError, ObsbenchError
from suite.core.metrics import Summary, metric_names
from suite.experiment import Experiment
from suite.store import LOSS_CURVE, PARAMETERS, PLATFORM, components, decode_loss_curve, export_networks

DEFAULT_URI = "sqlite:///mlflow.db"
FINGERPRINT_TAG = "obsbench.fingerprint"
REPEAT_TAG = "obsbench.repeat"
LOSS_CURVE_METRIC = "train_loss"
MLFLOW_BATCH_ENTITIES = 1000  # the most metrics, params and tags one log_batch request takes
LOCK_TIMEOUT_S = 600
# how far back an incremental search of a parent's children looks before the previous search: none beside a
# local store (a lock orders the writers, on one clock), five minutes for a server (other machines' clocks)
CLOCK_SKEW_MS = {"local": 0, "server": 300_000}
HTTP_LIMITS = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "1", "MLFLOW_HTTP_REQUEST_TIMEOUT": "10"}


class TrackingUnavailable(ObsbenchError):
    """The tracking backend could not be reached or refused a call; the results are still in the store."""


def _local_store_path(uri: str) -> Path | None:
    """The file or folder of a local tracking store (``sqlite:///mlflow.db``, ``file:///x``), else None."""
    if uri.startswith("sqlite:///"):
        return Path(uri[len("sqlite:///") :])
    if uri.startswith("file://"):
        return Path(uri[len("file://") :])
    return None


@contextlib.contextmanager
def _quiet_mlflow_store():
    """MLflow's database layer logs each failed statement with its ~60-line traceback before raising; the
    caller turns the exception into one warning, so that log is switched off for the call."""
    logger = logging.getLogger("mlflow.store")
    previous = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(previous)


def resolve_uri(uri: str | None = None) -> str:
    return uri or os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_URI


def check_tracking_uri(uri: str | None = None) -> str:
    """The tracking URI, refused (ConfigError, before any work) where a local store's path cannot be meant: a
    ``sqlite:///`` database in a folder that does not exist (MLflow would create the folder without a word, so a
    typo became a new database somewhere), or one that is a folder; a ``file:`` store that is a file, or whose
    parent folder does not exist. What MLflow itself cannot use stays a warning at connect (``Tracker``)."""
    resolved = resolve_uri(uri)
    given = "--tracking-uri" if uri else "$MLFLOW_TRACKING_URI" if os.environ.get("MLFLOW_TRACKING_URI") else "URI"
    local = _local_store_path(resolved)
    if local is None:
        return resolved
    if resolved.startswith("sqlite:///"):
        if not local.parent.is_dir():
            raise ConfigError(
                f"{given} {resolved}: the folder {local.parent} does not exist; create it, or give the database's "
                "path in an existing folder (sqlite:///path/to/mlflow.db)"
            )
        if local.is_dir():
            raise ConfigError(f"{given} {resolved}: {local} is a folder, not a database file; name a file in it")
    elif local.exists() and not local.is_dir():
        raise ConfigError(f"{given} {resolved}: {local} is a file; a file: store is a folder (as MLflow's mlruns/)")
    elif not local.exists() and not local.parent.is_dir():
        raise ConfigError(f"{given} {resolved}: the folder {local.parent} does not exist; create it, or correct it")
    return resolved


def _probe(uri: str, timeout: float) -> None:
    """Fail fast on a server where nothing listens (MLflow's own client retries for minutes)."""
    if not uri.startswith(("http://", "https://")):
        return
    try:
        with urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout) as response:
            if response.status != 200:
                raise TrackingUnavailable(f"MLflow server {uri} answered {response.status} on /health")
    except (urllib.error.URLError, OSError) as error:
        raise TrackingUnavailable(f"MLflow server {uri} is unreachable: {error}") from None


def _git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _environment_tags() -> dict[str, str]:
    import joblib
    import mlflow
    import torch

    return {
        "git_commit": _git_commit(),
        "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cores",
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "joblib": joblib.__version__,
        "mlflow": mlflow.__version__,
    }


def aggregate_metrics(frame: pd.DataFrame, n: int) -> dict[str, float]:
    """median, p5, p95 of every norm and component over the usable repeats, and the repeat counts."""
    usable = frame[frame["status"].isin(USABLE_STATUSES)]
    out = {"repeats": float(len(frame)), "failures": float(len(frame) - len(usable))}
    for name in metric_names(n):
        summary = Summary.of(usable[name].to_numpy(dtype=float))
        if summary.count:
            out.update({f"{name}_median": summary.median, f"{name}_p5": summary.p5, f"{name}_p95": summary.p95})
    for name in ("loss", "wall_time_s"):
        values = usable[name].to_numpy(dtype=float)
        if len(values) and np.isfinite(values).any():
            out[f"{name}_median"] = float(np.nanmedian(values))
    return {k: float(v) for k, v in out.items()}


def mlflow_experiment_name(problem: str) -> str:
    """``obsbench/<problem>``, where a black-box twin's runs go under its model problem (``bp1-bb`` under
    ``obsbench/bp1``), beside the model-based runs they are compared with; the parent's ``problem`` parameter
    still names the form it ran on."""
    from problems import get_problem

    try:
        model_form = get_problem(problem).model_form
    except ObsbenchError:  # a problem no longer registered (an old store synced): its own name
        model_form = ""
    return f"obsbench/{model_form or problem}"


@dataclass
class Tracker:
    """Logs experiments to one MLflow backend; ``begin`` before the parallel work, ``log`` after it."""

    uri: str
    probe_timeout: float = 5.0

    def __post_init__(self) -> None:
        self._client = None
        self._lock = None
        # per parent run: the repeats known to have a child, and when (ms) the search that found them began
        self._known_children: dict[str, tuple[set[int], int]] = {}

    @classmethod
    def connect(cls, uri: str | None = None) -> Tracker:
        # a server that dies mid-run must cost seconds, not MLflow's default ~4 minutes of retries; a user's
        # own settings of these variables win
        for variable, value in HTTP_LIMITS.items():
            os.environ.setdefault(variable, value)
        tracker = cls(check_tracking_uri(uri))
        _probe(tracker.uri, tracker.probe_timeout)
        return tracker

    @property
    def client(self):
        """The MLflow client, built inside the error wrapper: a tracking URI MLflow cannot use (``garbage``,
        ``foo://bar``) or an ``mlflow.db`` that is not a database is a TrackingUnavailable, never a crash."""
        if self._client is None:
            from mlflow import MlflowClient

            def build():
                client = MlflowClient(tracking_uri=self.uri)
                client.search_experiments(max_results=1)  # opens (and on first use migrates) the store now
                return client

            with self.serialised():  # two processes migrating one fresh database at once: one fails
                self._client = self._call("open the tracking store", build)
        return self._client

    @contextlib.contextmanager
    def serialised(self):
        """Hold a lock beside a local store (``sqlite:///file`` or a folder) for a search-then-create, so that
        concurrent runs of one experiment on this machine make one parent run and one child per repeat. A
        tracking server is shared with other machines, where no local lock reaches: there it is a no-op."""
        local = _local_store_path(self.uri)
        if local is None:
            yield
            return
        if self._lock is None:  # one re-entrant lock object per tracker: nested sections do not deadlock
            self._lock = FileLock(str(local) + ".obsbench-lock", timeout=LOCK_TIMEOUT_S)
        lock = self._lock
        try:
            lock.acquire()
        except Timeout:
            raise TrackingUnavailable(
                f"another obsbench process held the lock on {local} for {LOCK_TIMEOUT_S} s"
            ) from None
        except OSError as error:  # no lock file possible beside the store (a read-only folder): MLflow decides
            raise TrackingUnavailable(f"cannot lock the tracking store {local}: {error}") from None
        try:
            yield
        finally:
            lock.release()

    def _call(self, what: str, function, *args, **kwargs):
        try:
            with _quiet_mlflow_store():
                return function(*args, **kwargs)
        except Exception as error:  # MLflow raises MlflowException, requests' and SQLAlchemy's errors
            # one line: SQLAlchemy's message goes on with the statement, its parameters and a link
            first = str(error).strip().splitlines()[0] if str(error).strip() else ""
            message = f"MLflow ({self.uri}) failed to {what}: {type(error).__name__}: {first}"
            raise TrackingUnavailable(message) from None

    def _experiment_id(self, problem: str) -> str:
        name = mlflow_experiment_name(problem)
        found = self._call("look up an experiment", self.client.get_experiment_by_name, name)
        if found is not None:
            return found.experiment_id
        return self._call("create an experiment", self.client.create_experiment, name)

    def begin(self, experiment: Experiment) -> str:
        """The parent run of ``experiment`` (found by fingerprint, or created); returns its id."""
        with self.serialised():
            return self._begin(experiment)

    def _begin(self, experiment: Experiment) -> str:
        experiment_id = self._experiment_id(experiment.problem)
        runs = self._call(
            "search runs",
            self.client.search_runs,
            [experiment_id],
            filter_string=f"tags.`{FINGERPRINT_TAG}` = '{experiment.fingerprint}'",
            max_results=1,
        )
        if runs:
            return runs[0].info.run_id
        from mlflow.entities import Param, RunTag

        run = self._call(
            "create a run",
            self.client.create_run,
            experiment_id,
            run_name=experiment.label,
            tags={
                FINGERPRINT_TAG: experiment.fingerprint,
                "obsbench.label": experiment.label,
                # the run's description in the MLflow UI
                "mlflow.note.content": (
                    f"{experiment.solver} on {experiment.problem}, {experiment.repeats} seeded repeats (root seed "
                    f"{experiment.root_seed}); settings that differ from the defaults: "
                    f"{', '.join(f'{k}={v}' for k, v in experiment.differing.items()) or 'none'}. One child run "
                    "per repeat; aggregate metrics (median, p5, p95 over the usable repeats) on this run."
                ),
            },
        )
        params = {"problem": experiment.problem, "solver": experiment.solver, "root_seed": experiment.root_seed}
        params.update({f"solver.{k}": v for k, v in experiment.resolved_settings.items()})
        tags = _environment_tags()
        self._call(
            "log the config",
            self.client.log_batch,
            run.info.run_id,
            params=[Param(k, str(v)[:6000]) for k, v in params.items()],
            tags=[RunTag(k, v) for k, v in tags.items()],
        )
        return run.info.run_id

    def logged_repeats(self, parent: str, experiment_id: str) -> set[int]:
        """The repeats of ``parent`` that have a child run. The first call lists every child; later calls of
        this tracker list only the children that ended since its previous search began (every child is closed
        at its logger's ``now``, taken under the lock after that search), so logging in chunks costs linear,
        not quadratic, time in the children, and children another process logged meanwhile are still seen."""
        skew = CLOCK_SKEW_MS["local" if _local_store_path(self.uri) is not None else "server"]
        searched = int(time.time() * 1000)
        known, since = self._known_children.get(parent, (set(), None))
        query = f"tags.mlflow.parentRunId = '{parent}'"
        if since is not None:
            query += f" and attributes.end_time >= {since - skew}"
        repeats, token = set(known), None
        while True:
            page = self._call(
                "list child runs",
                self.client.search_runs,
                [experiment_id],
                filter_string=query,
                max_results=1000,
                page_token=token,
            )
            repeats.update(int(r.data.tags[REPEAT_TAG]) for r in page if REPEAT_TAG in r.data.tags)
            token = page.token
            if not token:
                break
        self._known_children[parent] = (repeats, searched)
        return set(repeats)

    def log_figures(self, experiment: Experiment, figures: list[Path]) -> None:
        """Attach figures (made after the runs, by the pipeline) to the experiment's parent run."""
        parent = self.begin(experiment)
        for figure in figures:
            self._call("upload a figure", self.client.log_artifact, parent, str(figure), "figures")

    def log(self, experiment: Experiment, frame: pd.DataFrame, parent: str, figures: list[Path] = ()) -> dict:
        """Aggregate metrics and artifacts on the parent; one child per repeat not logged yet. Returns timings."""
        from mlflow.entities import Metric

        started = time.perf_counter()
        now = int(time.time() * 1000)
        aggregates = aggregate_metrics(frame, components(frame))
        self._call(
            "log aggregate metrics",
            self.client.log_batch,
            parent,
            metrics=[Metric(k, v, now, 0) for k, v in aggregates.items() if np.isfinite(v)],
        )
        logged = self.log_children(experiment, frame, parent)
        children = time.perf_counter() - started
        with tempfile.TemporaryDirectory() as folder:
            records = Path(folder) / f"{experiment.slug}.records.csv"
            frame.drop(columns=[PARAMETERS, LOSS_CURVE], errors="ignore").to_csv(records, index=False)
            self._call("upload the records", self.client.log_artifact, parent, str(records))
            networks = export_networks(experiment, frame, Path(folder) / f"{experiment.slug}.networks.npz")
            if networks is not None:
                self._call("upload the networks", self.client.log_artifact, parent, str(networks))
            for figure in figures:
                self._call("upload a figure", self.client.log_artifact, parent, str(figure), "figures")
        self._call("close the parent run", self.client.set_terminated, parent)
        return {"children_logged": logged, "seconds": time.perf_counter() - started, "children_s": children}

    def log_children(self, experiment: Experiment, frame: pd.DataFrame, parent: str) -> int:
        """One child run per repeat of ``frame`` that has none yet (also a chunk as it finishes, while the others
        train: ``log`` then finds them logged); returns how many it logged."""
        experiment_id = self._call("read the parent run", self.client.get_run, parent).info.experiment_id
        with self.serialised():  # another process logging the same repeats waits, then finds them logged
            return len(self._log_children(experiment, frame, parent, experiment_id, int(time.time() * 1000)))

    def _log_children(self, experiment: Experiment, frame: pd.DataFrame, parent: str, experiment_id: str, now: int):
        """One child run per repeat that has none yet; returns the repeats logged."""
        from mlflow.entities import Metric, Param

        done = self.logged_repeats(parent, experiment_id)
        pending = frame[~frame["repeat"].astype(int).isin(done)]
        known = self._known_children[parent][0]  # what this call logs is added as it is closed
        names = metric_names(components(frame))
        for row in pending.itertuples(index=False):
            values = row._asdict()
            # the run's times are the training's (wall_time_s per repeat), not the few ms logging takes
            seconds = float(values["wall_time_s"]) if np.isfinite(float(values["wall_time_s"])) else 0.0
            # the tags go in with the run (one transaction fewer than in log_batch)
            tags = {
                "mlflow.parentRunId": parent,
                REPEAT_TAG: str(values["repeat"]),
                "status": str(values["status"]),
                "message": str(values["message"])[:5000],
            }
            if isinstance(values.get(PLATFORM), str):  # where its numbers were computed (older stores: not known)
                tags["obsbench.platform"] = values[PLATFORM]
            child = self._call(
                "create a child run",
                self.client.create_run,
                experiment_id,
                start_time=now - int(1000 * seconds),
                run_name=f"#{values['repeat']} seed {values['seed']} {values['status']}",
                tags=tags,
            )
            metrics = [
                Metric(k, float(values[k]), now, 0)
                for k in (*names, "loss", "iterations", "wall_time_s")
                if np.isfinite(float(values[k]))
            ]
            # the loss curve, a series per stage (train_loss/stage_01, ...: MLflow groups them in one section),
            # stepped by the stage's iterations; older stores have none. One request (one transaction) per
            # MLFLOW_BATCH_ENTITIES, the first with the params and tags
            metrics += [
                Metric(f"{LOSS_CURVE_METRIC}/stage_{stage:02d}", loss, now, iterations)
                for stage, iterations, loss in decode_loss_curve(values.get(LOSS_CURVE))
                if np.isfinite(loss)
            ]
            params = [Param("seed", str(values["seed"])), Param("repeat", str(values["repeat"]))]
            room = MLFLOW_BATCH_ENTITIES - len(params)
            batches = [metrics[:room]] + [
                metrics[start : start + MLFLOW_BATCH_ENTITIES]
                for start in range(room, len(metrics), MLFLOW_BATCH_ENTITIES)
            ]
            for index, batch in enumerate(batches):
                self._call(
                    "log a repeat",
                    self.client.log_batch,
                    child.info.run_id,
                    metrics=batch,
                    params=params if index == 0 else [],
                )
            self._call("close a child run", self.client.set_terminated, child.info.run_id, end_time=now)
            known.add(int(values["repeat"]))
        return pending
