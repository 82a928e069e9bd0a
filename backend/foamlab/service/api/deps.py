"""Typed dependencies (``Annotated[..., Depends(...)]``), as in the full-stack template."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, HTTPException, Path, Request

from ..core.config import Settings
from ..core.security import token_ok
from ..jobs.kinds import kind_of
from ..jobs.manager import JobManager
from ..store import Store
from ..store.repo import is_job_id


def get_manager(request: Request) -> JobManager:
    return request.app.state.manager


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_store(request: Request) -> Store:
    return request.app.state.manager.store


ManagerDep = Annotated[JobManager, Depends(get_manager)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[Store, Depends(get_store)]


def require_token(settings: SettingsDep,
                  authorization: Annotated[str | None, Header()] = None) -> None:
    """State changes need ``Authorization: Bearer <token>`` when the lab has a token."""
    if not token_ok(settings, authorization):
        raise HTTPException(401, "a bearer token is required for this request",
                            headers={"WWW-Authenticate": "Bearer"})


TokenDep = Depends(require_token)


def get_job(store: StoreDep,
            job_id: Annotated[str, Path(description="job id (32 hex digits)")]) -> dict:
    """The stored job; 404 for an unknown or malformed id (ids are server-made)."""
    if not is_job_id(job_id):
        raise HTTPException(404, f"no job {job_id[:40]!r}")
    job = store.job(job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id!r}")
    return job


JobDep = Annotated[dict, Depends(get_job)]


def job_with_link(job: dict, link: str, detail: str) -> dict:
    """``job`` when its kind has the result ``link`` (:mod:`..jobs.kinds`); else 404."""
    if link not in kind_of(job).links:
        raise HTTPException(404, detail)
    return job
