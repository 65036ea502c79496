"""``obsbench`` command line: list problems with their assumption reports, solve and score.

One module per command family; ``main`` imports only the one the command needs (so that `obsbench solve`
does not load MLflow, DVC or matplotlib).
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from suite.cli.parser import _join_negative_values, build_parser
from suite.core.errors import ObsbenchError

# command -> (module under suite.cli, function)
COMMANDS = {
    "problems": ("catalog", "command_problems"),
    "solvers": ("catalog", "command_solvers"),
    "check": ("check", "command_check"),
    "solve": ("solve", "command_solve"),
    "observe": ("observe", "command_observe"),
    "run": ("run", "command_run"),
    "runs": ("runs", "command_runs"),
    "sync": ("run", "command_sync"),
    "restamp": ("run", "command_restamp"),
    "tune": ("tune", "command_tune"),
}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(_join_negative_values(sys.argv[1:] if argv is None else argv))
    # one torch thread per process for every command (parallelism is --n-jobs worker processes): on 2 cores
    # 8 seeds x 300 iterations took 84 s with torch's default threads on a loaded machine, 3.6 s with one. torch
    # sizes its pool from OMP_NUM_THREADS when it is imported, which a command that trains nothing never does
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    else:
        os.environ["OMP_NUM_THREADS"] = "1"
    shadowed = _shadowing_folder()
    if shadowed:
        print(f"obsbench: error: {shadowed}", file=sys.stderr)
        return 2
    from suite.core.registry import active_plugins, require_plugin_paths  # after parsing: --help needs neither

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
        _stop_workers(kill=True)
        message = "obsbench: interrupted"
        if args.command == "run":
            message += "; every finished chunk of repeats is in the results store; run the same command again to resume"
        elif args.command == "tune":
            message += "; every finished trial is in the study's storage; run the same command again to resume"
        print(message, file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader left (obsbench runs | head): nothing more to say, and no traceback
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - Python flushes stdout again at exit
        return 0
    finally:
        _stop_workers()  # its workers end with the command (after Ctrl-C: already stopped)


def _shadowing_folder() -> str | None:
    """One sentence naming a ``problems`` or ``solvers`` package (or module) that Python would import instead of
    obsbench's own (a folder of that name in the current folder or on PYTHONPATH), else None."""
    project = Path(__file__).resolve().parents[2]
    for name in ("problems", "solvers"):
        spec = importlib.util.find_spec(name)
        expected = project / name / "__init__.py"
        found = Path(spec.origin).resolve() if spec is not None and spec.origin else None
        if found != expected:
            where = found.parent if found is not None and found.name == "__init__.py" else found
            return (
                f"{where} shadows obsbench's {name} package ({expected.parent}): Python imports the first {name} on "
                f"its path; rename that {'folder' if found and found.name == '__init__.py' else 'module'}, or run "
                "obsbench from another folder without it on PYTHONPATH (plug-ins go in files of their own: --plugin)"
            )
    return None


def _stop_workers(*, kill: bool = False) -> None:
    if "suite.runner" in sys.modules:  # only a command that ran a loky pool imported it
        sys.modules["suite.runner"].stop_workers(kill=kill)


__all__ = ["COMMANDS", "build_parser", "main"]
