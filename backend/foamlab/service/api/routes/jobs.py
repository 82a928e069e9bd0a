"""Jobs: submit, list, read, cancel, and their results (series, snapshots, G*, archive)."""

from __future__ import annotations

import io
import json
from typing import Annotated, Literal

from fastapi import APIRouter, HTTPException, Path, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, PlainTextResponse
from starlette.background import BackgroundTask

from foamlab.engine.observables import SERIES_COLUMNS
from foamlab.io.rundir import format_value
from foamlab.scene.presets import PRESETS, get_preset

from ... import archive as archive_mod
from ...jobs.kinds import kind_of
from ...jobs.manager import NotCancellable, NotDeletable, QueueFull
from ...payloads import compact_snapshot
from ...schemas import JobKindName, JobList, JobPublic, JobStatus, SeriesPublic, SnapshotInfo
from ...store.repo import MAX_INT
from ..body import BadBody, parse_budget, parse_json_body, scene_from
from ..deps import JobDep, ManagerDep, SettingsDep, StoreDep, TokenDep, job_with_link

router = APIRouter(prefix="/jobs", tags=["jobs"])

ZIP_TYPES = frozenset({"application/zip", "application/x-zip-compressed",
                       "application/octet-stream"})


@router.post("", status_code=201, response_model=JobPublic, dependencies=[TokenDep],
             openapi_extra={"requestBody": {"required": False, "content": {
                 "application/json": {"schema": {"$ref": "/api/schema/scene"}}},
                 "description": "the scene (docs/model.md); or none with ?preset=NAME"}})
async def create_job(request: Request, manager: ManagerDep, settings: SettingsDep,
                     response: Response,
                     preset: Annotated[str | None, Query(description="run a named preset",
                                                         max_length=100)] = None) -> JobPublic:
    """Queue a scene. 422 names the bad field; 413 too large; 429 when the queue is full."""
    body = await request.body()
    ctype = request.headers.get("content-type")
    async with parse_budget(request.app, settings.max_body_bytes).hold(len(body)):
        try:
            scene = await run_in_threadpool(_scene_of, body, ctype, preset, settings)
        except BadBody as exc:
            raise HTTPException(exc.status, exc.detail) from None
    try:
        row = await run_in_threadpool(manager.submit, scene)
    except QueueFull as exc:
        raise HTTPException(429, str(exc), headers={"Retry-After": "10"}) from None
    response.headers["Location"] = f"/api/jobs/{row['id']}"
    return JobPublic.from_row(row)


def _scene_of(body: bytes, ctype: str | None, preset: str | None, settings):
    """The validated scene of a submission (its parsed JSON is dropped on return)."""
    if preset is not None:
        if preset not in PRESETS:
            raise BadBody(422, [{"field": "preset", "msg": f"unknown preset; known: "
                                                           f"{', '.join(PRESETS)}"}])
        if body.strip():
            raise BadBody(422, [{"field": "(body)",
                                 "msg": "give a scene body or ?preset, not both"}])
        data = get_preset(preset)
    else:
        data = parse_json_body(body, ctype, settings.max_json_depth)
    return scene_from(data, settings.max_n)


@router.get("", response_model=JobList)
def list_jobs(store: StoreDep,
              status: Annotated[JobStatus | None, Query()] = None,
              kind: Annotated[JobKindName | None, Query()] = None,
              limit: Annotated[int, Query(ge=1, le=1000)] = 100,
              offset: Annotated[int, Query(ge=0, le=MAX_INT)] = 0) -> JobList:
    """Jobs (runs and accuracy studies, each with its ``kind``), newest first."""
    rows = store.jobs(status=status, kind=kind, limit=limit, offset=offset)
    return JobList(jobs=[JobPublic.from_row(r, full=False) for r in rows], count=len(rows))


@router.get("/{job_id}", response_model=JobPublic)
def read_job(job: JobDep) -> JobPublic:
    """One job: status, progress 0..1, timestamps, error text, summary when finished."""
    return JobPublic.from_row(job)


@router.post("/{job_id}/cancel", response_model=JobPublic, dependencies=[TokenDep])
def cancel_job(job: JobDep, manager: ManagerDep) -> JobPublic:
    """Cancel: a queued job at once; a running one within 2 s (status then 'cancelled')."""
    try:
        row = manager.cancel(job["id"])
    except NotCancellable as exc:
        raise HTTPException(409, str(exc)) from None
    return JobPublic.from_row(row)


@router.delete("/{job_id}", status_code=204, dependencies=[TokenDep])
def delete_job(job: JobDep, manager: ManagerDep) -> Response:
    """Remove a finished, failed or cancelled job with its events and files; 409 for a
    queued or running job (cancel it first)."""
    try:
        manager.delete(job["id"])
    except NotDeletable as exc:
        raise HTTPException(409, str(exc)) from None
    except KeyError:  # pragma: no cover - deleted by a concurrent request
        raise HTTPException(404, f"no job {job['id']!r}") from None
    return Response(status_code=204)


@router.get("/{job_id}/scene")
def job_scene(job: JobDep) -> dict:
    """The validated scene the job runs (defaults filled in)."""
    return json.loads(job["scene"])


@router.get("/{job_id}/provenance")
def job_provenance(job: JobDep) -> dict:
    """Versions, machine, timings (once the job has finished)."""
    return json.loads(job["provenance"]) if job["provenance"] else {}


@router.get("/{job_id}/series", response_model=SeriesPublic,
            responses={200: {"content": {"text/csv": {}}}})
def job_series(job: JobDep, store: StoreDep,
               format: Annotated[Literal["json", "csv"], Query()] = "json"):
    """R(t), N(t), z(t), ...: the series columns of docs/model.md, one row per output time
    (so far)."""
    rows = [d["row"] for d in store.indexed(job["id"], "series")]
    if format == "csv":
        out = io.StringIO()
        out.write(",".join(SERIES_COLUMNS) + "\r\n")
        for r in rows:
            out.write(",".join("nan" if r[c] is None else format_value(r[c])
                               for c in SERIES_COLUMNS) + "\r\n")
        return PlainTextResponse(out.getvalue(), media_type="text/csv")
    return SeriesPublic(columns=list(SERIES_COLUMNS), rows=len(rows),
                        series={c: [r[c] for r in rows] for c in SERIES_COLUMNS})


@router.get("/{job_id}/snapshots", response_model=list[SnapshotInfo])
def job_snapshots(job: JobDep, store: StoreDep) -> list[SnapshotInfo]:
    """Every stored snapshot (the event stream carries a throttled subset)."""
    base = f"/api/jobs/{job['id']}/snapshots"
    return [SnapshotInfo(index=s["k"], t=s["t"], t_star=s["t_star"], n=s["n"],
                         url=f"{base}/{s['k']}") for s in store.snapshots(job["id"])]


@router.get("/{job_id}/snapshots/{k}", responses={200: {"content": {
    "application/json": {}, "application/octet-stream": {}}}})
def job_snapshot(job: JobDep, store: StoreDep,
                 k: Annotated[int, Path(ge=-MAX_INT, le=MAX_INT,
                                        description="the snapshot's index; negative counts "
                                                    "from the end (-1: the latest)")],
                 format: Annotated[Literal["json", "npz", "f32"], Query()] = "json"):
    """Snapshot ``k`` (``-1``: the latest so far, as in Python): ``json`` (float64 lists),
    ``npz`` (the stored file: positions [n, dim], radii [n], ids [n], box, tilt, t, t_star,
    index) or ``f32`` (the compact form the event stream uses: base64 little-endian
    float32/int32)."""
    asked = k
    if k < 0:
        ks = [s["k"] for s in store.snapshots(job["id"])]
        if -k > len(ks):
            raise HTTPException(404, f"job has no snapshot {asked} (it has {len(ks)})")
        k = ks[k]
    row = store.snapshot(job["id"], k)
    if row is None:
        raise HTTPException(404, f"job has no snapshot {asked}")
    if format == "npz":
        return FileResponse(store.snapshot_file(row), media_type="application/octet-stream",
                            filename=f"snapshot_{k:04d}.npz")
    meta, arrays = store.snapshot_arrays(job["id"], k)
    if format == "f32":
        return Response(compact_snapshot(job["id"], meta, arrays, inline=True),
                        media_type="application/json")
    return {**meta, "positions": arrays["positions"].tolist(),
            "radii": arrays["radii"].tolist(), "ids": arrays["ids"].tolist()}


GSTAR_CSV_COLUMNS = ("index", "t", "t_star", "t_star_target", "omega", "omega_t_star", "g_prime",
                     "g_double_prime", "g0", "g_aff", "tau_r", "n_rattlers", "damping",
                     "converged", "unjammed", "shear_stable", "max_force", "min_eigenvalue",
                     "fire_steps", "newton_steps", "pushes", "reason")


def _csv_text(v: str) -> str:
    """A text cell: quoted when it holds a comma, a quote or a line break (RFC 4180)."""
    if any(ch in v for ch in ',"\r\n'):
        return '"' + v.replace('"', '""') + '"'
    return v


def gstar_csv(spectra: list[dict]) -> str:
    """Spectra as one long table: a row per (spectrum, frequency); the per-spectrum values
    (``index``, ``t``, ``t_star``, ``g0``, ``g_aff``, ``tau_r``, ``n_rattlers``,
    ``damping`` and the trust fields ``converged`` … ``reason``) repeat on each of its rows;
    ``nan`` where a value is absent (no crossing: ``tau_r``; no epsilon: ``omega_t_star``;
    no stability check: ``min_eigenvalue``), as in ``series.csv``; booleans as ``true`` /
    ``false``; ``reason`` quoted."""
    out = io.StringIO()
    out.write(",".join(GSTAR_CSV_COLUMNS) + "\r\n")
    for i, s in enumerate(spectra):
        omega = s.get("omega") or []
        for j in range(len(omega)):
            cells = []
            for c in GSTAR_CSV_COLUMNS:
                v = i if c == "index" and s.get("index") is None else s.get(c)
                if isinstance(v, list):
                    v = v[j] if j < len(v) else None
                cells.append("nan" if v is None else _csv_text(v) if isinstance(v, str)
                             else ("true" if v else "false") if isinstance(v, bool)
                             else format_value(v))
            out.write(",".join(cells) + "\r\n")
    return out.getvalue()


@router.get("/{job_id}/gstar", responses={200: {"content": {"text/csv": {}}}})
def job_gstar(job: JobDep, store: StoreDep,
              format: Annotated[Literal["json", "csv"], Query()] = "json"):
    """G*(omega) spectra as in gstar.json (docs/model.md), in the order they were taken;
    ``?format=csv``: one row per (spectrum, frequency), columns as docs/service.md lists."""
    spectra = store.indexed(job["id"], "gstar")
    if format == "csv":
        return PlainTextResponse(gstar_csv(spectra), media_type="text/csv")
    return spectra


@router.get("/{job_id}/archive", responses={200: {"content": {"application/zip": {}}}})
def job_archive(job: JobDep, store: StoreDep) -> FileResponse:
    """One zip file holding the CLI's run folder (scene.json, series.csv, summary.json,
    gstar.json, snapshots/*.npz, radius_pdf.json) plus provenance.json and job.json."""
    kind = kind_of(job)
    job_with_link(job, "archive", f"an {kind.noun} has no run archive: "
                                  f"GET /api/jobs/{job['id']}/{kind.links[0]}?format=csv")
    path, tmp = archive_mod.build_archive(store, job)
    return FileResponse(path, media_type="application/zip",
                        filename=f"foamlab-job-{job['id']}.zip",
                        background=BackgroundTask(tmp.cleanup))


@router.post("/import", status_code=201, response_model=JobPublic, dependencies=[TokenDep],
             openapi_extra={"requestBody": {"required": True, "content": {
                 "application/zip": {"schema": {"type": "string", "format": "binary"}}}}})
async def import_archive(request: Request, store: StoreDep, settings: SettingsDep,
                         response: Response) -> JobPublic:
    """Reopen a result: an archive from ``/archive`` or a zipped CLI run folder becomes a
    finished job (origin 'imported') that the dashboard and the API read like any other
    (201). The same file imported again, while that job is stored, answers 200 with that
    job instead of making a second copy."""
    body = await request.body()
    ctype = (request.headers.get("content-type") or "").split(";")[0].strip().lower()
    if ctype not in ZIP_TYPES:
        # no type at all: say first whether it is a zip (nothing is stored either way)
        if not ctype and not archive_mod.looks_like_zip(body):
            raise HTTPException(422, [{"field": "(archive)", "msg": "not a zip file"}])
        raise HTTPException(415, "send the archive with Content-Type: application/zip"
                                 + (f", not {ctype[:60]!r}" if ctype else ""))
    async with parse_budget(request.app, settings.max_body_bytes).hold(len(body)):
        try:
            row = await run_in_threadpool(archive_mod.import_archive, store, body,
                                          settings.max_n)
        except archive_mod.ArchiveError as exc:
            raise HTTPException(422, exc.detail()) from None
        except archive_mod.AlreadyImported as exc:
            row = exc.row
            response.status_code = 200
    response.headers["Location"] = f"/api/jobs/{row['id']}"
    return JobPublic.from_row(row)

