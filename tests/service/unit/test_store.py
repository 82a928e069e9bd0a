"""The store in process: schema migrations, the job sequence, indexed reads and the one
job-id check of the data folder's paths."""

from __future__ import annotations

import json
import sqlite3

import pytest

from foamlab.scene import load_scene
from foamlab.service.store import SCHEMA, SCHEMA_VERSION, Store
from foamlab.service.store.repo import (
    insert_event,
    insert_job,
    is_job_id,
    new_job_id,
    snapshot_path,
)
from tests.support.lab import small_scene

from .fakes import lab_client, settings_for


def test_schema_1_database_is_migrated(tmp_path):
    """A data folder of a lab before job kinds opens: its jobs are runs."""
    old = (SCHEMA.replace(",\n    kind TEXT NOT NULL DEFAULT 'run',\n    params TEXT", ""))
    assert "DEFAULT 'run'" not in old
    con = sqlite3.connect(tmp_path / "foamlab.sqlite3")
    con.executescript(old)
    con.execute("INSERT INTO meta VALUES ('schema', '1')")
    con.execute("INSERT INTO jobs (id, seq, status, name, seed, n, dim, scene, created_at) "
                "VALUES ('a' , 1, 'completed', 'old', 1, 10, 2, '{}', 0)")
    con.commit()
    con.close()
    store = Store(tmp_path)
    try:
        job = store.job("a")
        assert job["kind"] == "run" and job["params"] is None
        assert store.read("SELECT value FROM meta WHERE key='schema'")[0][0] == \
            str(SCHEMA_VERSION)
    finally:
        store.close()
    Store(tmp_path).close()  # and opens again


def schema_1_folder(data) -> None:
    old = SCHEMA.replace(",\n    kind TEXT NOT NULL DEFAULT 'run',\n    params TEXT", "")
    data.mkdir(parents=True)
    con = sqlite3.connect(data / "foamlab.sqlite3")
    con.executescript(old)
    con.execute("INSERT INTO meta VALUES ('schema', '1')")
    con.execute("INSERT INTO jobs (id, seq, status, name, seed, n, dim, scene, created_at) "
                "VALUES (?, 1, 'completed', 'old', 1, 10, 2, '{}', 0)", ("a" * 32,))
    con.commit()
    con.close()


def test_app_serves_a_migrated_schema_1_folder(tmp_path):
    data = tmp_path / "data"
    schema_1_folder(data)
    with lab_client(settings_for(data)) as client:
        job = client.get("/api/jobs/" + "a" * 32).json()
        assert job["kind"] == "run" and job["params"] is None and "archive" in job["links"]
        assert client.get("/api/jobs", params={"kind": "run"}).json()["count"] == 1


def test_newer_schema_is_refused(tmp_path):
    Store(tmp_path).close()
    con = sqlite3.connect(tmp_path / "foamlab.sqlite3")
    con.execute("UPDATE meta SET value=? WHERE key='schema'", (str(SCHEMA_VERSION + 1),))
    con.commit()
    con.close()
    with pytest.raises(RuntimeError, match="this foamlab reads"):
        Store(tmp_path)


def test_sequence_orders_jobs_and_indexed_sorts_by_index(tmp_path):
    store = Store(tmp_path)
    scene = load_scene(small_scene())
    ids = [new_job_id() for _ in range(3)]
    try:
        for jid in ids:  # the writer thread is not started: each write runs inline
            store.call(lambda con, j=jid: insert_job(con, j, scene))
        seqs = [r["seq"] for r in store.read("SELECT seq FROM jobs ORDER BY created_at")]
        assert seqs == [1, 2, 3]
        assert [j["id"] for j in store.jobs()] == ids[::-1]  # newest first
        assert [j["id"] for j in store.queued(10)] == ids  # oldest first

        def events(con):  # a resumed run may store an index after a later one
            for k in (1, 0, 2):
                insert_event(con, ids[0], "series", json.dumps({"index": k}), f"series:{k}")
            assert insert_event(con, ids[0], "series", "{}", "series:1") is None  # kept once

        store.call(events)
        assert [d["index"] for d in store.indexed(ids[0], "series")] == [0, 1, 2]
        assert store.keys(ids[0]) == {"series:0", "series:1", "series:2"}
    finally:
        store.close()


def test_one_job_id_check_guards_paths(tmp_path):
    store = Store(tmp_path)
    try:
        jid = new_job_id()
        assert is_job_id(jid) and not is_job_id("../etc") and not is_job_id(jid.upper())
        assert snapshot_path(jid, 3) == f"jobs/{jid}/snapshots/0003.npz"
        assert store.job_dir(jid) == tmp_path / "jobs" / jid
        for bad in ("..", "a/b", "x" * 32):
            with pytest.raises(ValueError):
                store.job_dir(bad)
    finally:
        store.close()


def _insert(i):
    return lambda con: con.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)",
                                   (f"k{i}", str(i)))


@pytest.mark.parametrize("started", [True, False])
def test_write_after_close_raises_store_closed(tmp_path, started):
    """A late write never reaches the closed connection: it raises StoreClosed (a write
    used to run inline on the closing sqlite connection once the writer was gone)."""
    from foamlab.service.store import StoreClosed, StoreUnavailable

    store = Store(tmp_path)
    if started:
        store.start()
    store.write(_insert(0)).result(10)
    store.close()
    assert store.closed
    with pytest.raises(StoreClosed, match="closed"):
        store.write(_insert(1))
    with pytest.raises(StoreClosed):
        store.call(_insert(2))
    assert issubclass(StoreClosed, StoreUnavailable)  # the API answers 503, not a crash
    store.close()  # twice is harmless


def test_writes_racing_close_commit_or_raise_store_closed(tmp_path):
    """Threads writing while the store closes: each write either commits or raises
    StoreClosed; none fails on the closed connection."""
    import threading

    from foamlab.service.store import StoreClosed

    for _round in range(5):
        store = Store(tmp_path)
        store.start()
        outcomes, go = [], threading.Event()

        def writer(base, store=store, outcomes=outcomes, go=go):
            go.wait()
            for i in range(200):
                try:
                    fut = store.write(_insert(base + i))
                except StoreClosed:
                    outcomes.append("closed")
                    return
                try:
                    fut.result(10)
                    outcomes.append("ok")
                except Exception as exc:  # noqa: BLE001 - what the test looks for
                    outcomes.append(f"{type(exc).__name__}: {exc}")

        threads = [threading.Thread(target=writer, args=(1000 * j,)) for j in range(4)]
        for t in threads:
            t.start()
        go.set()
        store.close()
        for t in threads:
            t.join(20)
        bad = [o for o in outcomes if o not in ("ok", "closed")]
        assert not bad, bad[:3]
