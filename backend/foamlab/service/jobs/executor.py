"""Executors run :class:`~foamlab.service.jobs.worker.Task` objects somewhere else than the web
process and hand their messages back, in order, to a sink.

The interface is small on purpose, so a Dask executor (parameter sweeps on a cluster) can be
added without touching the routes or the store::

    class Executor(Protocol):
        name: str                            # shown in /api/health and in provenance
        def start(self, sink, on_idle): ...  # sink(job_id, message), in order per job;
                                             # on_idle() whenever a worker becomes free
        def submit(self, task) -> bool: ...  # False: no free worker now (try later)
        def cancel(self, job_id): ...        # stop within cancel_grace seconds
        def idle(self) -> int: ...           # ready workers without a task
        def free_threads(self) -> int: ...   # thread slots not held by running tasks
        def info(self) -> dict: ...          # executor, workers, ready, busy, pids,
                                             # threads_total, threads_busy (health)
        def shutdown(self): ...

Messages are those of :func:`~foamlab.service.jobs.worker.run_task`, preceded by one
``("worker", executor_name, worker_text)`` saying which worker took the task (stored in the
job's ``executor`` and ``worker`` columns); every submitted task ends
with one ``("end", error)`` message, also when its worker died or was killed on cancel; when
the worker process died on its own (killed by the OS, a crash) it is
``("end", error, "crashed")``, and the manager queues the job again (a bounded retry from its
last checkpoint).
:class:`~.dask_executor.DaskExecutor` (``--executor dask``) runs ``run_task`` on a Dask
cluster: ``emit`` publishes to a ``distributed.Queue`` per task and ``should_stop`` reads a
``distributed.Event`` per task; the checkpoint frames come back the same way, so the
server keeps them and can resume anywhere.

:class:`LocalProcessExecutor`: ``workers`` long-lived processes (``spawn``ed: the web process
has threads), each warm (numba cache loaded once), each with a duplex pipe and one thread
here that feeds it tasks and forwards its messages. Cancellation is cooperative (a ``cancel``
message, polled by the engine every ~0.25 s); if a worker has not ended its task after
``cancel_grace`` seconds (e.g. inside a long G* solve), its process is killed and replaced.

Threads: a task holds ``task.threads`` thread slots (its scene's ``resources.threads``) while
it runs, and the executor never runs more threads than ``threads`` (default: the cores) in
total: :meth:`LocalProcessExecutor.submit` refuses a task whose slots are not free (the
manager keeps it queued, first in line, until enough are), and the worker processes are
started with ``NUMBA_NUM_THREADS`` = ``threads`` so each can run any admissible task.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import queue
import threading
import time
from collections.abc import Callable
from typing import Protocol

from .worker import Task, process_main

log = logging.getLogger("foamlab.service")

Sink = Callable[[str, tuple], None]


class Executor(Protocol):
    """Runs tasks elsewhere and hands back their messages (see the module docstring)."""

    name: str

    def start(self, sink: Sink, on_idle: Callable[[], None]) -> None: ...
    def submit(self, task: Task) -> bool: ...
    def cancel(self, job_id: str) -> None: ...
    def idle(self) -> int: ...
    def info(self) -> dict: ...
    def shutdown(self) -> None: ...


class _Slot:
    """One worker process and the thread that drives it."""

    def __init__(self, ex: LocalProcessExecutor, index: int):
        self.ex, self.index = ex, index
        self.proc = None
        self.conn = None
        self.ready = False
        self.job_id: str | None = None
        self.threads = 0  # thread slots held by the task it runs
        self.cancel_at: float | None = None
        self.tasks: queue.Queue[Task | None] = queue.Queue(maxsize=1)
        self.info: dict = {}
        self.thread = threading.Thread(target=self._run, name=f"foamlab-slot-{index}",
                                       daemon=True)

    # process lifecycle
    def _spawn(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        p = ctx.Process(target=process_main, args=(child, os.getpid(), self.ex.warm),
                        name=f"foamlab-worker-{self.index}", daemon=True)
        p.start()
        child.close()
        self.proc, self.conn = p, parent
        while not self.ex.stopping:
            if parent.poll(0.2):
                try:
                    msg = parent.recv()
                except (EOFError, OSError):
                    break
                if msg[0] == "ready":
                    self.info = msg[1]
                    self.ready = True
                    log.info("worker %d ready (pid %s, warm-up %s s)", self.index,
                             self.info.get("pid"), self.info.get("warm_s"))
                    return
            elif not p.is_alive():
                break
        if not self.ex.stopping:
            raise RuntimeError(f"worker {self.index} did not start (exit {p.exitcode})")

    def _kill(self) -> None:
        self.ready = False
        if self.proc is not None and self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5)
        if self.conn is not None:
            self.conn.close()
        self.proc = self.conn = None

    def _run(self) -> None:
        failures = 0
        while not self.ex.stopping:
            if self.proc is None:
                try:
                    self._spawn()
                    failures = 0
                except Exception as exc:  # noqa: BLE001
                    failures += 1
                    log.error("worker %d: %s", self.index, exc)
                    self._kill()
                    time.sleep(min(30.0, 0.5 * 2**failures))
                    continue
                self.ex.on_idle()
            task = self.tasks.get()
            if task is None:
                break
            self._drive(task)
            self.job_id, self.cancel_at = None, None
            self.ex.on_idle()
        self._kill()

    def _drive(self, task: Task) -> None:
        sink = self.ex.sink
        sink(task.job_id, ("worker", self.ex.name,
                           f"slot {self.index}, pid {self.info.get('pid')}"))
        try:
            self.conn.send(task)
        except OSError as exc:
            self._kill()
            sink(task.job_id, ("end", f"worker lost before start: {exc}", "crashed"))
            return
        while True:
            try:
                has = self.conn.poll(0.1)
            except OSError:
                has = False
            if has:
                try:
                    msg = self.conn.recv()
                except (EOFError, OSError):
                    msg = None
                if msg is not None:
                    sink(task.job_id, msg)
                    if msg[0] == "end":
                        return
                    continue
            if self.ex.stopping:
                self._kill()
                return
            if self.cancel_at is not None and \
                    time.monotonic() - self.cancel_at > self.ex.cancel_grace:
                log.warning("worker %d did not stop job %s in time: killed", self.index,
                            task.job_id)
                self._kill()
                sink(task.job_id, ("end", "cancelled: worker stopped by force"))
                return
            if self.proc is None or not self.proc.is_alive():
                code = None if self.proc is None else self.proc.exitcode
                self._kill()
                if self.ex.stopping:
                    return
                sink(task.job_id, ("end", f"worker process died (exit code {code})", "crashed"))
                return


class LocalProcessExecutor:
    """``workers`` warm local processes; see the module docstring."""

    name = "local"

    def __init__(self, workers: int, *, cancel_grace: float = 1.2, warm: bool = True,
                 threads: int | None = None):
        self.workers, self.cancel_grace, self.warm = workers, cancel_grace, warm
        self.threads = int(threads or os.cpu_count() or 1)
        # the workers (spawned: they read the environment at start) may use them all
        os.environ["NUMBA_NUM_THREADS"] = str(self.threads)
        self.stopping = False
        self.slots = [_Slot(self, i) for i in range(workers)]
        self._lock = threading.Lock()
        self.sink: Sink = lambda job_id, msg: None
        self.on_idle: Callable[[], None] = lambda: None

    def start(self, sink: Sink, on_idle: Callable[[], None]) -> None:
        self.sink, self.on_idle = sink, on_idle
        for s in self.slots:
            s.thread.start()

    def _threads_busy(self) -> int:
        return sum(s.threads for s in self.slots if s.job_id is not None)

    def free_threads(self) -> int:
        with self._lock:
            return self.threads - self._threads_busy()

    def submit(self, task: Task) -> bool:
        with self._lock:
            if self._threads_busy() + task.threads > self.threads:
                return False
            for s in self.slots:
                if s.ready and s.job_id is None:
                    s.job_id, s.cancel_at = task.job_id, None
                    s.threads = task.threads
                    s.tasks.put(task)
                    return True
        return False

    def cancel(self, job_id: str) -> None:
        with self._lock:
            for s in self.slots:
                if s.job_id == job_id and s.cancel_at is None:
                    s.cancel_at = time.monotonic()
                    try:
                        s.conn.send("cancel")
                    except (OSError, AttributeError):
                        pass

    def idle(self) -> int:
        return sum(1 for s in self.slots if s.ready and s.job_id is None)

    def info(self) -> dict:
        return {"executor": self.name, "workers": self.workers,
                "ready": sum(1 for s in self.slots if s.ready),
                "busy": sum(1 for s in self.slots if s.job_id is not None),
                "pids": [s.info.get("pid") for s in self.slots if s.ready],
                "executor_info": {"workers": [{"slot": s.index, "pid": s.info.get("pid"),
                                               "ready": s.ready, "job": s.job_id}
                                              for s in self.slots]},
                "threads_total": self.threads, "threads_busy": self._threads_busy()}

    def shutdown(self) -> None:
        self.stopping = True
        for s in self.slots:
            try:
                s.tasks.put_nowait(None)
            except queue.Full:
                pass
        for s in self.slots:
            if s.thread.is_alive():
                s.thread.join(timeout=5)
            s._kill()


def _dask(settings) -> Executor:
    from .dask_executor import DaskExecutor  # distributed is imported only when asked for

    return DaskExecutor.from_settings(settings)


EXECUTORS: dict[str, Callable[..., Executor]] = {
    "local": lambda settings: LocalProcessExecutor(
        settings.workers, cancel_grace=settings.cancel_grace, warm=settings.warm_up,
        threads=getattr(settings, "threads", None)),
    "dask": _dask,
}


def make_executor(settings) -> Executor:
    """The executor ``settings.executor`` names (a key of :data:`EXECUTORS`)."""
    factory = EXECUTORS.get(settings.executor)
    if factory is None:
        raise ValueError(f"unknown executor {settings.executor!r} (known: "
                         f"{', '.join(EXECUTORS)})")
    return factory(settings)
