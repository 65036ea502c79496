"""``obsbench tune``: Optuna's seeded TPE over a solver's declared search space, within a CPU budget."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from suite.cli.common import warn
from suite.core import config


def command_tune(args: argparse.Namespace) -> int:
    from suite.tuning import TuneSpec, tune

    client = None
    if args.scheduler:
        from suite.run_options import RunOptions
        from suite.runner import _dask_client

        client = _dask_client(RunOptions(backend="dask", scheduler=args.scheduler))
    parallel = args.parallel or (max(1, sum(client.nthreads().values())) if client is not None else 1)
    spec = TuneSpec(args.problem, args.solver, args.budget, args.seed, args.trial_repeats,
                    config.parse_assignments(args.set), parallel, not args.no_pruning)  # fmt: skip
    from problems import get_problem

    get_problem(args.problem)  # an unknown name is refused before the study opens
    spec.space()  # a bad search space is refused by name before any trial
    if not args.no_tracking:
        from suite.tracking import check_tracking_uri

        check_tracking_uri(args.tracking_uri)
    where = f", {parallel} at a time on {args.scheduler}" if client is not None else ""
    print(f"tuning {args.solver} on {args.problem}: {args.budget:g} CPU seconds of trials, "
          f"{args.trial_repeats} repeats each{where}", file=sys.stderr)  # fmt: skip
    try:
        result = tune(
            spec, Path(args.store), tracking_uri=args.tracking_uri, track=not args.no_tracking, warn=warn,
            progress=lambda line: print(line, file=sys.stderr), client=client,
        )  # fmt: skip
    finally:
        if client is not None:
            client.close()
    if not result.best:
        print(f"no trial of {result.trials} gave a finite validation score; see the failures in {result.storage}")
        return 1
    score = f"{result.score:.4g}" if math.isfinite(result.score) else "inf"
    print(f"best of {result.trials} trials ({result.cpu_seconds:.1f} CPU s): validation score {score}")
    print(result.set_line())
    print("params.yaml:")
    print(result.params_block())
    return 0
