"""Sweeps through the app with a fake executor: 201 with the jobs and their grid values,
422 naming the bad grid entry or the size limit, aggregate status, cancel (running and
queued), delete, the resumable event stream, the table."""

from __future__ import annotations

import pytest

from foamlab.client import parse_sse
from tests.scenes import tiny_coarsening
from tests.support.lab import wait_for

from .fakes import FakeExecutor, lab_client, settings_for, wait_finished

GRID = {"phi": [0.86, 0.9], "seed": [1, 2]}


def sweep_body(grid=None, **base):
    return {"base": {**tiny_coarsening(), **base}, "grid": grid or GRID}


def events(client, sid, last=None):
    headers = {} if last is None else {"Last-Event-ID": str(last)}
    with client.stream("GET", f"/api/sweeps/{sid}/events", headers=headers) as r:
        assert r.status_code == 200
        return list(parse_sse(r.iter_lines()))


def test_submit_runs_every_point_as_a_job(client):
    r = client.post("/api/sweeps", json=sweep_body())
    assert r.status_code == 201, r.text
    sw = r.json()
    assert r.headers["location"] == f"/api/sweeps/{sw['id']}"
    assert [j["values"] for j in sw["jobs"]] == [
        {"phi": 0.86, "seed": 1}, {"phi": 0.86, "seed": 2}, {"phi": 0.9, "seed": 1},
        {"phi": 0.9, "seed": 2}]
    assert sw["points"] == 4 and sw["fields"] == ["phi", "seed"]
    for j in sw["jobs"]:
        job = wait_finished(client, j["job_id"])
        assert job["kind"] == "run" and job["status"] == "completed"
        scene = client.get(f"/api/jobs/{j['job_id']}/scene").json()
        assert (scene["phi"], scene["seed"]) == (j["values"]["phi"], j["values"]["seed"])
    got = client.get(f"/api/sweeps/{sw['id']}").json()
    assert got["status"] == "completed" and got["progress"] == 1.0
    assert got["counts"]["completed"] == 4 and got["finished_at"] is not None
    assert got["jobs"][0]["summary"]["stop_reason"] == "completed"
    listed = client.get("/api/sweeps").json()
    assert listed["count"] == 1 and listed["sweeps"][0]["jobs"] is None
    # the table: grid values, job ids, summary numbers
    table = client.get(f"/api/sweeps/{sw['id']}/table").json()
    assert table["count"] == 4 and table["columns"][:4] == ["index", "label", "phi", "seed"]
    assert [r["run"] for r in table["points"]] == [j["job_id"] for j in sw["jobs"]]
    assert table["points"][3]["final_z"] == 0.3  # the fake's last series row
    csv = client.get(f"/api/sweeps/{sw['id']}/table?format=csv")
    assert csv.headers["content-type"].startswith("text/csv")
    lines = csv.text.strip().split("\r\n")
    assert len(lines) == 5 and lines[1].startswith("0,phi=0.86_seed=1,0.86,1,completed,")


@pytest.mark.parametrize("grid, field", [
    ({"physics.epsilon": [0.1, 0.2, -1]}, "grid.physics.epsilon[2]"),
    ({"physics.nope": [1]}, "grid.physics.nope"),
    ({"phi": "0.9"}, "grid.phi"),
    ({"zip": {"phi": [0.8], "seed": [1, 2]}}, "grid.zip"),
])
def test_bad_grid_entry_is_named_and_nothing_is_queued(client, grid, field):
    r = client.post("/api/sweeps", json=sweep_body(grid))
    assert r.status_code == 422
    assert [e["field"] for e in r.json()["detail"]] == [field], r.json()
    assert client.get("/api/jobs").json()["count"] == 0
    assert client.get("/api/sweeps").json()["count"] == 0


def test_bad_body_base_and_size_limit(client, monkeypatch):
    r = client.post("/api/sweeps", json={"base": tiny_coarsening(), "grid": GRID, "x": 1})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "x"
    r = client.post("/api/sweeps", json={"grid": GRID})
    assert r.json()["detail"] == [{"field": "base", "msg": "Field required"}]
    r = client.post("/api/sweeps", json=sweep_body(n=0))
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "base.n"
    r = client.post("/api/sweeps", json=sweep_body({"seed": list(range(40)),
                                                     "phi": [0.8 + i / 1000 for i in range(30)]}))
    assert r.status_code == 422
    (err,) = r.json()["detail"]
    assert err["field"] == "grid" and "1200 points" in err["msg"] and "1000" in err["msg"]
    monkeypatch.setenv("FOAMLAB_MAX_SWEEP_POINTS", "3")
    r = client.post("/api/sweeps", json=sweep_body())
    assert r.status_code == 422 and "at most 3" in r.json()["detail"][0]["msg"]


def test_cancel_stops_running_and_queued_then_delete(tmp_path):
    fake = FakeExecutor(workers=1, hold=True)
    with lab_client(settings_for(tmp_path / "data"), fake) as client:
        sw = client.post("/api/sweeps", json=sweep_body()).json()
        first = sw["jobs"][0]["job_id"]
        wait_for(lambda: client.get(f"/api/jobs/{first}").json()["status"] == "running")
        got = client.get(f"/api/sweeps/{sw['id']}").json()
        assert got["status"] == "running" and got["counts"] == {
            "queued": 3, "running": 1, "completed": 0, "failed": 0, "cancelled": 0}
        # a running sweep cannot be deleted
        assert client.delete(f"/api/sweeps/{sw['id']}").status_code == 409
        r = client.post(f"/api/sweeps/{sw['id']}/cancel")
        assert r.status_code == 200
        for j in sw["jobs"]:
            assert wait_finished(client, j["job_id"])["status"] == "cancelled"
        assert len(fake.tasks) == 1  # the queued points never started
        got = client.get(f"/api/sweeps/{sw['id']}").json()
        assert got["status"] == "cancelled" and got["counts"]["cancelled"] == 4
        assert client.post(f"/api/sweeps/{sw['id']}/cancel").status_code == 409
        job_dir = tmp_path / "data" / "jobs" / first
        assert client.delete(f"/api/sweeps/{sw['id']}").status_code == 204
        assert client.get(f"/api/sweeps/{sw['id']}").status_code == 404
        assert client.get("/api/jobs").json()["count"] == 0
        assert not job_dir.exists()
        assert client.get("/api/sweeps/" + "0" * 32).status_code == 404
        assert client.get("/api/sweeps/nope").status_code == 404


def test_event_stream_follows_all_points_and_resumes(client):
    sw = client.post("/api/sweeps", json=sweep_body()).json()
    evs = events(client, sw["id"])
    assert evs[-1].event == "done" and evs[-1].data["status"] == "completed"
    done = [e for e in evs if e.event == "point_done"]
    assert sorted(e.data["index"] for e in done) == [0, 1, 2, 3]
    assert {e.data["job_id"] for e in done} == {j["job_id"] for j in sw["jobs"]}
    assert {e.event for e in evs} == {"point_status", "point_progress", "point_done", "done"}
    ids = [e.id for e in evs[:-1]]
    assert ids == sorted(set(ids))
    # resuming after an id gives exactly the rest
    rest = events(client, sw["id"], last=ids[5])
    assert [e.id for e in rest[:-1]] == ids[6:] and rest[-1].event == "done"


def test_sweep_points_do_not_fill_the_job_queue(tmp_path, monkeypatch):
    fake = FakeExecutor(workers=1, hold=True)
    settings = settings_for(tmp_path / "data", max_queued=2)
    with lab_client(settings, fake) as client:
        sw = client.post("/api/sweeps", json=sweep_body()).json()
        plain = client.post("/api/jobs", json=tiny_coarsening())
        assert plain.status_code == 201
        monkeypatch.setenv("FOAMLAB_MAX_SWEEP_POINTS", "4")
        r = client.post("/api/sweeps", json=sweep_body())
        assert r.status_code == 429 and "sweep points are queued" in r.json()["detail"]
        client.post(f"/api/sweeps/{sw['id']}/cancel")
        client.post(f"/api/jobs/{plain.json()['id']}/cancel")
        for jid in [j["job_id"] for j in sw["jobs"]] + [plain.json()["id"]]:
            wait_finished(client, jid)


def test_openapi_documents_the_sweep_routes(client):
    spec = client.get("/api/openapi.json").json()
    paths = spec["paths"]
    for p in ("/api/sweeps", "/api/sweeps/{sweep_id}", "/api/sweeps/{sweep_id}/cancel",
              "/api/sweeps/{sweep_id}/events", "/api/sweeps/{sweep_id}/table"):
        assert p in paths, p
    body = paths["/api/sweeps"]["post"]["requestBody"]["content"]["application/json"]
    assert "grid" in body["example"] and "physics.epsilon" in body["example"]["grid"]


def test_a_point_says_which_sweep_it_belongs_to(client):
    sw = client.post("/api/sweeps", json=sweep_body({"seed": [1, 2]})).json()
    for k, point in enumerate(sw["jobs"]):
        job = client.get(f"/api/jobs/{point['job_id']}").json()
        assert job["sweep"] == sw["id"] and job["sweep_index"] == k
        assert job["links"]["sweep"] == f"/api/sweeps/{sw['id']}"
    listed = {j["id"]: j for j in client.get("/api/jobs").json()["jobs"]}
    assert {listed[p["job_id"]]["sweep"] for p in sw["jobs"]} == {sw["id"]}
    single = client.post("/api/jobs", json=tiny_coarsening()).json()["id"]
    job = client.get(f"/api/jobs/{single}").json()
    assert job["sweep"] is None and "sweep" not in job["links"]
