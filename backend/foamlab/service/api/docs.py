"""The API's documentation pages, offline: ``/docs`` (Swagger UI) and ``/redoc`` (ReDoc).

FastAPI's own pages load Swagger UI and ReDoc from a CDN, so they stay blank on a machine
without internet (a cluster node, a laptop on a train). Here the same pages
(:func:`fastapi.openapi.docs.get_swagger_ui_html`, :func:`~fastapi.openapi.docs.get_redoc_html`)
point at the JavaScript, CSS and icon that the ``fastapi-offline`` package ships, mounted
at :data:`STATIC_URL`; no request leaves the lab. Only the package's ``static/`` folder is
used, not its ``FastAPIOffline`` class (docs/service.md says why this package).

Both pages also carry a Content-Security-Policy that allows only the lab's own origin (plus
inline scripts and styles, ``data:`` images and ``blob:`` workers, which the two viewers use):
ReDoc's bundle shows a logo from ``cdn.redoc.ly`` in its menu footer, which the policy stops
before any request is made; Swagger UI's validator badge is switched off.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.openapi.docs import (
    get_redoc_html,
    get_swagger_ui_html,
    get_swagger_ui_oauth2_redirect_html,
)
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

STATIC_URL = "/docs-static"
CSP = ("default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'; "
       "img-src 'self' data:; font-src 'self' data:; worker-src 'self' blob:; "
       "connect-src 'self'; frame-ancestors 'self'")
ASSETS = ("swagger-ui-bundle.js", "swagger-ui.css", "redoc.standalone.js", "favicon.png")

MISSING_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>foamlab API docs</title></head>
<body style="font-family:system-ui,sans-serif;max-width:42rem;margin:3rem auto">
<h1>foamlab API docs</h1>
<p>The documentation pages need the <code>fastapi-offline</code> package (a dependency of
foamlab), which is not installed here: <code>pip install fastapi-offline</code>.</p>
<p>The OpenAPI document itself is at <a href="{openapi}">{openapi}</a>.</p>
</body></html>
"""


def assets_dir() -> Path | None:
    """The ``static/`` folder of the installed ``fastapi-offline`` package, or None when it
    is missing or lacks one of :data:`ASSETS`."""
    spec = importlib.util.find_spec("fastapi_offline")
    if spec is None or not spec.submodule_search_locations:
        return None
    folder = Path(next(iter(spec.submodule_search_locations))) / "static"
    return folder if all((folder / a).is_file() for a in ASSETS) else None


def _own_origin_only(page: HTMLResponse) -> HTMLResponse:
    page.headers["Content-Security-Policy"] = CSP
    return page


def add_docs_routes(app: FastAPI, *, docs_url: str = "/docs", redoc_url: str = "/redoc") -> None:
    """``docs_url`` and ``redoc_url`` (and Swagger's OAuth2 redirect page) served from local
    assets. Create ``app`` with ``docs_url=None, redoc_url=None``."""
    folder = assets_dir()
    openapi_url = app.openapi_url or "/openapi.json"
    oauth2_url = app.swagger_ui_oauth2_redirect_url
    if folder is not None:
        app.mount(STATIC_URL, StaticFiles(directory=folder), name="docs-static")

    def static(request: Request, name: str) -> str:
        return f"{request.scope.get('root_path', '')}{STATIC_URL}/{name}"

    @app.get(docs_url, include_in_schema=False)
    def swagger_ui(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        if folder is None:
            return HTMLResponse(MISSING_PAGE.format(openapi=root + openapi_url), 503)
        return _own_origin_only(get_swagger_ui_html(
            openapi_url=root + openapi_url, title=f"{app.title} - API docs",
            oauth2_redirect_url=(root + oauth2_url) if oauth2_url else None,
            swagger_js_url=static(request, "swagger-ui-bundle.js"),
            swagger_css_url=static(request, "swagger-ui.css"),
            swagger_favicon_url=static(request, "favicon.png"),
            swagger_ui_parameters={"validatorUrl": None, **(app.swagger_ui_parameters or {})}))

    if oauth2_url:
        @app.get(oauth2_url, include_in_schema=False)
        def swagger_ui_redirect() -> HTMLResponse:
            return get_swagger_ui_oauth2_redirect_html()

    @app.get(redoc_url, include_in_schema=False)
    def redoc(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        if folder is None:
            return HTMLResponse(MISSING_PAGE.format(openapi=root + openapi_url), 503)
        return _own_origin_only(get_redoc_html(
            openapi_url=root + openapi_url, title=f"{app.title} - API reference",
            redoc_js_url=static(request, "redoc.standalone.js"),
            redoc_favicon_url=static(request, "favicon.png"), with_google_fonts=False))
