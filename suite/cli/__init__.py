"""``obsbench`` command line: list problems with their assumption reports, solve and score.

One module per command family; ``main`` imports only the one the command needs (so that `obsbench solve`
does not load MLflow, DVC or matplotlib).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

from suite.cli.parser import _join_negative_values, build_parser
from suite.core.errors import ObsbenchError
from suite.core.registry import active_plugins, require_plugin_paths

# command -> (module under suite.cli, function)
COMMANDS = {
    "problems": ("catalog", "command_problems"),
    "solvers": ("catalog", "command_solvers"),
    "check": ("check", "command_check"),
    "solve": ("solve", "command_solve"),
    "observe": ("observe", "command_observe"),
    "run": ("run", "command_run"),
    "runs": ("run", "command_runs"),
    "sync": ("run", "command_sync"),
    "restamp": ("run", "command_restamp"),
}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(_join_negative_values(sys.argv[1:] if argv is None else argv))
    # one torch thread per process for every command (parallelism is --n-jobs worker processes): on 2 cores
    # 8 seeds x 300 iterations took 84 s with torch's default threads on a loaded machine, 3.6 s with one
    import torch

    torch.set_num_threads(1)
    module, function = COMMANDS[args.command]
    command = getattr(importlib.import_module(f"suite.cli.{module}"), function)
    plugins = [*(args.plugin or []), *getattr(args, "paths", [])]
    try:
        require_plugin_paths(plugins)
        with active_plugins(plugins):  # this process and its workers load them (they inherit the environment)
            return command(args)
    except ObsbenchError as error:  # a tracking failure (TrackingUnavailable) is one too
        print(f"obsbench: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        _stop_workers()
        message = "obsbench: interrupted"
        if args.command == "run":
            message += "; every finished chunk of repeats is in the results store; run the same command again to resume"
        print(message, file=sys.stderr)
        return 130


def _stop_workers() -> None:
    """Shut loky's worker pool down before exiting, so that its semaphores are released (otherwise
    multiprocessing's resource tracker warns of leaked semaphores after an interrupted parallel run)."""
    if "joblib" not in sys.modules:
        return
    from joblib.externals.loky import get_reusable_executor

    try:
        get_reusable_executor().shutdown(wait=True, kill_workers=True)
    except Exception:  # already broken by the interrupt: nothing left to release
        pass


__all__ = ["COMMANDS", "build_parser", "main"]
