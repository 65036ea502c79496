"""Faults injected for real: a killed run, a corrupted store, two writers, bad input, failing repeats."""

from __future__ import annotations

import contextlib
import io
import math
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from problems import bp1
from problems.base import ModelProblem
from suite import pipeline, reporting
from suite.core.errors import ConfigError, StoreError
from suite.core.linearization import AssumptionError
from suite.experiment import Experiment
from suite.provenance import code_digest, numeric_platform
from suite.restamp import OLD_CODE_PATHS, old_code, restamp_file
from suite.runner import RunOptions, run_experiment
from suite.store import MEASURED_KEYS, PARAMETERS, PLATFORM, ResultStore, computed_differences

RUN = [sys.executable, "-m", "suite.cli", "run", "--problem", "bp1", "--solver", "pinn-greedy", "--no-tracking"]
SLOW_ENOUGH = ["--set", "max_iterations=30", "--chunk-size", "1"]  # ~0.5 s per repeat: time to kill in between
ROOT = Path(__file__).resolve().parents[1]


def environment() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def experiment(repeats: int) -> Experiment:
    """What ``obsbench run`` (RUN) stores: stamped with the numerical code's digest."""
    return Experiment.create(
        "bp1", "pinn-greedy", repeats, settings={"max_iterations": "30"}, code_version=code_digest("bp1", "pinn-greedy")
    )


def same_numbers(a: pd.DataFrame, b: pd.DataFrame) -> bool:
    a, b = a.drop(columns=list(MEASURED_KEYS), errors="ignore"), b.drop(columns=list(MEASURED_KEYS), errors="ignore")
    return a.drop(columns=[PARAMETERS]).equals(b.drop(columns=[PARAMETERS])) and all(
        np.array_equal(x, y) for x, y in zip(a[PARAMETERS], b[PARAMETERS])
    )


def test_a_sigkilled_run_keeps_what_it_finished_and_the_rerun_completes_it_exactly(tmp_path):
    repeats = 8
    store = ResultStore(tmp_path / "killed")
    path = store.path(experiment(repeats))
    command = [*RUN, "--repeats", str(repeats), *SLOW_ENOUGH, "--store", str(store.root)]
    process = subprocess.Popen(
        command, cwd=tmp_path, env=environment(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        if path.exists() and 2 <= len(ResultStore.read_file(path)) < repeats:
            break
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    process.wait()
    kept = ResultStore.read_file(path)  # the experiment's file and the chunks appended beside it
    assert 2 <= len(kept) < repeats, "the run finished before it could be killed; give it more work"
    assert kept["repeat"].is_unique
    rerun = subprocess.run(command, cwd=tmp_path, env=environment(), capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{repeats - len(kept)} computed, {len(kept)} reused" in rerun.stdout
    final = store.load(experiment(repeats))
    assert final["repeat"].tolist() == list(range(repeats))
    kept_again = final.set_index("repeat").loc[kept["repeat"]].reset_index()
    assert same_numbers(kept_again, kept.sort_values("repeat").reset_index(drop=True)[kept_again.columns])
    uninterrupted = run_experiment(experiment(repeats), ResultStore(tmp_path / "whole"))
    assert same_numbers(final, uninterrupted.frame[final.columns])


def damaged_copy(content: bytes, damage: str) -> bytes:
    if damage == "truncate":
        return content[: len(content) // 2]
    if damage == "garble":
        return b"not a parquet file" + content[50:]
    # inside the data pages: both PAR1 magics and the footer intact, so only the page checksums can tell.
    # The bytes of one stored parameter (a float64 that snappy keeps as a literal) are inverted, so the file
    # still decodes, to other numbers
    theta = pd.read_parquet(io.BytesIO(content))["parameters"][0]
    start = content.find(struct.pack("<d", float(theta[len(theta) // 2])))
    assert start > 0
    return content[:start] + bytes(255 - byte for byte in content[start : start + 8]) + content[start + 8 :]


def test_damage_inside_the_data_pages_is_caught_only_by_the_page_checksums(tmp_path):
    store = ResultStore(tmp_path / "results")
    run_experiment(experiment(2), store)
    path = store.path(experiment(2))
    damaged = damaged_copy(path.read_bytes(), "inside")
    assert damaged[:4] == damaged[-4:] == b"PAR1"
    unverified = pd.read_parquet(io.BytesIO(damaged))  # reads without complaint ...
    assert not unverified.equals(pd.read_parquet(path))  # ... and holds other numbers than were written
    with pytest.raises(OSError, match="CRC"):  # what the store's read does: verify the page checksums
        pd.read_parquet(io.BytesIO(damaged), page_checksum_verification=True)


@pytest.mark.parametrize("damage", ["truncate", "garble", "inside"])
def test_a_corrupted_results_file_is_named_with_the_way_out(tmp_path, damage):
    store = ResultStore(tmp_path / "results")
    run_experiment(experiment(2), store)
    path = store.path(experiment(2))
    content = path.read_bytes()
    damaged = damaged_copy(content, damage)
    path.write_bytes(damaged)
    with pytest.raises(StoreError, match="is unreadable") as error:
        store.load(experiment(2))
    assert str(path) in str(error.value) and "move it aside" in str(error.value)
    result = subprocess.run([*RUN, "--repeats", "2", "--set", "max_iterations=30", "--store", str(store.root)],
                            cwd=tmp_path, env=environment(), capture_output=True, text=True, timeout=300)  # fmt: skip
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert str(path) in result.stderr and "mv " in result.stderr
    assert path.read_bytes() == damaged  # left untouched for the user to inspect
    listing = subprocess.run([sys.executable, "-m", "suite.cli", "runs", "--store", str(store.root)], cwd=tmp_path,
                             env=environment(), capture_output=True, text=True, timeout=120)  # fmt: skip
    assert listing.returncode == 1 and str(path) in listing.stderr


def test_a_store_file_of_other_settings_is_refused_not_mixed(tmp_path):
    store = ResultStore(tmp_path)
    run_experiment(experiment(2), store)
    other = Experiment("bp1", "pinn-greedy", 2, 0, (("max_iterations", "30"),), code_version="changed")
    with pytest.raises(StoreError, match="other settings"):
        store.load(other)


def test_two_concurrent_runs_of_one_experiment_leave_one_clean_record_per_repeat(tmp_path):
    repeats = 6
    store = ResultStore(tmp_path / "shared")
    command = [*RUN, "--repeats", str(repeats), *SLOW_ENOUGH, "--store", str(store.root)]
    processes = [
        subprocess.Popen(command, cwd=tmp_path, env=environment(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        for _ in range(2)
    ]
    for process in processes:
        _, stderr = process.communicate(timeout=600)
        assert process.returncode == 0, stderr.decode()[-2000:]
    final = store.load(experiment(repeats))
    assert final["repeat"].tolist() == list(range(repeats))
    alone = run_experiment(experiment(repeats), ResultStore(tmp_path / "alone"))
    assert same_numbers(final, alone.frame[final.columns])
    assert not list(store.path(experiment(repeats)).parent.glob("*.tmp"))


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--problem", "bp7", "--solver", "pinn-greedy"], "unknown problem 'bp7'"),
        (["--problem", "bp1", "--solver", "pinn-greedier"], "unknown solver 'pinn-greedier'"),
        (["--problem", "bp1", "--solver", "pinn-greedy", "--repeats", "0"], "--repeats: expected a positive integer"),
        (["--problem", "bp1", "--solver", "power-series", "--set", "order=0"], "order must be a positive integer"),
        (
            ["--problem", "bp1", "--solver", "pinn-greedy", "--set", "widths=5,-1"],
            "every width must be a positive integer",
        ),
        (
            ["--problem", "bp1", "--solver", "pinn-greedy", "--set", "widths=5,x"],
            "widths='5,x': every comma-separated entry must be a valid int",
        ),
        (["--problem", "bp1", "--solver", "pinn-greedy", "--set", "schedule=-0.2,-0.1,-0.495"], "must be nested"),
        (["--problem", "bp1", "--solver", "pinn-greedy", "--set", "schedule=-0.1,-0.3"], "must end at the domain"),
        (["--problem", "bp1", "--solver", "pinn-greedy", "--set", "train_points=3"], "use train_points >= 6"),
        (
            ["--problem", "bp1", "--solver", "pinn-greedy", "--set", "max_iteration=3"],
            "unknown option(s) max_iteration",
        ),
        (["--problem", "bp1", "--solver", "pinn-greedy", "--n-jobs", "0"], "--n-jobs: expected a positive integer"),
        (["--problem", "bp1", "--solver", "pinn-greedy", "--backend", "spark"], "invalid choice: 'spark'"),
        (["--problem", "bp1-bb", "--solver", "pinn-greedy"], "does not accept black-box problems"),
        (
            ["--problem", "bp1", "--solver", "pinn-greedy", "--seed", str(2**64)],
            "the root seed must be an integer >= 0 and at most 9223372036854775807 (stored as int64)",
        ),
        (
            ["--problem", "bp1", "--solver", "pinn-single", "--set", "damping_up=1"],
            "damping_up must be a finite number > 1",
        ),
        # silently read as widths=5,5 before
        (["--problem", "bp1", "--solver", "pinn-greedy", "--set", "widths=5,,5"], "an entry between commas is empty"),
        # silently ignored before (the run went on with loky)
        (
            ["--problem", "bp1", "--solver", "pinn-greedy", "--scheduler", "tcp://127.0.0.1:8786"],
            "is only used by the dask backend, and the backend is loky: add --backend dask, or drop --scheduler",
        ),
    ],
)
def test_bad_input_is_refused_before_any_work_naming_the_parameter(tmp_path, arguments, message):
    command = [sys.executable, "-m", "suite.cli", "run", *arguments, "--no-tracking", "--store", str(tmp_path / "r")]
    result = subprocess.run(command, cwd=tmp_path, env=environment(), capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "r").exists() and not (tmp_path / "mlflow.db").exists()


def _variant(**changes) -> ModelProblem:
    fields = {"name": "variant", "description": "bp1 with a change", "n": 2, "A": bp1.BP1.A, "domain_lower": -0.3,
              "phi": bp1.phi, "h": bp1.h, "b": bp1.b}  # fmt: skip
    return ModelProblem(**{**fields, **changes})


@pytest.mark.parametrize(
    "problem, error, message",
    [
        (_variant(domain_lower=-0.6), AssumptionError, "domain: problem 'variant': Phi is not finite"),
        (_variant(h=lambda x: 0 * x[..., 0]), AssumptionError, "observab"),
        # A's eigenvalue 0.1 = k1 k2 = det F, the product of F's eigenvalues: resonant at m = (1, 1)
        (_variant(A=np.array([[0.1, 0.0], [1.0, 0.5]])), AssumptionError, "non-resonance"),
    ],
)
def test_problems_that_fail_a_check_are_refused_before_any_work(monkeypatch, problem, error, message):
    monkeypatch.setattr("suite.experiment.get_problem", lambda name, sources=None: problem)
    with pytest.raises(error, match=message):
        Experiment.create("variant", "pinn-single", 2)


def test_a_failed_repeat_keeps_the_others_and_the_tables_count_it(tmp_path, monkeypatch):
    real = experiment(3)
    original = Experiment.build

    class Poisoned:
        stochastic = True
        batch_size = 64

        def __init__(self, inner):
            self.inner = inner

        def solve(self, problem, seeds):
            solutions = self.inner.solve(problem, seeds)
            if real.seed(1) in seeds:
                torch.manual_seed(0)
                raise FloatingPointError("loss became NaN")  # as a training that produced non-finite values
            return solutions

    monkeypatch.setattr(Experiment, "build", lambda self: (original(self)[0], Poisoned(original(self)[1])))
    report = run_experiment(real, ResultStore(tmp_path))
    failed = report.frame[report.frame["status"] == "failed"]
    assert failed["seed"].tolist() == [real.seed(1)] and "loss became NaN" in failed["message"].iloc[0]
    assert report.frame["status"].tolist().count("failed") == 1
    table = reporting.error_table({"PINN greedy": report.frame})
    assert table.loc[("T1", "Linf"), "PINN greedy"] != "n/a"  # the other two repeats make the cell
    assert "3 repeats, 1 failed" in reporting.failures_note({"PINN greedy": report.frame})


def quick_profile_into(tmp_path: Path, monkeypatch) -> tuple[Path, pipeline.Profile]:
    """params.yaml's quick profile (from a copy of params.yaml), its stores under tmp_path, tracking off."""
    params = tmp_path / "params.yaml"
    params.write_text((ROOT / "params.yaml").read_text())
    profile = pipeline.load_profile(params, "quick")
    monkeypatch.setattr(pipeline.profiles, "store_for", lambda profile, problem, solver: ResultStore(tmp_path / f"{problem}__{solver}"))  # fmt: skip  # noqa: E501
    monkeypatch.setattr(pipeline.Tracker, "connect", classmethod(lambda cls, uri=None: (_ for _ in ()).throw(
        pipeline.TrackingUnavailable("tracking off in this test"))))  # fmt: skip
    return params, profile


def test_the_pipeline_moves_results_of_other_code_aside_and_recomputes(tmp_path, monkeypatch):
    params, profile = quick_profile_into(tmp_path, monkeypatch)
    pipeline.stage_experiment(profile, "bp1", "pinn-single", repeats=1)
    monkeypatch.setattr(pipeline.profiles, "code_digest", lambda *args, **kwargs: "other-code")
    pipeline.stage_experiment(profile, "bp1", "pinn-single", repeats=1)
    folder = tmp_path / "bp1__pinn-single" / "bp1"
    assert len(list(folder.glob("*.parquet.stale"))) == 1 and len(list(folder.glob("*.parquet"))) == 1
    with pytest.raises(ConfigError, match="not defined"):
        pipeline.load_profile(params, "nope")


def test_the_experiment_stage_runs_every_experiment_of_a_profile_and_refuses_a_bad_one_before_any_training(
    tmp_path, monkeypatch
):
    _, profile = quick_profile_into(tmp_path, monkeypatch)
    real_experiment_for = pipeline.profiles.experiment_for

    def refuse_the_last(profile, problem, solver):
        if (problem, solver) == (profile.problems[-1], list(profile.solvers)[-1]):
            raise ConfigError(f"{solver}: a bad setting")
        return real_experiment_for(profile, problem, solver)

    from suite.pipeline import experiment_stage

    monkeypatch.setattr(experiment_stage, "experiment_for", refuse_the_last)
    with pytest.raises(ConfigError, match="a bad setting"):
        pipeline.stage_experiments(profile, repeats=1)
    assert not list(tmp_path.rglob("*.parquet"))  # the first experiments did not train either
    with pytest.raises(ConfigError, match=r"defines no solver 'pinn-nope'.*its solvers: power-series"):
        pipeline.stage_experiments(profile, solvers=("pinn-nope",))
    with pytest.raises(ConfigError, match=r"defines no problem 'bp9'"):
        pipeline.stage_experiments(profile, problems=("bp9",))
    monkeypatch.setattr(experiment_stage, "experiment_for", real_experiment_for)
    pipeline.stage_experiments(profile, problems=("bp2",), repeats=1)
    made = sorted(path.relative_to(tmp_path).parts[0] for path in tmp_path.rglob("*.parquet"))
    assert made == sorted(f"bp2__{solver}" for solver in profile.solvers)
    for solver in profile.solvers:
        one = real_experiment_for(profile, "bp2", solver).with_repeats(1)
        assert ResultStore(tmp_path / f"bp2__{solver}").load(one)["repeat"].tolist() == [0]


def test_a_cli_run_into_the_pipeline_store_is_what_the_pipeline_reads_and_other_code_is_refused(
    tmp_path, monkeypatch, capsys
):
    from suite import cli
    from suite.cli import run as cli_run

    profile = pipeline.load_profile(ROOT / "params.yaml", "quick")
    monkeypatch.setattr(pipeline.profiles, "store_for", lambda profile, problem, solver: ResultStore(tmp_path / f"{problem}__{solver}"))  # fmt: skip  # noqa: E501
    settings = [f"{key}={value}" for key, value in profile.solvers["pinn-single"].settings.items()]
    arguments = ["run", "--problem", "bp1", "--solver", "pinn-single", "--repeats", "2", "--no-tracking"]
    arguments += ["--store", str(tmp_path / "bp1__pinn-single"), *sum((["--set", s] for s in settings), [])]
    assert cli.main(arguments) == 0
    frame = pipeline.ProfileResults(profile).frame("bp1", "pinn-single")
    assert frame is not None and frame["repeat"].tolist() == [0, 1]
    assert set(frame["code_version"]) == {code_digest("bp1", "pinn-single")}
    capsys.readouterr()
    monkeypatch.setattr(cli_run, "code_digest", lambda *args, **kwargs: "other-code")
    assert cli.main(arguments) == 2  # resuming under changed numerical code would mix two codes' numbers
    assert "the numerical code" in capsys.readouterr().err


def stale_store(tmp_path: Path, repeats: int = 4) -> tuple[ResultStore, Path]:
    """A store file as older numerical code would have left it: the same numbers, another code stamp."""
    store = ResultStore(tmp_path)
    old = experiment(repeats)
    old = Experiment(old.problem, old.solver, repeats, old.root_seed, old.settings, code_version="older-code")
    run_experiment(old, store)
    return store, store.path(old)


def test_restamp_recomputes_a_sample_and_stamps_matching_results_as_the_current_code(tmp_path):
    store, path = stale_store(tmp_path)
    with pytest.raises(StoreError, match="other settings"):
        store.load(experiment(4))
    before = store.read_file(path)
    report = restamp_file(path, check=2)
    assert report.outcome == "restamped" and report.checked == (0, 2)
    after = store.load(experiment(4))  # no longer refused: stamped with the current digest
    assert set(after["code_version"]) == {code_digest("bp1", "pinn-greedy")}
    assert same_numbers(before.drop(columns=["fingerprint", "code_version"]),
                        after.drop(columns=["fingerprint", "code_version"]))  # fmt: skip
    assert restamp_file(path).outcome == "current"


def test_restamp_refuses_results_the_current_code_does_not_reproduce_and_leaves_them_alone(tmp_path):
    store, path = stale_store(tmp_path)
    frame = store.read_file(path)
    frame.loc[frame["repeat"] == 0, "T1_Linf"] *= 1 + 1e-12  # as if the code had moved the last bits
    frame.to_parquet(path, index=False)
    untouched = path.read_bytes()
    report = restamp_file(path, check=1)
    assert report.outcome == "mismatch" and "repeat 0" in report.detail and "T1_Linf" in report.detail
    assert path.read_bytes() == untouched
    assert restamp_file(path, check=1, dry_run=True).outcome == "mismatch"
    assert "The current code computes other numbers" in report.detail  # made here: the code's doing
    frame[PLATFORM] = "x86_64 other-cpu AVX512 torch-0"  # made on another CPU: a mismatch proves nothing here
    frame.to_parquet(path, index=False)
    elsewhere = restamp_file(path, check=1)
    assert elsewhere.outcome == "mismatch" and "numeric platform 'x86_64 other-cpu AVX512 torch-0'" in elsewhere.detail
    assert f"this machine is {numeric_platform()!r}" in elsewhere.detail


def old_code_copy(folder: Path, edit: tuple[str, str, str]) -> Path:
    """The project's code copied to ``folder`` with one edit (file, old text, new text): the "code before"."""
    for name in OLD_CODE_PATHS:
        shutil.copytree(ROOT / name, folder / name, ignore=shutil.ignore_patterns("__pycache__"))
    file, old, new = edit
    text = (folder / file).read_text()
    assert old in text
    (folder / file).write_text(text.replace(old, new, 1))
    return folder


def foreign_store(tmp_path: Path, code_version: str) -> Path:
    """A store file made by code ``code_version`` on another CPU (so a plain restamp cannot check it here)."""
    store = ResultStore(tmp_path / "results")
    old = experiment(3)
    old = Experiment(old.problem, old.solver, 3, old.root_seed, old.settings, code_version=code_version)
    run_experiment(old, store)
    path = store.path(old)
    frame = store.read_file(path)
    frame[PLATFORM] = "x86_64 other-cpu AVX512 torch-0"
    frame.to_parquet(path, index=False)
    return path


def test_restamp_against_the_old_code_compares_both_codes_here_for_results_made_on_another_cpu(tmp_path):
    # the old code differs from the current one by a comment: another digest, the same numbers
    tree = old_code_copy(tmp_path / "old", ("solvers/base.py", '"""', '"""Before the change. '))
    old_digest = code_digest("bp1", "pinn-greedy", root=tree)
    assert old_digest != code_digest("bp1", "pinn-greedy")
    path = foreign_store(tmp_path, old_digest)
    before = ResultStore.read_file(path)
    report = restamp_file(path, check=2, against=tree)
    assert report.outcome == "restamped" and report.checked == (0, 1)
    after = ResultStore.read_file(path)
    assert set(after["code_version"]) == {code_digest("bp1", "pinn-greedy")}
    assert same_numbers(before.drop(columns=["fingerprint", "code_version"]),
                        after.drop(columns=["fingerprint", "code_version"]))  # fmt: skip
    assert set(after[PLATFORM]) == {"x86_64 other-cpu AVX512 torch-0"}  # still where its numbers were made


def test_restamp_against_old_code_that_computes_other_numbers_or_did_not_make_the_results_refuses(tmp_path):
    # the old code's bp1 weights the origin term 2 instead of 1: other numbers from the same seeds
    tree = old_code_copy(tmp_path / "old", ("solvers/pinn.py", "w_origin: float = 1.0", "w_origin: float = 2.0"))
    path = foreign_store(tmp_path, code_digest("bp1", "pinn-greedy", root=tree))
    untouched = path.read_bytes()
    report = restamp_file(path, check=1, against=tree)
    assert report.outcome == "mismatch" and "repeat 0" in report.detail and f"code in {tree}" in report.detail
    assert path.read_bytes() == untouched
    with pytest.raises(ConfigError, match=r"digest for bp1 is \w+, the stored rows were made by code older"):
        restamp_file(foreign_store(tmp_path / "other", "older"), against=tree)
    with pytest.raises(ConfigError, match="neither a folder nor a git revision"):
        with old_code("no-such-revision-xyz"):
            pass


def test_cli_restamp_against_a_git_revision_extracts_that_code(tmp_path, capsys):
    from suite import cli

    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    with old_code("HEAD") as tree:
        assert (tree / "solvers" / "pinn.py").is_file() and tree.name == head.stdout.strip()[:12]
        assert not (tree / "results").exists()  # only the code
    assert not tree.exists()
    assert cli.main(["restamp", "--store", str(tmp_path), "--check", "0", "--against", "HEAD"]) == 2
    assert "check must be a positive integer" in capsys.readouterr().err


def test_cli_restamp_dry_run_writes_nothing_and_a_real_run_makes_the_store_current(tmp_path, capsys):
    from suite import cli

    store, path = stale_store(tmp_path, repeats=2)
    untouched = path.read_bytes()
    assert cli.main(["restamp", "--store", str(tmp_path), "--dry-run"]) == 0
    assert "would restamp" in capsys.readouterr().out and path.read_bytes() == untouched
    assert cli.main(["restamp", "--store", str(tmp_path), "--check", "2", "--no-tracking"]) == 0
    assert "restamped, checked repeats 0, 1" in capsys.readouterr().out
    assert len(store.load(experiment(2))) == 2
    assert cli.main(["restamp", "--store", str(tmp_path), "--check", "0"]) == 2
    assert "check must be a positive integer" in capsys.readouterr().err


def test_cli_restamp_carries_the_mlflow_parent_so_the_next_run_logs_nothing_again(tmp_path, monkeypatch, capsys):
    from mlflow.tracking import MlflowClient

    from suite import cli
    from suite.store import experiment_of
    from suite.tracking import FINGERPRINT_TAG, RESTAMPED_TAG, Tracker

    monkeypatch.chdir(tmp_path)  # the embedded store's artifacts land in ./mlruns
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    store, path = stale_store(tmp_path / "results", repeats=2)
    stale = experiment_of(store.read_file(path))
    tracker = Tracker.connect(uri)
    parent = tracker.begin(stale, "fast")
    tracker.log(stale, store.read_file(path), parent, profile="fast")
    assert cli.main(["restamp", "--store", str(tmp_path / "results"), "--tracking-uri", uri]) == 0
    assert "1 parent run carried to the current code" in capsys.readouterr().out
    current = experiment(2)
    assert current.fingerprint != stale.fingerprint
    assert Tracker.connect(uri).begin(current, "fast") == parent  # found again: its 2 children are not logged anew
    tags = MlflowClient(uri).get_run(parent).data.tags
    assert tags[FINGERPRINT_TAG] == current.fingerprint and tags[RESTAMPED_TAG] == stale.fingerprint
    # a profile that has a parent of the current code keeps it, and the old one stays where it was
    own = tracker.begin(stale, "own")
    newer = tracker.begin(current, "paper")
    other = tracker.begin(stale, "paper")
    assert tracker.carry_parents(stale.problem, frozenset({stale.fingerprint}), current.fingerprint) == 1  # "own" only
    assert tracker.begin(current, "own") == own and tracker.begin(current, "paper") == newer
    assert MlflowClient(uri).get_run(other).data.tags[FINGERPRINT_TAG] == stale.fingerprint


def test_cli_restamp_without_a_tracking_store_creates_none(tmp_path, monkeypatch, capsys):
    from suite import cli

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    stale_store(tmp_path / "results", repeats=2)
    assert cli.main(["restamp", "--store", str(tmp_path / "results")]) == 0
    assert "restamped" in capsys.readouterr().out
    assert not (tmp_path / "mlflow.db").exists()  # the default store is not made just to find no parents
    assert cli.main(["restamp", "--store", str(tmp_path / "results"), "--tracking-uri", "sqlite:///no/such/x.db"]) == 2
    assert "--tracking-uri" in capsys.readouterr().err  # refused before any work, as `run` refuses it


def test_a_store_that_cannot_take_the_results_is_refused_before_training(tmp_path, monkeypatch):
    # these used to train first and fail with a traceback afterwards, losing every computed repeat
    from suite.core.errors import StoreError

    trained = []
    monkeypatch.setattr("suite.runner.run_chunk", lambda *args, **kwargs: trained.append(1) or [])
    plain_file = tmp_path / "a-file"
    plain_file.write_text("not a folder")
    with pytest.raises(StoreError, match="is a file, not a folder"):
        run_experiment(experiment(2), ResultStore(plain_file))
    assert not trained
    long = Experiment.create(
        "bp1", "pinn-greedy", 1, settings={"schedule": ",".join(f"{-0.001 * k:.3f}" for k in range(1, 100)) + ",-0.495"}
    )
    assert len(ResultStore(tmp_path).path(long).name.encode()) <= 255  # a long --set schedule= is shortened
    ResultStore(tmp_path / "long").probe(long)  # and the file system takes the name


def test_a_failed_write_keeps_the_computed_repeats_in_a_rescue_file(tmp_path, monkeypatch):
    import errno

    from suite import store as store_module
    from suite.core.errors import StoreError

    def refuse(path, frame):
        raise OSError(errno.EFBIG, "File too large")

    monkeypatch.setattr(store_module, "_replace_atomically", refuse)
    saved = r"File too large\); its 2 newly computed repeat\(s\) were saved to (\S+):"
    with pytest.raises(StoreError, match=saved) as info:
        run_experiment(experiment(2), ResultStore(tmp_path))
    rescue = Path(str(info.value).split("were saved to ")[1].split(":")[0])
    rows = pd.read_parquet(rescue)
    assert sorted(rows["repeat"]) == [0, 1] and rows["status"].isin(["ok", "budget"]).all()
    rescue.unlink()


def test_two_concurrent_runs_on_a_fresh_tracking_store_log_one_parent_and_one_child_per_repeat(tmp_path):
    # measured before the lock: 2 parent runs and 24 children for 12 repeats, and on a fresh mlflow.db the
    # second process died in MLflow's schema migration ("duplicate column")
    import mlflow

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    command = [sys.executable, "-m", "suite.cli", "run", "--problem", "bp1", "--solver", "pinn-single", "--repeats",
               "6", "--set", "max_iterations=3", "--store", str(tmp_path / "r"), "--tracking-uri", uri]  # fmt: skip
    processes = [
        subprocess.Popen(command, cwd=tmp_path, env=environment(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        for _ in range(2)
    ]
    for process in processes:
        _, stderr = process.communicate(timeout=300)
        assert process.returncode == 0 and b"warning" not in stderr, stderr.decode()[-3000:]
    mlflow.set_tracking_uri(uri)
    parents = mlflow.search_runs(experiment_names=["obsbench/bp1"])
    children = mlflow.search_runs(experiment_names=["obsbench/bp1 · repeats"])
    assert len(parents) == 1
    assert sorted(children["tags.obsbench.repeat"].astype(int)) == list(range(6))


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["run", "--repeats", "1000000000000"], "--repeats: expected a positive integer at most 1,000,000"),
        (["run", "--set", "train_points=200000"], "the LM's normal equations need about"),
        (["run", "--set", "widths=100000000"], "more than half of this machine's memory"),
        (["problems", "--order", "100000"], "--order: expected a positive integer at most 60"),
        (["observe", "--steps", "100000000000"], "--steps: expected a positive integer at most 1,000,000"),
    ],
)
def test_sizes_that_cannot_fit_are_refused_at_once_with_the_limit(tmp_path, arguments, message):
    # each of these ran for minutes or died of MemoryError (298 GiB asked for) before
    command = [sys.executable, "-m", "suite.cli", *arguments]
    if arguments[0] in ("run", "observe"):
        command += ["--problem", "bp1", "--solver", "pinn-greedy"]
    if arguments[0] == "run":
        command += ["--no-tracking", "--store", str(tmp_path / "r")]
    started = time.perf_counter()
    result = subprocess.run(command, cwd=tmp_path, env=environment(), capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr
    assert time.perf_counter() - started < 60 and not (tmp_path / "r").exists()


def test_n_jobs_beyond_the_task_count_starts_no_more_workers_than_tasks(tmp_path, monkeypatch):
    import joblib

    started = []
    original = joblib.Parallel.__init__

    def recording(self, *args, **kwargs):
        started.append(kwargs.get("n_jobs"))
        original(self, *args, **kwargs)

    monkeypatch.setattr(joblib.Parallel, "__init__", recording)
    report = run_experiment(experiment(2), ResultStore(tmp_path), RunOptions(n_jobs=1000, chunk_size=1))
    assert started == [2] and len(report.frame) == 2


def test_ctrl_c_is_one_line_that_says_what_was_kept_and_the_run_resumes(tmp_path):
    # it printed a raw KeyboardInterrupt traceback
    store = tmp_path / "r"
    command = [sys.executable, "-m", "suite.cli", "run", "--problem", "bp1", "--solver", "pinn-greedy", "--repeats",
               "40", "--chunk-size", "2", "--set", "max_iterations=300", "--store", str(store),
               "--no-tracking"]  # fmt: skip
    # Ctrl-C as in a terminal: the child starts with SIGINT at its default (a shell without job control starts
    # background jobs with SIGINT ignored, and Python then installs no KeyboardInterrupt handler)
    process = subprocess.Popen(command, cwd=tmp_path, env=environment(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    deadline = time.time() + 120
    while not list(store.rglob("*.parquet")) and time.time() < deadline:
        time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=120)
    text = stderr.decode()
    assert process.returncode == 130, text[-2000:]
    assert "obsbench: interrupted; every finished chunk of repeats is in the results store" in text
    assert "Traceback" not in text
    (path,) = store.rglob("*.parquet")
    kept = len(pd.read_parquet(path))
    assert 2 <= kept < 40
    command[command.index("40")] = str(kept)  # the kept repeats again: all from the store, none recomputed
    resumed = subprocess.run(command, cwd=tmp_path, env=environment(), capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0 and f"(0 computed, {kept} reused from the store)" in resumed.stdout


def _descendants(pid: int) -> set[int]:
    """The processes whose parent is ``pid`` and theirs (Linux /proc), with loky's workers and resource tracker."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parent = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(parent, []).append(int(entry.name))
    found, pending = set(), [pid]
    while pending:
        for child in children.get(pending.pop(), []):
            found.add(child)
            pending.append(child)
    return found


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited; only its parent's wait() is missing


def _shared_memory_of(pid: int) -> list[str]:
    """What a process (or its workers, named after it) left in /dev/shm: loky's semaphores, joblib's folders."""
    shm = Path("/dev/shm")
    return sorted(p.name for p in shm.iterdir() if f"-{pid}-" in p.name or f"_{pid}_" in p.name) if shm.is_dir() else []


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="counts processes through Linux's /proc")
@pytest.mark.parametrize("how", ["SIGKILL", "SIGINT", "end"])
def test_a_two_worker_run_leaves_no_process_no_warning_and_nothing_in_shared_memory(tmp_path, how):
    # a 2-worker run killed with SIGKILL left its 2 loky workers (about 440 MB each) and the resource tracker
    # alive for good; Ctrl-C and a normal end printed "leaked semaphore" / "leaked folder" warnings
    store = tmp_path / "r"
    command = [*RUN, "--repeats", "12" if how == "end" else "40", "--n-jobs", "2", "--chunk-size", "2", "--set",
               "max_iterations=100", "--store", str(store)]  # fmt: skip
    process = subprocess.Popen(command, cwd=tmp_path, env=environment(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    deadline = time.time() + 180
    while not list(store.rglob("*.parquet")) and time.time() < deadline and process.poll() is None:
        time.sleep(0.1)
    workers = _descendants(process.pid)
    if how != "end":
        assert len(workers) >= 2, "the workers had not started"
        process.send_signal(getattr(signal, how))
    _, stderr = process.communicate(timeout=180)
    text = stderr.decode()
    time.sleep(10)  # the workers poll for their parent twice a second
    assert [pid for pid in workers if _alive(pid)] == [], f"left behind after {how}"
    if how == "SIGKILL":
        return  # nothing of the run's own is left to print; the resource tracker frees what the workers held
    assert process.returncode == (130 if how == "SIGINT" else 0), text[-2000:]
    assert "leaked" not in text and "Traceback" not in text, text[-2000:]
    assert _shared_memory_of(process.pid) == []


def _rewritten(path: Path, change) -> None:
    frame = pd.read_parquet(path)
    change(frame).to_parquet(path, index=False)


@pytest.mark.parametrize(
    "damage, reason",
    [
        (lambda path: _rewritten(path, lambda f: f.iloc[:0]), "it holds no repeats"),
        (lambda path: _rewritten(path, lambda f: f.drop(columns=["T2_Linf"])), "lacks the metric columns T2_Linf"),
        (lambda path: _rewritten(path, lambda f: f.assign(repeat=f["repeat"].astype(str))), "not integers"),
        (lambda path: _rewritten(path, lambda f: f.assign(config="{not json")), "config is not the JSON"),
        (lambda path: path.rename(path.with_name("pinn-greedy.parquet")), "whose file is bp1/pinn-greedy__"),
    ],
)
def test_every_store_reader_refuses_a_damaged_or_foreign_file_by_name(tmp_path, damage, reason):
    # runs crashed (IndexError on a zero-row file, KeyError on a missing metric), run merged NaN metrics into
    # old rows, and runs/sync/restamp read a renamed file as another experiment's
    store = ResultStore(tmp_path / "r")
    run_experiment(experiment(2), store)
    (path,) = (tmp_path / "r").rglob("*.parquet")
    damage(path)
    (target,) = (tmp_path / "r").rglob("*.parquet")
    for reader in (ResultStore.read_file, ResultStore.read_summary):  # the pandas reader and runs' pyarrow one
        with pytest.raises(StoreError, match=reason):
            reader(target)
    for command in (["runs"], ["sync", "--tracking-uri", f"sqlite:///{tmp_path / 'm.db'}"], ["restamp"]):
        arguments = [sys.executable, "-m", "suite.cli", *command, "--store", str(tmp_path / "r")]
        result = subprocess.run(arguments, cwd=tmp_path, env=environment(), capture_output=True, text=True, timeout=120)
        assert "Traceback" not in result.stderr and reason in result.stderr, (command, result.stderr[-1500:])


def test_a_folder_named_like_a_results_file_is_named_not_a_traceback(tmp_path):
    (tmp_path / "r" / "bp1" / "x.parquet").mkdir(parents=True)
    with pytest.raises(StoreError, match="is unreadable .*IsADirectoryError"):
        ResultStore.read_file(tmp_path / "r" / "bp1" / "x.parquet")


@pytest.mark.parametrize(
    "address, reason",
    [("notanaddress", "missing port number"), ("tcp://127.0.0.1:1", "Timed out trying to connect")],
)
def test_an_unusable_dask_scheduler_is_refused_before_work_and_tracking(tmp_path, address, reason):
    # it waited 30 s and raised OSError (or ValueError), leaving the MLflow parent run RUNNING
    command = [*RUN[:7], "pinn-single", "--backend", "dask", "--scheduler", address, "--store", str(tmp_path / "r"),
               "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}"]  # fmt: skip
    result = subprocess.run(command, cwd=tmp_path, env=environment(), capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert f"--scheduler {address}: no Dask scheduler answered" in result.stderr and reason in result.stderr
    assert not (tmp_path / "mlflow.db").exists() and not list(tmp_path.rglob("*.parquet"))


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_a_dask_scheduler_killed_mid_run_is_one_line_and_keeps_every_finished_chunk(tmp_path):
    # a real scheduler and two worker processes; the scheduler is SIGKILLed once the first chunk is stored.
    # It used to end in a traceback (and distributed's ~40-line reconnect log); and `--backend dask` without
    # --n-jobs ran every repeat in the client's own process (joblib runs n_jobs=1 sequentially), so no
    # cluster was ever used
    dask = str(Path(sys.executable).with_name("dask"))
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    scheduler = subprocess.Popen(
        [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    workers = subprocess.Popen(
        [dask, "worker", address, "--nthreads", "1", "--nworkers", "2", "--no-dashboard"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    store = tmp_path / "r"
    repeats = 8
    command = [*RUN[:-1], "--repeats", str(repeats), "--set", "max_iterations=150", "--chunk-size", "1",
               "--backend", "dask", "--scheduler", address, "--store", str(store), "--no-tracking"]  # fmt: skip
    try:
        run = subprocess.Popen(command, cwd=tmp_path, env=environment(), stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)  # fmt: skip
        deadline = time.monotonic() + 120
        while not list(store.rglob("*.parquet")) and run.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        os.killpg(scheduler.pid, signal.SIGKILL)
        scheduler.wait()
        _, err = run.communicate(timeout=120)
    finally:
        for process in (scheduler, workers):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert "Traceback" not in err and err.count("\n") <= 2, err[-3000:]
    kept = ResultStore.read_file(next(store.rglob("*.parquet")))
    done = Experiment.create(
        "bp1",
        "pinn-greedy",
        repeats,
        settings={"max_iterations": "150"},
        code_version=code_digest("bp1", "pinn-greedy"),
    )
    if run.returncode == 0:  # every chunk came back before the connection went: at most the one-line warning
        assert len(kept) == repeats
    else:
        assert run.returncode == 2 and "was lost mid-run" in err and "run again to resume" in err, err
        assert 1 <= len(kept) < repeats
    # the kept repeats are the ones a local run computes, and the rerun computes only the rest
    local = run_experiment(done, ResultStore(tmp_path / "local"))
    assert not computed_differences(kept, local.frame[local.frame["repeat"].isin(kept["repeat"])])
    resumed = run_experiment(done, ResultStore(store))
    assert resumed.computed == repeats - len(kept) and resumed.reused == len(kept)


def _unwritable_folders(tmp_path: Path) -> list[Path]:
    """Folders this process cannot write into: a chmod 555 one (root ignores the mode bits, so only for others)
    and a sysfs folder (the kernel refuses new files there to root too)."""
    folders = []
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o555)
        folders.append(locked)
    sysfs = Path("/sys/kernel")
    if sysfs.is_dir():
        try:
            (sysfs / "obsbench-probe").mkdir()
        except OSError:
            folders.append(sysfs)
        else:
            (sysfs / "obsbench-probe").rmdir()
    return folders


def test_an_unwritable_store_folder_is_refused_before_training_as_any_user(tmp_path, monkeypatch):
    # the probe used to be tested only through a plain file: as root a chmod'ed folder is writable, so the
    # unwritable case also runs against a kernel file system
    folders = _unwritable_folders(tmp_path)
    if not folders:
        pytest.skip("no folder here refuses this user's writes")
    trained = []
    monkeypatch.setattr("suite.runner.run_chunk", lambda *args, **kwargs: trained.append(1) or [])
    for folder in folders:
        with pytest.raises(StoreError, match=r"cannot write results into .*; choose a writable --store"):
            run_experiment(experiment(2), ResultStore(folder / "results"))
    assert not trained
    result = subprocess.run(
        [*RUN, "--repeats", "1", "--store", str(folders[-1] / "results")],
        cwd=tmp_path, env=environment(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "cannot write results into" in result.stderr and "choose a writable --store" in result.stderr


def test_an_empty_store_an_initial_state_outside_the_domain_and_json_nan_are_handled(tmp_path, capsys, monkeypatch):
    # `--store ""` wrote into the current folder; an observer start outside the domain was taken silently; the
    # JSON of a repeat with NaN metrics printed NaN, which no JSON parser takes
    import json

    from suite import cli

    with pytest.raises(SystemExit) as raised:
        cli.main(["run", "--problem", "bp1", "--solver", "pinn-greedy", "--store", "", "--no-tracking"])
    assert raised.value.code == 2 and "--store: expected a folder path, got an empty string" in capsys.readouterr().err
    observe = ["observe", "--problem", "bp1", "--solver", "power-series", "--steps", "3", "--grid", "0",
               "--out", str(tmp_path / "x.csv")]  # fmt: skip
    assert cli.main([*observe, "--initial-state", "0.2,-0.1"]) == 2
    assert "lies outside the domain [-0.495, 0]^2" in capsys.readouterr().err and not (tmp_path / "x.csv").exists()
    assert cli.main([*observe, "--initial-state", "0.2,-0.1", "--outside-domain"]) == 0
    capsys.readouterr()
    # a repeat that failed: its metrics are NaN
    from solvers.base import Solution, Status
    from solvers.power_series import PowerSeriesSolver

    failed = [Solution(seed=0, status=Status.FAILED, message="injected", stats={"loss": float("inf")})]
    monkeypatch.setattr(PowerSeriesSolver, "solve", lambda self, problem, seeds: failed)
    assert cli.main(["solve", "--problem", "bp1", "--solver", "power-series", "--json"]) == 0
    text = capsys.readouterr().out
    payload = json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in the JSON"))
    assert payload["summary"]["T1_Linf"]["median"] is None and payload["records"][0]["loss"] is None
    assert "NaN" not in text and "Infinity" not in text


def test_a_yaml_list_in_a_profile_setting_is_the_comma_separated_text_the_solvers_take(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text(
        "pipeline_profiles: [mine]\nprofiles:\n  mine:\n    problems: [bp1]\n    solvers:\n"
        "      pinn-single: {repeats: 1, settings: {widths: [10, 10]}, per_problem: {bp1: {widths: [4, 3, 2]}}}\n"
    )
    profile = pipeline.load_profile(params, "mine")
    assert dict(pipeline.experiment_for(profile, "bp1", "pinn-single").settings)["widths"] == "4,3,2"


@pytest.mark.parametrize(
    "uri, message",
    [
        ("sqlite:////nonexistent-obsbench/dir/x.db", "the folder /nonexistent-obsbench/dir does not exist"),
        ("file:///nonexistent-obsbench/dir/mlruns", "the folder /nonexistent-obsbench/dir does not exist"),
        ("file://{file}", "is a file; a file: store is a folder"),
        ("sqlite:///{folder}", "is a folder, not a database file"),
    ],
)
def test_a_tracking_uri_to_a_path_that_cannot_be_meant_is_refused_before_any_work(tmp_path, uri, message):
    # `--tracking-uri sqlite:////nonexistent/dir/x.db` made /nonexistent/dir/ (as root) without a word
    (tmp_path / "plain").write_text("not a store")
    uri = uri.format(file=tmp_path / "plain", folder=tmp_path)
    store = tmp_path / "r"
    command = [sys.executable, "-m", "suite.cli", "run", "--problem", "bp1", "--solver", "power-series", "--store",
               str(store), "--tracking-uri", uri]  # fmt: skip
    result = subprocess.run(command, cwd=tmp_path, env=environment(), capture_output=True, text=True, timeout=300)
    assert result.returncode == 2 and f"--tracking-uri {uri}: " in result.stderr and message in result.stderr
    assert "Traceback" not in result.stderr
    assert not Path("/nonexistent-obsbench").exists() and not store.exists()


def test_a_folder_that_shadows_obsbench_packages_is_named_in_one_sentence(tmp_path):
    # a `problems/` folder on PYTHONPATH made every command die with an ImportError traceback
    (tmp_path / "problems").mkdir()
    (tmp_path / "problems" / "__init__.py").write_text("")
    result = subprocess.run([sys.executable, "-m", "suite.cli", "problems"], cwd=tmp_path,
                            env={**os.environ, "PYTHONPATH": str(tmp_path)}, capture_output=True, text=True,
                            timeout=300)  # fmt: skip
    assert result.returncode == 2 and "Traceback" not in result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith(f"obsbench: error: {tmp_path / 'problems'} shadows obsbench's problems package (")


def test_a_plugin_that_raises_keyboard_interrupt_is_contained_but_the_users_ctrl_c_is_not():
    from suite.core.registry import PluginLoadError, _contained

    def raises_itself():
        raise KeyboardInterrupt("from the plug-in")

    with pytest.raises(PluginLoadError, match="KeyboardInterrupt: from the plug-in"):
        _contained(raises_itself)
    with pytest.raises(PluginLoadError, match="SystemExit: 3"):
        _contained(lambda: sys.exit(3))

    def pressed_during_import():
        os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C delivers, while the plug-in imports
        time.sleep(5)

    with pytest.raises(KeyboardInterrupt):
        _contained(pressed_during_import)


def test_the_pyarrow_summary_lists_every_committed_store_as_the_pandas_reader_does(monkeypatch):
    # obsbench runs reads each file with pyarrow alone (no pandas: start-up); it must agree with read_file, the
    # reader every other command uses, on what it shows: label, repeats, failed repeats, median Linf(T1)
    from solvers.base import USABLE_STATUSES

    monkeypatch.setenv("OBSBENCH_PLUGINS", str(ROOT / "examples"))
    paths = sorted((ROOT / "results").rglob("*.parquet"))
    assert len(paths) >= 30  # every profile and study (36 files when written)
    for path in paths:
        frame = ResultStore.read_file(path)
        summary = ResultStore.read_summary(path)
        usable = frame[frame["status"].isin(USABLE_STATUSES)]
        expected = usable["T1_Linf"].median() if len(usable) else float("nan")
        assert (summary.label, summary.repeats, summary.failed) == (frame["label"].iloc[0], len(frame),
                                                                    len(frame) - len(usable)), path  # fmt: skip
        assert summary.median_T1_Linf == expected or (math.isnan(expected) and math.isnan(summary.median_T1_Linf))


@pytest.mark.parametrize("damage", ["truncate", "garble", "inside"])
def test_the_summary_refuses_a_damaged_file_as_read_file_does(tmp_path, damage):
    store = ResultStore(tmp_path / "results")
    run_experiment(experiment(2), store)
    path = store.path(experiment(2))
    path.write_bytes(damaged_copy(path.read_bytes(), damage))
    with pytest.raises(StoreError) as by_frame:
        ResultStore.read_file(path)
    with pytest.raises(StoreError) as by_summary:
        ResultStore.read_summary(path)
    assert str(by_summary.value) == str(by_frame.value) and "move it aside" in str(by_summary.value)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="counts processes through Linux's /proc")
def test_a_killed_run_leaves_no_worker_within_5_s_on_a_busy_machine(tmp_path):
    # with the load average at 9-12 on 2 cores, the workers' parent-watch threads took 12-15 s to notice a
    # SIGKILLed parent; the kernel's parent-death signal does not wait for a busy scheduler
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(8)]
    try:
        store = tmp_path / "r"
        command = [*RUN, "--repeats", "40", "--n-jobs", "2", "--chunk-size", "2", "--set", "max_iterations=100",
                   "--store", str(store)]  # fmt: skip
        process = subprocess.Popen(command, cwd=tmp_path, env=environment(), stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL)  # fmt: skip
        deadline = time.time() + 300
        while not list(store.rglob("*.parquet")) and time.time() < deadline and process.poll() is None:
            time.sleep(0.1)
        workers = _descendants(process.pid)
        assert len(workers) >= 2, "the workers had not started"
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=60)
        killed = time.time()
        while [pid for pid in workers if _alive(pid)] and time.time() < killed + 5:
            time.sleep(0.1)
        assert [pid for pid in workers if _alive(pid)] == [], "left behind 5 s after the SIGKILL"
    finally:
        for hog in busy:
            hog.kill()
            hog.wait()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_worker_holding_the_gil_still_dies_with_its_parent():
    # a worker inside a long call that holds the GIL (a compiled kernel; here a backtracking regular expression)
    # starves its parent-watch thread: only the kernel's parent-death signal ends it once the parent is gone
    worker = (
        "from suite.runner import _worker_setup; _worker_setup(); import re, sys; print('ready', flush=True); "
        "re.match(r'(a*)*b', 'a' * 40)"
    )
    parent = (
        "import subprocess, sys, time\n"
        f"child = subprocess.Popen([sys.executable, '-c', {worker!r}], stdout=subprocess.PIPE, text=True)\n"
        "child.stdout.readline()\n"
        "print(child.pid, flush=True)\n"
        "time.sleep(600)\n"
    )
    process = subprocess.Popen([sys.executable, "-c", parent], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    child = int(process.stdout.readline())
    try:
        time.sleep(0.5)  # inside the regular expression
        assert _alive(child)
        process.kill()
        process.wait(timeout=30)
        killed = time.time()
        while _alive(child) and time.time() < killed + 3:
            time.sleep(0.05)
        assert not _alive(child), "the worker outlived its parent by 3 s"
    finally:
        if _alive(child):
            os.kill(child, signal.SIGKILL)
        process.stdout.close()
