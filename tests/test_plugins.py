"""Problems and solvers from outside the package: plug-in files and folders (--plugin, $OBSBENCH_PLUGINS), installed
entry points, the worked example in examples/, `obsbench check`, and faults a plug-in may bring."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from problems import problem_registry
from solvers import solver_registry
from suite.core.errors import ConfigError, UnknownNameError
from suite.core.registry import ENVIRONMENT_VARIABLE, PluginSources, active_plugins
from suite.provenance import ROOT

EXAMPLES = ROOT / "examples"


def obsbench(*args: str, cwd: Path, env: dict | None = None, timeout: int = 600) -> subprocess.CompletedProcess:
    environment = {key: value for key, value in os.environ.items() if key != ENVIRONMENT_VARIABLE}
    environment.update(env or {})
    return subprocess.run(
        [sys.executable, "-m", "suite.cli", *args], cwd=cwd, env=environment, capture_output=True, text=True,
        timeout=timeout,
    )  # fmt: skip


@pytest.fixture
def mine(tmp_path) -> Path:
    """The worked example's two files in a folder of the user's own, outside the checkout."""
    folder = tmp_path / "my-plugins"
    folder.mkdir()
    for name in ("pendulum.py", "polyfit.py"):
        shutil.copy(EXAMPLES / name, folder / name)
    return folder


def write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(textwrap.dedent(text))
    return path


PENDULUM_LIKE = """
    import numpy as np
    from problems.base import BlackBoxProblem

    def simulate(x):
        x = np.asarray(x, dtype=float)
        return np.stack([x[..., 0] + 0.1 * x[..., 1], 0.9 * x[..., 1] - 0.1 * np.sin(x[..., 0])], axis=-1)

    PROBLEMS = (BlackBoxProblem(name={name!r}, description="a test system", n=2, A={A}, domain={domain},
                                simulate={simulate}, measure=lambda x: np.asarray(x)[..., 0],
                                b_numpy=lambda y: np.stack([y, y], axis=-1)),)
"""


def problem_file(folder: Path, file: str, name: str, A="np.diag([0.5, 0.6])", domain="((-0.8, 0.8), (-0.8, 0.8))",
                 simulate="simulate") -> Path:  # fmt: skip
    return write(folder, file, PENDULUM_LIKE.format(name=name, A=A, domain=domain, simulate=simulate))


def test_a_plugin_folder_outside_the_checkout_runs_through_check_solve_run_and_observe(mine, tmp_path):
    assert ROOT not in mine.parents
    checked = obsbench("check", str(mine), cwd=tmp_path)
    assert checked.returncode == 0, checked.stdout + checked.stderr
    lines = checked.stdout.splitlines()
    assert any(line.startswith("PASS  problem pendulum") and "Schur stable" in line for line in lines)
    assert any(line.startswith("PASS  solver polyfit") and "smoke solve on pendulum" in line for line in lines)
    assert any(line.startswith("PASS  solver pinn-blackbox (built-in): smoke solve on pendulum") for line in lines)
    assert lines[-1].endswith("checks, 0 failed") and not any(line.startswith("FAIL") for line in lines)

    solved = obsbench("solve", "--plugin", str(mine), "--problem", "pendulum", "--solver", "polyfit", "--json",
                      cwd=tmp_path)  # fmt: skip
    assert solved.returncode == 0, solved.stderr
    assert '"status": "ok"' in solved.stdout

    store = tmp_path / "store"
    ran = obsbench("run", "--plugin", str(mine), "--problem", "pendulum", "--solver", "pinn-blackbox", "--repeats",
                   "4", "--n-jobs", "2", "--set", "jacobian=exact", "--set", "max_iterations=20", "--store",
                   str(store), "--no-tracking", cwd=tmp_path)  # fmt: skip
    assert ran.returncode == 0, ran.stderr  # the loky workers load the plug-in too (they inherit the environment)
    (path,) = store.rglob("*.parquet")
    frame = pd.read_parquet(path)
    assert sorted(frame["repeat"]) == [0, 1, 2, 3] and set(frame["status"]) <= {"ok", "budget"}

    by_environment = obsbench("run", "--problem", "pendulum", "--solver", "polyfit", "--store", str(store),
                              "--no-tracking", cwd=tmp_path, env={ENVIRONMENT_VARIABLE: str(mine)})  # fmt: skip
    assert by_environment.returncode == 0, by_environment.stderr

    observed = obsbench("observe", "--plugin", str(mine / "pendulum.py"), "--plugin", str(mine / "polyfit.py"),
                        "--problem", "pendulum", "--solver", "polyfit", "--grid", "3", "--out",
                        str(tmp_path / "run.csv"), cwd=tmp_path)  # fmt: skip
    assert observed.returncode == 0, observed.stderr
    assert "from a 3^2 grid of initial states" in observed.stdout
    record = pd.read_csv(tmp_path / "run.csv")
    assert np.isfinite(record["error"].iloc[-1]) and record["error"].iloc[-1] < 1e-3  # the observer settles


def test_without_the_plugin_its_names_are_unknown_and_the_builtins_unchanged(mine, tmp_path):
    result = obsbench("solve", "--problem", "pendulum", "--solver", "polyfit", cwd=tmp_path)
    assert result.returncode == 2 and "unknown problem 'pendulum'" in result.stderr
    assert "Traceback" not in result.stderr
    missing = obsbench("problems", "--plugin", str(tmp_path / "nowhere"), cwd=tmp_path)
    assert missing.returncode == 2 and "--plugin" in missing.stderr and "no such file or folder" in missing.stderr


def test_installed_entry_points_register_problems_and_solvers(tmp_path):
    # an installed package declares `[project.entry-points."obsbench.problems"]`: importlib.metadata finds its
    # dist-info on sys.path, as pip installs it
    site = tmp_path / "site"
    site.mkdir()
    shutil.copy(EXAMPLES / "pendulum.py", site / "my_pendulum.py")
    shutil.copy(EXAMPLES / "polyfit.py", site / "my_polyfit.py")
    info = site / "my_observers-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-observers\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[obsbench.problems]\npendulum = my_pendulum\n\n[obsbench.solvers]\npolyfit = my_polyfit:PolynomialFit\n"
    )
    env = {"PYTHONPATH": str(site)}
    listed = obsbench("solvers", cwd=tmp_path, env=env)
    assert listed.returncode == 0 and "polyfit: polynomial least squares" in listed.stdout, listed.stderr
    solved = obsbench("solve", "--problem", "pendulum", "--solver", "polyfit", "--set", "degree=3", cwd=tmp_path,
                      env=env)  # fmt: skip
    assert solved.returncode == 0, solved.stderr


@pytest.mark.parametrize(
    "name, text, fault",
    [
        ("syntax.py", "PROBLEMS = (\n", "SyntaxError"),
        ("exits.py", "import sys\nsys.exit(3)\n", "SystemExit: 3"),
        ("hard_exit.py", "import os\nos._exit(1)\n", "the plug-in called os._exit(1) at import"),
        ("interrupts.py", "raise KeyboardInterrupt('by the plug-in')\n", "KeyboardInterrupt: by the plug-in"),
        ("imports.py", "import no_such_module_anywhere\n", "ModuleNotFoundError: No module named"),
        ("wrong_type.py", "PROBLEMS = ('bp9',)\n", "PROBLEMS holds 'bp9': not a problem"),
    ],
)
def test_a_plugin_that_fails_to_load_is_named_and_the_others_keep_working(mine, tmp_path, name, text, fault):
    write(mine, name, text)
    listed = obsbench("problems", "--plugin", str(mine), cwd=tmp_path)
    assert listed.returncode == 0, listed.stderr
    assert "problem pendulum:" in listed.stdout and "problem bp1:" in listed.stdout  # the others load
    (line,) = [line for line in listed.stdout.splitlines() if name in line]
    assert "REFUSED, the file does not load" in line and fault in line, line
    checked = obsbench("check", str(mine), cwd=tmp_path)
    assert checked.returncode == 1
    (failure,) = [line for line in checked.stdout.splitlines() if line.startswith("FAIL")]
    assert name in failure and fault in failure


def test_a_name_collision_is_refused_naming_both_origins_and_the_first_kept(tmp_path):
    problem_file(tmp_path, "shadow.py", "bp1")
    sources = PluginSources.of([tmp_path])
    registry = problem_registry(sources)
    assert registry.origin("bp1").module == "problems.bp1"  # the built-in one is kept
    (why,) = [why for file, why in registry.broken.items() if file.endswith("shadow.py")]
    assert "problem name 'bp1' is declared twice" in why and "problems/bp1.py" in why and "shadow.py" in why


@pytest.mark.parametrize(
    "A, domain, simulate, check, fault",
    [
        ("np.diag([1.2, 0.5])", "((-0.8, 0.8), (-0.8, 0.8))", "simulate", "A is Schur stable",
         "spectral radius is 1.2 >= 1"),
        ("np.diag([0.5, 0.6])", "((-0.8, 0.8), (-0.8, 0.8))",
         "lambda x: np.where(np.abs(np.asarray(x)) > 0.7, np.nan, 0.9 * np.asarray(x))",
         "Phi, h, b finite on the domain", "Phi is not finite at x = ("),
    ],
)  # fmt: skip
def test_check_names_the_fault_of_an_unfit_problem(tmp_path, A, domain, simulate, check, fault):
    problem_file(tmp_path, "unfit.py", "unfit", A=A, domain=domain, simulate=simulate)
    result = obsbench("check", str(tmp_path / "unfit.py"), cwd=tmp_path)
    assert result.returncode == 1
    (line,) = [line for line in result.stdout.splitlines() if f": {check}:" in line]
    assert line.startswith("FAIL  problem unfit") and fault in line, line


@pytest.mark.parametrize(
    "domain, fault",
    [
        ("((0.5, 0.5), (-1, 1))", "the box [0.5, 0.5] x [-1, 1] is empty along axis 1"),
        ("((0.1, 0.5), (-1, 1))", "does not contain the origin along axis 1"),
        ("((-1, 1),)", "has 1 axes, the state has n = 2"),
    ],
)
def test_a_bad_box_is_refused_by_name_and_the_file_named(tmp_path, domain, fault):
    problem_file(tmp_path, "boxed.py", "boxed", domain=domain)
    registry = problem_registry(PluginSources.of([tmp_path]))
    (why,) = [why for file, why in registry.broken.items() if file.endswith("boxed.py")]
    assert "problem 'boxed': domain" in why and fault in why, why
    with pytest.raises(UnknownNameError, match=r"unknown problem 'boxed'.*not loaded: .*boxed.py"):
        registry["boxed"]


def test_plugin_sources_come_from_the_environment_and_are_restored(tmp_path, monkeypatch):
    monkeypatch.delenv(ENVIRONMENT_VARIABLE, raising=False)
    problem_file(tmp_path, "envp.py", "envp")
    with active_plugins([tmp_path]):
        assert PluginSources.from_environment().paths == (str(tmp_path.resolve()),)
        assert "envp" in problem_registry()
    assert ENVIRONMENT_VARIABLE not in os.environ and "envp" not in problem_registry()
    monkeypatch.setenv(ENVIRONMENT_VARIABLE, os.pathsep.join([str(tmp_path), str(tmp_path / "x.py")]))
    assert PluginSources.from_environment().paths == (str(tmp_path.resolve()), str((tmp_path / "x.py").resolve()))


def test_an_experiment_carries_its_plugins_to_a_worker_that_never_saw_them(mine, tmp_path):
    # a Dask worker started elsewhere has no $OBSBENCH_PLUGINS: the experiment's own plug-in paths tell it where
    # to look, and the pickled experiment holds no plug-in class (the worker could not unpickle it before loading)
    import pickle

    from suite.experiment import Experiment

    with active_plugins([mine]):
        experiment = Experiment.create("pendulum", "polyfit", 1, settings={"degree": "3"})
        assert experiment.solver_object.name == "polyfit"  # built and cached in the parent
    assert experiment.plugins == (str(mine.resolve()),)
    script = (
        "import pickle, sys\nfrom suite.runner import run_chunk\n"
        "experiment = pickle.load(open(sys.argv[1], 'rb'))\nprint(run_chunk(experiment, [0], 1)[0]['status'])\n"
    )
    (tmp_path / "experiment.pickle").write_bytes(pickle.dumps(experiment))
    result = subprocess.run([sys.executable, "-c", script, str(tmp_path / "experiment.pickle")], cwd=tmp_path,
                            capture_output=True, text=True, timeout=300,
                            env={k: v for k, v in os.environ.items() if k != ENVIRONMENT_VARIABLE})  # fmt: skip
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr


def test_the_worked_example_is_documented_checked_and_benchmarked_in_a_study():
    import yaml

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    assert params["studies"]["examples"] == "examples"
    assert {"polyfit", "pinn-blackbox"} <= set(params["profiles"]["examples"]["solvers"])
    assert (EXAMPLES / "README.md").exists()
    sources = PluginSources.of([EXAMPLES])
    assert problem_registry(sources)["pendulum"].box.text() == "[-0.8, 0.8]^2"
    assert solver_registry(sources)["polyfit"].accepts == ("model", "black-box")


def test_a_study_profile_loads_its_plugins_and_refuses_unknown_names(tmp_path, mine):
    from suite.pipeline.profiles import experiment_for, load_profile

    params = tmp_path / "params.yaml"
    params.write_text(textwrap.dedent(f"""
        pipeline_profiles: [mine]
        profiles:
          mine:
            problems: [pendulum]
            solvers:
              polyfit: {{repeats: 1, settings: {{degree: 3}}}}
          typo:
            problems: [pendulum]
            solvers:
              polyfitt: {{repeats: 1}}
        studies:
          mine: {mine}
          typo: {mine}
    """))  # fmt: skip
    profile = load_profile(params, "mine")
    assert profile.plugins == (str(mine.resolve()),)
    experiment = experiment_for(profile, "pendulum", "polyfit")
    assert experiment.plugins[0] == str(mine.resolve()) and experiment.code_version
    with pytest.raises(ConfigError, match=r"profile 'typo': unknown solver\(s\) polyfitt"):
        load_profile(params, "typo")


def test_a_study_of_plugins_outside_the_checkout_runs_through_the_pipeline_with_tables_and_figures(
    tmp_path, mine, monkeypatch
):
    # the study stages as dvc.yaml runs them (experiment, then the study's tables and figures), on a profile of
    # the user's own params.yaml naming a plug-in folder outside the checkout; results and reports go to tmp_path
    from suite.pipeline import profiles
    from suite.pipeline.__main__ import main as pipeline

    params = tmp_path / "params.yaml"
    params.write_text(textwrap.dedent(f"""
        pipeline_profiles: [mine]
        profiles:
          mine:
            problems: [pendulum]
            n_jobs: 1
            solvers:
              polyfit: {{repeats: 1, settings: {{degree: 4}}}}
              pinn-blackbox: {{repeats: 2, settings: {{jacobian: exact, fixed_linear: true, max_iterations: 20}}}}
            observer: {{networks: 1, grid: 3, horizon: 30, steps: 30, restarts_per_axis: 0}}
        studies:
          mine: {mine}
    """))  # fmt: skip
    monkeypatch.setattr(profiles, "results_folder", lambda name: tmp_path / "results" / name)
    monkeypatch.setattr(profiles, "reports_folder", lambda name: tmp_path / "reports" / name)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    monkeypatch.delenv(ENVIRONMENT_VARIABLE, raising=False)
    assert pipeline(["experiment", "--params", str(params), "--profile", "mine"]) == 0
    assert pipeline(["beyond", "--params", str(params), "--profile", "mine"]) == 0
    assert ENVIRONMENT_VARIABLE not in os.environ  # the stage's plug-ins were active for the stage only
    stores = sorted(path.name for path in (tmp_path / "results" / "mine").rglob("*.parquet"))
    assert stores == ["pinn-blackbox__fixed_linear=True__jacobian=exact__max_iterations=20.parquet",
                      "polyfit__degree=4.parquet"]  # fmt: skip
    reports = tmp_path / "reports" / "mine"
    table = (reports / "tables" / "pendulum_beyond.tex").read_text()
    assert "polynomial least squares" in table and "PINN black-box" in table
    assert (reports / "figures" / "pendulum_residual_maps.pdf").exists()
    assert (reports / "figures" / "beyond_residuals.png").exists()
    caption = (reports / "figures" / "pendulum_residual_maps.tex").read_text()
    assert "[-0.8, 0.8]^2" in caption


def test_a_plug_in_experiments_digest_does_not_depend_on_where_the_project_lies(tmp_path):
    # `restamp --against REV` recomputes under the old code extracted to a temporary folder; the digest ordered its
    # files by absolute path, so a plug-in in examples/ came first here and last there, and no plug-in store could
    # be checked that way. Ordered by the names it hashes, the copy's digest is the project's
    import json

    copy = tmp_path / "copy"
    for folder in ("solvers", "problems", "suite"):
        shutil.copytree(ROOT / folder, copy / folder, ignore=shutil.ignore_patterns("__pycache__"))
    script = (
        "import json; from suite.provenance import code_digest; "
        "print(json.dumps([code_digest('pendulum', 'pinn-blackbox'), code_digest('bp1', 'pinn-greedy')]))"
    )

    def digests(root: Path) -> list[str]:
        environment = {**os.environ, "PYTHONPATH": str(root), ENVIRONMENT_VARIABLE: str(ROOT / "examples")}
        done = subprocess.run([sys.executable, "-c", script], cwd=root, env=environment, capture_output=True,
                              text=True, timeout=300)  # fmt: skip
        assert done.returncode == 0, done.stderr[-2000:]
        return json.loads(done.stdout.strip().splitlines()[-1])

    here = digests(ROOT)
    assert digests(copy) == here
    stored = pd.read_parquet(next((ROOT / "results" / "examples" / "pendulum__pinn-blackbox").rglob("*.parquet")))
    assert set(stored["code_version"]) == {here[0]}  # the committed store carries the digest as it always was


def test_check_survives_a_plugin_that_hangs_or_kills_itself_at_import_and_checks_the_rest(mine, tmp_path):
    write(mine, "hangs.py", "import time\nwhile True:\n    time.sleep(0.05)\n")
    write(mine, "killed.py", "import os, signal\nos.kill(os.getpid(), signal.SIGKILL)\n")
    probe = "import suite.contracts, sys; suite.contracts.IMPORT_TIMEOUT_S = 3; from suite.cli import main; "
    checked = subprocess.run(
        [sys.executable, "-c", probe + "sys.exit(main(['check', sys.argv[1]]))", str(mine)], cwd=tmp_path,
        capture_output=True, text=True, timeout=600,
        env={key: value for key, value in os.environ.items() if key != ENVIRONMENT_VARIABLE},
    )  # fmt: skip
    failures = [line for line in checked.stdout.splitlines() if line.startswith("FAIL")]
    assert checked.returncode == 1 and len(failures) == 2, checked.stdout + checked.stderr
    (hung,) = [line for line in failures if "hangs.py" in line]
    (killed,) = [line for line in failures if "killed.py" in line]
    assert "still importing after 3 s" in hung and "killed by signal SIGKILL" in killed
    # the example's problem and solver were checked all the same
    assert any(line.startswith("PASS  problem pendulum") for line in checked.stdout.splitlines())
    assert any(line.startswith("PASS  solver polyfit") for line in checked.stdout.splitlines())


def test_a_plugin_still_importing_is_named_on_stderr(tmp_path, monkeypatch, capsys):
    from suite.core import registry

    monkeypatch.setattr(registry, "PLUGIN_WAIT_S", 0.2)
    slow = write(tmp_path, "slow_plugin.py", "import time\ntime.sleep(0.6)\nPROBLEMS = ()\n")
    registry._load_file(slow)
    assert f"still importing the plug-in {slow} after 0.2 s" in capsys.readouterr().err


def test_check_without_paths_checks_every_registered_plugin(mine, tmp_path):
    checked = obsbench("check", cwd=tmp_path, env={ENVIRONMENT_VARIABLE: str(mine)})
    lines = checked.stdout.splitlines()
    assert checked.returncode == 0, checked.stdout + checked.stderr
    assert any(line.startswith("PASS  problem pendulum") for line in lines)
    assert not any("problem bp1 " in line for line in lines)  # the built-ins only with --builtin
    none = obsbench("check", cwd=tmp_path)
    assert none.returncode == 1 and "no plug-ins are registered" in none.stdout


def test_sync_loads_the_plugins_a_study_names_and_skips_what_it_cannot_find(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    synced = obsbench("sync", "--store", "results/examples", "--tracking-uri", uri, cwd=ROOT)
    assert synced.returncode == 0, synced.stdout + synced.stderr
    assert synced.stdout.count("(examples):") == len(list((ROOT / "results" / "examples").glob("*/*/*.parquet")))
    # a store of the user's own, holding a plug-in's results beside a built-in one's: the one is skipped with what
    # to load, the other synced
    own = tmp_path / "own"
    for source in ("examples/pendulum__polyfit", "fast/bp1__power-series"):
        shutil.copytree(ROOT / "results" / source, own / Path(source).name)
    mixed = obsbench("sync", "--store", str(own), "--tracking-uri", uri, cwd=tmp_path)
    assert mixed.returncode == 1, mixed.stdout + mixed.stderr
    (skipped,) = [line for line in mixed.stderr.splitlines() if line.startswith("obsbench: skipped")]
    assert "pendulum" in skipped and "--plugin PATH" in skipped
    assert any(line.startswith("bp1/power-series") for line in mixed.stdout.splitlines())
    assert "1 store file skipped, 1 synced" in mixed.stderr
