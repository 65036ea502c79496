"""The committed stores and reports of params.yaml's pipeline profiles: complete, made by today's code, and
equal to what the code makes from them, so a fresh clone regenerates every report without retraining."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from suite import reporting
from suite.core.errors import ConfigError
from suite.pipeline import (
    ProfileResults,
    experiment_for,
    load_profile,
    pipeline_profiles,
    stage_tables,
    store_for,
)
from suite.pipeline.profiles import results_folder
from suite.provenance import numeric_platform
from suite.run_options import RunOptions
from suite.runner import run_experiment
from suite.store import (
    LOSS_CURVE,
    PLATFORM,
    ResultStore,
    computed_differences,
    platforms,
    reproduction_differences,
)

ROOT = Path(__file__).resolve().parents[1]
PROFILES = pipeline_profiles()
RETRAINED_REPEATS = 2  # per experiment of the default profile's first problem: about 10 s on one core


def _git_tracked(folder: Path) -> set[str] | None:
    listed = subprocess.run(["git", "ls-files", "-z", str(folder)], cwd=ROOT, capture_output=True)
    if listed.returncode != 0:
        return None  # not a git checkout (an exported tarball): nothing to check
    return set(filter(None, listed.stdout.decode().split("\0")))


# The tables stage computes one table itself instead of reading stores: the power series' errors at orders 2-12.
# Its bp1 T2 entries are round-off (bp1's T2 = x2 exactly), amplified by the high-order coefficient solves, so
# they differ between CPUs (order 12, T2 L1: 2.61e-5 on the machine that made the table before 2026-12-18, 2.13e-5
# on an AMD EPYC with AVX2; every entry above 1e-4 agreed to all printed digits). Rows of that table may differ in
# such entries only.
ORDERS_TABLE_FILES = ("power_series_orders.tex", "tables.md")
ORDERS_ROW = re.compile(r"^\|? ?[A-Za-z]\w* (\||&) \d+ (\||&) ")  # "bp1 & 12 & ..." or "| bp1 | 12 | ..."
NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?")
ROUNDOFF_NORM = 1e-4


def _rows_agree_but_for_roundoff(made: str, committed: str) -> bool:
    if not (ORDERS_ROW.match(made) and ORDERS_ROW.match(committed)):
        return False
    if NUMBER.sub("#", made) != NUMBER.sub("#", committed):
        return False
    pairs = zip(NUMBER.findall(made), NUMBER.findall(committed))
    return all(a == b or max(abs(float(a)), abs(float(b))) < ROUNDOFF_NORM for a, b in pairs)


def assert_same_files(made: Path, committed: Path, remedy: str) -> None:
    """The folder ``made`` holds the files ``committed`` holds, byte for byte (the power-series orders table:
    but for round-off-level entries, see ORDERS_TABLE_FILES); ``remedy``: the command that regenerates them."""
    names = sorted(str(path.relative_to(made)) for path in made.rglob("*") if path.is_file())
    assert names == sorted(str(path.relative_to(committed)) for path in committed.rglob("*") if path.is_file())
    for file_name in names:
        new, old = (made / file_name).read_bytes(), (committed / file_name).read_bytes()
        if new != old and Path(file_name).name in ORDERS_TABLE_FILES:
            new_lines, old_lines = new.decode().splitlines(), old.decode().splitlines()
            if len(new_lines) == len(old_lines) and all(
                a == b or _rows_agree_but_for_roundoff(a, b) for a, b in zip(new_lines, old_lines)
            ):
                continue
        assert new == old, f"{committed / file_name} differs from what the code makes: `{remedy}` and commit"


def test_the_orders_table_comparison_allows_only_roundoff_level_entries_to_differ():
    committed = "bp1 & 12 & 13.8 & 3.01 & 1.49 & 2.61e-05 & 3.90e-06 & 1.16e-06 \\\\"
    assert _rows_agree_but_for_roundoff(
        "bp1 & 12 & 13.8 & 3.01 & 1.49 & 2.13e-05 & 3.19e-06 & 9.46e-07 \\\\", committed
    )
    assert not _rows_agree_but_for_roundoff(
        "bp1 & 12 & 13.9 & 3.01 & 1.49 & 2.61e-05 & 3.90e-06 & 1.16e-06 \\\\", committed
    )
    assert not _rows_agree_but_for_roundoff(
        "bp1 & 12 & 13.8 & 3.01 & 1.49 & 2.61e-04 & 3.90e-06 & 1.16e-06 \\\\", committed
    )
    assert not _rows_agree_but_for_roundoff(
        "bp1 & 10 & 13.8 & 3.01 & 1.49 & 2.61e-05 & 3.90e-06 & 1.16e-06 \\\\", committed
    )
    assert not _rows_agree_but_for_roundoff("\\caption{x 2.1e-05}", "\\caption{x 2.6e-05}")  # not a table row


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


def test_a_retrained_store_equals_the_committed_one_bit_for_bit_on_its_platform(tmp_path):
    # retraining the first repeats of every experiment of the default profile's first problem gives the
    # committed rows exactly (every column but the measured training time, every parameter bit) where they were
    # made on this machine's numeric platform; rows made on another CPU must show the same seeds, statuses and
    # first LM iterations (suite.store.reproduction_differences; its own test below shows both checks can fail)
    profile = load_profile()
    results = ProfileResults(profile)
    problem = profile.problems[0]
    for solver in profile.solvers:
        experiment = experiment_for(profile, problem, solver)
        experiment = experiment.with_repeats(min(RETRAINED_REPEATS, experiment.repeats))
        fresh = run_experiment(experiment, ResultStore(tmp_path / solver), RunOptions(n_jobs=1)).frame
        fresh = fresh.sort_values("repeat").reset_index(drop=True)
        committed = results.frame(problem, solver).iloc[: experiment.repeats]
        differences, how = reproduction_differences(fresh, committed)
        assert differences == [], f"{solver}, compared {how}"
        assert all(platform == numeric_platform() for platform in platforms(fresh))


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


def test_a_store_of_another_platform_is_compared_on_what_holds_across_platforms():
    frame = ProfileResults(load_profile()).frame(load_profile().problems[0], "pinn-greedy").iloc[:3]
    here = frame.assign(**{PLATFORM: numeric_platform()})
    elsewhere = frame.assign(**{PLATFORM: "x86_64 other-cpu AVX512 torch-0"})
    drifted = here.copy()  # the end of each trajectory drifted by round-off growth, as between two CPUs
    drifted["T1_Linf"] = drifted["T1_Linf"] * (1 + 1e-3)
    drifted["parameters"] = [np.asarray(theta) * (1 + 1e-9) for theta in drifted["parameters"]]
    assert reproduction_differences(here, here) == ([], "bit for bit")
    differences, how = reproduction_differences(drifted, elsewhere)
    assert differences == [] and how.startswith("across platforms (stored on x86_64 other-cpu AVX512 torch-0")
    assert reproduction_differences(drifted, here)[0] == [  # on one platform the same drift is a difference
        "column T1_Linf", "parameters of repeat 0", "parameters of repeat 1", "parameters of repeat 2"]  # fmt: skip
    unrecorded = frame.drop(columns=[PLATFORM], errors="ignore")  # a store written before the platform column
    assert reproduction_differences(drifted, unrecorded)[0] == []  # a store of no recorded platform: as another one
    # what must hold across platforms can fail: a first-iteration loss, a seed
    curves = list(drifted[LOSS_CURVE])
    first = json.loads(curves[1])
    first[1][2] = first[1][2] * (1 + 1e-3)  # stage 1's loss after its first iteration
    curves[1] = json.dumps(first)
    broken = drifted.assign(**{LOSS_CURVE: curves})
    (found,), _ = reproduction_differences(broken, elsewhere)
    assert found.startswith("first iterations' losses of repeat 1")
    reseeded = drifted.assign(seed=drifted["seed"] + 1)
    assert "column seed" in reproduction_differences(reseeded, elsewhere)[0]
    series = ProfileResults(load_profile()).frame(load_profile().problems[0], "power-series")
    moved = series.assign(T1_Linf=series["T1_Linf"] * (1 + 1e-5), **{PLATFORM: numeric_platform()})
    assert reproduction_differences(moved, series.assign(**{PLATFORM: "elsewhere"}))[0] == ["error norms of repeat 0"]


def _benchmark(name: str):
    """A case of benchmarks/ as a module (the folder beside the package, imported from the checkout's root)."""
    import importlib
    import sys

    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    return importlib.import_module(f"benchmarks.{name}")


def test_the_fast_profile_meets_the_accuracy_goal_in_every_cell_of_the_papers_tables():
    # issue 15's goal 3, from the committed stores: every median >= 10x below the paper's and every 95th
    # percentile below the paper's median, in each PINN cell (entire domain, greedy, greedy uncertainty)
    accuracy_goal = _benchmark("accuracy_goal")
    rows = accuracy_goal.cells("fast")
    assert len(rows) == 72  # 2 problems x (6 entire-domain + 6 greedy + 4 x 6 uncertainty) cells
    assert accuracy_goal.SPEEDUP == 10
    misses = [row for row in rows if accuracy_goal.missed(row)]
    assert not misses, misses


def test_an_accuracy_goal_trial_judges_its_own_repeats_and_leaves_the_profiles_stores_alone(tmp_path):
    # `accuracy_goal.py --trial PROBLEM/SOLVER KEY=VALUE`: would a cheaper setting still meet the goal? The trial's
    # repeats (the profile's seeds) go to a scratch store and replace the stored ones in that experiment's cells
    accuracy_goal = _benchmark("accuracy_goal")
    with pytest.raises(ConfigError, match=r"--trial 'bp9/pinn-single': not an experiment of profile 'quick'"):
        accuracy_goal.trial_experiment("quick", "bp9/pinn-single", ["max_iterations=3"])
    with pytest.raises(ConfigError, match=r"--trial 'bp1/pinn-single': give the changed settings as KEY=VALUE"):
        accuracy_goal.trial_experiment("quick", "bp1/pinn-single", ["max_iterations"])
    problem, experiment = accuracy_goal.trial_experiment("quick", "bp1/pinn-single", ["max_iterations=3"])
    profile_experiment = experiment_for(load_profile(name="quick"), "bp1", "pinn-single")
    assert dict(experiment.settings) == {**dict(profile_experiment.settings), "max_iterations": "3"}
    assert [experiment.seed(i) for i in range(4)] == [profile_experiment.seed(i) for i in range(4)]
    before = sorted(results_folder("quick").rglob("*")) if results_folder("quick").exists() else []
    frame_of, lines = accuracy_goal.run_trial("quick", problem, experiment, tmp_path)
    trial = frame_of("bp1", "pinn-single")
    assert len(trial) == experiment.repeats and (trial["iterations"] <= 3).all()
    assert "max_iterations=3: 4 repeats (4 trained now" in lines[0]
    rows = accuracy_goal.cells("quick", frame_of)
    judged = [row for row in rows if row["solver"] == "pinn-single" and row["problem"] == "bp1"]
    assert len(judged) == 6 and all(row["repeats"] <= experiment.repeats for row in judged)
    assert judged[0]["median"] == pytest.approx(np.median(trial["T1_L1"]), rel=1e-12)  # the trial's own median
    after = sorted(results_folder("quick").rglob("*")) if results_folder("quick").exists() else []
    assert after == before  # nothing written to the profile's stores


def test_the_beside_table_keeps_the_papers_median_apart_from_the_profile_named_paper(tmp_path):
    """The paper profile's beside table: the paper's own median, the paper profile's cell and the fast profile's,
    each in its own column (a profile named "paper" once overwrote the paper's column), and the solvers only the
    fast profile ran (the trajectory regression) with n/a for the paper profile."""
    from suite.pipeline.tables_stage import _beside_table

    paper_profile, fast = load_profile(name="paper"), load_profile(name="fast")
    markdown: list[str] = []
    paper = reporting.load_paper()["problems"]
    _beside_table(ProfileResults(paper_profile), ProfileResults(fast), "bp1", paper, tmp_path, markdown)
    header, _, *rows = [line for line in markdown[0].splitlines() if line.startswith("|")]
    columns = [cell.strip() for cell in header.strip("|").split("|")]
    assert columns[2:5] == ["the paper's median", "profile paper", "profile fast"]
    cells = {tuple(c.strip() for c in row.strip("|").split("|")[:2]): row.strip("|").split("|") for row in rows}
    greedy = cells[("PINN greedy", "T1")]
    expected = paper["bp1"][reporting.paper_column("pinn-greedy")]["T1"]["Linf"]
    expected = expected[0] if isinstance(expected, list) else expected
    assert greedy[2].strip() == reporting.format_number(expected)
    regression = cells[("KKL regression", "T1")]
    assert regression[2].strip() == "n/a" and regression[3].strip() == "n/a" and regression[4].strip() != "n/a"


def test_a_pipeline_timing_keeps_the_earlier_runs_of_the_same_code_and_machine_only():
    pipeline_timing = _benchmark("pipeline_timing")
    fields = dict.fromkeys(pipeline_timing.RUN_FIELDS, 1.0)
    first = {"profile": "fast", "machine": "m", "code_revision": "abc", "stages": {}, **fields}
    second = {**first, "dvc_repro_s": 2.0}
    merged = pipeline_timing.with_earlier_runs(second, pipeline_timing.with_earlier_runs(first, None))
    assert [run["dvc_repro_s"] for run in merged["runs"]] == [1.0, 2.0] and merged["dvc_repro_s"] == 2.0
    for key in ("profile", "machine", "code_revision"):  # another profile, machine or revision starts anew
        other = pipeline_timing.with_earlier_runs({**second, key: "other"}, merged)
        assert [run["dvc_repro_s"] for run in other["runs"]] == [2.0]
    assert len(pipeline_timing.with_earlier_runs(second, first)["runs"]) == 2  # a record without runs is one run
    # the committed record's headline is its last run
    record = json.loads((ROOT / "reports" / "benchmarks" / "pipeline_fast.json").read_text())
    assert {field: record[field] for field in pipeline_timing.RUN_FIELDS} == record["runs"][-1]


def test_the_verdict_stores_are_complete_and_current_at_both_settings():
    # the verdict profile's experiments: every applicable pair at its settings and at the tuned ones of
    # results/tuning/verdict/tuned.json (a DVC output), every repeat stored by the current code
    from suite.core.registry import active_plugins
    from suite.pipeline.verdict_stage import verdict_experiments

    profile = load_profile(name="verdict")
    with active_plugins(profile.plugins):  # the pendulum comes from examples/
        experiments = verdict_experiments(profile)
        frames = {}
        for problem, solver, experiment in experiments:
            path = store_for("verdict", problem, solver).path(experiment)
            assert path.exists(), f"{path}: missing; `dvc repro verdict-experiments` makes it"
            frames[path] = ResultStore.read_file(path)
    tracked = _git_tracked(profile.results)
    assert len({(problem, solver) for problem, solver, _ in experiments}) >= 30
    for problem, solver, experiment in experiments:
        path = store_for("verdict", problem, solver).path(experiment)
        frame = frames[path]
        assert set(frame["fingerprint"]) == {experiment.fingerprint}, f"{path} was made by other code or settings"
        assert sorted(frame["repeat"].astype(int)) == list(range(experiment.repeats)), path
        if tracked is not None:
            assert str(path.relative_to(ROOT)) in tracked, f"{path} is not committed (git add it)"
