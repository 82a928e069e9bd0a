"""HTTP answers for the store's failures, whichever route meets them:

- :class:`~..store.StoreUnavailable` (the disk is full, or writes fail): 507 Insufficient
  Storage (503 for other write failures) with the reason and ``Retry-After``;
- :class:`~..store.DamagedFile` (a stored row's file is missing or unreadable): 410 Gone with
  the file and the reason;
- an ``OSError`` of no space (ENOSPC, EDQUOT) outside the store's writer: 507;
- :class:`~..jobs.manager.TooManyThreads` (a scene asks for more threads than the lab has):
  422 naming ``resources.threads`` and the limit;
- FastAPI's own validation of a route's parameters (a query or path parameter of the wrong
  value or type, e.g. ``?format=xml``): 422 in the lab's shape, ``{"field", "msg"}``, the
  field being the parameter's name and the message saying where it was given.
"""

from __future__ import annotations

import errno

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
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


_WHERE = {"query": "query parameter", "path": "path parameter", "header": "header",
          "cookie": "cookie", "body": "body"}


def parameter_errors(errors) -> list[dict]:
    """FastAPI's validation errors as the lab's ``{"field", "msg"}`` entries."""
    out = []
    for e in errors:
        loc = [str(p) for p in e.get("loc", ())]
        where = _WHERE.get(loc[0], "") if loc else ""
        rest = loc[1:] if where else loc
        field = ".".join(rest) or (f"({loc[0]})" if loc else "(request)")
        msg = str(e.get("msg", "invalid"))
        out.append({"field": field, "msg": f"{msg} ({where})" if where else msg})
    return out


def _invalid_parameters(request: Request, exc: RequestValidationError) -> JSONResponse:
    return JSONResponse({"detail": parameter_errors(exc.errors())}, status_code=422)


def add_failure_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _invalid_parameters)
    app.add_exception_handler(TooManyThreads, _too_many_threads)
    app.add_exception_handler(StoreUnavailable, _unavailable)
    app.add_exception_handler(DamagedFile, _damaged)
    app.add_exception_handler(OSError, _oserror)
