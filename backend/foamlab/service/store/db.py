"""The database of a data folder: SQLite in WAL mode, one writer thread, per-thread readers.

Tables
- ``jobs``: one row per job (scene, status, timestamps, error text, summary, provenance,
  latest checkpoint file).
- ``events``: the event log that ``/events`` streams, in id order (``id`` is the SSE id).
  ``key`` names an event that a resumed run regenerates (``series:12``, ``gstar:0``,
  ``snapshot:3``, ``stage:2``, ``done``); ``UNIQUE(job_id, key)`` keeps each once.
- ``snapshots``: every snapshot the engine produced (the log streams a throttled subset);
  the arrays live in files beside the database (:mod:`.repo` names them).

All writes go through :meth:`Database.write` to one thread that batches them into
transactions; after a commit it calls ``on_commit(job_ids)`` so live streams wake up. Reads use
per-thread connections (WAL lets them run beside the writer). A committed transaction survives
the process being killed (WAL pages are in the OS before ``commit`` returns);
``synchronous=NORMAL`` trades only power-loss durability of the last commits for speed.
What the rows mean, and every SQL statement on them, is :mod:`.repo`'s.
"""

from __future__ import annotations

import fcntl
import os
import queue
import sqlite3
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import Future
from pathlib import Path

SCHEMA_VERSION = 2
# columns added after schema 1 (ALTER TABLE ... ADD COLUMN on an older database)
MIGRATIONS = {2: [("jobs", "kind", "TEXT NOT NULL DEFAULT 'run'"), ("jobs", "params", "TEXT")]}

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
    params TEXT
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

TERMINAL = ("completed", "failed", "cancelled")
JOB_COLUMNS = ("id", "seq", "status", "name", "seed", "n", "dim", "scene", "created_at",
               "started_at", "finished_at", "progress", "error", "message", "cancel_requested",
               "attempts", "summary", "provenance", "checkpoint_file", "checkpoint_at",
               "checkpoint_t", "origin", "kind", "params")


def _connect(path: Path) -> sqlite3.Connection:
    con = sqlite3.connect(path, timeout=30, check_same_thread=False, isolation_level=None)
    con.row_factory = sqlite3.Row
    con.execute("PRAGMA busy_timeout=30000")
    return con


class Op:
    """A write: ``fn(con) -> result``; ``barrier`` ops run after a commit of what came before
    (so a file they write never refers to rows that are not yet durable)."""

    __slots__ = ("fn", "future", "barrier", "jobs")

    def __init__(self, fn, jobs: Iterable[str] = (), barrier: bool = False):
        self.fn, self.barrier, self.jobs = fn, barrier, tuple(jobs)
        self.future: Future = Future()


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
        con = _connect(self.path)
        con.execute("PRAGMA journal_mode=WAL")
        con.executescript(SCHEMA)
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
        if self._thread is not None:
            self._q.put(None)
            self._thread.join(timeout=30)
            self._thread = None
        self._wcon.close()

    # -- writes -----------------------------------------------------------------------------
    def write(self, fn: Callable[[sqlite3.Connection], object], *, jobs: Iterable[str] = (),
              barrier: bool = False) -> Future:
        op = Op(fn, jobs, barrier)
        if self._thread is None:  # not started (tests, recovery): run inline
            self._run_batch([op])
        else:
            self._q.put(op)
        return op.future

    def call(self, fn, *, jobs: Iterable[str] = (), timeout: float = 60.0):
        """A write whose result (or exception) the caller waits for."""
        return self.write(fn, jobs=jobs).result(timeout)

    def flush(self, timeout: float = 60.0) -> None:
        self.call(lambda con: None, timeout=timeout)

    def _writer(self) -> None:
        while True:
            op = self._q.get()
            if op is None:
                return
            batch = [op]
            while len(batch) < 500:
                try:
                    nxt = self._q.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    self._run_batch(batch)
                    return
                batch.append(nxt)
            self._run_batch(batch)

    def _run_batch(self, batch: list[Op]) -> None:
        con = self._wcon
        done: list[tuple[Op, object, BaseException | None]] = []
        touched: set[str] = set()

        def commit():
            if con.in_transaction:
                con.execute("COMMIT")
            for o, res, err in done:
                if err is None:
                    o.future.set_result(res)
                else:
                    o.future.set_exception(err)
            done.clear()
            if touched and self.on_commit is not None:
                try:
                    self.on_commit(set(touched))
                except Exception:  # pragma: no cover - a listener must not stop the writer
                    pass
            touched.clear()

        for op in batch:
            if op.barrier:
                commit()
            if not con.in_transaction:
                con.execute("BEGIN IMMEDIATE")
            con.execute("SAVEPOINT op")
            try:
                res = op.fn(con)
            except BaseException as exc:  # noqa: BLE001 - handed to the waiting caller
                con.execute("ROLLBACK TO op")
                con.execute("RELEASE op")
                done.append((op, None, exc))
                continue
            con.execute("RELEASE op")
            done.append((op, res, None))
            touched.update(op.jobs)
            if op.barrier:
                commit()
        commit()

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
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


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
            os.close(fd)
            raise RuntimeError(f"another foamlab server uses {self.path.parent}") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None
