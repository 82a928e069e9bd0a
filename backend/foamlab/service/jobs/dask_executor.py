"""The Dask executor: each job runs in a worker of a Dask ``distributed`` cluster
(``foamlab serve --executor dask --scheduler tcp://HOST:PORT``; docs/distributed.md).

What runs where
    The lab submits :func:`run_on_dask` (one task per job attempt, ``retries=0``) with the
    job's :class:`~.worker.Task`; on the worker it calls :func:`~.worker.run_task`. Its
    messages travel back over Dask, not a shared filesystem: they are pickled in batches
    (every ``flush_every`` s, and at once after a checkpoint and at the end) and put on a
    ``distributed.Queue`` named after the task's key; one thread here per running job takes
    them off in order and hands them to the same sink as local jobs', so they are persisted
    identically. The first message says which worker took the task (``("worker", "dask",
    "ADDRESS (name NAME, pid PID)")``).

Keys and stopping
    A task's key is ``foamlab-<job id>-<attempt>-<move>``: deterministic per job attempt (a
    worker retire moves a job within one attempt, see below). The task polls, through
    ``should_stop`` (at most every ``poll_every`` s), a ``distributed.Event``
    ``foamlab-stop-<key>`` that the lab sets to cancel it, and whether the scheduler still
    wants it: a task whose future the lab cancelled, or whose lab is gone (its client
    disconnected), stops at its next poll, so no orphan keeps computing. A task still
    waiting in Dask's queue is cancelled with ``future.cancel()``.

Capacity
    :meth:`DaskExecutor.idle` is the scheduler's thread count (the sum of its workers'
    ``nthreads``, each a slot for one job) minus the jobs this lab runs there; ``submit``
    returns False when that is zero, so the lab's own queue keeps the rest: Dask never holds
    more of the lab's jobs than it has slots, and workers may come and go (``adapt``, batch
    jobs ending) without the queue depending on them.

Failures: the lab decides, not Dask
    A worker that dies mid-task (killed, out of memory, walltime) would make the scheduler
    run the task again elsewhere and, after ``distributed.scheduler.allowed-failures``,
    blame it with ``KilledWorker``. The lab does not let it: when the task's worker leaves
    the scheduler, when a second ``started`` message shows that Dask ran the task again, or
    when the future errs, the lab sets the task's stop event and cancels its future (a rerun
    stops at its first poll) and ends the attempt with ``("end", why,
    "crashed")``: the manager queues the job again to resume from its last checkpoint
    (bounded by ``max_attempts``), as after a local worker's crash.

    A graceful retire (worker ``--lifetime``, ``retire_workers``) is seen by the task (its
    worker's status leaves ``running``): it asks the engine for a checkpoint at once,
    sends it and stops; the lab then submits the job again from that checkpoint within the
    same attempt (key ``…-<move+1>``), without counting a failure. Frames the retiring run
    makes after its checkpoint are not sent (the resumed run makes them again, bit for bit).
    If the worker is gone before the checkpoint arrives, this is a crash as above.

Lab restart
    Cancel-and-resume: when the lab stops or dies, its Dask client disconnects and the
    scheduler releases the lab's tasks; each stops at its next poll. The restarted lab
    queues the jobs left running again (as it does for local workers) and they resume from
    their last stored checkpoint as the next attempt, whose key and queue differ from the
    old task's, so an old task that has not stopped yet can write nothing the lab
    reads. Nothing is lost (the store holds everything up to the checkpoint, and the resumed
    run makes the rest again bit-identically, its already stored frames skipped by key) and
    nothing is duplicated. Re-attaching to the running task instead would need the task to
    outlive its client (``fire_and_forget``) and its queue to buffer output on the
    scheduler for as long as the lab is down; the lab does not ask that of a shared
    scheduler.
"""

from __future__ import annotations

import logging
import os
import pickle
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import replace

from .worker import Task, limit_threads, run_task

log = logging.getLogger("foamlab.service")

Sink = Callable[[str, tuple], None]

EVENT_PREFIX = "foamlab-stop-"
QUEUE_MAXSIZE = 256  # batches waiting on the scheduler before a task's put blocks
PUT_TIMEOUT = 120.0  # a task whose lab takes none of its messages this long stops
TICK = b"tick"  # put by the lab's monitor to wake a job's reader (never a pickle)


def task_key(job_id: str, attempt: int, move: int = 0) -> str:
    return f"foamlab-{job_id}-{attempt}-{move}"


def stop_event(key: str) -> str:
    """The ``distributed.Event`` the lab sets to stop the task ``key`` (cancel)."""
    return f"{EVENT_PREFIX}{key}"


# -- on the worker -----------------------------------------------------------------------------
class Cadence(float):
    """A checkpoint interval that can be cut short: the engine checks ``elapsed >=
    checkpoint_every`` after each chunk of work; as a ``float`` subclass overriding ``__le__``
    (the reflection of ``>=``), this one is asked first and also says yes once
    :meth:`now` was called (a graceful worker retire), so a checkpoint comes at once."""

    asked: bool

    def __new__(cls, every: float):
        obj = super().__new__(cls, every)
        obj.asked = False
        return obj

    def now(self) -> None:
        self.asked = True

    def __le__(self, elapsed):
        if self.asked:
            self.asked = False
            return True
        return float(self) <= elapsed


def run_on_dask(task: Task, key: str, flush_every: float = 0.2,
                poll_every: float = 0.2) -> str:
    """The task a Dask worker runs for one job attempt (see the module docstring). Returns
    how it ended: ``"ended"``, ``"moved"`` (retired worker; checkpoint sent), ``"stopped"``
    (not the job's current task, or the lab is gone) or ``"lost"`` (messages could not be
    sent)."""
    from distributed import Event, Queue, get_client, get_worker
    from distributed.core import Status

    worker = get_worker()
    client = get_client()
    stop = Event(stop_event(key), client=client)

    def wanted() -> bool:
        """The scheduler still wants this task (not cancelled by the lab, whose client is
        still there)."""
        ts = worker.state.tasks.get(key)
        return ts is not None and ts.state not in ("cancelled", "released", "forgotten")

    if not wanted():
        return "stopped"
    queue = Queue(key, client=client, maxsize=QUEUE_MAXSIZE)
    threads = limit_threads(getattr(task, "threads", 1) or 1)
    cadence = Cadence(task.checkpoint_every)
    st = {"buf": [], "flushed": time.monotonic(), "polled": 0.0, "retiring": False,
          "moved": False, "stop": False, "lost": False}

    def flush() -> None:
        if not st["buf"] or st["lost"]:
            return
        blob = pickle.dumps(st["buf"], protocol=5)
        st["buf"] = []
        st["flushed"] = time.monotonic()
        try:
            queue.put(blob, timeout=PUT_TIMEOUT)
        except Exception as exc:  # noqa: BLE001 - the lab is gone or the worker closing
            log.warning("job %s: messages lost (%s); stopping", task.job_id, exc)
            st["lost"] = st["stop"] = True

    def emit(msg: tuple) -> None:
        if st["moved"]:
            return  # after the retire checkpoint: the resumed run makes these again
        st["buf"].append(msg)
        if msg[0] == "frame" and msg[1] == "checkpoint":
            if st["retiring"]:
                st["moved"] = st["stop"] = True
                st["buf"].append(("moved", f"worker {worker.address} retired"))
            flush()
        elif msg[0] == "end" or time.monotonic() - st["flushed"] >= flush_every:
            flush()

    def should_stop() -> bool:
        if st["stop"]:
            return True
        if worker.status not in (Status.running, Status.paused) and not st["retiring"]:
            st["retiring"] = True  # retiring (lifetime, retire_workers): checkpoint now
            cadence.now()
        now = time.monotonic()
        if now - st["polled"] >= poll_every:
            st["polled"] = now
            if not wanted():
                st["stop"] = True
            else:
                try:
                    st["stop"] = stop.is_set()
                except Exception:  # noqa: BLE001 - the scheduler is unreachable: keep going
                    pass
        return st["stop"]

    emit(("started", {"address": worker.address, "name": str(worker.name),
                      "pid": os.getpid(), "host": socket.gethostname(), **threads}))
    flush()
    try:
        run_task(replace(task, checkpoint_every=cadence), emit, should_stop)
        flush()
    finally:
        try:
            queue.close()
        except Exception:  # noqa: BLE001
            pass
    if st["moved"]:
        return "moved"
    return "lost" if st["lost"] else "stopped" if st["stop"] and not wanted() else "ended"


# -- in the lab --------------------------------------------------------------------------------
class _Run:
    """One job running on the cluster (one task at a time; a retire moves it to another)."""

    def __init__(self, task: Task):
        self.task = task
        self.move = 0
        self.key = task_key(task.job_id, task.attempt)
        self.future = None
        self.queue = None
        self.address: str | None = None  # of the worker running it, once it started
        self.cancel_at: float | None = None
        self.checkpoint: bytes | None = task.resume  # the latest one that came back
        self.done = threading.Event()
        self.thread: threading.Thread | None = None
        self.lost_since: float | None = None  # when its worker was first seen gone


class DaskExecutor:
    """Runs jobs on the Dask cluster whose scheduler is at ``scheduler``; see the module
    docstring. ``connect_timeout``: seconds :meth:`connect` tries before it gives up;
    ``cancel_grace``: seconds a cancelled task gets before the lab ends the job as
    cancelled without it; ``max_moves``: graceful moves of one attempt (worker retires)
    before a further one counts as a crash."""

    name = "dask"

    def __init__(self, scheduler: str, *, connect_timeout: float = 10.0,
                 cancel_grace: float = 1.5, flush_every: float = 0.2, poll_every: float = 0.2,
                 monitor_every: float = 0.5, max_moves: int = 100, lost_grace: float = 3.0):
        self.scheduler = scheduler
        self.connect_timeout = connect_timeout
        self.cancel_grace = cancel_grace
        self.flush_every, self.poll_every = flush_every, poll_every
        self.monitor_every, self.max_moves = monitor_every, max_moves
        self.lost_grace = lost_grace  # a gone worker's last messages may still be on the way
        self.client = None
        self.stopping = False
        self._lock = threading.RLock()
        self._runs: dict[str, _Run] = {}
        self._workers: dict[str, dict] = {}  # running workers: address -> {name, nthreads}
        self._present: set[str] = set()  # every worker the scheduler knows (also retiring)
        self._connected = False
        self.sink: Sink = lambda job_id, msg: None
        self.on_idle: Callable[[], None] = lambda: None
        self._monitor: threading.Thread | None = None

    @classmethod
    def from_settings(cls, settings) -> DaskExecutor:
        if not settings.scheduler:
            raise ValueError("executor 'dask' needs a scheduler address (--scheduler "
                             "tcp://HOST:PORT or FOAMLAB_SCHEDULER)")
        return cls(settings.scheduler, connect_timeout=settings.scheduler_timeout,
                   cancel_grace=max(settings.cancel_grace, 1.5))

    # -- lifecycle ------------------------------------------------------------------------------
    def connect(self) -> None:
        """Connect to the scheduler (bounded by ``connect_timeout``); raises
        :class:`ConnectionError` saying where and why. Idempotent."""
        if self.client is not None:
            return
        from distributed import Client

        try:
            self.client = Client(self.scheduler, timeout=self.connect_timeout,
                                 set_as_default=False)
        except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, bad address
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ConnectionError(f"cannot reach the Dask scheduler at {self.scheduler} "
                                  f"within {self.connect_timeout:g} s: {why}") from None
        self._connected = True
        self._refresh()

    def start(self, sink: Sink, on_idle: Callable[[], None]) -> None:
        self.sink, self.on_idle = sink, on_idle
        self.connect()
        self._monitor = threading.Thread(target=self._watch, name="foamlab-dask-monitor",
                                         daemon=True)
        self._monitor.start()
        if self.idle():
            on_idle()

    def shutdown(self) -> None:
        """Stop reading; the running tasks stop when the client is gone (their jobs stay
        'running' in the store and resume at the next start, as for local workers)."""
        self.stopping = True
        with self._lock:
            runs = list(self._runs.values())
        for run in runs:
            self._retarget(run, "stopped")
            self._tick(run)
        for run in runs:
            if run.thread is not None:
                run.thread.join(timeout=3)
        if self._monitor is not None:
            self._monitor.join(timeout=3)
        if self.client is not None:
            try:
                self.client.close(timeout=5)
            except Exception:  # noqa: BLE001
                pass

    # -- the scheduler's workers ----------------------------------------------------------------
    def _refresh(self) -> bool:
        try:
            info = self.client.scheduler_info(n_workers=-1)
        except Exception:  # noqa: BLE001 - disconnected: keep the last view, mark it
            self._connected = False
            return False
        self._connected = True
        self._present = set(info.get("workers", {}))
        self._workers = {a: {"name": str(w.get("name")), "nthreads": int(w.get("nthreads", 1)),
                             "host": w.get("host")}
                         for a, w in info.get("workers", {}).items()
                         if w.get("status", "running") in ("running", "paused")}
        return True

    def _watch(self) -> None:
        last_idle = self.idle()
        while not self.stopping:
            time.sleep(self.monitor_every)
            if not self._refresh():
                continue
            with self._lock:
                runs = list(self._runs.values())
            now = time.monotonic()
            for run in runs:
                if run.done.is_set():
                    continue
                if run.address is not None and run.address not in self._present \
                        and run.lost_since is None:
                    run.lost_since = now
                overdue = run.cancel_at is not None and now - run.cancel_at > self.cancel_grace
                if overdue or self._lost(run) is not None:
                    self._tick(run)  # its reader checks and ends the attempt
            idle = self.idle()
            if idle > last_idle or (idle and not runs):
                self.on_idle()
            last_idle = idle

    def slots(self) -> int:
        return sum(w["nthreads"] for w in self._workers.values())

    def idle(self) -> int:
        with self._lock:
            return max(0, self.slots() - len(self._runs)) if self._connected else 0

    def info(self) -> dict:
        running: dict[str | None, int] = {}
        with self._lock:
            for r in self._runs.values():
                running[r.address] = running.get(r.address, 0) + 1
        slots = self.slots()
        return {"executor": self.name, "workers": slots, "ready": slots if self._connected else 0,
                "busy": len(self._runs), "pids": [],
                "executor_info": {
                    "scheduler": self.scheduler, "connected": self._connected,
                    "workers": [{"address": a, **w, "running": running.get(a, 0)}
                                for a, w in sorted(self._workers.items())]}}

    # -- jobs -----------------------------------------------------------------------------------
    def submit(self, task: Task) -> bool:
        with self._lock:
            if self.stopping or self.idle() <= 0 or task.job_id in self._runs:
                return False
            run = _Run(task)
            self._runs[task.job_id] = run
        try:
            self._launch(run, task)
        except Exception as exc:  # noqa: BLE001 - the scheduler went away meanwhile
            log.error("job %s: cannot submit to Dask: %s", task.job_id, exc)
            with self._lock:
                self._runs.pop(task.job_id, None)
            return False
        run.thread = threading.Thread(target=self._read, args=(run,), daemon=True,
                                      name=f"foamlab-dask-{task.job_id[:8]}")
        run.thread.start()
        return True

    def _launch(self, run: _Run, task: Task) -> None:
        from distributed import Queue

        run.queue = Queue(run.key, client=self.client, maxsize=QUEUE_MAXSIZE)
        run.address = None
        run.lost_since = None
        run.future = self.client.submit(run_on_dask, task, run.key, self.flush_every,
                                        self.poll_every, key=run.key, retries=0, pure=False)

    def cancel(self, job_id: str) -> None:
        with self._lock:
            run = self._runs.get(job_id)
            if run is None or run.cancel_at is not None:
                return
            run.cancel_at = time.monotonic()
        self._retarget(run, "cancelled")
        if run.address is None:  # not started on a worker: drop it from Dask's queue
            try:
                run.future.cancel()
            except Exception:  # noqa: BLE001
                pass

    def _retarget(self, run: _Run, why: str) -> None:
        """Set the running task's stop event: it stops at its next poll (``why`` is for the
        log)."""
        from distributed import Event

        log.debug("job %s: stopping task %s (%s)", run.task.job_id, run.key, why)
        try:
            Event(stop_event(run.key), client=self.client).set()
        except Exception:  # noqa: BLE001 - the scheduler is gone: the task stops with it
            pass

    def _end(self, run: _Run, msg: tuple) -> None:
        """The attempt is over: forget the task on the scheduler, then tell the manager."""
        from distributed import Event

        run.done.set()
        key = run.key
        for f in (lambda: run.future.cancel(), lambda: run.queue.close(),
                  lambda: Event(stop_event(key), client=self.client).clear()):
            try:
                f()
            except Exception:  # noqa: BLE001
                pass
        with self._lock:
            self._runs.pop(run.task.job_id, None)
        self.sink(run.task.job_id, msg)
        self.on_idle()

    def _read(self, run: _Run) -> None:
        """Take the running job's messages off its queue, in order, to the sink. The get
        blocks (a get with a timeout makes the scheduler log an error each time); the
        monitor puts a ``tick`` on the queue when the reader has something to check: the
        task's future ended or erred, its worker left, a cancel is overdue."""
        jid = run.task.job_id
        while not self.stopping and not run.done.is_set():
            queue = run.queue
            try:
                blob = queue.get()
            except Exception:  # noqa: BLE001 - the client is closing
                if self.stopping:
                    return
                time.sleep(0.2)
                continue
            if self.stopping:
                return
            if queue is not run.queue:
                continue  # a tick for the queue of a task it has moved from
            if blob == TICK:
                if self._check(run):
                    return
                continue
            verdict = self._forward(run, pickle.loads(blob))
            if verdict is not None:
                self._retarget(run, "lost")  # a rerun by Dask stops at its first poll
                if verdict == "moved":
                    if self._move(run):
                        continue
                    verdict = (f"worker {run.address} retired {run.move} times during "
                               "this attempt")
                self._end(run, ("end", verdict, "crashed"))
                return
        log.debug("reader of job %s ends", jid)

    def _check(self, run: _Run) -> bool:
        """After a tick: end the attempt when its task is lost or its cancel is overdue.
        True when it ended."""
        why = self._lost(run)
        if why is not None:
            # what the worker sent before it was lost still counts
            try:
                rest = run.queue.get(batch=True)
            except Exception:  # noqa: BLE001
                rest = []
            for b in rest:
                if b == TICK:
                    continue
                if self._forward(run, pickle.loads(b)) is not None or run.done.is_set():
                    break
            if run.done.is_set():
                return True
            self._retarget(run, "lost")
            self._end(run, ("end", why, "crashed"))
            return True
        if run.cancel_at is not None and time.monotonic() - run.cancel_at > self.cancel_grace:
            log.warning("Dask task of job %s did not stop in time", run.task.job_id)
            self._end(run, ("end", "cancelled: the Dask task did not stop in time (its "
                                   "further output is ignored)"))
            return True
        return False

    def _tick(self, run: _Run) -> None:
        try:
            run.queue.put(TICK, timeout=5)
        except Exception:  # noqa: BLE001
            pass

    def _forward(self, run: _Run, msgs: list, draining: bool = False) -> str | None:
        """Hand ``msgs`` to the sink. Returns None, or why the attempt is over without an
        ``end``: "moved" (retired worker, checkpoint sent) or a crash's reason."""
        jid = run.task.job_id
        for msg in msgs:
            kind = msg[0]
            if kind == "started":
                if run.address is not None:  # Dask ran the task again: its worker was lost
                    return f"Dask worker {run.address} was lost while it ran the job"
                d = msg[1]
                run.address = d["address"]
                self.sink(jid, ("worker", self.name,
                                f"{d['address']} (name {d['name']}, pid {d['pid']}, "
                                f"host {d['host']})"))
            elif kind == "moved":
                return "moved"
            elif kind == "end":
                self._end(run, msg)
                return None
            else:
                if kind == "frame" and msg[1] == "checkpoint":
                    run.checkpoint = msg[2]["blob"]
                self.sink(jid, msg)
        return None

    def _move(self, run: _Run) -> bool:
        """Submit the job again from the checkpoint its retiring worker sent (same attempt)."""
        if run.move >= self.max_moves or self.stopping:
            return False
        from distributed import Event

        old, old_key = run.future, run.key
        log.info("job %s: worker %s retired; moving it (from its checkpoint)", run.task.job_id,
                 run.address)
        try:
            run.queue.close()
            old.cancel()
            Event(stop_event(old_key), client=self.client).clear()
        except Exception:  # noqa: BLE001
            pass
        run.move += 1
        run.key = task_key(run.task.job_id, run.task.attempt, run.move)
        task = replace(run.task, resume=run.checkpoint)
        try:
            self._launch(run, task)
        except Exception as exc:  # noqa: BLE001
            log.error("job %s: cannot move it: %s", run.task.job_id, exc)
            return False
        return True

    def _lost(self, run: _Run) -> str | None:
        """Why the running task can no longer end by itself, or None."""
        st = run.future.status
        if st == "error":
            try:
                exc = run.future.exception(timeout=1)
            except Exception as e:  # noqa: BLE001
                exc = e
            return f"Dask task failed: {type(exc).__name__}: {exc}"
        if st == "cancelled":
            return "Dask lost the task (scheduler restarted, or the task was cancelled)"
        if st == "finished":
            # it returned without an 'end' (a message could not be sent): wait for a last one
            return "the Dask task ended without reporting its end (messages lost)"
        if run.lost_since is not None and time.monotonic() - run.lost_since > self.lost_grace:
            return f"Dask worker {run.address} died or left while it ran the job"
        return None
