# `dvc repro` runs everything; see params.yaml for the profiles and README.md for timings.
stages:
  experiment:
    foreach:
      - {problem: bp1, solver: power-series}
      - {problem: bp1, solver: pinn-single}
      - {problem: bp1, solver: pinn-greedy}
      - {problem: bp1, solver: pinn-blackbox}
      - {problem: bp2, solver: power-series}
      - {problem: bp2, solver: pinn-single}
      - {problem: bp2, solver: pinn-greedy}
      - {problem: bp2, solver: pinn-blackbox}
    do:
      cmd: bash scripts/pipeline-stage experiment --problem ${item.problem} --solver ${item.solver}
      deps:
        - solvers
        - problems
        - suite/core
        - suite/evaluation.py
        - suite/provenance.py
        - suite/experiment.py
        - suite/runner.py
        - suite/store.py
      params:
        - profile
        - profiles.${profile}.solvers.${item.solver}
      outs:
        - results/${item.problem}__${item.solver}:
            persist: true  # an interrupted run resumes from the repeats it stored
  observer:
    cmd: bash scripts/pipeline-stage observer
    deps:
      - results
      - suite/observer.py
      - suite/pipeline/profiles.py
      - suite/pipeline/observer_stage.py
    params:
      - profile
      - profiles.${profile}.observer
    outs:
      - reports/observer:
          cache: false
  tables:
    cmd: bash scripts/pipeline-stage tables
    deps:
      - results
      - reports/observer
      - reference/paper_tables.json
      - suite/reporting.py
      - suite/pipeline/profiles.py
      - suite/pipeline/tables_stage.py
    params:
      - profile
      - profiles.${profile}
    outs:
      - reports/tables:
          cache: false
    metrics:
      - reports/metrics.json:
          cache: false
  figures:
    cmd: bash scripts/pipeline-stage figures
    deps:
      - results
      - reports/observer
      - suite/figures.py
      - suite/pipeline/profiles.py
      - suite/pipeline/figures_stage.py
    params:
      - profile
      - profiles.${profile}
    outs:
      - reports/figures:
          cache: false
      # the plot data: drawn by the top-level `plots:` below only (a stage-level plots entry drew every
      # column of every CSV as two more, unintended plots)
      - reports/plots:
          cache: false
  report:
    cmd: bash scripts/pipeline-stage report
    deps:
      - reports/report.tex
      - reports/tables
      - reports/figures
      - reports/pinn_accuracy/studies.tex
      - reports/pinn_accuracy/beyond.tex
    outs:
      - reports/report.pdf:
          cache: false
plots:
  - bp1 error along the diagonal (median across repeats):
      x: s
      y:
        reports/plots/bp1_error_band.csv: [PINN greedy T1 median, PINN entire domain T1 median]
      y_label: "|T1_hat - T1|"
  - bp2 error along the diagonal (median across repeats):
      x: s
      y:
        reports/plots/bp2_error_band.csv: [PINN greedy T1 median, PINN entire domain T1 median]
      y_label: "|T1_hat - T1|"
