"""The committed stores and reports of params.yaml's pipeline profiles: complete, made by today's code, and
equal to what the code makes from them, so a fresh clone regenerates every report without retraining."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from suite.pipeline import (
    ProfileResults,
    experiment_for,
    load_profile,
    pipeline_profiles,
    stage_tables,
    store_for,
)
from suite.run_options import RunOptions
from suite.runner import run_experiment
from suite.store import LOSS_CURVE, ResultStore, computed_differences

ROOT = Path(__file__).resolve().parents[1]
PROFILES = pipeline_profiles()
RETRAINED_REPEATS = 2  # per experiment of the default profile's first problem: about 10 s on one core


def _git_tracked(folder: Path) -> set[str] | None:
    listed = subprocess.run(["git", "ls-files", "-z", str(folder)], cwd=ROOT, capture_output=True)
    if listed.returncode != 0:
        return None  # not a git checkout (an exported tarball): nothing to check
    return set(filter(None, listed.stdout.decode().split("\0")))


def assert_same_files(made: Path, committed: Path, remedy: str) -> None:
    """The folder ``made`` holds the files ``committed`` holds, byte for byte; ``remedy``: the command that
    regenerates them."""
    names = sorted(str(path.relative_to(made)) for path in made.rglob("*") if path.is_file())
    assert names == sorted(str(path.relative_to(committed)) for path in committed.rglob("*") if path.is_file())
    for file_name in names:
        assert (made / file_name).read_bytes() == (committed / file_name).read_bytes(), (
            f"{committed / file_name} differs from what the code makes: `{remedy}` and commit"
        )


def test_every_pipeline_profile_runs_its_experiments_in_one_dvc_stage_that_reruns_on_their_settings():
    # one stage per profile runs all its experiments (suite/pipeline/experiment_stage.py); it must rerun when the
    # profile's problems or solvers change, and write where the downstream stages and the tests read
    stage = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]["experiments"]
    assert stage["matrix"] == {"profile": "${pipeline_profiles}"}
    assert stage["cmd"] == "bash scripts/pipeline-stage experiment --profile ${item.profile}"
    assert set(stage["params"]) == {"profiles.${item.profile}.problems", "profiles.${item.profile}.solvers"}
    (out,) = stage["outs"]
    assert out == {"results/${item.profile}": {"cache": False, "persist": True}}
    for name in PROFILES:
        assert load_profile(name=name).results == ROOT / "results" / name


@pytest.mark.parametrize("name", PROFILES)
def test_the_committed_stores_are_complete_current_and_tracked(name):
    profile = load_profile(name=name)
    tracked = _git_tracked(profile.results)
    for problem in profile.problems:
        for solver in profile.solvers:
            experiment = experiment_for(profile, problem, solver)
            path = store_for(name, problem, solver).path(experiment)
            assert path.exists(), f"{path}: missing; `dvc repro experiments@{name}` makes it"
            frame = ResultStore.read_file(path)
            assert set(frame["fingerprint"]) == {experiment.fingerprint}, (
                f"{path} was made by other code or settings: `obsbench restamp --store {profile.results} --check 2` "
                "if no number changed, else recompute it"
            )
            assert sorted(frame["repeat"].astype(int)) == list(range(experiment.repeats)), path
            if tracked is not None:
                assert str(path.relative_to(ROOT)) in tracked, f"{path} is not committed (git add it)"


@pytest.mark.parametrize("name", PROFILES)
def test_the_committed_tables_and_metrics_are_what_the_code_makes_from_the_committed_stores(name, tmp_path):
    profile = load_profile(name=name)
    beside = load_profile(name=profile.beside) if profile.beside else None
    stage_tables(profile, tmp_path / "tables", tmp_path / "metrics", profile.reports / "observer", beside)
    assert_same_files(tmp_path / "tables", profile.reports / "tables", f"dvc repro tables@{name}")
    assert_same_files(tmp_path / "metrics", profile.reports / "metrics", f"dvc repro tables@{name}")


def test_a_retrained_store_equals_the_committed_one_bit_for_bit(tmp_path):
    # retraining the first repeats of every experiment of the default profile's first problem gives the
    # committed rows exactly: every column but the measured training time, every parameter bit
    profile = load_profile()
    results = ProfileResults(profile)
    problem = profile.problems[0]
    for solver in profile.solvers:
        experiment = experiment_for(profile, problem, solver)
        experiment = experiment.with_repeats(min(RETRAINED_REPEATS, experiment.repeats))
        fresh = run_experiment(experiment, ResultStore(tmp_path / solver), RunOptions(n_jobs=1)).frame
        fresh = fresh.sort_values("repeat").reset_index(drop=True)
        committed = results.frame(problem, solver).iloc[: experiment.repeats]
        assert computed_differences(fresh, committed) == [], solver


def test_the_store_comparison_finds_a_changed_number_and_a_changed_parameter_bit(tmp_path):
    # the check the retraining test and scripts/reproduce.sh rely on must be able to fail
    frame = ProfileResults(load_profile()).frame(load_profile().problems[0], "pinn-greedy").iloc[:3]
    assert computed_differences(frame.copy(), frame) == []
    changed = frame.copy()
    changed["wall_time_s"] = changed["wall_time_s"] * 2  # measured: not a difference
    assert computed_differences(changed, frame) == []
    changed["T1_Linf"] = changed["T1_Linf"].where(changed["repeat"] != 1, np.nextafter(changed["T1_Linf"], 1))
    theta = np.array(changed["parameters"].iloc[2], copy=True)
    theta[0] = np.nextafter(theta[0], np.inf)
    changed["parameters"] = [changed["parameters"].iloc[0], changed["parameters"].iloc[1], theta]
    assert computed_differences(changed, frame) == ["column T1_Linf", "parameters of repeat 2"]
    # the loss curve, added later, counts only where both stores have it (older stores, or rows of a store
    # resumed across that change, have none); where both do, it must agree
    older = frame.drop(columns=[LOSS_CURVE])
    resumed = frame.assign(**{LOSS_CURVE: [None, *frame[LOSS_CURVE].iloc[1:]]})
    assert computed_differences(frame, older) == [] and computed_differences(resumed, frame) == []
    other = frame.assign(**{LOSS_CURVE: [frame[LOSS_CURVE].iloc[1], *frame[LOSS_CURVE].iloc[1:]]})
    assert computed_differences(other, frame) == [f"column {LOSS_CURVE}"]


def test_the_fast_profile_meets_the_accuracy_goal_in_every_cell_of_the_papers_tables():
    # issue 15's goal 3, from the committed stores: every median >= 10x below the paper's and every 95th
    # percentile below the paper's median, in each PINN cell (entire domain, greedy, greedy uncertainty)
    import importlib.util

    spec = importlib.util.spec_from_file_location("accuracy_goal", ROOT / "benchmarks" / "accuracy_goal.py")
    accuracy_goal = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(accuracy_goal)
    rows = accuracy_goal.cells("fast")
    assert len(rows) == 72  # 2 problems x (6 entire-domain + 6 greedy + 4 x 6 uncertainty) cells
    assert accuracy_goal.SPEEDUP == 10
    misses = [row for row in rows if accuracy_goal.missed(row)]
    assert not misses, misses
