"""The self-contained HTML page of ``foamlab report`` and of ``foamlab accuracy``: plotly.js
and the dashboard's plot code (``frontend/js/plots.js``) inlined, the data embedded as JSON,
so a page opens offline, can be mailed, and draws exactly what the dashboard draws.

A page's script sees ``D`` (the embedded data), ``P`` (``window.FoamPlots``) and ``$``
(``document.getElementById``); when it has run, ``document.body.dataset.ready`` is ``"1"``.
"""

from __future__ import annotations

import html

from .assets import frontend_dir, plotly_js_text
from .rundir import dumps

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 0; color: #1b1f24;
  background: #f6f7f9; font-size: 14px; }
header { background: #fff; border-bottom: 1px solid #d5d9de; padding: .6rem 1rem; }
h1 { font-size: 1.2rem; margin: 0; }
main { padding: .8rem 1rem 2rem; }
table { border-collapse: collapse; background: #fff; border: 1px solid #d5d9de; }
th, td { text-align: left; padding: .25rem .6rem; border-bottom: 1px solid #eceff3; }
th { color: #5b6470; font-weight: 600; }
.controls { display: flex; gap: .6rem; align-items: center; flex-wrap: wrap; margin: .8rem 0; }
.controls label { color: #5b6470; font-size: .85rem; }
.plots { display: grid; grid-template-columns: repeat(auto-fill, minmax(340px, 1fr));
  gap: .6rem; }
figure { margin: 0; background: #fff; border: 1px solid #d5d9de; border-radius: 8px;
  padding: .3rem; }
figure.big { grid-row: span 2; }
figcaption { font-size: .8rem; color: #5b6470; padding: 0 .3rem .2rem; }
.plotdiv { width: 100%; height: 270px; } .square { height: 560px; }
.help { color: #5b6470; font-size: .82rem; }
.mono { font-family: ui-monospace, monospace; }
"""

SHELL = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<style>{css}</style>
<script>{plotly}</script>
<script>{plots}</script>
</head><body>
<header><h1>{title}</h1><span class="help">{note}</span>
</header>
<main>
{body}
</main>
<script id="foamlab-data" type="application/json">{data}</script>
<script>
(function () {{
  "use strict";
  const D = JSON.parse(document.getElementById("foamlab-data").textContent);
  const P = window.FoamPlots;
  const $ = (id) => document.getElementById(id);
{script}
  document.body.dataset.ready = "1";
}})();
</script>
</body></html>
"""


def script_safe(text: str) -> str:
    """Text that cannot end the <script> element it sits in."""
    return text.replace("</", "<\\/").replace("<!--", "<\\!--")


def render_page(*, title: str, note: str, body: str, data, script: str) -> str:
    """One self-contained page. ``title`` is plain text (escaped here); ``note`` and
    ``body`` are HTML; ``data`` any JSON-able value (NaN becomes null); ``script`` the page's
    JavaScript (see the module docstring)."""
    plots_js = (frontend_dir() / "js" / "plots.js").read_text(encoding="utf-8")
    return SHELL.format(title=html.escape(title), css=CSS, note=note, body=body,
                        plotly=script_safe(plotly_js_text()), plots=script_safe(plots_js),
                        data=script_safe(dumps(data)), script=script)
