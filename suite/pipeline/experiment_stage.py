"""Stage ``experiment``: a profile's experiments into ``results/<profile>/P__S/`` (resumable), each logged to MLflow
(a tracking failure is a warning: the store keeps the results, ``obsbench sync`` logs later).

dvc.yaml runs every experiment of a profile in one stage, so in one process: the interpreter, torch, MLflow and
the two loky workers start once instead of once per experiment (on the quick profile 14.6 s against 76.6 s for
its 8 experiments as 8 processes, on this 2-core machine). Which repeats run is still decided per experiment by
its store: a complete, current store costs a read, so a changed setting recomputes only what it changed."""

from __future__ import annotations

import dataclasses

from suite.core.errors import ConfigError, StoreError
from suite.experiment import Experiment
from suite.pipeline import profiles
from suite.pipeline.profiles import Profile, experiment_for, stage_scheduler, store_for
from suite.reporting import count
from suite.run_options import RunOptions
from suite.store import ResultStore
from suite.tracked import TrackingLogger, run_tracked

# LM iterations of the repeat that compiles the PINN loops ahead of the experiments (_compile_ahead)
COMPILE_ITERATIONS = 2


def run_options(profile: Profile) -> RunOptions:
    """Where the stage's repeats run: on the cluster of ``stage_scheduler``, or on the profile's ``n_jobs`` loky
    workers here."""
    scheduler = stage_scheduler(profile)
    if scheduler:
        return RunOptions(backend="dask", scheduler=scheduler)  # one chunk per worker thread of the cluster at once
    return RunOptions(n_jobs=profile.n_jobs)


def stage_experiments(
    profile: Profile,
    problems: tuple[str, ...] | None = None,
    solvers: tuple[str, ...] | None = None,
    repeats: int | None = None,
) -> None:
    """The profile's experiments (problems x solvers, or only the given ones), one after the other. Every one
    is built and validated before the first trains, so a bad setting in the last costs no training.
    ``repeats`` computes only the first N of each experiment's repeats (a later full run resumes from them)."""
    for asked, known, what in ((problems, profile.problems, "problem"), (solvers, tuple(profile.solvers), "solver")):
        unknown = [item for item in asked or () if item not in known]
        if unknown:
            raise ConfigError(
                f"profile {profile.name!r} defines no {what} {', '.join(map(repr, unknown))}; "
                f"its {what}s: {', '.join(known)}"
            )
    experiments = []
    if profile.tune_budget is not None:  # a verdict: every applicable pair at its settings and tuned
        from suite.pipeline.verdict_stage import verdict_experiments

        chosen = [item for item in verdict_experiments(profile)
                  if (not problems or item[0] in problems) and (not solvers or item[1] in solvers)]  # fmt: skip
    else:
        chosen = [
            (problem, solver, experiment_for(profile, problem, solver))
            for problem in problems or profile.problems
            for solver in solvers or tuple(profile.solvers)
        ]
    for problem, solver, experiment in chosen:
        if repeats is not None:
            experiment = experiment.with_repeats(min(repeats, experiment.repeats))
        experiments.append((problem, solver, experiment))
    _compile_ahead(profile, experiments)
    with TrackingLogger() as logger:  # one logger process for the stage's MLflow calls
        for problem, solver, experiment in experiments:
            _run_one(profile, problem, solver, experiment, logger)
    if profile.tune_budget is not None and not problems and not solvers and repeats is None:
        _remove_retuned(profile, experiments)


def _remove_retuned(profile: Profile, experiments: list[tuple[str, str, Experiment]]) -> None:
    """A verdict's stores of settings no longer tuned (a retune chose others): removed, so that the committed
    stores are exactly what the verdict reads."""
    kept = {store_for(profile.name, problem, solver).path(experiment).resolve() for problem, solver, experiment
            in experiments}  # fmt: skip
    for path in ResultStore(profile.results).files():
        if path.resolve() not in kept:
            path.unlink()
            print(f"{path.relative_to(profile.results)}: settings no longer tuned, removed")


def _compile_ahead(profile: Profile, experiments: list[tuple[str, str, Experiment]]) -> None:
    """Before the first training on two or more loky workers: one worker compiles (or loads) the PINN loops, by
    running :func:`compile_ahead_experiment`'s one repeat as a chunk (not stored), while another compiles the
    observer's Newton loops. On an empty numba cache (a fresh clone) both workers would otherwise compile the PINN
    loops at the same time, and the observer stage's two workers then the Newton loops (about 20 s of a core
    each): this way each is compiled once, and the later processes load it. A failure here is a warning: the
    loops then compile where they are first called, as without this step."""
    short = compile_ahead_experiment(profile, experiments)
    if short is None:
        return
    import joblib

    from suite.runner import loky_workers, run_chunk

    tasks = [joblib.delayed(run_chunk)(short, [0], 1), joblib.delayed(_compile_observer)()]
    try:
        with loky_workers(inner_max_num_threads=1):  # the runner's own pool, which the experiments then reuse
            joblib.Parallel(n_jobs=2)(tasks)
    except Exception as error:
        print(f"warning: compiling ahead failed ({type(error).__name__}: {error}); the loops compile on first use")


def compile_ahead_experiment(profile: Profile, experiments: list[tuple[str, str, Experiment]]) -> Experiment | None:
    """The first experiment of a PINN solver with repeats still to train, cut to COMPILE_ITERATIONS iterations;
    None where nothing would gain: one worker, a Dask cluster (its workers keep their own caches), or no PINN
    repeat left to train."""
    from solvers.pinn import PinnSolver

    if run_options(profile).backend != "loky" or profile.n_jobs < 2:
        return None
    for problem, solver, experiment in experiments:
        if isinstance(experiment.build()[1], PinnSolver) and _has_work(profile, problem, solver, experiment):
            settings = {**dict(experiment.settings), "max_iterations": str(COMPILE_ITERATIONS)}
            return dataclasses.replace(experiment, settings=tuple(sorted(settings.items())))
    return None


def _has_work(profile: Profile, problem: str, solver: str, experiment: Experiment) -> bool:
    try:
        return bool(profiles.store_for(profile.name, problem, solver).missing(experiment))
    except StoreError:  # made by other code or settings: _run_one moves it aside and recomputes
        return True


def _compile_observer() -> None:
    """The observer's compiled maps of a network and of a polynomial: their constructors load or compile every
    loop the observer stage calls (values, Jacobians, Newton)."""
    import numpy as np

    from solvers.network import Architecture
    from suite.newton_kernel import CompiledMap

    architecture = Architecture(2, (5, 5))
    CompiledMap.of_network(architecture, np.linspace(-1, 1, architecture.parameter_count))
    CompiledMap.of_polynomial(np.ones((2, 3)), np.array([[1, 0], [0, 1], [1, 1]]))


def stage_experiment(profile: Profile, problem: str, solver: str, repeats: int | None = None) -> None:
    """One experiment of the profile (``repeats``: as in :func:`stage_experiments`)."""
    stage_experiments(profile, (problem,), (solver,), repeats)


def _run_one(profile: Profile, problem: str, solver: str, experiment: Experiment, logger: TrackingLogger) -> None:
    store = profiles.store_for(profile.name, problem, solver)  # looked up here so that a test can point it elsewhere
    path = store.path(experiment)
    if path.exists():
        previous = store.read_file(path)
        if set(previous["fingerprint"].astype(str)) != {experiment.fingerprint}:
            stale = path.with_name(path.name + ".stale")
            path.replace(stale)  # the code or a default changed: recompute, keep the old results beside
            print(
                f"{path} was made by other code or settings; moved to {stale.name}, recomputing. If the change "
                f"alters no number, stop here, move it back and run `obsbench restamp --store {store.root}`, which "
                "checks that on a sample of repeats and keeps the results"
            )
    run = run_tracked(
        experiment,
        store,
        run_options(profile),
        warn=lambda text: print(f"warning: {text}"),
        profile=profile.name,
        logger=logger,
    )
    report = run.report
    print(
        f"{experiment.label}: {count(len(report.frame), 'repeat')} ({report.computed} computed), "
        f"{report.failures} failed, {report.seconds:.1f} s"
    )
    if run.uri is not None:
        print(f"  MLflow: {count(run.children_logged, 'repeat run')} logged in {run.logging_seconds:.1f} s")
