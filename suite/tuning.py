"""``obsbench tune``: a solver's declared search space (``Solver.search_space``) searched by Optuna's seeded TPE
within a budget of CPU seconds, on a validation score that never touches the test grid.

The score of a trial: its settings' maps for ``trial_repeats`` seeded repeats (the same seeds for every trial),
each scored by the largest component's Linf error of T on the validation grid where T is known in closed form,
else by the largest component's Linf of the functional equation's residual there; the trial's value is their
median (a failed or non-finite repeat scores inf). The validation grid (``validation_grid``) is equispaced in the
cells' centres, so no point of it is a node of the 20^n Chebyshev test grid (checked on every call).

The budget is CPU seconds of trials, the same for every family: each trial runs in a forked child whose CPU time is
capped at what the budget has left (``capped_trial``), so no trial overshoots it; a trial stopped there scores inf.
Pruning (Optuna's median rule, ``MedianPruner``'s): a trial's repeats run one at a time, each reported as an
intermediate value (the running median of its scores); once PRUNE_AFTER trials have completed, a trial whose
value after repeat k exceeds the median of the earlier trials' values after repeat k stops there (state PRUNED),
and the CPU it saved goes to further trials. The thresholds are fixed when a trial is proposed and checked inside
its own process, so a trial is pruned alike here and on a Dask cluster. A proposal that repeats a finished
trial's settings takes its value at no cost (after EXHAUSTED in a row, a small
discrete space is searched and the study stops); a study also stops after MAX_TRIALS trials. Optuna's own
bookkeeping is not counted.

The study's first trial is the settings it starts from (``starting_point``), so a tuned setting is never worse on
the validation score than the profile's (unless that trial alone outruns the budget). The study lives in Optuna's
RDB storage (SQLite, ``<store>/tuning.db``), one study per problem, solver, base settings and seed: a run with the
same arguments resumes it, counting the CPU seconds its finished trials spent against the budget, and never repeats
one (a trial left running by an interrupted run is marked failed). Each trial's proposal depends only on the seed,
its number and the trials before it (a TPE sampler seeded by both), so two runs of the same study propose the same
trials. With ``parallel`` = k the trials are proposed k at a time (each from the trials finished before its batch),
each capped at 1/k of the budget left, and run side by side: on a Dask cluster (``scheduler``), or one after another
here, with the same trials and values either way. Trials are logged to MLflow as nested runs of the study's parent
(experiment ``obsbench/<problem> · tuning``); a tracking failure is a warning.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from problems import get_problem
from solvers import build_solver, solver_registry
from suite.core import config
from suite.core.errors import ConfigError, ObsbenchError
from suite.core.grids import tensor_grid
from suite.core.search import Tunable, check_space
from suite.core.seeds import repeat_seeds
from suite.evaluation import equation_residual, residual_system

VALIDATION_POINTS = 17  # per axis: odd, against the test grid's 20, so that no node is shared even by chance
STARTUP_TRIALS = 8  # TPE's random trials before it models the history (Optuna's default is 10)
EXHAUSTED = 20  # proposals in a row that repeat a finished trial's settings: the space is searched, stop
MAX_TRIALS = 200  # a study also stops here: a cheap family's 200 trials search its space as well as thousands
PRUNE_AFTER = 5  # completed trials before any is pruned (MedianPruner's n_startup_trials default)


def validation_grid(box, size: int = VALIDATION_POINTS) -> np.ndarray:
    """The centres of a size^n cell partition of ``box``: no node of the 20^n Chebyshev test grid is among them
    (tests/test_tuning.py checks it on every built-in problem; the tuning itself never builds the test grid)."""
    axes = [low + (np.arange(size) + 0.5) / size * (high - low) for low, high in box.as_pairs()]
    return tensor_grid(axes)


def validation_score(problem, T_hat, points: np.ndarray, system=None, images: np.ndarray | None = None) -> float:
    """The largest component's Linf error of T on ``points`` where T is known, else of the equation's residual
    (inf where not finite); ``system`` and ``images``: the residual's simulator and its Phi at the points, where
    the caller has them already (one simulator call serves every repeat)."""
    with np.errstate(all="ignore"):
        if problem.has_reference:
            error = np.asarray(T_hat(points), dtype=np.float64) - problem.reference_T(points)
        else:
            system = system or residual_system(problem.model_form or problem.name)
            error = equation_residual(system, T_hat, points, images)
    value = float(np.max(np.abs(error))) if error.size else math.inf
    return value if math.isfinite(value) else math.inf


@dataclass(frozen=True)
class TuneSpec:
    """One tuning study: the solver's search space on one problem, on top of ``base`` settings."""

    problem: str
    solver: str
    budget: float  # CPU seconds of trials
    seed: int = 0
    trial_repeats: int = 2
    base: Mapping[str, str] = field(default_factory=dict)
    parallel: int = 1  # trials proposed together and run side by side (a Dask cluster's workers)
    prune: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.parallel, int) or isinstance(self.parallel, bool) or self.parallel < 1:
            raise ConfigError(f"--parallel must be a positive integer (trials run side by side), got {self.parallel!r}")
        if not (isinstance(self.budget, int | float) and math.isfinite(self.budget) and self.budget > 0):
            raise ConfigError(f"--budget must be a positive number of CPU seconds, got {self.budget!r}")
        if not isinstance(self.trial_repeats, int) or self.trial_repeats < 1:
            raise ConfigError(f"--trial-repeats must be a positive integer, got {self.trial_repeats!r}")

    @cached_property
    def study_name(self) -> str:
        """The problem, solver and seed, and a hash of what else decides its trials: the base settings, the
        repeats per trial, the search space and the code the trials run (suite/provenance.py's digest), so that
        a run resumes only a study of the same code and space, and a change of either starts a new one."""
        from suite.pipeline.profiles import problem_for
        from suite.provenance import code_digest

        code = code_digest(problem_for(self.problem, self.solver), self.solver)
        space = repr(sorted(solver_registry()[self.solver].search_space.items()))
        base = json.dumps(dict(sorted(self.base.items())), sort_keys=True)
        how = f"{self.trial_repeats}|{self.parallel}|{'prune' if self.prune else 'full'}"
        digest = hashlib.sha256(f"{base}|{how}|{space}|{code}".encode()).hexdigest()[:10]
        return f"{self.problem}__{self.solver}__seed={self.seed}__{digest}"

    def space(self) -> Mapping[str, Tunable]:
        """The solver's search space, checked (a bad range refused by name); a trial's values override ``base``
        (the settings it starts from: a profile's, or --set), which sets every other option."""
        cls = solver_registry()[self.solver]
        options = set(config.field_names(cls)) - set(cls.unused_settings)
        check_space(self.solver, cls.search_space, options)
        return dict(cls.search_space)


@dataclass(frozen=True)
class TuneResult:
    spec: TuneSpec
    best: dict[str, str]  # the best trial's sampled settings (--set text)
    score: float
    trials: int
    cpu_seconds: float
    storage: str

    def set_line(self) -> str:
        return " ".join(f"--set {key}={value}" for key, value in self.best.items())

    def params_block(self) -> str:
        settings = ", ".join(f"{key}: {value}" for key, value in {**self.spec.base, **self.best}.items())
        return f"      {self.spec.solver}:\n        settings: {{{settings}}}"

    def as_record(self) -> dict:
        return {"settings": self.best, "score": self.score if math.isfinite(self.score) else None,
                "trials": self.trials, "cpu_seconds": self.cpu_seconds, "budget": self.spec.budget}  # fmt: skip


def _sampled(trial, space: Mapping[str, Tunable]) -> dict[str, str]:
    """The trial's settings as --set text."""
    values = {}
    for key, tunable in space.items():
        if tunable.choices:
            values[key] = str(trial.suggest_categorical(key, [str(c) for c in tunable.choices]))
        elif tunable.integer:
            values[key] = str(trial.suggest_int(key, int(tunable.low), int(tunable.high), log=tunable.log))
        else:
            values[key] = repr(
                float(trial.suggest_float(key, float(tunable.low), float(tunable.high), log=tunable.log))
            )
    return values


def trial_value(
    spec: TuneSpec, settings: Mapping[str, str], thresholds: tuple[float, ...] = ()
) -> tuple[float, str, list[float]]:
    """(the trial's validation score, a note: empty, or why it failed, the intermediate values) for ``settings``
    on top of the base: its repeats one at a time (a repeat's result does not depend on its batch), the running
    median of their scores after each; it stops early (note "pruned") where a value exceeds ``thresholds[k]``."""
    from suite.pipeline.profiles import problem_for

    problem = get_problem(problem_for(spec.problem, spec.solver))
    try:
        solver = build_solver(spec.solver, {**spec.base, **settings})
    except ObsbenchError as error:
        return math.inf, str(error), []
    # seeds of their own (not the experiments' repeats 0, 1, ...), so no reported repeat was seen by the tuning
    seeds = repeat_seeds(spec.seed, problem.name, f"{spec.solver} (tuning)", spec.trial_repeats)
    points = validation_grid(problem.box)
    system = None if problem.has_reference else residual_system(problem.model_form or problem.name)
    images = None if system is None else system.step(points)
    scores, values = [], []
    for step, seed in enumerate(seeds):
        try:
            (solution,) = solver.solve(problem, [seed])
        except ObsbenchError as error:
            return math.inf, str(error), values
        usable = solution.status.usable and solution.T_hat is not None
        scores.append(validation_score(problem, solution.T_hat, points, system, images) if usable else math.inf)
        values.append(float(np.median(scores)))
        if step < len(seeds) - 1 and step < len(thresholds) and values[-1] > thresholds[step]:
            return values[-1], "pruned", values
    return values[-1], "", values


def prune_thresholds(study, spec: TuneSpec) -> tuple[float, ...]:
    """Per repeat k (the last excepted), the median of the earlier trials' values after repeat k: Optuna's
    median rule, once PRUNE_AFTER trials have completed (none before, nor without ``spec.prune``)."""
    import optuna

    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    trials = study.get_trials(deepcopy=False, states=states)
    complete = sum(t.state == optuna.trial.TrialState.COMPLETE for t in trials)
    if not spec.prune or complete < PRUNE_AFTER:
        return ()
    medians = []
    for step in range(spec.trial_repeats - 1):
        seen = [t.intermediate_values[step] for t in trials if step in t.intermediate_values]
        medians.append(float(np.median(seen)) if seen else math.inf)
    return tuple(medians)


def tune(
    spec: TuneSpec,
    store: Path,
    *,
    tracking_uri: str | None = None,
    track: bool = True,
    warn: Callable[[str], None] = print,
    progress: Callable[[str], None] | None = None,
    client=None,
) -> TuneResult:
    """Run (or resume) the study of ``spec`` until its trials have spent the budget's CPU seconds; with a Dask
    ``client`` each batch of ``spec.parallel`` trials runs on its workers."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    space = spec.space()
    store.mkdir(parents=True, exist_ok=True)
    storage = storage_url(store)
    study = optuna.create_study(study_name=spec.study_name, storage=storage, direction="minimize",
                                load_if_exists=True)  # fmt: skip
    for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study._storage.set_trial_state_values(trial._trial_id, optuna.trial.TrialState.FAIL)  # interrupted
    if not study.get_trials(deepcopy=False):
        study.enqueue_trial(starting_point(spec, space))  # the first trial: the settings it starts from
    logger = _TrialLogger(spec, tracking_uri, warn) if track else None
    if client is None:
        _warm(spec)
    else:
        client.run(_warm, spec)  # every worker, so that no trial there pays for the imports and compiling
    used, repeated = _spent(study), _trailing_duplicates(study)  # a study that ended exhausted stays so
    number = len(study.get_trials(deepcopy=False))
    while used < spec.budget and repeated < EXHAUSTED and number < MAX_TRIALS:
        thresholds = prune_thresholds(study, spec)
        batch, runs = [], []
        for _ in range(min(spec.parallel, MAX_TRIALS - number)):
            sampler = optuna.samplers.TPESampler(seed=_trial_seed(spec.seed, number), n_startup_trials=STARTUP_TRIALS)
            study = optuna.load_study(study_name=spec.study_name, storage=storage, sampler=sampler)
            trial = study.ask()
            settings = _sampled(trial, space)
            batch.append((trial, settings, _same_settings(study, settings)))
            if batch[-1][2] is None:
                runs.append(settings)
            number += 1
        cap = (spec.budget - used) / spec.parallel
        if client is None:
            outcomes = [capped_trial(spec, settings, cap, thresholds) for settings in runs]
        else:
            futures = [client.submit(capped_trial, spec, settings, cap, thresholds, pure=False) for settings in runs]
            outcomes = client.gather(futures)
        outcomes = iter(outcomes)
        for trial, settings, earlier in batch:
            if earlier is not None:  # proposed again (a small discrete space): its value, at no cost
                value, failure, cpu, values = earlier.value, "", 0.0, []
                trial.set_user_attr("duplicate_of", earlier.number)
                repeated += 1
            else:
                value, failure, cpu, values = next(outcomes)
                repeated = 0
            used += cpu
            _tell(study, trial, settings, value, failure, cpu, values)
            if logger is not None and earlier is None:
                logger.log(trial.number, settings, value, cpu, failure)
            if progress is not None:
                shown = f"{value:.3g}" if math.isfinite(value) else f"failed ({failure or 'non-finite'})"
                if failure == "pruned":
                    shown = f"pruned after {len(values)} of {spec.trial_repeats} repeats at {value:.3g}"
                progress(f"trial {trial.number}: {shown} in {cpu:.1f} s CPU ({used:.0f} of {spec.budget:g} s)")
    best, score = best_settings(study)
    if logger is not None:
        logger.finish(best, score, used)
    return TuneResult(spec, best, score, len(study.get_trials(deepcopy=False)), used, storage)


def storage_url(store: Path) -> str:
    """The Optuna RDB storage of the studies in ``store``."""
    return f"sqlite:///{(store / 'tuning.db').resolve()}"


def best_settings(study) -> tuple[dict[str, str], float]:
    """The best completed trial's settings and validation score (the earliest of equal ones); ({}, inf) if none."""
    import optuna

    complete = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    if not complete:
        return {}, math.inf
    best = min(complete, key=lambda t: (t.value, t.number))
    return dict(best.user_attrs["settings"]), float(best.value)


def _tell(study, trial, settings: dict, value: float, failure: str, cpu: float, values: list[float]) -> None:
    """The trial's outcome into the study: COMPLETE with its value, PRUNED with its intermediate values, or FAIL."""
    import optuna

    trial.set_user_attr("cpu_seconds", cpu)
    trial.set_user_attr("settings", settings)
    for step, intermediate in enumerate(values):
        trial.report(intermediate if math.isfinite(intermediate) else float("inf"), step)
    if failure and failure != "pruned":
        trial.set_user_attr("failure", failure)
    if failure == "pruned":
        study.tell(trial, state=optuna.trial.TrialState.PRUNED)
    elif math.isfinite(value):
        study.tell(trial, value)
    else:
        study.tell(trial, state=optuna.trial.TrialState.FAIL)


def log_study(spec: TuneSpec, store: Path, tracking_uri: str | None = None, warn: Callable[[str], None] = print) -> int:
    """Log a stored study's finished trials to MLflow (the parent and a nested run per trial), those not logged
    yet: the pipeline's studies, which run in worker processes, are logged from its parent here. Returns how many
    trials were logged."""
    import optuna

    study = optuna.load_study(study_name=spec.study_name, storage=storage_url(store))
    logger = _TrialLogger(spec, tracking_uri, warn)
    done = logger.logged()
    finished = [
        t
        for t in study.get_trials(deepcopy=False)
        if t.state.is_finished() and t.number not in done and "duplicate_of" not in t.user_attrs
    ]  # a duplicate proposal cost nothing and is not logged (as in ``tune``)
    for trial in finished:
        value = trial.value if trial.value is not None else math.inf
        failure = trial.user_attrs.get("failure", "pruned" if trial.state == optuna.trial.TrialState.PRUNED else "")
        logger.log(trial.number, trial.user_attrs.get("settings", {}), value, trial.user_attrs.get("cpu_seconds", 0.0),
                   failure)  # fmt: skip
    best, score = best_settings(study)
    if best:
        logger.finish(best, score, _spent(study))
    return len(finished)


def _warm(spec: TuneSpec) -> None:
    """One smoke solve here, before the trials (not counted): the trials' forked children inherit its imports
    and loaded compiled kernels, so none pays for them (a family whose first call compiles would otherwise pay
    seconds of every trial's budget for it). A failure here is left to the trials to report."""
    from solvers.pinn import single_threaded
    from suite.pipeline.profiles import problem_for

    with single_threaded():  # imports torch and threadpoolctl here, so no trial pays for them
        pass
    try:
        problem = get_problem(problem_for(spec.problem, spec.solver))
        smoke = dict(solver_registry()[spec.solver].smoke_settings)
        build_solver(spec.solver, {**spec.base, **smoke}).solve(problem, [0])
    except Exception:  # noqa: BLE001 - the trials report what is wrong with their own settings
        return


def starting_point(spec: TuneSpec, space: Mapping[str, Tunable]) -> dict:
    """The base settings (the solver's defaults where the base is silent) as the study's first trial, for the
    settings of the space they lie in: so a tuned setting is never worse on the validation score than the one
    it started from (a setting outside its range is left to the sampler)."""
    values = config.settings(build_solver(spec.solver, dict(spec.base)))
    point = {}
    for key, tunable in space.items():
        value = values.get(key)
        if tunable.choices:
            text = config.as_text(value).lower()
            match = [choice for choice in map(str, tunable.choices) if choice.lower() == text]
            if match:
                point[key] = match[0]
        elif isinstance(value, int | float) and tunable.low <= value <= tunable.high:
            point[key] = int(value) if tunable.integer else float(value)
    return point


def _same_settings(study, settings: dict):
    import optuna

    """The first finished trial with exactly these settings, or None."""
    for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
        if trial.user_attrs.get("settings") == settings and "duplicate_of" not in trial.user_attrs:
            return trial
    return None


def capped_trial(
    spec: TuneSpec, settings: Mapping[str, str], seconds: float, thresholds: tuple[float, ...] = ()
) -> tuple[float, str, float, list[float]]:
    """(score, failure note, CPU seconds, intermediate values) of one trial, run in a forked child whose CPU time is
    capped at the budget left (RLIMIT_CPU, whole seconds, at least 1): no trial spends more than the budget has, so
    every family gets the same CPU. The trial's CPU is the child's own process time around its solve and scoring
    (the fork's copy-on-write faults and its exit, a fixed cost per trial, are not counted); a child stopped at the
    cap is charged its whole resource usage and scores inf."""
    import resource
    import signal

    limit = max(1, math.ceil(seconds))
    reader, writer = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: the parent's imports and compiled kernels are inherited, nothing is loaded again
        try:
            os.close(reader)
            resource.setrlimit(resource.RLIMIT_CPU, (limit, limit + 1))
            from solvers.pinn import single_threaded

            started = time.process_time()
            with single_threaded():  # one BLAS and torch thread: a trial's CPU is its work, not idle threads' spinning
                value, failure, values = trial_value(spec, settings, thresholds)
            spent = time.process_time() - started
            values = [v if math.isfinite(v) else None for v in values]
            os.write(writer, json.dumps([value if math.isfinite(value) else None, failure, spent, values]).encode())
        except BaseException as error:  # noqa: BLE001 - reported to the parent as the trial's failure
            os.write(writer, json.dumps([None, f"{type(error).__name__}: {error}", None, []]).encode())
        finally:
            os._exit(0)
    os.close(writer)
    with os.fdopen(reader, "rb") as pipe:
        payload = pipe.read()
    _, status, usage = os.wait4(pid, 0)
    cpu = usage.ru_utime + usage.ru_stime
    if os.WIFSIGNALED(status):
        stopped = os.WTERMSIG(status)
        why = "the budget's CPU seconds ran out" if stopped in (signal.SIGXCPU, signal.SIGKILL) else "it died"
        return math.inf, f"stopped by signal {signal.Signals(stopped).name} after {cpu:.1f} CPU s ({why})", cpu, []
    try:
        value, failure, spent, values = json.loads(payload.decode())
    except ValueError:
        return (
            math.inf,
            f"the trial's process ended without a result (exit status {os.waitstatus_to_exitcode(status)})",
            cpu,
            [],
        )
    values = [math.inf if v is None else float(v) for v in values]
    # the trial's own CPU (its solve and scoring), not the fork's copy-on-write faults and its exit
    return (math.inf if value is None else float(value)), failure, cpu if spent is None else float(spent), values


def _trailing_duplicates(study) -> int:
    """How many of the study's last trials repeated a finished trial's settings (EXHAUSTED of them end it)."""
    count = 0
    for trial in reversed(study.get_trials(deepcopy=False)):
        if "duplicate_of" not in trial.user_attrs:
            break
        count += 1
    return count


def _spent(study) -> float:
    return float(sum(t.user_attrs.get("cpu_seconds", 0.0) for t in study.get_trials(deepcopy=False)))


def _trial_seed(seed: int, number: int) -> int:
    return int(np.random.SeedSequence([seed, number, 0x7E5E]).generate_state(1)[0])


class _TrialLogger:
    """The study as an MLflow parent run with a nested run per trial; a failure is one warning, then silence."""

    def __init__(self, spec: TuneSpec, tracking_uri: str | None, warn: Callable[[str], None]) -> None:
        self.spec, self.warn, self.client, self.parent = spec, warn, None, None
        try:
            from mlflow.tracking import MlflowClient

            from suite.tracking import _quiet_mlflow_store as quiet_mlflow
            from suite.tracking import check_tracking_uri

            with quiet_mlflow():
                self.client = MlflowClient(tracking_uri=check_tracking_uri(tracking_uri))
                name = f"obsbench/{spec.problem} · tuning"
                found = self.client.get_experiment_by_name(name)
                experiment = found.experiment_id if found else self.client.create_experiment(name)
                self.experiment = experiment
                runs = self.client.search_runs(
                    [experiment], filter_string=f"tags.`obsbench.study` = '{spec.study_name}'", max_results=1
                )
                if runs:
                    self.parent = runs[0].info.run_id
                else:
                    run = self.client.create_run(
                        experiment, run_name=f"tune · {spec.solver}",
                        tags={"obsbench.study": spec.study_name, "obsbench.kind": "tuning",
                              "mlflow.note.content": f"Optuna TPE over {spec.solver}'s search space on {spec.problem}"},
                    )  # fmt: skip
                    self.parent = run.info.run_id
                    for key, value in {"budget_cpu_s": spec.budget, "seed": spec.seed, **spec.base}.items():
                        self.client.log_param(self.parent, key, value)
        except Exception as error:  # a tracking failure costs no tuning
            self._fail(error)

    def logged(self) -> set[int]:
        """The trial numbers already logged under the parent."""
        if self.client is None:
            return set()
        runs = self.client.search_runs(
            [self.experiment], filter_string=f"tags.`mlflow.parentRunId` = '{self.parent}'", max_results=5000
        )
        return {int(run.data.tags["obsbench.trial"]) for run in runs if "obsbench.trial" in run.data.tags}

    def _fail(self, error: Exception) -> None:
        self.warn(f"MLflow tracking of the study failed ({type(error).__name__}: {error}); the study is stored")
        self.client = None

    def log(self, number: int, settings: dict, value: float, cpu: float, failure: str) -> None:
        if self.client is None:
            return
        try:
            from suite.tracking import _quiet_mlflow_store as quiet_mlflow

            with quiet_mlflow():
                run = self.client.create_run(
                    self.experiment, run_name=f"trial {number:03d} · {self.spec.solver}",
                    tags={"mlflow.parentRunId": self.parent, "obsbench.trial": str(number)},
                )  # fmt: skip
                for key, item in settings.items():
                    self.client.log_param(run.info.run_id, key, item)
                self.client.log_metric(run.info.run_id, "cpu_seconds", cpu)
                if failure == "pruned":
                    self.client.set_tag(run.info.run_id, "obsbench.pruned", "true")
                if math.isfinite(value):
                    self.client.log_metric(run.info.run_id, "validation_score", value)
                failed = (failure and failure != "pruned") or not math.isfinite(value)
                self.client.set_terminated(run.info.run_id, "FAILED" if failed else "FINISHED")
        except Exception as error:
            self._fail(error)

    def finish(self, best: dict, score: float, used: float) -> None:
        if self.client is None:
            return
        try:
            from suite.tracking import _quiet_mlflow_store as quiet_mlflow

            with quiet_mlflow():
                self.client.log_metric(self.parent, "cpu_seconds", used)
                if math.isfinite(score):
                    self.client.log_metric(self.parent, "best_validation_score", score)
                self.client.set_tag(self.parent, "obsbench.best", json.dumps(best))
        except Exception as error:
            self._fail(error)
