"""The bottom layer: what problems/, solvers/ and the rest of suite/ build on, importing nothing of ours
above it (errors, settings parsing, the plug-in registry, grids, norms, seeds, Taylor arithmetic, the
linearisation and assumption checks). problems/ and solvers/ import only from here; suite/ above this
folder (experiment, runner, store, tracking, observer, reporting, figures, pipeline, cli) orchestrates."""
