# The pipeline's profiles. `dvc repro` runs every profile in `pipeline_profiles` (the first is the default of
# the obsbench commands that take one): each keeps its stores in results/<profile>/ (tracked by git, so a fresh
# clone regenerates every report without retraining) and its reports in reports/<profile>/.
# `bash scripts/reproduce.sh <profile>` retrains one profile from scratch in a copy of the tree under
# runs/<profile>/ (any profile defined below, quick included) and compares its stores with the committed ones;
# no tracked file of this tree changes.
# fast (the default, the README's main job): every table with the paper's repeat counts in about 10 minutes on
#   2 cores (README, "The fast profile"). Greedy and black-box PINNs with a fixed linear part (the Sylvester
#   solution) and Chebyshev-Lobatto training nodes, the paper's schedules, budgets read off
#   reports/benchmarks/time_to_accuracy.md: 400 LM iterations per stage on bp1,
#   200 on bp2; on bp1 the greedy PINN collocates also at the images within 0.5 of the origin, on 12 nodes per
#   axis (image_radius, train_points: bp1's Phi maps the box out of itself); on bp2 each repeat trains 2
#   candidates through the first 5 stages and keeps the one with the lower stage losses
#   (reports/benchmarks/greedy_candidates.md). Single-domain: the fixed linear part and Lobatto nodes at 1000
#   iterations; on bp1 also a 2x8x8x2 network and the equation collocated at the images within 2 of the origin.
#   The black-box PINN with exact network Jacobians (jacobian=exact), on bp1 at the images like the greedy one.
#   Every PINN (and the KKL regression's LM) computes J^T J with the compiled symmetric product inside the
#   kernel's loop (gram_product's default, tiled: half the FLOPs of the general product and faster than BLAS's
#   syrk at these shapes: reports/benchmarks/gram_padding_tiled.md).
#   KKL regression (the trajectory-regression family, LM and Adam; README, "Method families"): the field's data
#   recipe (2000 states in the domain taken back through Phi^-1 until 90% of the pairs are exact to 1e-8, then
#   simulated forward from z = 0) and the PINNs' fixed linear part; on bp1 the family is not applicable (the pairs'
#   linearised error r ||A^m S F^-m|| is >= 1.02 for every m), so it gets the small LM budget.
# paper: the paper's repeat counts (400 greedy, 100 for the PINN others; the power series is deterministic).
#   Iteration budgets per LM run are ours, not the paper's 50000: at 50000 per greedy stage one repeat takes
#   ~20 min on 2 cores (the paper's MATLAB runs could not reach 50000 either: with forward-difference Jacobians
#   of 57 parameters an iteration costs ~58 of its 500000 function evaluations; reports/benchmarks/matlab_tolerances_*.md).
#   Greedy gets 2000 per stage on bp1 and 5000 on bp2: of the budgets tried (500, 2000, 5000) the smallest at
#   which it beats single-domain training by the paper's >= 10x on the median Linf(T1) (reports/pinn_accuracy.md).
#   J^T J by the compiled symmetric product like every profile (the paper's method unchanged, only J^T J's rounding
#   differs from BLAS's: reports/benchmarks/gram_padding_znver5_paper.md). The black-box PINN takes J by finite
#   differences and forms J^T J outside the kernel.
#   best_of: each repeat also reported as the lowest training loss of 4 (400 greedy repeats -> 100).
#   beside: its report also tabulates the fast profile's results beside the paper's method and the paper.
# quick: the same pipeline on a handful of cheap repeats, a few minutes on 2 cores (CI's test uses it).
pipeline_profiles: [fast, paper]
profiles:
  fast:
    problems: [bp1, bp2]
    n_jobs: 2
    uncertainty_counts: [100, 200, 300, 400]
    best_of: 4
    solvers:
      power-series: {repeats: 1, settings: {order: 6}}
      pinn-single:
        repeats: 100
        settings: {fixed_linear: true, train_grid: lobatto, max_iterations: 1000}
        per_problem: {bp1: {widths: [8, 8], image_radius: 2}}
      pinn-greedy:
        repeats: 400
        settings: {fixed_linear: true, train_grid: lobatto, max_iterations: 400}
        per_problem:
          bp1: {image_radius: 0.5, train_points: 12}
          bp2: {max_iterations: 200, candidates: 2, choose_after: 5}
      pinn-blackbox:
        repeats: 100
        settings: {jacobian: exact, fixed_linear: true, train_grid: lobatto, max_iterations: 200}
        per_problem: {bp1: {image_radius: 0.5, train_points: 12}}
      kkl-regression:
        repeats: 100
        settings: {max_iterations: 600, samples: 2000, horizon: 1, fixed_linear: true}
        per_problem: {bp1: {max_iterations: 100, samples: 500}}
      kkl-regression-adam:
        repeats: 100
        settings: {samples: 2000, horizon: 1, fixed_linear: true}
        per_problem: {bp1: {samples: 500}}
    observer: {networks: 10, grid: 7, horizon: 60, steps: 50, restarts_per_axis: 3, basin_grid: 15, noise_levels: [0, 0.001, 0.01], noise_seeds: 5}
  paper:
    problems: [bp1, bp2]
    n_jobs: 2
    uncertainty_counts: [100, 200, 300, 400]
    best_of: 4
    beside: fast
    solvers:
      power-series: {repeats: 1, settings: {order: 6}}
      pinn-single: {repeats: 100, settings: {max_iterations: 5000}}
      pinn-greedy:
        repeats: 400
        settings: {max_iterations: 2000}
        per_problem: {bp2: {max_iterations: 5000}}
      pinn-blackbox: {repeats: 100, settings: {max_iterations: 100}}
    observer: {networks: 10, grid: 7, horizon: 60, steps: 50, restarts_per_axis: 3, basin_grid: 15, noise_levels: [0, 0.001, 0.01], noise_seeds: 5}
  # beyond: a study (see `studies` below): tri3 (n = 3, closed-form T) and the sampled Duffing oscillator (a
  # simulator, no closed-form T), small seeded studies; every profile's report includes its tables.
  beyond:
    problems: [tri3, duffing]
    n_jobs: 2
    solvers:
      power-series: {repeats: 1, settings: {order: 6}}
      pinn-single:
        repeats: 16
        settings: {fixed_linear: true, train_grid: lobatto, max_iterations: 500}
        per_problem: {tri3: {train_points: 8}}
      pinn-greedy:
        repeats: 16
        settings: {fixed_linear: true, train_grid: lobatto, max_iterations: 200}
        per_problem: {tri3: {train_points: 8}}
      pinn-blackbox:
        repeats: 16
        settings: {jacobian: exact, fixed_linear: true, train_grid: lobatto, max_iterations: 200}
        per_problem: {tri3: {train_points: 8}}
      kkl-regression:
        repeats: 16
        settings: {max_iterations: 300, samples: 2000, horizon: 2, fixed_linear: true}
      kkl-regression-adam:
        repeats: 16
        settings: {samples: 2000, horizon: 2, fixed_linear: true}
    observer: {networks: 1, grid: 5, horizon: 60, steps: 50, restarts_per_axis: 3}
  # examples: a study of plug-ins from outside the package (examples/): a damped pendulum known only by its
  # simulator on the symmetric box [-0.8, 0.8]^2, and a least-squares polynomial solver, beside the black-box PINN
  # and the KKL regression (both optimizers, their defaults)
  examples:
    problems: [pendulum]
    n_jobs: 2
    solvers:
      polyfit: {repeats: 1, settings: {degree: 5}}
      pinn-blackbox:
        repeats: 16
        settings: {jacobian: exact, fixed_linear: true, train_grid: lobatto, max_iterations: 200}
      kkl-regression: {repeats: 16}
      kkl-regression-adam: {repeats: 16}
    observer: {networks: 1, grid: 7, horizon: 60, steps: 50, restarts_per_axis: 3}
  # verdict: every method family on five problems, at the settings below and tuned (tune: Optuna's seeded TPE over
  # each solver's declared search space, the same CPU budget of trials for every family and problem, scored on a
  # validation grid disjoint from the test grid; suite/pipeline/verdict_stage.py). `dvc repro verdict` runs the
  # tuning (results/tuning/verdict/), the repeats at both settings (results/verdict/) and the verdict tables
  # (reports/verdict/tables/); the fast profile's report includes them.
  verdict:
    problems: [bp1, bp2, tri3, duffing, pendulum]
    plugins: examples
    n_jobs: 2
    tune: {budget: 30, trial_repeats: 2}
    solvers:
      power-series: {repeats: 1, settings: {order: 6}}
      pinn-single:
        repeats: 8
        settings: {fixed_linear: true, train_grid: lobatto, max_iterations: 300}
        per_problem: {tri3: {train_points: 8}}
      pinn-greedy:
        repeats: 8
        settings: {fixed_linear: true, train_grid: lobatto, max_iterations: 100}
        per_problem: {tri3: {train_points: 8}}
      pinn-blackbox:
        repeats: 8
        settings: {jacobian: exact, fixed_linear: true, train_grid: lobatto, max_iterations: 100}
        per_problem: {tri3: {train_points: 8}}
      kkl-regression:
        repeats: 8
        settings: {samples: 2000, horizon: 1, fixed_linear: true, max_iterations: 300}
      kkl-regression-adam:
        repeats: 8
        settings: {samples: 2000, horizon: 1, fixed_linear: true}
      collocation-poly: {repeats: 1}
      collocation-rf: {repeats: 8}
    observer: {networks: 1, grid: 5, horizon: 60, steps: 50, restarts_per_axis: 3}
  quick:
    problems: [bp1, bp2]
    n_jobs: 2
    uncertainty_counts: [2, 4, 6]
    best_of: 2
    solvers:
      power-series: {repeats: 1, settings: {order: 6}}
      pinn-single: {repeats: 4, settings: {max_iterations: 40}}
      pinn-greedy: {repeats: 6, settings: {max_iterations: 10}}
      pinn-blackbox: {repeats: 2, settings: {max_iterations: 2}}
    observer: {networks: 2, grid: 4, horizon: 40, steps: 40, restarts_per_axis: 3, basin_grid: 6, noise_levels: [0, 0.01], noise_seeds: 2, noise_grid: 2}
# Studies: profiles past the paper's tables, of any problems and solvers (dvc.yaml's study-experiments@<name> and
# study@<name> stages: results/<name>/, reports/<name>/ with a table per problem and the residual's figures). Each
# maps its profile to the folder (or file) of plug-ins its problems and solvers come from, a dependency of its
# stages; `problems` where they are all built in. Add your own: a profile above and a line here.
studies:
  beyond: problems
  examples: examples
