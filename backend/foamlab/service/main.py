"""The app factory: ``create_app(settings)`` (lifespan-managed job manager, routers, limits)."""

from __future__ import annotations

import asyncio
import fcntl
import logging
import os
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.middleware.trustedhost import TrustedHostMiddleware

from foamlab import __version__

from .api.routes import accuracy, events, health, jobs, presets
from .core.config import Settings, effective_allowed_hosts
from .dashboard import FALLBACK_PAGE, add_dashboard_routes, frontend_dir
from .jobs.manager import JobManager

log = logging.getLogger("foamlab.service")


class BodyLimit:
    """Pure ASGI middleware: 413 for request bodies above ``limit`` bytes (by Content-Length
    or while reading a chunked body); the body is buffered and replayed to the app."""

    def __init__(self, app, limit: int):
        self.app, self.limit = app, limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            return await self.app(scope, receive, send)
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None:
            try:
                too_big = int(length) > self.limit
            except ValueError:
                return await self._reply(send, 400, "bad Content-Length")
            if too_big:
                return await self._reply(send, 413, self._msg())
        chunks, size = [], 0
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            body = msg.get("body", b"")
            size += len(body)
            if size > self.limit:
                return await self._reply(send, 413, self._msg())
            chunks.append(body)
            if not msg.get("more_body", False):
                break
        data = b"".join(chunks)
        sent = False

        async def replay():
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": data, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    def _msg(self) -> str:
        return f"request body larger than {self.limit} bytes"

    async def _reply(self, send, status: int, detail: str):
        resp = JSONResponse({"detail": detail}, status_code=status,
                            headers={"Connection": "close"})
        await resp({"type": "http"}, None, send)


class DataDirLock:
    """One server per data folder (an flock, released by the OS even after SIGKILL)."""

    def __init__(self, data_dir: Path):
        self.path = Path(data_dir) / "server.lock"
        self.fd: int | None = None

    def acquire(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise RuntimeError(f"another foamlab server uses {self.path.parent}") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        lock = DataDirLock(settings.data_dir)
        lock.acquire()
        manager = JobManager(settings)
        app.state.manager = manager
        manager.start(asyncio.get_running_loop())
        log.info("foamlab lab: data in %s, %d workers", settings.data_dir, settings.workers)
        try:
            yield
        finally:
            await asyncio.to_thread(manager.stop)
            lock.release()

    app = FastAPI(
        title="foamlab", version=__version__, lifespan=lifespan,
        description="A simulation lab for wet foams: queue scenes, follow them live, fetch "
                    "R(t), N(t), z(t), snapshots and G*(omega). See SPEC §6 and "
                    "docs/service.md.",
        openapi_url="/api/openapi.json", docs_url="/docs", redoc_url=None,
    )
    app.state.settings = settings
    for r in (health.router, jobs.router, accuracy.router, events.router, presets.router):
        app.include_router(r, prefix="/api")

    hosts = effective_allowed_hosts(settings)
    if hosts is not None:
        app.add_middleware(TrustedHostMiddleware, allowed_hosts=hosts)
    app.add_middleware(BodyLimit, limit=settings.max_body_bytes)

    front = frontend_dir()
    if front is not None:
        add_dashboard_routes(app)
        app.mount("/", StaticFiles(directory=front, html=True), name="dashboard")
    else:
        @app.get("/", include_in_schema=False)
        def index() -> HTMLResponse:
            return HTMLResponse(FALLBACK_PAGE)

    return app
