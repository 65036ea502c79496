"""``obsbench problems`` and ``obsbench solvers``: what is registered, with the assumption reports and options."""

from __future__ import annotations

import argparse

from problems import problem_registry
from solvers import solver_registry
from suite.core import config
from suite.core.errors import ObsbenchError
from suite.core.linearization import check_assumptions


def command_problems(args: argparse.Namespace) -> int:
    registry = problem_registry()
    for name, problem in registry.items():
        print(f"{name} [{problem.kind}] n={problem.n} domain={problem.box.text()}: {problem.description}")
        try:
            print(check_assumptions(problem, order=args.order).text())
        except ObsbenchError as error:  # one problem's fault (maps that do not expand): the others are listed
            print(f"  REFUSED: {error}")
        print()
    for file, why in registry.broken.items():
        print(f"{file}: REFUSED, the file does not load: {why}\n")
    return 0


def _space_text(space) -> str:
    """``order in [2, 12]; widths in {5,5 | 8,8}`` (log: a log-scale range)."""
    parts = []
    for key, tunable in space.items():
        if tunable.choices:
            parts.append(f"{key} in {{{' | '.join(map(str, tunable.choices))}}}")
        else:
            parts.append(f"{key} in [{tunable.low:g}, {tunable.high:g}]" + (" (log)" if tunable.log else ""))
    return "; ".join(parts)


def command_solvers(_: argparse.Namespace) -> int:
    """One block per solver: what it is, then the --set options it uses, each with its default and meaning."""
    for name, cls in solver_registry().items():
        print(f"{name}: {cls.display_title()}; accepts {', '.join(cls.accepts)} problems; "
              f"{'seeded' if cls.stochastic else 'deterministic'}")  # fmt: skip
        described = config.describe(cls)
        settings = {key: value for key, value in config.settings(cls()).items() if key not in cls.unused_settings}
        defaults = {key: config.as_text(value) or "(empty)" for key, value in settings.items()}
        width = max(map(len, settings), default=0)
        shown = max(map(len, defaults.values()), default=0)
        for key in settings:
            print(f"  --set {key:<{width}}  {defaults[key]:<{shown}}  {described[key]}".rstrip())
        if cls.search_space:
            print(f"  obsbench tune searches: {_space_text(cls.search_space)}")
        print()
    for file, why in solver_registry().broken.items():
        print(f"{file}: REFUSED, the file does not load: {why}")
    return 0
