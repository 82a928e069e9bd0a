"""Accuracy studies as jobs: ``POST /api/accuracy`` queues a work–precision study of a scene
(:func:`foamlab.studies.accuracy.accuracy_study`, run in a worker process like any job);
``GET /api/jobs/{id}/accuracy`` returns its rows (the columns of ``accuracy.csv``)."""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import PlainTextResponse
from pydantic import Field

from foamlab.scene import SceneError
from foamlab.studies import accuracy as study
from foamlab.studies.accuracy import StudyParams, StudyParamsError

from ...jobs.manager import QueueFull
from ...schemas import AccuracyPublic, JobPublic
from ...validation import ScreenError, capped, checked_scene, error_list
from ..body import BadBody, parse_budget, parse_json_body
from ..deps import JobDep, ManagerDep, SettingsDep, StoreDep, TokenDep, job_with_link

router = APIRouter(tags=["accuracy"])

class AccuracyRequest(StudyParams):
    """The body of ``POST /api/accuracy``: the scene and the study's parameters
    (:class:`foamlab.studies.accuracy.StudyParams`; unknown keys are rejected)."""

    scene: dict[str, Any] = Field(description="the scene to study (docs/model.md); it needs a "
                                              "gas-exchanging stage and output.series_dt_star")


def parse_study(data, max_n: int):
    """Validate a study body; returns (Scene, params) or raises :class:`BadBody` (422 with
    every bad field, scene fields as ``scene.<path>``). The parameters are validated strictly
    (JSON: no strings for numbers, no booleans) and independently of the scene, so one answer
    names every bad field of both."""
    if not isinstance(data, dict):
        raise BadBody(422, [{"field": "(body)", "msg": "send an object: {\"scene\": {...}, "
                                                      "\"tols\": [...], \"dts\": [...], ...}"}])
    errs, params = [], None
    try:
        params = StudyParams.parse({k: v for k, v in data.items() if k != "scene"}, strict=True)
    except StudyParamsError as exc:
        errs += [{"field": f, "msg": m} for f, m in exc.errors]
    total = len(errs)
    scene = None
    if "scene" not in data:
        errs.append({"field": "scene", "msg": "Field required"})
        total += 1
    elif not isinstance(data["scene"], dict):
        errs.append({"field": "scene", "msg": "Input should be a valid dictionary"})
        total += 1
    else:
        try:
            scene = checked_scene(data["scene"], max_n)
        except (SceneError, ScreenError) as exc:
            first, more = error_list(exc, prefix="scene.")
            errs += first
            total += more
    if scene is not None:
        found = [{"field": f"scene.{f}", "msg": m} for f, m in study.study_scene_errors(scene)]
        errs += found
        total += len(found)
    if errs:
        raise BadBody(422, capped(errs, total))
    return scene, params.model_dump()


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


@router.get("/jobs/{job_id}/accuracy", response_model=AccuracyPublic,
            responses={200: {"content": {"text/csv": {}}}})
def job_accuracy(job: JobDep, store: StoreDep,
                 format: Annotated[Literal["json", "csv"], Query()] = "json"):
    """An accuracy study's rows so far (the columns of accuracy.csv); ``?format=csv``."""
    job_with_link(job, "accuracy", f"job {job['id']} is a {job['kind']}, not an accuracy study")
    rows = [d["row"] for d in store.indexed(job["id"], "accuracy")]
    if format == "csv":
        return PlainTextResponse(study.csv_text(rows), media_type="text/csv")
    rows = [{c: r.get(c) for c in study.COLUMNS} for r in rows]
    return AccuracyPublic(columns=list(study.COLUMNS), count=len(rows), rows=rows,
                          params=json.loads(job["params"]) if job["params"] else None)
