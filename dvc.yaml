# `dvc repro` runs every profile of params.yaml's pipeline_profiles; README.md has the timings. Each profile's
# stores (results/<profile>/) and reports (reports/<profile>/) are outputs with `cache: false`, tracked by git:
# a fresh clone has every repeat, so `dvc status` is clean there and no stage retrains. To retrain one:
# `rm -r results/fast/bp1__pinn-greedy && dvc repro experiments@fast` (the stage finds the other stores complete and
# recomputes only that one), or `bash scripts/reproduce.sh fast` for a whole profile in a copy of the tree.
stages:
  experiments:  # every experiment of a profile (problems x solvers) in one process: see suite/pipeline/experiment_stage.py
    matrix:
      profile: ${pipeline_profiles}
    cmd: bash scripts/pipeline-stage experiment --profile ${item.profile}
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
      - profiles.${item.profile}.problems
      - profiles.${item.profile}.solvers
    outs:
      - results/${item.profile}:
          cache: false
          persist: true  # an interrupted run resumes from the repeats it stored
  study-experiments:  # params.yaml's studies: each study's experiments, its plug-ins loaded (their folder a dependency)
    foreach: ${studies}
    do:
      cmd: bash scripts/pipeline-stage experiment --profile ${key}
      deps:
        - solvers
        - problems
        - suite/core
        - suite/evaluation.py
        - suite/provenance.py
        - suite/experiment.py
        - suite/runner.py
        - suite/store.py
        - ${item}
      params:
        - profiles.${key}.problems
        - profiles.${key}.solvers
      outs:
        - results/${key}:
            cache: false
            persist: true
  study:  # a study's tables (one per problem: residual, error where T is known, observer) and figures
    foreach: ${studies}
    do:
      cmd: bash scripts/pipeline-stage beyond --profile ${key}
      deps:
        - results/${key}
        - solvers  # the code it runs: the numerical code and the whole engine (tests/test_pipeline_dependencies.py)
        - problems
        - suite
        - ${item}
      params:
        - profiles.${key}
      outs:
        - reports/${key}:
            cache: false
  tune-verdict:  # every family tuned on every problem of the verdict profile, the same CPU budget each (resumable)
    cmd: bash scripts/pipeline-stage tune --profile verdict
    deps:  # the code it runs (tests/test_pipeline_dependencies.py), not the whole engine: a report edit keeps it
      - solvers
      - problems
      - suite/__init__.py
      - suite/core
      - suite/evaluation.py
      - suite/experiment.py
      - suite/filter_kinds.py
      - suite/pipeline/__init__.py
      - suite/pipeline/__main__.py
      - suite/pipeline/profiles.py
      - suite/pipeline/tune_stage.py
      - suite/map_check.py
      - suite/provenance.py
      - suite/reporting.py
      - suite/run_options.py
      - suite/runner.py
      - suite/store.py
      - suite/tracking.py
      - suite/tuning.py
      - examples
    params:
      - profiles.verdict.problems
      - profiles.verdict.solvers
      - profiles.verdict.tune
    outs:
      - results/tuning/verdict:
          cache: false
          persist: true  # an interrupted tuning resumes from its finished trials
  verdict-experiments:  # the verdict profile's repeats at its settings and at the tuned ones
    cmd: bash scripts/pipeline-stage experiment --profile verdict
    deps:
      - results/tuning/verdict/tuned.json
      - solvers
      - problems
      - suite/core
      - suite/evaluation.py
      - suite/provenance.py
      - suite/experiment.py
      - suite/runner.py
      - suite/store.py
      - examples
    params:
      - profiles.verdict.problems
      - profiles.verdict.solvers
    outs:
      - results/verdict:
          cache: false
          persist: true
  verdict:  # the verdict tables: every family at its settings and tuned, the winner of each criterion marked
    cmd: bash scripts/pipeline-stage verdict --profile verdict
    deps:
      - results/verdict
      - results/tuning/verdict/tuned.json
      - solvers
      - problems
      - suite
      - examples
    params:
      - profiles.verdict
    outs:
      - reports/verdict:
          cache: false
  lm-vs-adam:  # the optimizer baseline (issue 18): a benchmark of CPU time, so its timings differ run to run
    cmd: bash scripts/pipeline-stage benchmarks/lm_vs_adam.py
    deps:  # the solvers it trains and what they import (a new solver file does not rerun it)
      - benchmarks/lm_vs_adam.py
      - benchmarks/harness.py
      - solvers/__init__.py
      - solvers/base.py
      - solvers/levenberg_marquardt.py
      - solvers/lm_options.py
      - solvers/network.py
      - solvers/pinn.py
      - solvers/pinn_kernel.py
      - solvers/pinn_greedy.py
      - solvers/pinn_adam.py
      - problems/__init__.py
      - problems/base.py
      - problems/bp1.py
      - problems/bp2.py
      - suite/__init__.py
      - suite/core
      - suite/evaluation.py
      - suite/figures.py
      - suite/reporting.py
    outs:
      - reports/benchmarks/lm_vs_adam.json:
          cache: false
      - reports/benchmarks/lm_vs_adam.md:
          cache: false
      - reports/benchmarks/lm_vs_adam.tex:
          cache: false
      - reports/benchmarks/lm_vs_adam.png:
          cache: false
      - reports/benchmarks/lm_vs_adam.pdf:
          cache: false
  observer:
    foreach: ${pipeline_profiles}
    do:
      cmd: bash scripts/pipeline-stage observer --profile ${item}
      deps:
        - results/${item}
        - solvers  # the code it runs: the numerical code and the whole engine (tests/test_pipeline_dependencies.py)
        - problems
        - suite
      params:
        - profiles.${item}.observer
      outs:
        - reports/${item}/observer:
            cache: false
  tables:
    foreach: ${pipeline_profiles}
    do:
      cmd: bash scripts/pipeline-stage tables --profile ${item}
      deps:
        - results/${item}
        - results/fast  # the paper profile's `beside` table reads the fast profile's stores
        - reports/${item}/observer
        - reference/paper_tables.json
        - solvers  # the code it runs: the numerical code and the whole engine (tests/test_pipeline_dependencies.py)
        - problems
        - suite
      params:
        - profiles.${item}
      outs:
        - reports/${item}/tables:
            cache: false
      metrics:
        - reports/${item}/metrics:  # a JSON file per (problem, estimator): a row each in `dvc metrics show`
            cache: false
  figures:
    foreach: ${pipeline_profiles}
    do:
      cmd: bash scripts/pipeline-stage figures --profile ${item}
      deps:
        - results/${item}
        - reports/${item}/observer
        - solvers  # the code it runs: the numerical code and the whole engine (tests/test_pipeline_dependencies.py)
        - problems
        - suite
      params:
        - profiles.${item}
      outs:
        - reports/${item}/figures:
            cache: false
        # the plot data: drawn by the top-level `plots:` below only (a stage-level plots entry drew every
        # column of every CSV as two more, unintended plots)
        - reports/${item}/plots:
            cache: false
  report:
    foreach: ${pipeline_profiles}
    do:
      cmd: bash scripts/pipeline-stage report --profile ${item}
      deps:
        - reports/report.tex
        - reports/${item}/tables
        - reports/${item}/figures
        - reports/pinn_accuracy/studies.tex
        - reports/pinn_accuracy/beyond.tex
        - reports/benchmarks/lm_vs_adam.tex
        - reports/benchmarks/lm_vs_adam.pdf
        - reports/beyond
        - reports/verdict
        - solvers  # the code it runs: the numerical code and the whole engine (tests/test_pipeline_dependencies.py)
        - problems
        - suite
      outs:
        - reports/${item}/report.pdf:
            cache: false
  plots-page:  # the offline HTML template of `dvc plots show` (.dvc/config's plots.html_template)
    cmd: bash scripts/pipeline-stage plots-page
    deps:
      - solvers  # the code it runs (tests/test_pipeline_dependencies.py)
      - problems
      - suite
    outs:
      - reports/plots_template.html:
          cache: false
  cluster-projection:  # a profile on P Dask workers, projected from its stores' batch clocks and measured records
    foreach: [fast, paper]
    do:
      cmd: bash scripts/pipeline-stage benchmarks/cluster_projection.py --profile ${item}
      deps:
        - benchmarks/cluster_projection.py
        - benchmarks/harness.py
        - results/${item}
        - reports/benchmarks/batch_cost.json
        - reports/benchmarks/compile_cost.json
        - reports/benchmarks/pipeline_${item}.json
        - suite
        - solvers
        - problems
      outs:
        - reports/benchmarks/cluster_projection_${item}.json:
            cache: false
        - reports/benchmarks/cluster_projection_${item}.md:
            cache: false
plots:  # drawn by `dvc plots show` with .dvc/plots/band.json: the median over repeats, its 5th-95th band, log scale
  - bp1, profile fast, |T1_hat - T1| along the diagonal x1 = x2 = s:
      template: band
      x: s
      y:
        reports/fast/plots/bp1_T1_band.csv: median
      x_label: s
      y_label: "|T1_hat - T1| (median, 5th-95th percentile over repeats)"
  - bp2, profile fast, |T1_hat - T1| along the diagonal x1 = x2 = s:
      template: band
      x: s
      y:
        reports/fast/plots/bp2_T1_band.csv: median
      x_label: s
      y_label: "|T1_hat - T1| (median, 5th-95th percentile over repeats)"
  - bp1, profile paper, |T1_hat - T1| along the diagonal x1 = x2 = s:
      template: band
      x: s
      y:
        reports/paper/plots/bp1_T1_band.csv: median
      x_label: s
      y_label: "|T1_hat - T1| (median, 5th-95th percentile over repeats)"
  - bp2, profile paper, |T1_hat - T1| along the diagonal x1 = x2 = s:
      template: band
      x: s
      y:
        reports/paper/plots/bp2_T1_band.csv: median
      x_label: s
      y_label: "|T1_hat - T1| (median, 5th-95th percentile over repeats)"
  - bp1, profile fast, |T2_hat - T2| along the diagonal x1 = x2 = s:
      template: band
      x: s
      y:
        reports/fast/plots/bp1_T2_band.csv: median
      x_label: s
      y_label: "|T2_hat - T2| (median, 5th-95th percentile over repeats)"
  - bp2, profile fast, |T2_hat - T2| along the diagonal x1 = x2 = s:
      template: band
      x: s
      y:
        reports/fast/plots/bp2_T2_band.csv: median
      x_label: s
      y_label: "|T2_hat - T2| (median, 5th-95th percentile over repeats)"
  - bp1, profile paper, |T2_hat - T2| along the diagonal x1 = x2 = s:
      template: band
      x: s
      y:
        reports/paper/plots/bp1_T2_band.csv: median
      x_label: s
      y_label: "|T2_hat - T2| (median, 5th-95th percentile over repeats)"
  - bp2, profile paper, |T2_hat - T2| along the diagonal x1 = x2 = s:
      template: band
      x: s
      y:
        reports/paper/plots/bp2_T2_band.csv: median
      x_label: s
      y_label: "|T2_hat - T2| (median, 5th-95th percentile over repeats)"
