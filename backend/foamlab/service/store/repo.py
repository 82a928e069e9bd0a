"""The repository: every SQL statement on jobs, events and snapshots, and the layout of the
data folder's files. A sweep is a row of ``sweeps`` whose
points (``sweep_points``) are ordinary jobs. Routes read through :class:`Store`; the
manager, the recorder and the archive importer write through the functions below (each
runs on the writer thread, inside the transaction of one :meth:`~.db.Database.write`).

Data folder::

    foamlab.sqlite3                         the database (:mod:`.db`)
    jobs/<id>/snapshots/<k:04d>.npz         every snapshot's float64 arrays (:func:`snapshot_path`)
    jobs/<id>/checkpoint-<8 hex>.npz        the latest checkpoint of a running job
                                            (:func:`checkpoint_path`; a new name each time, so
                                            a half-written file is never the referenced one)

Paths stored in rows are relative to the data folder; :meth:`Store.file` resolves them.
A row whose file is missing or unreadable raises :class:`DamagedFile` (the routes answer
410 with its message; the event stream marks the item and goes on).
Job ids are server-made (:func:`new_job_id`, 32 hex digits) and :func:`is_job_id` is the one
check of an id that comes from a client, before it is used in a query or a path.
"""

from __future__ import annotations

import io
import json
import re
import sqlite3
import time
import uuid
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from foamlab.io.rundir import dumps

from .db import JOB_COLUMNS, Database, write_file_atomic

JOB_ID = re.compile(r"^[0-9a-f]{32}$")
MAX_INT = 2**63 - 1  # SQLite's largest integer: ids, indices and offsets above it match nothing


class DamagedFile(LookupError):
    """A stored row refers to a file that is missing or cannot be read."""

    def __init__(self, rel: str, reason: str):
        super().__init__(f"{rel}: {reason}")
        self.rel, self.reason = rel, reason


def new_job_id() -> str:
    return uuid.uuid4().hex


def is_job_id(text: str) -> bool:
    """True for a well-formed job id (32 lower-case hex digits, as :func:`new_job_id` makes)."""
    return bool(JOB_ID.match(text))


def job_dir_path(job_id: str) -> str:
    """The folder of a job's files, relative to the data folder."""
    if not is_job_id(job_id):
        raise ValueError(f"bad job id {job_id[:40]!r}")
    return f"jobs/{job_id}"


def snapshot_path(job_id: str, k: int) -> str:
    return f"{job_dir_path(job_id)}/snapshots/{int(k):04d}.npz"


def checkpoint_path(job_id: str) -> str:
    return f"{job_dir_path(job_id)}/checkpoint-{uuid.uuid4().hex[:8]}.npz"


def snapshot_meta(k: int, arrays: dict, default_dim: int, radius_pdf: dict | None = None) -> dict:
    """The ``meta`` of a snapshot row (and the data of its ``snapshot`` event): index, t,
    t_star, n, dim, box, tilt (and radius_pdf when given), from the engine's snapshot arrays."""
    pos = np.asarray(arrays["positions"])
    n = int(len(arrays["radii"]))
    meta = {"index": int(k), "t": float(arrays["t"]), "t_star": float(arrays["t_star"]), "n": n,
            "dim": int(pos.shape[1]) if n and pos.ndim == 2 else default_dim,
            "box": [float(b) for b in np.ravel(arrays["box"])], "tilt": float(arrays["tilt"])}
    if radius_pdf is not None:
        meta["radius_pdf"] = radius_pdf
    return meta


# -- writes (run on the writer thread) -----------------------------------------------------------
def _checked(fields: dict) -> dict:
    bad = set(fields) - set(JOB_COLUMNS)
    if bad:
        raise KeyError(f"unknown job columns {bad}")
    return fields


def insert_job(con: sqlite3.Connection, job_id: str, scene, *, status: str = "queued",
               origin: str = "submitted", kind: str = "run", params: dict | None = None,
               **fields) -> None:
    """Add a job row for ``scene`` (a validated :class:`foamlab.scene.Scene`). Its ``seq``
    (the queue order) is the next one, taken inside this transaction: the single writer makes
    that race-free. ``fields``: further columns (an imported job's summary, timestamps)."""
    row = _checked({
        "id": job_id, "status": status, "name": scene.name, "seed": scene.seed, "n": scene.n,
        "dim": scene.dim, "scene": json.dumps(scene.model_dump(mode="json")),
        "created_at": time.time(), "origin": origin, "kind": kind,
        "params": None if params is None else json.dumps(params), **fields})
    cols = ", ".join(row)
    marks = ", ".join("?" * len(row))
    con.execute(f"INSERT INTO jobs (seq, {cols}) SELECT COALESCE(MAX(seq), 0) + 1, {marks} "
                "FROM jobs", tuple(row.values()))


def update_job(con: sqlite3.Connection, job_id: str, **fields) -> None:
    if not fields:
        return
    _checked(fields)
    sets = ", ".join(f"{k}=?" for k in fields)
    con.execute(f"UPDATE jobs SET {sets} WHERE id=?", (*fields.values(), job_id))


def insert_event(con: sqlite3.Connection, job_id: str, kind: str, data: str,
                 key: str | None = None) -> int | None:
    """Append an event; a keyed event that is already stored is skipped (returns None)."""
    cur = con.execute("INSERT OR IGNORE INTO events (job_id, kind, key, created_at, data) "
                      "VALUES (?, ?, ?, ?, ?)", (job_id, kind, key, time.time(), data))
    return cur.lastrowid if cur.rowcount else None


def status_event(con: sqlite3.Connection, job_id: str, status: str, **extra) -> None:
    update_job(con, job_id, status=status)
    insert_event(con, job_id, "status", json.dumps({"status": status, **extra}))


def start_attempt(con: sqlite3.Connection, job_id: str, attempt: int, resumed: bool) -> None:
    """A worker takes the job: ``attempts``, ``started_at`` (the first time) and a
    ``running`` status event (with ``resumed_from_checkpoint`` when it resumes one)."""
    con.execute("UPDATE jobs SET started_at=COALESCE(started_at, ?), attempts=? WHERE id=?",
                (time.time(), attempt, job_id))
    extra = {"attempt": attempt}
    if resumed:
        extra["resumed_from_checkpoint"] = True
    status_event(con, job_id, "running", **extra)


def set_runner(con: sqlite3.Connection, job_id: str, executor: str, worker: str) -> None:
    """Which executor (``local``, ``dask``) and which of its workers runs the job's current
    attempt (a later attempt overwrites it)."""
    update_job(con, job_id, executor=executor, worker=worker)


def insert_snapshot(con: sqlite3.Connection, job_id: str, meta: dict, file: str) -> str:
    """Add a snapshot row (kept once per index); returns its meta as JSON text."""
    text = dumps(meta)
    con.execute("INSERT OR IGNORE INTO snapshots (job_id, k, t, t_star, n, file, meta) VALUES "
                "(?,?,?,?,?,?,?)", (job_id, meta["index"], meta["t"], meta["t_star"], meta["n"],
                                    file, text))
    return text


def finish_job(con: sqlite3.Connection, job_id: str, status: str, summary: dict,
               provenance: dict | None = None) -> None:
    """End a job: its row (finished_at, summary, provenance, error or message), a ``status``
    event and the ``done`` event. A cancel is not an error: its note is the message."""
    msg = summary.get("message") or None
    fields = {"finished_at": time.time(), "summary": dumps(summary)}
    if provenance is not None:
        fields["provenance"] = dumps(provenance)
    if status == "completed":
        fields["progress"] = 1.0
    if status == "failed":
        fields["error"] = msg
    else:
        fields["message"] = msg
    update_job(con, job_id, **fields)
    status_event(con, job_id, status, **({"message": msg} if msg else {}))
    insert_event(con, job_id, "done", dumps({"status": status, **summary}), "done")


def fail_job(con: sqlite3.Connection, job_id: str, reason: str) -> None:
    finish_job(con, job_id, "failed", {"ok": False, "stop_reason": "error", "message": reason})


def delete_job_rows(con: sqlite3.Connection, job_id: str) -> None:
    con.execute("DELETE FROM events WHERE job_id=?", (job_id,))
    con.execute("DELETE FROM snapshots WHERE job_id=?", (job_id,))
    con.execute("DELETE FROM jobs WHERE id=?", (job_id,))
    con.execute("DELETE FROM sweep_points WHERE job_id=?", (job_id,))  # a point of a sweep
    con.execute("DELETE FROM imports WHERE job_id=?", (job_id,))  # made by an import


# -- sweeps: a row grouping ordinary jobs (their points) -------------------------------------------
def insert_sweep(con: sqlite3.Connection, sweep_id: str, *, name: str, base: dict, grid: dict,
                 fields: list[str], points: int) -> None:
    """Add a sweep row (its ``seq`` is the next one, as for jobs)."""
    con.execute("INSERT INTO sweeps (seq, id, name, created_at, base, grid, fields, points) "
                "SELECT COALESCE(MAX(seq), 0) + 1, ?, ?, ?, ?, ?, ?, ? FROM sweeps",
                (sweep_id, name, time.time(), json.dumps(base), json.dumps(grid),
                 json.dumps(fields), points))


def insert_sweep_point(con: sqlite3.Connection, sweep_id: str, index: int, job_id: str,
                       label: str, values: dict) -> None:
    con.execute("INSERT INTO sweep_points (sweep_id, idx, job_id, label, vals) VALUES "
                "(?, ?, ?, ?, ?)", (sweep_id, index, job_id, label, json.dumps(values)))


def delete_sweep_rows(con: sqlite3.Connection, sweep_id: str) -> list[str]:
    """Remove a sweep, its points and their jobs' rows; returns the jobs' ids (whose folders
    the caller removes after this has committed)."""
    jobs = [r[0] for r in con.execute("SELECT job_id FROM sweep_points WHERE sweep_id=?",
                                      (sweep_id,))]
    for jid in jobs:
        delete_job_rows(con, jid)
    con.execute("DELETE FROM sweeps WHERE id=?", (sweep_id,))
    return jobs


_SWEEP_COUNTS = (
    "COUNT(j.id) AS jobs, "
    + ", ".join(f"COALESCE(SUM(j.status='{s}'), 0) AS n_{s}"
                for s in ("queued", "running", "completed", "failed", "cancelled"))
    + ", COALESCE(SUM(CASE WHEN j.status IN ('completed', 'failed', 'cancelled') THEN 1.0 "
      "ELSE j.progress END), 0) AS progress_sum, MAX(j.finished_at) AS last_finished_at, "
      "MIN(j.started_at) AS first_started_at")


# the sweep a job is a point of (NULL for a single job)
_POINT_OF = "p.sweep_id AS sweep_id, p.idx AS sweep_index"
_POINT_JOIN = "LEFT JOIN sweep_points p ON p.job_id=j.id"


class Store(Database):
    """The data folder: its database (writes: :meth:`write` with the functions above) and
    files, and every read the routes, the manager and the archive make."""

    def __init__(self, data_dir: Path, on_commit: Callable[[set[str]], None] | None = None):
        super().__init__(data_dir, on_commit)
        (self.data_dir / "jobs").mkdir(exist_ok=True)

    # -- files ----------------------------------------------------------------------------------
    def file(self, rel: str) -> Path:
        """The absolute path of a data-folder-relative path stored in a row."""
        return self.data_dir / rel

    def job_dir(self, job_id: str) -> Path:
        return self.file(job_dir_path(job_id))

    def save_snapshot_arrays(self, job_id: str, k: int, arrays: dict) -> str:
        """Write snapshot ``k``'s arrays (``np.savez``, float64 as produced) atomically;
        returns the relative path for its row."""
        rel = snapshot_path(job_id, k)
        buf = io.BytesIO()
        np.savez(buf, **{key: np.asarray(v) for key, v in arrays.items()})
        write_file_atomic(self.file(rel), buf.getvalue())
        return rel

    def snapshot_arrays(self, job_id: str, k: int) -> tuple[dict, dict] | None:
        """Snapshot ``k``: (meta, arrays from its npz); None when there is none. Raises
        :class:`DamagedFile` when its file is missing or unreadable."""
        row = self.snapshot(job_id, k)
        if row is None:
            return None
        rel = row["file"]
        try:
            with np.load(self.file(rel), allow_pickle=False) as z:
                arrays = {key: z[key] for key in z.files}
        except FileNotFoundError:
            raise DamagedFile(rel, f"snapshot {k}'s file is missing") from None
        except Exception as exc:  # noqa: BLE001 - zip, npy header, I/O: all "damaged"
            raise DamagedFile(rel, f"snapshot {k}'s file is damaged ({type(exc).__name__}: "
                                   f"{exc})") from None
        return json.loads(row["meta"]), arrays

    def snapshot_file(self, row: dict) -> Path:
        """The file of snapshot row ``row``; :class:`DamagedFile` when it is missing or not a
        zip (npz) file."""
        path = self.file(row["file"])
        if not path.is_file():
            raise DamagedFile(row["file"], f"snapshot {row['k']}'s file is missing")
        if not zipfile.is_zipfile(path):
            raise DamagedFile(row["file"], f"snapshot {row['k']}'s file is damaged (not an "
                                           "npz file)")
        return path

    # -- reads ----------------------------------------------------------------------------------
    def job(self, job_id: str) -> dict | None:
        rows = self.read(f"SELECT j.*, {_POINT_OF} FROM jobs j {_POINT_JOIN} WHERE j.id=?",
                         (job_id,))
        return dict(rows[0]) if rows else None

    def jobs(self, *, status: str | None = None, kind: str | None = None, limit: int = 100,
             offset: int = 0) -> list[dict]:
        cols = ", ".join(f"j.{c}" for c in JOB_COLUMNS if c != "scene")
        where, params = [], []
        if status:
            where.append("j.status=?")
            params.append(status)
        if kind:
            where.append("j.kind=?")
            params.append(kind)
        cond = f"WHERE {' AND '.join(where)} " if where else ""
        limit, offset = min(limit, MAX_INT), min(offset, MAX_INT)
        rows = self.read(f"SELECT {cols}, {_POINT_OF} FROM jobs j {_POINT_JOIN} {cond}"
                         "ORDER BY j.seq DESC LIMIT ? OFFSET ?",
                         (*params, limit, offset))
        return [dict(r) for r in rows]

    def queued(self, limit: int) -> list[dict]:
        """The oldest ``limit`` queued jobs, with what a run of them needs."""
        rows = self.read("SELECT id, scene, n, dim, attempts, checkpoint_file, checkpoint_t, "
                         "kind, params "
                         "FROM jobs WHERE status='queued' ORDER BY seq LIMIT ?", (limit,))
        return [dict(r) for r in rows]

    def interrupted(self) -> list[dict]:
        """Jobs left 'running' (by a server that died), oldest first."""
        rows = self.read("SELECT id, attempts, checkpoint_file, checkpoint_t, kind FROM jobs "
                         "WHERE status='running' ORDER BY seq")
        return [dict(r) for r in rows]

    def count(self, status: str) -> int:
        return self.read("SELECT COUNT(*) FROM jobs WHERE status=?", (status,))[0][0]

    def events(self, job_id: str, after: int = 0, limit: int = 1000) -> list[sqlite3.Row]:
        if after >= MAX_INT:
            return []
        return self.read("SELECT id, kind, key, data FROM events WHERE job_id=? AND id>? "
                         "ORDER BY id LIMIT ?", (job_id, after, limit))

    def indexed(self, job_id: str, kind: str) -> list[dict]:
        """The data of the job's ``kind`` events (series, gstar, accuracy), parsed, in the
        order of their ``index`` (a resumed run may have stored them out of order)."""
        rows = self.read("SELECT data FROM events WHERE job_id=? AND kind=? ORDER BY id",
                         (job_id, kind))
        return sorted((json.loads(r["data"]) for r in rows), key=lambda d: d["index"])

    def keys(self, job_id: str) -> set[str]:
        """The keys of the job's stored events, and ``snapfile:K`` for each stored snapshot."""
        rows = self.read("SELECT key FROM events WHERE job_id=? AND key IS NOT NULL "
                         "UNION SELECT 'snapfile:' || k FROM snapshots WHERE job_id=?",
                         (job_id, job_id))
        return {r[0] for r in rows}

    def snapshots(self, job_id: str) -> list[dict]:
        rows = self.read("SELECT k, t, t_star, n, file, meta FROM snapshots WHERE job_id=? "
                         "ORDER BY k", (job_id,))
        return [dict(r) for r in rows]

    def snapshot(self, job_id: str, k: int) -> dict | None:
        if not -MAX_INT <= k <= MAX_INT:
            return None
        rows = self.read("SELECT k, t, t_star, n, file, meta FROM snapshots WHERE job_id=? "
                         "AND k=?", (job_id, k))
        return dict(rows[0]) if rows else None

    # -- sweeps -----------------------------------------------------------------------------------
    def sweep(self, sweep_id: str) -> dict | None:
        """A sweep row with its jobs' counts by status (``n_<status>``), ``jobs`` and
        ``progress_sum``."""
        rows = self.read(f"SELECT s.*, {_SWEEP_COUNTS} FROM sweeps s LEFT JOIN sweep_points p "
                         "ON p.sweep_id=s.id LEFT JOIN jobs j ON j.id=p.job_id WHERE s.id=? "
                         "GROUP BY s.id", (sweep_id,))
        return dict(rows[0]) if rows else None

    def sweeps(self, limit: int = 100, offset: int = 0) -> list[dict]:
        """Sweeps (newest first) with their counts, as :meth:`sweep`, without base and grid."""
        limit, offset = min(limit, MAX_INT), min(offset, MAX_INT)
        rows = self.read(f"SELECT s.id, s.seq, s.name, s.created_at, s.fields, s.points, "
                         f"{_SWEEP_COUNTS} FROM sweeps s LEFT JOIN sweep_points p ON "
                         "p.sweep_id=s.id LEFT JOIN jobs j ON j.id=p.job_id GROUP BY s.id "
                         "ORDER BY s.seq DESC LIMIT ? OFFSET ?", (limit, offset))
        return [dict(r) for r in rows]

    def sweep_points(self, sweep_id: str) -> list[dict]:
        """The sweep's points in index order, each with its job's status, progress, summary
        and timestamps (``job_id``, ``idx``, ``label``, ``vals``, ...)."""
        rows = self.read("SELECT p.idx, p.label, p.vals, p.job_id, j.status, j.progress, "
                         "j.summary, j.error, j.message, j.attempts, j.started_at, "
                         "j.finished_at, j.cancel_requested FROM sweep_points p JOIN jobs j "
                         "ON j.id=p.job_id WHERE p.sweep_id=? ORDER BY p.idx", (sweep_id,))
        return [dict(r) for r in rows]

    def sweep_memberships(self) -> list[tuple[str, str]]:
        """``(job_id, sweep_id)`` of every sweep point."""
        return [(r[0], r[1]) for r in self.read("SELECT job_id, sweep_id FROM sweep_points")]

    def sweep_events(self, sweep_id: str, after: int = 0, limit: int = 500,
                     kinds: tuple[str, ...] = ("status", "progress", "done")) -> list[dict]:
        """The sweep's jobs' events of ``kinds`` after id ``after``, in id order, each with
        the point's ``idx`` and ``job_id``."""
        if after >= MAX_INT:
            return []
        marks = ", ".join("?" * len(kinds))
        rows = self.read("SELECT e.id, e.job_id, e.kind, e.data, p.idx FROM sweep_points p "
                         "JOIN events e ON e.job_id=p.job_id WHERE p.sweep_id=? AND e.id>? "
                         f"AND e.kind IN ({marks}) ORDER BY e.id LIMIT ?",
                         (sweep_id, after, *kinds, limit))
        return [dict(r) for r in rows]

    def count_queued_points(self) -> int:
        """Queued jobs that are points of a sweep."""
        return self.read("SELECT COUNT(*) FROM jobs j JOIN sweep_points p ON p.job_id=j.id "
                         "WHERE j.status='queued'")[0][0]

    def imported_job(self, sha256: str) -> dict | None:
        """The job an archive of this SHA-256 was imported as, if it is still stored."""
        rows = self.read("SELECT job_id FROM imports WHERE sha256=?", (sha256,))
        return self.job(rows[0]["job_id"]) if rows else None

    def delete_job(self, job_id: str) -> None:
        """Remove a job's rows (events, snapshots, the job) in one transaction; the caller
        removes its files (:meth:`job_dir`) after this has committed."""
        self.call(lambda con: delete_job_rows(con, job_id), jobs=[job_id])
