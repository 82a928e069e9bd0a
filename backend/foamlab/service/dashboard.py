"""Where the static dashboard lives: ``frontend/`` beside the source tree, or the package data
``foamlab/_frontend`` of an installed wheel (:mod:`foamlab.io.assets`, the dashboard's own
module, knows both). None when neither has an ``index.html``."""

from __future__ import annotations

from pathlib import Path

from foamlab.io.assets import add_vendor_routes
from foamlab.io.assets import frontend_dir as _dashboard_dir


def frontend_dir() -> Path | None:
    try:
        return _dashboard_dir()
    except FileNotFoundError:
        return None


def add_dashboard_routes(app) -> None:
    """The dashboard's extra routes (plotly.js from the installed plotly package)."""
    try:
        add_vendor_routes(app)
    except FileNotFoundError:  # pragma: no cover - plotly missing: the page still loads
        pass


FALLBACK_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>foamlab</title>
<style>body{font-family:system-ui,sans-serif;max-width:42rem;margin:3rem auto;padding:0 1rem}
code{background:#f3f3f3;padding:0 .2em}</style></head>
<body><h1>foamlab</h1>
<p>The lab is running. The dashboard is not installed here yet; use the API:</p>
<ul>
<li><a href="/docs">/docs</a> &mdash; the HTTP API (OpenAPI), try requests in the browser</li>
<li><a href="/api/health">/api/health</a>, <a href="/api/jobs">/api/jobs</a>,
<a href="/api/presets">/api/presets</a>, <a href="/api/schema/scene">/api/schema/scene</a></li>
</ul>
<p>From Python: <code>from foamlab.client import Client</code> (see docs/service.md).</p>
</body></html>
"""
