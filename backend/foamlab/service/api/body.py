"""Request bodies: the size limit (an ASGI middleware, before any route reads a byte), strict
JSON (no NaN/Infinity, bounded nesting) and the scene in a body, each failure a 4xx with the
reason (:class:`BadBody`; 422 details name the field as ``{"field", "msg"}``)."""

from __future__ import annotations

import asyncio
import json
from contextlib import asynccontextmanager

from fastapi.responses import JSONResponse

from foamlab.scene import SceneError

from ..validation import ScreenError, checked_scene, scene_errors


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


class ParseBudget:
    """Bytes of request bodies being parsed and validated at once (JSON text becomes Python
    objects several times its size): a body waits while others would push the total above
    ``limit``, so many large bodies at once cost no more than one at the limit. Bodies under
    ``small`` bytes do not wait."""

    def __init__(self, limit: int, small: int = 256 * 1024):
        self.limit, self.small, self.used = max(1, limit), small, 0
        self._cond: asyncio.Condition | None = None

    @asynccontextmanager
    async def hold(self, size: int):
        if size < self.small:
            yield
            return
        if self._cond is None:
            self._cond = asyncio.Condition()
        n = min(size, self.limit)
        async with self._cond:
            await self._cond.wait_for(lambda: self.used + n <= self.limit)
            self.used += n
        try:
            yield
        finally:
            async with self._cond:
                self.used -= n
                self._cond.notify_all()


PARSE_BUDGET = 16 * 2**20


def parse_budget(app, max_body: int) -> ParseBudget:
    """The app's :class:`ParseBudget` (made on first use): :data:`PARSE_BUDGET` bytes of
    bodies at once (one body at the size limit alone when that is larger)."""
    budget = getattr(app.state, "parse_budget", None)
    if budget is None:
        budget = app.state.parse_budget = ParseBudget(min(max_body, PARSE_BUDGET))
    return budget


class BadBody(Exception):
    def __init__(self, status: int, detail):
        self.status, self.detail = status, detail


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed in a scene (JSON has no NaN or infinity)")


def _depth_ok(obj, limit: int) -> bool:
    stack = [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if d > limit:
            return False
        if isinstance(o, dict):
            stack.extend((v, d + 1) for v in o.values())
        elif isinstance(o, list):
            # long flat arrays (positions) are common: only nested containers go on the stack
            stack.extend((v, d + 1) for v in o if isinstance(v, dict | list))
    return True


def parse_json_body(body: bytes, content_type: str | None, max_depth: int):
    """Strict JSON: no NaN/Infinity, bounded nesting; raises :class:`BadBody` (4xx)."""
    ctype = (content_type or "").split(";")[0].strip().lower()
    if body and not ctype:
        # a body without a type is what a cross-site page's no-cors fetch of a Blob sends
        raise BadBody(415, "send the body with Content-Type: application/json")
    if ctype and ctype != "application/json" and not ctype.endswith("+json"):
        raise BadBody(415, f"send the scene as application/json, not {ctype[:60]!r}")
    if not body.strip():
        raise BadBody(422, [{"field": "(body)", "msg": "the body is empty; send a scene"}])
    try:
        data = json.loads(body, parse_constant=_reject_constant)
    except RecursionError:
        raise BadBody(422, [{"field": "(body)", "msg": "JSON nested too deeply"}]) from None
    except UnicodeDecodeError:
        raise BadBody(400, "the body is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise BadBody(400, f"malformed JSON: {exc.msg} at line {exc.lineno} column "
                           f"{exc.colno}") from None
    except ValueError as exc:  # NaN/Infinity, huge integers
        raise BadBody(422, [{"field": "(body)", "msg": str(exc)[:200]}]) from None
    if not _depth_ok(data, max_depth):
        raise BadBody(422, [{"field": "(body)",
                             "msg": f"JSON nested deeper than {max_depth} levels"}])
    return data


def scene_from(data, max_n: int):
    """The validated scene, or :class:`BadBody` 422 with the first errors and a count of the
    rest (:mod:`..validation`: long lists are screened before the full validator)."""
    try:
        return checked_scene(data, max_n)
    except (SceneError, ScreenError) as exc:
        raise BadBody(422, scene_errors(exc)) from None
    except (TypeError, ValueError, OverflowError) as exc:  # pragma: no cover - defensive
        raise BadBody(422, [{"field": "(scene)", "msg": str(exc)[:200]}]) from None
