"""Cancellation: a running job stops within 2 s; a queued job is cancelled at once."""

from __future__ import annotations

from tests.support.lab import cancel_within_two_seconds, first_event, follow, long_scene, wait_done


def test_cancel_running_job_within_two_seconds(http):
    jid = http.post("/api/jobs", json=long_scene()).json()["id"]
    first_event(http, jid, "progress")  # it is running in a worker
    assert http.get(f"/api/jobs/{jid}").json()["status"] == "running"
    cancel_within_two_seconds(http, jid)
    events = follow(http, jid)
    assert events[-1][1] == "done" and events[-1][2]["stop_reason"] == "cancelled"
    assert http.post(f"/api/jobs/{jid}/cancel").status_code == 409
    # the worker is free again: a new job runs
    assert http.get("/api/health").json()["ready"] == 2


def test_cancel_queued_job(http):
    running = [http.post("/api/jobs", json=long_scene(seed=s)).json()["id"] for s in (3, 4)]
    queued = http.post("/api/jobs", json=long_scene(seed=5)).json()["id"]
    try:
        for jid in running:
            first_event(http, jid, "progress")
        assert http.get(f"/api/jobs/{queued}").json()["status"] == "queued"
        r = http.post(f"/api/jobs/{queued}/cancel")
        assert r.status_code == 200 and r.json()["status"] == "cancelled"
        events = follow(http, queued)
        assert [e[1] for e in events][-2:] == ["status", "done"]
        assert "series" not in {e[1] for e in events}
    finally:
        for jid in running:
            http.post(f"/api/jobs/{jid}/cancel")
    for jid in running:
        assert wait_done(http, jid, timeout=10)["status"] == "cancelled"
