"""Accuracy studies as jobs: ``POST /api/accuracy`` queues a work–precision study of a scene
(:func:`foamlab.studies.accuracy.accuracy_study`, run in a worker process like any job);
``GET /api/jobs/{id}/accuracy`` returns its rows (the columns of ``accuracy.csv``)."""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import PlainTextResponse
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from foamlab.scene import SceneError, format_loc
from foamlab.studies import accuracy as study

from ...jobs.manager import QueueFull
from ...schemas import AccuracyPublic, JobPublic
from ...validation import MAX_ERRORS, ScreenError, capped, checked_scene, error_list
from ..body import BadBody, parse_budget, parse_json_body
from ..deps import JobDep, ManagerDep, SettingsDep, StoreDep, TokenDep, job_with_link

router = APIRouter(tags=["accuracy"])

MAX_TOLS = 12
MAX_DTS = 12
MAX_EPSILONS = 8


class AccuracyRequest(BaseModel):
    """The body of ``POST /api/accuracy`` (unknown keys are rejected)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    scene: dict[str, Any] = Field(description="the scene to study (SPEC §5); it needs a "
                                              "gas-exchanging stage and output.series_dt_star")
    tols: list[float] = Field(list(study.DEFAULT_TOLS), min_length=1, max_length=MAX_TOLS,
                              description="pc2 tolerances (units of <R_in>), each in (0, 1)")
    dts: list[float] = Field(list(study.DEFAULT_DTS), max_length=MAX_DTS,
                             description="euler step sizes (mechanical time mu0/sigma0), "
                                         "each in (0, 1000]; may be empty")
    ref_tol: float = Field(study.DEFAULT_REF_TOL, description="reference pc2 tolerance, tighter "
                                                        "than every value of tols")
    epsilons: list[float] | None = Field(None, max_length=MAX_EPSILONS,
                                         description="coarsening rates compared with the "
                                                     "smallest (quasistatic error); optional")
    prepare: Literal["shared", "each"] = "shared"


def _check(req: AccuracyRequest) -> list[dict]:
    errs = []

    def bad(field: str, msg: str) -> None:
        errs.append({"field": field, "msg": msg})

    ranges = (("tols", req.tols, 1.0, "(0, 1)"), ("dts", req.dts, 1000.0, "(0, 1000]"),
              ("epsilons", req.epsilons or [], 1.0, "(0, 1]"))
    for name, vals, hi, text in ranges:
        for k, v in enumerate(vals):
            if not (math.isfinite(v) and 0.0 < v <= hi) or (name == "tols" and v >= hi):
                bad(f"{name}[{k}]", f"must be a number in {text}")
        if len(set(vals)) != len(vals):
            bad(name, "values must be distinct")
    if not (math.isfinite(req.ref_tol) and 0.0 < req.ref_tol < 1.0):
        bad("ref_tol", "must be a number in (0, 1)")
    elif req.tols and req.ref_tol >= min(req.tols):
        bad("ref_tol", "must be tighter (smaller) than every value of tols")
    if req.epsilons is not None and len(req.epsilons) == 1:
        bad("epsilons", "give at least two values (each is compared with the smallest), "
                        "or leave it out")
    return errs


def parse_study(data, max_n: int):
    """Validate a study body; returns (Scene, params) or raises :class:`BadBody` (422 with
    every bad field, scene fields as ``scene.<path>``)."""
    if not isinstance(data, dict):
        raise BadBody(422, [{"field": "(body)", "msg": "send an object: {\"scene\": {...}, "
                                                      "\"tols\": [...], \"dts\": [...], ...}"}])
    try:
        req = AccuracyRequest.model_validate(data)
    except ValidationError as exc:
        raise BadBody(422, capped([{"field": format_loc(e["loc"]) if e["loc"] else "(body)",
                                    "msg": e["msg"]}
                                   for e in exc.errors(include_url=False)[:MAX_ERRORS]],
                                  exc.error_count())) from None
    errs = _check(req)
    total = len(errs)
    try:
        scene = checked_scene(req.scene, max_n)
    except (SceneError, ScreenError) as exc:
        first, more = error_list(exc, prefix="scene.")
        errs += first
        total += more
        scene = None
    if scene is not None:
        found = [{"field": f"scene.{f}", "msg": m} for f, m in study.study_scene_errors(scene)]
        errs += found
        total += len(found)
    if errs:
        raise BadBody(422, capped(errs, total))
    params = {"tols": req.tols, "dts": req.dts, "ref_tol": req.ref_tol,
              "epsilons": req.epsilons, "prepare": req.prepare}
    return scene, params


@router.post("/accuracy", status_code=201, response_model=JobPublic, dependencies=[TokenDep],
             openapi_extra={"requestBody": {"required": True, "content": {
                 "application/json": {"schema": AccuracyRequest.model_json_schema()}}}})
async def create_study(request: Request, manager: ManagerDep, settings: SettingsDep,
                       response: Response) -> JobPublic:
    """Queue an accuracy study of a scene (a job of kind 'accuracy'): the reference (pc2 at
    ``ref_tol``), pc2 at each of ``tols``, euler at each of ``dts`` (and each epsilon). 422
    names the bad field (``tols[1]``, ``scene.n``, ...); 429 when the queue is full. Follow
    it at ``/api/jobs/{id}/events`` (an ``accuracy`` event per finished run)."""
    body = await request.body()
    ctype = request.headers.get("content-type")

    def parse():  # in a thread, the parsed JSON dropped on return
        return parse_study(parse_json_body(body, ctype, settings.max_json_depth),
                           settings.max_n)

    async with parse_budget(request.app, settings.max_body_bytes).hold(len(body)):
        try:
            scene, params = await run_in_threadpool(parse)
        except BadBody as exc:
            raise HTTPException(exc.status, exc.detail) from None
    try:
        row = await run_in_threadpool(manager.submit, scene, kind="accuracy", params=params)
    except QueueFull as exc:
        raise HTTPException(429, str(exc), headers={"Retry-After": "10"}) from None
    response.headers["Location"] = f"/api/jobs/{row['id']}"
    return JobPublic.from_row(row)


def rows_csv(rows: list[dict]) -> str:
    """The CSV that ``foamlab accuracy`` writes (same columns; missing values empty, NaN
    errors as ``nan``)."""
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=list(study.COLUMNS), lineterminator="\r\n")
    w.writeheader()
    nan_cols = set(study.ERROR_COLUMNS + study.EXTRA_ERROR_COLUMNS)
    for r in rows:
        w.writerow({c: ("nan" if c in nan_cols else "") if r.get(c) is None else r.get(c)
                    for c in study.COLUMNS})
    return out.getvalue()


@router.get("/jobs/{job_id}/accuracy", response_model=AccuracyPublic,
            responses={200: {"content": {"text/csv": {}}}})
def job_accuracy(job: JobDep, store: StoreDep,
                 format: Annotated[Literal["json", "csv"], Query()] = "json"):
    """An accuracy study's rows so far (the columns of accuracy.csv); ``?format=csv``."""
    job_with_link(job, "accuracy", f"job {job['id']} is a {job['kind']}, not an accuracy study")
    rows = [d["row"] for d in store.indexed(job["id"], "accuracy")]
    if format == "csv":
        return PlainTextResponse(rows_csv(rows), media_type="text/csv")
    rows = [{c: r.get(c) for c in study.COLUMNS} for r in rows]
    return AccuracyPublic(columns=list(study.COLUMNS), count=len(rows), rows=rows,
                          params=json.loads(job["params"]) if job["params"] else None)
