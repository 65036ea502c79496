"""Stage ``tune``: every applicable (problem, solver) pair of a profile that declares ``tune: {budget: SECONDS}``
tuned by ``obsbench tune``'s study (suite/tuning.py) with that same CPU budget, on top of the profile's settings;
``results/tuning/<profile>/tuned.json`` holds the best settings per pair, each study's Optuna storage beside it
(an interrupted stage resumes). suite/pipeline/verdict_stage.py runs and tabulates the verdict from it."""

from __future__ import annotations

import json
from pathlib import Path

from solvers import solver_registry
from suite.core.errors import ConfigError
from suite.pipeline.profiles import ROOT, Profile, problem_for, stage_scheduler


def tuning_folder(profile: str) -> Path:
    """Where a profile's tuning studies and ``tuned.json`` live (a DVC output of their own, beside the stores)."""
    return ROOT / "results" / "tuning" / profile


def applicable_pairs(profile: Profile) -> tuple[list[tuple[str, str]], list[str]]:
    """The (problem, solver) pairs of the profile a solver can run (its form, or a registered twin's), and one
    line per pair left out."""
    pairs, skipped = [], []
    for problem in profile.problems:
        for solver in profile.solvers:
            try:
                problem_for(problem, solver, profile.sources)
            except ConfigError:
                accepts = ", ".join(solver_registry(profile.sources)[solver].accepts)
                skipped.append(f"{problem} {solver}: left out ({solver} takes {accepts} problems only)")
                continue
            pairs.append((problem, solver))
    return pairs, skipped


def _spec(profile: Profile, problem: str, solver: str):
    from suite.tuning import TuneSpec

    return TuneSpec(problem, solver, profile.tune_budget, 0, profile.tune_repeats,
                    profile.solvers[solver].settings_for(problem))  # fmt: skip


def _tune_one(profile: Profile, problem: str, solver: str, folder: Path) -> tuple[str, str, dict]:
    from suite.tuning import tune

    spec = _spec(profile, problem, solver)
    result = tune(spec, folder / spec.study_name, track=False, warn=print)
    return problem, solver, result.as_record()


def _log_studies(profile: Profile, pairs: list[tuple[str, str]], folder: Path) -> None:
    """Every study's trials into MLflow from this process (the workers' studies are logged here, one writer to the
    tracking store); a tracking failure is a warning, the studies are stored."""
    from suite.tuning import log_study

    warned = []
    for problem, solver in pairs:
        spec = _spec(profile, problem, solver)
        logged = log_study(spec, folder / spec.study_name, warn=warned.append)
        if warned:
            print(f"warning: {warned[0]}")
            return
        print(f"MLflow: {problem} {solver}: {logged} trials logged")


def stage_tune(profile: Profile) -> None:
    """Every applicable pair's study with the profile's budget (in parallel over its n_jobs loky workers), then
    ``tuned.json``: {problem: {solver: {settings, score, trials, cpu_seconds, budget}}}."""
    if profile.tune_budget is None:
        raise ConfigError(f"profile {profile.name!r} declares no tune: {{budget: SECONDS}}; nothing to tune")
    import joblib

    from solvers.pinn import single_threaded

    folder = tuning_folder(profile.name)
    folder.mkdir(parents=True, exist_ok=True)
    pairs, skipped = applicable_pairs(profile)
    print("\n".join(skipped))
    for problem, solver in pairs:  # every search space checked before the first trial
        from suite.tuning import TuneSpec

        TuneSpec(problem, solver, profile.tune_budget, 0, profile.tune_repeats).space()
    from suite.runner import stage_tasks

    with single_threaded(), stage_tasks(stage_scheduler(profile)) as n_jobs:
        done = joblib.Parallel(n_jobs=n_jobs(profile.n_jobs))(
            joblib.delayed(_tune_one)(profile, problem, solver, folder) for problem, solver in pairs
        )
    _log_studies(profile, pairs, folder)
    tuned: dict[str, dict] = {}
    for problem, solver, record in done:
        tuned.setdefault(problem, {})[solver] = record
        print(f"{problem} {solver}: {record['trials']} trials, {record['cpu_seconds']:.1f} CPU s, score "
              f"{record['score']}, {record['settings']}")  # fmt: skip
    (folder / "tuned.json").write_text(json.dumps(tuned, indent=2, sort_keys=True) + "\n")
