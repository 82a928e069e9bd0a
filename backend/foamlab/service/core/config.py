"""Service settings: flags of ``foamlab serve`` or ``FOAMLAB_*`` environment variables."""

from __future__ import annotations

import ipaddress
import os
from pathlib import Path

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from foamlab.scene import max_n_limit

LOOPBACK_NAMES = {"localhost", "ip6-localhost"}


def is_loopback(host: str) -> bool:
    """True when ``host`` only accepts connections from this machine."""
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class Settings(BaseSettings):
    """Everything the service can be told. Environment: ``FOAMLAB_<NAME>``."""

    model_config = SettingsConfigDict(env_prefix="FOAMLAB_", extra="ignore")

    host: str = Field("127.0.0.1", description="address to bind; non-loopback needs a token")
    port: int = Field(8000, ge=0, le=65535)
    data_dir: Path = Field(Path("foamlab-data"), description="where jobs, events, files live")
    workers: int = Field(default_factory=lambda: os.cpu_count() or 1, ge=1, le=1024,
                         description="worker processes (jobs running at once)")
    token: str | None = Field(None, description="bearer token required for state changes")
    token_file: Path | None = Field(None, description="file whose first line is the token "
                                                      "(keeps it out of ps and the shell "
                                                      "history; instead of token)")
    max_queued: int = Field(100, ge=1, description="jobs waiting at once before 429")
    max_body_bytes: int = Field(64 * 2**20, ge=1024, description="largest request body")
    max_json_depth: int = Field(64, ge=4, description="deepest JSON nesting accepted")
    checkpoint_every: float = Field(10.0, gt=0, le=30.0,
                                    description="seconds of wall time between checkpoints")
    progress_interval: float = Field(0.5, ge=0, description="min seconds between progress events")
    snapshot_interval: float = Field(0.4, ge=0,
                                     description="min seconds between streamed snapshots")
    snapshot_inline_max: int = Field(250_000, ge=0,
                                     description="largest n whose snapshot arrays ride inline")
    cancel_grace: float = Field(1.2, gt=0, le=1.8,
                                description="seconds a worker gets to stop before it is killed")
    max_attempts: int = Field(3, ge=1, description="runs of one job across crashes (of the "
                                                   "lab or of its worker) before it fails")
    disk_full_grace: float = Field(30.0, ge=0, description=(
        "seconds running jobs go on while the store cannot write (their output is kept in "
        "memory and retried) before they are paused, to resume when it writes again"))
    min_free_bytes: int = Field(16 * 2**20, ge=0, description=(
        "free space the data folder's filesystem must have for a new job to be accepted "
        "(507 below it)"))
    warm_up: bool = Field(True, description="run a tiny scene in each worker at start")
    executor: str = Field("local", description="job executor: 'local' (the lab's worker "
                                               "processes) or 'dask' (a Dask cluster: "
                                               "scheduler)")
    scheduler: str | None = Field(None, description="address of the Dask scheduler "
                                                    "(tcp://HOST:PORT) for executor 'dask'")
    scheduler_timeout: float = Field(10.0, gt=0, le=300, description=(
        "seconds the lab tries to reach the Dask scheduler at start before it exits"))
    allowed_hosts: list[str] = Field(default_factory=list,
                                     description="Host headers accepted; empty: automatic")

    @field_validator("token")
    @classmethod
    def _blank_token_is_none(cls, v: str | None) -> str | None:
        """``FOAMLAB_TOKEN=`` (empty or blanks) means no token, never an empty one."""
        return (v.strip() or None) if v is not None else None

    @field_validator("executor")
    @classmethod
    def _known_executor(cls, v: str) -> str:
        if v not in ("local", "dask"):
            raise ValueError(f"unknown executor {v!r} (known: local, dask)")
        return v

    @field_validator("scheduler")
    @classmethod
    def _scheduler_address(cls, v: str | None) -> str | None:
        if v is None or not v.strip():
            return None
        v = v.strip()
        proto, sep, rest = v.partition("://")
        if not sep:
            proto, rest = "tcp", v
        host, _, port = rest.rpartition(":")
        if proto not in ("tcp", "tls", "ws", "wss", "inproc") or not host or \
                not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"not a scheduler address: {v!r} (expected tcp://HOST:PORT)")
        return f"{proto}://{rest}"

    @model_validator(mode="after")
    def _dask_needs_scheduler(self) -> Settings:
        if self.executor == "dask" and self.scheduler is None:
            raise ValueError("executor 'dask' needs a scheduler address (--scheduler "
                             "tcp://HOST:PORT or FOAMLAB_SCHEDULER)")
        return self

    @model_validator(mode="after")
    def _read_token_file(self) -> Settings:
        if self.token_file is None:
            return self
        if self.token is not None:
            raise ValueError("give token or token_file, not both")
        try:
            text = Path(self.token_file).read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"token_file {self.token_file}: cannot read it "
                             f"({getattr(exc, 'strerror', None) or exc})") from None
        lines = text.strip().splitlines()
        token = lines[0].strip() if lines else ""
        if not token:
            raise ValueError(f"token_file {self.token_file} is empty")
        self.token = token
        return self

    @property
    def max_n(self) -> int:
        """The largest n a scene may ask for: ``FOAMLAB_MAX_N``, read (with its default) by
        the scene's :func:`foamlab.scene.max_n_limit`, the one reader the CLI uses too."""
        return max_n_limit()

    @property
    def auth_required(self) -> bool:
        """State changes need the bearer token when one is set (always off loopback)."""
        return self.token is not None


def effective_allowed_hosts(settings: Settings) -> list[str] | None:
    """Host headers accepted (guards a loopback-bound lab against DNS rebinding); None: any."""
    if settings.allowed_hosts:
        return list(settings.allowed_hosts)
    if is_loopback(settings.host):
        return ["127.0.0.1", "localhost", "::1", "[::1]"]
    return None
