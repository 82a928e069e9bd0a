"""The app factory: ``create_app(settings)`` (lifespan-managed job manager, routers, limits)."""

from __future__ import annotations

import asyncio
import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles
from starlette.middleware.trustedhost import TrustedHostMiddleware

from foamlab import __version__

from .api.body import BodyLimit
from .api.crosssite import CrossSiteGuard
from .api.docs import add_docs_routes
from .api.failures import add_failure_handlers
from .api.routes import accuracy, analysis, events, health, jobs, presets, sweeps
from .core.config import Settings, effective_allowed_hosts
from .dashboard import FALLBACK_PAGE, add_dashboard_routes, frontend_dir
from .jobs.executor import Executor
from .jobs.manager import JobManager
from .store import DataDirLock

log = logging.getLogger("foamlab.service")


def create_app(settings: Settings | None = None, *, executor: Executor | None = None,
               data_lock: DataDirLock | None = None) -> FastAPI:
    """The lab. ``executor``: where jobs run (default: the one ``settings.executor`` names;
    tests pass an in-process fake). ``data_lock``: the data folder's lock, already held
    (``foamlab serve`` takes it before it starts the server, so a second lab on the same
    folder stops with one line); by default the app takes it at startup."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        lock = data_lock or DataDirLock(settings.data_dir)
        if lock.fd is None:
            lock.acquire()
        manager = JobManager(settings, executor)
        app.state.manager = manager
        manager.start(asyncio.get_running_loop())
        info = manager.executor.info()
        log.info("foamlab lab: data in %s, executor %s, %s workers", settings.data_dir,
                 info.get("executor", settings.executor), info.get("workers", settings.workers))
        try:
            yield
        finally:
            await asyncio.to_thread(manager.stop)
            lock.release()

    app = FastAPI(
        title="foamlab", version=__version__, lifespan=lifespan,
        description="A simulation lab for wet foams: queue scenes, follow them live, fetch "
                    "R(t), N(t), z(t), snapshots and G*(omega). See docs/model.md and "
                    "docs/service.md.",
        openapi_url="/api/openapi.json", docs_url=None, redoc_url=None,
    )
    app.state.settings = settings
    add_docs_routes(app)  # /docs and /redoc from local assets: they work offline
    add_failure_handlers(app)
    for r in (health.router, jobs.router, accuracy.router, events.router, presets.router,
              sweeps.router, analysis.router):
        app.include_router(r, prefix="/api")

    hosts = effective_allowed_hosts(settings)
    if hosts is not None:
        app.add_middleware(TrustedHostMiddleware, allowed_hosts=hosts)
    app.add_middleware(BodyLimit, limit=settings.max_body_bytes)
    app.add_middleware(CrossSiteGuard)  # outermost: refuses before a byte of body is read

    front = frontend_dir()
    if front is not None:
        add_dashboard_routes(app)
        app.mount("/", StaticFiles(directory=front, html=True), name="dashboard")
    else:
        @app.get("/", include_in_schema=False)
        def index() -> HTMLResponse:
            return HTMLResponse(FALLBACK_PAGE)

    return app
