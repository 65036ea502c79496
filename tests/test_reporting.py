"""Tables, figures, the LaTeX report and the DVC pipeline."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from suite import figures, reporting
from suite.core.errors import ConfigError
from suite.pipeline import copy_working_tree, experiment_for, load_profile

ROOT = Path(__file__).resolve().parents[1]
IN_CI = bool(os.environ.get("CI"))


def frame_of(values_T1_Linf, statuses=None) -> pd.DataFrame:
    count = len(values_T1_Linf)
    data = {"repeat": np.arange(count), "status": statuses or ["ok"] * count}
    for component in ("T1", "T2"):
        for k, norm in enumerate(("L1", "L2", "Linf")):
            data[f"{component}_{norm}"] = (
                np.asarray(values_T1_Linf, dtype=float) * (k + 1) * (2 if component == "T2" else 1)
            )
    return pd.DataFrame(data)


def test_statistics_are_numpys_percentiles_over_the_usable_repeats_only():
    values = np.linspace(1.0, 2.0, 21)
    frame = frame_of([*values, 1e9], statuses=["ok"] * 21 + ["failed"])
    median, p5, p95 = reporting.statistics(frame, "T1_Linf")
    expected = np.percentile(values * 3, [50, 5, 95])
    assert (median, p5, p95) == pytest.approx(tuple(expected), rel=1e-15)


def test_the_error_table_has_the_papers_layout():
    table = reporting.error_table({"power series": frame_of([0.5]), "PINN greedy": frame_of([1.0, 2.0, 3.0])},
                                  deterministic=("power series",))  # fmt: skip
    assert list(table.index) == [(c, n) for c in ("T1", "T2") for n in ("L1", "L2", "Linf")]
    assert table.loc[("T1", "L1"), "power series"] == "0.500"  # three significant digits, trailing zeros kept
    assert table.loc[("T1", "L1"), "PINN greedy"] == "2 (1.10, 2.90)"


def test_the_uncertainty_table_takes_the_first_n_repeats():
    frame = frame_of(np.arange(1, 401, dtype=float))
    table = reporting.uncertainty_table(frame, (100, 200, 400, 800))
    assert list(table.columns) == ["100 repeats", "200 repeats", "400 repeats"]  # 800 are not there
    assert table.loc[("T1", "L1"), "100 repeats"].startswith("50.5 ")
    assert table.loc[("T1", "L1"), "200 repeats"].startswith("100 ")


def test_best_of_keeps_the_lowest_training_loss_of_each_group_of_k_repeats():
    errors = [5.0, 1.0, 3.0, 9.0, 2.0, 8.0, 7.0, 4.0, 6.0, 0.5]
    frame = frame_of(errors, statuses=["ok", "ok", "failed", "ok", "ok", "ok", "failed", "failed", "ok", "ok"])
    frame["loss"] = [0.3, 0.1, 1e-9, 0.2, 0.5, 0.4, 0.1, 0.2, 0.9, 0.0]
    frame = frame.sample(frac=1.0, random_state=3)  # the store's row order is not the repeat order
    selected = reporting.best_of(frame, 3)
    # groups {0,1,2}, {3,4,5}, {6,7,8}; repeat 9 is an incomplete group. Failed repeats 2 (lowest loss), 6, 7
    # cannot be chosen; the loss chooses, never the error (group 2 keeps repeat 3 of error 9, not 4 of error 2)
    assert selected["selected_from"].tolist() == [1, 3, 8]
    assert selected["repeat"].tolist() == [0, 1, 2]
    assert selected["restarts"].tolist() == [2, 3, 1]
    assert selected["T1_Linf"].tolist() == pytest.approx([3 * 1.0, 3 * 9.0, 3 * 6.0])
    all_failed = reporting.best_of(frame_of([1.0, 2.0], statuses=["failed", "failed"]).assign(loss=1.0), 2)
    assert all_failed["status"].tolist() == ["failed"] and all_failed["restarts"].tolist() == [0]
    with pytest.raises(ValueError, match="k must be a positive integer"):
        reporting.best_of(frame, 0)


def test_the_comparison_puts_the_paper_beside_ours_with_the_ratio_of_medians():
    paper = {"T1": {"L1": [4.0, 1.0, 9.0]}, "T2": {"L1": 0.0}}
    table = reporting.comparison_table(frame_of([1.0, 2.0, 3.0]), paper)
    assert table.loc[("T1", "L1"), "paper"] == "4 (1, 9)"
    assert table.loc[("T1", "L1"), "_ratio"] == pytest.approx(2.0 / 4.0)
    assert table.loc[("T2", "L1"), "ours / paper"] == "inf" or not np.isfinite(table.loc[("T2", "L1"), "_ratio"])
    assert table.loc[("T1", "L2"), "paper"] == "n/a"


def test_latex_is_escaped_and_uses_booktabs():
    table = reporting.error_table({"PINN_greedy & co": frame_of([1.0, 2.0])})
    latex = reporting.to_latex(table, "errors of T_1 at 50% & more on the 20x20 grid, Linf(T1) below 1e-3", "tab:x")
    assert r"\toprule" in latex and r"\bottomrule" in latex and r"\label{tab:x}" in latex
    assert r"PINN\_greedy" in latex and r"\& co" in latex and r"T\_1 at 50\% \& more" in latex
    assert "_ratio" not in latex
    # paper-ready: numbers, norms and components in math, percentiles under the median, ASCII math in the caption
    assert r"$20\times 20$" in latex and r"$L_\infty(T_1)$ below $10^{-3}$" in latex
    assert r"$T_1$ & $L_\infty$" in latex
    assert r"\begin{tabular}[t]{@{}l@{}}$1.50$\\ ($1.05$, $1.95$)\end{tabular}" in latex


def test_the_report_says_which_profile_made_it():
    from suite.pipeline import profile_statement

    text = profile_statement(load_profile(name="quick"))
    assert text.startswith("\\noindent Made by the profile quick of params.yaml")
    assert "\\item pinn-greedy: 6 repeats; max\\_iterations=10" in text and "best of 2 by training loss" in text
    assert "\\raggedright" in text  # a long setting never runs into the margin
    assert "_" not in text.replace("\\_", "")  # every underscore escaped for LaTeX


def test_unknown_profiles_are_refused_with_the_defined_ones(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text((ROOT / "params.yaml").read_text())
    assert load_profile(params).name == "fast"
    assert load_profile(params, "quick").solvers["pinn-greedy"].repeats >= 1
    with pytest.raises(ConfigError, match="defined: fast, paper, beyond, examples, verdict, quick"):
        load_profile(params, "fastest")
    params.write_text((ROOT / "params.yaml").read_text().replace("best_of: 4", "best_of: 0", 1))
    with pytest.raises(ConfigError, match="best_of must be a positive integer"):
        load_profile(params)
    params.write_text((ROOT / "params.yaml").read_text())
    profile = load_profile(params, "paper")
    # per_problem overrides the profile's settings for that problem only, and keeps the others
    assert dict(experiment_for(profile, "bp1", "pinn-greedy").settings) == {"max_iterations": "2000"}
    assert dict(experiment_for(profile, "bp2", "pinn-greedy").settings) == {"max_iterations": "5000"}
    fast = load_profile(params)
    bp2 = dict(experiment_for(fast, "bp2", "pinn-greedy").settings)
    assert bp2["max_iterations"] == "200" and bp2["candidates"] == "2"  # bp2's own
    assert bp2["train_grid"] == "lobatto" and "image_radius" not in bp2  # the profile's kept, bp1's not taken
    text = (ROOT / "params.yaml").read_text()
    stray = yaml.safe_load(text)
    stray["profiles"]["fast"]["solvers"]["pinn-greedy"]["per_problem"] = {"bp3": {"max_iterations": 10}}
    params.write_text(yaml.safe_dump(stray))
    with pytest.raises(ConfigError, match="bp3 is not among the profile's problems"):
        load_profile(params)
    params.write_text(text.replace("pipeline_profiles: [fast, paper]", "pipeline_profiles: [fast, papr]", 1))
    with pytest.raises(ConfigError, match="pipeline_profiles names papr, not defined under profiles"):
        load_profile(params)
    params.write_text(text.replace("pipeline_profiles: [fast, paper]", "pipeline_profiles: fast", 1))
    with pytest.raises(ConfigError, match="pipeline_profiles must be a non-empty list"):
        load_profile(params)
    params.write_text(text.replace("beside: fast", "beside: paper", 1))
    with pytest.raises(ConfigError, match="beside must name another defined profile"):
        load_profile(params, "paper")
    with pytest.raises(ConfigError, match="not defined"):
        copy_working_tree(tmp_path / "copy", ("nope",))
    assert not (tmp_path / "copy").exists()  # refused before anything was copied


def test_the_error_map_draws_each_value_at_its_own_point():
    # the paper's Chebyshev test grid runs from 0 down to the corner; the maps were once drawn mirrored through
    # the centre (the power series' error, exact at the origin, showed its maximum there). With an error that
    # grows away from the origin, the smallest drawn cell must be the one nearest the origin, the largest the
    # corner, and every drawn value the value at that cell's coordinates
    from problems import get_problem
    from suite.core.grids import evaluation_grid

    points = evaluation_grid(get_problem("bp1").box)
    assert points[0, 0] > points[-1, 0]  # descending: the case that was mirrored
    error = np.abs(points).sum(axis=1) + 0.1 * points[:, 0] ** 2
    x1, x2, image = figures.grid_image(points, error)
    assert np.all(np.diff(x1) > 0) and np.all(np.diff(x2) > 0)
    i2, i1 = np.unravel_index(np.argmin(image), image.shape)
    assert (x1[i1], x2[i2]) == (x1.max(), x2.max())  # nearest the origin: the largest coordinates, both < 0
    i2, i1 = np.unravel_index(np.argmax(image), image.shape)
    assert (x1[i1], x2[i2]) == (x1.min(), x2.min())
    X1, X2 = np.meshgrid(x1, x2)
    assert np.allclose(image, np.abs(X1) + np.abs(X2) + 0.1 * X1**2, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="not a 20 x 20 tensor grid"):
        figures.grid_image(points[:-1], error[:-1])


def test_a_figure_drawn_twice_gives_the_same_bytes(tmp_path):
    # the PDF once carried its creation time, so every dvc repro rewrote every committed figure
    s = np.linspace(-0.5, 0, 11)
    bands = {"x": np.abs(np.stack([s, s, s]))[:, :, None] * np.ones((1, 1, 2))}
    first = figures.error_bands(s, bands, "t", tmp_path / "a" / "band")
    second = figures.error_bands(s, bands, "t", tmp_path / "b" / "band")
    for one, other in zip(first, second):
        assert one.read_bytes() == other.read_bytes()


def test_heatmaps_are_images_in_the_pdf_so_no_viewer_draws_seams_between_their_cells(monkeypatch, tmp_path):
    # the error maps' cells, drawn as vector quads, showed light lines between them in the report's PDF
    from matplotlib.collections import QuadMesh

    captured = []
    monkeypatch.setattr(figures, "save", lambda figure, stem: captured.append(figure) or [])
    axis = np.linspace(-0.5, 0, 5)
    grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    figures.surfaces([axis, axis], grid**2, "surfaces", tmp_path / "a")
    figures.error_maps(grid, {"x": grid * 1e-3}, "maps", tmp_path / "b")
    meshes = [c for figure in captured for ax in figure.axes for c in ax.collections if isinstance(c, QuadMesh)]
    # the surfaces' 2 maps and their 2 colour bars; the error maps' 2 maps and the one bar they share
    assert len(meshes) == 7 and all(mesh.get_rasterized() for mesh in meshes)
    maps = captured[1]
    assert sum(ax.get_label() == "<colorbar>" for ax in maps.axes) == 1


def test_every_figure_writes_a_png_and_a_pdf(tmp_path):
    axis = np.linspace(-0.5, 0, 5)
    grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    written = [
        *figures.surfaces([axis, axis], grid**2, "surfaces", tmp_path / "a"),
        *figures.error_maps(grid, {"x": grid * 1e-3, "zero": 0 * grid}, "maps", tmp_path / "b"),
        *figures.error_bands(
            axis, {"x": np.abs(np.stack([grid[:5], grid[:5] * 2, grid[:5] * 3]))}, "bands", tmp_path / "c"
        ),  # fmt: skip
        *figures.observer_errors(
            {"x": np.geomspace(1, 1e-6, 10), "to zero": np.array([1.0, 1e-3, 0.0])}, "observer", tmp_path / "d"
        ),
        *figures.orders({("x", ""): (np.arange(1, 4), np.array([1.0, 0.1, 0.01]))}, "orders", tmp_path / "e"),
    ]
    assert len(written) == 10
    for path in written:
        head = path.read_bytes()[:8]
        assert head.startswith(b"%PDF-") if path.suffix == ".pdf" else head.startswith(b"\x89PNG")


def _pdflatex_or_skip():
    if shutil.which("pdflatex") is None:
        if IN_CI:
            pytest.fail("pdflatex is missing in CI: scripts/test.sh installs texlive-latex-base")
        pytest.skip("pdflatex is not installed (apt-get install texlive-latex-base texlive-latex-recommended)")


def _compiles(folder: Path, tex: str) -> None:
    result = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", tex], cwd=folder,
                            capture_output=True, text=True, timeout=120)  # fmt: skip
    assert result.returncode == 0, result.stdout[-2000:]
    assert (folder / tex).with_suffix(".pdf").read_bytes().startswith(b"%PDF-")


def test_a_generated_table_compiles_with_pdflatex(tmp_path):
    _pdflatex_or_skip()
    table = reporting.error_table({"PINN greedy": frame_of([1.0, 2.0, 3.0])})
    body = reporting.to_latex(table, "bp1_errors: median (p5, p95)", "tab:1")
    packages = "".join(f"\\usepackage{{{package}}}" for package in reporting.LATEX_PACKAGES)
    document = f"\\documentclass{{article}}{packages}\\begin{{document}}\n" + body + "\n\\end{document}\n"
    (tmp_path / "t.tex").write_text(document)
    _compiles(tmp_path, "t.tex")


def test_the_report_compiles_when_a_profile_made_only_some_tables(tmp_path):
    _pdflatex_or_skip()
    (tmp_path / "tables").mkdir()
    (tmp_path / "figures").mkdir()
    table = reporting.error_table({"PINN greedy": frame_of([1.0, 2.0, 3.0])})
    (tmp_path / "tables" / "bp1_errors.tex").write_text(reporting.to_latex(table, "only this one", "tab:1"))
    shutil.copy(ROOT / "reports" / "report.tex", tmp_path / "report.tex")
    _compiles(tmp_path, "report.tex")
    # [T1]{fontenc} with Latin Modern (scripts/install_latex.sh installs lmodern): scalable Type 1 fonts, never
    # the bitmap (Type 3) fonts T1 falls back to without them
    if shutil.which("pdffonts") and subprocess.run(["kpsewhich", "lmodern.sty"], capture_output=True).returncode == 0:
        fonts = subprocess.run(["pdffonts", str(tmp_path / "report.pdf")], capture_output=True, text=True).stdout
        assert "LMRoman" in fonts and "Type 3" not in fonts, fonts


def _caption(tex: str) -> str:
    """The argument of the first \\caption{...} in ``tex`` (braces balanced)."""
    start = tex.index("\\caption{") + len("\\caption{")
    depth, end = 1, start
    while depth:
        depth += {"{": 1, "}": -1}.get(tex[end], 0) if tex[end - 1] != "\\" else 0
        end += 1
    return tex[start : end - 1]


@pytest.mark.parametrize("name", ["fast", "paper"])
def test_every_committed_caption_says_in_words_what_is_drawn_and_over_how_many_repeats(name):
    # captions were file names with underscores printed as dot accents ("bp1˙error˙band") and internal keys
    # ("Paper: tab:NormsS2_Ex2"); the report falls back to the file name where a figure has no caption file
    from suite.pipeline import ProfileResults

    profile = load_profile(name=name)
    reports = ROOT / "reports" / name
    figures_drawn = sorted((reports / "figures").glob("*.pdf"))
    assert figures_drawn
    for pdf in figures_drawn:
        assert pdf.with_suffix(".tex").exists(), f"{pdf.name} has no caption: the report would print its file name"
        caption = _caption(pdf.with_suffix(".tex").read_text())
        words = re.sub(r"\$[^$]*\$", "", caption)  # what is not mathematics
        assert pdf.stem not in caption and not re.search(r"(?<!\\)_", words), caption
        assert len(words.split()) >= 8, caption
    for table in sorted((reports / "tables").glob("*.tex")):
        if "\\caption{" in (text := table.read_text()):
            assert "tab:" not in _caption(text), table.name
    numbers = {"bp1": (1, 2), "bp2": (3, 4)}  # the paper's tables, by their number in the paper
    for problem in profile.problems:
        errors, uncertainty = numbers[problem]
        assert f"As in the paper's Table {errors}." in _caption(
            (reports / "tables" / f"{problem}_errors.tex").read_text()
        )
        assert f"As in the paper's Table {uncertainty}." in _caption(
            (reports / "tables" / f"{problem}_uncertainty.tex").read_text()
        )
        band = _caption((reports / "figures" / f"{problem}_error_band.tex").read_text())
        for solver in profile.network_solvers():
            stored = ProfileResults(profile).frame(problem, solver)
            assert f"{reporting.solver_title(solver)}, {len(stored)} repeats" in band, band


def _git_status(root: Path) -> str:
    return subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True, check=True).stdout


def test_dvc_repro_of_the_quick_profile_in_a_fresh_copy(tmp_path):
    _pdflatex_or_skip()
    repository = tmp_path / "repo"
    repository.mkdir()
    before = _git_status(ROOT)  # running the quick profile edits no file of this tree (profile isolation)
    copy_working_tree(repository, ("quick",))
    assert re.search(r"^pipeline_profiles: \[quick\]$", (repository / "params.yaml").read_text(), flags=re.M)
    assert (repository / "results" / "fast").is_dir()  # the other profiles' stores stay; only quick is retrained
    environment = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    environment["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{environment.get('PATH', '')}"
    dvc = [sys.executable, "-m", "dvc"]

    def run(*arguments: str) -> subprocess.CompletedProcess:
        return subprocess.run([*arguments], cwd=repository, env=environment, capture_output=True, text=True,
                              timeout=1800)  # fmt: skip

    for command in (["git", "init", "-q"], ["git", "add", "-A"]):
        assert run(*command).returncode == 0
    first = run(*dvc, "repro")
    assert first.returncode == 0, first.stdout[-4000:] + first.stderr[-4000:]
    assert "Running stage 'experiments@quick'" in first.stdout  # all 8 experiments in one stage
    assert "experiments@fast" not in first.stdout  # only the profiles of pipeline_profiles run
    # the stages of no profile (the studies) stay locked: their committed inputs are unchanged, so they do not run
    assert "Running stage 'study-experiments@" not in first.stdout and "Running stage 'study@" not in first.stdout
    assert "Running stage 'lm-vs-adam'" not in first.stdout
    reports = repository / "reports" / "quick"
    assert (reports / "report.pdf").read_bytes().startswith(b"%PDF-")
    greedy = json.loads((reports / "metrics" / "bp1" / "pinn-greedy.json").read_text())
    assert np.isfinite(greedy["T1_Linf_median"]) and greedy["repeats"] == 6
    best_of = json.loads((reports / "metrics" / "bp1" / "pinn-greedy-best-of-2.json").read_text())
    assert best_of["repeats"] == 3  # quick: 6 greedy repeats, best of 2
    for table in ("bp1_errors", "bp1_uncertainty", "bp2_errors", "bp1_pinn-greedy_comparison", "observer_convergence",
                  "bp1_best_of", "bp2_pinn-greedy_best_of_comparison"):  # fmt: skip
        assert r"\toprule" in (reports / "tables" / f"{table}.tex").read_text()
    assert (reports / "figures" / "bp1_error_band.png").stat().st_size > 10_000
    assert len(list((repository / "results" / "quick").rglob("*.parquet"))) == 8
    second = run(*dvc, "repro")
    assert second.returncode == 0 and "up to date" in second.stdout
    status = run(*dvc, "status")
    assert status.returncode == 0 and "up to date" in status.stdout, status.stdout[-2000:]
    shown = run(*dvc, "metrics", "show")
    assert shown.returncode == 0 and "T1_Linf_median" in shown.stdout
    # a row per (problem, estimator) and a column per key, not one row of every number
    rows = [line for line in shown.stdout.splitlines() if line.startswith("reports/quick/metrics/")]
    assert "reports/quick/metrics/bp1/pinn-greedy.json" in shown.stdout and len(rows) >= 8
    assert len(shown.stdout.splitlines()[0].split()) <= 12
    plots = run(*dvc, "plots", "show", "--out", "plots-html")
    assert plots.returncode == 0, plots.stderr[-2000:]
    assert _git_status(ROOT) == before
    page = (repository / "plots-html" / "index.html").read_text(encoding="utf-8")
    assert "cdn.jsdelivr" not in page and '<meta charset="utf-8">' in page  # the offline template (.dvc/config)


def test_observer_curves_that_coincide_stay_distinguishable_and_the_map_error_has_its_own_panel(monkeypatch, tmp_path):
    # bp1's five observer curves coincided and only the last drawn was visible; each now has its own line
    # style and marker, the same in both panels, and the right panel shows what each map adds
    from suite import figures

    captured = {}
    monkeypatch.setattr(figures, "save", lambda figure, stem: captured.setdefault("figure", figure) and [])
    same = np.geomspace(1.0, 1e-5, 50)
    curves = {name: same for name in ("a", "b", "c", "d", "e")}
    deviations = {"a": same * 1e-3, "c": same * 1e-6}
    figures.observer_errors(curves, "t", tmp_path / "x", deviations=deviations, reference="e", tolerance=1e-6)
    left, right = captured["figure"].axes
    styles = {line.get_label(): (line.get_linestyle(), line.get_marker(), line.get_color()) for line in left.lines}
    assert len({styles[name] for name in curves}) == 5  # five distinct looks for five coinciding curves
    for line in right.lines:
        if line.get_label() in deviations:
            assert (line.get_linestyle(), line.get_marker(), line.get_color()) == styles[line.get_label()]
    assert any("tolerance" in line.get_label() for line in right.lines)


def test_every_stage_runs_with_the_projects_interpreter_whatever_the_shell(tmp_path):
    # `.venv/bin/dvc repro` without an activated venv ran the stages with the system python ("No module named
    # 'pandas'") after DVC had deleted reports/observer/
    import yaml

    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    commands = [stage["do"]["cmd"] if "do" in stage else stage["cmd"] for stage in stages.values()]
    assert commands and all(command.startswith("bash scripts/pipeline-stage ") for command in commands)
    bare = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}  # no venv on PATH, nothing activated
    result = subprocess.run(["bash", str(ROOT / "scripts" / "pipeline-stage"), "--help"], cwd=tmp_path, env=bare,
                            capture_output=True, text=True, timeout=120)  # fmt: skip
    assert result.returncode == 0 and "usage: python -m suite.pipeline" in result.stdout, result.stderr[-2000:]


def test_solver_titles_paper_columns_and_problem_forms_come_from_the_plug_ins():
    # they were hard-coded in the reporting module and the pipeline (six solver loops, a "-bb" suffix)
    from suite.core.errors import ConfigError
    from suite.pipeline.profiles import problem_for

    assert (
        reporting.solver_title("pinn-greedy") == "PINN greedy"
        and reporting.paper_column("pinn-greedy") == "pinn_greedy"
    )
    assert reporting.paper_column("pinn-blackbox") is None
    assert problem_for("bp1", "pinn-greedy") == "bp1" and problem_for("bp1", "pinn-blackbox") == "bp1-bb"
    assert problem_for("tri3", "pinn-blackbox") == "tri3-bb" and problem_for("duffing", "pinn-blackbox") == "duffing-bb"
    with pytest.raises(ConfigError, match="no registered problem is its twin"):
        problem_for("duffing-bb", "pinn-greedy")  # a simulator has no model form to give a model-based solver
    profile = load_profile(name="quick")
    assert profile.paper_solvers() == ["power-series", "pinn-single", "pinn-greedy"]
    assert profile.network_solvers(model_only=True) == ["pinn-single", "pinn-greedy"]


def test_dvc_plots_draws_only_the_intended_plots():
    # a stage-level `plots: reports/plots` without `y` added two plots of every column to the page
    import yaml

    pipeline_file = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    assert all("plots" not in stage for stage in pipeline_file["stages"].values())
    titles = [next(iter(entry)) for entry in pipeline_file["plots"]]
    assert titles and all(entry[title].get("y") for entry, title in zip(pipeline_file["plots"], titles))


def test_wide_tables_wrap_to_the_text_width_and_angle_brackets_print_as_such(tmp_path):
    # the beside and inverse tables ran off the page, then were shrunk below \small; "x2 <= -0.6" printed as
    # "x2 ¡= -0.6" in the default font. A table of long text wraps its text columns (ragged right, 14em), and a
    # table still wider than the text scales itself to it (one narrower is left at its size)
    assert reporting.latex_text("a < b > c") == r"a \textless{} b \textgreater{} c"
    frame = pd.DataFrame({"inverse": ["Newton + restarts (3 per axis)", "Newton"], "settled": ["100.0%", "57.1%"]})
    wide = reporting.to_latex(frame.set_index("inverse"), "x <= 1", "tab:w", fit_width=True)
    assert r"\begin{tabular}{>{\raggedright\arraybackslash}p{14em}l}" in wide
    assert r"x $\le$ 1" in wide and wide.count(reporting.FIT_TO_TEXT) == 1
    numbers = reporting.to_latex(reporting.error_table({"PINN greedy": frame_of([1.0, 2.0, 3.0])}), "t", "tab:n",
                                 fit_width=True)  # fmt: skip
    assert "p{14em}" not in numbers  # nothing to wrap: numbers keep their width
    _pdflatex_or_skip()
    packages = "".join(f"\\usepackage{{{package}}}" for package in reporting.LATEX_PACKAGES)
    document = f"\\documentclass{{article}}{packages}\\begin{{document}}\n"
    (tmp_path / "w.tex").write_text(document + wide + "\n\\end{document}\n")
    _compiles(tmp_path, "w.tex")


def test_the_error_band_legend_sits_below_the_panels_not_over_the_bands(monkeypatch, tmp_path):
    # the legend inside each panel covered the upper 95th-percentile band (bp2's T2 panel)
    from suite import figures

    captured = {}
    monkeypatch.setattr(figures, "save", lambda figure, stem: captured.setdefault("figure", figure) and [])
    s = np.linspace(-0.9, 0.0, 20)
    band = np.stack([np.full((20, 2), 1e-4), np.full((20, 2), 1e-3), np.full((20, 2), 1e-2)])
    figures.error_bands(s, {"PINN greedy": band, "PINN entire domain": band}, "t", tmp_path / "b")
    figure = captured["figure"]
    assert all(ax.get_legend() is None for ax in figure.axes)
    (legend,) = figure.legends
    figure.canvas.draw()
    renderer = figure.canvas.get_renderer()
    legend_top = legend.get_window_extent(renderer).y1
    assert all(legend_top <= ax.get_window_extent(renderer).y0 for ax in figure.axes)
    assert [text.get_text() for text in legend.get_texts()] == ["PINN greedy", "PINN entire domain"]  # one each
    # its swatch is the band with the median line over it, in the solver's colour
    assert all(isinstance(handle, tuple) for handle in legend.legend_handles) or len(legend.legend_handles) == 2


def test_layout_overflows_reads_what_does_not_fit_from_a_pdflatex_log():
    from suite.pipeline.report_stage import layout_overflows

    log = "\n".join([
        "Overfull \\hbox (17.909pt too wide) in alignment at lines 1--6",
        "Overfull \\hbox (0.91913pt too wide) in paragraph at lines 16--16",  # TeX's rounding: within 2 pt
        "Overfull \\vbox (294.15971pt too high) has occurred while \\output is active []",
        "LaTeX Warning: Float too large for page by 130.42432pt on input line 51.",
        "Underfull \\hbox (badness 10000) in paragraph at lines 26--26",
    ])  # fmt: skip
    found = layout_overflows(log)
    assert found == [log.splitlines()[0], log.splitlines()[2], log.splitlines()[3]]
    assert layout_overflows(log, tolerance_pt=0.5)[1].startswith("Overfull \\hbox (0.91913pt")


@pytest.mark.parametrize("profile", ["fast", "paper"])
def test_every_page_of_the_committed_reports_fits_the_page(profile, tmp_path):
    # the error-map figures ran 294 pt past the page's foot, a beyond table's solver column collapsed to a letter,
    # the observer's inverse table was 130 pt taller than a page: pdflatex's log names each; none may be left
    from suite.pipeline.report_stage import layout_overflows, stage_report

    _pdflatex_or_skip()
    log = stage_report(ROOT / "reports" / "report.tex", ROOT / "reports" / profile, output=tmp_path, passes=1)
    assert layout_overflows(log.read_text(errors="replace")) == []


def test_a_long_table_repeats_its_head_on_later_pages_with_a_short_caption():
    frame = pd.DataFrame({"problem": ["bp1", "bp2"], "settled": ["100.0%", "57.1%"]}).set_index("problem")
    latex = reporting.to_latex(frame, "the observer's T1 inverse", "tab:l", longtable=True)
    first, _, later = latex.partition("\\endfirsthead")
    assert "\\caption{the observer's $T_1$ inverse}" in first and "\\caption[]{(continued)}" in later
    assert "inverse" not in later.partition("\\endhead")[0]  # not the whole caption a second time


def test_a_diverged_estimate_is_drawn_at_the_ceiling_and_the_axes_stay_within_a_stated_span(monkeypatch, tmp_path):
    # Newton on the Adam regression's map diverged (1e179): the y axis spanned 1e-21 to 1e179 and every other
    # curve was squashed into one line; a diverged value is drawn at figures.CEILING, marked, and no axis spans
    # more than FLOOR / 10 to CEILING * 10; the legends sit below the axes, over no curve
    from suite import figures

    captured = []
    monkeypatch.setattr(figures, "save", lambda figure, stem: captured.append(figure) or [])
    steps = np.arange(60)
    curves = {"exact T": 0.5 * 0.8**steps, "diverged map": np.where(steps > 20, 1e179, 0.4 * 0.8**steps),
              "nan map": np.where(steps > 30, np.nan, 0.3 * 0.8**steps)}  # fmt: skip
    figures.observer_errors(curves, "t", tmp_path / "o", deviations=curves, reference="exact T")
    levels = np.array([0.0, 0.01, 0.02])
    figures.noise_robustness(
        {"grid": {"a": (levels, np.array([1e-3, 2e-3, 8.6e14]), np.array([1e-4, 1e-3, 1e10]),
                        np.array([1e-2, 1e-2, 1e16]))}}, "t", tmp_path / "n",
    )  # fmt: skip
    assert len(captured) == 2
    for figure in captured:
        for ax in figure.axes:
            low, high = ax.get_ylim()
            assert figures.FLOOR / 10 <= low < high <= figures.CEILING * 10, (low, high)
            legend = ax.get_legend()
            if legend is not None:
                figure.canvas.draw()
                renderer = figure.canvas.get_renderer()
                assert legend.get_window_extent(renderer).y1 <= ax.get_window_extent(renderer).y0 + 1
        assert any("diverged" in ax.get_ylabel() for ax in figure.axes)


def test_a_method_has_one_colour_in_every_figure_and_a_plug_in_a_stable_one():
    from suite.figures import KNOWN_METHODS, colour_of

    assert colour_of("Newton on PINN greedy") == colour_of("PINN greedy (median)") == colour_of("PINN greedy (400)")
    assert colour_of("Newton on KKL regression (Adam)") != colour_of("Newton on KKL regression")
    assert len({colour_of(method) for method in KNOWN_METHODS}) == len(KNOWN_METHODS)
    assert colour_of("my-method (16)") == colour_of("my-method") not in {colour_of(m) for m in KNOWN_METHODS}


def test_numbers_have_one_style_per_magnitude_and_a_diverged_estimate_is_no_number():
    from suite.reporting import DIVERGED_ABOVE, format_number

    assert [format_number(v) for v in (0.005, 7.07e-4, 0.0434, 2.06, 31.2, 100.0)] == [
        "5.00e-03", "7.07e-04", "0.0434", "2.06", "31.2", "100",
    ]  # fmt: skip
    assert format_number(1.03e14) == "diverged" and format_number(DIVERGED_ABOVE) != "diverged"
    assert format_number(float("nan")) == "n/a" and format_number(0.0) == "0"


def test_a_long_caption_is_a_short_heading_over_the_whole_caption():
    from suite.reporting import HEADING_CHARACTERS, markdown_heading, to_markdown

    caption = "Verdict on bp1 (n = 2; benchmark 1: a map): every family at its settings and tuned, " + "words " * 20
    heading, paragraph = markdown_heading(caption)
    assert heading == "Verdict on bp1 (n = 2; benchmark 1: a map)" and paragraph == caption  # no cut in parentheses
    assert markdown_heading("bp1: short") == ("bp1: short", "")
    unbroken = "x" * 5 + " y" * 120
    cut = markdown_heading(unbroken)[0]
    assert len(cut) <= HEADING_CHARACTERS + 4 and cut.endswith("...")
    text = to_markdown(pd.DataFrame({"a": [1]}), caption)
    assert text.startswith(f"### {heading}\n\n{caption}\n\n| index | a |")
