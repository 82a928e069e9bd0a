"""Response models (what the API publishes), one per resource, as in the template."""

from __future__ import annotations

import json
from typing import Any, Literal

from pydantic import BaseModel, Field

JobStatus = Literal["queued", "running", "completed", "failed", "cancelled"]


class JobPublic(BaseModel):
    id: str = Field(description="server-made job id (32 hex digits)")
    status: JobStatus
    name: str
    seed: int
    n: int
    dim: int
    progress: float = Field(description="0..1")
    created_at: float = Field(description="Unix time")
    started_at: float | None = None
    finished_at: float | None = None
    error: str | None = Field(None, description="why it failed (or was cancelled)")
    message: str | None = Field(None, description="the engine's note on a completed run")
    cancel_requested: bool = False
    attempts: int = Field(0, description="runs started (more than 1 after a server restart)")
    checkpoint_at: float | None = Field(None, description="Unix time of the last checkpoint")
    checkpoint_t: float | None = Field(None, description="mechanical time t at that checkpoint")
    origin: str = Field("submitted", description="'submitted' or 'imported' (from an archive)")
    summary: dict[str, Any] | None = Field(None, description="summary.json once finished")
    links: dict[str, str] = Field(default_factory=dict)

    @classmethod
    def from_row(cls, row: dict, *, full: bool = True) -> JobPublic:
        jid = row["id"]
        base = f"/api/jobs/{jid}"
        summary = json.loads(row["summary"]) if full and row.get("summary") else None
        if summary is not None:
            summary.pop("provenance", None)
        return cls(
            id=jid, status=row["status"], name=row["name"], seed=row["seed"], n=row["n"],
            dim=row["dim"], progress=row["progress"], created_at=row["created_at"],
            started_at=row["started_at"], finished_at=row["finished_at"], error=row["error"],
            message=row["message"], cancel_requested=bool(row["cancel_requested"]),
            attempts=row["attempts"], checkpoint_at=row["checkpoint_at"],
            checkpoint_t=row["checkpoint_t"], origin=row["origin"], summary=summary,
            links={"self": base, "events": f"{base}/events", "series": f"{base}/series",
                   "snapshots": f"{base}/snapshots", "gstar": f"{base}/gstar",
                   "archive": f"{base}/archive", "cancel": f"{base}/cancel"},
        )


class JobList(BaseModel):
    jobs: list[JobPublic]
    count: int


class Health(BaseModel):
    status: str
    version: str | None
    uptime_s: float
    queued: int
    running: int
    executor: str
    workers: int
    ready: int
    busy: int
    worker_pids: list[int] = Field(default_factory=list)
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
