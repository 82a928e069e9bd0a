"""The analysis of a finished job or sweep (:mod:`foamlab.analysis`, docs/analysis.md):
``GET /api/jobs/{id}/analysis`` and ``GET /api/sweeps/{id}/analysis``.

404 for an unknown id (and for a job whose kind has no run results, e.g. an accuracy study);
409 while the job or sweep has not finished (the analysis is of a whole run: a partial series
would give a window and exponents that move as it grows). A failed or cancelled run is
analysed as far as it got. The work runs in a thread, never on the event loop."""

from __future__ import annotations

import json
import threading
from collections import OrderedDict

import numpy as np
from fastapi import APIRouter, HTTPException
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response

from foamlab.analysis import RunData, analyse_run, analyse_runs
from foamlab.io.rundir import dumps

from ...schemas import sweep_status
from ..deps import JobDep, StoreDep, job_with_link
from .sweeps import SweepDep

router = APIRouter(tags=["analysis"])

ENDED = ("completed", "failed", "cancelled")
CACHE_SIZE = 64  # analyses of ended jobs kept in memory (an ended job's results never change)


class _Cache:
    """The last analyses of ended jobs, keyed by (lab data folder, job id, status,
    finished_at): a job that ends again (resumed, re-imported) gets a new key."""

    def __init__(self, size: int):
        self.size, self.items, self.lock = size, OrderedDict(), threading.Lock()

    def get(self, key):
        with self.lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
        return None

    def put(self, key, value) -> None:
        with self.lock:
            self.items[key] = value
            self.items.move_to_end(key)
            while len(self.items) > self.size:
                self.items.popitem(last=False)


_cache = _Cache(CACHE_SIZE)


def job_analysis_cached(store, job: dict) -> dict:
    """:func:`analyse_run` of an ended job, from the cache when it was computed before."""
    key = (str(store.data_dir), job["id"], job["status"],
           job.get("finished_at"))
    got = _cache.get(key)
    if got is None:
        got = analyse_run(run_data(store, job))
        _cache.put(key, got)
    return got


def run_data(store, job: dict) -> RunData:
    """A stored job as :class:`RunData` (series, scene, summary, G* records, snapshot radii
    and radius PDFs), read from the store like the run archive."""
    jid = job["id"]
    rows = [d["row"] for d in store.indexed(jid, "series")]
    cols = list(rows[0]) if rows else []
    series = {c: np.array([np.nan if r.get(c) is None else r[c] for r in rows],
                          dtype=np.float64) for c in cols}
    snaps, pdfs = [], []
    for s in store.snapshots(jid):
        got = store.snapshot_arrays(jid, s["k"])
        if got is None:  # pragma: no cover - deleted meanwhile
            continue
        meta, arrays = got
        snaps.append({"t": float(s["t"]), "t_star": float(s["t_star"]),
                      "radii": np.asarray(arrays["radii"], dtype=np.float64)})
        if "radius_pdf" in meta:
            pdfs.append({"t": s["t"], "t_star": s["t_star"], **meta["radius_pdf"]})
    summary = json.loads(job["summary"]) if job.get("summary") else {}
    return RunData(path=None, scene=json.loads(job["scene"]), series=series, summary=summary,
                   gstar=store.indexed(jid, "gstar"), radius_pdf=pdfs or None, snapshots=snaps)


def _json(obj) -> Response:
    return Response(dumps(obj), media_type="application/json")


@router.get("/jobs/{job_id}/analysis", responses={409: {"description": "not finished"}})
async def job_analysis(job: JobDep, store: StoreDep) -> Response:
    """α with its window, the consistency exponents, τc, z against z_c, the radius PDF's
    collapse and τr against age for one finished run (docs/analysis.md); 409 while it is
    queued or running."""
    job_with_link(job, "series", f"a job of kind {job.get('kind')!r} has no run to analyse")
    if job["status"] not in ENDED:
        raise HTTPException(409, f"job {job['id']} is {job['status']}: the analysis is "
                                 "available once it has finished")

    def work():
        a = dict(job_analysis_cached(store, job))
        a["job_id"] = job["id"]
        a["status"] = job["status"]
        return a

    return _json(await run_in_threadpool(work))


def _by(sweep: dict) -> str:
    fields = json.loads(sweep["fields"]) if sweep.get("fields") else []
    if "phi" in fields:
        return "phi"
    rest = [f for f in fields if f != "seed"]
    return rest[0] if rest else "phi"


@router.get("/sweeps/{sweep_id}/analysis", responses={409: {"description": "not finished"}})
async def sweep_analysis(sweep: SweepDep, store: StoreDep) -> Response:
    """Every point analysed, grouped by ``phi`` (or the grid's first field other than
    ``seed``), seeds as mean ± standard error, and the fits across groups (φc and β of
    τc ∝ (φ − φc)^(−β), the τr collapse exponent); 409 until every point has ended. Points
    that failed or were cancelled are analysed as far as they got and listed."""
    counts = {s: int(sweep[f"n_{s}"] or 0) for s in
              ("queued", "running", "completed", "failed", "cancelled")}
    status = sweep_status(counts)
    if status in ("queued", "running"):
        raise HTTPException(409, f"sweep {sweep['id']} is {status} "
                                 f"({counts['queued'] + counts['running']} points not ended): "
                                 "the analysis is available once every point has ended")
    by = _by(sweep)

    def work():
        points = store.sweep_points(sweep["id"])
        runs = []
        for p in points:
            job = store.job(p["job_id"])
            if job is not None:
                runs.append(run_data(store, job))
        a = analyse_runs(runs, by=by)
        a["kind"] = "sweep"
        a["sweep_id"] = sweep["id"]
        a["status"] = status
        a["points"] = [{"index": p["idx"], "label": p["label"], "job_id": p["job_id"],
                        "status": p["status"]} for p in points]
        return a

    return _json(await run_in_threadpool(work))
