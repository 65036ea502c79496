"""Run an experiment's missing repeats under joblib (loky locally, Dask on a cluster) into the store.

Workers get (experiment, repeat indices, torch threads = 1) and return plain records; only the parent writes
the store, after every finished chunk, so an interrupted run keeps all finished chunks. A chunk that
raises is retried one repeat at a time, so one bad repeat is recorded as failed and the others go on.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import json
import logging
import math
import os
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass

import joblib
import numpy as np
import pandas as pd
import torch
from tqdm.auto import tqdm

from solvers.base import USABLE_STATUSES, Status
from suite.core.errors import ConfigError
from suite.core.metrics import metric_names
from suite.evaluation import score
from suite.experiment import Experiment
from suite.map_check import checked
from suite.provenance import numeric_platform, source_revision
from suite.run_options import BACKENDS, DEFAULT_CHUNK, PROGRESS_STEPS, RunOptions
from suite.store import LOSS_CURVE, PARAMETERS, PLATFORM, ResultStore, encode_loss_curve

__all__ = [
    "BACKENDS",
    "RunOptions",
    "RunReport",
    "loky_workers",
    "record_of",
    "run_chunk",
    "run_experiment",
    "stop_workers",
]
SCHEDULER_TIMEOUT_S = 10
# How long loky's idle workers wait for work before they quit. joblib's default, 300 s, races with new work: a
# worker timing out while a task is being submitted can leave the pool waiting forever (loky 3.6 in joblib 1.6;
# reproduced with idle_worker_timeout=0.2 and many small Parallel calls, one of which never returned). A day is
# longer than any pause between the parallel calls of one process, so the timeout never fires while it works; the
# workers end with the process (and with obsbench's interrupt handler).
LOKY_IDLE_WORKER_TIMEOUT_S = 24 * 3600
# how often a worker looks whether the process that started it is still there
PARENT_POLL_S = 0.5


def _worker_setup() -> None:
    """Every loky worker of the suite runs this first (loky's ``initializer``):

    * it ends with the process that started it: on Linux the kernel kills it at once (``PR_SET_PDEATHSIG``, so a
      loaded machine cannot delay it), elsewhere it exits within PARENT_POLL_S (a parent killed with SIGKILL by a
      scheduler or a notebook leaves no idle workers of 400 MB behind, whose day-long idle timeout never ends);
    * tqdm's lock is a thread lock: tqdm makes a multiprocessing lock, a named semaphore, on its first bar (the
      PINN's stage bar, even disabled), and a worker killed by Ctrl-C's shutdown never unlinks it, so the
      resource tracker warned of leaked semaphores."""
    import threading

    from tqdm import tqdm as standard_tqdm

    standard_tqdm.set_lock(threading.RLock())
    parent = os.getppid()
    _die_with_parent()
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(3)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(3)  # the parent is gone: nobody will read this worker's results

    threading.Thread(target=watch, name="obsbench-parent-watch", daemon=True).start()


def _die_with_parent() -> None:
    """Ask Linux to send this process SIGKILL when its parent ends (prctl PR_SET_PDEATHSIG); elsewhere nothing."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    PR_SET_PDEATHSIG = 1
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # no prctl in this libc: the parent-watch thread remains
        return


def loky_workers(**settings) -> contextlib.AbstractContextManager:
    """joblib's configuration for every loky pool of the suite (the runner's, the observer's, the figures'): loky's
    reused pool, whose workers do not time out while the process runs (``LOKY_IDLE_WORKER_TIMEOUT_S``) and end
    with it (``_worker_setup``), and which memory-maps no arguments (the tasks pass names and indices, the
    results plain records: no temporary folders in /dev/shm); ``settings`` go on to ``joblib.parallel_config``."""
    return joblib.parallel_config(
        backend="loky",
        idle_worker_timeout=LOKY_IDLE_WORKER_TIMEOUT_S,
        initializer=_worker_setup,
        max_nbytes=None,
        **settings,
    )


@contextlib.contextmanager
def stage_tasks(scheduler: str | None = None, **settings):
    """Where a pipeline stage's ``joblib.Parallel`` tasks run: loky's pool here (``loky_workers(**settings)``), or,
    given a Dask scheduler's address, that cluster's workers (joblib's dask backend: the same tasks, so the same
    results; the workers must see this working tree at the same path, as they must for the plug-ins, since the
    tasks read and write the stage's files there). An unreachable scheduler is refused by name before any task.
    Yields the ``n_jobs`` to give ``joblib.Parallel`` for a stage that would use ``local`` workers here: ``local``
    on loky, every worker of the cluster (-1) on Dask."""
    if not scheduler:
        with loky_workers(**settings):
            yield lambda local: local
        return
    with _dask_client(RunOptions(backend="dask", scheduler=scheduler)), joblib.parallel_config(backend="dask"):
        yield lambda local: -1


def stop_workers(*, kill: bool = False) -> None:
    """Shut the reused loky pool down, if this process started one: its workers exit and its semaphores and
    temporary folders are released now, not reported as leaked at interpreter exit (``kill``: without waiting for
    the running tasks, after Ctrl-C)."""
    if "joblib" not in sys.modules:
        return
    from joblib.externals.loky import reusable_executor

    executor = reusable_executor._executor  # None until a pool was started
    if executor is None:
        return
    try:
        executor.shutdown(wait=True, kill_workers=kill)
    except Exception:  # already broken by the interrupt: nothing left to release
        pass


@dataclass(frozen=True)
class RunReport:
    experiment: Experiment
    frame: pd.DataFrame  # the first experiment.repeats stored repeats
    computed: int
    reused: int
    seconds: float

    @property
    def failures(self) -> int:
        return int((~self.frame["status"].isin(USABLE_STATUSES)).sum())


def _identity(experiment: Experiment, index: int) -> dict:
    return {
        "problem": experiment.problem,
        "solver": experiment.solver,
        "label": experiment.label,
        "config": json.dumps(dict(experiment.settings), sort_keys=True),
        "fingerprint": experiment.fingerprint,
        "code_version": experiment.code_version,
        "root_seed": experiment.root_seed,
        "repeat": index,
        "seed": experiment.seed(index),
    }


def record_of(
    experiment: Experiment, problem, index: int, solution, seconds: float, timing: dict | None = None
) -> dict:
    """Repeat ``index``'s row of the store (and of MLflow's child run) from its solution (checked: ``checked``);
    ``timing``: the measured columns of its batch (``BatchClock.columns``)."""
    solution = checked(problem, solution)
    record = _identity(experiment, index) | {
        "status": solution.status.value,
        "message": solution.message,
        "loss": float(solution.stats.get("loss", np.nan)),
        "iterations": int(solution.stats.get("iterations", 0)),
        "wall_time_s": seconds,
    }
    record.update(score(problem, solution))
    record.update(timing or {})
    record[PLATFORM] = numeric_platform()
    record[LOSS_CURVE] = encode_loss_curve(solution.stats.get("stages", []))
    parameters = solution.parameters if solution.status.usable else None
    record[PARAMETERS] = None if parameters is None else np.asarray(parameters, dtype=np.float64).ravel().tolist()
    return record


def _failure(experiment: Experiment, problem, index: int, error: BaseException, seconds: float) -> dict:
    frames = traceback.extract_tb(error.__traceback__)
    where = f" (at {frames[-1].filename}:{frames[-1].lineno})" if frames else ""
    record = _identity(experiment, index) | {
        "status": Status.FAILED.value,
        "message": f"{type(error).__name__}: {error}{where}",
        "loss": float("nan"),
        "iterations": 0,
        "wall_time_s": seconds,
    }
    record.update(dict.fromkeys(metric_names(problem.n), float("nan")))
    record[PLATFORM] = numeric_platform()
    record[LOSS_CURVE] = None
    record[PARAMETERS] = None
    return record


def run_chunk(experiment: Experiment, indices: list[int], threads: int) -> list[dict]:
    """Worker: train the repeats ``indices`` as one batch and score them. Never raises for a repeat's failure."""
    torch.set_num_threads(max(1, threads))
    problem, solver = experiment.build()
    seeds = [experiment.seed(i) for i in indices]
    clock = BatchClock.start()
    try:
        solutions = solver.solve(problem, seeds)
    except Exception as error:
        if len(indices) > 1:  # find the repeat that raises; the others are kept
            return [record for i in indices for record in run_chunk(experiment, [i], threads)]
        return [_failure(experiment, problem, indices[0], error, clock.columns(1)["batch_wall_s"])]
    timing = clock.columns(len(indices))
    seconds = _apportioned(timing["batch_wall_s"], solutions)
    cpu = _apportioned(timing.pop("batch_cpu_s"), solutions)
    return [
        record_of(experiment, problem, i, s, t, {"cpu_time_s": c, **timing})
        for i, s, t, c in zip(indices, solutions, seconds, cpu)
    ]


@dataclass(frozen=True)
class BatchClock:
    """When a batch of repeats began (UTC, epoch seconds), and its wall and CPU clocks then."""

    started_at: float
    wall: float
    cpu: float

    @classmethod
    def start(cls) -> BatchClock:
        return cls(time.time(), time.perf_counter(), time.process_time())

    def columns(self, size: int) -> dict:
        """The batch's measured columns (``suite.store.TIMING_KEYS``): when it was trained, its wall and CPU
        seconds (this worker process's), its size, and the revision of the code that trained it."""
        return {
            "trained_at": self.started_at,
            "batch_wall_s": time.perf_counter() - self.wall,
            "batch_cpu_s": time.process_time() - self.cpu,
            "batch_size": size,
            "revision": source_revision(),
        }


def _apportioned(elapsed: float, solutions) -> list[float]:
    """A batch's wall time shared among its repeats by the optimizer iterations each took (its candidates' too):
    the repeats of a batch train together, so this is each one's own training time as far as it can be told;
    evenly where no iterations are counted (the power series solves once for every repeat)."""
    work = [float(s.stats.get("iterations", 0)) + float(s.stats.get("candidate_iterations", 0)) for s in solutions]
    total = sum(work)
    if not total > 0:
        return [elapsed / len(solutions)] * len(solutions)
    return [elapsed * share / total for share in work]


def repeat_chunks(experiment: Experiment, missing: list[int], options: RunOptions, n_jobs: int) -> list[list[int]]:
    """How the runner splits an experiment's ``missing`` repeats into chunks for ``n_jobs`` workers (each chunk
    one task and one batch of the solver); public for the cluster projection, which splits them the same way."""
    if not missing:
        return []
    _, solver = experiment.build()
    if not type(solver).stochastic:
        return [missing]  # a deterministic solver gives every repeat the same map: solve once
    if options.chunk_size:
        return [missing[i : i + options.chunk_size] for i in range(0, len(missing), options.chunk_size)]
    # at most min(16, batch size) repeats a chunk, and a multiple of n_jobs chunks of sizes differing by at most
    # one, so that no worker idles through the last chunk (400 repeats on 2 workers: 26 chunks of 15 or 16, not
    # 25 of 16, whose last one ran alone); a repeat's numbers do not depend on its chunk
    size = max(1, min(DEFAULT_CHUNK, solver.batch_size))
    count = math.ceil(len(missing) / size)
    if options.progress:  # an explicit --progress: PROGRESS_STEPS chunks a worker at least, so that the bar moves
        count = max(count, PROGRESS_STEPS * n_jobs)
    count = min(len(missing), math.ceil(count / n_jobs) * n_jobs)
    return [part.tolist() for part in np.array_split(np.asarray(missing, dtype=np.int64), count)]


def _parallel_tasks(options: RunOptions, client) -> int:
    """The parallelism the repeats are split for: --n-jobs, or by default 1 with loky and the cluster's worker
    threads with Dask (at least 1: a cluster whose workers have not joined yet still gets the tasks, queued).
    With loky it is also the worker count; on a cluster the cluster's own slots set how many chunks run at once."""
    if options.n_jobs is not None:
        return options.n_jobs
    if client is None:
        return 1
    return max(1, sum(client.nthreads().values()))


def _dask_client(options: RunOptions):
    """A client of the scheduler, or an error naming it (an unreachable address or one that is not one)."""
    from dask.distributed import Client

    try:
        return Client(options.scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s")
    except (OSError, ValueError, TimeoutError) as error:
        raise ConfigError(
            f"--scheduler {options.scheduler}: no Dask scheduler answered within {SCHEDULER_TIMEOUT_S} s "
            f"({type(error).__name__}: {error}); start one (`dask scheduler`) or use --backend loky"
        ) from None


class _OneLineForDistributed(logging.Filter):
    """distributed logs a lost scheduler's reconnect attempts as ERROR records with chained tracebacks (about 40
    lines, even when every chunk came back): keep the first one's message as one line, drop the rest."""

    def __init__(self) -> None:
        super().__init__()
        self.first: str | None = None

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.ERROR:
            return True
        if self.first is None:
            error = record.exc_info[1] if record.exc_info else None
            chain = []
            while error is not None and len(chain) < 10:
                chain.append(error)
                error = error.__cause__ or error.__context__
            # the root cause (a refused connection) says more than the CancelledError that ends the chain
            cause = next((e for e in reversed(chain) if isinstance(e, OSError)), chain[0] if chain else None)
            message = record.getMessage().strip()
            parts = (message, f"{type(cause).__name__}: {cause}" if cause else "")
            self.first = ", ".join(part for part in parts if part)
        return False


@contextlib.contextmanager
def _distributed_errors_in_one_line(options: RunOptions):
    import distributed  # noqa: F401  (it installs its log handlers on import)

    handlers = logging.getLogger("distributed").handlers
    one_line = _OneLineForDistributed()
    for handler in handlers:
        handler.addFilter(one_line)
    try:
        yield
    except BaseException:
        raise  # the error that ends the run says it; the warning below would repeat it
    else:
        if one_line.first is not None:
            tqdm.write(
                f"obsbench: warning: the connection to the Dask scheduler {options.scheduler} failed during the run "
                f"({one_line.first.strip()}); every chunk that came back is stored",
                file=sys.stderr,
            )
    finally:
        for handler in handlers:
            handler.removeFilter(one_line)


@contextlib.contextmanager
def _backend(options: RunOptions):
    if options.backend == "dask":
        with _distributed_errors_in_one_line(options), _dask_client(options) as client:
            yield client
    else:
        with loky_workers(inner_max_num_threads=1):
            yield None


def run_experiment(
    experiment: Experiment,
    store: ResultStore,
    options: RunOptions | None = None,
    *,
    on_start: Callable[[], None] | None = None,
    on_chunk: Callable[[pd.DataFrame], None] | None = None,
) -> RunReport:
    """Compute the repeats ``store`` lacks (0 .. repeats-1), writing each finished chunk; return them all.

    ``on_start`` runs once the store is known to take the results and the backend to answer, before any
    training (the tracker opens its parent run there, so a refused run leaves no run behind)."""
    options = options or RunOptions()
    started = time.perf_counter()
    missing = store.missing(experiment)
    reused = experiment.repeats - len(missing)
    if not missing and on_start is not None:
        on_start()
    if missing:
        store.probe(experiment)  # a store that cannot be written is refused before any training
        # one torch thread per worker, whatever n_jobs is: with 2 threads the LM solves reduce in another order
        # and a repeat's parameters differ from the 1-thread ones by ~1e-7 after a few hundred iterations, so
        # the parallelism is across workers only (use n_jobs = cores) and every repeat is bitwise reproducible
        threads = 1
        bar = tqdm(
            total=len(missing),
            desc=experiment.label,
            unit="repeat",
            disable=(not options.progress) if options.progress is not None else None,
        )
        task = joblib.delayed(run_chunk)
        with bar, _backend(options) as client:  # an unreachable Dask scheduler is refused here
            n_jobs = _parallel_tasks(options, client)
            chunks = repeat_chunks(experiment, missing, options, n_jobs)
            if on_start is not None:
                on_start()
            if n_jobs == 1 and options.backend == "loky":
                previous = torch.get_num_threads()
                try:
                    results = (run_chunk(experiment, chunk, threads) for chunk in chunks)
                    for records in results:
                        _merge(store, experiment, records, bar, on_chunk)
                finally:
                    torch.set_num_threads(previous)
            else:
                if client is not None:
                    # the cluster's own slots set the concurrency. Not joblib's dask backend: it runs a batch in
                    # this process whenever the cluster has one worker thread (its effective n_jobs is then 1)
                    from distributed import as_completed

                    futures = client.map(
                        run_chunk, [experiment] * len(chunks), chunks, [threads] * len(chunks), pure=False
                    )
                    outputs = (future.result() for future in as_completed(futures))
                else:
                    # never more workers than tasks: --n-jobs 1000 would start 1000 processes for 2 chunks
                    workers = min(n_jobs, len(chunks))
                    parallel = joblib.Parallel(n_jobs=workers, return_as="generator_unordered")
                    outputs = parallel(task(experiment, chunk, threads) for chunk in chunks)
                try:
                    for records in outputs:
                        _merge(store, experiment, records, bar, on_chunk)
                except (OSError, TimeoutError, concurrent.futures.CancelledError) as error:
                    # run_chunk never raises and a failed write is a StoreError: the cluster went away (a lost
                    # scheduler cancels every pending future: distributed's FutureCancelledError)
                    if options.backend != "dask":
                        raise
                    first_line = str(error).strip().splitlines()[0] if str(error).strip() else ""
                    raise ConfigError(
                        f"the Dask scheduler {options.scheduler} was lost mid-run ({type(error).__name__}: "
                        f"{first_line}); every finished chunk is in {store.path(experiment)}: run again to resume"
                    ) from None
    store.compact(experiment)  # the chunks appended during the run, folded into its file once
    frame = store.load(experiment)
    frame = frame[frame["repeat"] < experiment.repeats].reset_index(drop=True)
    return RunReport(experiment, frame, len(missing), reused, time.perf_counter() - started)


def _merge(store: ResultStore, experiment: Experiment, records: list[dict], bar, on_chunk) -> None:
    rows = pd.DataFrame(records)
    store.merge(experiment, rows)
    bar.update(len(records))
    if on_chunk is not None:
        on_chunk(rows)
