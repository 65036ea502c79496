"""``obsbench check``: the plug-in contracts (suite.contracts) against a user's problems and solvers, before any
benchmark runs them; one line per check, exit 1 if any fails."""

from __future__ import annotations

import argparse
import os

from suite.contracts import CheckResult, plugin_checks, probe_plugin_files, run_check
from suite.core.registry import ENVIRONMENT_VARIABLE, PluginSources


def command_check(args: argparse.Namespace) -> int:
    """The given plug-in files or folders; without any, every registered plug-in ($OBSBENCH_PLUGINS, --plugin and
    installed packages' entry points); the built-ins too with --builtin. Each file is first imported alone in a
    child process, so one that ends the process or hangs at import is named and the others are checked."""
    sources, died = probe_plugin_files(PluginSources.from_environment())  # the paths and --plugin are active
    # this process and the smoke solves' workers (which inherit the environment) load only the files that survived
    # (suite.cli.main restores the variable afterwards)
    os.environ[ENVIRONMENT_VARIABLE] = os.pathsep.join(sources.paths)
    only = tuple(os.path.abspath(path) for path in args.paths)
    results = []
    for file, why in died:
        result = CheckResult(f"plug-in file {file}", "loads", False, why)
        print(result.line(), flush=True)
        results.append(result)
    for subject, name, check in plugin_checks(sources, builtin=args.builtin, only=only):
        result = run_check(subject, name, check)
        print(result.line(), flush=True)
        results.append(result)
    failed = [result for result in results if not result.passed]
    if not results:
        if not only and not sources.paths:
            print(
                "no plug-ins are registered (none in $OBSBENCH_PLUGINS, --plugin or installed entry points): give "
                "the files or folders to check (obsbench check PATH ...), or --builtin for the built-in ones"
            )
        else:
            print(f"no problems or solvers found in {', '.join(only or sources.paths)} (a plug-in declares PROBLEMS "
                  "and/or SOLVERS)")  # fmt: skip
        return 1
    print(f"{len(results)} checks, {len(failed)} failed")
    return 1 if failed else 0
