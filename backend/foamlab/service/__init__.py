"""The lab service: a FastAPI app that queues scenes, runs them in worker processes, keeps
everything in a data folder (SQLite + files) and streams results (SPEC §6, docs/service.md).

Layout (after the FastAPI full-stack template): :func:`main.create_app` builds the app;
``api/routes/<resource>.py`` one router per resource; ``api/deps.py`` typed dependencies;
``core/config.py`` the settings; :mod:`.manager` the job manager held by the app's lifespan,
:mod:`.store` the persistence (one writer thread), :mod:`.executor` the worker processes behind
a small interface (a Dask executor can be added there), :mod:`.worker` the code a worker runs.
The service imports the engine; the engine never imports the service.
"""

from .core.config import Settings

__all__ = ["Settings", "create_app"]


def create_app(settings: Settings | None = None):
    from .main import create_app as _create

    return _create(settings)
