"""The lab on ``--executor dask`` against a real ``distributed.LocalCluster`` (2 worker
processes, 1 thread each): same results as the local executor bit for bit, job records that
say where they ran, cancel within seconds, a killed worker, a lab restart, a bad scheduler."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from foamlab.engine.observables import SERIES_COLUMNS
from tests.support.lab import (
    LabServer,
    cancel_within_two_seconds,
    first_event,
    follow,
    long_scene,
    small_scene,
    wait_done,
    wait_for,
)

from .conftest import LIMITS, dask_lab

pytestmark = pytest.mark.timeout(300)


def no_probes(scene: dict) -> dict:
    # as in tests/service/live/test_restart.py: no G* probe in scenes checkpointed every second
    scene["probes"] = {}
    return scene


def worker_pid(job: dict) -> int:
    return int(job["worker"].split("pid ")[1].split(",")[0])


def foamlab_tasks(client) -> dict:
    """Tasks of the lab still executing (or cancelled but still running) on each worker."""
    def mine(dask_worker):
        return [str(k) for k, ts in dask_worker.state.tasks.items()
                if str(k).startswith("foamlab-") and ts.state in ("executing", "cancelled",
                                                                   "long-running")]
    return client.run(mine)


def test_same_series_as_local_executor_and_records_where_it_ran(tmp_path, cluster):
    _, client = cluster
    scenes = [small_scene(seed=s) for s in (1, 2, 3)]
    lab = dask_lab(tmp_path / "dask", cluster).start()
    try:
        with lab.client() as http:
            h = http.get("/api/health").json()
            assert h["executor"] == "dask" and h["workers"] == 2 and h["ready"] == 2
            info = h["executor_info"]
            assert info["connected"] and info["scheduler"] == cluster[0].scheduler_address
            assert len(info["workers"]) == 2
            ids = [http.post("/api/jobs", json=s).json()["id"] for s in scenes]
            # two slots: the third job waits in the lab's queue, not on Dask
            wait_for(lambda: http.get("/api/health").json()["running"] == 2, timeout=30,
                     what="two running")
            assert http.get("/api/health").json()["queued"] == 1
            dask_jobs = [wait_done(http, j, timeout=120) for j in ids]
            dask_series = [http.get(f"/api/jobs/{j}/series").json() for j in ids]
            dask_gstar = [http.get(f"/api/jobs/{j}/gstar").json() for j in ids]
            listed = {j["id"]: j for j in http.get("/api/jobs").json()["jobs"]}
    finally:
        lab.stop()
    addresses = {w["address"] for w in info["workers"]}
    for job in dask_jobs:
        assert job["status"] == "completed", job
        assert job["executor"] == "dask"
        assert job["worker"].split(" ")[0] in addresses, job["worker"]
        assert listed[job["id"]]["executor"] == "dask"
        assert listed[job["id"]]["worker"] == job["worker"]
    local = LabServer(tmp_path / "local", workers=1, env=LIMITS).start()
    try:
        with local.client() as http:
            ids = [http.post("/api/jobs", json=s).json()["id"] for s in scenes]
            local_jobs = [wait_done(http, j, timeout=120) for j in ids]
            local_series = [http.get(f"/api/jobs/{j}/series").json() for j in ids]
            local_gstar = [http.get(f"/api/jobs/{j}/gstar").json() for j in ids]
            pid = http.get("/api/health").json()["worker_pids"][0]
    finally:
        local.stop()
    for job in local_jobs:
        assert job["executor"] == "local" and job["worker"] == f"slot 0, pid {pid}"
    assert dask_series == local_series  # bit for bit (JSON floats round-trip exactly)
    assert dask_gstar == local_gstar


def test_cancel_within_seconds_running_and_queued(tmp_path, cluster):
    _, client = cluster
    lab = dask_lab(tmp_path / "data", cluster).start()
    try:
        with lab.client() as http:
            ids = [http.post("/api/jobs", json=long_scene(seed=s)).json()["id"] for s in (1, 2)]
            queued = http.post("/api/jobs", json=long_scene(seed=3)).json()["id"]
            for j in ids:
                first_event(http, j, "progress")
            for j in ids:
                job = cancel_within_two_seconds(http, j)
                assert job["message"] == "cancelled by request"
            r = http.post(f"/api/jobs/{queued}/cancel").json()
            assert r["status"] in ("cancelled", "running")
            assert wait_done(http, queued, timeout=20)["status"] == "cancelled"
            wait_for(lambda: not any(foamlab_tasks(client).values()), timeout=10,
                     what="no lab task left on the workers")
    finally:
        lab.stop()


def test_killed_worker_resumes_from_its_checkpoint(tmp_path, cluster):
    import foamlab

    scene = no_probes(small_scene(n=600, n_below=150, seed=11))
    lab = dask_lab(tmp_path / "data", cluster).start()
    try:
        with lab.client() as http:
            jid = http.post("/api/jobs", json=scene).json()["id"]
            first_event(http, jid, "progress")
            wait_for(lambda: http.get(f"/api/jobs/{jid}").json()["checkpoint_at"],
                     timeout=60, what="a checkpoint")
            job = http.get(f"/api/jobs/{jid}").json()
            assert job["status"] == "running" and job["executor"] == "dask", job
            pid = worker_pid(job)
            os.kill(pid, signal.SIGKILL)
            job = wait_done(http, jid, timeout=180)
            assert job["status"] == "completed", (job["error"], follow(http, jid)[-6:])
            assert job["attempts"] == 2
            assert worker_pid(job) != pid
            events = follow(http, jid)
            text = " ".join(str(e.data) for e in events if e.event == "status")
            assert "died or left while it ran the job" in text or "was lost" in text, text
            assert "attempt 2 of 3 resumes from its checkpoint" in text, text
            series = [e.data for e in events if e.event == "series"]
            assert [d["index"] for d in series] == list(range(len(series)))  # no dup, no gap
    finally:
        lab.stop()
    ref = foamlab.run(scene)
    assert len(series) == len(ref.rows)
    for got, want in zip(series, ref.rows, strict=True):
        assert [got["row"][c] for c in SERIES_COLUMNS] == [want[c] for c in SERIES_COLUMNS]


def test_lab_restart_mid_job_neither_loses_nor_duplicates(tmp_path, cluster):
    import foamlab

    _, client = cluster
    scene = no_probes(small_scene(n=700, n_below=150, seed=7))
    data = tmp_path / "data"
    lab = dask_lab(data, cluster).start()
    try:
        with lab.client() as http:
            jid = http.post("/api/jobs", json=scene).json()["id"]
            queued = [http.post("/api/jobs", json=no_probes(small_scene(seed=s))).json()["id"]
                      for s in (4, 5)]
            wait_for(lambda: http.get(f"/api/jobs/{jid}").json()["checkpoint_at"],
                     timeout=60, what="a checkpoint")
            before = follow(http, jid, stop_after=15)
        lab.kill()
    finally:
        lab.stop()
    # the scheduler drops the dead lab's tasks; they stop at their next poll
    wait_for(lambda: not any(foamlab_tasks(client).values()), timeout=15,
             what="the old lab's tasks stop")
    lab2 = dask_lab(data, cluster).start()
    try:
        with lab2.client() as http:
            rest = follow(http, jid, last_id=before[-1].id, timeout=180)
            job = http.get(f"/api/jobs/{jid}").json()
            assert job["status"] == "completed", job
            assert job["attempts"] == 2
            full = follow(http, jid)
            assert full == before + rest
            ids = [e.id for e in full]
            assert ids == sorted(set(ids))
            series = [e.data for e in full if e.event == "series"]
            assert [d["index"] for d in series] == list(range(len(series)))
            for q in queued:
                assert wait_done(http, q, timeout=120)["status"] == "completed"
            assert len(http.get("/api/jobs").json()["jobs"]) == 3
    finally:
        lab2.stop()
    ref = foamlab.run(scene)
    assert len(series) == len(ref.rows)
    for got, want in zip(series, ref.rows, strict=True):
        assert [got["row"][c] for c in SERIES_COLUMNS] == [want[c] for c in SERIES_COLUMNS]


def test_bad_scheduler_address_is_a_clear_error(tmp_path):
    foamlab = os.path.join(os.path.dirname(sys.executable), "foamlab")
    base = [foamlab, "serve", "--data", str(tmp_path / "d"), "--port", "0"]
    env = {**os.environ, "FOAMLAB_SCHEDULER_TIMEOUT": "2"}
    t0 = time.monotonic()
    r = subprocess.run(base + ["--executor", "dask", "--scheduler", "tcp://127.0.0.1:9"],
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 1, r.stderr
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9 within 2 s" in r.stderr
    assert time.monotonic() - t0 < 30
    r = subprocess.run(base + ["--executor", "dask", "--scheduler", "nonsense"],
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2 and "scheduler: " in r.stderr and "nonsense" in r.stderr, r.stderr
    r = subprocess.run(base + ["--executor", "dask"], capture_output=True, text=True,
                       timeout=60, env={k: v for k, v in env.items()
                                        if k != "FOAMLAB_SCHEDULER"})
    assert r.returncode == 2 and "needs a scheduler address" in r.stderr, r.stderr
