"""The job manager: the queue (submit, cancel, delete; sweeps: many run jobs queued, cancelled
and deleted as one), dispatch to the executor, recovery
after a crash, and the wake-ups of live streams.

While the store cannot write (a full disk, :meth:`~..store.db.Database.state`), new work is
refused (:class:`~..store.StoreUnavailable`: HTTP 507) and no queued job is started; running
jobs go on (their writes are kept and retried) for ``disk_full_grace`` seconds, then are
stopped and queued again, to resume from their last checkpoint once the store writes again.
A watcher thread does this and dispatches again when the store recovers.
What a running job's worker sends is written by the :class:`~.recorder.Recorder`; every row
and file goes through the store (:mod:`..store`).
"""

from __future__ import annotations

import asyncio
import json
import logging
import shutil
import threading
import time
from importlib import metadata

from foamlab.scene import Scene

from ..core.config import Settings
from ..store import TERMINAL, Store, StoreUnavailable
from ..store.repo import (
    delete_sweep_rows,
    fail_job,
    finish_job,
    insert_event,
    insert_job,
    insert_sweep,
    insert_sweep_point,
    new_job_id,
    set_runner,
    start_attempt,
    status_event,
    update_job,
)
from .executor import Executor, make_executor
from .kinds import KINDS, kind_of
from .recorder import Recorder, RunState
from .worker import Task, scene_threads

log = logging.getLogger("foamlab.service")

SERVICE_PACKAGES = ("fastapi", "starlette", "uvicorn", "sse-starlette", "pydantic",
                    "pydantic-settings", "httpx")


class QueueFull(Exception):
    pass


class NotCancellable(Exception):
    pass


class TooManyThreads(ValueError):
    """A scene's ``resources.threads`` above the lab's thread budget (HTTP 422)."""

    def __init__(self, budget: int, asked: int):
        self.budget, self.asked = budget, asked
        super().__init__(f"at most {budget} (the lab's thread budget: workers share "
                         f"{budget} cores); got {asked}")

    def errors(self) -> list[dict]:
        return [{"field": "resources.threads", "msg": str(self)}]


class NotDeletable(Exception):
    pass


def sweep_key(sweep_id: str) -> str:
    """The wake-up key of a sweep's event stream (woken by a commit touching any of its
    jobs)."""
    return f"sweep:{sweep_id}"


def _version(pkg: str) -> str | None:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return None


class Wakeups:
    """Wakes the event streams of jobs whose rows a commit touched (the store's ``on_commit``
    runs on the writer thread; the streams wait on the app's event loop)."""

    def __init__(self):
        self.loop: asyncio.AbstractEventLoop | None = None
        self._waiters: dict[str, asyncio.Event] = {}
        self.groups: dict[str, str] = {}  # job id -> the key of its sweep's stream

    def committed(self, job_ids: set[str]) -> None:
        groups = {self.groups[j] for j in job_ids if j in self.groups}
        self._committed(job_ids | groups if groups else job_ids)

    def _committed(self, job_ids: set[str]) -> None:
        if self.loop is not None and not self.loop.is_closed():
            try:
                self.loop.call_soon_threadsafe(self._wake, job_ids)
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


class JobManager:
    def __init__(self, settings: Settings, executor: Executor | None = None):
        self.settings = settings
        self.wakeups = Wakeups()
        self.store = Store(settings.data_dir, on_commit=self.wakeups.committed)
        self.executor = executor or make_executor(settings)
        self.recorder = Recorder(self.store, settings, service={
            **{p: _version(p) for p in SERVICE_PACKAGES},
            "executor": getattr(self.executor, "name", "?")}, on_requeued=self.dispatch)
        self._lock = threading.RLock()
        self._runs: dict[str, RunState] = {}
        self.started_at = time.time()
        self._stop = threading.Event()
        self._watcher: threading.Thread | None = None

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self, loop: asyncio.AbstractEventLoop | None = None) -> None:
        self.wakeups.loop = loop
        self.wakeups.groups.update((j, sweep_key(s)) for j, s in self.store.sweep_memberships())
        self.recover()
        self.store.start()
        self.executor.start(self._sink, self.dispatch)
        self._watcher = threading.Thread(target=self._watch_store, name="foamlab-store-watch",
                                         daemon=True)
        self._watcher.start()

    def stop(self) -> None:
        self._stop.set()
        self.executor.shutdown()
        self.store.close()

    def _watch_store(self) -> None:
        """Pause running jobs when the store has not written for ``disk_full_grace`` s;
        dispatch again when it writes again."""
        was_ok = True
        while not self._stop.wait(0.25):
            st = self.store.state()
            ok = st["state"] == "ok"
            if not ok and st["since"] is not None and \
                    time.time() - st["since"] >= self.settings.disk_full_grace:
                with self._lock:
                    paused = [r for r in self._runs.values() if r.interrupt is None]
                    for run in paused:
                        run.interrupt = st["message"] or st["state"]
                for run in paused:
                    log.warning("job %s paused: %s", run.job_id, run.interrupt)
                    self.executor.cancel(run.job_id)
            if ok and not was_ok:
                self.dispatch()
            was_ok = ok

    def recover(self) -> None:
        """Jobs left 'running' by a dead server go back to the queue (to resume from their
        last checkpoint, or from the start, as their kind's ``restart`` says) — or fail with
        the reason."""
        for job in self.store.interrupted():
            jid, attempts = job["id"], job["attempts"]
            if attempts >= self.settings.max_attempts:
                reason = (f"interrupted {attempts} times (server stopped while it ran); "
                          "giving up")
                self.store.call(lambda con, j=jid, r=reason: fail_job(con, j, r))
                continue
            kind = kind_of(job)
            if kind.restart == "start":
                msg = (f"server restarted: the {kind.noun} runs again from the start (rows "
                       "already stored are kept; the rerun's are not added twice)")
            elif job["checkpoint_file"]:
                msg = f"server restarted: resuming from checkpoint at t = {job['checkpoint_t']:g}"
            else:
                msg = "server restarted before a checkpoint: running again from the start"
            self.store.call(lambda con, j=jid, m=msg: status_event(con, j, "queued", message=m),
                            jobs=[jid])

    def waiter(self, job_id: str) -> asyncio.Event:
        return self.wakeups.waiter(job_id)

    # -- submit / cancel ----------------------------------------------------------------------
    def thread_budget(self) -> int | None:
        """The most threads one job may ask for (the executor's total), None if unbounded."""
        total = self.executor.info().get("threads_total")
        return int(total) if total is not None else None

    def submit(self, scene: Scene, *, kind: str = "run", params: dict | None = None) -> dict:
        """Queue a job of ``kind`` (a key of :data:`.kinds.KINDS`: a scene run, or an accuracy
        study of the scene with ``params`` tols, dts, ref_tol, epsilons, prepare). A scene
        asking for more threads than the executor has raises :class:`TooManyThreads`."""
        if kind not in KINDS:
            raise ValueError(f"unknown job kind {kind!r}")
        budget = self.thread_budget()
        if budget is not None and scene.resources.threads > budget:
            raise TooManyThreads(budget, scene.resources.threads)
        self.check_space()
        with self._lock:
            if (self.store.count("queued") - self.store.count_queued_points()
                    >= self.settings.max_queued):
                raise QueueFull(f"{self.settings.max_queued} jobs are already queued; "
                                "try again when some have run")
            jid = new_job_id()

            def op(con):
                insert_job(con, jid, scene, kind=kind, params=params)
                insert_event(con, jid, "status", json.dumps({"status": "queued"}))

            self.store.call(op, jobs=[jid])
        self.dispatch()
        return self.store.job(jid)

    # -- sweeps: ordinary run jobs grouped under one record -------------------------------------
    def submit_sweep(self, base: dict, grid: dict, points: list) -> str:
        """Queue a sweep: ``points`` are ``(Point, Scene)`` pairs of
        :func:`foamlab.studies.sweep.expand_scenes` (every scene already validated). The sweep
        row, one job of kind 'run' per point and their 'queued' events are one transaction,
        so a crash leaves all of them or none. Sweep points do not count against
        ``max_queued``; at most ``max_points_limit()`` of them wait at once (else
        :class:`QueueFull`). Returns the sweep's id."""
        from foamlab.studies.sweep import max_points_limit

        self.check_space()
        limit = max_points_limit()
        with self._lock:
            waiting = self.store.count_queued_points()
            if waiting + len(points) > limit:
                raise QueueFull(f"{waiting} sweep points are queued and this sweep has "
                                f"{len(points)}; at most {limit} wait at once "
                                "(FOAMLAB_MAX_SWEEP_POINTS): try again when some have run")
            sid = new_job_id()
            jids = [new_job_id() for _ in points]
            fields = list(points[0][0].values) if points else []
            queued = json.dumps({"status": "queued"})

            def op(con):
                insert_sweep(con, sid, name=str(base.get("name", "sweep"))[:200], base=base,
                             grid=grid, fields=fields, points=len(points))
                for jid, (p, scene) in zip(jids, points, strict=True):
                    insert_job(con, jid, scene)
                    insert_sweep_point(con, sid, p.index, jid, p.label, p.values)
                    insert_event(con, jid, "status", queued)

            self.wakeups.groups.update((j, sweep_key(sid)) for j in jids)
            self.store.call(op, jobs=jids)
        self.dispatch()
        return sid

    def cancel_sweep(self, sweep_id: str) -> None:
        """Cancel every queued and running job of the sweep (queued ones at once, in one
        transaction; running ones as :meth:`cancel` does). Raises :class:`NotCancellable`
        when none is left to cancel, KeyError for an unknown sweep."""
        with self._lock:  # no dispatch starts one of them meanwhile
            if self.store.sweep(sweep_id) is None:
                raise KeyError(sweep_id)
            pts = [p for p in self.store.sweep_points(sweep_id) if p["status"] not in TERMINAL]
            if not pts:
                raise NotCancellable(f"sweep {sweep_id} has no queued or running job")
            running = [p["job_id"] for p in pts if p["job_id"] in self._runs]
            queued = [p["job_id"] for p in pts if p["job_id"] not in self._runs]
            note = {"ok": False, "stop_reason": "cancelled",
                    "message": "cancelled while queued (sweep cancelled)"}

            def op(con):
                for jid in queued:
                    finish_job(con, jid, "cancelled", note)
                for jid in running:
                    update_job(con, jid, cancel_requested=1)

            self.store.call(op, jobs=queued + running)
            for jid in running:
                self.executor.cancel(jid)

    def delete_sweep(self, sweep_id: str) -> None:
        """Remove a sweep whose jobs have all ended: its rows, its jobs' rows and files.
        Raises :class:`NotDeletable` while one is queued or running (cancel it first)."""
        with self._lock:
            if self.store.sweep(sweep_id) is None:
                raise KeyError(sweep_id)
            pts = self.store.sweep_points(sweep_id)
            busy = [p for p in pts if p["status"] not in TERMINAL or p["job_id"] in self._runs]
            if busy:
                raise NotDeletable(f"sweep {sweep_id} has {len(busy)} queued or running jobs: "
                                   "cancel it first")
            jids = self.store.call(lambda con: delete_sweep_rows(con, sweep_id),
                                   jobs=[p["job_id"] for p in pts])
        for jid in jids:
            shutil.rmtree(self.store.job_dir(jid), ignore_errors=True)
        self.wakeups.committed(set(jids))  # streams that follow them see them gone and end
        self.wakeups._committed({sweep_key(sweep_id)})
        for jid in jids:
            self.wakeups.groups.pop(jid, None)

    def check_space(self) -> None:
        """Raise :class:`StoreUnavailable` while the store cannot write or the data folder's
        filesystem has less than ``min_free_bytes`` free (new work would fill it)."""
        self.store.raise_unless_writable()
        free = self.store.free_bytes()
        if free is not None and free < self.settings.min_free_bytes:
            raise StoreUnavailable(
                f"the disk of the data folder is nearly full ({free / 2**20:.1f} MiB free, "
                f"min_free_bytes {self.settings.min_free_bytes / 2**20:.1f} MiB); free "
                "some space and try again")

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
                self.store.call(lambda con: finish_job(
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
        self.wakeups.committed({job_id})

    # -- dispatch -------------------------------------------------------------------------------
    def dispatch(self) -> None:
        """Give queued jobs (oldest first) to idle workers (none while the store cannot
        write: a started job could not record anything)."""
        if not self.store.writable():
            return
        with self._lock:
            while self.executor.idle() > 0:
                rows = self.store.queued(len(self._runs) + 8)
                rows = [r for r in rows if r["id"] not in self._runs]
                if not rows:
                    return
                job = rows[0]
                # the oldest job first: it waits (and the ones behind it) until the thread
                # slots it asks for are free, so a many-thread job is not starved
                free = getattr(self.executor, "free_threads", None)
                if free is not None and scene_threads(json.loads(job["scene"])) > free():
                    return
                if not self._start(job):
                    return

    def _start(self, job) -> bool:
        jid = job["id"]
        resume = None
        if job["checkpoint_file"]:
            try:
                resume = self.store.file(job["checkpoint_file"]).read_bytes()
            except OSError as exc:
                reason = f"cannot resume: checkpoint unreadable ({exc.strerror})"
                self.store.call(lambda con: fail_job(con, jid, reason), jobs=[jid])
                return True
        keys = self.store.keys(jid) if job["attempts"] else set()
        attempt = job["attempts"] + 1
        task = Task(job_id=jid, scene=json.loads(job["scene"]), resume=resume,
                    checkpoint_every=self.settings.checkpoint_every, attempt=attempt,
                    kind=job["kind"],
                    params=json.loads(job["params"]) if job["params"] else None)
        task.threads = scene_threads(task.scene)
        run = RunState(jid, kind_of(job), job["dim"], keys, attempt,
                       checkpoint_file=job["checkpoint_file"],
                       checkpoint_t=job.get("checkpoint_t") or 0.0)
        self._runs[jid] = run
        # the 'running' event is queued before any frame of the worker can be
        self.store.call(lambda con: start_attempt(con, jid, attempt, resume is not None),
                        jobs=[jid])
        if not self.executor.submit(task):  # pragma: no cover - idle() said a worker was free
            del self._runs[jid]
            self.store.call(lambda con: status_event(con, jid, "queued"), jobs=[jid])
            return False
        return True

    # -- worker messages -> recorder -------------------------------------------------------------
    def _sink(self, job_id: str, msg: tuple) -> None:
        run = self._runs.get(job_id)
        if run is None:  # pragma: no cover - a message for a job we no longer track
            return
        try:
            if msg[0] == "frame":
                self.recorder.frame(run, msg[1], msg[2])
            elif msg[0] == "worker":  # ("worker", executor name, worker): who runs it
                self.store.write(lambda con: set_runner(con, job_id, msg[1], msg[2]),
                                 jobs=[job_id])
            elif msg[0] == "end":
                # under the lock: a requeued job is dispatched only once it is off _runs
                with self._lock:
                    try:
                        self.recorder.end(run, msg[1], crashed=msg[2:] == ("crashed",))
                    finally:
                        self._runs.pop(job_id, None)
        except Exception:  # pragma: no cover - keep the slot alive; record the failure
            log.exception("job %s: handling %s failed", job_id, msg[0])

    # -- reads -----------------------------------------------------------------------------------
    def health(self) -> dict:
        """``status`` 'ok', or 'degraded' while the store cannot write (``store`` says why,
        with the free space)."""
        store = self.store.state()
        store["min_free_bytes"] = self.settings.min_free_bytes
        low = store["free_bytes"] is not None and store["free_bytes"] < self.settings.min_free_bytes
        return {"status": "ok" if store["state"] == "ok" and not low else "degraded",
                "uptime_s": time.time() - self.started_at,
                "queued": self.store.count("queued"), "running": len(self._runs),
                "store": store, **self.executor.info()}
