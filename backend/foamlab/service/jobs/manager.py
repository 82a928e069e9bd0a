"""The job manager: queue, dispatch to the executor, turn worker messages into stored events,
recover after a crash, wake live streams.

Event keys make runs idempotent. A resumed run (from a checkpoint, or from the start when the
server died before the first checkpoint) regenerates the frames after its checkpoint
bit-identically with the same ``index`` counters; the manager *skips* every frame whose key is
already stored (``series:K``, ``snapshot:K``, ``gstar:K``, ``stage:K``, ``done``) rather than
deleting events clients may already have seen, so ids never repeat and nothing is lost.
Progress events are not keyed (they describe the live run, and a resumed run starts again
from its checkpoint's progress).

Checkpoints are written by the store's writer as a *barrier* op: everything the worker sent
before the checkpoint is committed before the checkpoint file is referenced, so a resume never
skips an event that was not stored.
"""

from __future__ import annotations

import asyncio
import io
import json
import logging
import shutil
import threading
import time
import uuid
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np

from foamlab.io.rundir import dumps
from foamlab.scene import Scene

from ..core.config import Settings
from ..store.db import TERMINAL, Store, insert_event, status_event, update_job, write_file_atomic
from .executor import Executor, make_executor
from .worker import Task

log = logging.getLogger("foamlab.service")

SERVICE_PACKAGES = ("fastapi", "starlette", "uvicorn", "sse-starlette", "pydantic",
                    "pydantic-settings", "httpx")


class QueueFull(Exception):
    pass


class NotCancellable(Exception):
    pass


class NotDeletable(Exception):
    pass


def _version(pkg: str) -> str | None:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return None


def new_job_id() -> str:
    return uuid.uuid4().hex


@dataclass
class RunState:
    """What the manager tracks of a job while a worker runs it."""

    job_id: str
    n: int
    dim: int
    keys: set[str]
    attempt: int
    t_dispatch: float = field(default_factory=time.time)
    last_progress_event: float = 0.0
    last_snapshot_event: float = 0.0
    pending_snapshot: tuple[str, str] | None = None  # (key, event json)
    summary: dict | None = None
    last_t: float = 0.0
    checkpoint_file: str | None = None
    worker: dict = field(default_factory=dict)


class JobManager:
    def __init__(self, settings: Settings, executor: Executor | None = None):
        self.settings = settings
        self.store = Store(settings.data_dir, on_commit=self._committed)
        self.executor = executor or make_executor(settings)
        self._lock = threading.RLock()
        self._runs: dict[str, RunState] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._waiters: dict[str, asyncio.Event] = {}
        self._seq = self.store.read("SELECT COALESCE(MAX(seq), 0) FROM jobs")[0][0]
        self.started_at = time.time()
        self.service_versions = {p: _version(p) for p in SERVICE_PACKAGES}

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self, loop: asyncio.AbstractEventLoop | None = None) -> None:
        self._loop = loop
        self.recover()
        self.store.start()
        self.executor.start(self._sink, self.dispatch)

    def stop(self) -> None:
        self.executor.shutdown()
        self.store.close()

    def recover(self) -> None:
        """Jobs left 'running' by a dead server go back to the queue (to resume from their
        last checkpoint, or from the start) — or fail with the reason."""
        for job in self.store.read("SELECT id, attempts, checkpoint_file, checkpoint_t, kind "
                                   "FROM jobs WHERE status='running' ORDER BY seq"):
            jid, attempts = job["id"], job["attempts"]
            if attempts >= self.settings.max_attempts:
                reason = (f"interrupted {attempts} times (server stopped while it ran); "
                          "giving up")
                self.store.call(lambda con, j=jid, r=reason: self._finish_failed(con, j, r))
                continue
            if job["kind"] == "accuracy":
                msg = ("server restarted: the accuracy study runs again from the start (rows "
                       "already stored are kept; the rerun's are not added twice)")
            elif job["checkpoint_file"]:
                msg = f"server restarted: resuming from checkpoint at t = {job['checkpoint_t']:g}"
            else:
                msg = "server restarted before a checkpoint: running again from the start"
            self.store.call(lambda con, j=jid, m=msg: status_event(con, j, "queued", message=m),
                            jobs=[jid])

    # -- notifications (SSE wake-ups) ------------------------------------------------------------
    def _committed(self, job_ids: set[str]) -> None:
        if self._loop is not None and not self._loop.is_closed():
            try:
                self._loop.call_soon_threadsafe(self._wake, job_ids)
            except RuntimeError:
                pass

    def _wake(self, job_ids: set[str]) -> None:
        for j in job_ids:
            ev = self._waiters.pop(j, None)
            if ev is not None:
                ev.set()

    def waiter(self, job_id: str) -> asyncio.Event:
        """An event set at the next commit touching ``job_id`` (take it before reading)."""
        ev = self._waiters.get(job_id)
        if ev is None:
            ev = self._waiters[job_id] = asyncio.Event()
        return ev

    # -- submit / cancel ----------------------------------------------------------------------
    def submit(self, scene: Scene, origin: str = "submitted", *, kind: str = "run",
               params: dict | None = None) -> dict:
        """Queue a job: a scene run (``kind="run"``) or an accuracy study of the scene
        (``kind="accuracy"``, ``params``: tols, dts, ref_tol, epsilons, prepare)."""
        scene_json = json.dumps(scene.model_dump(mode="json"))
        params_json = None if params is None else json.dumps(params)
        with self._lock:
            if self.store.count("queued") >= self.settings.max_queued:
                raise QueueFull(f"{self.settings.max_queued} jobs are already queued; "
                                "try again when some have run")
            self._seq += 1
            jid, seq, now = new_job_id(), self._seq, time.time()

            def op(con):
                con.execute("INSERT INTO jobs (id, seq, status, name, seed, n, dim, scene, "
                            "created_at, origin, kind, params) VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                            (jid, seq, "queued", scene.name, scene.seed, scene.n, scene.dim,
                             scene_json, now, origin, kind, params_json))
                insert_event(con, jid, "status", json.dumps({"status": "queued"}))

            self.store.call(op, jobs=[jid])
        self.dispatch()
        return self.store.job(jid)

    def cancel(self, job_id: str) -> dict:
        with self._lock:
            job = self.store.job(job_id)
            if job is None:
                raise KeyError(job_id)
            if job["status"] in TERMINAL:
                raise NotCancellable(f"job {job_id} is already {job['status']}")
            if job_id in self._runs:
                self.store.call(lambda con: update_job(con, job_id, cancel_requested=1),
                                jobs=[job_id])
                self.executor.cancel(job_id)
            else:
                self.store.call(lambda con: self._finish(
                    con, job_id, "cancelled", {"ok": False, "stop_reason": "cancelled",
                                               "message": "cancelled while queued"}),
                    jobs=[job_id])
        return self.store.job(job_id)

    def delete(self, job_id: str) -> None:
        """Remove a finished job: its row, events, snapshots and files. Queued or running
        jobs raise :class:`NotDeletable` (cancel them first)."""
        with self._lock:
            job = self.store.job(job_id)
            if job is None:
                raise KeyError(job_id)
            if job["status"] not in TERMINAL or job_id in self._runs:
                raise NotDeletable(f"job {job_id} is {job['status']}: cancel it first")
            self.store.delete_job(job_id)
        shutil.rmtree(self.store.job_dir(job_id), ignore_errors=True)
        # wake streams that follow it: they see the job gone and end
        self._committed({job_id})

    # -- dispatch -------------------------------------------------------------------------------
    def dispatch(self) -> None:
        """Give queued jobs (oldest first) to idle workers."""
        with self._lock:
            while self.executor.idle() > 0:
                rows = self.store.read("SELECT id, scene, n, dim, attempts, checkpoint_file, "
                                       "kind, params FROM jobs WHERE status='queued' "
                                       "ORDER BY seq LIMIT ?",
                                       (len(self._runs) + 8,))
                rows = [r for r in rows if r["id"] not in self._runs]
                if not rows:
                    return
                job = rows[0]
                if not self._start(job):
                    return

    def _start(self, job) -> bool:
        jid = job["id"]
        resume = None
        if job["checkpoint_file"]:
            try:
                resume = (self.settings.data_dir / job["checkpoint_file"]).read_bytes()
            except OSError as exc:
                reason = f"cannot resume: checkpoint unreadable ({exc.strerror})"
                self.store.call(lambda con: self._finish_failed(con, jid, reason), jobs=[jid])
                return True
        keys = self.store.keys(jid) if job["attempts"] else set()
        attempt = job["attempts"] + 1
        task = Task(job_id=jid, scene=json.loads(job["scene"]), resume=resume,
                    checkpoint_every=self.settings.checkpoint_every, attempt=attempt,
                    kind=job["kind"] or "run",
                    params=json.loads(job["params"]) if job["params"] else None)
        run = RunState(jid, job["n"], job["dim"], keys, attempt,
                       checkpoint_file=job["checkpoint_file"])
        self._runs[jid] = run
        now = time.time()

        def op(con):
            con.execute("UPDATE jobs SET started_at=COALESCE(started_at, ?), attempts=? "
                        "WHERE id=?", (now, attempt, jid))
            extra = {"attempt": attempt}
            if resume is not None:
                extra["resumed_from_checkpoint"] = True
            status_event(con, jid, "running", **extra)

        # the 'running' event is queued before any frame of the worker can be
        self.store.call(op, jobs=[jid])
        if not self.executor.submit(task):  # pragma: no cover - idle() said a worker was free
            del self._runs[jid]
            self.store.call(lambda con: status_event(con, jid, "queued"), jobs=[jid])
            return False
        return True

    # -- worker messages -> store ------------------------------------------------------------------
    def _sink(self, job_id: str, msg: tuple) -> None:
        run = self._runs.get(job_id)
        if run is None:  # pragma: no cover - a message for a job we no longer track
            return
        try:
            if msg[0] == "frame":
                self._frame(run, msg[1], msg[2])
            elif msg[0] == "end":
                self._end(run, msg[1])
        except Exception:  # pragma: no cover - keep the slot alive; record the failure
            log.exception("job %s: handling %s failed", job_id, msg[0])

    def _event(self, run: RunState, kind: str, data: str, key: str | None = None) -> None:
        jid = run.job_id
        self.store.write(lambda con: insert_event(con, jid, kind, data, key), jobs=[jid])

    def _flush_snapshot(self, run: RunState, force: bool = False) -> None:
        if run.pending_snapshot is None:
            return
        now = time.monotonic()
        if force or now - run.last_snapshot_event >= self.settings.snapshot_interval:
            key, data = run.pending_snapshot
            run.pending_snapshot = None
            run.last_snapshot_event = now
            self._event(run, "snapshot", data, key)

    def _frame(self, run: RunState, kind: str, d: dict) -> None:
        jid = run.job_id
        if kind in ("series", "gstar", "accuracy", "stage"):
            # indexed frames are stored once: a resumed run regenerates those after its
            # checkpoint with the same indices
            key = f"{kind}:{d['index']}"
            if key not in run.keys:
                run.keys.add(key)
                if kind == "stage":
                    self._event(run, "status", dumps({"status": "running", "stage": d}), key)
                else:
                    self._event(run, kind, dumps(d), key)
        elif kind == "snapshot":
            self._snapshot(run, d)
        elif kind == "progress":
            run.last_t = float(d.get("t", 0.0))
            now = time.monotonic()
            p = float(d["progress"])
            if now - run.last_progress_event >= self.settings.progress_interval:
                run.last_progress_event = now
                data = dumps(d)

                def op(con):
                    update_job(con, jid, progress=p)
                    insert_event(con, jid, "progress", data)

                self.store.write(op, jobs=[jid])
        elif kind == "checkpoint":
            self._checkpoint(run, d["blob"])
        elif kind == "done":
            run.summary = d
        self._flush_snapshot(run)

    def _snapshot(self, run: RunState, d: dict) -> None:
        k = int(d["index"])
        fkey = f"snapfile:{k}"
        if fkey in run.keys:
            return  # regenerated by a resumed run: identical, already stored
        run.keys.add(fkey)
        arrays = {key: np.asarray(v) for key, v in d.items() if key != "radius_pdf"}
        rel = f"jobs/{run.job_id}/snapshots/{k:04d}.npz"
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        write_file_atomic(self.settings.data_dir / rel, buf.getvalue())
        meta = {"index": k, "t": float(d["t"]), "t_star": float(d["t_star"]),
                "n": int(len(d["radii"])), "dim": int(np.asarray(d["positions"]).shape[1])
                if len(d["radii"]) else run.dim,
                "box": [float(b) for b in d["box"]], "tilt": float(d["tilt"])}
        if "radius_pdf" in d:
            meta["radius_pdf"] = d["radius_pdf"]
        meta_json = dumps(meta)
        jid = run.job_id
        self.store.write(lambda con: con.execute(
            "INSERT OR IGNORE INTO snapshots (job_id, k, t, t_star, n, file, meta) VALUES "
            "(?,?,?,?,?,?,?)", (jid, k, meta["t"], meta["t_star"], meta["n"], rel, meta_json)))
        key = f"snapshot:{k}"
        if key not in run.keys:
            run.keys.add(key)
            run.pending_snapshot = (key, meta_json)  # newest wins; flushed when due

    def _checkpoint(self, run: RunState, blob: bytes) -> None:
        jid, t = run.job_id, run.last_t
        old = run.checkpoint_file
        rel = f"jobs/{jid}/checkpoint-{uuid.uuid4().hex[:8]}.npz"
        path = self.settings.data_dir / rel

        def op(con):
            write_file_atomic(path, blob)
            update_job(con, jid, checkpoint_file=rel, checkpoint_at=time.time(), checkpoint_t=t)

        fut = self.store.write(op, jobs=[jid], barrier=True)
        run.checkpoint_file = rel
        if old:
            old_path = self.settings.data_dir / old
            fut.add_done_callback(lambda f: f.exception() is None and
                                  old_path.unlink(missing_ok=True))

    def _end(self, run: RunState, error: str | None) -> None:
        jid = run.job_id
        self._flush_snapshot(run, force=True)
        summary = run.summary
        if summary is not None and error is None:
            if summary.get("stop_reason") == "cancelled":
                status = "cancelled"
            elif summary.get("ok", False):
                status = "completed"
            else:
                status = "failed"
        else:
            job = self.store.job(jid)
            cancelled = (error or "").startswith("cancelled") or bool(
                job and job["cancel_requested"])
            status = "cancelled" if cancelled else "failed"
            summary = {"ok": False, "stop_reason": "cancelled" if cancelled else "error",
                       "message": error or "the worker ended without a summary"}
        prov = self._provenance(jid, summary, run)
        self.store.write(lambda con: self._finish(con, jid, status, summary, prov), jobs=[jid])
        with self._lock:
            self._runs.pop(jid, None)
        if run.checkpoint_file and status in TERMINAL:
            ck = self.settings.data_dir / run.checkpoint_file
            self.store.write(lambda con: update_job(con, jid, checkpoint_file=None)
                             ).add_done_callback(lambda f: ck.unlink(missing_ok=True))

    def _provenance(self, jid: str, summary: dict, run: RunState) -> dict:
        job = self.store.job(jid) or {}
        engine = summary.get("provenance") or {}
        now = time.time()
        started = job.get("started_at") or run.t_dispatch
        return {
            **engine,
            "scene_name": job.get("name"), "seed": job.get("seed"),
            "service": {"foamlab_service": engine.get("foamlab"), **self.service_versions,
                        "executor": getattr(self.executor, "name", "?")},
            "timings": {"created_at": job.get("created_at"), "started_at": started,
                        "finished_at": now, "queued_s": started - job.get("created_at", now),
                        "run_s": now - started, "engine_wall_s": summary.get("wall_s"),
                        "attempts": run.attempt},
        }

    def _finish(self, con, jid: str, status: str, summary: dict, prov: dict | None = None):
        msg = summary.get("message") or None
        fields = {"finished_at": time.time(), "summary": dumps(summary)}
        if prov is not None:
            fields["provenance"] = dumps(prov)
        if status == "completed":
            fields["progress"] = 1.0
        # a cancel is not an error: its note ("cancelled by request") is the message
        if status == "failed":
            fields["error"] = msg
        else:
            fields["message"] = msg
        update_job(con, jid, **fields)
        status_event(con, jid, status, **({"message": msg} if msg else {}))
        insert_event(con, jid, "done", dumps({"status": status, **summary}), "done")

    def _finish_failed(self, con, jid: str, reason: str):
        self._finish(con, jid, "failed", {"ok": False, "stop_reason": "error", "message": reason})

    # -- reads -----------------------------------------------------------------------------------
    def snapshot_arrays(self, job_id: str, k: int) -> tuple[dict, dict] | None:
        row = self.store.snapshot(job_id, k)
        if row is None:
            return None
        path = self.settings.data_dir / row["file"]
        with np.load(path, allow_pickle=False) as z:
            arrays = {key: z[key] for key in z.files}
        return json.loads(row["meta"]), arrays

    def health(self) -> dict:
        return {"status": "ok", "uptime_s": time.time() - self.started_at,
                "queued": self.store.count("queued"), "running": len(self._runs),
                **self.executor.info()}

    def data_path(self, rel: str) -> Path:
        return self.settings.data_dir / rel
