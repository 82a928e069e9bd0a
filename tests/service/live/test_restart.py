"""SIGKILL the server mid-run and start it again on the same data folder: finished data is
identical, the queued job runs, the interrupted job resumes from its checkpoint and ends with
the same series as an uninterrupted run."""

from __future__ import annotations

import os

import foamlab
from foamlab.engine.observables import SERIES_COLUMNS
from tests.support.lab import (
    LabServer,
    first_event,
    follow,
    long_scene,
    small_scene,
    wait_done,
    wait_for,
)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def no_probes(scene: dict) -> dict:
    """The scene without its G* probes: shorter, for the jobs that are interrupted (the
    finished job before the kill keeps them, so its stored G* is compared too)."""
    scene["probes"] = {}
    return scene


def resumable_scene() -> dict:
    """~15 s on one core: long enough for checkpoints before the kill."""
    return no_probes(small_scene(n=700, n_below=150, seed=7))


def test_sigkill_and_restart_keeps_everything(tmp_path):
    data = tmp_path / "data"
    env = {"FOAMLAB_CHECKPOINT_EVERY": "1"}
    server = LabServer(data, workers=1, env=env).start()
    try:
        with server.client() as http:
            done_id = http.post("/api/jobs", json=small_scene(seed=3)).json()["id"]
            assert wait_done(http, done_id)["status"] == "completed"
            done_events = follow(http, done_id)
            done_series = http.get(f"/api/jobs/{done_id}/series").json()
            done_gstar = http.get(f"/api/jobs/{done_id}/gstar").json()
            assert done_gstar and all(p["omega"] for p in done_gstar)
            done_job = http.get(f"/api/jobs/{done_id}").json()

            scene = resumable_scene()
            run_id = http.post("/api/jobs", json=scene).json()["id"]
            queued_id = http.post("/api/jobs", json=no_probes(small_scene(seed=4))).json()["id"]
            first_event(http, run_id, "progress")
            # a checkpoint was written and some series rows are stored
            wait_for(lambda: http.get(f"/api/jobs/{run_id}").json()["checkpoint_at"],
                     timeout=60, what="a checkpoint")
            before = follow(http, run_id, stop_after=20)  # what a client saw so far
            assert http.get(f"/api/jobs/{run_id}").json()["status"] == "running"
            assert http.get(f"/api/jobs/{queued_id}").json()["status"] == "queued"
            pids = http.get("/api/health").json()["worker_pids"]
            assert len(pids) == 1
        server.kill()
        # the workers notice that the server is gone and exit (no orphan keeps computing)
        wait_for(lambda: not any(_alive(p) for p in pids), timeout=10, what="workers exit")
    finally:
        server.stop()

    server2 = LabServer(data, workers=1, env=env).start()
    try:
        with server2.client() as http:
            # finished data: identical, event by event
            assert follow(http, done_id) == done_events
            assert http.get(f"/api/jobs/{done_id}/series").json() == done_series
            assert http.get(f"/api/jobs/{done_id}/gstar").json() == done_gstar
            assert http.get(f"/api/jobs/{done_id}").json() == done_job
            # the interrupted job resumes; its stream continues from where a client stopped
            rest = follow(http, run_id, last_id=before[-1][0])
            job = http.get(f"/api/jobs/{run_id}").json()
            assert job["status"] == "completed", job
            assert job["attempts"] == 2
            full = follow(http, run_id)
            assert full[: len(before)] == before  # nothing stored before the kill changed
            assert full == before + rest
            ids = [e[0] for e in full]
            assert ids == sorted(set(ids))
            resumed = [e for e in full if e[1] == "status" and e[2].get("attempt") == 2]
            assert resumed and resumed[0][2].get("resumed_from_checkpoint") is True
            series = [e[2] for e in full if e[1] == "series"]
            assert [d["index"] for d in series] == list(range(len(series)))  # no dup, no gap
            # bit-identical to a run that was never interrupted
            ref = foamlab.run(scene)
            assert len(series) == len(ref.rows)
            for got, want in zip(series, ref.rows, strict=True):
                assert [got["row"][c] for c in SERIES_COLUMNS] == \
                    [want[c] for c in SERIES_COLUMNS]
            # the job that was queued at the kill ran after the restart
            assert wait_done(http, queued_id)["status"] == "completed"
    finally:
        server2.stop()



def test_unresumable_job_fails_with_the_reason(tmp_path):
    data = tmp_path / "data"
    env = {"FOAMLAB_CHECKPOINT_EVERY": "1"}
    server = LabServer(data, workers=1, env=env).start()
    try:
        with server.client() as http:
            jid = http.post("/api/jobs", json=long_scene()).json()["id"]
            wait_for(lambda: http.get(f"/api/jobs/{jid}").json()["checkpoint_at"],
                     timeout=60, what="a checkpoint")
        server.kill()
    finally:
        server.stop()
    for f in (data / "jobs" / jid).glob("checkpoint-*.npz"):
        f.write_bytes(b"not a checkpoint")  # damaged on disk
    server2 = LabServer(data, workers=1, env=env).start()
    try:
        with server2.client() as http:
            job = wait_done(http, jid, timeout=60)
            assert job["status"] == "failed"
            assert "cannot resume from the checkpoint" in job["error"], job["error"]
            assert http.get("/api/health").json()["running"] == 0
    finally:
        server2.stop()
