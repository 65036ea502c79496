"""``obsbench problems`` and ``obsbench solvers``: what is registered, with the assumption reports and options."""

from __future__ import annotations

import argparse

from problems import problem_registry
from solvers import solver_registry
from suite.core import config
from suite.core.linearization import check_assumptions


def command_problems(args: argparse.Namespace) -> int:
    registry = problem_registry()
    for name, problem in registry.items():
        print(f"{name} [{problem.kind}] n={problem.n} domain={problem.box.text()}: {problem.description}")
        print(check_assumptions(problem, order=args.order).text())
        print()
    for file, why in registry.broken.items():
        print(f"{file}: REFUSED, the file does not load: {why}\n")
    return 0


def command_solvers(_: argparse.Namespace) -> int:
    """One block per solver: what it is, then its --set options and their defaults, one per line."""
    for name, cls in solver_registry().items():
        print(f"{name}: {cls.display_title()}; accepts {', '.join(cls.accepts)} problems; "
              f"{'seeded' if cls.stochastic else 'deterministic'}")  # fmt: skip
        settings = config.settings(cls())
        width = max(map(len, settings), default=0)
        for key, value in settings.items():
            print(f"  --set {key:<{width}}  default {config.as_text(value) or '(empty)'}")
        print()
    for file, why in solver_registry().broken.items():
        print(f"{file}: REFUSED, the file does not load: {why}")
    return 0
