"""The plug-in contracts, as checks: what a problem and a solver must satisfy before any benchmark runs them.

One definition serves ``obsbench check`` (a user's plug-in, before any training) and the test suite's contract
tests (every registered problem and solver). Each check is a function of its subject that returns what it
measured, or raises ``ContractViolation`` saying what failed and where; ``problem_checks`` and ``solver_checks``
pair them with their subjects, and ``run_check`` turns one into a ``CheckResult`` line. Tolerances:

* the closed-form T solves the functional equation to 1e-12 relative to the size of its terms (float64 rounding
  of each term), plus 10 times the stated ``model_form_tolerance`` for a simulator that integrates a model;
* T_inverse(T(x)) = x to 1e-12 relative to the domain's size;
* a black-box twin's simulator agrees with its model form within its declared ``model_form_tolerance`` (0: the
  same function), its output and injection exactly.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
import tempfile
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from problems import problem_registry
from problems.base import BlackBoxProblem, ProblemBase
from solvers import build_solver, solver_registry
from solvers.base import Solver, Status
from suite.core import config
from suite.core.errors import ConfigError, ObsbenchError
from suite.core.grids import evaluation_grid, training_grid
from suite.core.linearization import check_assumptions
from suite.core.metrics import metric_names
from suite.core.registry import PluginSources

SMOKE_REPEATS = 2
FORMS = ("model", "black-box")


class ContractViolation(Exception):
    """A check that failed; the message says what and where."""


@dataclass(frozen=True)
class CheckResult:
    subject: str  # "problem pendulum (examples/pendulum.py)"
    check: str  # "A is Schur stable"
    passed: bool
    detail: str  # what it measured, or what failed and where

    def line(self) -> str:
        return f"{'PASS' if self.passed else 'FAIL'}  {self.subject}: {self.check}: {self.detail}"


Check = Callable[[], str]


def grid_size(n: int) -> int:
    """Points per axis of the grids a check evaluates on: the paper's 20 in 2-D, fewer as n grows."""
    return {1: 20, 2: 20, 3: 10}.get(n, 5)


def _scale(values: np.ndarray) -> float:
    return 1.0 + float(np.max(np.abs(values))) if np.size(values) else 1.0


# -- problems -----------------------------------------------------------------------------------------------------
def check_schur_stable(problem: ProblemBase) -> str:
    radius = float(np.max(np.abs(np.linalg.eigvals(problem.A))))
    if not radius < 1:
        raise ContractViolation(
            f"A's spectral radius is {radius:.4g} >= 1: the observer error z - T(x) decays as A^t only when every "
            "|lambda(A)| < 1; choose a Schur-stable A"
        )
    return f"spectral radius {radius:.4g}"


def check_assumptions_hold(problem: ProblemBase) -> str:
    report = check_assumptions(problem)
    failures = [failure for failure in report.failures() if not failure.startswith("domain:")]
    if failures:
        raise ContractViolation("; ".join(failures))
    detail = f"observable, controllable, {report.spectrum_condition} spectrum, non-resonant to order "
    detail += f"{report.check_order} (smallest divisor {report.smallest_divisor.value:.3g})"
    return detail + "".join(f"; warning: {warning}" for warning in report.warnings)


def _grids(problem: ProblemBase) -> list[tuple[str, np.ndarray]]:
    size = grid_size(problem.n)
    grids = [
        (f"the {size}^{problem.n} Chebyshev test grid on {problem.box.text()}", evaluation_grid(problem.box, size)),
        (f"the {size}^{problem.n} training grid on {problem.box.text()}", training_grid(problem.box, size)),
    ]
    for index, box in enumerate(problem.greedy_boxes[:-1], start=1):
        grids.append((f"greedy stage {index}'s grid on {box.text()}", training_grid(box, size)))
    return grids


def check_finite_on_the_domain(problem: ProblemBase) -> str:
    count = 0
    for where, points in _grids(problem):
        try:
            problem.require_finite(points, where=where)
        except ObsbenchError as error:
            raise ContractViolation(str(error)) from None
        count += len(points)
    return f"Phi, h and b(h) finite at {count} points of the domain's grids"


def check_origin_is_an_equilibrium(problem: ProblemBase) -> str:
    zero = np.zeros((1, problem.n))
    image = problem.step(zero)
    forcing = problem.injection(problem.output(zero))
    worst = max(float(np.max(np.abs(image))), float(np.max(np.abs(forcing))))
    if not worst <= 1e-12:
        raise ContractViolation(
            f"|Phi(0)| = {float(np.max(np.abs(image))):.3g}, |b(h(0))| = {float(np.max(np.abs(forcing))):.3g}: "
            "the design needs Phi(0) = 0 and b(h(0)) = 0 (T(0) = 0); shift the state to the equilibrium"
        )
    return f"|Phi(0)|, |b(h(0))| <= {worst:.1e}"


def check_reference_solves_the_equation(problem: ProblemBase) -> str:
    points = evaluation_grid(problem.box, grid_size(problem.n))
    lhs = problem.reference_T(problem.step(points))
    rhs = problem.reference_T(points) @ problem.A.T + problem.injection(problem.output(points))
    size = _scale(np.concatenate([lhs.ravel(), rhs.ravel()]))
    tolerance = 1e-12 * size + 10 * getattr(problem, "model_form_tolerance", 0.0) * size
    gap = float(np.max(np.abs(lhs - rhs)))
    at_zero = float(np.max(np.abs(problem.reference_T(np.zeros((1, problem.n))))))
    if not gap <= tolerance or at_zero != 0:
        where = points[int(np.argmax(np.max(np.abs(lhs - rhs), axis=1)))]
        raise ContractViolation(
            f"T(Phi(x)) - A T(x) - b(h(x)) reaches {gap:.3g} (tolerance {tolerance:.3g}) at x = "
            f"{tuple(float(v) for v in where)}; T(0) = {at_zero:.3g}"
        )
    return f"max residual {gap:.2g} <= {tolerance:.2g} on {len(points)} points, T(0) = 0"


def check_inverse_inverts(problem: ProblemBase) -> str:
    points = evaluation_grid(problem.box, grid_size(problem.n))
    gap = float(np.max(np.abs(problem.evaluate("T_inverse", problem.evaluate("T", points)) - points)))
    tolerance = 1e-12 * _scale(points)
    if not gap <= tolerance:
        raise ContractViolation(f"|T_inverse(T(x)) - x| reaches {gap:.3g} (tolerance {tolerance:.3g})")
    return f"max |T_inverse(T(x)) - x| = {gap:.2g}"


def check_twin_agrees_with_its_model(problem: BlackBoxProblem, sources: PluginSources | None = None) -> str:
    registry = problem_registry(sources)
    if problem.model_form not in registry:
        raise ContractViolation(
            f"model_form names {problem.model_form!r}, which is not registered: model_form pairs a simulator with "
            "its model twin (a registered ModelProblem of the same n, box, A, h and b, whose Phi the simulator "
            "matches to model_form_tolerance); register that problem in the same plug-in, or leave model_form out"
        )
    model = registry[problem.model_form]
    if model.kind != "model" or model.n != problem.n or model.box != problem.box:
        raise ContractViolation(
            f"its model form {model.name!r} is a {model.kind} problem on {model.box.text()} (n = {model.n}); the twin "
            f"is on {problem.box.text()} (n = {problem.n})"
        )
    if not np.array_equal(model.A, problem.A) or model.greedy_boxes != problem.greedy_boxes:
        raise ContractViolation(f"its A or greedy schedule differs from {model.name!r}'s")
    points = evaluation_grid(model.box, 7)
    gap = float(np.max(np.abs(problem.step(points) - model.step(points))))
    if not gap <= problem.model_form_tolerance:
        raise ContractViolation(
            f"its simulator differs from {model.name!r}'s Phi by {gap:.3g}, more than its model_form_tolerance "
            f"{problem.model_form_tolerance:.3g}"
        )
    same_output = np.array_equal(problem.output(points), model.output(points))
    same_injection = np.array_equal(problem.injection(problem.output(points)), model.injection(model.output(points)))
    if not (same_output and same_injection) or problem.has_reference != model.has_reference:
        raise ContractViolation(f"its h, b or closed form differs from {model.name!r}'s")
    if model.has_reference and not np.array_equal(problem.reference_T(points), model.reference_T(points)):
        raise ContractViolation(f"its reference T differs from {model.name!r}'s")
    return f"|Phi - {model.name}'s Phi| = {gap:.2g} <= {problem.model_form_tolerance:.2g}; h, b equal"


def problem_checks(problem: ProblemBase, sources: PluginSources | None = None) -> list[tuple[str, Check]]:
    """The checks that apply to ``problem``, by name."""
    checks: list[tuple[str, Check]] = [
        ("A is Schur stable", lambda: check_schur_stable(problem)),
        ("the origin is an equilibrium", lambda: check_origin_is_an_equilibrium(problem)),
        ("Phi, h, b finite on the domain", lambda: check_finite_on_the_domain(problem)),
        ("the existence theorem's assumptions", lambda: check_assumptions_hold(problem)),
    ]
    if problem.has_reference:
        checks.append(("the closed-form T solves the equation", lambda: check_reference_solves_the_equation(problem)))
    if getattr(problem, "T_inverse", None) is not None and getattr(problem, "T", None) is not None:
        checks.append(("T_inverse inverts T", lambda: check_inverse_inverts(problem)))
    if isinstance(problem, BlackBoxProblem) and problem.model_form:
        checks.append(
            ("the simulator agrees with its model form", lambda: check_twin_agrees_with_its_model(problem, sources))
        )
    return checks


# -- solvers ------------------------------------------------------------------------------------------------------
def check_declaration(cls: type[Solver]) -> str:
    if not (dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen):
        raise ContractViolation("a solver is a frozen dataclass: decorate it with @dataclass(frozen=True)")
    if inspect.isabstract(cls):
        missing = ", ".join(sorted(cls.__abstractmethods__))
        raise ContractViolation(f"it is abstract (it does not define {missing}): a registered solver is final")
    unknown = [form for form in cls.accepts if form not in FORMS]
    if not cls.accepts or unknown:
        raise ContractViolation(f"accepts must name problem forms among {', '.join(FORMS)}, got {cls.accepts!r}")
    return f"frozen dataclass {cls.__name__}, accepts {', '.join(cls.accepts)}"


def check_defaults_build(cls: type[Solver], sources: PluginSources | None = None) -> str:
    try:
        defaults = build_solver(cls.name, {}, sources)
    except Exception as error:
        raise ContractViolation(f"{cls.__name__}() with its defaults raises {type(error).__name__}: {error}") from None
    differing = config.differing_fields(defaults)
    if differing:
        raise ContractViolation(f"its defaults differ from themselves: {differing}")
    return f"{len(config.field_names(cls))} options, defaults build"


def _typed_keys(cls: type[Solver]) -> list[tuple[str, type]]:
    hints: dict[str, typing.Any] = {}
    for klass in [cls, *config.option_groups(cls).values()]:
        hints.update(typing.get_type_hints(klass))
    return [(key, hints[key]) for key in config.field_names(cls) if hints[key] in (int, float, bool)]


def check_options_refuse_bad_values(cls: type[Solver], sources: PluginSources | None = None) -> str:
    """Each typed option refuses a value that is not of its type by name, a float option also inf, an integer one
    also -1 (every integer option counts something); an unknown option is refused."""
    keys = _typed_keys(cls)
    for key, kind in keys:
        bad = ["not-a-number"] + (["inf"] if kind is float else []) + (["-1"] if kind is int else [])
        for value in bad:
            try:
                build_solver(cls.name, {key: value}, sources)
            except ConfigError as error:
                if key not in str(error):
                    raise ContractViolation(f"--set {key}={value} is refused without naming {key}: {error}") from None
            else:
                raise ContractViolation(f"--set {key}={value} is accepted; refuse it in __post_init__, naming {key}")
    try:
        build_solver(cls.name, {"no_such_option": "1"}, sources)
    except ConfigError:
        pass
    else:
        raise ContractViolation("an unknown option is accepted")
    return f"{len(keys)} typed options refuse bad values by name"


def smoke_experiment(solver: str, problem: str, sources: PluginSources | None = None):
    from suite.experiment import Experiment

    settings = dict(solver_registry(sources)[solver].smoke_settings)
    return Experiment.create(problem, solver, SMOKE_REPEATS, settings=settings, plugins=(sources or _env()).paths)


def _env() -> PluginSources:
    return PluginSources.from_environment()


def check_smoke_solve(solver: str, problem_name: str, sources: PluginSources | None = None) -> str:
    """A 2-repeat run: finite, usable records that survive the store bit for bit; the stored map loads back as the
    solved one; a seed's numbers do not depend on its batch."""
    from suite.runner import RunOptions, run_chunk, run_experiment
    from suite.store import PARAMETERS, ResultStore

    problem = problem_registry(sources)[problem_name]
    try:
        experiment = smoke_experiment(solver, problem_name, sources)
    except ObsbenchError as error:
        raise ContractViolation(f"its smoke_settings are refused on {problem_name}: {error}") from None
    records = run_chunk(experiment, list(range(SMOKE_REPEATS)), threads=1)
    names = metric_names(problem.n)
    for record in records:
        if not Status(record["status"]).usable:
            raise ContractViolation(f"repeat {record['repeat']} is {record['status']}: {record['message']}")
        if record[PARAMETERS] is not None and not all(math.isfinite(v) for v in record[PARAMETERS]):
            raise ContractViolation(f"repeat {record['repeat']} stored non-finite parameters")
        if problem.has_reference and not all(math.isfinite(record[name]) for name in names):
            raise ContractViolation(f"repeat {record['repeat']}'s errors against the closed form are not finite")
    with tempfile.TemporaryDirectory(prefix="obsbench-check-") as folder:
        store = ResultStore(Path(folder))
        run_experiment(experiment, store, RunOptions(n_jobs=1, progress=False))
        stored = store.load(experiment)
    for record, (_, row) in zip(records, stored.iterrows()):
        for key in ("status", "seed", "iterations", *names):
            both_nan = isinstance(row[key], float) and np.isnan(row[key]) and np.isnan(record[key])
            if not (row[key] == record[key] or both_nan):
                raise ContractViolation(f"the stored {key} of repeat {record['repeat']} differs from the computed one")
    built_problem, built_solver = experiment.build()
    solutions = built_solver.solve(built_problem, [experiment.seed(0), experiment.seed(1)])
    alone = built_solver.solve(built_problem, [experiment.seed(1)])
    grid = evaluation_grid(built_problem.box, 5)
    if solutions[1].T_hat is None or alone[0].T_hat is None:
        raise ContractViolation(
            "a usable repeat's Solution carries no T_hat: a Solution whose status is ok or max_iterations must hold "
            "its map, T_hat(x) (N, n) -> (N, n)"
        )
    if not np.array_equal(solutions[1].T_hat(grid), alone[0].T_hat(grid)):
        raise ContractViolation(
            "a seed's map depends on the batch it is solved in: the rule is that each repeat's map is a function of "
            "its own seed (draw each seed's randomness from np.random.default_rng(seed), never one generator for "
            "the batch), so that results do not depend on workers or chunks"
        )
    if type(built_solver).stochastic and np.array_equal(solutions[0].T_hat(grid), solutions[1].T_hat(grid)):
        raise ContractViolation(
            "two seeds give the same map, yet the solver declares itself stochastic (stochastic = True): a "
            "stochastic solver's seeds must give different maps; declare stochastic = False for a deterministic one"
        )
    loaded_note = "it stores no map to load back"
    row = stored.iloc[0]
    if row[PARAMETERS] is not None:
        loaded_note = _check_loaded_map(built_solver, built_problem, np.asarray(row[PARAMETERS]), solutions[0], grid)
    return f"{SMOKE_REPEATS} repeats finite and stored, batch-invariant, {loaded_note}"


def _check_loaded_map(solver: Solver, problem: ProblemBase, parameters: np.ndarray, solution, grid) -> str:
    """The pipeline's observer and figures read maps from the stores (Solver.load_map) instead of solving again:
    the loaded map evaluates exactly as the solved one; its torch evaluation (the observer's Newton steps) agrees
    to 16 ulp of the map's scale (torch's kernels may sum in another order than numpy's, by CPU); parameters of
    the wrong length (a store of other settings) are refused."""
    import torch

    try:
        loaded = solver.load_map(problem, parameters)
    except ObsbenchError as error:
        raise ContractViolation(f"load_map refuses its own stored parameters: {error}") from None
    expected = solution.T_hat(grid)
    if not np.array_equal(loaded(grid), expected):
        raise ContractViolation("load_map(stored parameters) does not evaluate as the solved map")
    if hasattr(loaded, "torch"):
        scale = float(np.max(np.abs(expected))) if expected.size else 0.0
        gap = float(np.max(np.abs(loaded.torch(torch.as_tensor(grid)).detach().numpy() - expected)))
        if not gap <= 16 * np.finfo(float).eps * scale:
            tolerance = 16 * np.finfo(float).eps * scale
            raise ContractViolation(
                f"the loaded map's torch evaluation differs from its numpy one by {gap:.3g}, more than 16 ulp of the "
                f"map's scale ({tolerance:.3g}), the agreement the observer's Newton steps on torch rely on: compute "
                "torch() with the same operations as the numpy map"
            )
    try:
        solver.load_map(problem, np.ones(3))
    except ConfigError:
        pass
    else:
        if parameters.size != 3:
            raise ContractViolation("load_map accepts 3 parameters, not its stored count: refuse the wrong length")
    return "the stored map loads back bit for bit"


def smoke_problems(cls: type[Solver], sources: PluginSources | None = None) -> list[str]:
    """The problems a solver's smoke solve runs on: every registered one of a form it accepts."""
    return [name for name, problem in problem_registry(sources).items() if problem.kind in cls.accepts]


def solver_checks(
    cls: type[Solver], problems: list[str], sources: PluginSources | None = None
) -> list[tuple[str, Check]]:
    checks: list[tuple[str, Check]] = [
        ("a final frozen dataclass", lambda: check_declaration(cls)),
        ("its defaults build", lambda: check_defaults_build(cls, sources)),
        ("bad option values refused by name", lambda: check_options_refuse_bad_values(cls, sources)),
    ]
    for name in problems:
        checks.append((f"smoke solve on {name}", lambda name=name: check_smoke_solve(cls.name, name, sources)))
    return checks


def run_check(subject: str, name: str, check: Check) -> CheckResult:
    """One check's outcome; an exception other than a violation is a failure too, named."""
    try:
        return CheckResult(subject, name, True, check())
    except ContractViolation as violation:
        return CheckResult(subject, name, False, str(violation))
    except Exception as error:
        return CheckResult(subject, name, False, f"raised {type(error).__name__}: {error}")


IMPORT_TIMEOUT_S = 20.0  # obsbench check: a plug-in file still importing in its child process after this is hung
_PROBE = (
    "import sys\n"
    "from pathlib import Path\n"
    "from suite.core.registry import PluginLoadError, _load_file\n"
    "try:\n"
    "    _load_file(Path(sys.argv[1]))\n"
    "except (PluginLoadError, OSError):\n"
    "    sys.exit(3)  # the parent's own load reports why, as a failed check\n"
)


def probe_plugin_files(
    sources: PluginSources, timeout: float | None = None
) -> tuple[PluginSources, list[tuple[str, str]]]:
    """Each plug-in file of ``sources`` imported alone in a child process with a time limit: the sources without
    the files that end the process or hang there, and (file, sentence) per such file (how it died: exit status,
    signal, or still importing after ``timeout`` s, default IMPORT_TIMEOUT_S). A file that merely raises stays
    (its own check reports it)."""
    import signal
    import subprocess
    import sys

    from suite.core.registry import plugin_files

    timeout = IMPORT_TIMEOUT_S if timeout is None else timeout
    kept, failures = [], []
    for path in sources.paths:
        if not Path(path).exists():
            kept.append(path)
            continue
        for file in plugin_files(path):
            try:
                done = subprocess.run([sys.executable, "-c", _PROBE, str(file)], capture_output=True, timeout=timeout,
                                      cwd=Path.cwd())  # fmt: skip
            except subprocess.TimeoutExpired:
                failures.append((str(file), f"still importing after {timeout:g} s in a process of its own (an "
                                 "endless loop or a blocking call at import?); left out of the checks"))  # fmt: skip
                continue
            if done.returncode in (0, 3):
                kept.append(str(file))
                continue
            if done.returncode < 0:
                how = f"was killed by signal {signal.Signals(-done.returncode).name}"
            else:
                how = f"ended the process with exit status {done.returncode} (sys.exit or os._exit at import?)"
            tail = done.stderr.decode(errors="replace").strip().splitlines()[-1:] or [""]
            said = f"; its last words: {tail[0]}" if tail[0] else ""
            failures.append((str(file), f"importing it {how}{said}; left out of the checks"))
    return PluginSources(tuple(kept), sources.entry_points), failures


def plugin_checks(
    sources: PluginSources, *, builtin: bool = False, only: tuple[str, ...] = ()
) -> Iterator[tuple[str, str, Check]]:
    """(subject, check name, check) for every plug-in of ``sources`` (those from the paths ``only``, if given; the
    built-ins too with ``builtin``): a file that does not load is a failed check of its own, then each problem's
    checks, then each solver's with smoke solves on the plug-in problems of the forms it accepts (and on the
    built-in bp1 or bp1-bb, for a plug-in solver); a built-in solver gets a smoke solve on each plug-in problem
    it accepts."""
    problems, solvers = problem_registry(sources), solver_registry(sources)

    def chosen(origin_file: str, is_builtin: bool) -> bool:
        if is_builtin:
            return builtin
        return not only or any(_within(origin_file, path) for path in only)

    broken = {**problems.broken, **solvers.broken}
    for file, why in broken.items():
        if chosen(file, _is_builtin_file(file)):
            yield f"plug-in file {file}", "loads", _failing(why)
    mine = [name for name in problems if chosen(problems.origin(name).file, problems.origin(name).builtin)]
    for name in mine:
        subject = f"problem {name} ({problems.origin(name).label})"
        for check_name, check in problem_checks(problems[name], sources):
            yield subject, check_name, check
    plugin_problems = [name for name in mine if not problems.origin(name).builtin]
    for name, cls in solvers.items():
        origin = solvers.origin(name)
        if chosen(origin.file, origin.builtin):
            targets = smoke_problems(cls, sources) if origin.builtin else [
                p for p in [*plugin_problems, "bp1", "bp1-bb"] if p in problems and problems[p].kind in cls.accepts
            ]  # fmt: skip
            subject = f"solver {name} ({origin.label})"
            for check_name, check in solver_checks(cls, list(dict.fromkeys(targets)), sources):
                yield subject, check_name, check
        elif origin.builtin:
            for problem in (p for p in plugin_problems if problems[p].kind in cls.accepts):
                check = functools.partial(check_smoke_solve, name, problem, sources)
                yield f"solver {name} (built-in)", f"smoke solve on {problem}", check


def _within(file: str, path: str) -> bool:
    file_path, root = Path(file).resolve(), Path(path).resolve()
    return file_path == root or root in file_path.parents


def _is_builtin_file(label: str) -> bool:
    from suite.provenance import ROOT

    return Path(label).resolve().parent in (ROOT / "problems", ROOT / "solvers")


def _failing(why: str) -> Check:
    def check() -> str:
        raise ContractViolation(f"it does not load: {why}")

    return check
