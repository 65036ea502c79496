"""The DVC pipeline's stages: ``python -m suite.pipeline STAGE`` (see dvc.yaml), driven by params.yaml.

params.yaml holds every profile (the problems, and per solver the repeats and settings) and names the ones
``dvc repro`` runs (``pipeline_profiles``). Every stage takes ``--profile``; a profile's stores are in
``results/<profile>/`` and its reports in ``reports/<profile>/``. Stages:

- ``experiment [--problem P] [--solver S]``: run the profile's experiments (all, or those of P and/or S), each
  into ``results/<profile>/P__S/`` (resumable), and log them to MLflow (a tracking failure is a warning: the
  store keeps the results, ``obsbench sync`` logs later). dvc.yaml runs a profile's experiments in one stage.
- ``observer``: the paper's observer runs and the convergence fraction from a grid of initial states.
- ``tables``: LaTeX tables under reports/<profile>/tables/, headline numbers in reports/<profile>/metrics/.
- ``figures``: PNG and PDF under reports/<profile>/figures/, plot data under reports/<profile>/plots/.
- ``report``: compile reports/report.tex with pdflatex into reports/<profile>/report.pdf.

And one command that is not a stage: ``compare --profile P --fresh DIR`` checks a retrained copy's stores
(``scripts/reproduce.sh P`` makes one) against the committed ``results/P/``: bit for bit where the committed rows
come from this numeric platform, else on what holds across CPUs (``suite.store.reproduction_differences``).

One module per stage (``*_stage.py``); ``profiles`` reads params.yaml for all of them. The names below are
imported on first use, so that a stage process loads only its own module (an experiment stage no longer
imports matplotlib: about 0.8 s of CPU per stage).
"""

from __future__ import annotations

import importlib

# public name -> the module under suite.pipeline (or the absolute module) that defines it
_EXPORTS = {
    "ANALYTIC_CURVE": "observer_stage",
    "EXACT_NEWTON_CURVE": "observer_stage",
    "evaluate_networks": "observer_stage",
    "stage_observer": "observer_stage",
    "stage_experiment": "experiment_stage",
    "stage_experiments": "experiment_stage",
    "stage_figures": "figures_stage",
    "stage_report": "report_stage",
    "power_series_orders_table": "tables_stage",
    "stage_tables": "tables_stage",
    "Tracker": "suite.tracking",
    "TrackingUnavailable": "suite.tracking",
    **{
        name: "profiles"
        for name in (
            "ROOT",
            "ObserverSpec",
            "Profile",
            "ProfileResults",
            "SolverSpec",
            "copy_working_tree",
            "experiment_for",
            "load_profile",
            "pipeline_profiles",
            "profile_statement",
            "reports_folder",
            "results_folder",
            "store_for",
        )
    },
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = _EXPORTS[name]
    return getattr(importlib.import_module(module if "." in module else f"{__name__}.{module}"), name)
