"""The recorder: a running job's worker frames -> stored events and files.

Event keys make runs idempotent. A resumed run (from a checkpoint, or from the start when the
server died before the first checkpoint) regenerates the frames after its checkpoint
bit-identically with the same ``index`` counters; the recorder *skips* every frame whose key
is already stored (``series:K``, ``snapshot:K``, ``gstar:K``, ``stage:K``, ``accuracy:K``,
``done``) rather than deleting events clients may already have seen, so ids never repeat and
nothing is lost. Which frame kinds are keyed this way is the job kind's ``indexed``
(:mod:`.kinds`). Progress events are not keyed (they describe the live run, and a resumed run
starts again from its checkpoint's progress); they are stored at most every
``progress_interval`` s, and snapshot events at most every ``snapshot_interval`` s (newest
wins; every snapshot's arrays are stored regardless).

Checkpoints are written by the store's writer as a *barrier* op: everything the worker sent
before the checkpoint is committed before the checkpoint file is referenced, so a resume never
skips an event that was not stored.

Retries. A job whose worker process died (killed by the OS for memory, say) is queued
again, to resume from its last checkpoint as after a lab restart, while it has run fewer
than ``max_attempts`` times; a job the manager paused because the disk is full
(:attr:`RunState.interrupt`) is queued again to resume when space returns. A snapshot file
that cannot be written for want of space is handed to the store's writer, which retries it
with the rest (:mod:`..store.db`).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

from foamlab.io.rundir import dumps

from ..core.config import Settings
from ..store import TERMINAL, Store
from ..store.db import retryable, write_file_atomic
from ..store.repo import (
    checkpoint_path,
    finish_job,
    insert_event,
    insert_snapshot,
    snapshot_meta,
    status_event,
    update_job,
)
from .kinds import JobKind


@dataclass
class RunState:
    """What is tracked of a job while a worker runs it."""

    job_id: str
    kind: JobKind
    dim: int
    keys: set[str]  # keys already stored (frames a rerun regenerates are skipped)
    attempt: int
    t_dispatch: float = field(default_factory=time.time)
    last_progress_event: float = 0.0
    last_snapshot_event: float = 0.0
    pending_snapshot: tuple[str, str] | None = None  # (key, event json)
    summary: dict | None = None
    last_t: float = 0.0
    checkpoint_file: str | None = None
    checkpoint_t: float = 0.0
    interrupt: str | None = None  # why the manager stopped it to run again later (disk full)


class Recorder:
    """Writes what a worker sends about ``RunState``s into the store. ``service``: the
    service part of a finished job's provenance (package versions, executor).
    ``on_requeued()`` is called (on a thread of its own) once a job queued again has been
    committed, so the manager can dispatch it."""

    def __init__(self, store: Store, settings: Settings, service: dict, on_requeued=None):
        self.store, self.settings, self.service = store, settings, service
        self.on_requeued = on_requeued or (lambda: None)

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

    def frame(self, run: RunState, kind: str, d: dict) -> None:
        """One ``("frame", kind, d)`` message of the worker."""
        jid = run.job_id
        if kind in run.kind.indexed:
            key = f"{kind}:{d['index']}"
            if key not in run.keys:
                run.keys.add(key)
                if kind == "stage":  # a stage starts: a status event the stream shows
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
        jid = run.job_id
        arrays = {key: v for key, v in d.items() if key != "radius_pdf"}
        meta = snapshot_meta(k, d, run.dim, d.get("radius_pdf"))
        meta_json = dumps(meta)
        try:
            rel = self.store.save_snapshot_arrays(jid, k, arrays)
        except OSError as exc:
            if not retryable(exc):
                raise

            def op(con):  # the writer retries it (file, then row) until space returns
                insert_snapshot(con, jid, meta, self.store.save_snapshot_arrays(jid, k, arrays))

            self.store.write(op, jobs=[jid])
        else:
            self.store.write(lambda con: insert_snapshot(con, jid, meta, rel))
        key = f"snapshot:{k}"
        if key not in run.keys:
            run.keys.add(key)
            run.pending_snapshot = (key, meta_json)  # newest wins; flushed when due

    def _checkpoint(self, run: RunState, blob: bytes) -> None:
        jid, t = run.job_id, run.last_t
        old = run.checkpoint_file
        rel = checkpoint_path(jid)
        path = self.store.file(rel)

        def op(con):
            write_file_atomic(path, blob)
            update_job(con, jid, checkpoint_file=rel, checkpoint_at=time.time(), checkpoint_t=t)

        fut = self.store.write(op, jobs=[jid], barrier=True)
        run.checkpoint_file, run.checkpoint_t = rel, t
        if old:
            old_path = self.store.file(old)
            fut.add_done_callback(lambda f: f.exception() is None and
                                  old_path.unlink(missing_ok=True))

    def _requeue(self, run: RunState, message: str) -> str:
        jid = run.job_id

        def op(con):
            update_job(con, jid, message=message)
            status_event(con, jid, "queued", message=message, attempts=run.attempt)

        def queued(f) -> None:
            if f.exception() is None:
                threading.Thread(target=self.on_requeued, name="foamlab-requeue",
                                 daemon=True).start()

        self.store.write(op, jobs=[jid]).add_done_callback(queued)
        return "queued"

    def end(self, run: RunState, error: str | None, crashed: bool = False) -> str:
        """The worker's ``("end", error)``: the job's final status, summary and provenance
        are stored (and its checkpoint removed). ``crashed``: the worker process died; the
        job is queued again while it has attempts left. Returns the status."""
        jid = run.job_id
        self._flush_snapshot(run, force=True)
        if run.interrupt is not None or crashed:
            job = self.store.job(jid) or {}
            if not job.get("cancel_requested"):
                where = (f"from its checkpoint at t = {run.checkpoint_t:g}"
                         if run.checkpoint_file and run.kind.restart == "checkpoint"
                         else "from the start")
                if run.interrupt is not None:
                    return self._requeue(run, f"paused: {run.interrupt}; resumes {where} "
                                              "when the store can write again")
                if run.attempt < self.settings.max_attempts:
                    return self._requeue(run, f"{error}; attempt {run.attempt + 1} of "
                                              f"{self.settings.max_attempts} resumes {where}")
                error = (f"{error}; gave up after {run.attempt} attempts "
                         f"(max_attempts {self.settings.max_attempts})")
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
        self.store.write(lambda con: finish_job(con, jid, status, summary, prov), jobs=[jid])
        if run.checkpoint_file and status in TERMINAL:
            ck = self.store.file(run.checkpoint_file)
            self.store.write(lambda con: update_job(con, jid, checkpoint_file=None)
                             ).add_done_callback(lambda f: ck.unlink(missing_ok=True))
        return status

    def _provenance(self, jid: str, summary: dict, run: RunState) -> dict:
        job = self.store.job(jid) or {}
        engine = summary.get("provenance") or {}
        now = time.time()
        started = job.get("started_at") or run.t_dispatch
        return {
            **engine,
            "scene_name": job.get("name"), "seed": job.get("seed"),
            "service": {"foamlab_service": engine.get("foamlab"), **self.service},
            "timings": {"created_at": job.get("created_at"), "started_at": started,
                        "finished_at": now, "queued_s": started - job.get("created_at", now),
                        "run_s": now - started, "engine_wall_s": summary.get("wall_s"),
                        "attempts": run.attempt},
        }
