"""The benchmarks' harness: its timing loop, its clock and its record (the cases themselves run on purpose)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # benchmarks/ is a folder of cases beside the package, not an installed package

from benchmarks import harness  # noqa: E402
from benchmarks.__main__ import cases, main  # noqa: E402


def test_interleaved_runs_every_variant_in_turn_each_round_and_keeps_the_best_of_k():
    calls, ticks = [], iter(range(1000))
    seconds = harness.interleaved(
        {"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, rounds=2, best_of=3,
        clock=lambda: float(next(ticks)),
    )  # fmt: skip
    assert calls == ["a"] * 3 + ["b"] * 3 + ["a"] * 3 + ["b"] * 3  # in turn, round by round
    assert seconds == {"a": [1.0, 1.0], "b": [1.0, 1.0]}  # each call one tick of the fake clock
    with pytest.raises(ValueError, match="rounds and best_of"):
        harness.interleaved({"a": lambda: None}, rounds=0)


def test_the_clock_counts_the_cpu_of_a_live_worker_process():
    # a worker that spins ~0.4 s of CPU and then waits: its CPU is the variant's, though it is not our process
    worker = subprocess.Popen(
        [sys.executable, "-c", "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.4: pass\n"
         "print('spun', flush=True)\ntime.sleep(30)"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        before = harness.tree_cpu()
        assert worker.stdout.readline().strip() == "spun"
        spent = harness.tree_cpu() - before
    finally:
        worker.kill()
        worker.wait()
        worker.stdout.close()
    # at least the spin less the interpreter's start (counted before `before` only if it had begun spinning)
    assert spent >= 0.3


def test_a_record_names_the_machine_and_the_command_in_both_files(tmp_path, capsys):
    from suite.provenance import machine_description

    harness.Record("demo", "A demo", "python -m benchmarks demo --rounds 2", "2 rounds.", {"value": 1.5}).write(
        ["| a | b |"], tmp_path
    )
    record = json.loads((tmp_path / "demo.json").read_text())
    assert record == {
        "benchmark": "demo", "command": "python -m benchmarks demo --rounds 2", "machine": machine_description(),
        "protocol": "2 rounds.", "value": 1.5,
    }  # fmt: skip
    text = (tmp_path / "demo.md").read_text()
    assert text.startswith("# A demo\n") and machine_description() in text and "| a | b |" in text
    assert "# A demo" in capsys.readouterr().out


def test_the_entry_point_lists_the_cases_and_refuses_an_unknown_one_by_name(capsys):
    listed = cases()
    assert {"startup", "dask_overhead", "pipeline_timing", "accuracy_goal"} <= set(listed)
    assert "harness" not in listed and all(listed.values())  # every case says what it measures
    assert main([]) == 0 and "dask_overhead" in capsys.readouterr().out
    assert main(["no_such_case"]) == 2 and "no case 'no_such_case'" in capsys.readouterr().err


def test_benchmarks_stay_smaller_than_the_solvers_they_measure():
    lines = {folder: sum(len(p.read_text().splitlines()) for p in (ROOT / folder).glob("*.py")) for folder in
             ("benchmarks", "solvers")}  # fmt: skip
    assert lines["benchmarks"] < lines["solvers"], lines


def test_a_pause_costs_the_clock_nothing():
    before = harness.tree_cpu()
    time.sleep(0.2)
    assert harness.tree_cpu() - before < 0.1  # CPU, not wall: a load elsewhere or a sleep is not the variant's


def test_every_case_writes_its_record_through_the_harness():
    # one record format: a case builds a harness.Record and writes it; none writes its own .json or .md
    # (lm_vs_adam's LaTeX table and the figures are outputs beside the record, not records)
    for name in cases():
        source = (ROOT / "benchmarks" / f"{name}.py").read_text()
        assert "from benchmarks.harness import" in source and "Record(" in source, name
        assert '.md").write_text' not in source and '.json").write_text' not in source, name
