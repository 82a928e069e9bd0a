"""Response models (what the API publishes), one per resource, as in the template."""

from __future__ import annotations

import json
from typing import Any, Literal

from pydantic import BaseModel, Field

from .jobs.kinds import KINDS, kind_of

JobStatus = Literal["queued", "running", "completed", "failed", "cancelled"]
JobKindName = Literal[tuple(KINDS)]


class JobPublic(BaseModel):
    id: str = Field(description="server-made job id (32 hex digits)")
    kind: JobKindName = Field("run", description=" or ".join(
        f"'{k.name}' ({k.summary})" for k in KINDS.values()))
    status: JobStatus
    name: str
    seed: int
    n: int
    dim: int
    progress: float = Field(description="0..1")
    created_at: float = Field(description="Unix time")
    started_at: float | None = None
    finished_at: float | None = None
    error: str | None = Field(None, description="why it failed (only for status 'failed')")
    message: str | None = Field(None, description="the engine's note on a completed run, or "
                                                  "how a cancelled one was stopped")
    cancel_requested: bool = False
    attempts: int = Field(0, description="runs started (more than 1 after a lab restart, a "
                                         "killed worker or a pause for a full disk)")
    checkpoint_at: float | None = Field(None, description="Unix time of the last checkpoint")
    checkpoint_t: float | None = Field(None, description="mechanical time t at that checkpoint")
    origin: str = Field("submitted", description="'submitted' or 'imported' (from an archive)")
    summary: dict[str, Any] | None = Field(None, description="summary.json once finished")
    params: dict[str, Any] | None = Field(None, description="an accuracy study's tols, dts, "
                                                            "ref_tol, epsilons, prepare")
    executor: str | None = Field(None, description="where its latest attempt ran: 'local' or "
                                                   "'dask' (null until it started)")
    worker: str | None = Field(None, description="which worker ran it: 'slot K, pid P' "
                                                 "(local) or the Dask worker's address, "
                                                 "name and pid")
    sweep: str | None = Field(None, description="the sweep this job is a point of (null for "
                                                "a single job)")
    sweep_index: int | None = Field(None, description="its point's index in that sweep")
    links: dict[str, str] = Field(default_factory=dict)

    @classmethod
    def from_row(cls, row: dict, *, full: bool = True) -> JobPublic:
        jid = row["id"]
        base = f"/api/jobs/{jid}"
        summary = json.loads(row["summary"]) if full and row.get("summary") else None
        if summary is not None:
            summary.pop("provenance", None)
        kind = kind_of(row)
        error, message = row["error"], row["message"]
        if row["status"] == "cancelled" and error and not message:
            error, message = None, error  # stored by a lab before cancels stopped being errors
        links = {"self": base, "events": f"{base}/events", "cancel": f"{base}/cancel",
                 **{link: f"{base}/{link}" for link in kind.links}}
        if row.get("sweep_id"):
            links["sweep"] = f"/api/sweeps/{row['sweep_id']}"
        return cls(
            id=jid, kind=kind.name, status=row["status"], name=row["name"], seed=row["seed"],
            n=row["n"], dim=row["dim"], progress=row["progress"], created_at=row["created_at"],
            started_at=row["started_at"], finished_at=row["finished_at"], error=error,
            message=message, cancel_requested=bool(row["cancel_requested"]),
            attempts=row["attempts"], checkpoint_at=row["checkpoint_at"],
            checkpoint_t=row["checkpoint_t"], origin=row["origin"], summary=summary,
            params=json.loads(row["params"]) if row.get("params") else None,
            executor=row.get("executor"), worker=row.get("worker"),
            sweep=row.get("sweep_id"), sweep_index=row.get("sweep_index"), links=links,
        )


class AccuracyPublic(BaseModel):
    columns: list[str] = Field(description="the columns of accuracy.csv")
    count: int
    rows: list[dict[str, Any]] = Field(description="one per finished run (so far), in the "
                                                   "order they finished; NaN as null")
    params: dict[str, Any] | None = None


class JobList(BaseModel):
    jobs: list[JobPublic]
    count: int


class StoreHealth(BaseModel):
    state: Literal["ok", "disk_full", "error"] = Field(
        description="'ok'; 'disk_full' or 'error' while writes fail (they are kept and retried)")
    message: str | None = Field(None, description="why writes fail")
    since: float | None = Field(None, description="Unix time the failure began")
    free_bytes: int | None = Field(None, description="free space of the data folder's disk")
    min_free_bytes: int = Field(description="below this free space new jobs get 507")
    pending_writes: int = Field(description="writes queued, not yet committed")
    retries: int = Field(description="failed write attempts retried since the lab started")
    recoveries: int = Field(description="times the store wrote again after a failure")
    writer_alive: bool


class Health(BaseModel):
    status: Literal["ok", "degraded"] = Field(
        description="'degraded' while the store cannot write or the disk is nearly full "
                    "(see store)")
    store: StoreHealth
    version: str | None
    uptime_s: float
    queued: int
    running: int
    executor: str
    workers: int
    ready: int
    busy: int
    worker_pids: list[int] = Field(default_factory=list)
    executor_info: dict[str, Any] = Field(default_factory=dict, description=(
        "the executor's own state: for 'dask' the scheduler address, whether it is connected "
        "and its workers (address, name, nthreads, running)"))
    threads_total: int | None = Field(None, description="the thread budget: the most threads "
                                      "the lab's running jobs use together (the cores), and "
                                      "the most one job may ask for (resources.threads); null "
                                      "when the executor sets no bound")
    threads_busy: int | None = Field(None, description="threads held by running jobs now")
    auth_required: bool


class SeriesPublic(BaseModel):
    columns: list[str]
    rows: int
    series: dict[str, list[float | int | None]] = Field(description="column -> values")


class SnapshotInfo(BaseModel):
    index: int
    t: float
    t_star: float
    n: int
    url: str


# -- sweeps ---------------------------------------------------------------------------------------
SweepStatus = Literal["queued", "running", "completed", "failed", "cancelled"]
STATUSES = ("queued", "running", "completed", "failed", "cancelled")


def sweep_status(counts: dict[str, int]) -> str:
    """The status of a sweep from its jobs' counts: 'running' while one runs (or some have
    ended and others wait), 'queued' while all wait; once all have ended 'completed' (all
    completed), 'failed' (one failed) or 'cancelled'."""
    active = counts["queued"] + counts["running"]
    ended = counts["completed"] + counts["failed"] + counts["cancelled"]
    if counts["running"] or (counts["queued"] and ended):
        return "running"
    if active:
        return "queued"
    if counts["failed"]:
        return "failed"
    if counts["cancelled"]:
        return "cancelled"
    return "completed"


class SweepPoint(BaseModel):
    index: int = Field(description="the point's index in the grid's order (from 0)")
    label: str = Field(description="its grid values as text, e.g. 'phi=0.9_seed=2'")
    values: dict[str, Any] = Field(description="grid field -> this point's value")
    job_id: str = Field(description="the point's job (an ordinary job of kind 'run')")
    status: JobStatus
    progress: float = Field(description="0..1")
    attempts: int = 0
    started_at: float | None = None
    finished_at: float | None = None
    error: str | None = None
    message: str | None = None
    summary: dict[str, Any] | None = Field(None, description=(
        "once finished: stop_reason, t_star_end, t_end, n_initial, n_final, removed, wall_s "
        "(from summary.json); the series-derived numbers are in /table"))
    links: dict[str, str] = Field(default_factory=dict)


class SweepPublic(BaseModel):
    id: str = Field(description="server-made sweep id (32 hex digits)")
    name: str = Field(description="the base scene's name")
    status: SweepStatus = Field(description="aggregate of its jobs' statuses (docs/service.md)")
    progress: float = Field(description="0..1: the mean over its jobs (ended jobs count 1)")
    created_at: float
    finished_at: float | None = Field(None, description="when its last job ended")
    points: int = Field(description="number of points (jobs)")
    counts: dict[str, int] = Field(description="jobs by status")
    fields: list[str] = Field(description="the grid's fields, in its order")
    base: dict[str, Any] | None = Field(None, description="the base scene (validated)")
    grid: dict[str, Any] | None = Field(None, description="the grid as submitted")
    jobs: list[SweepPoint] | None = Field(None, description="its points, in index order")
    links: dict[str, str] = Field(default_factory=dict)

    @classmethod
    def from_rows(cls, row: dict, points: list[dict] | None = None) -> SweepPublic:
        from foamlab.studies.sweep.table import SUMMARY_KEYS

        sid = row["id"]
        base = f"/api/sweeps/{sid}"
        counts = {s: int(row[f"n_{s}"] or 0) for s in STATUSES}
        status = sweep_status(counts)
        n = int(row["jobs"] or 0)
        jobs = None
        if points is not None:
            jobs = []
            for p in points:
                summ = json.loads(p["summary"]) if p["summary"] else None
                jb = f"/api/jobs/{p['job_id']}"
                jobs.append(SweepPoint(
                    index=p["idx"], label=p["label"], values=json.loads(p["vals"]),
                    job_id=p["job_id"], status=p["status"], progress=p["progress"],
                    attempts=p["attempts"], started_at=p["started_at"],
                    finished_at=p["finished_at"], error=p["error"], message=p["message"],
                    summary=None if summ is None else {k: summ.get(k) for k in SUMMARY_KEYS},
                    links={"job": jb, "series": f"{jb}/series", "events": f"{jb}/events"}))
        return cls(
            id=sid, name=row["name"], status=status,
            progress=(float(row["progress_sum"]) / n) if n else 1.0,
            created_at=row["created_at"],
            finished_at=row["last_finished_at"] if status in ("completed", "failed",
                                                              "cancelled") else None,
            points=n, counts=counts, fields=json.loads(row["fields"]),
            base=json.loads(row["base"]) if "base" in row and points is not None else None,
            grid=json.loads(row["grid"]) if "grid" in row and points is not None else None,
            jobs=jobs,
            links={"self": base, "events": f"{base}/events", "cancel": f"{base}/cancel",
                   "table": f"{base}/table"})


class SweepList(BaseModel):
    sweeps: list[SweepPublic]
    count: int


class SweepTable(BaseModel):
    id: str
    status: SweepStatus
    base: dict[str, Any]
    grid: dict[str, Any]
    columns: list[str] = Field(description="the columns of sweep.csv (docs/model.md)")
    count: int
    points: list[dict[str, Any]] = Field(description="one row per point; NaN as null")
