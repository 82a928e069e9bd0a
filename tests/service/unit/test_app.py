"""The app in process with a fake executor: a scripted run goes through recorder and store to
the routes; recovery after a crash; the job-kinds table decides links and result routes."""

from __future__ import annotations

import json

from foamlab.client import parse_sse
from foamlab.engine.observables import SERIES_COLUMNS
from foamlab.scene import load_scene
from foamlab.service.store import Store
from foamlab.service.store.repo import insert_event, insert_job, new_job_id, update_job
from tests.support.lab import small_scene, wait_for

from .fakes import FakeExecutor, lab_client, settings_for, wait_finished


def events_of(client, job_id: str) -> list:
    with client.stream("GET", f"/api/jobs/{job_id}/events") as r:
        assert r.status_code == 200
        return list(parse_sse(r.iter_lines()))


def test_scripted_run_is_stored_and_served(client, fake):
    r = client.post("/api/jobs", json=small_scene())
    assert r.status_code == 201 and r.headers["location"] == f"/api/jobs/{r.json()['id']}"
    jid = r.json()["id"]
    job = wait_finished(client, jid)
    assert job["status"] == "completed" and job["progress"] == 1.0 and job["attempts"] == 1
    assert fake.tasks[0].kind == "run" and fake.tasks[0].scene["n"] == 150
    events = events_of(client, jid)
    kinds = [e.event for e in events]
    assert kinds[:2] == ["status", "status"] and kinds[-1] == "done"
    assert [e.data["status"] for e in events[:2]] == ["queued", "running"]
    assert [e.id for e in events] == sorted({e.id for e in events})
    # series: stored in index order, equal to the stream
    series = client.get(f"/api/jobs/{jid}/series").json()
    streamed = [e.data["row"] for e in events if e.event == "series"]
    assert series["rows"] == 4 and series["columns"] == list(SERIES_COLUMNS)
    assert series["series"]["N"] == [r["N"] for r in streamed] == [30, 29, 28, 27]
    # every snapshot stored (the stream carries a throttled subset, the last one included)
    snaps = client.get(f"/api/jobs/{jid}/snapshots").json()
    assert [s["index"] for s in snaps] == [0, 1, 2, 3] and snaps[-1]["n"] == 27
    last = [e.data for e in events if e.event == "snapshot"][-1]
    assert last["index"] == 3 and last["encoding"] == "base64"
    full = client.get(f"/api/jobs/{jid}/snapshots/3").json()
    assert len(full["radii"]) == 27 and full["radius_pdf"]["x"] == [0.5, 1.0]
    assert client.get(f"/api/jobs/{jid}/gstar").json()[0]["g_prime"] == [1.0, 2.0]
    prov = client.get(f"/api/jobs/{jid}/provenance").json()
    assert prov["foamlab"] == "test" and prov["service"]["executor"] == "fake"
    assert prov["timings"]["attempts"] == 1
    h = client.get("/api/health").json()
    assert h["executor"] == "fake" and h["running"] == 0 and h["queued"] == 0


def test_archive_round_trip(client):
    jid = client.post("/api/jobs", json=small_scene()).json()["id"]
    wait_finished(client, jid)
    blob = client.get(f"/api/jobs/{jid}/archive").content
    r = client.post("/api/jobs/import", content=blob,
                    headers={"Content-Type": "application/zip"})
    assert r.status_code == 201, r.text
    new = r.json()
    assert new["origin"] == "imported" and new["status"] == "completed"
    for what in ("series", "gstar"):
        assert client.get(f"/api/jobs/{new['id']}/{what}").json() == \
            client.get(f"/api/jobs/{jid}/{what}").json()
    old_snaps = client.get(f"/api/jobs/{jid}/snapshots").json()
    new_snaps = client.get(f"/api/jobs/{new['id']}/snapshots").json()
    assert [(s["t"], s["n"]) for s in new_snaps] == [(s["t"], s["n"]) for s in old_snaps]
    a = client.get(f"/api/jobs/{jid}/snapshots/2").json()
    b = client.get(f"/api/jobs/{new['id']}/snapshots/2").json()
    assert a == b  # arrays and meta (radius_pdf included) come back unchanged
    # listed newest first: the import was queued after the run
    listed = [j["id"] for j in client.get("/api/jobs").json()["jobs"]]
    assert listed.index(new["id"]) < listed.index(jid)


def test_queue_order_cancel_and_delete(tmp_path):
    fake = FakeExecutor(hold=True)
    with lab_client(settings_for(tmp_path / "data"), fake) as client:
        first, second = (client.post("/api/jobs", json=small_scene(seed=s)).json()["id"]
                         for s in (1, 2))
        assert client.get(f"/api/jobs/{second}").json()["status"] == "queued"
        job = client.post(f"/api/jobs/{second}/cancel").json()
        assert job["status"] == "cancelled" and job["message"] == "cancelled while queued"
        assert client.delete(f"/api/jobs/{first}").status_code == 409  # still running
        job = client.post(f"/api/jobs/{first}/cancel").json()
        assert job["cancel_requested"] is True
        job = wait_finished(client, first)
        assert job["status"] == "cancelled" and job["error"] is None
        assert client.post(f"/api/jobs/{first}/cancel").status_code == 409
        assert client.delete(f"/api/jobs/{first}").status_code == 204
        assert client.get(f"/api/jobs/{first}").status_code == 404
        assert not (tmp_path / "data" / "jobs" / first).exists()


def test_interrupted_jobs_are_requeued_with_their_kinds_restart_rule(tmp_path):
    """Rows a killed server left 'running': a run resumes (from the start without a
    checkpoint), a study runs again from the start, one interrupted too often fails."""
    data = tmp_path / "data"
    scene = load_scene(small_scene())
    store = Store(data)
    ids = [new_job_id() for _ in range(3)]

    def crashed(con):
        for jid, kind, attempts in zip(ids, ("run", "accuracy", "run"), (1, 1, 3), strict=True):
            insert_job(con, jid, scene, kind=kind, params={"tols": [1e-3]} if kind != "run"
                       else None)
            update_job(con, jid, status="running", attempts=attempts)
            insert_event(con, jid, "status", json.dumps({"status": "running"}))

    store.call(crashed)
    store.close()
    fake = FakeExecutor(workers=1, hold=True)
    with lab_client(settings_for(data, max_attempts=3), fake) as client:
        run, study, tired = (client.get(f"/api/jobs/{j}").json() for j in ids)
        assert tired["status"] == "failed" and "interrupted 3 times" in tired["error"]
        assert run["status"] == "running" and study["status"] == "queued"
        fake.release(ids[0])
        assert wait_finished(client, ids[0])["attempts"] == 2
        notes = [e.data.get("message", "") for e in events_of(client, ids[0])
                 if e.event == "status"]
        assert any("before a checkpoint: running again from the start" in m for m in notes)
        # the study follows on the freed worker, as a study, attempt 2
        wait_for(lambda: client.get(f"/api/jobs/{ids[1]}").json()["status"] == "running", 10,
                 "the study runs")
        assert [t.kind for t in fake.tasks] == ["run", "accuracy"]
        assert fake.tasks[1].attempt == 2 and fake.tasks[1].params == {"tols": [1e-3]}
        assert client.post(f"/api/jobs/{ids[1]}/cancel").json()["cancel_requested"] is True
        assert wait_finished(client, ids[1])["status"] == "cancelled"
        notes = [e.data.get("message", "") for e in events_of(client, ids[1])
                 if e.event == "status"]
        assert any("the accuracy study runs again from the start" in m for m in notes)


def test_links_and_result_routes_follow_the_job_kind(client, fake):
    jid = client.post("/api/jobs", json=small_scene()).json()["id"]
    run = wait_finished(client, jid)
    assert set(run["links"]) == {"self", "events", "cancel", "series", "snapshots", "gstar",
                                 "archive"}
    r = client.get(f"/api/jobs/{jid}/accuracy")
    assert r.status_code == 404 and "is a run, not an accuracy study" in r.json()["detail"]

    def study(task):
        return [("frame", "accuracy", {"index": 0, "row": {"method": "pc2", "role": "reference",
                                                          "ok": True}}),
                ("frame", "done", {"ok": True, "stop_reason": "completed", "kind": "accuracy",
                                   "rows": 1}),
                ("end", None)]

    fake.script = study
    body = {"scene": small_scene(), "tols": [1e-3], "dts": [], "ref_tol": 1e-6}
    r = client.post("/api/accuracy", json=body)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    job = wait_finished(client, sid)
    assert job["kind"] == "accuracy" and set(job["links"]) == {"self", "events", "cancel",
                                                                "accuracy"}
    assert fake.tasks[-1].kind == "accuracy" and fake.tasks[-1].params["tols"] == [1e-3]
    rows = client.get(f"/api/jobs/{sid}/accuracy").json()
    assert rows["count"] == 1 and rows["rows"][0]["role"] == "reference"
    r = client.get(f"/api/jobs/{sid}/archive")
    assert r.status_code == 404 and "accuracy study has no run archive" in r.json()["detail"]
    only = client.get("/api/jobs", params={"kind": "accuracy"}).json()["jobs"]
    assert [j["id"] for j in only] == [sid]
