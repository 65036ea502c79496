"""The DVC pipeline's stages: ``python -m suite.pipeline STAGE`` (see dvc.yaml), driven by params.yaml.

params.yaml names the active ``profile`` and holds every profile: the problems, and per solver the
repeats and settings. Stages:

- ``experiment --problem P --solver S``: run the experiment into ``results/P__S/`` (resumable) and log it
  to MLflow (a tracking failure is a warning: the store keeps the results, ``obsbench sync`` logs later).
- ``observer``: the paper's observer runs and the convergence fraction from a grid of initial states.
- ``tables``: LaTeX tables under reports/tables/, headline numbers in reports/metrics.json.
- ``figures``: PNG and PDF under reports/figures/, plot data under reports/plots/.
- ``report``: compile reports/report.tex with pdflatex.

One module per stage (``*_stage.py``); ``profiles`` reads params.yaml for all of them.
"""

from __future__ import annotations

from suite.pipeline.experiment_stage import stage_experiment
from suite.pipeline.figures_stage import stage_figures
from suite.pipeline.observer_stage import (
    ANALYTIC_CURVE,
    EXACT_NEWTON_CURVE,
    evaluate_networks,
    power_series_map,
    stage_observer,
)
from suite.pipeline.profiles import (
    ROOT,
    ObserverSpec,
    Profile,
    ProfileResults,
    SolverSpec,
    copy_working_tree,
    experiment_for,
    load_profile,
    profile_statement,
    store_for,
)
from suite.pipeline.report_stage import stage_report
from suite.pipeline.tables_stage import power_series_orders_table, stage_tables
from suite.tracking import Tracker, TrackingUnavailable

__all__ = [
    "ANALYTIC_CURVE",
    "EXACT_NEWTON_CURVE",
    "ObserverSpec",
    "Profile",
    "ProfileResults",
    "ROOT",
    "SolverSpec",
    "copy_working_tree",
    "evaluate_networks",
    "experiment_for",
    "load_profile",
    "power_series_map",
    "power_series_orders_table",
    "profile_statement",
    "stage_experiment",
    "stage_figures",
    "stage_observer",
    "stage_report",
    "stage_tables",
    "store_for",
    "Tracker",
    "TrackingUnavailable",
]
