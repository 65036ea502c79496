"""params.yaml's profiles, the experiments and stores they name, and what the report says about them."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import yaml

from problems import problem_registry
from solvers import solver_registry
from suite import reporting
from suite.core.errors import ConfigError, require_integer
from suite.core.registry import PluginSources, require_plugin_paths
from suite.experiment import Experiment
from suite.filter_kinds import FILTERS
from suite.provenance import code_digest
from suite.store import ResultStore, parameter_matrix, reproduction_differences

ROOT = Path(__file__).resolve().parents[2]
INVERSES = ("newton", "decoder", "both")  # the observer comparison's inverses (ObserverSpec.inverse)


@dataclass(frozen=True)
class SolverSpec:
    repeats: int
    settings: dict = field(default_factory=dict)
    per_problem: dict = field(default_factory=dict)  # problem -> settings that override ``settings`` there

    def settings_for(self, problem: str) -> dict:
        return {**self.settings, **self.per_problem.get(problem, {})}


@dataclass(frozen=True)
class ObserverSpec:
    networks: int = 10  # repeats whose networks run the convergence study
    grid: int = 7
    horizon: int = 60
    steps: int = 50
    restarts_per_axis: int = 3  # the restart grid of the inverse compared with the paper's Newton
    basin_grid: int = 15  # initial states per axis of the basin map (exact T, both inverses)
    filters: tuple[str, ...] = FILTERS  # the classical baselines run from the same grid (suite.kalman)
    # the robustness study (suite.robustness): measurement noise levels (standard deviations), noise seeds per
    # level, initial states per axis inside the domain and over the domain widened by outside_margin widths
    noise_levels: tuple[float, ...] = (0.0, 0.001, 0.01)
    noise_filters: tuple[str, ...] = ("ekf",)  # the UKF (filterpy, one trajectory at a time) costs 2-3x the EKF
    noise_seeds: int = 5
    noise_grid: int = 3
    outside_margin: float = 0.5
    # the inverses of the comparison table: newton (the paper's, and with restarts), decoder (a learned inverse
    # network per map, suite.decoder) or both
    inverse: str = "both"

    def __post_init__(self) -> None:
        object.__setattr__(self, "filters", tuple(self.filters))
        object.__setattr__(self, "noise_filters", tuple(self.noise_filters))
        object.__setattr__(self, "noise_levels", tuple(float(v) for v in self.noise_levels))
        if self.inverse not in INVERSES:
            raise ConfigError(
                f"params.yaml observer.inverse must be one of {', '.join(INVERSES)}, got {self.inverse!r}"
            )
        unknown = [kind for kind in (*self.filters, *self.noise_filters) if kind not in FILTERS]
        if unknown:
            raise ConfigError(
                f"params.yaml observer.filters / noise_filters: unknown filter(s) {', '.join(map(str, unknown))}; "
                f"choose among {', '.join(FILTERS)} (or [] for none)"
            )


@dataclass(frozen=True)
class Profile:
    name: str
    problems: tuple[str, ...]
    solvers: dict[str, SolverSpec]
    observer: ObserverSpec
    n_jobs: int = 2
    uncertainty_counts: tuple[int, ...] = (100, 200, 300, 400)
    best_of: int | None = None  # also report the PINNs with k restarts per repeat, selected by training loss
    beside: str | None = None  # another profile whose results the report tabulates beside this one's
    # the plug-in paths its problems and solvers may come from besides the built-in ones (a study's, params.yaml's
    # ``studies``), absolute
    plugins: tuple[str, ...] = ()
    # a Dask scheduler's address: the experiment stage sends every repeat there (also $OBSBENCH_SCHEDULER)
    scheduler: str | None = None
    # ``tune: {budget: SECONDS, trial_repeats: K}``: every solver tuned on every problem with the same CPU budget
    # (suite/pipeline/verdict_stage.py), its experiments run at the tuned settings beside the profile's
    tune_budget: float | None = None
    tune_repeats: int = 2

    @property
    def sources(self) -> PluginSources:
        """The registries' sources of its experiments: its plug-ins and those of $OBSBENCH_PLUGINS."""
        return PluginSources.from_environment(self.plugins)

    @property
    def results(self) -> Path:
        return results_folder(self.name)

    @property
    def reports(self) -> Path:
        return reports_folder(self.name)

    def paper_solvers(self) -> list[str]:
        """The profile's solvers that have a column in the paper's tables, in the profile's order."""
        return [solver for solver in self.solvers if reporting.paper_column(solver)]

    def model_solvers(self) -> list[str]:
        """The profile's solvers that run on the model form of a problem, in its order."""
        registry = solver_registry(self.sources)
        return [solver for solver in self.solvers if "model" in registry[solver].accepts]

    def network_solvers(self, *, model_only: bool = False) -> list[str]:
        """The profile's seeded (network-training) solvers, in its order; ``model_only``: those that run on the
        model form of a problem."""
        registry = solver_registry(self.sources)
        return [
            solver
            for solver in self.solvers
            if registry[solver].stochastic and (not model_only or "model" in registry[solver].accepts)
        ]


def results_folder(profile: str) -> Path:
    """The profile's stores: ``results/<profile>/<problem>__<solver>/`` (tracked by git, so they travel)."""
    return ROOT / "results" / profile


def reports_folder(profile: str) -> Path:
    """The profile's tables, figures, observer runs, metrics/ and report.pdf."""
    return ROOT / "reports" / profile


def pipeline_profiles(path: Path = ROOT / "params.yaml") -> tuple[str, ...]:
    """params.yaml's ``pipeline_profiles``: the profiles ``dvc repro`` runs, the first the default."""
    params = yaml.safe_load(Path(path).read_text())
    names = params.get("pipeline_profiles")
    if not isinstance(names, list) or not names or not all(isinstance(name, str) for name in names):
        raise ConfigError(f"{path}: pipeline_profiles must be a non-empty list of profile names, e.g. [fast, paper]")
    undefined = [name for name in names if name not in params.get("profiles", {})]
    if undefined:
        raise ConfigError(
            f"{path}: pipeline_profiles names {', '.join(undefined)}, not defined under profiles "
            f"(defined: {', '.join(params.get('profiles', {}))})"
        )
    return tuple(names)


def study_plugins(path: Path, name: str) -> tuple[str, ...]:
    """The plug-in path params.yaml's ``studies`` gives the profile ``name`` (relative to params.yaml's folder,
    made absolute; none where it names the built-in problems or solvers folder, or where it is not a study)."""
    params = yaml.safe_load(Path(path).read_text())
    studies = params.get("studies") or {}
    if not isinstance(studies, dict):
        raise ConfigError(f"{path}: studies must map each study's profile name to its plug-in folder or file")
    entry = studies.get(name)
    if entry is None:
        return ()
    if not isinstance(entry, str) or not entry.strip():
        raise ConfigError(
            f"{path}: studies.{name} must be one path, a plug-in folder or file (dvc.yaml makes it a dependency of "
            f"the study's stages; several plug-ins go in one folder), got {entry!r}"
        )
    located = (Path(path).parent / os.path.expanduser(entry)).resolve()
    if located in (ROOT / "problems", ROOT / "solvers"):
        return ()  # the built-in ones
    require_plugin_paths([located], f"params.yaml studies.{name}:")
    return (str(located),)


def _profile_plugins(path: Path, name: str, entry) -> tuple[str, ...]:
    """A profile's own ``plugins:`` path (a profile with stages of its own, such as the verdict), as a study's."""
    if entry is None:
        return ()
    if not isinstance(entry, str) or not entry.strip():
        raise ConfigError(f"{path}: profiles.{name}.plugins must be one path, a plug-in folder or file")
    located = (Path(path).parent / os.path.expanduser(entry)).resolve()
    require_plugin_paths([located], f"params.yaml profiles.{name}.plugins:")
    return (str(located),)


def load_profile(path: Path = ROOT / "params.yaml", name: str | None = None) -> Profile:
    """The profile ``name`` of params.yaml; without a name, the default (the first of ``pipeline_profiles``)."""
    params = yaml.safe_load(Path(path).read_text())
    name = name or pipeline_profiles(path)[0]
    profiles = params.get("profiles", {})
    if name not in profiles:
        raise ConfigError(f"params.yaml: profile {name!r} is not defined; defined: {', '.join(profiles)}")
    spec = profiles[name]
    plugins = study_plugins(path, name) or _profile_plugins(path, name, spec.get("plugins"))
    sources = PluginSources.from_environment(plugins)
    beside = spec.get("beside")
    if beside is not None and (beside not in profiles or beside == name):
        raise ConfigError(
            f"params.yaml profile {name!r}: beside must name another defined profile ({', '.join(profiles)}), "
            f"not {beside!r}"
        )
    for kind, registry, asked in (
        ("solver", solver_registry(sources), spec.get("solvers", {})),
        ("problem", problem_registry(sources), spec.get("problems", ())),
    ):
        unknown = sorted(set(asked) - set(registry))
        if unknown:
            unloaded = "".join(f"; not loaded: {file} ({why})" for file, why in registry.broken.items())
            raise ConfigError(
                f"params.yaml profile {name!r}: unknown {kind}(s) {', '.join(unknown)} (known: "
                f"{', '.join(registry)}){unloaded}"
            )
    best_of = spec.get("best_of")
    if best_of is not None:
        require_integer(f"params.yaml profile {name!r}: best_of", best_of, hint=" or absent")
    solvers = {}
    for solver, entry in spec["solvers"].items():
        per_problem = entry.get("per_problem") or {}
        stray = set(per_problem) - set(spec["problems"])
        if stray:
            raise ConfigError(
                f"params.yaml profile {name!r}, {solver}.per_problem: {', '.join(sorted(stray))} is not among the "
                f"profile's problems ({', '.join(spec['problems'])})"
            )
        solvers[solver] = SolverSpec(
            int(entry["repeats"]),
            _text_values(entry.get("settings")),
            {problem: _text_values(values) for problem, values in per_problem.items()},
        )
    tune = spec.get("tune")
    budget, trial_repeats = None, 2
    if tune is not None:
        if not isinstance(tune, dict) or set(tune) - {"budget", "trial_repeats"}:
            raise ConfigError(f"params.yaml profile {name!r}: tune must be {{budget: SECONDS, trial_repeats: K}}")
        budget = tune.get("budget")
        if not (isinstance(budget, int | float) and budget > 0):
            raise ConfigError(f"params.yaml profile {name!r}: tune.budget must be a positive number of CPU seconds")
        trial_repeats = tune.get("trial_repeats", 2)
        require_integer(f"params.yaml profile {name!r}: tune.trial_repeats", trial_repeats)
    return Profile(
        name=name,
        problems=tuple(spec["problems"]),
        solvers=solvers,
        observer=ObserverSpec(**spec.get("observer", {})),
        n_jobs=int(spec.get("n_jobs", 2)),
        uncertainty_counts=tuple(spec.get("uncertainty_counts", (100, 200, 300, 400))),
        best_of=best_of,
        beside=beside,
        plugins=plugins,
        scheduler=spec.get("scheduler"),
        tune_budget=None if budget is None else float(budget),
        tune_repeats=int(trial_repeats),
    )


def _text_values(settings: dict | None) -> dict[str, str]:
    """The settings as the solvers' ``--set`` text; a YAML list is its entries joined by commas (widths: [10, 10])."""
    text = {}
    for key, value in (settings or {}).items():
        text[key] = ",".join(map(str, value)) if isinstance(value, list) else str(value)
    return text


def problem_for(problem: str, solver: str, sources: PluginSources | None = None) -> str:
    """The registered problem ``solver`` runs for the profile's ``problem``: the problem itself if the solver
    accepts its form, else its registered twin of a form the solver accepts (bp1 -> bp1-bb for pinn-blackbox)."""
    accepts = solver_registry(sources)[solver].accepts
    registry = problem_registry(sources)
    if registry[problem].kind in accepts:
        return problem
    twins = [name for name, p in registry.items() if p.model_form == problem and p.kind in accepts]
    if not twins:
        raise ConfigError(
            f"solver {solver!r} accepts {', '.join(accepts)} problems; {problem!r} is {registry[problem].kind} "
            "and no registered problem is its twin of that form: register one whose model_form names "
            f"{problem!r} (problems.base.as_black_box(model) makes a simulator twin of a ModelProblem; a simulator "
            "of your own declares model_form='<its ModelProblem>'), or leave the solver out for this problem"
        )
    return twins[0]


def applicability(problem, solver) -> tuple[float, bool]:
    """(the figure, whether the solver applies) of a built solver on a built problem: the trajectory regression's
    min_m r ||A^m S F^-m|| against its tolerance (``TrajectoryRegression.growth``); (NaN, True) for a solver that
    declares no such figure."""
    growth = getattr(solver, "growth", None)
    if growth is None:
        return float("nan"), True
    figure = float(growth(problem))
    return figure, bool(figure <= solver.applicability_tolerance)


def experiment_for(profile: Profile, problem: str, solver: str) -> Experiment:
    spec = profile.solvers[solver]
    sources = profile.sources
    name = problem_for(problem, solver, sources)
    return Experiment.create(
        name,
        solver,
        spec.repeats,
        settings=spec.settings_for(problem),
        code_version=code_digest(name, solver, sources=sources),
        plugins=sources.paths,
    )


def store_for(profile: str, problem: str, solver: str) -> ResultStore:
    return ResultStore(results_folder(profile) / f"{problem}__{solver}")


class ProfileResults:
    """One stage's view of the stored results: each (problem, solver) experiment is built, validated and read
    once, however many tables and figures use it."""

    def __init__(self, profile: Profile) -> None:
        self.profile = profile
        self._experiments: dict[tuple[str, str], Experiment] = {}
        self._frames: dict[tuple[str, str], pd.DataFrame | None] = {}

    def experiment(self, problem: str, solver: str) -> Experiment:
        key = (problem, solver)
        if key not in self._experiments:
            self._experiments[key] = experiment_for(self.profile, problem, solver)
        return self._experiments[key]

    def frame(self, problem: str, solver: str) -> pd.DataFrame | None:
        """The profile's first ``repeats`` stored repeats, or None where the profile lacks the solver or none ran."""
        key = (problem, solver)
        if key not in self._frames:
            frame = None
            if solver in self.profile.solvers:
                experiment = self.experiment(problem, solver)
                loaded = store_for(self.profile.name, problem, solver).load(experiment)
                if len(loaded):
                    frame = loaded[loaded["repeat"] < experiment.repeats].reset_index(drop=True)
            self._frames[key] = frame
        return self._frames[key]

    def _stored_parameters(self, problem: str, solver: str, limit: int | None):
        """(repeats, parameters (R, P)) of the first ``limit`` stored usable repeats that hold parameters (both
        empty where nothing is stored)."""
        frame = self.frame(problem, solver)
        repeats, parameters = parameter_matrix(pd.DataFrame() if frame is None else reporting.usable(frame))
        return (repeats, parameters) if limit is None else (repeats[:limit], parameters[:limit])

    def maps(self, problem: str, solver: str, limit: int | None = None) -> list[tuple[int, object]]:
        """[(repeat, T_hat)] of the first ``limit`` stored usable repeats, loaded from their stored parameters
        (``Solver.load_map``: the power series' coefficients, the PINNs' networks), never solved again."""
        repeats, parameters = self._stored_parameters(problem, solver, limit)
        if not len(repeats):
            return []
        built_problem, built_solver = self.experiment(problem, solver).build()
        return [(int(r), built_solver.load_map(built_problem, p)) for r, p in zip(repeats, parameters)]

    def networks(self, problem: str, solver: str, limit: int | None = None):
        """(repeats, theta (R, P), architecture) of the stored usable networks, or None."""
        repeats, theta = self._stored_parameters(problem, solver, limit)
        if not len(repeats):
            return None
        built_problem, built_solver = self.experiment(problem, solver).build()
        return repeats, theta, built_solver.network_architecture(built_problem)


def compare_with_committed(profile: Profile, fresh_results: Path) -> tuple[list[str], int]:
    """One line per experiment of ``profile`` saying whether the stores under ``fresh_results`` (a retrained
    copy's ``results/<profile>/``) hold the committed stores' numbers bit for bit (all but the training
    times; on another numeric platform than the committed rows', what holds across platforms:
    ``suite.store.reproduction_differences``), and how many differ."""
    lines, differing = [], 0
    for problem in profile.problems:
        for solver in profile.solvers:
            experiment = experiment_for(profile, problem, solver)
            committed_path = store_for(profile.name, problem, solver).path(experiment)
            fresh_path = ResultStore(fresh_results / f"{problem}__{solver}").path(experiment)
            name = f"{problem} {solver}"
            if not fresh_path.exists():
                lines.append(f"{name}: not retrained ({fresh_path} missing)")
            elif not committed_path.exists():
                lines.append(f"{name}: no committed store to compare with")
            else:
                differences, how = reproduction_differences(
                    ResultStore.read_file(fresh_path), ResultStore.read_file(committed_path)
                )
                differing += bool(differences)
                if differences:
                    verdict = f"DIFFERS ({how}): " + "; ".join(differences[:5])
                elif how == "bit for bit":
                    verdict = "the committed numbers, bit for bit"
                else:
                    verdict = (
                        f"what holds {how}: the same seeds, statuses and first LM iterations (the power series: "
                        "error norms to 1e-6); the final numbers differ by round-off grown along each trajectory"
                    )
                lines.append(f"{name}: {verdict}")
    return lines, differing


def copy_working_tree(target: Path, profiles: tuple[str, ...] | None = None, root: Path = ROOT) -> None:
    """The tracked and untracked-but-not-ignored files, as a fresh clone would have them (plus local edits),
    set up to run only ``profiles`` (default: params.yaml's pipeline profiles) from scratch: their stores and
    reports and ``dvc.lock`` left out; the other profiles' stores stay (a ``beside`` table reads them)."""
    profiles = tuple(profiles or pipeline_profiles(root / "params.yaml"))
    for profile in profiles:
        load_profile(root / "params.yaml", profile)  # refused before anything is copied if not defined
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=root, capture_output=True,
        check=True,
    ).stdout.decode().split("\0")  # fmt: skip
    for name in filter(None, listed):
        source = root / name
        if source.is_file():
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target / name)
    for profile in profiles:
        shutil.rmtree(target / "results" / profile, ignore_errors=True)
        shutil.rmtree(target / "reports" / profile, ignore_errors=True)
    _drop_locked_stages(target / "dvc.lock", profiles)
    params = target / "params.yaml"
    listed = yaml.safe_dump(list(profiles), default_flow_style=True).strip()
    text, replaced = re.subn(r"^pipeline_profiles: .*$", f"pipeline_profiles: {listed}", params.read_text(), count=1,
                             flags=re.M)  # fmt: skip
    if not replaced:
        raise ConfigError(f"{params}: no `pipeline_profiles:` line to set")
    params.write_text(text)


def _drop_locked_stages(lock: Path, profiles: tuple[str, ...]) -> None:
    """``dvc.lock`` without the entries of ``profiles``' stages (``<stage>@<profile>``), which therefore run; the
    stages of no pipeline profile (the beyond stages) stay locked, so they run only if their inputs differ from the
    committed ones."""
    if not lock.exists():
        return
    content = yaml.safe_load(lock.read_text()) or {}

    def retrained(stage: str) -> bool:
        _, _, item = stage.partition("@")
        return item in profiles

    content["stages"] = {name: entry for name, entry in content.get("stages", {}).items() if not retrained(name)}
    lock.write_text(yaml.safe_dump(content, sort_keys=False))


def settings_text(spec: SolverSpec) -> str:
    """A solver's settings in a profile, as the report prints them: ``k=v, ...; on bp2: k=v``."""
    settings = ", ".join(f"{k}={v}" for k, v in spec.settings.items()) or "defaults"
    overrides = "; ".join(
        f"on {problem}: " + ", ".join(f"{k}={v}" for k, v in values.items())
        for problem, values in spec.per_problem.items()
    )
    return settings + (f"; {overrides}" if overrides else "")


def profile_statement(profile: Profile) -> str:
    """The report's first paragraph: which profile made it, then each solver's repeats and settings as a short list
    (ragged right: a setting such as ``gram_product=syrk`` never runs into the margin)."""
    extra = f"; best of {profile.best_of} by training loss" if profile.best_of else ""
    items = "".join(
        f"\\item {reporting.latex_text(f'{solver}: ' + reporting.count(spec.repeats, 'repeat'))}; "
        f"{reporting.latex_text(settings_text(spec))}\n"
        for solver, spec in profile.solvers.items()
    )
    head = reporting.latex_text(
        f"Made by the profile {profile.name} of params.yaml (problems {', '.join(profile.problems)}{extra}):"
    )
    return f"\\noindent {head}\n{{\\raggedright\n\\begin{{itemize}}\\itemsep0pt\n{items}\\end{{itemize}}}}\n"


# a Dask scheduler's address (tcp://HOST:PORT): every parallel stage of a profile (its experiments' repeats, the
# observer, figures and tuning tasks) goes to that cluster instead of the stage's own loky workers (the same bits
# on the same numeric platform)
SCHEDULER_VARIABLE = "OBSBENCH_SCHEDULER"


def stage_scheduler(profile: Profile) -> str | None:
    """The Dask scheduler every parallel stage of ``profile`` sends its work to: $OBSBENCH_SCHEDULER, else the
    profile's ``scheduler``, else None (the stage's loky workers here)."""
    return os.environ.get(SCHEDULER_VARIABLE) or profile.scheduler
