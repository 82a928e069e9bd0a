"""The database of a data folder: SQLite in WAL mode, one writer thread, per-thread readers.

Tables
- ``jobs``: one row per job (scene, status, timestamps, error text, summary, provenance,
  latest checkpoint file, the executor and worker of its latest attempt).
- ``events``: the event log that ``/events`` streams, in id order (``id`` is the SSE id).
  ``key`` names an event that a resumed run regenerates (``series:12``, ``gstar:0``,
  ``snapshot:3``, ``stage:2``, ``done``); ``UNIQUE(job_id, key)`` keeps each once.
- ``sweeps`` and ``sweep_points``: a sweep (its base scene, grid, fields) and its points (index,
  label, grid values, the id of the point's ordinary job); see :data:`SWEEP_SCHEMA`.
- ``imports``: the SHA-256 of each imported archive and the job it became, so that the same
  file imported again returns that job instead of a second copy.
- ``snapshots``: every snapshot the engine produced (the log streams a throttled subset);
  the arrays live in files beside the database (:mod:`.repo` names them).

All writes go through :meth:`Database.write` to one thread that batches them into
transactions; after a commit it calls ``on_commit(job_ids)`` so live streams wake up. Reads use
per-thread connections (WAL lets them run beside the writer). A committed transaction survives
the process being killed (WAL pages are in the OS before ``commit`` returns);
``synchronous=NORMAL`` trades only power-loss durability of the last commits for speed.
What the rows mean, and every SQL statement on them, is :mod:`.repo`'s.

Failures. A write that fails for want of space or a transient I/O error (SQLite's "database
or disk is full", ``OSError`` ENOSPC/EDQUOT/EIO from a file an op writes, "database is
locked") rolls its transaction back and is retried, with a growing pause (up to
:data:`RETRY_MAX_S`), until it commits: nothing is dropped and nothing committed is lost, and
the store recovers by itself when space returns. Meanwhile :meth:`Database.state` says so
(``disk_full`` or ``error``, with the message and the free space), and :meth:`Database.call`
refuses new waiting writes with :class:`StoreUnavailable` instead of hanging. Any other
error of an op is handed to its caller; the writer thread never dies of one. At open,
:func:`check_database` refuses an empty, unreadable or damaged database file
(:class:`StoreDamaged`) rather than starting an empty lab over it.
"""

from __future__ import annotations

import errno
import fcntl
import logging
import os
import queue
import shutil
import sqlite3
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path

log = logging.getLogger("foamlab.service")

SCHEMA_VERSION = 3
RETRY_MIN_S = 0.2  # first pause before a failed write is retried
RETRY_MAX_S = 2.0  # longest pause between retries (so recovery is seen within ~2 s)
RETRY_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EAGAIN}


class StoreUnavailable(RuntimeError):
    """The store cannot write now (disk full, I/O error): try again later (HTTP 507/503)."""

    def __init__(self, message: str, state: str = "disk_full"):
        super().__init__(message)
        self.state = state


class StoreClosed(StoreUnavailable):
    """A write after :meth:`Database.close` began (the lab is shutting down)."""

    def __init__(self, path: Path):
        super().__init__(f"the store of {path.parent} is closed (the lab is shutting down)",
                         "closed")


class StoreDamaged(RuntimeError):
    """The database file is empty, not a database, or fails SQLite's integrity check."""


def retryable(exc: BaseException) -> str | None:
    """``'disk_full'`` or ``'error'`` for a failure worth retrying (no space, a transient
    I/O error, a lock), None for one that is the op's own (a bad statement, a bug)."""
    if isinstance(exc, sqlite3.OperationalError):
        text = str(exc).lower()
        if "full" in text:
            return "disk_full"
        if "disk i/o" in text or "locked" in text or "busy" in text:
            return "error"
        return None
    if isinstance(exc, OSError) and exc.errno in RETRY_ERRNOS:
        return "disk_full" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else "error"
    return None


def check_database(path: Path) -> None:
    """Refuse a database file that is empty, not SQLite, or damaged (``PRAGMA quick_check``),
    and a missing one beside job folders: each would otherwise start an empty lab over lost
    data. Raises :class:`StoreDamaged` with what is wrong and what to do."""
    path = Path(path)
    fix = (f"restore {path.name} from a backup, or move the data folder away to start an "
           "empty lab")
    if not path.exists():
        jobs = path.parent / "jobs"
        if jobs.is_dir() and any(jobs.iterdir()):
            raise StoreDamaged(f"{path} is missing but {jobs} holds job folders; {fix}")
        return
    if path.stat().st_size == 0:
        raise StoreDamaged(f"{path} is empty (0 bytes); {fix}")
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30)
        try:
            rows = con.execute("PRAGMA quick_check").fetchall()
            names = {r[0] for r in con.execute(
                "SELECT name FROM sqlite_master WHERE type='table'")}
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        raise StoreDamaged(f"{path} cannot be read as a database ({exc}); {fix}") from None
    problems = [r[0] for r in rows if r[0] != "ok"]
    if problems:
        raise StoreDamaged(f"{path} is damaged (integrity check: "
                           f"{'; '.join(problems[:3])}); {fix}")
    if "jobs" not in names:
        raise StoreDamaged(f"{path} is not a foamlab database (no jobs table); {fix}")
# columns added after schema 1 (ALTER TABLE ... ADD COLUMN on an older database)
MIGRATIONS = {2: [("jobs", "kind", "TEXT NOT NULL DEFAULT 'run'"), ("jobs", "params", "TEXT")]}
# schema 3: which executor and which of its workers ran the job (its latest attempt)
MIGRATIONS[3] = [("jobs", "executor", "TEXT"), ("jobs", "worker", "TEXT")]

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    seq INTEGER NOT NULL,
    status TEXT NOT NULL,
    name TEXT NOT NULL,
    seed INTEGER NOT NULL,
    n INTEGER NOT NULL,
    dim INTEGER NOT NULL,
    scene TEXT NOT NULL,
    created_at REAL NOT NULL,
    started_at REAL,
    finished_at REAL,
    progress REAL NOT NULL DEFAULT 0,
    error TEXT,
    message TEXT,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    attempts INTEGER NOT NULL DEFAULT 0,
    summary TEXT,
    provenance TEXT,
    checkpoint_file TEXT,
    checkpoint_at REAL,
    checkpoint_t REAL,
    origin TEXT NOT NULL DEFAULT 'submitted',
    kind TEXT NOT NULL DEFAULT 'run',
    params TEXT,
    executor TEXT,
    worker TEXT
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs(status, seq);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id TEXT NOT NULL,
    kind TEXT NOT NULL,
    key TEXT,
    created_at REAL NOT NULL,
    data TEXT NOT NULL,
    UNIQUE (job_id, key)
);
CREATE INDEX IF NOT EXISTS events_job ON events(job_id, id);
CREATE TABLE IF NOT EXISTS snapshots (
    job_id TEXT NOT NULL,
    k INTEGER NOT NULL,
    t REAL NOT NULL,
    t_star REAL NOT NULL,
    n INTEGER NOT NULL,
    file TEXT NOT NULL,
    meta TEXT NOT NULL,
    PRIMARY KEY (job_id, k)
);
"""

# sweeps (a grouping of ordinary jobs; their own tables, so no column of jobs changes and no
# migration is needed: CREATE ... IF NOT EXISTS adds them to a database of any schema)
SWEEP_SCHEMA = """
CREATE TABLE IF NOT EXISTS sweeps (
    id TEXT PRIMARY KEY,
    seq INTEGER NOT NULL,
    name TEXT NOT NULL,
    created_at REAL NOT NULL,
    base TEXT NOT NULL,
    grid TEXT NOT NULL,
    fields TEXT NOT NULL,
    points INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS sweep_points (
    sweep_id TEXT NOT NULL,
    idx INTEGER NOT NULL,
    job_id TEXT NOT NULL UNIQUE,
    label TEXT NOT NULL,
    vals TEXT NOT NULL,
    PRIMARY KEY (sweep_id, idx)
);
CREATE TABLE IF NOT EXISTS imports (
    sha256 TEXT PRIMARY KEY,
    job_id TEXT NOT NULL
);
"""

TERMINAL = ("completed", "failed", "cancelled")
JOB_COLUMNS = ("id", "seq", "status", "name", "seed", "n", "dim", "scene", "created_at",
               "started_at", "finished_at", "progress", "error", "message", "cancel_requested",
               "attempts", "summary", "provenance", "checkpoint_file", "checkpoint_at",
               "checkpoint_t", "origin", "kind", "params", "executor", "worker")


def _connect(path: Path) -> sqlite3.Connection:
    con = sqlite3.connect(path, timeout=30, check_same_thread=False, isolation_level=None)
    con.row_factory = sqlite3.Row
    con.execute("PRAGMA busy_timeout=30000")
    return con


class Op:
    """A write: ``fn(con) -> result``; ``barrier`` ops run after a commit of what came before
    (so a file they write never refers to rows that are not yet durable)."""

    __slots__ = ("fn", "future", "barrier", "jobs", "abandoned")

    def __init__(self, fn, jobs: Iterable[str] = (), barrier: bool = False):
        self.fn, self.barrier, self.jobs = fn, barrier, tuple(jobs)
        self.future: Future = Future()
        self.abandoned = False  # its caller gave up before it committed: never apply it


class Database:
    """The data folder's database. ``write(fn)`` queues a write; ``read(sql)`` runs a read."""

    def __init__(self, data_dir: Path, on_commit: Callable[[set[str]], None] | None = None):
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        (self.data_dir / "jobs").mkdir(exist_ok=True)
        self.path = self.data_dir / "foamlab.sqlite3"
        self.on_commit = on_commit
        self._q: queue.Queue[Op | None] = queue.Queue()
        self._local = threading.local()
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()
        # held while a write is handed over (queued, or run inline) and while close() marks
        # the store closed: no write can reach the connection once close() has begun
        self._life = threading.RLock()
        self._closed = False
        self._commit_lock = threading.Lock()
        self._state = "ok"
        self._state_msg: str | None = None
        self._state_since: float | None = None
        self._retries = 0  # failed write attempts retried (since start)
        self._recoveries = 0  # times the store came back after a failure
        self.last_recovery_s: float | None = None  # how long the last failure lasted
        check_database(self.path)
        con = _connect(self.path)
        con.execute("PRAGMA journal_mode=WAL")
        con.executescript(SCHEMA)
        con.executescript(SWEEP_SCHEMA)
        row = con.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
        if row is None:
            con.execute("INSERT INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),))
        elif int(row[0]) > SCHEMA_VERSION:
            raise RuntimeError(f"{self.path}: schema {row[0]}, this foamlab reads "
                               f"{SCHEMA_VERSION} and older")
        elif int(row[0]) < SCHEMA_VERSION:
            self._migrate(con, int(row[0]))
        con.execute("PRAGMA synchronous=NORMAL")
        self._wcon = con

    @staticmethod
    def _migrate(con: sqlite3.Connection, version: int) -> None:
        """Bring an older database up to :data:`SCHEMA_VERSION` (columns only; old rows
        get the defaults: jobs of schema 1 are all of kind 'run')."""
        con.execute("BEGIN IMMEDIATE")
        for v in range(version + 1, SCHEMA_VERSION + 1):
            for table, column, decl in MIGRATIONS.get(v, []):
                have = {r[1] for r in con.execute(f"PRAGMA table_info({table})")}
                if column not in have:
                    con.execute(f"ALTER TABLE {table} ADD COLUMN {column} {decl}")
        con.execute("UPDATE meta SET value=? WHERE key='schema'", (str(SCHEMA_VERSION),))
        con.execute("COMMIT")

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._writer, name="foamlab-store-writer",
                                        daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the writer (after the writes queued so far) and close the connection; a
        :meth:`write` or :meth:`call` from then on raises :class:`StoreClosed`."""
        with self._life:
            if self._closed:
                return
            self._closed = True  # from here no write is queued or run inline
            thread = self._thread
            if thread is not None:
                self._closing.set()  # a write being retried gives up (never committed)
                self._q.put(None)
        if thread is not None:
            thread.join(timeout=30)
            self._thread = None
        with self._life:  # an inline write (no writer thread) has finished by now
            self._wcon.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def _hand_over(self, op: Op) -> bool:
        """Queue ``op`` for the writer, or run it inline when there is none (not started:
        tests, recovery); True when it ran inline. Raises :class:`StoreClosed` after close."""
        with self._life:
            if self._closed:
                raise StoreClosed(self.path)
            if self._thread is None:
                self._run_batch([op])
                return True
            self._q.put(op)
            return False

    # -- writes -----------------------------------------------------------------------------
    def write(self, fn: Callable[[sqlite3.Connection], object], *, jobs: Iterable[str] = (),
              barrier: bool = False) -> Future:
        """Queue a write; its future holds the result. Raises :class:`StoreClosed` once
        :meth:`close` has begun."""
        op = Op(fn, jobs, barrier)
        self._hand_over(op)
        return op.future

    def call(self, fn, *, jobs: Iterable[str] = (), timeout: float = 60.0):
        """A write whose result (or exception) the caller waits for. While the store cannot
        write (:meth:`writable` is false) it raises :class:`StoreUnavailable` at once, and
        also when the store fails while it waits and the write can still be withdrawn
        (then it is never applied); a write already past that point is waited for."""
        self.raise_unless_writable()
        op = Op(fn, jobs)
        if self._hand_over(op):
            return op.future.result(0)
        t0 = time.monotonic()
        while True:
            try:
                return op.future.result(0.25)
            except FutureTimeout:
                pass
            if not self.writable() and self._abandon(op):
                self.raise_unless_writable()
            if time.monotonic() - t0 > timeout:
                if self._abandon(op):
                    raise StoreUnavailable(f"the store did not answer in {timeout:g} s",
                                           "error")
                return op.future.result()

    def _abandon(self, op: Op) -> bool:
        """Withdraw ``op`` unless it is committing or done; True when withdrawn."""
        with self._commit_lock:
            if op.future.done():
                return False
            op.abandoned = True
            return True

    def flush(self, timeout: float = 60.0) -> None:
        self.call(lambda con: None, timeout=timeout)

    def _writer(self) -> None:
        while True:
            op = self._q.get()
            if op is None:
                return
            batch = [op]
            stop = False
            while len(batch) < 500:
                try:
                    nxt = self._q.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    stop = True
                    break
                batch.append(nxt)
            try:
                self._run_batch(batch)
            except BaseException:  # pragma: no cover - never let the writer die silently
                log.exception("store writer: a batch of %d writes failed", len(batch))
                for o in batch:
                    if not o.future.done():
                        o.future.set_exception(StoreUnavailable(
                            "internal error of the store writer (see the log)", "error"))
            if stop:
                return

    def _run_batch(self, batch: list[Op]) -> None:
        """Run ``batch`` in transactions (a barrier op commits what came before it and is
        committed on its own); each transaction is retried until it commits."""
        seg: list[Op] = []
        for op in batch:
            if op.barrier:
                if seg:
                    self._run_segment(seg)
                self._run_segment([op])
                seg = []
            else:
                seg.append(op)
        if seg:
            self._run_segment(seg)

    def _run_segment(self, seg: list[Op]) -> None:
        con = self._wcon
        pause = RETRY_MIN_S
        while True:
            seg = [o for o in seg if not self._drop_abandoned(o)]
            if not seg:
                return
            results: list[tuple[Op, object, BaseException | None]] = []
            try:
                con.execute("BEGIN IMMEDIATE")
                for op in seg:
                    con.execute("SAVEPOINT op")
                    try:
                        res = op.fn(con)
                    except Exception as exc:  # noqa: BLE001 - the caller's, or retried
                        if retryable(exc):
                            raise
                        con.execute("ROLLBACK TO op")
                        con.execute("RELEASE op")
                        results.append((op, None, exc))
                        continue
                    con.execute("RELEASE op")
                    results.append((op, res, None))
                with self._commit_lock:
                    if any(o.abandoned for o in seg):
                        con.execute("ROLLBACK")
                        continue  # run again without the withdrawn ops
                    con.execute("COMMIT")
                    self._succeeded()  # before the callers hear of it: they may ask state()
                    for o, res, err in results:
                        if err is None:
                            o.future.set_result(res)
                        else:
                            o.future.set_exception(err)
            except Exception as exc:  # noqa: BLE001 - retried below, or handed on
                self._rollback()
                kind = retryable(exc)
                if kind is None:  # not the disk's fault (a bug): hand it to the callers
                    log.exception("store writer: a transaction failed")
                    for o in seg:
                        if not o.future.done():
                            o.future.set_exception(exc)
                    return
                self._failed(kind, exc)
                if self._thread is None or self._closing.is_set():
                    for o in seg:  # inline (startup) or closing: nothing to retry with
                        if not o.future.done():
                            o.future.set_exception(StoreUnavailable(self._state_msg, kind))
                    return
                self._closing.wait(pause)
                pause = min(RETRY_MAX_S, pause * 2)
                continue
            touched = {j for o, _, err in results if err is None for j in o.jobs}
            if touched and self.on_commit is not None:
                try:
                    self.on_commit(touched)
                except Exception:  # pragma: no cover - a listener must not stop the writer
                    log.exception("store writer: on_commit failed")
            return

    def _drop_abandoned(self, op: Op) -> bool:
        if op.abandoned and not op.future.done():
            op.future.set_exception(StoreUnavailable("withdrawn: the store could not write"))
        return op.abandoned

    def _rollback(self) -> None:
        try:
            if self._wcon.in_transaction:
                self._wcon.execute("ROLLBACK")
        except sqlite3.Error:  # pragma: no cover - rolled back by SQLite already
            pass

    # -- state ------------------------------------------------------------------------------
    def _failed(self, kind: str, exc: BaseException) -> None:
        self._retries += 1
        what = ("the disk of the data folder is full" if kind == "disk_full"
                else "the store cannot write")
        msg = f"{what}: {exc}"
        if self._state == "ok":
            self._state_since = time.time()
            log.error("store: %s; writes are kept and retried", msg)
        self._state, self._state_msg = kind, msg

    def _succeeded(self) -> None:
        if self._state != "ok":
            self.last_recovery_s = time.time() - (self._state_since or time.time())
            self._recoveries += 1
            log.warning("store: writing again after %.1f s", self.last_recovery_s)
            self._state, self._state_msg, self._state_since = "ok", None, None

    def writable(self) -> bool:
        return self._state == "ok"

    def raise_unless_writable(self) -> None:
        if self._state != "ok":
            raise StoreUnavailable(
                f"{self._state_msg or self._state}; try again when space is free", self._state)

    def free_bytes(self) -> int | None:
        try:
            return shutil.disk_usage(self.data_dir).free
        except OSError:  # pragma: no cover
            return None

    def state(self) -> dict:
        """The store's health: ``state`` ('ok', 'disk_full', 'error'), ``message``, ``since``
        (Unix time the failure began), ``free_bytes`` of the data folder's filesystem,
        ``pending_writes`` (queued, not yet committed), ``retries``, ``recoveries``,
        ``writer_alive``."""
        alive = self._thread is None or self._thread.is_alive()
        state = self._state if alive else "error"
        return {"state": state,
                "message": self._state_msg if alive else "the store's writer has stopped",
                "since": self._state_since, "free_bytes": self.free_bytes(),
                "pending_writes": self._q.qsize(), "retries": self._retries,
                "recoveries": self._recoveries, "writer_alive": alive}

    # -- reads ------------------------------------------------------------------------------
    def _rcon(self) -> sqlite3.Connection:
        con = getattr(self._local, "con", None)
        if con is None:
            con = _connect(self.path)
            con.execute("PRAGMA query_only=1")
            self._local.con = con
        return con

    def read(self, sql: str, params=()) -> list[sqlite3.Row]:
        return self._rcon().execute(sql, params).fetchall()

def write_file_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file (removed again on failure, so a
    full disk is not left fuller)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


class DataDirLock:
    """One server per data folder (an flock, released by the OS even after SIGKILL)."""

    def __init__(self, data_dir: Path):
        self.path = Path(data_dir) / "server.lock"
        self.fd: int | None = None

    def acquire(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            try:
                pid = os.read(fd, 32).decode("ascii", "replace").strip()
            except OSError:  # pragma: no cover
                pid = ""
            os.close(fd)
            who = f" (pid {pid})" if pid.isdigit() else ""
            raise RuntimeError(f"another foamlab lab{who} uses the data folder "
                               f"{self.path.parent.resolve()}; stop it, or start this one "
                               "with another --data") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None
