"""The DVC pipeline's stages: ``python -m suite.pipeline STAGE`` (see dvc.yaml), driven by params.yaml.

params.yaml holds every profile (the problems, and per solver the repeats and settings) and names the ones
``dvc repro`` runs (``pipeline_profiles``). Every stage takes ``--profile``; a profile's stores are in
``results/<profile>/`` and its reports in ``reports/<profile>/``. Stages:

- ``experiment --problem P --solver S``: run the experiment into ``results/<profile>/P__S/`` (resumable) and log
  it to MLflow (a tracking failure is a warning: the store keeps the results, ``obsbench sync`` logs later).
- ``observer``: the paper's observer runs and the convergence fraction from a grid of initial states.
- ``tables``: LaTeX tables under reports/<profile>/tables/, headline numbers in reports/<profile>/metrics/.
- ``figures``: PNG and PDF under reports/<profile>/figures/, plot data under reports/<profile>/plots/.
- ``report``: compile reports/report.tex with pdflatex into reports/<profile>/report.pdf.

And one command that is not a stage: ``compare --profile P --fresh DIR`` checks a retrained copy's stores
(``scripts/reproduce.sh P`` makes one) against the committed ``results/P/``, bit for bit.

One module per stage (``*_stage.py``); ``profiles`` reads params.yaml for all of them.
"""

from __future__ import annotations

from suite.pipeline.experiment_stage import stage_experiment
from suite.pipeline.figures_stage import stage_figures
from suite.pipeline.observer_stage import (
    ANALYTIC_CURVE,
    EXACT_NEWTON_CURVE,
    evaluate_networks,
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
    pipeline_profiles,
    profile_statement,
    reports_folder,
    results_folder,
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
    "pipeline_profiles",
    "reports_folder",
    "results_folder",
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
