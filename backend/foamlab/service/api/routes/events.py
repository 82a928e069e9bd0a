"""Live results: Server-Sent Events from the job's stored event log.

Every event is read from the database (never only from memory), so a client that reconnects
with ``Last-Event-ID`` — also after a server restart — gets exactly the events after that id,
in order, once. The stream ends after the job's ``done`` event.

A snapshot whose file is missing or damaged does not cut the stream: its event carries the
stored metadata without arrays and ``"damaged": "<reason>"``, and the stream goes on.
"""

from __future__ import annotations

import asyncio
import json
from typing import Annotated

import anyio
from fastapi import APIRouter, Header, HTTPException, Query, Request
from sse_starlette.sse import EventSourceResponse, ServerSentEvent

from foamlab.io.rundir import dumps

from ...payloads import compact_snapshot
from ...store import TERMINAL, DamagedFile
from ...store.repo import MAX_INT
from ..deps import JobDep, ManagerDep, SettingsDep

router = APIRouter(prefix="/jobs", tags=["events"])

BATCH = 500
IDLE_RECHECK_S = 10.0


def _parse_id(value: str | None) -> int:
    if value is None or value.strip() == "":
        return 0
    try:
        v = int(value.strip())
    except ValueError:
        raise HTTPException(400, "Last-Event-ID must be an event id (an integer)") from None
    if v < 0:
        raise HTTPException(400, "Last-Event-ID must not be negative")
    if v > MAX_INT:
        raise HTTPException(400, f"Last-Event-ID must be at most {MAX_INT} (2^63 - 1)")
    return v


@router.get("/{job_id}/events", response_class=EventSourceResponse,
            responses={200: {"content": {"text/event-stream": {}}}})
async def job_events(job: JobDep, manager: ManagerDep, settings: SettingsDep,
                     request: Request,
                     last_event_id: Annotated[str | None, Header(max_length=32)] = None,
                     after: Annotated[int | None, Query(ge=0, le=MAX_INT, description=(
                         "resume after this event id (for clients that cannot set the "
                         "Last-Event-ID header)"))] = None):
    """Events ``status``, ``progress``, ``series``, ``snapshot``, ``gstar`` (``accuracy`` for
    a study), ``done``; the ``data`` of each is JSON; ids increase; the stream ends after
    ``done``."""
    jid = job["id"]
    start = _parse_id(last_event_id) if last_event_id is not None else (after or 0)
    store = manager.store
    inline_max = settings.snapshot_inline_max

    def snapshot_text(data: str) -> str:
        meta = json.loads(data)
        inline = meta.get("n", 0) <= inline_max
        arrays = None
        if inline:
            try:
                got = store.snapshot_arrays(jid, meta["index"])
            except DamagedFile as exc:
                return dumps({**json.loads(compact_snapshot(jid, meta, None, inline=False)),
                              "damaged": exc.reason})
            arrays = got[1] if got else None
        return compact_snapshot(jid, meta, arrays, inline=inline)

    async def gen():
        last = start
        while True:
            wake = manager.waiter(jid)  # taken before reading: no wake-up is missed
            rows = await anyio.to_thread.run_sync(store.events, jid, last, BATCH)
            for r in rows:
                data = r["data"]
                if r["kind"] == "snapshot":
                    data = await anyio.to_thread.run_sync(snapshot_text, data)
                yield ServerSentEvent(data=data, event=r["kind"], id=str(r["id"]))
                last = r["id"]
                if r["kind"] == "done":
                    return
            if rows:
                continue
            cur = await anyio.to_thread.run_sync(store.job, jid)
            if cur is None or cur["status"] in TERMINAL:
                more = await anyio.to_thread.run_sync(store.events, jid, last, 1)
                if not more:
                    return
                continue
            try:
                await asyncio.wait_for(wake.wait(), IDLE_RECHECK_S)
            except TimeoutError:
                pass

    return EventSourceResponse(gen(), ping=15,
                               headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
