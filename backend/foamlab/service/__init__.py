"""The lab service: a FastAPI app that queues scenes, runs them in worker processes, keeps
everything in a data folder (SQLite + files) and streams results (docs/service.md).

Layout (after the FastAPI full-stack template): :func:`main.create_app` builds the app;
``api/routes/<resource>.py`` one router per resource, ``api/deps.py`` typed dependencies,
``api/body.py`` request bodies; ``core/`` settings and the token; ``jobs/`` the job kinds
table, the manager held by the app's lifespan, the recorder of worker frames, the executors
(worker processes behind a small interface; a Dask executor goes there) and what a worker
runs; ``store/`` the persistence (the database with its one writer thread, and the repository
holding every SQL statement and the data folder's layout). The service imports the engine;
the engine never imports the service.
"""

from .core.config import Settings

__all__ = ["Settings", "create_app"]


def create_app(settings: Settings | None = None, **kw):
    from .main import create_app as _create

    return _create(settings, **kw)
