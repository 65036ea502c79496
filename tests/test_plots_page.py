"""`dvc plots show` works offline: the page carries vega inline and declares UTF-8 (suite/pipeline/plots_page.py)."""

from __future__ import annotations

import configparser
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

vl_convert = pytest.importorskip("vl_convert")

from suite.pipeline.plots_page import TEMPLATE_NAME, VEGA_LITE_VERSION, offline_page  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DVC = [sys.executable, "-m", "dvc"]


def test_the_template_is_offline_utf8_and_keeps_only_dvcs_plot_placeholder():
    page = offline_page()
    head = page[: page.index("<script")]
    assert '<meta charset="utf-8">' in head  # before any text, so "−0.5" is not read as "â^'0.5"
    assert "{plot_divs}" in page and "{scripts}" not in page  # DVC's CDN script tags have nowhere to go
    assert not re.search(r"<script[^>]*\bsrc=", page)  # no script loaded from anywhere
    assert "window.vegaEmbed=" in page and page.count("</script>") == 1  # the bundle is one inline script


def test_the_committed_template_is_what_the_stage_makes_and_dvc_is_pointed_at_it():
    assert (ROOT / "reports" / TEMPLATE_NAME).read_text(encoding="utf-8") == offline_page()
    config = configparser.ConfigParser()
    config.read(ROOT / ".dvc" / "config")
    assert (ROOT / ".dvc" / config["plots"]["html_template"]).resolve() == ROOT / "reports" / TEMPLATE_NAME


def test_dvc_plots_show_writes_a_page_with_no_network_reference(tmp_path):
    shown = subprocess.run([*DVC, "plots", "show", "--out", str(tmp_path / "page")], cwd=ROOT, capture_output=True,
                           text=True, timeout=300)  # fmt: skip
    assert shown.returncode == 0, shown.stderr[-2000:]
    html = (tmp_path / "page" / "index.html").read_text(encoding="utf-8")
    assert "cdn.jsdelivr" not in html and not re.search(r"<script[^>]*\bsrc=", html)
    assert html.count("vegaEmbed('#") == len(_dvc_yaml_plots())  # one drawing per plot of dvc.yaml


def test_dvcs_specs_compile_with_the_bundled_vega_lite_and_print_a_real_minus(tmp_path):
    shown = subprocess.run([*DVC, "plots", "show", "--json"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert shown.returncode == 0, shown.stderr[-2000:]
    plots = json.loads(shown.stdout)["data"]
    assert set(plots) == set(_dvc_yaml_plots())
    spec = next(iter(plots.values()))[0]["content"]
    assert spec["$schema"].endswith(f"vega-lite/v{VEGA_LITE_VERSION.split('.')[0]}.json")  # the bundle's major
    svg = vl_convert.vegalite_to_svg(spec, vl_version=VEGA_LITE_VERSION)
    # the x axis runs over negative s: its labels carry U+2212, which the page's charset keeps readable
    assert "\u2212" in svg and "<path" in svg


def test_every_plot_draws_the_median_over_its_5_to_95_percentile_band_on_a_log_scale_a_colour_per_solver():
    # the default template drew medians only, on a linear axis, two series in one colour told apart by dashes,
    # with a smoothing slider; and vega warned "Infinite extent for field 's'" in the browser's console
    shown = subprocess.run([*DVC, "plots", "show", "--json"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert shown.returncode == 0, shown.stderr[-2000:]
    for name, drawings in json.loads(shown.stdout)["data"].items():
        spec = drawings[0]["content"]
        band, median = spec["layer"]
        assert band["mark"]["type"] == "area" and band["encoding"]["y2"]["field"] == "p95", name
        assert median["mark"]["type"] == "line" and median["encoding"]["y"]["field"] == "median", name
        assert band["encoding"]["y"]["scale"]["type"] == median["encoding"]["y"]["scale"]["type"] == "log"
        assert spec["encoding"]["color"]["field"] == "solver" and "params" not in spec  # no smoothing slider
        values = spec["data"]["values"]
        assert len({row["solver"] for row in values}) >= 2
        assert all(float(r["p5"]) > 0 and float(r["p95"]) >= float(r["median"]) >= float(r["p5"]) for r in values)
        vl_convert.vegalite_to_svg(spec, vl_version=VEGA_LITE_VERSION)  # compiles with no error


def _dvc_yaml_plots() -> list[str]:
    import yaml

    return [next(iter(entry)) for entry in yaml.safe_load((ROOT / "dvc.yaml").read_text())["plots"]]


def test_the_dvc_plots_give_each_method_the_colour_of_every_other_figure():
    # PINN greedy was green in the fast panel and red in the paper one: vega-lite coloured by order of appearance
    import matplotlib.colors

    from suite.figures import KNOWN_METHODS, colour_of

    scale = json.loads((ROOT / ".dvc" / "plots" / "band.json").read_text())
    scale = scale["encoding"]["color"]["scale"]
    methods = [m for m in KNOWN_METHODS if "$" not in m]
    assert scale["domain"] == methods
    assert scale["range"] == [matplotlib.colors.to_hex(colour_of(m)) for m in methods]
