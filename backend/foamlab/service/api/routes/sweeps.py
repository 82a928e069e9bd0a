"""Sweeps: a base scene plus a grid of values (:mod:`foamlab.studies.sweep.grid`) queued as one
ordinary run job per point, grouped under a sweep record: submit, list, read (aggregate
status, progress, its points), cancel, delete, the stream of its progress and its table."""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

import anyio
from fastapi import APIRouter, Depends, Header, HTTPException, Path, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import PlainTextResponse
from pydantic import BaseModel, ConfigDict, Field
from sse_starlette.sse import EventSourceResponse, ServerSentEvent

from foamlab.io.rundir import dumps
from foamlab.scene import SceneError
from foamlab.studies.sweep import (
    GridError,
    csv_text,
    expand_scenes,
    max_points_limit,
    point_row,
    sweep_columns,
)

from ...jobs.manager import NotCancellable, NotDeletable, QueueFull, sweep_key
from ...schemas import SweepList, SweepPublic, SweepTable, sweep_status
from ...store.repo import MAX_INT, is_job_id
from ...validation import MAX_ERRORS, ScreenError, capped, screen
from ..body import BadBody, parse_budget, parse_json_body
from ..deps import ManagerDep, SettingsDep, StoreDep, TokenDep
from .events import IDLE_RECHECK_S, _parse_id

router = APIRouter(prefix="/sweeps", tags=["sweeps"])

BATCH = 500
EXAMPLE = {"base": {"name": "phi scan", "n": 200, "stages": [
    {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.45, "rate": 1.0}},
    {"effects": ["elastic", "gas_film"], "until": {"t_star": 10}}],
    "physics": {"epsilon": 0.05}},
    "grid": {"phi": [0.86, 0.9], "seed": [1, 2], "physics.epsilon": [0.02, 0.05]}}


class SweepRequest(BaseModel):
    """The body of ``POST /api/sweeps`` (unknown keys are rejected)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [EXAMPLE]})

    base: dict[str, Any] = Field(description="the base scene (docs/model.md)")
    grid: dict[str, Any] = Field(description=(
        "field -> list of values (dotted paths: physics.epsilon, stages[2].until.t_star); "
        "'zip': {field: [...], ...} for lists that go together; the points are the product "
        "in the grid's order, the last axis fastest (docs/service.md, Sweeps)"))


def _validator(max_n: int):
    def validate(doc):
        try:
            screen(doc, max_n)
        except ScreenError as exc:
            raise SceneError([(e["field"], e["msg"]) for e in exc.errors]) from None
        from foamlab.scene import load_scene

        return load_scene(doc, max_n=max_n)

    return validate


def parse_sweep(data, max_n: int):
    """Validate a sweep body: ``(base scene JSON, grid, points)`` or :class:`BadBody` (422,
    every bad field named: ``base.<field>``, ``grid.<field>[k]``, ``grid`` for the size)."""
    if not isinstance(data, dict):
        raise BadBody(422, [{"field": "(body)", "msg": "send an object: {\"base\": {...}, "
                                                      "\"grid\": {...}}"}])
    errs = [{"field": k, "msg": "unknown key (a sweep body has base and grid)"}
            for k in data if k not in ("base", "grid")]
    for k in ("base", "grid"):
        if k not in data:
            errs.append({"field": k, "msg": "Field required"})
        elif not isinstance(data[k], dict):
            errs.append({"field": k, "msg": "Input should be a valid dictionary"})
    if errs:
        raise BadBody(422, capped(errs))
    try:
        points = expand_scenes(data["base"], data["grid"], max_points=max_points_limit(),
                               validate=_validator(max_n))
    except GridError as exc:
        raise BadBody(422, capped([{"field": f, "msg": m} for f, m in exc.errors],
                                  exc.total, MAX_ERRORS)) from None
    base = _validator(max_n)(data["base"]).model_dump(mode="json")
    return base, data["grid"], points


def get_sweep(store: StoreDep,
              sweep_id: Annotated[str, Path(description="sweep id (32 hex digits)")]) -> dict:
    """The stored sweep; 404 for an unknown or malformed id."""
    if not is_job_id(sweep_id):
        raise HTTPException(404, f"no sweep {sweep_id[:40]!r}")
    row = store.sweep(sweep_id)
    if row is None:
        raise HTTPException(404, f"no sweep {sweep_id!r}")
    return row


SweepDep = Annotated[dict, Depends(get_sweep)]


def _public(store, sweep_id: str) -> SweepPublic:
    row = store.sweep(sweep_id)
    if row is None:  # pragma: no cover - deleted by a concurrent request
        raise HTTPException(404, f"no sweep {sweep_id!r}")
    return SweepPublic.from_rows(row, store.sweep_points(sweep_id))


@router.post("", status_code=201, response_model=SweepPublic, dependencies=[TokenDep],
             openapi_extra={"requestBody": {"required": True, "content": {
                 "application/json": {"schema": SweepRequest.model_json_schema(),
                                      "example": EXAMPLE}}}})
async def create_sweep(request: Request, manager: ManagerDep, settings: SettingsDep,
                       response: Response) -> SweepPublic:
    """Queue a sweep: one job (kind 'run') per point of the grid on the base scene. Every
    point's scene is validated before anything is queued: 422 names the bad entry
    (``grid.physics.epsilon[2]``, ``base.n``) or the size limit (``grid``); 429 when too many
    sweep points wait already. The answer lists the jobs (``jobs``) with their grid values."""
    body = await request.body()
    ctype = request.headers.get("content-type")

    def parse():
        return parse_sweep(parse_json_body(body, ctype, settings.max_json_depth),
                           settings.max_n)

    async with parse_budget(request.app, settings.max_body_bytes).hold(len(body)):
        try:
            base, grid, points = await run_in_threadpool(parse)
        except BadBody as exc:
            raise HTTPException(exc.status, exc.detail) from None
    try:
        sid = await run_in_threadpool(manager.submit_sweep, base, grid, points)
    except QueueFull as exc:
        raise HTTPException(429, str(exc), headers={"Retry-After": "10"}) from None
    response.headers["Location"] = f"/api/sweeps/{sid}"
    return await run_in_threadpool(_public, manager.store, sid)


@router.get("", response_model=SweepList)
def list_sweeps(store: StoreDep,
                limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                offset: Annotated[int, Query(ge=0, le=MAX_INT)] = 0) -> SweepList:
    """Sweeps, newest first: aggregate status, progress and counts (no points)."""
    rows = store.sweeps(limit=limit, offset=offset)
    return SweepList(sweeps=[SweepPublic.from_rows(r) for r in rows], count=len(rows))


@router.get("/{sweep_id}", response_model=SweepPublic)
def read_sweep(sweep: SweepDep, store: StoreDep) -> SweepPublic:
    """One sweep: aggregate status and progress, the base scene, the grid and its jobs (index,
    label, grid values, status, progress, summary numbers once finished)."""
    return SweepPublic.from_rows(sweep, store.sweep_points(sweep["id"]))


@router.post("/{sweep_id}/cancel", response_model=SweepPublic, dependencies=[TokenDep])
def cancel_sweep(sweep: SweepDep, manager: ManagerDep) -> SweepPublic:
    """Cancel the sweep's queued jobs (at once) and running jobs (within about 2 s); 409 when
    all its jobs have ended."""
    try:
        manager.cancel_sweep(sweep["id"])
    except NotCancellable as exc:
        raise HTTPException(409, str(exc)) from None
    return _public(manager.store, sweep["id"])


@router.delete("/{sweep_id}", status_code=204, dependencies=[TokenDep])
def delete_sweep(sweep: SweepDep, manager: ManagerDep) -> Response:
    """Remove a sweep whose jobs have all ended, with all its jobs, their events and files;
    409 while one is queued or running (cancel the sweep first)."""
    try:
        manager.delete_sweep(sweep["id"])
    except NotDeletable as exc:
        raise HTTPException(409, str(exc)) from None
    except KeyError:  # pragma: no cover - deleted by a concurrent request
        raise HTTPException(404, f"no sweep {sweep['id']!r}") from None
    return Response(status_code=204)


def sweep_rows(store, sweep: dict) -> tuple[list[str], list[dict]]:
    """The table's columns and rows (grid values, status, job id, summary numbers)."""
    fields = json.loads(sweep["fields"])
    rows = []
    for p in store.sweep_points(sweep["id"]):
        series = [d["row"] for d in store.indexed(p["job_id"], "series")]
        summary = json.loads(p["summary"]) if p["summary"] else None
        rows.append(point_row(p["idx"], p["label"], json.loads(p["vals"]), p["status"],
                              p["job_id"], summary, series))
    return sweep_columns(fields), rows


@router.get("/{sweep_id}/table", response_model=SweepTable,
            responses={200: {"content": {"text/csv": {}}}})
def sweep_table(sweep: SweepDep, store: StoreDep,
                format: Annotated[Literal["json", "csv"], Query()] = "json"):
    """The sweep's table: one row per point with its grid values, status, job id (``run``)
    and summary numbers (the columns of sweep.csv, docs/model.md); ``?format=csv``."""
    columns, rows = sweep_rows(store, sweep)
    if format == "csv":
        return PlainTextResponse(csv_text(columns, rows), media_type="text/csv")
    counts = {s: int(sweep[f"n_{s}"] or 0) for s in
              ("queued", "running", "completed", "failed", "cancelled")}
    return SweepTable(id=sweep["id"], status=sweep_status(counts),
                      base=json.loads(sweep["base"]), grid=json.loads(sweep["grid"]),
                      columns=columns, count=len(rows), points=rows)


@router.get("/{sweep_id}/events", response_class=EventSourceResponse, tags=["events"],
            responses={200: {"content": {"text/event-stream": {}}}})
async def sweep_events(sweep: SweepDep, manager: ManagerDep, request: Request,
                       last_event_id: Annotated[str | None, Header(max_length=32)] = None,
                       after: Annotated[int | None, Query(ge=0, le=MAX_INT, description=(
                           "resume after this event id (for clients that cannot set the "
                           "Last-Event-ID header)"))] = None):
    """The progress of the sweep's jobs: ``point_status``, ``point_progress`` and
    ``point_done`` (the job's own event, its data with ``job_id`` and ``index`` added), in
    id order; after the last job has ended, ``done`` (the sweep: status, progress, counts)
    and the stream ends. Resumable with ``Last-Event-ID`` as the jobs' streams are."""
    sid = sweep["id"]
    start = _parse_id(last_event_id) if last_event_id is not None else (after or 0)
    store = manager.store

    async def gen():
        import asyncio

        last = start
        while True:
            wake = manager.waiter(sweep_key(sid))  # taken before reading
            rows = await anyio.to_thread.run_sync(store.sweep_events, sid, last, BATCH)
            for r in rows:
                data = json.loads(r["data"])
                data.update(job_id=r["job_id"], index=r["idx"])
                yield ServerSentEvent(data=dumps(data), event=f"point_{r['kind']}",
                                      id=str(r["id"]))
                last = r["id"]
            if rows:
                continue
            row = await anyio.to_thread.run_sync(store.sweep, sid)
            if row is None:
                return
            pub = SweepPublic.from_rows(row)
            if pub.status in ("completed", "failed", "cancelled"):
                more = await anyio.to_thread.run_sync(store.sweep_events, sid, last, 1)
                if more:
                    continue
                yield ServerSentEvent(data=pub.model_dump_json(
                    include={"id", "status", "progress", "points", "counts", "finished_at"}),
                    event="done", id=str(last))
                return
            try:
                await asyncio.wait_for(wake.wait(), IDLE_RECHECK_S)
            except TimeoutError:
                pass

    return EventSourceResponse(gen(), ping=15,
                               headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
