"""``python -m suite.pipeline STAGE``: run one stage of the DVC pipeline (see dvc.yaml and suite.pipeline)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from suite.core.errors import ConfigError, ObsbenchError
from suite.core.registry import active_plugins
from suite.pipeline import __doc__ as pipeline_doc
from suite.pipeline.profiles import ROOT, compare_with_committed, load_profile


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m suite.pipeline", description=pipeline_doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "stage",
        choices=(
            "experiment",
            "observer",
            "tables",
            "figures",
            "beyond",
            "tune",
            "verdict",
            "report",
            "plots-page",
            "compare",
        ),
    )
    parser.add_argument("--problem", help="experiment stage: only this problem's experiments (default: every one)")
    parser.add_argument("--solver", help="experiment stage: only this solver's experiments (default: every one)")
    parser.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    parser.add_argument("--profile", help="the profile (default: the first of params.yaml's pipeline_profiles)")
    parser.add_argument("--repeats", type=int, help="experiment stage: run only the first N of the profile's repeats")
    parser.add_argument("--n-jobs", type=int, help="experiment stage: override the profile's n_jobs")
    parser.add_argument(
        "--fresh", type=Path, help="compare: a retrained results/<profile>/ to compare with the committed stores"
    )
    args = parser.parse_args(argv)
    started = time.perf_counter()
    try:
        profile = load_profile(args.params, args.profile)
        with active_plugins(profile.plugins):  # this process and its workers load the profile's plug-ins
            outcome = _run_stage(args, profile)
        if outcome:
            return outcome
    except ObsbenchError as error:
        print(f"obsbench pipeline: error: {error}", file=sys.stderr)
        return 2
    finally:
        if "suite.runner" in sys.modules:
            sys.modules["suite.runner"].stop_workers()  # the stage's workers end with it, releasing what they hold
    print(f"stage {args.stage} took {time.perf_counter() - started:.1f} s")
    return 0


def _run_stage(args: argparse.Namespace, profile) -> int:
    """The stage ``args.stage`` of ``profile``; a non-zero exit status where the stage says so (compare)."""
    reports = profile.reports
    if args.stage == "experiment":
        if args.n_jobs is not None:
            profile = dataclasses.replace(profile, n_jobs=args.n_jobs)
        from suite.pipeline.experiment_stage import stage_experiments

        stage_experiments(
            profile,
            (args.problem,) if args.problem else None,
            (args.solver,) if args.solver else None,
            args.repeats,
        )
    elif args.stage == "observer":
        from suite.pipeline.observer_stage import stage_observer

        stage_observer(profile, reports / "observer")
    elif args.stage == "tables":
        from suite.pipeline.tables_stage import stage_tables

        beside = load_profile(args.params, profile.beside) if profile.beside else None
        stage_tables(profile, reports / "tables", reports / "metrics", reports / "observer", beside)
    elif args.stage == "figures":
        from suite.pipeline.figures_stage import stage_figures

        stage_figures(profile, reports / "figures", reports / "plots", reports / "observer")
    elif args.stage == "beyond":
        from suite.pipeline.beyond_stage import stage_beyond

        stage_beyond(profile, reports)
    elif args.stage == "tune":
        from suite.pipeline.tune_stage import stage_tune

        stage_tune(profile)
    elif args.stage == "verdict":
        from suite.pipeline.verdict_stage import stage_verdict

        stage_verdict(profile, reports)
    elif args.stage == "report":
        from suite.pipeline.report_stage import stage_report

        stage_report(ROOT / "reports" / "report.tex", reports)
    elif args.stage == "plots-page":
        from suite.pipeline.plots_page import stage_plots_page

        stage_plots_page(ROOT / "reports")
    else:
        if args.fresh is None:
            raise ConfigError("compare needs --fresh, the retrained copy's results/<profile>/ folder")
        lines, differing = compare_with_committed(profile, args.fresh)
        print("\n".join(lines))
        if differing:
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
