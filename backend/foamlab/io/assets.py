"""Where the dashboard's static files and plotly.js live, for the service and ``foamlab report``.

The dashboard is plain HTML/JS/CSS (no build step) in ``frontend/`` at the top of the source
tree. A wheel carries the same files as the package data ``foamlab/_frontend`` (in the source
tree ``backend/foamlab/_frontend`` is a symlink to ``frontend/``, which is how setuptools finds
them). plotly.js is not copied: it is the ``plotly.min.js`` that the installed Python
``plotly`` package ships, so the page works with no internet.

The page loads plotly from :data:`PLOTLY_URL`; a server adds that route with
:func:`add_vendor_routes` (before mounting the static folder at ``/``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

PLOTLY_URL = "/vendor/plotly.min.js"


def frontend_dir() -> Path:
    """The folder holding ``index.html``, ``js/``, ``css/``; FileNotFoundError if absent."""
    here = Path(__file__).resolve().parents[1]  # .../foamlab
    candidates = [here.parents[1] / "frontend", here / "_frontend"]
    try:
        candidates.append(Path(str(resources.files("foamlab") / "_frontend")))
    except (ModuleNotFoundError, TypeError):  # pragma: no cover
        pass
    for c in candidates:
        if (c / "index.html").is_file():
            return c
    raise FileNotFoundError("the foamlab dashboard files (frontend/index.html) are not installed")


def plotly_js_path() -> Path:
    """``plotly.min.js`` from the installed ``plotly`` package."""
    try:
        p = Path(str(resources.files("plotly") / "package_data" / "plotly.min.js"))
    except ModuleNotFoundError:  # pragma: no cover - plotly is a dependency
        raise FileNotFoundError("the Python package 'plotly' is not installed") from None
    if not p.is_file():  # pragma: no cover
        raise FileNotFoundError(f"plotly.min.js not found at {p}")
    return p


def plotly_js_text() -> str:
    return plotly_js_path().read_text(encoding="utf-8")


def add_vendor_routes(app) -> None:
    """Serve plotly.js at :data:`PLOTLY_URL` on a FastAPI/Starlette app. The route goes first
    in the routing table, so this works also after the static folder is mounted at ``/``."""
    from starlette.responses import FileResponse
    from starlette.routing import Route

    path = plotly_js_path()

    async def plotly_js(request):
        return FileResponse(path, media_type="text/javascript",
                            headers={"Cache-Control": "public, max-age=86400"})

    app.router.routes.insert(0, Route(PLOTLY_URL, plotly_js, methods=["GET", "HEAD"],
                                      include_in_schema=False))
