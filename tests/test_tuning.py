"""``obsbench tune`` (suite/tuning.py): seeded, resumable, CPU-capped Optuna studies on a validation score that
never reads the test grid; declared search spaces checked by name."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar

import numpy as np
import optuna
import pytest

from problems import problem_registry
from solvers.linear_collocation import PolynomialCollocation
from suite.core.errors import ConfigError
from suite.core.grids import evaluation_grid
from suite.core.search import Tunable, check_space
from suite.tuning import TuneSpec, tune, validation_grid

# collocation-poly on bp1: deterministic and cheap (a few ms a trial), so a study's values are exact functions of
# its settings and the sequence of trials can be compared between runs
SPEC = TuneSpec("bp1", "collocation-poly", budget=1.5, seed=3, trial_repeats=1)


def _trials(store):
    storage = f"sqlite:///{(store / 'tuning.db').resolve()}"
    study = optuna.load_study(study_name=SPEC.study_name, storage=storage)
    return [(t.number, t.user_attrs.get("settings"), t.value, t.state) for t in study.get_trials()]


def test_the_same_seed_gives_the_same_trials_and_a_resumed_study_repeats_none(tmp_path):
    one = tune(SPEC, tmp_path / "one", track=False)
    two = tune(SPEC, tmp_path / "two", track=False)
    a, b = _trials(tmp_path / "one"), _trials(tmp_path / "two")
    # a budget of CPU seconds ends after a number of trials that depends on the machine's speed: the trials both
    # runs made are the same settings with the same values
    common = min(len(a), len(b))
    assert common >= 5 and one.best == two.best or common < max(len(a), len(b))
    assert [t[1:] for t in a[:common]] == [t[1:] for t in b[:common]]
    assert a[0][1] == {"degree": "5", "train_points": "15", "train_grid": "equispaced"}  # the defaults come first
    # resuming with a larger budget adds trials numbered on, none repeating an earlier one's settings unless it
    # is marked as its duplicate (its value taken at no cost)
    resumed = tune(dataclasses.replace(SPEC, budget=2 * SPEC.budget), tmp_path / "one", track=False)
    after = _trials(tmp_path / "one")
    assert resumed.trials > one.trials and [t[0] for t in after] == list(range(len(after)))
    assert after[: len(a)] == a
    storage = f"sqlite:///{(tmp_path / 'one' / 'tuning.db').resolve()}"
    study = optuna.load_study(study_name=SPEC.study_name, storage=storage)
    finished = optuna.trial.TrialState.COMPLETE  # a trial stopped at the budget's end may run again with more
    fresh = [t.user_attrs["settings"] for t in study.get_trials() if "duplicate_of" not in t.user_attrs and
             t.state == finished]  # fmt: skip
    assert len(fresh) == len({json.dumps(settings, sort_keys=True) for settings in fresh})
    assert resumed.cpu_seconds >= one.cpu_seconds and math.isfinite(resumed.score)


def test_an_interrupted_trial_is_marked_failed_and_not_run_again(tmp_path):
    store = tmp_path / "study"
    store.mkdir()
    storage = f"sqlite:///{(store / 'tuning.db').resolve()}"
    study = optuna.create_study(study_name=SPEC.study_name, storage=storage)
    study.ask()  # a trial left running, as by a run killed mid-trial
    result = tune(SPEC, store, track=False)
    trials = _trials(store)
    assert trials[0][3] == optuna.trial.TrialState.FAIL  # the interrupted one, not retried
    assert len(trials) == result.trials and all(t[3] != optuna.trial.TrialState.RUNNING for t in trials)


def test_tuning_never_reads_the_test_grid(tmp_path, monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("the tuning read the test grid")

    for module in ("suite.core.grids", "suite.evaluation", "suite.tuning"):
        monkeypatch.setattr(f"{module}.evaluation_grid", forbidden, raising=False)
    monkeypatch.setattr("suite.evaluation.score", forbidden)
    store = tmp_path / "study"
    result = tune(SPEC, store, track=False)
    storage = f"sqlite:///{(store / 'tuning.db').resolve()}"
    failures = [t.user_attrs.get("failure") for t in optuna.load_study(study_name=SPEC.study_name,
                                                                       storage=storage).get_trials()]  # fmt: skip
    # a trial stopped at the budget's end is a failure of its own kind; none may be the forbidden read
    assert math.isfinite(result.score) and not any("test grid" in (failure or "") for failure in failures), failures


@pytest.mark.parametrize("name", sorted(problem_registry()))
def test_the_validation_grid_shares_no_point_with_the_test_grid(name):
    box = problem_registry()[name].box
    validation, test = validation_grid(box), evaluation_grid(box)
    # both are tensor grids, so they share a point only if they share a node on every axis: on each axis here the
    # nearest nodes differ by more than a thousandth of a test cell, so no point is scored twice
    for axis in range(box.n):
        nodes, test_nodes = np.unique(validation[:, axis]), np.unique(test[:, axis])
        nearest = np.min(np.abs(nodes[:, None] - test_nodes[None, :]))
        assert nearest > 1e-3 * float(box.widths[axis]) / 20


def test_a_trial_is_stopped_at_the_budget_left(tmp_path):
    # its first trial (4 candidate 2x12x12x2 networks on 20^2 points through 19 stages of at least 10 iterations
    # each) takes several seconds: the child is stopped by its CPU cap of 1 s
    base = {"widths": "12,12", "train_points": "20", "candidates": "4", "choose_after": "19"}
    spec = TuneSpec("bp2", "pinn-greedy", budget=1.0, trial_repeats=1, base=base)
    result = tune(spec, tmp_path / "capped", track=False)
    assert result.trials == 1 and not result.best
    assert result.cpu_seconds <= 3.0  # the cap in whole seconds (1) plus the child's exit


@dataclass(frozen=True)
class _BadRange(PolynomialCollocation):
    name: ClassVar[str] = "bad-range"
    search_space: ClassVar = MappingProxyType({"degree": Tunable(9, 3, integer=True)})


@pytest.mark.parametrize(
    ("space", "message"),
    [
        ({"degree": Tunable(9, 3, integer=True)}, r"search_space\['degree'\]: its range needs low < high"),
        ({"regularization": Tunable(0.0, 1.0, log=True)}, r"'regularization'\]: a log-scale range needs low > 0"),
        ({"degre": Tunable(2, 5)}, r"search_space names 'degre', not one of its settings"),
        ({"train_grid": Tunable(choices=("lobatto", "lobatto"))}, r"'train_grid'\]: its choices repeat"),
        ({}, r"declares no search space"),
    ],
)
def test_a_bad_search_space_is_refused_by_name(space, message):
    options = {"degree", "train_points", "train_grid", "regularization"}
    with pytest.raises(ConfigError, match=message):
        check_space("collocation-poly", space, options)


def test_a_registered_solver_with_a_bad_space_is_refused_before_any_trial(tmp_path, monkeypatch):
    spec = TuneSpec("bp1", "collocation-poly", budget=1.0)
    monkeypatch.setattr(PolynomialCollocation, "search_space", _BadRange.search_space)
    with pytest.raises(ConfigError, match=r"search_space\['degree'\]: its range needs low < high"):
        tune(spec, tmp_path / "never", track=False)
    assert not (tmp_path / "never").exists()


def test_every_built_in_search_space_is_valid():
    from solvers import solver_registry
    from suite.core import config

    for name, cls in solver_registry().items():
        if cls.search_space:
            check_space(name, cls.search_space, set(config.field_names(cls)) - set(cls.unused_settings))


def _study(store, spec):
    storage = f"sqlite:///{(store / 'tuning.db').resolve()}"
    return optuna.load_study(study_name=spec.study_name, storage=storage)


def test_a_trial_above_the_median_of_the_earlier_ones_is_pruned_after_its_first_repeat(tmp_path):
    from suite.tuning import PRUNE_AFTER

    # collocation-poly is deterministic, so both repeats of a trial score alike: its value after the first repeat
    # is its final value, and the median rule prunes exactly the trials worse than the earlier trials' median
    spec = dataclasses.replace(SPEC, trial_repeats=2, budget=3.0)
    tune(spec, tmp_path / "pruned", track=False)
    trials = _study(tmp_path / "pruned", spec).get_trials()
    pruned = [t for t in trials if t.state == optuna.trial.TrialState.PRUNED]
    assert pruned, [t.state for t in trials]
    Complete = optuna.trial.TrialState.COMPLETE
    for trial in trials:
        earlier = [t for t in trials[: trial.number] if t.state in (Complete, optuna.trial.TrialState.PRUNED)]
        started = sum(t.state == Complete for t in earlier) >= PRUNE_AFTER
        if trial.state == optuna.trial.TrialState.PRUNED:
            # one repeat run, its value above the median of the earlier trials' first values
            assert started and list(trial.intermediate_values) == [0]
            median = float(np.median([t.intermediate_values[0] for t in earlier if 0 in t.intermediate_values]))
            assert trial.intermediate_values[0] > median
        elif trial.state == Complete and "duplicate_of" not in trial.user_attrs:
            assert sorted(trial.intermediate_values) == [0, 1]  # both repeats reported


def test_trials_run_in_parallel_batches_on_a_dask_cluster_as_they_do_here(tmp_path):
    from dask.distributed import Client, LocalCluster

    spec = dataclasses.replace(SPEC, parallel=2)
    here = tune(spec, tmp_path / "here", track=False)
    with LocalCluster(
        n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None, processes=True
    ) as cluster, Client(cluster.scheduler_address) as client:  # fmt: skip
        there = tune(spec, tmp_path / "there", track=False, client=client)
        executed = client.run(lambda dask_worker: dask_worker.state.executed_count)
    a = [(t.user_attrs.get("settings"), t.value, t.state) for t in _study(tmp_path / "here", spec).get_trials()]
    b = [(t.user_attrs.get("settings"), t.value, t.state) for t in _study(tmp_path / "there", spec).get_trials()]
    # the budget's end depends on the machine's speed: the trials both made are the same, with the same values
    common = min(len(a), len(b))
    assert common >= 4 and a[:common] == b[:common]
    assert sum(executed.values()) >= 2 and here.trials >= 4 and there.trials >= 4


def test_a_stored_study_is_logged_to_mlflow_once(tmp_path):
    from mlflow.tracking import MlflowClient

    from suite.tuning import log_study

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    result = tune(SPEC, tmp_path / "study", track=False)
    logged = log_study(SPEC, tmp_path / "study", uri)
    again = log_study(SPEC, tmp_path / "study", uri)  # the pipeline's next run: nothing twice
    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name("obsbench/bp1 · tuning")
    runs = client.search_runs([experiment.experiment_id], max_results=1000)
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    duplicates = sum("duplicate_of" in t.user_attrs for t in _study(tmp_path / "study", SPEC).get_trials())
    assert logged == result.trials - duplicates and again == 0
    assert len(parents) == 1 and len(children) == logged
    assert parents[0].data.metrics["best_validation_score"] == pytest.approx(result.score, rel=0, abs=0)


def test_a_study_that_ended_exhausted_adds_no_trial_when_resumed(tmp_path):
    # a one-setting space (the power series' order) is searched long before its budget is spent; every resume
    # (each rerun of the pipeline's tune stage) once proposed EXHAUSTED more duplicates and ran what was new
    spec = TuneSpec("bp1", "power-series", budget=30.0, seed=1, trial_repeats=1)
    first = tune(spec, tmp_path / "exhausted", track=False)
    again = tune(spec, tmp_path / "exhausted", track=False)
    assert first.trials < 200 and again.trials == first.trials
    assert again.best == first.best and again.cpu_seconds == first.cpu_seconds
