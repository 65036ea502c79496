"""``obsbench check``: the plug-in contracts (suite.contracts) against a user's problems and solvers, before any
benchmark runs them; one line per check, exit 1 if any fails."""

from __future__ import annotations

import argparse
import os

from suite.contracts import plugin_checks, run_check
from suite.core.errors import ConfigError
from suite.core.registry import PluginSources


def command_check(args: argparse.Namespace) -> int:
    sources = PluginSources.from_environment()  # the paths and --plugin are active (suite.cli.main)
    only = tuple(os.path.abspath(path) for path in args.paths)
    if not sources.paths and not args.builtin and not only:
        raise ConfigError(
            "give the plug-in files or folders to check (obsbench check PATH ...), or --builtin for the built-in ones"
        )
    results = []
    for subject, name, check in plugin_checks(sources, builtin=args.builtin, only=only):
        result = run_check(subject, name, check)
        print(result.line(), flush=True)
        results.append(result)
    failed = [result for result in results if not result.passed]
    if not results:
        print(f"no problems or solvers found in {', '.join(only or sources.paths)} (a plug-in declares PROBLEMS "
              "and/or SOLVERS)")  # fmt: skip
        return 1
    print(f"{len(results)} checks, {len(failed)} failed")
    return 1 if failed else 0
