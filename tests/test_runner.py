"""The runner, the results store and MLflow tracking."""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest
import torch

from problems import get_problem
from solvers.base import Solution, Status
from suite.cli import main
from suite.core.errors import ConfigError, UnknownNameError
from suite.core.seeds import repeat_seed
from suite.experiment import Experiment
from suite.provenance import code_digest, numeric_platform, source_revision
from suite.run_options import DEFAULT_CHUNK
from suite.runner import LOKY_IDLE_WORKER_TIMEOUT_S, RunOptions, loky_workers, repeat_chunks, run_chunk, run_experiment
from suite.store import (
    LOSS_CURVE,
    MEASURED_KEYS,
    PARAMETERS,
    PLATFORM,
    TIMING_KEYS,
    ResultStore,
    decode_loss_curve,
    record_keys,
)
from suite.tracking import Tracker, TrackingUnavailable, rounded

FAST = {"max_iterations": "5"}  # a few LM iterations per greedy stage: enough to exercise everything, ~0.1 s per seed


def fast_experiment(repeats: int = 3, **settings) -> Experiment:
    return Experiment.create("bp1", "pinn-greedy", repeats, settings={**FAST, **settings})


def comparable(frame: pd.DataFrame) -> pd.DataFrame:
    return frame.drop(columns=list(MEASURED_KEYS), errors="ignore")  # when and how long: measured, not computed


def assert_same_results(a: pd.DataFrame, b: pd.DataFrame) -> None:
    a, b = comparable(a), comparable(b)
    assert a.drop(columns=[PARAMETERS]).equals(b.drop(columns=[PARAMETERS]))
    assert all(np.array_equal(x, y) for x, y in zip(a[PARAMETERS], b[PARAMETERS]))


def test_a_worker_record_has_exactly_the_pinned_keys():
    before = time.time()
    (record,) = run_chunk(fast_experiment(1), [0], threads=1)
    measured = (*TIMING_KEYS, PARAMETERS, LOSS_CURVE, PLATFORM)
    assert tuple(k for k in record if k not in measured) == record_keys(2)
    assert list(record)[-8:] == [*TIMING_KEYS, PLATFORM, LOSS_CURVE, PARAMETERS]  # the batch's clocks, where, ...
    # one repeat alone: its batch is itself, so its shares are the batch's whole times; trained after `before`
    assert record["batch_size"] == 1 and record["wall_time_s"] == record["batch_wall_s"] > 0
    assert record["cpu_time_s"] > 0 and before <= record["trained_at"] <= time.time()
    assert record["revision"] == source_revision() and record["revision"] != ""
    assert record[PLATFORM] == numeric_platform() and record[PLATFORM].split()[-1] == f"torch-{torch.__version__}"
    assert decode_loss_curve(record[LOSS_CURVE])[0][:2] == (1, 0)  # stage 1 at 0 iterations first
    assert record_keys(2) == (
        "problem", "solver", "label", "config", "fingerprint", "code_version", "root_seed", "repeat", "seed",
        "status", "message", "loss", "iterations", "wall_time_s",
        "T1_L1", "T1_L2", "T1_Linf", "T2_L1", "T2_L2", "T2_Linf",
    )  # fmt: skip
    assert len(record[PARAMETERS]) == 57


def test_labels_name_what_differs_from_the_defaults():
    assert Experiment.create("bp1", "pinn-greedy").label == "bp1/pinn-greedy"
    widened = Experiment.create("bp1", "pinn-greedy", settings={"widths": "10,10"})
    assert widened.label == "bp1/pinn-greedy(widths=10,10)"
    assert widened.slug == "pinn-greedy__widths=10,10"
    assert Experiment.create("bp1", "pinn-greedy", settings={"widths": "5,5"}).label == "bp1/pinn-greedy"
    assert Experiment.create("bp2", "power-series", root_seed=3).label == "bp2/power-series(root_seed=3)"


def test_seeds_depend_on_names_and_index_only():
    experiment = fast_experiment(5)
    assert [experiment.seed(i) for i in range(5)] == [repeat_seed(0, "bp1", "pinn-greedy", i) for i in range(5)]
    assert experiment.seed(3) == fast_experiment(400, widths="10,10").seed(3)  # other settings: paired seeds
    assert experiment.seed(3) != Experiment.create("bp2", "pinn-greedy", 5).seed(3)


def test_bad_experiments_are_refused_before_any_work():
    with pytest.raises(UnknownNameError, match="pinn-greedy"):
        Experiment.create("bp1", "pinn-greed")
    with pytest.raises(ConfigError, match="repeats"):
        Experiment.create("bp1", "pinn-greedy", 0)
    with pytest.raises(ConfigError, match="unknown option"):
        Experiment.create("bp1", "pinn-greedy", settings={"max_iteration": "3"})
    with pytest.raises(ConfigError, match="n_jobs"):
        RunOptions(n_jobs=0)
    with pytest.raises(ConfigError, match="--scheduler"):
        RunOptions(backend="dask")


def test_resuming_computes_only_the_missing_repeats_and_keeps_the_stored_ones(tmp_path):
    store = ResultStore(tmp_path)
    first = run_experiment(fast_experiment(3), store)
    assert (first.computed, first.reused) == (3, 0)
    more = run_experiment(fast_experiment(5), store)
    assert (more.computed, more.reused) == (2, 3)
    assert_same_results(more.frame.iloc[:3].reset_index(drop=True), first.frame)
    fresh = run_experiment(fast_experiment(5), ResultStore(tmp_path / "fresh"))
    assert_same_results(more.frame, fresh.frame)  # resumed == uninterrupted
    again = run_experiment(fast_experiment(5), store)
    assert again.computed == 0 and len(again.frame) == 5


def test_results_are_bitwise_identical_for_one_and_two_loky_workers(tmp_path):
    one = run_experiment(fast_experiment(4), ResultStore(tmp_path / "one"), RunOptions(n_jobs=1))
    two = run_experiment(fast_experiment(4), ResultStore(tmp_path / "two"), RunOptions(n_jobs=2, chunk_size=1))
    assert_same_results(one.frame, two.frame)


def test_loky_pools_keep_their_workers_through_any_pause_of_a_process():
    # joblib's default idle timeout (300 s) races with new work and can hang the pool (suite/runner.py); the suite's
    # pools wait a day, longer than any pause between one process's parallel calls (a pytest session's included)
    import joblib

    with loky_workers(inner_max_num_threads=1):
        backend, _ = joblib.parallel.get_active_backend()
        assert joblib.Parallel(n_jobs=2)(joblib.delayed(abs)(-i) for i in range(4)) == [0, 1, 2, 3]
    assert backend.backend_kwargs["idle_worker_timeout"] == LOKY_IDLE_WORKER_TIMEOUT_S >= 3600


def test_every_parallel_pool_of_the_suite_is_configured_by_loky_workers():
    """No joblib.Parallel or parallel_config in suite/ picks its backend itself: one definition of the pools'
    settings (runner.loky_workers, and runner.stage_tasks, which picks it or a named Dask cluster), so none of them
    falls back to the racing idle timeout."""
    root = Path(__file__).resolve().parents[1] / "suite"
    offenders = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text())
        exempt = {
            id(child)
            for node in ast.walk(tree)
            if isinstance(node, ast.FunctionDef)
            and (path.name, node.name) in {("runner.py", "loky_workers"), ("runner.py", "stage_tasks")}
            for child in ast.walk(node)
        }
        for node in ast.walk(tree):
            if not isinstance(node, ast.Call) or id(node) in exempt:
                continue
            name = getattr(node.func, "attr", getattr(node.func, "id", ""))
            if name in ("Parallel", "parallel_config", "parallel_backend") and any(
                keyword.arg == "backend" for keyword in node.keywords
            ):
                offenders.append(f"{path.relative_to(root.parent)}:{node.lineno}")
    assert not offenders, f"pools that choose their own backend (use suite.runner.loky_workers): {offenders}"


@pytest.mark.parametrize(
    ("missing", "n_jobs", "expected"), [(400, 2, 26), (100, 2, 8), (3, 2, 2), (17, 1, 2), (37, 4, 4), (1, 2, 1)]
)
def test_default_chunks_are_balanced_over_the_workers(missing, n_jobs, expected):
    repeats = list(range(5, 5 + missing))  # a resumed run's missing repeats need not start at 0
    chunks = repeat_chunks(fast_experiment(1), repeats, RunOptions(n_jobs=n_jobs), n_jobs)
    sizes = [len(chunk) for chunk in chunks]
    assert [i for chunk in chunks for i in chunk] == repeats
    assert max(sizes) <= DEFAULT_CHUNK and max(sizes) - min(sizes) <= 1
    assert len(chunks) % n_jobs == 0 or len(chunks) == missing  # no worker idles through a lone last chunk
    assert len(chunks) == expected


@pytest.mark.parametrize(("missing", "n_jobs", "expected"), [(16, 1, 4), (16, 2, 8), (400, 2, 26), (3, 2, 3)])
def test_an_explicit_progress_bar_gets_chunks_small_enough_to_move(missing, n_jobs, expected):
    """16 repeats on one worker were one chunk, a bar from 0/16 to 16/16: with --progress at least 4 a worker."""
    repeats = list(range(missing))
    chunks = repeat_chunks(fast_experiment(1), repeats, RunOptions(n_jobs=n_jobs, progress=True), n_jobs)
    assert [i for chunk in chunks for i in chunk] == repeats and len(chunks) == expected
    assert len(repeat_chunks(fast_experiment(1), repeats, RunOptions(n_jobs=n_jobs, progress=None), n_jobs)) <= expected


def test_no_missing_repeats_make_no_chunks():
    assert repeat_chunks(fast_experiment(1), [], RunOptions(n_jobs=2), 2) == []


def test_an_explicit_chunk_size_is_kept():
    chunks = repeat_chunks(fast_experiment(1), list(range(10)), RunOptions(n_jobs=2, chunk_size=4), 2)
    assert [len(chunk) for chunk in chunks] == [4, 4, 2]


def test_a_repeat_that_raises_is_recorded_and_the_others_go_on(tmp_path, monkeypatch):
    experiment = fast_experiment(4)
    doomed = experiment.seed(2)

    @dataclasses.dataclass(frozen=True)
    class Fragile:
        inner: object
        stochastic = True
        batch_size = 64

        def solve(self, problem, seeds):
            if doomed in seeds:
                raise FloatingPointError(f"injected failure for seed {doomed}")
            return self.inner.solve(problem, seeds)

    original = Experiment.build
    monkeypatch.setattr(Experiment, "build", lambda self: (original(self)[0], Fragile(original(self)[1])))
    monkeypatch.setattr("suite.runner.repeat_chunks", lambda experiment, missing, options, n_jobs: [missing])
    report = run_experiment(experiment, ResultStore(tmp_path))
    statuses = report.frame.set_index("repeat")["status"]
    assert statuses[2] == "failed" and report.failures == 1
    assert "injected failure" in report.frame.set_index("repeat").loc[2, "message"]
    assert set(statuses.drop(2)) <= {"ok", "budget"}


def test_non_finite_training_is_a_failed_repeat_with_its_seed(tmp_path, monkeypatch):
    experiment = fast_experiment(2)
    original = Experiment.build

    @dataclasses.dataclass(frozen=True)
    class Exploding:
        stochastic = True
        batch_size = 64

        def solve(self, problem, seeds):
            return [
                Solution(seed, Status.NON_FINITE, None, "training produced non-finite parameters") for seed in seeds
            ]

    monkeypatch.setattr(Experiment, "build", lambda self: (original(self)[0], Exploding()))
    report = run_experiment(experiment, ResultStore(tmp_path))
    assert report.failures == 2
    assert report.frame["seed"].tolist() == [experiment.seed(0), experiment.seed(1)]
    assert report.frame["T1_Linf"].isna().all()


def test_the_power_series_is_solved_once_for_all_repeats(tmp_path):
    report = run_experiment(Experiment.create("bp1", "power-series", 3), ResultStore(tmp_path))
    assert report.frame["T1_Linf"].nunique() == 1 and len(report.frame) == 3


def _sqlite_uri(folder: Path) -> str:
    return f"sqlite:///{folder / 'mlflow.db'}"


def parents_and_repeats(uri: str, problem: str = "bp1"):
    """The parent runs of obsbench/<problem> and the repeats' runs of obsbench/<problem> · repeats."""
    mlflow.set_tracking_uri(uri)
    parents = mlflow.search_runs(experiment_names=[f"obsbench/{problem}"])
    repeats = mlflow.search_runs(experiment_names=[f"obsbench/{problem} · repeats"])
    return parents, repeats


def repeats_of(client, parent: str):
    """The runs of ``parent``'s repeats, as MlflowClient Run objects."""
    problem = client.get_run(parent).data.params["problem"]
    experiment = client.get_experiment_by_name(f"obsbench/{problem.removesuffix('-bb')} · repeats")
    return client.search_runs([experiment.experiment_id], f"tags.`obsbench.parent` = '{parent}'", max_results=1000)


def test_tracking_logs_a_parent_and_one_child_per_repeat_and_resumes_without_duplicates(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # artifacts of the embedded store land in ./mlruns
    uri = _sqlite_uri(tmp_path)
    tracker = Tracker.connect(uri)
    store = ResultStore(tmp_path / "results")
    for repeats in (2, 3):
        experiment = fast_experiment(repeats)
        parent = tracker.begin(experiment)
        report = run_experiment(experiment, store)
        tracker.log(experiment, report.frame, parent)
    parents, children = parents_and_repeats(uri)
    assert len(parents) == 1 and len(children) == 3 and set(children["tags.obsbench.parent"]) == {parent}
    frame = store.load(fast_experiment(3))
    # the parent's median sorts in the repeats' own column; values to 4 significant digits (the store keeps all)
    assert parents["metrics.T1_Linf"].iloc[0] == pytest.approx(frame["T1_Linf"].median(), rel=5e-4)
    assert {"metrics.T1_Linf_p5", "metrics.T1_Linf_p95", "metrics.n_repeats"} <= set(parents.columns)
    by_repeat = children.set_index(children["tags.obsbench.repeat"].astype(int)).sort_index()
    np.testing.assert_allclose(by_repeat["metrics.T2_L2"].to_numpy(), frame["T2_L2"].to_numpy(), rtol=5e-4)
    assert set(parents["tags.obsbench.profile"]) == set(children["tags.obsbench.profile"]) == {"own"}
    artifacts = [a.path for a in mlflow.MlflowClient(uri).list_artifacts(parents["run_id"].iloc[0])]
    assert any(p.endswith(".records.csv") for p in artifacts) and any(p.endswith(".networks.npz") for p in artifacts)
    assert {"loss_curves.png", "percentiles.json"} <= set(artifacts)
    kinds = {e.name: e.tags.get("mlflow.experimentKind") for e in mlflow.MlflowClient(uri).search_experiments()}
    assert kinds["obsbench/bp1"] == kinds["obsbench/bp1 · repeats"] == "custom_model_development"


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def mlflow_server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mlflow-server")
    port = _free_port()
    command = [
        sys.executable, "-m", "mlflow", "server", "--host", "127.0.0.1", "--port", str(port),
        "--backend-store-uri", _sqlite_uri(folder), "--artifacts-destination", str(folder / "artifacts"),
        "--workers", "1",
    ]  # fmt: skip
    log = open(folder / "server.log", "w")
    process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, cwd=folder)
    uri = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 180  # a cold start takes close to a minute on a 2-core machine
    while True:
        try:
            with urllib.request.urlopen(uri + "/health", timeout=2) as response:
                if response.status == 200:
                    break
        except OSError:
            pass
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            raise RuntimeError(f"mlflow server did not start: {(folder / 'server.log').read_text()[-2000:]}")
        time.sleep(1)
    yield uri
    process.terminate()
    process.wait(timeout=30)
    log.close()


def test_logging_to_a_real_tracking_server_reads_back_the_stored_numbers(tmp_path, mlflow_server):
    tracker = Tracker.connect(mlflow_server)
    experiment = fast_experiment(2)
    store = ResultStore(tmp_path)
    parent = tracker.begin(experiment)
    report = run_experiment(experiment, store)
    tracker.log(experiment, report.frame, parent)
    runs, repeats = parents_and_repeats(mlflow_server)
    children = repeats[repeats["tags.obsbench.parent"] == parent]
    assert len(children) == 2  # through the server's REST calls (no database to write to from here)
    by_repeat = children.set_index(children["tags.obsbench.repeat"].astype(int)).sort_index()
    stored = store.load(experiment)
    np.testing.assert_allclose(by_repeat["metrics.T1_Linf"].to_numpy(), stored["T1_Linf"].to_numpy(), rtol=5e-4)
    assert runs.set_index("run_id").loc[parent, "params.solver.max_iterations"] == "5"
    history = mlflow.MlflowClient(mlflow_server).get_metric_history(children["run_id"].iloc[0], "loss/log10")
    assert len(history) > 1


def test_an_unreachable_server_is_reported_fast():
    started = time.monotonic()
    with pytest.raises(TrackingUnavailable, match="unreachable"):
        Tracker.connect(f"http://127.0.0.1:{_free_port()}")
    assert time.monotonic() - started < 30


def test_cli_run_with_tracking_down_stores_results_and_sync_logs_them_later(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    dead = f"http://127.0.0.1:{_free_port()}"
    arguments = ["run", "--problem", "bp1", "--solver", "pinn-greedy", "--repeats", "2", "--set", "max_iterations=5"]
    assert main([*arguments, "--tracking-uri", dead]) == 0
    captured = capsys.readouterr()
    assert captured.err.count("unreachable") == 1 and "obsbench sync" in captured.err
    assert "2 computed" in captured.out
    assert main(["runs"]) == 0
    assert "bp1/pinn-greedy(max_iterations=5)" in capsys.readouterr().out
    uri = _sqlite_uri(tmp_path)
    assert main(["sync", "--tracking-uri", uri]) == 0
    assert "2 newly logged" in capsys.readouterr().out
    assert main(["sync", "--tracking-uri", uri]) == 0
    assert "0 newly logged" in capsys.readouterr().out
    parents, children = parents_and_repeats(uri)
    assert len(parents) == 1 and len(children) == 2


@pytest.mark.parametrize("store", ["garbage-db", "garbage", "foo://bar"])
def test_a_tracking_store_mlflow_cannot_open_costs_no_result(tmp_path, monkeypatch, capsys, store):
    # a mlflow.db that is not a database, or a URI MLflow cannot use, once ended the run with a SQLAlchemy
    # traceback before any repeat; now the run completes, stores everything and warns once
    monkeypatch.chdir(tmp_path)
    if store == "garbage-db":
        (tmp_path / "mlflow.db").write_bytes(b"this is not an SQLite database" * 100)
        uri = "sqlite:///mlflow.db"
    else:
        uri = store
    arguments = ["run", "--problem", "bp1", "--solver", "pinn-greedy", "--repeats", "2", "--set", "max_iterations=3"]
    assert main([*arguments, "--tracking-uri", uri]) == 0
    captured = capsys.readouterr()
    assert "2 computed" in captured.out
    assert captured.err.count("obsbench sync") == 1 and "Traceback" not in captured.err
    assert main(["runs"]) == 0 and "bp1/pinn-greedy(max_iterations=3)" in capsys.readouterr().out


def test_cli_run_refuses_bad_input_with_a_named_parameter(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--problem", "bp1", "--solver", "nope", "--no-tracking"]) == 2
    assert "nope" in capsys.readouterr().err
    assert main(["run", "--problem", "bp1", "--solver", "pinn-greedy", "--backend", "dask", "--no-tracking"]) == 2
    assert "--scheduler" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "--problem", "bp1", "--solver", "pinn-greedy", "--repeats", "0"])
    assert "positive integer" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "results")


def test_the_dask_backend_gives_the_same_results_as_loky(tmp_path):
    from dask.distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None, processes=True
    ) as cluster:
        options = RunOptions(n_jobs=2, backend="dask", scheduler=cluster.scheduler_address, chunk_size=1)
        on_dask = run_experiment(fast_experiment(3), ResultStore(tmp_path / "dask"), options)
    on_loky = run_experiment(fast_experiment(3), ResultStore(tmp_path / "loky"))
    assert_same_results(on_dask.frame, on_loky.frame)


def test_the_dask_backend_computes_on_the_cluster_even_with_one_worker_thread(tmp_path):
    # `--backend dask` without --n-jobs (and any one-thread cluster) once ran every repeat in the client's own
    # process: joblib's dask backend runs a batch locally whenever its effective n_jobs is 1
    from dask.distributed import Client, LocalCluster

    with LocalCluster(
        n_workers=1, threads_per_worker=1, host="127.0.0.1", dashboard_address=None, processes=True
    ) as cluster:
        options = RunOptions(backend="dask", scheduler=cluster.scheduler_address, chunk_size=1)
        on_dask = run_experiment(fast_experiment(2), ResultStore(tmp_path / "dask"), options)
        with Client(cluster.scheduler_address) as client:
            executed = client.run(lambda dask_worker: dask_worker.state.executed_count)
    assert list(executed.values()) == [2]  # both chunks ran on the worker
    assert_same_results(on_dask.frame, run_experiment(fast_experiment(2), ResultStore(tmp_path / "loky")).frame)


def test_the_experiment_stages_depend_on_exactly_the_code_the_digest_covers():
    # the code digest (suite.provenance.NUMERICAL_CODE) decides when stored repeats are stale; dvc.yaml's
    # experiment stages must rerun on the same files, plus the code that runs and stores them
    import yaml

    from suite.provenance import NUMERICAL_CODE, ROOT

    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    runner_code = {"suite/provenance.py", "suite/experiment.py", "suite/runner.py", "suite/store.py"}
    assert set(stages["experiments"]["deps"]) == set(NUMERICAL_CODE) | runner_code
    # a study's stage also depends on its plug-ins (${item}: params.yaml's studies.<name>)
    assert set(stages["study-experiments"]["do"]["deps"]) == set(NUMERICAL_CODE) | runner_code | {"${item}"}
    assert all((ROOT / entry).exists() for entry in NUMERICAL_CODE)


def _project_copy(folder: Path) -> Path:
    import shutil

    from suite.provenance import NUMERICAL_CODE, ROOT

    for entry in NUMERICAL_CODE:
        source = ROOT / entry
        if source.is_dir():
            shutil.copytree(source, folder / entry, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            (folder / entry).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(source, folder / entry)
    return folder


def _append(file: Path, text: str = "\n# an edit\n") -> None:
    from suite.provenance import clear_cache

    with file.open("a") as handle:
        handle.write(text)
    clear_cache()


def test_an_experiments_digest_covers_its_problem_its_solver_and_their_imports_only(tmp_path):
    # adding a problem or solver file, or editing one an experiment does not use, once made every stored result
    # stale (the digest hashed all of solvers/ and suite/core); now an experiment's digest follows its imports
    from suite.provenance import code_digest, code_files

    tree = _project_copy(tmp_path)
    pairs = [("bp1", "pinn-greedy"), ("bp1-bb", "pinn-blackbox"), ("bp2", "pinn-greedy"), ("bp1", "power-series")]
    before = {pair: code_digest(*pair, root=tree) for pair in pairs}
    assert len(set(before.values())) == len(pairs)
    files = {file.relative_to(tree).as_posix() for file in code_files([tree / "solvers" / "pinn_greedy.py"], tree)}
    assert {"solvers/pinn.py", "solvers/levenberg_marquardt.py", "solvers/pinn_kernel.py", "problems/base.py",
            "solvers/__init__.py", "suite/core/grids.py"} <= files  # fmt: skip
    assert "solvers/pinn_adam.py" not in files and "solvers/power_series.py" not in files
    (tree / "problems" / "zz_new.py").write_text("PROBLEMS = ()\n")
    (tree / "solvers" / "zz_new.py").write_text("SOLVERS = ()\n")
    _append(tree / "solvers" / "pinn_adam.py")  # a solver none of them uses
    _append(tree / "problems" / "tri3.py")  # a problem none of them uses
    assert {pair: code_digest(*pair, root=tree) for pair in pairs} == before
    _append(tree / "problems" / "bp2.py")
    assert code_digest("bp2", "pinn-greedy", root=tree) != before[("bp2", "pinn-greedy")]
    assert code_digest("bp1", "pinn-greedy", root=tree) == before[("bp1", "pinn-greedy")]
    _append(tree / "solvers" / "levenberg_marquardt.py")  # the LM every PINN imports; the power series does not
    assert code_digest("bp1", "pinn-greedy", root=tree) != before[("bp1", "pinn-greedy")]
    assert code_digest("bp1-bb", "pinn-blackbox", root=tree) != before[("bp1-bb", "pinn-blackbox")]
    assert code_digest("bp1", "power-series", root=tree) == before[("bp1", "power-series")]
    _append(tree / "suite" / "core" / "metrics.py")  # the shared core counts for every experiment
    assert code_digest("bp1", "power-series", root=tree) != before[("bp1", "power-series")]


def test_a_repeat_that_used_its_budget_is_labelled_budget_and_old_stores_read_the_same(tmp_path):
    # every repeat of a fixed-budget protocol ends on its budget: that is "budget" (usable, scored), not
    # "not_converged" as earlier versions stored it; a store written then reads back as today's label
    import pyarrow as pa
    import pyarrow.parquet as pq

    experiment = Experiment.create("bp1", "pinn-single", 2, settings={"max_iterations": "2"})
    store = ResultStore(tmp_path)
    report = run_experiment(experiment, store)
    assert report.frame["status"].tolist() == ["budget", "budget"] and report.failures == 0
    assert Status("budget").usable and np.isfinite(report.frame["T1_Linf"]).all()
    path = store.path(experiment)
    table = pq.read_table(path)
    old = table.set_column(table.schema.get_field_index("status"), "status", pa.array(["not_converged"] * 2))
    pq.write_table(old, path)
    assert store.load(experiment)["status"].tolist() == ["budget", "budget"]


def _begun_and_run(tmp_path, monkeypatch, repeats: int):
    """A fresh local tracking store, the experiment's parent run opened, its repeats run (not yet logged)."""
    monkeypatch.chdir(tmp_path)  # artifacts of the embedded store land in ./mlruns
    uri = _sqlite_uri(tmp_path)
    tracker = Tracker.connect(uri)
    experiment = fast_experiment(repeats)
    parent = tracker.begin(experiment)
    return uri, tracker, experiment, parent, run_experiment(experiment, ResultStore(tmp_path / "results"))


def test_a_locked_tracking_database_is_one_warning_line_not_mlflows_traceback(tmp_path, monkeypatch, capsys):
    # measured before: a database locked while the repeats were logged printed MLflow's own 71-line log of
    # the failed statement (its traceback, the SQL, the parameters) beside obsbench's warning
    import logging
    import sqlite3

    uri, tracker, experiment, parent, report = _begun_and_run(tmp_path, monkeypatch, 1)
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logging.getLogger().addHandler(handler)
    lock = sqlite3.connect(tmp_path / "mlflow.db", isolation_level=None)
    lock.execute("BEGIN EXCLUSIVE")
    try:
        with pytest.raises(TrackingUnavailable) as caught:
            tracker.log(experiment, report.frame, parent)
    finally:
        lock.execute("ROLLBACK")
        logging.getLogger().removeHandler(handler)
    assert "database is locked" in str(caught.value) and "\n" not in str(caught.value)
    assert not [r for r in records if r.name.startswith("mlflow") and r.levelno >= logging.ERROR]
    assert "Traceback" not in capsys.readouterr().err


def test_mlflow_child_runs_last_as_long_as_their_training_and_say_which_repeat(tmp_path, monkeypatch):
    # a child's Duration read 76-139 ms while its training took 1.8 s, and names were truncated labels
    uri, tracker, experiment, parent, report = _begun_and_run(tmp_path, monkeypatch, 2)
    tracker.log(experiment, report.frame, parent)
    client = mlflow.MlflowClient(uri)
    parent_run = client.get_run(parent)
    note = parent_run.data.tags["mlflow.note.content"]
    assert note.startswith("**pinn-greedy** on **bp1** (profile own): 2 seeded repeats") and "max_iterations=" in note
    assert f"tags.obsbench.parent = '{parent}'" in note  # where its repeats are
    assert parent_run.info.run_name == "pinn-greedy · own · max_iterations=5"  # what differs, first
    runs = sorted(repeats_of(client, parent), key=lambda run: int(run.data.tags["obsbench.repeat"]))
    assert [int(run.data.tags["obsbench.repeat"]) for run in runs] == [0, 1]
    # the parent spans its repeats' batches (the store's clocks), not the logging
    assert parent_run.info.start_time <= min(run.info.start_time for run in runs)
    assert parent_run.info.end_time == max(run.info.end_time for run in runs)
    assert parent_run.data.tags["obsbench.revision"] == source_revision()  # the code that trained, not the logger
    # the experiment's shared view (MLflow's ?viewStateShareKey=headline) shows the parent's medians as columns
    import json

    view = json.loads(client.get_experiment(parent_run.info.experiment_id).tags["mlflow.sharedViewState.headline"])
    shown = [column.split("`")[1] for column in view["selectedColumns"] if column.startswith("metrics.")]
    assert shown and set(shown) <= set(parent_run.data.metrics) and "T2_Linf_p95" in shown
    for run in runs:
        row = report.frame.set_index("repeat").loc[int(run.data.tags["obsbench.repeat"])]
        assert run.info.run_name == f"#{int(run.data.tags['obsbench.repeat']):03d} own pinn-greedy"
        # a run spans the batch it trained in, when it trained (milliseconds, as MLflow stores them)
        assert abs(run.info.start_time / 1000 - row["trained_at"]) < 0.001
        assert abs((run.info.end_time - run.info.start_time) / 1000 - row["batch_wall_s"]) < 0.002
        # its own shares of the batch's CPU and wall time, to the UI's significant digits
        assert run.data.metrics["cpu_time_s"] == rounded(row["cpu_time_s"]) > 0
        assert run.data.metrics["wall_time_s"] == rounded(row["wall_time_s"]) > 0
        assert run.data.tags["obsbench.revision"] == row["revision"]
        # one loss series over the whole schedule (step: LM iterations so far), a marker where each stage starts
        stored = decode_loss_curve(row[LOSS_CURVE])
        stages = sorted({stage for stage, _, _ in stored})
        assert len(stages) == len(fast_experiment(1).build()[1].stages_for(get_problem("bp1"))) > 1
        drawn = sorted((m.step, m.value) for m in client.get_metric_history(run.info.run_id, "loss/log10"))
        starts = sorted((m.step, m.value) for m in client.get_metric_history(run.info.run_id, "loss/stage_start"))
        assert [stage for _, stage in starts] == stages and starts[0][0] == 0
        offsets = dict((int(stage), step) for step, stage in starts)
        expected = sorted((offsets[s] + done, float(f"{np.log10(loss):.4g}")) for s, done, loss in stored)
        assert drawn == expected


def test_a_short_tracked_runs_parent_starts_with_the_work_not_when_the_logger_got_mlflow_imported(
    tmp_path, monkeypatch
):
    # measured before: `obsbench run` of 2 repeats trained in 1.6 s while the logger process spent ~5 s importing
    # MLflow and opening the store; the parent was created after its children had ended and read "0ms"
    from suite.tracked import run_tracked

    monkeypatch.chdir(tmp_path)
    uri = _sqlite_uri(tmp_path)
    before_ms = int(time.time() * 1000)
    run = run_tracked(fast_experiment(2), ResultStore(tmp_path / "results"), track=True, uri=uri)
    assert run.children_logged == 2
    client = mlflow.MlflowClient(uri)
    (parent,) = client.search_runs([client.get_experiment_by_name("obsbench/bp1").experiment_id])
    children = repeats_of(client, parent.info.run_id)
    assert before_ms <= parent.info.start_time <= min(child.info.start_time for child in children)
    assert parent.info.end_time == max(child.info.end_time for child in children) > parent.info.start_time


def test_child_runs_are_logged_as_their_chunks_are_stored_not_all_after_the_run(tmp_path, monkeypatch):
    # logging 400 children after training kept one core idle for 15 s per experiment; each chunk's children
    # are logged (by the logger process) when it is stored, before the run's finish asks for the parent's log
    from suite.runner import run_experiment
    from suite.tracked import TrackingSession

    monkeypatch.chdir(tmp_path)
    uri = _sqlite_uri(tmp_path)
    experiment = fast_experiment(3)
    session = TrackingSession(experiment, uri, print, "later")
    report = run_experiment(experiment, ResultStore(tmp_path / "results"), RunOptions(chunk_size=1),
                            on_start=session.begin, on_chunk=session.chunk)  # fmt: skip
    database = tmp_path / uri.removeprefix("sqlite:///")

    def children_in_database() -> int:  # read-only, by SQL: MLflow here would race the logger creating the store
        import sqlite3

        if not database.exists():
            return 0
        with contextlib.closing(sqlite3.connect(f"file:{database}?mode=ro", uri=True)) as connection:
            try:
                return connection.execute(
                    "select count(*) from runs join experiments using (experiment_id) where experiments.name = ?",
                    ("obsbench/bp1 · repeats",),
                ).fetchone()[0]
            except sqlite3.OperationalError:  # its tables not made yet
                return 0

    deadline = time.monotonic() + 180  # the logger imports MLflow and opens the store on its own meanwhile
    while time.monotonic() < deadline and children_in_database() < 3:
        time.sleep(0.5)
    assert children_in_database() == 3  # every child logged with finish not yet called
    run = session.finish(report.frame, report)
    assert run.children_logged == 3
    parents, children = parents_and_repeats(uri)
    assert len(parents) == 1 and len(children) == 3  # none twice


def test_a_loss_curve_longer_than_one_mlflow_request_is_logged_whole(tmp_path, monkeypatch):
    # MLflow takes at most 1000 metrics, params and tags per log_batch: a long curve is split, none dropped
    import json

    uri, tracker, experiment, parent, report = _begun_and_run(tmp_path, monkeypatch, 1)
    long_curve = [[1 + k // 500, k % 500, 1.0 / (1 + k)] for k in range(1500)]
    frame = report.frame.assign(**{LOSS_CURVE: [json.dumps(long_curve)]})
    tracker.log(experiment, frame, parent)
    client = mlflow.MlflowClient(uri)
    (child,) = repeats_of(client, parent)
    history = client.get_metric_history(child.info.run_id, "loss/log10")
    # every point, at its step over the whole schedule (two points that round alike at one step are one)
    expected = {(offset + k, float(f"{np.log10(1.0 / (1 + offset // 499 * 500 + k)):.4g}"))
                for offset in (0, 499, 998) for k in range(500)}  # fmt: skip
    assert sorted((metric.step, metric.value) for metric in history) == sorted(expected)
    assert child.data.params == {"seed": str(frame["seed"].iloc[0]), "repeat": "0"}
    assert np.isfinite(child.data.metrics["T1_Linf"])


def test_a_tracker_logging_in_chunks_sees_the_children_another_tracker_logged_between_its_searches(
    tmp_path, monkeypatch
):
    # what another process logged between a tracker's chunks must be found, or it would be logged twice
    uri, first, experiment, parent, report = _begun_and_run(tmp_path, monkeypatch, 6)
    frame = report.frame.sort_values("repeat").reset_index(drop=True)
    second = Tracker.connect(uri)
    searches = []
    original = Tracker.logged_repeats

    def recording(self, parent_run, experiment_id):
        found = original(self, parent_run, experiment_id)
        searches.append((self is first, sorted(found)))
        return found

    monkeypatch.setattr(Tracker, "logged_repeats", recording)
    assert first.log_children(experiment, frame.iloc[:2], parent) == 2
    assert second.log_children(experiment, frame.iloc[:4], parent) == 2  # finds 0 and 1, logs 2 and 3
    assert first.log_children(experiment, frame.iloc[:5], parent) == 1  # finds 2 and 3 by the later search
    assert first.log_children(experiment, frame, parent) == 1
    assert searches == [(True, []), (False, [0, 1]), (True, [0, 1, 2, 3]), (True, [0, 1, 2, 3, 4])]
    client = mlflow.MlflowClient(uri)
    children = repeats_of(client, parent)
    assert sorted(int(run.data.tags["obsbench.repeat"]) for run in children) == list(range(6))
    assert all(run.data.tags["status"] == frame["status"].iloc[0] for run in children)  # tags set at creation
    assert all(run.info.status == "FINISHED" for run in children)


def test_solve_with_track_logs_what_run_logs_through_the_same_session(tmp_path, monkeypatch, capsys):
    # `obsbench solve` used to log nothing; with --track it opens the experiment's parent run and logs one child
    # per repeat through suite.tracked.TrackingSession, the sequence `obsbench run` uses, and stores nothing
    monkeypatch.chdir(tmp_path)
    uri = _sqlite_uri(tmp_path)
    arguments = ["--problem", "bp1", "--solver", "pinn-greedy", "--repeats", "2", "--set", "max_iterations=3"]
    assert main(["solve", *arguments, "--track", "--tracking-uri", uri]) == 0
    assert "logged to MLflow" in capsys.readouterr().err and not (tmp_path / "runs" / "results").exists()
    assert main(["run", *arguments, "--repeats", "3", "--tracking-uri", uri]) == 0  # the same experiment
    capsys.readouterr()
    parents, children = parents_and_repeats(uri)
    assert len(parents) == 1 and len(children) == 3  # solve's 2 repeats are run's repeats 0 and 1
    stored = ResultStore(tmp_path / "runs" / "results").load(
        Experiment.create("bp1", "pinn-greedy", 3, 0, {"max_iterations": 3}, code_digest("bp1", "pinn-greedy"))
    )
    by_repeat = children.set_index(children["tags.obsbench.repeat"].astype(int)).sort_index()
    logged = [float(f"{value:.4g}") for value in stored["T1_Linf"]]  # 4 significant digits
    np.testing.assert_array_equal(by_repeat["metrics.T1_Linf"].to_numpy(), logged)


def test_solve_with_track_and_an_unusable_tracking_store_warns_once_and_solves(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mlflow.db").write_bytes(b"this is not an SQLite database" * 100)
    arguments = ["solve", "--problem", "bp1", "--solver", "power-series", "--order", "4", "--track"]
    assert main([*arguments, "--tracking-uri", "sqlite:///mlflow.db"]) == 0
    captured = capsys.readouterr()
    assert captured.err.count("goes on untracked") == 1 and "Traceback" not in captured.err
    assert "T1   Linf" in captured.out


def test_black_box_runs_are_logged_beside_the_model_runs_they_are_compared_with(tmp_path, monkeypatch):
    # they lived in an experiment of their own (obsbench/bp1-bb), away from the greedy runs of the same table
    monkeypatch.chdir(tmp_path)
    uri = _sqlite_uri(tmp_path)
    tracker = Tracker.connect(uri)
    experiment = Experiment.create("bp1-bb", "pinn-blackbox", 1, settings={"max_iterations": "2"})
    report = run_experiment(experiment, ResultStore(tmp_path / "results"))
    tracker.log(experiment, report.frame, tracker.begin(experiment))
    parents, children = parents_and_repeats(uri)
    assert len(parents) == 1 and parents["params.problem"].iloc[0] == "bp1-bb" and len(children) == 1
    assert mlflow.get_experiment_by_name("obsbench/bp1-bb") is None


def test_the_database_writer_and_the_client_calls_log_the_same_runs(tmp_path, monkeypatch):
    # a chunk's repeats go into a database store as one transaction of bulk inserts; what MLflow then reads back
    # must be what its own client calls (the tracking-server path) write: runs, tags, params, every metric point
    from suite.tracking import Tracker as Logger

    monkeypatch.chdir(tmp_path)
    report = run_experiment(fast_experiment(2), ResultStore(tmp_path / "results"))
    logged = {}
    for way in ("database", "client"):
        (tmp_path / way).mkdir()
        uri = _sqlite_uri(tmp_path / way)
        tracker = Logger.connect(uri)
        if way == "client":
            monkeypatch.setattr(Logger, "database", property(lambda self: None))
        parent = tracker.begin(fast_experiment(2))
        assert tracker.log_children(fast_experiment(2), report.frame, parent) == 2
        client = mlflow.MlflowClient(uri)
        runs = sorted(repeats_of(client, parent), key=lambda run: run.data.tags["obsbench.repeat"])
        logged[way] = [
            (
                run.info.run_name, run.info.status, run.info.end_time - run.info.start_time,
                {k: v for k, v in run.data.tags.items() if k not in ("obsbench.parent", "mlflow.user")},
                run.data.params, run.data.metrics,
                {key: sorted((m.step, m.value) for m in client.get_metric_history(run.info.run_id, key))
                 for key in ("loss/log10", "loss/stage_start")},
            )
            for run in runs
        ]  # fmt: skip
        monkeypatch.undo()
        monkeypatch.chdir(tmp_path)
    assert logged["database"] == logged["client"] and len(logged["database"]) == 2


def test_a_batchs_time_is_shared_by_the_iterations_each_repeat_took():
    # every repeat of a batch was stored with the batch's average time (the same Duration for every MLflow run)
    from solvers.base import Solution, Status
    from suite.runner import _apportioned

    solutions = [Solution(0, Status.OK, stats={"iterations": 30}), Solution(1, Status.OK, stats={"iterations": 10})]
    assert _apportioned(4.0, solutions) == [3.0, 1.0]
    with_candidates = [Solution(0, Status.OK, stats={"iterations": 10, "candidate_iterations": 30}), solutions[1]]
    assert _apportioned(5.0, with_candidates) == [4.0, 1.0]
    assert _apportioned(2.0, [Solution(0, Status.OK), Solution(1, Status.OK)]) == [1.0, 1.0]  # no iterations


def _tiny_profile(folder: Path, pinn: str):
    """A one-problem profile on 2 workers (params.yaml in ``folder``): bp1's power series and the solver line
    ``pinn`` (``name: {repeats: N, settings: {...}}``)."""
    from suite.pipeline import profiles

    params = folder / "params.yaml"
    params.write_text(
        "pipeline_profiles: [tiny]\nprofiles:\n  tiny:\n    problems: [bp1]\n    n_jobs: 2\n    solvers:\n"
        f"      power-series: {{repeats: 1, settings: {{order: 4}}}}\n      {pinn}\n"
    )
    return profiles.load_profile(params, "tiny")


def test_the_experiment_stage_compiles_ahead_only_for_pinn_repeats_on_two_loky_workers_and_stores_nothing_of_it(
    tmp_path, monkeypatch, capsys
):
    # on an empty numba cache the stage's workers would each compile the PINN loops at once: one short repeat of
    # the first PINN experiment with repeats to train compiles them (beside the observer's loops) first; it must
    # leave the stores as they would be without it, and a failure of it is a warning, never a lost result
    from suite.pipeline import experiment_stage, profiles

    profile = _tiny_profile(tmp_path, "pinn-single: {repeats: 2, settings: {max_iterations: 5}}")
    monkeypatch.setattr(Tracker, "connect", classmethod(lambda cls, uri=None: (_ for _ in ()).throw(
        TrackingUnavailable("tracking off in this test"))))  # fmt: skip
    monkeypatch.delenv(profiles.SCHEDULER_VARIABLE, raising=False)
    experiments = [(problem, solver, profiles.experiment_for(profile, problem, solver)) for problem, solver in
                   [("bp1", "power-series"), ("bp1", "pinn-single")]]  # fmt: skip
    frames = {}
    for where in ("one", "two", "failing"):
        monkeypatch.setattr(profiles, "results_folder", lambda name, where=where: tmp_path / where / name)
        workers = dataclasses.replace(profile, n_jobs=1 if where == "one" else 2)
        short = experiment_stage.compile_ahead_experiment(workers, experiments)
        if where == "one":
            assert short is None
        else:
            pinn = experiments[1][2]
            assert short.solver == "pinn-single" and short.repeats == pinn.repeats and short.seed(0) == pinn.seed(0)
            assert dict(short.settings) == {**dict(pinn.settings), "max_iterations": "2"}
            assert experiment_stage.compile_ahead_experiment(workers, experiments[:1]) is None  # no PINN
            monkeypatch.setenv(profiles.SCHEDULER_VARIABLE, "tcp://127.0.0.1:1")
            assert experiment_stage.compile_ahead_experiment(workers, experiments) is None  # a cluster's own caches
            monkeypatch.delenv(profiles.SCHEDULER_VARIABLE)
        if where == "failing":  # the short repeat's build fails in the worker
            monkeypatch.setattr(experiment_stage, "COMPILE_ITERATIONS", -1)
        capsys.readouterr()
        experiment_stage.stage_experiments(workers)
        warned = "warning: compiling ahead failed" in capsys.readouterr().out
        assert warned == (where == "failing")
        monkeypatch.setattr(experiment_stage, "COMPILE_ITERATIONS", 2)
        assert experiment_stage.compile_ahead_experiment(workers, experiments) is None  # nothing left to train
        frames[where] = ResultStore.read_file(next((tmp_path / where / "tiny" / "bp1__pinn-single").rglob("*.parquet")))
        assert sorted(frames[where]["repeat"]) == [0, 1]
    assert_same_results(frames["two"], frames["one"])
    assert_same_results(frames["failing"], frames["one"])


def test_the_pipelines_experiment_stage_sends_every_repeat_to_the_dask_scheduler_it_is_given(tmp_path, monkeypatch):
    # $OBSBENCH_SCHEDULER (or a profile's `scheduler`) puts a whole profile's experiments on a cluster from
    # `dvc repro`; the stores are the same bits as with the stage's own loky workers
    from dask.distributed import Client, LocalCluster

    from suite.pipeline import profiles
    from suite.pipeline.experiment_stage import stage_experiments
    from suite.pipeline.profiles import SCHEDULER_VARIABLE

    profile = _tiny_profile(tmp_path, "pinn-greedy: {repeats: 4, settings: {max_iterations: 5}}")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", _sqlite_uri(tmp_path))
    monkeypatch.chdir(tmp_path)
    frames = {}
    for where in ("loky", "dask"):
        monkeypatch.setattr(profiles, "results_folder", lambda name, where=where: tmp_path / where / name)
        if where == "dask":
            with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None) as cluster:
                monkeypatch.setenv(SCHEDULER_VARIABLE, cluster.scheduler_address)
                stage_experiments(profile)
                with Client(cluster.scheduler_address) as client:
                    executed = sum(client.run(lambda dask_worker: dask_worker.state.executed_count).values())
            assert executed >= 2  # the greedy repeats' chunks ran on the cluster's workers
            monkeypatch.delenv(SCHEDULER_VARIABLE)
        else:
            stage_experiments(profile)
        frames[where] = {
            solver: ResultStore.read_file(next((tmp_path / where / "tiny" / f"bp1__{solver}").rglob("*.parquet")))
            for solver in profile.solvers
        }
    for solver in profile.solvers:
        assert_same_results(frames["dask"][solver], frames["loky"][solver])


def _seeded_draw(seed: int) -> float:
    return float(np.random.default_rng(seed).standard_normal())


def test_the_other_parallel_stages_send_their_tasks_to_the_scheduler_they_are_given():
    # the observer, figures and tune stages ran on local loky whatever the profile's scheduler; their
    # joblib.Parallel tasks now run on the cluster when one is named, with the same results as on loky
    import joblib
    from dask.distributed import Client, LocalCluster

    from suite.runner import stage_tasks

    tasks = [joblib.delayed(_seeded_draw)(seed) for seed in range(6)]
    with stage_tasks(None) as n_jobs:
        assert n_jobs(2) == 2
        here = joblib.Parallel(n_jobs=n_jobs(2))(tasks)
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None) as cluster:
        with stage_tasks(cluster.scheduler_address) as n_jobs:
            assert n_jobs(2) == -1  # every worker of the cluster
            there = joblib.Parallel(n_jobs=n_jobs(2))(tasks)
        with Client(cluster.scheduler_address) as client:
            executed = sum(client.run(lambda dask_worker: dask_worker.state.executed_count).values())
    assert there == here and executed >= len(tasks)
    with pytest.raises(ConfigError, match="no Dask scheduler answered"):
        with stage_tasks("tcp://127.0.0.1:1"):
            pytest.fail("no task may start without the scheduler")


def test_a_chunk_is_appended_without_reading_or_rewriting_the_stored_ones(tmp_path, monkeypatch):
    # every chunk once rewrote its experiment's whole file (read, concatenate, write): O(chunks x rows). A chunk
    # is now a file of its own beside it, which every reader reads with it, folded in at the end of the run
    store = ResultStore(tmp_path / "appended")
    experiment = fast_experiment(4)
    monkeypatch.setattr(ResultStore, "compact", lambda self, experiment: None)  # as a run killed before its end
    run_experiment(experiment, store, RunOptions(n_jobs=1, chunk_size=1))
    path = store.path(experiment)
    chunks = sorted(path.with_name(path.name + ".chunks").glob("*.parquet"))
    assert len(chunks) == 3 and len(pd.read_parquet(path)) == 1  # the first chunk is the file, 3 beside it
    assert list(store.files()) == [path] and len(store.load(experiment)) == 4
    assert ResultStore.read_summary(path).repeats == 4

    def no_reading(*args, **kwargs):
        raise AssertionError("a chunk's write read the stored repeats")

    rows = store.load(experiment).iloc[:1].assign(repeat=4)
    with monkeypatch.context() as patched:
        patched.setattr(ResultStore, "read_file", staticmethod(no_reading))
        patched.setattr(ResultStore, "load", no_reading)
        store.merge(experiment, rows)
    monkeypatch.undo()
    store.compact(experiment)
    assert not path.with_name(path.name + ".chunks").exists()
    compacted = pd.read_parquet(path)
    assert list(compacted["repeat"]) == [0, 1, 2, 3, 4]
    fresh = run_experiment(experiment, ResultStore(tmp_path / "fresh"), RunOptions(n_jobs=1))
    assert_same_results(compacted.iloc[:4].reset_index(drop=True), fresh.frame)
