"""An experiment: (problem, solver, solver settings, repeats, root seed), with a stable label and seeds."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from problems import get_problem
from problems.base import ProblemBase
from solvers import Solver, build_solver
from suite.core import config
from suite.core.errors import require_integer
from suite.core.linearization import check_assumptions
from suite.core.registry import PluginSources
from suite.core.seeds import repeat_seed
from suite.run_options import MAX_REPEATS

DEFAULT_ROOT_SEED = 0
MAX_ROOT_SEED = 2**63 - 1  # the store keeps it in an int64 column
MAX_SLUG = 200  # characters of a results file's name before .parquet (255 bytes is the usual limit)


@dataclass(frozen=True)
class Experiment:
    """What is run; ``settings`` are the solver's ``--set`` overrides as strings."""

    problem: str
    solver: str
    repeats: int = 1
    root_seed: int = DEFAULT_ROOT_SEED
    settings: tuple[tuple[str, str], ...] = field(default=())
    code_version: str = ""  # a digest of the numerical code, set by the pipeline so stale results are not reused
    # the plug-in paths its problem and solver may come from (default: $OBSBENCH_PLUGINS where it is built): they
    # travel with the experiment to worker processes, a Dask cluster's included; not part of its identity
    plugins: tuple[str, ...] = field(default=(), compare=False)

    @classmethod
    def create(
        cls,
        problem: str,
        solver: str,
        repeats: int = 1,
        root_seed: int = DEFAULT_ROOT_SEED,
        settings: Mapping[str, Any] | None = None,
        code_version: str = "",
        plugins: tuple[str, ...] | None = None,
    ) -> Experiment:
        """Validate everything a run needs before any work: names, settings, repeats, the problem's checks.
        ``plugins``: default the plug-ins active now ($OBSBENCH_PLUGINS)."""
        require_integer("repeats", repeats, maximum=MAX_REPEATS, hint=" (split a larger study over root seeds)")
        require_integer("the root seed", root_seed, minimum=0, maximum=MAX_ROOT_SEED, hint=" (stored as int64)")
        experiment = cls(
            problem,
            solver,
            repeats,
            root_seed,
            tuple(sorted((k, config.as_text(v)) for k, v in (settings or {}).items())),
            code_version,
            PluginSources.from_environment().paths if plugins is None else PluginSources.of(plugins).paths,
        )
        built_problem, built_solver = experiment.build()
        built_solver.check_problem(built_problem)
        check_assumptions(built_problem).require()  # the problem's own faults first, then the solver's
        built_solver.validate(built_problem)
        return experiment

    def __getstate__(self) -> dict:
        # the fields only: a plug-in's solver object (cached below) pickles by a module name that a worker process
        # knows only once it has loaded the plug-ins, which it does when it builds the experiment
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def __setstate__(self, state: dict) -> None:
        for key, value in state.items():
            object.__setattr__(self, key, value)

    @property
    def sources(self) -> PluginSources:
        """Where its problem and solver are looked up: its plug-ins, else those active now."""
        return PluginSources(self.plugins) if self.plugins else PluginSources.from_environment()

    @cached_property
    def solver_object(self) -> Solver:
        """The solver, built once from the settings' text (parsed here, at the edge, and nowhere else)."""
        return build_solver(self.solver, dict(self.settings), self.sources)

    def build(self) -> tuple[ProblemBase, Solver]:
        return get_problem(self.problem, self.sources), self.solver_object

    def with_repeats(self, repeats: int) -> Experiment:
        return dataclasses.replace(self, repeats=repeats)

    @cached_property
    def resolved_settings(self) -> dict[str, str]:
        """Every solver setting, defaults included, as text."""
        return {key: config.as_text(value) for key, value in config.settings(self.solver_object).items()}

    @cached_property
    def differing(self) -> dict[str, str]:
        return {
            key: config.as_text(value) for key, value in sorted(config.differing_fields(self.solver_object).items())
        }

    def _label_parts(self) -> list[str]:
        parts = [f"{k}={v}" for k, v in self.differing.items()]
        if self.root_seed != DEFAULT_ROOT_SEED:
            parts.append(f"root_seed={self.root_seed}")
        return parts

    @property
    def label(self) -> str:
        """``bp1/pinn-greedy(widths=10,10)``: what differs from the defaults, root seed included if not 0."""
        parts = self._label_parts()
        return f"{self.problem}/{self.solver}" + (f"({', '.join(parts)})" if parts else "")

    @property
    def slug(self) -> str:
        """The label as a file name: ``pinn-greedy`` or ``pinn-greedy__widths=10,10``."""
        text = re.sub(r"[^A-Za-z0-9._,=+-]", "_", "__".join([self.solver, *self._label_parts()]))
        if len(text) > MAX_SLUG:
            # file systems refuse names over 255 bytes (a long --set schedule=...): keep a readable start and
            # a hash of the whole (the full settings are in every stored row)
            text = f"{text[: MAX_SLUG - 18]}__{hashlib.sha256(text.encode()).hexdigest()[:16]}"
        return text

    @property
    def fingerprint(self) -> str:
        """Hash of everything that determines a repeat's numbers except how many repeats are asked for."""
        payload = json.dumps(
            {
                "problem": self.problem,
                "solver": self.solver,
                "root_seed": self.root_seed,
                "settings": self.resolved_settings,
                **({"code": self.code_version} if self.code_version else {}),
            },
            sort_keys=True,
        )
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    def seed(self, index: int) -> int:
        return repeat_seed(self.root_seed, self.problem, self.solver, index)
