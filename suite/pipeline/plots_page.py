"""The HTML template of ``dvc plots show``: a page that works offline.

DVC's default page loads vega, vega-lite and vega-embed from a CDN (a blank page offline) and declares no
charset (a minus sign in an axis label then reads "â^'"). This template carries the three libraries inline,
bundled by vl-convert (``vl_convert.javascript_bundle``), at the vega-lite major version of the specs that
dvc-render writes, and declares UTF-8. It has no ``{scripts}`` placeholder, so DVC's CDN script tags are
dropped. ``.dvc/config`` points ``dvc plots show`` at it (``plots.html_template``)."""

from __future__ import annotations

import re
from pathlib import Path

from suite.core.errors import ConfigError

TEMPLATE_NAME = "plots_template.html"
# the plots' template (.dvc/plots/band.json) declares vega-lite 6; the bundle carries the vega-lite that compiles it
# and the vega that its output is for (a v5 spec in a page of vega 6 made vega-embed warn in the console)
VEGA_LITE_VERSION = "6.4"
PLACEHOLDERS = ("{plot_divs}", "{scripts}", "{refresh_tag}")

PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<link rel="icon" href="data:,">
{refresh_tag}
<title>obsbench: DVC plots</title>
<script type="text/javascript">
__BUNDLE__
</script>
<style>
body { font-family: sans-serif; margin: 1.5em; }
table { border-spacing: 15px; }
</style>
</head>
<body>
<h1>obsbench: DVC plots</h1>
<p>Drawn offline: vega __VEGA__, vega-lite __VEGA_LITE__ and vega-embed __EMBED__ are inline in this page
(suite/pipeline/plots_page.py).</p>
{plot_divs}
</body>
</html>
"""


def offline_page() -> str:
    """The template's text: UTF-8, the JavaScript libraries inline, DVC's ``{plot_divs}`` placeholder."""
    try:
        import vl_convert
    except ImportError as error:
        raise ConfigError(
            "the offline plots page needs vl-convert-python: install the pipeline extra (pip install -e '.[pipeline]')"
        ) from error
    bundle = vl_convert.javascript_bundle(vl_version=VEGA_LITE_VERSION)
    # An inline script ends at the first "</script"; DVC fills the page with str.replace of its placeholders.
    if re.search(r"</script", bundle, re.IGNORECASE) or any(p in bundle for p in PLACEHOLDERS):
        raise ConfigError("vl-convert's bundle cannot be inlined: it holds '</script' or a DVC placeholder")
    page = PAGE
    versions = {
        "__VEGA__": vl_convert.get_vega_version(),
        "__VEGA_LITE__": VEGA_LITE_VERSION,
        "__EMBED__": vl_convert.get_vega_embed_version(),
    }
    for marker, version in versions.items():
        page = page.replace(marker, version)
    return page.replace("__BUNDLE__", bundle)


def stage_plots_page(reports: Path) -> Path:
    """Write reports/plots_template.html (see the module's docstring)."""
    path = reports / TEMPLATE_NAME
    path.write_text(offline_page(), encoding="utf-8")
    return path
