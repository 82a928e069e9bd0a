"""SIGKILL the worker process (as the OS does on out-of-memory) mid-job in a live lab: the
job is retried from its last checkpoint and ends with the series of an uninterrupted run,
bit for bit."""

from __future__ import annotations

import os
import signal

import foamlab
from foamlab.engine.observables import SERIES_COLUMNS
from tests.support.lab import LabServer, first_event, small_scene, wait_done, wait_for


def test_killed_worker_resumes_from_its_checkpoint(tmp_path):
    scene = small_scene(n=600, n_below=150, seed=11)
    scene["probes"] = {}
    server = LabServer(tmp_path / "data", workers=1,
                       env={"FOAMLAB_CHECKPOINT_EVERY": "1"}).start()
    try:
        with server.client() as http:
            jid = http.post("/api/jobs", json=scene).json()["id"]
            first_event(http, jid, "progress")
            wait_for(lambda: http.get(f"/api/jobs/{jid}").json()["checkpoint_at"],
                     timeout=60, what="a checkpoint")
            job = http.get(f"/api/jobs/{jid}").json()
            assert job["status"] == "running", job
            (pid,) = http.get("/api/health").json()["worker_pids"]
            os.kill(pid, signal.SIGKILL)
            job = wait_done(http, jid, timeout=180)
            assert job["status"] == "completed", job
            assert job["attempts"] == 2
            events = http.get(f"/api/jobs/{jid}/events").text
            assert "worker process died (exit code -9)" in events
            assert "attempt 2 of 3 resumes from its checkpoint" in events
            got = http.get(f"/api/jobs/{jid}/series").json()["series"]
            assert http.get("/api/health").json()["worker_pids"] != [pid]
    finally:
        server.stop()
    ref = foamlab.run(scene)
    assert len(got["N"]) == len(ref.rows)
    for c in SERIES_COLUMNS:
        assert got[c] == [r[c] for r in ref.rows], c
