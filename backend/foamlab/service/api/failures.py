"""HTTP answers for the store's failures, whichever route meets them:

- :class:`~..store.StoreUnavailable` (the disk is full, or writes fail): 507 Insufficient
  Storage (503 for other write failures) with the reason and ``Retry-After``;
- :class:`~..store.DamagedFile` (a stored row's file is missing or unreadable): 410 Gone with
  the file and the reason;
- an ``OSError`` of no space (ENOSPC, EDQUOT) outside the store's writer: 507;
- :class:`~..jobs.manager.TooManyThreads` (a scene asks for more threads than the lab has):
  422 naming ``resources.threads`` and the limit.
"""

from __future__ import annotations

import errno

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from ..jobs.manager import TooManyThreads
from ..store import DamagedFile, StoreUnavailable


def _unavailable(request: Request, exc: StoreUnavailable) -> JSONResponse:
    code = 507 if exc.state == "disk_full" else 503
    return JSONResponse({"detail": str(exc)}, status_code=code, headers={"Retry-After": "10"})


def _damaged(request: Request, exc: DamagedFile) -> JSONResponse:
    return JSONResponse({"detail": f"{exc.reason} ({exc.rel})"}, status_code=410)


def _oserror(request: Request, exc: OSError) -> JSONResponse:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return _unavailable(request, StoreUnavailable(
            f"the disk of the data folder is full: {exc.strerror}"))
    raise exc


def _too_many_threads(request: Request, exc: TooManyThreads) -> JSONResponse:
    return JSONResponse({"detail": exc.errors()}, status_code=422)


def add_failure_handlers(app: FastAPI) -> None:
    app.add_exception_handler(TooManyThreads, _too_many_threads)
    app.add_exception_handler(StoreUnavailable, _unavailable)
    app.add_exception_handler(DamagedFile, _damaged)
    app.add_exception_handler(OSError, _oserror)
