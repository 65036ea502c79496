"""Stage ``experiment --problem P --solver S``: the profile's experiment into ``results/<profile>/P__S/`` (resumable),
logged to MLflow (a tracking failure is a warning: the store keeps the results, ``obsbench sync`` logs later)."""

from __future__ import annotations

from suite.pipeline import profiles
from suite.pipeline.profiles import Profile, experiment_for
from suite.reporting import count
from suite.run_options import RunOptions
from suite.tracked import run_tracked


def stage_experiment(profile: Profile, problem: str, solver: str, repeats: int | None = None) -> None:
    """``repeats`` computes only the first N of the profile's repeats (a later full run resumes from them)."""
    experiment = experiment_for(profile, problem, solver)
    if repeats is not None:
        experiment = experiment.with_repeats(min(repeats, experiment.repeats))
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
    run = run_tracked(experiment, store, RunOptions(n_jobs=profile.n_jobs), warn=lambda text: print(f"warning: {text}"))
    report = run.report
    print(
        f"{experiment.label}: {count(len(report.frame), 'repeat')} ({report.computed} computed), "
        f"{report.failures} failed, {report.seconds:.1f} s"
    )
    if run.uri is not None:
        print(f"  MLflow: {count(run.children_logged, 'repeat run')} logged in {run.logging_seconds:.1f} s")
