"""MLflow tracking: a parent run per obsbench experiment, a run per repeat in an experiment of their own.

Layout, for each problem (a black-box twin's runs go under its model problem's, ``bp1-bb`` under ``bp1``):

* ``obsbench/<problem>``: one **parent run** per (obsbench experiment, profile): named by what differs between
  the parents of a problem (``pinn-greedy · fast · fixed_linear=True, ...``), tagged ``obsbench.profile`` (the
  pipeline profile, or ``own`` for a command's run), its settings as parameters, each norm's median under the
  norm's own name (``T1_Linf``: the column the repeats sort in too) with ``_p5`` and ``_p95`` beside it, and as
  artifacts the per-repeat records, the trained networks, the loss curves of every repeat on a log scale and the
  percentiles as JSON. The page lists the parents alone, at a glance.
* ``obsbench/<problem> · repeats``: one **run per repeat**, ``#007 fast pinn-greedy``, tagged ``obsbench.parent``
  with its parent's id (the parent's description gives the filter), with the seed, status, norms, loss,
  iterations, its own training time as its duration, and one loss curve over the whole schedule
  (``loss/log10``, step = cumulative LM iteration; ``loss/stage_start`` marks where each stage starts; the
  ``loss/`` prefix makes them the run page's first section of charts).

Values are logged to 4 significant digits (the store keeps every bit). Only the parent process talks to MLflow,
before the parallel work (to find or create the parent) and as each chunk is stored. On a database store
(``sqlite:///mlflow.db``, the default, or a database server) a chunk's repeats go in as one transaction of bulk
inserts into MLflow's own tables (MLflow's ``log_batch`` costs a transaction and tens of ms of Python per call);
on a tracking server, through MLflow's client. Logging is idempotent: the parent is found again by fingerprint
and profile, and only repeats without a run are logged, so a resumed or synced experiment never duplicates them;
``obsbench restamp`` carries a parent to new code that it proved computes the same numbers (``carry_parents``).
A tracking failure never loses results: the store has them, and ``obsbench sync`` logs them later.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import platform
import tempfile
import textwrap
import time
import urllib.error
import urllib.request
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from filelock import FileLock, Timeout

from solvers.base import USABLE_STATUSES
from suite.core.errors import ConfigError, ObsbenchError
from suite.core.metrics import Summary, metric_names
from suite.experiment import Experiment
from suite.provenance import source_revision
from suite.store import LOSS_CURVE, PARAMETERS, PLATFORM, components, decode_loss_curve, export_networks

DEFAULT_URI = "sqlite:///mlflow.db"
FINGERPRINT_TAG = "obsbench.fingerprint"
PROFILE_TAG = "obsbench.profile"
PARENT_TAG = "obsbench.parent"
REPEAT_TAG = "obsbench.repeat"
RESTAMPED_TAG = "obsbench.restamped_from"  # a parent carried to new code by `obsbench restamp`: the old fingerprint
OWN_PROFILE = "own"  # the profile tag of a run made by a command rather than the pipeline
# the training loss's decimal logarithm: MLflow draws a run's metric on a linear axis, where a loss falling from 1e2
# to 1e-9 is a line along the floor
LOSS_CURVE_METRIC = "loss/log10"
STAGE_METRIC = "loss/stage_start"
SIGNIFICANT_DIGITS = 4
# the MLflow UI opens an experiment of this kind in its model-training view (not the GenAI one)
EXPERIMENT_TAGS = {"mlflow.experimentKind": "custom_model_development"}  # MLflow 3's UI: the model-training view
# a view of a parents' experiment that MLflow's UI opens from `?viewStateShareKey=headline` (the experiment tag
# mlflow.sharedViewState.<key>, as the UI's own "share view" writes it): the headline columns, not Source, Models
# and Dataset with the medians behind "Show more columns"
HEADLINE_VIEW = "headline"
SHARED_VIEW_TAG = "mlflow.sharedViewState."


def headline_view(n: int) -> str:
    """The shared view's JSON for a problem with ``n`` components: every component's L_inf median and percentiles,
    the solver, profile and repeat count, newest first."""
    metrics = [f"metrics.`T{j}_Linf{suffix}`" for j in range(1, n + 1) for suffix in ("", "_p5", "_p95")]
    others = ["params.`solver`", "tags.`obsbench.profile`", "params.`repeats`"]
    return json.dumps({"selectedColumns": [*metrics, *others], "orderByKey": "attributes.start_time",
                       "orderByAsc": False})  # fmt: skip


REPEATS_SUFFIX = " · repeats"  # obsbench/<problem> · repeats: the runs of the repeats of obsbench/<problem>'s parents
MLFLOW_BATCH_ENTITIES = 1000  # the most metrics, params and tags one log_batch request takes
LOCK_TIMEOUT_S = 600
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


def store_exists(uri: str | None = None) -> bool:
    """False for a local store (a ``sqlite:///`` file, a ``file:`` folder) that is not there yet (connecting
    would create it), True otherwise."""
    local = _local_store_path(resolve_uri(uri))
    return local is None or local.exists()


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


def _environment_tags() -> dict[str, str]:
    import joblib
    import mlflow
    import torch

    return {
        "logged_by_commit": source_revision(),  # the checkout that logged the run; the repeats': obsbench.revision
        "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cores",
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "joblib": joblib.__version__,
        "mlflow": mlflow.__version__,
    }


def rounded(value: float) -> float:
    """``value`` to SIGNIFICANT_DIGITS significant digits (what the UI shows; the store keeps every bit)."""
    return float(f"{value:.{SIGNIFICANT_DIGITS}g}")


def aggregate_metrics(frame: pd.DataFrame, n: int) -> dict[str, float]:
    """Over the usable repeats: each norm's median under its own name (``T1_Linf``, the repeats' column) with
    ``_p5`` and ``_p95`` beside it, the median loss, iterations and training time, and the repeat counts."""
    usable = frame[frame["status"].isin(USABLE_STATUSES)]
    out = {}
    names = metric_names(n)
    for name in ["T1_Linf", *(name for name in names if name != "T1_Linf")]:  # the headline first (see _begin)
        summary = Summary.of(usable[name].to_numpy(dtype=float))
        if summary.count:
            out.update({name: summary.median, f"{name}_p5": summary.p5, f"{name}_p95": summary.p95})
    out.update({"n_repeats": float(len(frame)), "n_failed": float(len(frame) - len(usable))})
    for name in ("loss", "iterations", "wall_time_s"):
        values = usable[name].to_numpy(dtype=float)
        if len(values) and np.isfinite(values).any():
            out[name] = float(np.nanmedian(values))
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


def experiment_description(name: str) -> str:
    """What an obsbench experiment of MLflow holds (its description on the experiment's page)."""
    if name.endswith(REPEATS_SUFFIX):
        return (
            f"One run per seeded repeat of the parent runs in **{name.removesuffix(REPEATS_SUFFIX)}**: its seed, "
            "status, error norms (sort by `T1_Linf` for the worst seeds), its share of its batch's wall and CPU "
            "time, and its loss curve over the whole schedule (`loss/log10`). Filter by "
            "`tags.obsbench.parent` for one experiment's repeats."
        )
    return (
        "One parent run per experiment (problem, solver, settings) and profile: the medians of the error norms "
        "over its repeats with their 5th and 95th percentiles (`T1_Linf`, `T1_Linf_p5`, `T1_Linf_p95`), its "
        f"settings, and as artifacts the repeats' records, networks and loss curves. Its repeats: **{name}"
        f"{REPEATS_SUFFIX}**. With those medians as the table's columns: this page's address with "
        f"`?viewStateShareKey={HEADLINE_VIEW}`."
    )


def repeats_experiment_name(problem: str) -> str:
    """Where the runs of the repeats of ``obsbench/<problem>``'s parents go."""
    return f"{mlflow_experiment_name(problem)}{REPEATS_SUFFIX}"


def parent_name(experiment: Experiment, profile: str) -> str:
    """What tells a problem's parents apart, first: the solver, the profile, the settings that differ."""
    settings = ", ".join(f"{k}={v}" for k, v in experiment.differing.items())
    seed = f" · root_seed={experiment.root_seed}" if experiment.root_seed else ""
    return f"{experiment.solver} · {profile}" + (f" · {settings}" if settings else "") + seed


def curve_metrics(cell) -> tuple[list[tuple[int, float]], list[tuple[int, float]]]:
    """A repeat's stored loss curve as one series over the whole schedule: (cumulative LM iteration, loss), and
    where each stage starts: (cumulative iteration, stage number)."""
    series, starts = [], []
    offset, current, last = 0, None, 0
    for stage, iterations, loss in decode_loss_curve(cell):
        if stage != current:
            offset += last
            current, last = stage, 0
            starts.append((offset, float(stage)))
        last = max(last, iterations)
        if np.isfinite(loss):
            series.append((offset + iterations, float(loss)))
    return series, starts


@dataclass(frozen=True)
class RepeatRun:
    """One repeat's run, ready to write: everything MLflow holds of it."""

    run_id: str
    name: str
    start_ms: int
    end_ms: int
    status: str  # MLflow's: FINISHED, FAILED
    tags: dict[str, str]
    params: dict[str, str]
    metrics: list[tuple[str, float, int]]  # (key, value, step)


def trained_ms(values: dict) -> tuple[int, int] | None:
    """(start, end) in epoch ms of the batch that trained a stored repeat (suite.runner.BatchClock); None for a
    row of a store written before the batches' clocks were kept."""
    started, wall = values.get("trained_at"), values.get("batch_wall_s")
    if started is None or wall is None or not (np.isfinite(float(started)) and np.isfinite(float(wall))):
        return None
    start = int(round(1000 * float(started)))
    return start, start + int(round(1000 * float(wall)))


def trained_spans(frame: pd.DataFrame) -> list[tuple[int, int]]:
    """(start, end) in epoch ms of the batches that trained ``frame``'s repeats, for the rows whose store says."""
    return [span for span in map(trained_ms, frame.to_dict("records")) if span is not None]


def first_trained_ms(frame: pd.DataFrame) -> int | None:
    """When the first of ``frame``'s repeats began training (epoch ms), if the store says."""
    starts = [start for start, _ in trained_spans(frame)]
    return min(starts) if starts else None


def code_tags(frame: pd.DataFrame) -> dict[str, str]:
    """The parent's tags naming the code that computed its repeats: their git revisions (``+changes``: with
    uncommitted edits; "not stored" for an older store) and code digests."""
    revisions = frame["revision"].dropna().astype(str).unique() if "revision" in frame else []
    return {
        "obsbench.revision": ", ".join(sorted(revisions)) or "not stored",
        "obsbench.code_version": ", ".join(sorted(frame["code_version"].dropna().astype(str).unique())),
    }


def repeat_runs(experiment: Experiment, frame: pd.DataFrame, parent: str, profile: str, base_ms: int):
    """The runs of ``frame``'s repeats. Each spans the batch it trained in (the repeats of a batch train together,
    one vectorised optimisation; its own share of the batch's wall and CPU time, by optimizer iterations, are its
    ``wall_time_s`` and ``cpu_time_s``). A row of an older store, which kept no clocks, starts ``repeat`` ms after
    ``base_ms`` (the UI's order by start time is the repeats' order) and lasts its share."""
    names = metric_names(components(frame))
    runs = []
    for values in frame.to_dict("records"):
        repeat = int(values["repeat"])
        seconds = float(values["wall_time_s"]) if np.isfinite(float(values["wall_time_s"])) else 0.0
        span = trained_ms(values)
        start, end = span if span is not None else (base_ms + repeat, base_ms + repeat + int(round(1000 * seconds)))
        tags = {
            PARENT_TAG: parent,
            PROFILE_TAG: profile,
            FINGERPRINT_TAG: experiment.fingerprint,
            REPEAT_TAG: str(repeat),
            "status": str(values["status"]),
            "message": str(values["message"])[:5000],
            "solver": experiment.solver,
        }
        if isinstance(values.get(PLATFORM), str):  # where its numbers were computed (older stores: not known)
            tags["obsbench.platform"] = values[PLATFORM]
        if isinstance(values.get("revision"), str):
            tags["obsbench.revision"] = values["revision"]
        tags["obsbench.code_version"] = str(values["code_version"])
        metrics = [
            (key, rounded(float(values[key])), 0)
            for key in (*names, "loss", "iterations", "wall_time_s", "cpu_time_s", "batch_size")
            if values.get(key) is not None and np.isfinite(float(values[key]))
        ]
        series, starts = curve_metrics(values.get(LOSS_CURVE))
        metrics += [(LOSS_CURVE_METRIC, rounded(float(np.log10(loss))), step) for step, loss in series if loss > 0]
        metrics += [(STAGE_METRIC, stage, step) for step, stage in starts]
        metrics = list(dict.fromkeys(metrics))  # a stage's first point may repeat the last one's (as log_batch does)
        usable = str(values["status"]) in USABLE_STATUSES
        runs.append(
            RepeatRun(
                run_id=uuid.uuid4().hex,
                name=f"#{repeat:03d} {profile} {experiment.solver}",
                start_ms=start,
                end_ms=end,
                status="FINISHED" if usable else "FAILED",
                tags=tags,
                params={"seed": str(values["seed"]), "repeat": str(repeat)},
                metrics=metrics,
            )
        )
    return runs


def _write_in_one_transaction(store, experiment_id: str, runs: list[RepeatRun]) -> None:
    """The runs, their tags, params, metrics and latest metrics as bulk inserts into MLflow's own tables (its
    models' table definitions, so the columns are the installed MLflow's), in one transaction."""
    from mlflow.store.tracking.dbmodels.models import SqlLatestMetric, SqlMetric, SqlParam, SqlRun, SqlTag
    from sqlalchemy import insert

    location = store.get_experiment(experiment_id).artifact_location
    rows: dict[type, list[dict]] = {SqlRun: [], SqlTag: [], SqlParam: [], SqlMetric: [], SqlLatestMetric: []}
    user = _user()
    for run in runs:
        artifacts = f"{location.rstrip('/')}/{run.run_id}/artifacts"
        rows[SqlRun].append(
            {
                "run_uuid": run.run_id,
                "name": run.name,
                "artifact_uri": artifacts,
                "experiment_id": int(experiment_id),
                "source_type": "UNKNOWN",
                "source_name": "",
                "entry_point_name": "",
                "user_id": user,
                "status": run.status,
                "start_time": run.start_ms,
                "end_time": run.end_ms,
                "deleted_time": None,
                "source_version": "",
                "lifecycle_stage": "active",
            }
        )
        tags = {**run.tags, "mlflow.runName": run.name, "mlflow.user": user}
        rows[SqlTag] += [{"key": k, "value": v, "run_uuid": run.run_id} for k, v in tags.items()]
        rows[SqlParam] += [{"key": k, "value": v, "run_uuid": run.run_id} for k, v in run.params.items()]
        latest: dict[str, tuple[int, float]] = {}
        for key, value, step in run.metrics:
            rows[SqlMetric].append(
                {"run_uuid": run.run_id, "key": key, "value": value, "timestamp": run.end_ms, "step": step,
                 "is_nan": False}
            )  # fmt: skip
            if key not in latest or (step, value) > latest[key]:
                latest[key] = (step, value)
        rows[SqlLatestMetric] += [
            {"run_uuid": run.run_id, "key": key, "value": value, "timestamp": run.end_ms, "step": step, "is_nan": False}
            for key, (step, value) in latest.items()
        ]
    with store.ManagedSessionMaker() as session:
        for model, entries in rows.items():
            if entries:
                session.execute(insert(model.__table__), entries)


def _logged_in_database(store, parent: str) -> set[int]:
    """The repeat numbers of the runs tagged with ``parent`` as their parent, from MLflow's tags table."""
    from mlflow.store.tracking.dbmodels.models import SqlTag
    from sqlalchemy import and_, select
    from sqlalchemy.orm import aliased

    by_parent, by_repeat = aliased(SqlTag), aliased(SqlTag)
    query = (
        select(by_repeat.value)
        .join(by_parent, by_parent.run_uuid == by_repeat.run_uuid)
        .where(and_(by_parent.key == PARENT_TAG, by_parent.value == parent, by_repeat.key == REPEAT_TAG))
    )
    with store.ManagedSessionMaker() as session:
        return {int(value) for (value,) in session.execute(query)}


def _user() -> str:
    try:
        import getpass

        return getpass.getuser()
    except Exception:  # no user name in this environment (a container without a passwd entry)
        return "unknown"


@dataclass
class Tracker:
    """Logs experiments to one MLflow backend; ``begin`` before the parallel work, ``log`` after it."""

    uri: str
    probe_timeout: float = 5.0

    def __post_init__(self) -> None:
        self._client = None
        self._lock = None
        self._experiment_ids: dict[str, str] = {}
        self._views_shown: set[str] = set()  # parents' experiments whose headline view this tracker has set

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

    @property
    def database(self):
        """MLflow's database store behind the client (sqlite, a database server), or None (a tracking server)."""
        try:
            from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

            store = self.client._tracking_client.store
        except (ImportError, AttributeError):  # another MLflow layout: the client's own calls then
            return None
        return store if isinstance(store, SqlAlchemyStore) else None

    @contextlib.contextmanager
    def serialised(self):
        """Hold a lock beside a local store (``sqlite:///file`` or a folder) for a search-then-create, so that
        concurrent runs of one experiment on this machine make one parent run and one run per repeat. A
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

    def _experiment_id(self, name: str) -> str:
        if name not in self._experiment_ids:
            found = self._call("look up an experiment", self.client.get_experiment_by_name, name)
            tags = {**EXPERIMENT_TAGS, "mlflow.note.content": experiment_description(name)}
            if found is None:
                found_id = self._call("create an experiment", self.client.create_experiment, name, tags=tags)
            else:
                found_id = found.experiment_id
                for key, value in tags.items():  # made by an earlier version: open it in the ML view, described
                    if found.tags.get(key) != value:
                        self._call("tag an experiment", self.client.set_experiment_tag, found_id, key, value)
            self._experiment_ids[name] = found_id
        return self._experiment_ids[name]

    def _show_headline(self, problem: str, n: int) -> None:
        """The parents' experiment of ``problem`` keeps HEADLINE_VIEW for ``n`` components (set once per tracker)."""
        experiment_id = self._experiment_id(mlflow_experiment_name(problem))
        if experiment_id in self._views_shown:
            return
        key, value = f"{SHARED_VIEW_TAG}{HEADLINE_VIEW}", headline_view(n)
        found = self._call("read an experiment", self.client.get_experiment, experiment_id)
        if found.tags.get(key) != value:
            self._call("share the headline view", self.client.set_experiment_tag, experiment_id, key, value)
        self._views_shown.add(experiment_id)

    def begin(self, experiment: Experiment, profile: str = OWN_PROFILE, started_ms: int | None = None) -> str:
        """The parent run of ``experiment`` in ``profile`` (found by fingerprint and profile, or created, starting
        at ``started_ms``: when its first repeat trained, for a store logged afterwards; now if None)."""
        with self.serialised():
            return self._begin(experiment, profile, started_ms)

    def _begin(self, experiment: Experiment, profile: str, started_ms: int | None = None) -> str:
        experiment_id = self._experiment_id(mlflow_experiment_name(experiment.problem))
        query = f"tags.`{FINGERPRINT_TAG}` = '{experiment.fingerprint}' and tags.`{PROFILE_TAG}` = '{profile}'"
        runs = self._call("search runs", self.client.search_runs, [experiment_id], filter_string=query, max_results=1)
        if runs:
            return runs[0].info.run_id
        from mlflow.entities import Param, RunTag

        repeats = repeats_experiment_name(experiment.problem)
        run = self._call(
            "create a run",
            self.client.create_run,
            experiment_id,
            run_name=parent_name(experiment, profile),
            start_time=started_ms,
            tags={
                FINGERPRINT_TAG: experiment.fingerprint,
                PROFILE_TAG: profile,
                "obsbench.label": experiment.label,
            },
        )
        parent = run.info.run_id
        note = (
            f"**{experiment.solver}** on **{experiment.problem}** (profile {profile}): {experiment.repeats} seeded "
            f"repeats, root seed {experiment.root_seed}; settings that differ from the defaults: "
            f"{', '.join(f'{k}={v}' for k, v in experiment.differing.items()) or 'none'}.\n\n"
            "Metrics: each norm's median over the usable repeats under its own name (`T1_Linf`), with `_p5` and "
            "`_p95`. Artifacts: the per-repeat records, the networks (`obsbench observe --load`), every repeat's "
            "loss curve (`loss_curves.png`) and the percentiles (`percentiles.json`).\n\n"
            f"Its repeats are runs of the experiment **{repeats}**: search there for "
            f"`tags.obsbench.parent = '{parent}'`."
        )
        # what differs first (MLflow's compare view draws the first parameters, and the first metric: T1_Linf), and
        # only that: every setting, defaults included, is the artifact settings.json (a short table in the UI)
        params = {f"solver.{k}": v for k, v in experiment.differing.items()}
        params.update({"problem": experiment.problem, "solver": experiment.solver, "root_seed": experiment.root_seed,
                       "repeats": experiment.repeats, "profile": profile})  # fmt: skip
        tags = {**_environment_tags(), "mlflow.note.content": note}
        self._call(
            "log the config",
            self.client.log_batch,
            parent,
            params=[Param(k, str(v)[:6000]) for k, v in params.items()],
            tags=[RunTag(k, v) for k, v in tags.items()],
        )
        return parent

    def carry_parents(self, problem: str, previous: frozenset[str], fingerprint: str) -> int:
        """After ``obsbench restamp`` proved an experiment's stored repeats the same under new code: re-tag its
        parent runs of the fingerprints ``previous`` with ``fingerprint`` (the old one kept in RESTAMPED_TAG), so
        that the next run finds its parent and children instead of logging them all again. A profile that has a
        parent of ``fingerprint`` already keeps both. The children keep the fingerprint they were logged with (they
        are found by their parent's id). Returns how many parents were carried."""
        from mlflow.entities import RunTag

        with self.serialised():
            found = self._call("look up an experiment", self.client.get_experiment_by_name,
                               mlflow_experiment_name(problem))  # fmt: skip
            if found is None:
                return 0

            def parents(value: str):
                query = f"tags.`{FINGERPRINT_TAG}` = '{value}'"
                return self._call("search runs", self.client.search_runs, [found.experiment_id],
                                  filter_string=query, max_results=1000)  # fmt: skip

            taken = {run.data.tags.get(PROFILE_TAG) for run in parents(fingerprint)}
            carried = 0
            for old in sorted(previous - {fingerprint}):
                for run in parents(old):
                    profile = run.data.tags.get(PROFILE_TAG)
                    if profile in taken:
                        continue
                    retagged = [RunTag(RESTAMPED_TAG, old), RunTag(FINGERPRINT_TAG, fingerprint)]
                    self._call("re-tag a parent", self.client.log_batch, run.info.run_id, tags=retagged)  # both or none
                    taken.add(profile)
                    carried += 1
            return carried

    def logged_repeats(self, parent: str, experiment_id: str) -> set[int]:
        """The repeats of ``parent`` that have a run, whoever logged them: on a database store one query of MLflow's
        tags table, on a server a search of the repeats' experiment."""
        database = self.database
        if database is not None:
            return self._call("list the repeats' runs", _logged_in_database, database, parent)
        repeats, token = set(), None
        while True:
            page = self._call(
                "list the repeats' runs",
                self.client.search_runs,
                [experiment_id],
                filter_string=f"tags.`{PARENT_TAG}` = '{parent}'",
                max_results=1000,
                page_token=token,
            )
            repeats.update(int(r.data.tags[REPEAT_TAG]) for r in page if REPEAT_TAG in r.data.tags)
            token = page.token
            if not token:
                break
        return repeats

    def log_figures(self, experiment: Experiment, figures: list[Path], profile: str = OWN_PROFILE) -> None:
        """Attach figures (made after the runs, by the pipeline) to the experiment's parent run."""
        parent = self.begin(experiment, profile)
        for figure in figures:
            self._call("upload a figure", self.client.log_artifact, parent, str(figure), "figures")

    def log(
        self, experiment: Experiment, frame: pd.DataFrame, parent: str, figures: list[Path] = (), *, profile: str = ""
    ) -> dict:
        """The parent's aggregates, artifacts and true duration (the repeats' training time); a run per repeat not
        logged yet. Returns timings."""
        from mlflow.entities import Metric

        started = time.perf_counter()
        now = int(time.time() * 1000)
        aggregates = aggregate_metrics(frame, components(frame))
        self._show_headline(experiment.problem, components(frame))
        self._call(
            "log aggregate metrics",
            self.client.log_batch,
            parent,
            metrics=[Metric(k, rounded(v), now, 0) for k, v in aggregates.items() if np.isfinite(v)],
        )
        logged = self.log_children(experiment, frame, parent, profile=profile)
        children = time.perf_counter() - started
        with tempfile.TemporaryDirectory() as folder:
            folder = Path(folder)
            records = folder / f"{experiment.slug}.records.csv"
            frame.drop(columns=[PARAMETERS, LOSS_CURVE], errors="ignore").to_csv(records, index=False)
            uploads = [(records, None)]
            networks = export_networks(experiment, frame, folder / f"{experiment.slug}.networks.npz")
            if networks is not None:
                uploads.append((networks, None))
            settings = folder / "settings.json"
            settings.write_text(json.dumps(experiment.resolved_settings, indent=2) + "\n")
            uploads.append((settings, None))
            percentiles = folder / "percentiles.json"
            percentiles.write_text(json.dumps(aggregates, indent=2, sort_keys=True) + "\n")
            uploads.append((percentiles, None))
            curves = _loss_curves_figure(experiment, frame, folder / "loss_curves.png")
            if curves is not None:
                uploads.append((curves, None))
            uploads += [(Path(figure), "figures") for figure in figures]
            for path, where in uploads:
                self._call("upload an artifact", self.client.log_artifact, parent, str(path), where)
        start = self._call("read the parent run", self.client.get_run, parent).info.start_time
        from mlflow.entities import RunTag

        self._call(
            "tag the code", self.client.log_batch, parent, tags=[RunTag(k, v) for k, v in code_tags(frame).items()]
        )
        # the parent spans its repeats: to the end of the last batch where the store says when they trained (what
        # sync logs later says the same), else as long as their training times together (older stores)
        ends = [end for _, end in trained_spans(frame)]
        seconds = pd.to_numeric(frame["wall_time_s"], errors="coerce").fillna(0).sum()
        end = max(max(ends), start) if ends else int(start + 1000 * seconds)
        self._call("close the parent run", self.client.set_terminated, parent, end_time=end)
        return {"children_logged": logged, "seconds": time.perf_counter() - started, "children_s": children}

    def log_children(self, experiment: Experiment, frame: pd.DataFrame, parent: str, *, profile: str = "") -> int:
        """A run per repeat of ``frame`` that has none yet (also a chunk as it finishes, while the others train:
        ``log`` then finds them logged); returns how many it logged."""
        parent_run = self._call("read the parent run", self.client.get_run, parent)
        profile = profile or parent_run.data.tags.get(PROFILE_TAG, OWN_PROFILE)
        experiment_id = self._experiment_id(repeats_experiment_name(experiment.problem))
        with self.serialised():  # another process logging the same repeats waits, then finds them logged
            done = self.logged_repeats(parent, experiment_id)
            pending = frame[~frame["repeat"].astype(int).isin(done)]
            runs = repeat_runs(experiment, pending, parent, profile, parent_run.info.start_time)
            if runs:
                self._write(experiment_id, runs)
        return len(runs)

    def _write(self, experiment_id: str, runs: list[RepeatRun]) -> None:
        database = self.database
        if database is not None:
            self._call("log the repeats", _write_in_one_transaction, database, experiment_id, runs)
            return
        from mlflow.entities import Metric, Param

        for run in runs:  # a tracking server: its REST calls, a few per repeat
            created = self._call(
                "create a repeat's run", self.client.create_run, experiment_id, start_time=run.start_ms,
                run_name=run.name, tags=run.tags,
            )  # fmt: skip
            metrics = [Metric(key, value, run.end_ms, step) for key, value, step in run.metrics]
            params = [Param(k, v) for k, v in run.params.items()]
            room = MLFLOW_BATCH_ENTITIES - len(params)
            batches = [metrics[:room]] + [
                metrics[i : i + MLFLOW_BATCH_ENTITIES] for i in range(room, len(metrics), MLFLOW_BATCH_ENTITIES)
            ]
            for index, batch in enumerate(batches):
                self._call(
                    "log a repeat", self.client.log_batch, created.info.run_id, metrics=batch,
                    params=params if index == 0 else [],
                )  # fmt: skip
            self._call(
                "close a repeat's run", self.client.set_terminated, created.info.run_id, status=run.status,
                end_time=run.end_ms,
            )  # fmt: skip


def _loss_curves_figure(experiment: Experiment, frame: pd.DataFrame, path: Path) -> Path | None:
    """Every repeat's loss over its whole schedule (cumulative LM iterations) on a log scale, the median bold."""
    curves = [curve_metrics(cell)[0] for cell in frame.get(LOSS_CURVE, [])]
    curves = [curve for curve in curves if curve]
    if not curves:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    title = textwrap.wrap(f"{experiment.label}: {len(curves)} repeats", 80)  # a long label on lines of its own
    figure, ax = plt.subplots(figsize=(6.4, 4.0))
    # fixed margins (a layout engine cost 0.4 s of a short run), the top one as tall as the title
    figure.subplots_adjust(left=0.12, right=0.97, bottom=0.12, top=0.93 - 0.045 * (len(title) - 1))
    for curve in curves:
        steps, losses = zip(*curve)
        ax.plot(steps, losses, color="C0", alpha=max(0.05, min(0.6, 8 / len(curves))), linewidth=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("LM iterations, all stages")
    ax.set_ylabel("training loss")
    ax.set_title("\n".join(title), fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
