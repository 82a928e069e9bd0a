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
        return cls(
            id=jid, kind=kind.name, status=row["status"], name=row["name"], seed=row["seed"],
            n=row["n"], dim=row["dim"], progress=row["progress"], created_at=row["created_at"],
            started_at=row["started_at"], finished_at=row["finished_at"], error=error,
            message=message, cancel_requested=bool(row["cancel_requested"]),
            attempts=row["attempts"], checkpoint_at=row["checkpoint_at"],
            checkpoint_t=row["checkpoint_t"], origin=row["origin"], summary=summary,
            params=json.loads(row["params"]) if row.get("params") else None, links=links,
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
