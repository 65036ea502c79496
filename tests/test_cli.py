"""The command line as a user runs it: tables, JSON, and non-zero exits naming what is wrong."""

import json
import subprocess
import sys

import pytest

from suite.cli import main


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "suite.cli", *args], capture_output=True, text=True, timeout=300)


def test_problems_lists_every_problem_with_its_report():
    result = run("problems")
    assert result.returncode == 0
    for name in ("bp1", "bp1-bb", "bp2", "bp2-bb", "tri3"):
        assert f"problem {name}:" in result.stdout
    assert "spectrum condition: Siegel-type" in result.stdout and "verdict: admitted" in result.stdout


def test_solve_power_series_prints_the_table(capsys):
    assert main(["solve", "--problem", "bp1", "--solver", "power-series", "--order", "6"]) == 0
    out = capsys.readouterr().out
    assert "20^2 Chebyshev test grid" in out
    rows = [line.split() for line in out.splitlines() if line.startswith("T")]
    assert [(r[0], r[1]) for r in rows] == [(f"T{j}", n) for j in (1, 2) for n in ("L1", "L2", "Linf")]
    assert 1.0 < float(rows[2][2]) < 3.0  # T1 Linf


def test_solve_json_has_the_same_numbers(capsys):
    main(["solve", "--problem", "bp1", "--solver", "power-series", "--order", "6"])
    table = capsys.readouterr().out
    assert main(["solve", "--problem", "bp1", "--solver", "power-series", "--order", "6", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["settings"]["order"] == 6
    linf = payload["summary"]["T1_Linf"]["median"]
    assert f"{linf:.3e}" in table
    assert payload["records"][0]["status"] == "ok"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--problem", "bp9", "--solver", "power-series"], "unknown problem 'bp9'; known problems: bp1"),
        (["--problem", "bp1", "--solver", "magic"], "unknown solver 'magic'; known solvers:"),
        (["--problem", "bp1", "--solver", "power-series", "--order", "0"], "--order: expected a positive integer"),
        (["--problem", "bp1", "--solver", "power-series", "--set", "order=-2"], "order must be a positive integer"),
        (["--problem", "bp1", "--solver", "power-series", "--set", "ordr=2"], "unknown option(s) ordr"),
    ],
)
def test_bad_input_exits_non_zero_naming_it(args, message):
    result = run("solve", *args)
    assert result.returncode != 0
    assert message in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize(
    "problem, solver", [("bp1", "pinn-greedy"), ("bp2", "pinn-single"), ("bp2-bb", "pinn-blackbox")]
)
def test_solve_pinn_prints_median_table_and_per_seed_json(capsys, problem, solver):
    args = ["solve", "--problem", problem, "--solver", solver, "--repeats", "2", "--set", "max_iterations=3"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "median (p5, p95) over 2 repeats" in out
    assert len([line for line in out.splitlines() if line.startswith("T1 ") or line.startswith("T2 ")]) == 6
    assert main([*args, "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert len(payload["records"]) == 2 and len({r["seed"] for r in payload["records"]}) == 2
    assert all(r["stages"] and r["iterations"] > 0 for r in payload["records"])
    assert payload["settings"]["max_iterations"] == 3


def test_a_negative_initial_state_is_accepted_as_the_value_it_is(tmp_path):
    # every point of an [a, 0]^n domain is negative: argparse once read "-0.3,-0.2" as an unknown option
    record = tmp_path / "record.csv"
    result = run("observe", "--problem", "bp1", "--solver", "power-series", "--initial-state", "-0.3,-0.2",
                 "--steps", "5", "--out", str(record))  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "expected one argument" not in result.stderr
    first = record.read_text().splitlines()[1].split(",")
    assert (float(first[2]), float(first[3])) == (-0.3, -0.2)  # the state given is the state simulated
    bad = run("observe", "--problem", "bp1", "--solver", "power-series", "--initial-state", "-0.3",
              "--out", str(tmp_path / "bad.csv"))  # fmt: skip
    assert bad.returncode == 2 and "--initial-state must be 2 finite numbers" in bad.stderr


def test_every_subcommand_help_page_describes_it_and_shows_every_default(capsys):
    # `--grid-size` and `--horizon` had their defaults nowhere, and subcommand pages had no description
    import argparse

    from suite.cli.parser import build_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, sub in commands.choices.items():
        assert sub.description, name
        page = sub.format_help()
        for action in sub._actions:
            absent = action.default is None or action.default is False or action.default is argparse.SUPPRESS
            if action.option_strings and not absent and action.help:
                assert "default" in (action.help or "") or f"(default: {action.default})" in " ".join(page.split()), (
                    name,
                    action.option_strings,
                )


def test_obsbench_solvers_lists_each_option_with_its_default_on_its_own_line(capsys):
    from solvers import solver_registry
    from suite.core import config

    assert main(["solvers"]) == 0
    out = capsys.readouterr().out
    blocks = {block.split(":")[0]: block for block in out.split("\n\n") if block.strip()}
    for name, cls in solver_registry().items():
        assert f"{name}: {cls.display_title()}; accepts" in blocks[name]
        listed = [line.split()[1] for line in blocks[name].splitlines() if line.startswith("  --set")]
        assert listed == [key for key in config.field_names(cls) if key not in cls.unused_settings]  # each once
    (line,) = [line for line in blocks["pinn-greedy"].splitlines() if line.split()[:2] == ["--set", "max_iterations"]]
    assert line.split()[2] == "50000" and "LM iterations per stage at most" in line


def test_run_prints_a_heading_and_one_value_for_a_deterministic_solver(tmp_path, capsys):
    store = str(tmp_path / "r")
    assert main(["run", "--problem", "bp1", "--solver", "power-series", "--store", store, "--no-tracking"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].split() == ["norm", "value"]  # one repeat: its value, not "v (v, v)"
    assert lines[2].split()[0] == "T1_L1" and len(lines[2].split()) == 2
    arguments = ["run", "--problem", "bp1", "--solver", "pinn-greedy", "--repeats", "2", "--set", "max_iterations=2"]
    assert main([*arguments, "--store", store, "--no-tracking"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].split() == ["norm", "median", "(p5,", "p95)", "over", "2", "usable", "repeats"]
    assert lines[2].split()[0] == "T1_L1" and len(lines[2].split()) == 4


def test_the_metrics_print_a_diverged_estimate_as_diverged_not_as_a_number(tmp_path):
    from suite.pipeline.tables_stage import write_metrics

    write_metrics({"bp2": {"pinn-single": {"noisy_error": 8.6e14, "settled": 0.5, "repeats": 100}}}, tmp_path)
    written = json.loads((tmp_path / "bp2" / "pinn-single.json").read_text())
    assert written == {"noisy_error": "diverged", "settled": 0.5, "repeats": 100}


def test_long_work_shows_a_ticker_on_a_terminal_and_nothing_in_a_log(monkeypatch):
    import io
    import time

    from suite.cli.common import working

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    for stream, shown in ((Terminal(), True), (io.StringIO(), False)):
        monkeypatch.setattr(sys, "stderr", stream)
        with working("solving bp1 / pinn-greedy", interval_s=0.05):
            time.sleep(0.3)
        written = stream.getvalue()
        assert ("solving bp1 / pinn-greedy: 00:00" in written) is shown, written
        assert shown or written == ""  # a log or a pipe stays clean
