"""The job columns ``executor`` and ``worker`` (schema 3): an older data folder is migrated,
and its jobs read as not run anywhere known."""

from __future__ import annotations

import sqlite3

from foamlab.service.schemas import JobPublic
from foamlab.service.store import SCHEMA, SCHEMA_VERSION, Store
from foamlab.service.store.repo import set_runner


def test_schema_2_database_gains_executor_and_worker(tmp_path):
    old = SCHEMA.replace(",\n    executor TEXT,\n    worker TEXT", "")
    assert "executor TEXT" not in old
    con = sqlite3.connect(tmp_path / "foamlab.sqlite3")
    con.executescript(old)
    con.execute("INSERT INTO meta VALUES ('schema', '2')")
    con.execute("INSERT INTO jobs (id, seq, status, name, seed, n, dim, scene, created_at) "
                "VALUES (?, 1, 'completed', 'old', 1, 10, 2, '{}', 0)", ("a" * 32,))
    con.commit()
    con.close()
    store = Store(tmp_path)
    try:
        job = store.job("a" * 32)
        assert job["executor"] is None and job["worker"] is None
        pub = JobPublic.from_row(job)
        assert pub.executor is None and pub.worker is None
        assert store.read("SELECT value FROM meta WHERE key='schema'")[0][0] == \
            str(SCHEMA_VERSION) == "3"
        store.call(lambda con: set_runner(con, "a" * 32, "dask", "tcp://h:1 (name 0, pid 2)"))
        pub = JobPublic.from_row(store.job("a" * 32), full=False)
        assert (pub.executor, pub.worker) == ("dask", "tcp://h:1 (name 0, pid 2)")
    finally:
        store.close()
