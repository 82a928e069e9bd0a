"""The lab under failures, in process (fake executor): a full disk (a real small tmpfs when
this machine lets the test mount one, else injected ``sqlite3.OperationalError`` "database or
disk is full" at COMMIT and ``OSError(ENOSPC)`` at every file write), killed workers, damaged
result files and database files, integers beyond SQLite's, the token file."""

from __future__ import annotations

import errno
import os
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from pydantic import ValidationError

from foamlab.client import Client, LabError
from foamlab.service import Settings
from foamlab.service.jobs import recorder as recorder_mod
from foamlab.service.store import StoreDamaged, check_database
from foamlab.service.store import repo as repo_mod
from tests.support.lab import small_scene, wait_for

from .fakes import FakeExecutor, lab_client, scripted_run, settings_for, wait_finished

FOAMLAB = str(Path(sys.executable).with_name("foamlab"))


def with_checkpoint(task, rows: int = 4) -> list[tuple]:
    """:func:`scripted_run` with a checkpoint frame after the second row (a third write
    site: the checkpoint file, written by the store's writer)."""
    msgs = scripted_run(task, rows=rows)
    msgs.insert(6, ("frame", "checkpoint", {"blob": b"checkpoint " * 100}))
    return msgs


# -- full disk -----------------------------------------------------------------------------------
class _Con:
    """The writer's connection, with COMMIT failing as SQLite's does on a full disk."""

    def __init__(self, con: sqlite3.Connection, faults: Faults):
        self._con, self._faults = con, faults

    @property
    def in_transaction(self) -> bool:
        return self._con.in_transaction

    def close(self) -> None:
        self._con.close()

    def execute(self, sql, *args):
        if self._faults.full and sql == "COMMIT":
            self._faults.hits += 1
            raise sqlite3.OperationalError("database or disk is full")
        return self._con.execute(sql, *args)


class Faults:
    """``full = True`` makes the disk full: injected (``mode='inject'``) or for real by
    filling a small tmpfs (``mode='tmpfs'``); ``full = False`` frees the space again."""

    def __init__(self, mode: str, mount: Path | None, monkeypatch):
        self.mode, self.mount, self.hits, self._full = mode, mount, 0, False
        self.monkeypatch = monkeypatch

    def attach(self, store) -> None:
        if self.mode != "inject":
            return
        store._wcon = _Con(store._wcon, self)
        real = repo_mod.write_file_atomic

        def write_file(path, data):
            if self._full:
                self.hits += 1
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
            return real(path, data)

        self.monkeypatch.setattr(repo_mod, "write_file_atomic", write_file)
        self.monkeypatch.setattr(recorder_mod, "write_file_atomic", write_file)

    @property
    def full(self) -> bool:
        return self._full

    @full.setter
    def full(self, value: bool) -> None:
        self._full = value
        if self.mode != "tmpfs":
            return
        filler = self.mount / "filler"
        if not value:
            filler.unlink(missing_ok=True)
            return
        fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        try:
            for chunk in (1 << 16, 1 << 12, 1):
                while True:
                    try:
                        os.write(fd, b"\0" * chunk)
                    except OSError as exc:
                        assert exc.errno == errno.ENOSPC
                        break
        finally:
            os.close(fd)


@pytest.fixture(params=["inject", "tmpfs"])
def disk(request, tmp_path, monkeypatch):
    """(faults, data folder): on a 6 MiB tmpfs for 'tmpfs' (skipped where mounting is not
    permitted), in tmp_path for 'inject'."""
    if request.param == "inject":
        yield Faults("inject", None, monkeypatch), tmp_path / "data"
        return
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(mnt)],
                           capture_output=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        r = None
    if r is None or r.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (no privileges): the injected variant runs")
    try:
        yield Faults("tmpfs", mnt, monkeypatch), mnt / "data"
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=10)


def test_full_disk_keeps_every_write_and_recovers_by_itself(disk):
    faults, data = disk
    fake = FakeExecutor(script=with_checkpoint, hold=True)
    settings = settings_for(data, min_free_bytes=0, disk_full_grace=600)
    with lab_client(settings, fake) as c:
        store = c.app.state.manager.store
        faults.attach(store)
        before = c.post("/api/jobs", json=small_scene()).json()["id"]
        fake.release(before)
        assert wait_finished(c, before)["status"] == "completed"
        kept = c.get(f"/api/jobs/{before}/series").json()
        kept_events = c.get(f"/api/jobs/{before}/events").text

        jid = c.post("/api/jobs", json=small_scene(seed=2)).json()["id"]
        wait_for(lambda: jid in fake.running, 5, "job running")
        faults.full = True
        fake.release(jid)  # every write of the job now fails: kept and retried
        h = wait_for(lambda: (h := c.get("/api/health").json())["status"] == "degraded" and h,
                     10, "health degraded")
        assert h["store"]["state"] == "disk_full" and "full" in h["store"]["message"]
        assert h["store"]["writer_alive"] and h["store"]["free_bytes"] is not None
        if faults.mode == "tmpfs":
            assert h["store"]["free_bytes"] < 64 * 1024
        time.sleep(0.5)
        assert c.get(f"/api/jobs/{jid}").json()["status"] == "running"  # not lost, not done
        t0 = time.monotonic()
        r = c.post("/api/jobs", json=small_scene(seed=3))
        assert r.status_code == 507 and "full" in r.json()["detail"], r.text
        assert time.monotonic() - t0 < 2 and r.headers["Retry-After"]
        assert c.get(f"/api/jobs/{before}/series").json() == kept  # reads still work

        faults.full = False  # space returns: everything queued is written
        t0 = time.monotonic()
        job = wait_finished(c, jid, timeout=20)
        recovery_s = time.monotonic() - t0
        assert job["status"] == "completed", job
        assert len(c.get(f"/api/jobs/{jid}/series").json()["series"]["N"]) == 4
        assert [s["index"] for s in c.get(f"/api/jobs/{jid}/snapshots").json()] == [0, 1, 2, 3]
        assert c.get(f"/api/jobs/{jid}/snapshots/2").status_code == 200
        h = c.get("/api/health").json()
        assert h["status"] == "ok" and h["store"]["state"] == "ok" and h["store"]["recoveries"]
        assert h["store"]["retries"] >= 1
        assert c.get(f"/api/jobs/{before}/events").text == kept_events  # nothing lost
        again = c.post("/api/jobs", json=small_scene(seed=4))
        assert again.status_code == 201
        fake.release(again.json()["id"])
        assert wait_finished(c, again.json()["id"])["status"] == "completed"
    print(f"\nfull disk ({faults.mode}): {h['store']['retries']} failed writes retried, "
          f"recovered {recovery_s:.2f} s after space returned")


def test_running_jobs_pause_on_a_full_disk_and_resume(tmp_path, monkeypatch):
    faults = Faults("inject", None, monkeypatch)
    fake = FakeExecutor(script=with_checkpoint, hold=True)
    settings = settings_for(tmp_path / "data", min_free_bytes=0, disk_full_grace=0.3)
    with lab_client(settings, fake) as c:
        faults.attach(c.app.state.manager.store)
        jid = c.post("/api/jobs", json=small_scene()).json()["id"]
        wait_for(lambda: jid in fake.running, 5, "job running")
        faults.full = True
        # a submission meets the failing commit: withdrawn (never applied), 507
        r = c.post("/api/jobs", json=small_scene(seed=9))
        assert r.status_code == 507, r.text
        # after disk_full_grace the manager stops the job (cancel): it is not left running
        wait_for(lambda: not fake.running, 10, "job stopped")
        fake.hold = False
        faults.full = False
        job = wait_finished(c, jid, timeout=20)
        assert job["status"] == "completed" and job["attempts"] == 2, job
        events = c.get(f"/api/jobs/{jid}/events").text
        assert "paused: the disk of the data folder is full" in events
        assert [j["id"] for j in c.get("/api/jobs").json()["jobs"]] == [jid]


def test_full_disk_fault_in_a_wal_commit_is_retried(tmp_path):
    """The writer without an app: a COMMIT failing 5 times, then succeeding."""
    from foamlab.service.store import Store

    store = Store(tmp_path)
    store.start()
    fails = {"n": 5}

    class Flaky(_Con):
        def execute(self, sql, *args):
            if sql == "COMMIT" and fails["n"] > 0:
                fails["n"] -= 1
                raise sqlite3.OperationalError("database or disk is full")
            return self._con.execute(sql, *args)

    store._wcon = Flaky(store._wcon, None)
    try:
        fut = store.write(lambda con: con.execute("INSERT INTO meta VALUES ('x', '1')"))
        fut.result(30)
        assert store.read("SELECT value FROM meta WHERE key='x'")[0][0] == "1"
        assert store.state()["retries"] == 5 and store.state()["state"] == "ok"
    finally:
        store.close()


# -- killed workers ------------------------------------------------------------------------------
def crash_once(task):
    if task.attempt == 1:
        return [*with_checkpoint(task)[:7], ("end", "worker process died (exit code -9)",
                                             "crashed")]
    return with_checkpoint(task)


def test_a_killed_worker_retries_from_the_checkpoint(tmp_path):
    fake = FakeExecutor(script=crash_once)
    with lab_client(settings_for(tmp_path / "data"), fake) as c:
        jid = c.post("/api/jobs", json=small_scene()).json()["id"]
        job = wait_for(lambda: (j := c.get(f"/api/jobs/{jid}").json())["status"] ==
                       "completed" and j, 10, "job end")
        assert job["attempts"] == 2
        assert fake.tasks[1].resume is not None  # resumed from the checkpoint
        assert len(c.get(f"/api/jobs/{jid}/series").json()["series"]["N"]) == 4
        assert "attempt 2 of 3 resumes from its checkpoint" in \
            c.get(f"/api/jobs/{jid}/events").text


def test_a_worker_that_keeps_dying_fails_after_max_attempts(tmp_path):
    def always(task):
        return [("end", "worker process died (exit code -9)", "crashed")]

    with lab_client(settings_for(tmp_path / "data", max_attempts=2),
                    FakeExecutor(script=always)) as c:
        jid = c.post("/api/jobs", json=small_scene()).json()["id"]
        job = wait_for(lambda: (j := c.get(f"/api/jobs/{jid}").json())["status"] ==
                       "failed" and j, 10, "job end")
        assert job["attempts"] == 2 and "gave up after 2 attempts" in job["error"]


# -- damaged result files ------------------------------------------------------------------------
def test_missing_or_damaged_snapshot_files_give_410_and_the_stream_goes_on(client):
    jid = client.post("/api/jobs", json=small_scene()).json()["id"]
    assert wait_finished(client, jid)["status"] == "completed"
    store = client.app.state.manager.store
    snaps = store.snapshots(jid)
    store.file(snaps[1]["file"]).unlink()
    store.file(snaps[2]["file"]).write_bytes(b"not a zip file")
    store.file(snaps[3]["file"]).unlink()  # the one the event stream carries
    for k, word in ((1, "missing"), (2, "damaged")):
        for fmt in ("json", "npz", "f32"):
            r = client.get(f"/api/jobs/{jid}/snapshots/{k}", params={"format": fmt})
            assert r.status_code == 410 and word in r.json()["detail"], (k, fmt, r.text)
    assert client.get(f"/api/jobs/{jid}/snapshots/0").status_code == 200
    r = client.get(f"/api/jobs/{jid}/archive")
    assert r.status_code == 410 and "snapshot" in r.json()["detail"]
    text = client.get(f"/api/jobs/{jid}/events").text
    assert "event: done" in text and '"damaged"' in text


def test_client_gives_up_on_a_stream_that_keeps_breaking(monkeypatch):
    calls = {"n": 0}

    def handler(request):
        calls["n"] += 1
        if calls["n"] > 30:
            raise RuntimeError("the client kept reconnecting")
        body = b"id: 1\nevent: status\ndata: {}\n\n" if calls["n"] == 1 else b": ping\n\n"
        return httpx.Response(200, content=body, headers={"content-type": "text/event-stream"})

    monkeypatch.setattr(time, "sleep", lambda s: None)
    lab = Client("http://lab", transport=httpx.MockTransport(handler))
    got = []
    with pytest.raises(LabError, match="broke 5 times in a row after event 1"):
        for ev in lab.events("a" * 32):
            got.append(ev)
    assert [e.id for e in got] == [1] and calls["n"] == 6


# -- damaged database files ----------------------------------------------------------------------
def _filled_db(data: Path) -> Path:
    from foamlab.service.store import Store

    store = Store(data)
    for i in range(3000):
        store.write(lambda con, i=i: con.execute(
            "INSERT INTO events (job_id, kind, created_at, data) VALUES ('j', 'x', 0, ?)",
            ("x" * 200 + str(i),)))
    store.close()
    return data / "foamlab.sqlite3"


@pytest.mark.parametrize("damage", ["empty", "garbage", "truncated", "missing"])
def test_a_damaged_database_is_refused_at_start(tmp_path, damage):
    path = _filled_db(tmp_path)
    (tmp_path / "jobs" / ("a" * 32)).mkdir()
    size = path.stat().st_size
    for extra in ("-wal", "-shm"):
        Path(str(path) + extra).unlink(missing_ok=True)
    if damage == "empty":
        path.write_bytes(b"")
    elif damage == "garbage":
        path.write_bytes(os.urandom(8192))
    elif damage == "truncated":
        with open(path, "r+b") as f:
            f.truncate(size // 3)
    else:
        path.unlink()
    with pytest.raises(StoreDamaged, match="foamlab.sqlite3"):
        check_database(path)


def test_serve_exits_with_a_clear_message_on_an_empty_database(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "foamlab.sqlite3").write_bytes(b"")
    r = subprocess.run([FOAMLAB, "serve", "--data", str(data), "--port", "0", "--workers", "1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "is empty" in r.stderr, r.stderr[-2000:]


# -- integers beyond SQLite's --------------------------------------------------------------------
def test_integers_above_2_63_are_refused(client):
    jid = client.post("/api/jobs", json=small_scene()).json()["id"]
    assert wait_finished(client, jid)["status"] == "completed"
    big = str(2**64)
    assert client.get("/api/jobs", params={"offset": big}).status_code == 422
    assert client.get("/api/jobs", params={"offset": str(2**63 - 1)}).json()["count"] == 0
    assert client.get(f"/api/jobs/{jid}/snapshots/{big}").status_code == 422
    assert client.get(f"/api/jobs/{jid}/events", params={"after": big}).status_code == 422
    r = client.get(f"/api/jobs/{jid}/events", headers={"Last-Event-ID": big})
    assert r.status_code == 400 and "2^63" in r.text
    r = client.get(f"/api/jobs/{jid}/events", params={"after": str(2**63 - 1)})
    assert r.status_code == 200 and "event:" not in r.text


# -- token file ----------------------------------------------------------------------------------
def test_token_file(tmp_path, monkeypatch):
    f = tmp_path / "token"
    f.write_text("  s3cret-token \n")
    assert Settings(token_file=f).token == "s3cret-token"
    monkeypatch.setenv("FOAMLAB_TOKEN_FILE", str(f))
    assert Settings().token == "s3cret-token" and Settings().auth_required
    monkeypatch.delenv("FOAMLAB_TOKEN_FILE")
    f.write_text("\n")
    with pytest.raises(ValidationError, match="is empty"):
        Settings(token_file=f)
    with pytest.raises(ValidationError, match="cannot read"):
        Settings(token_file=tmp_path / "nope")
    with pytest.raises(ValidationError, match="not both"):
        Settings(token="x", token_file=f)
    r = subprocess.run([FOAMLAB, "serve", "--token-file", str(tmp_path / "nope"),
                        "--data", str(tmp_path / "d")], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "token_file" in r.stderr and "cannot read" in r.stderr


def test_token_file_guards_writes(tmp_path):
    f = tmp_path / "token"
    f.write_text("file-token\n")
    with lab_client(settings_for(tmp_path / "data", token_file=f)) as c:
        assert c.post("/api/jobs", json=small_scene()).status_code == 401
        ok = c.post("/api/jobs", json=small_scene(),
                    headers={"Authorization": "Bearer file-token"})
        assert ok.status_code == 201


def test_health_reports_the_store(client):
    h = client.get("/api/health").json()
    assert h["status"] == "ok" and h["store"]["state"] == "ok"
    assert h["store"]["free_bytes"] > 0 and h["store"]["writer_alive"] is True


def test_nearly_full_disk_refuses_new_jobs(tmp_path):
    with lab_client(settings_for(tmp_path / "data", min_free_bytes=2**62)) as c:
        r = c.post("/api/jobs", json=small_scene())
        assert r.status_code == 507 and "nearly full" in r.json()["detail"]
        assert c.get("/api/health").json()["status"] == "degraded"


_ = threading


def test_a_bad_serve_setting_is_named_as_it_was_given(tmp_path):
    """A flag's bad value is named by the flag, an environment variable's by the variable;
    nothing is created."""
    data = tmp_path / "d"
    r = subprocess.run([FOAMLAB, "serve", "--port", "99999", "--data", str(data)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.startswith("foamlab: error: --port: ") and "65535" in r.stderr, r.stderr
    env = {**os.environ, "FOAMLAB_WORKERS": "0"}
    r = subprocess.run([FOAMLAB, "serve", "--data", str(data)], capture_output=True,
                       text=True, timeout=60, env=env)
    assert r.returncode == 2 and r.stderr.startswith("foamlab: error: FOAMLAB_WORKERS: "), \
        r.stderr
    assert not data.exists()
