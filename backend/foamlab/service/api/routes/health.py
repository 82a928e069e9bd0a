from __future__ import annotations

from fastapi import APIRouter

from foamlab import __version__

from ...schemas import Health
from ..deps import ManagerDep, SettingsDep

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health)
def health(manager: ManagerDep, settings: SettingsDep) -> Health:
    """Liveness, the worker pool's state and the store's (writes failing, free space)."""
    h = manager.health()
    return Health(version=__version__, auth_required=settings.auth_required, store=h["store"],
                  worker_pids=[p for p in h.get("pids", []) if p is not None],
                  executor_info=h.get("executor_info", {}),
                  threads_total=h.get("threads_total"), threads_busy=h.get("threads_busy"),
                  **{k: h[k] for k in ("status", "uptime_s", "queued", "running", "executor",
                                       "workers", "ready", "busy")})
