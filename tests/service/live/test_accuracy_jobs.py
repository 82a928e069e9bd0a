"""Accuracy studies as jobs (POST /api/accuracy): a tiny study streams one ``accuracy`` event
per run and stores the rows (JSON = CSV = stream); bad bodies get 422 naming each field; a
study is cancelled within 2 s also in the middle of a run; cancelled is not an error; DELETE
removes finished jobs (409 while queued or running)."""

from __future__ import annotations

import csv
import io

import pytest

from foamlab.studies.accuracy import COLUMNS
from tests.scenes import tiny_coarsening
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

TINY = tiny_coarsening("tiny study", n=50)
STUDY = {"scene": TINY, "tols": [1e-3, 1e-4], "dts": [0.1], "ref_tol": 1e-7}


def long_study() -> dict:
    """A study whose reference run alone takes minutes (no preparation stages: the first run
    starts at once): always cancelled."""
    s = {"name": "long study", "seed": 4, "dim": 2, "n": 1500, "phi": 0.9,
         "physics": {"epsilon": 0.01},
         "stages": [{"effects": ["elastic", "gas_film"],
                     "until": {"n_below": 5, "t_star": 10_000}}],
         "output": {"series_dt_star": 0.1, "snapshots": 0}}
    return {"scene": s, "tols": [1e-3, 1e-4], "dts": [0.1], "ref_tol": 1e-10}


@pytest.fixture(scope="module")
def study(lab):
    with lab.client() as http:
        r = http.post("/api/accuracy", json=STUDY)
        assert r.status_code == 201, r.text
        job = r.json()
        events = follow(http, job["id"], timeout=120)
        return job, events


def test_tiny_study_streams_rows_and_stores_them(study, http):
    job, events = study
    assert job["kind"] == "accuracy" and job["status"] in ("queued", "running")
    assert job["params"]["tols"] == [1e-3, 1e-4] and job["links"]["accuracy"].endswith(
        "/accuracy")
    kinds = [e[1] for e in events]
    ids = [e[0] for e in events]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    assert kinds[0] == "status" and kinds[-1] == "done" and "progress" in kinds
    assert "series" not in kinds and "snapshot" not in kinds
    acc = [e[2] for e in events if e[1] == "accuracy"]
    # reference, two tolerances, one dt: one event each, in order
    assert [a["index"] for a in acc] == [0, 1, 2, 3]
    assert [(a["row"]["method"], a["row"]["role"]) for a in acc] == [
        ("pc2", "reference"), ("pc2", "tol"), ("pc2", "tol"), ("euler", "dt")]
    assert acc[0]["row"]["err_N"] == 0.0 and all(a["row"]["ok"] for a in acc)
    prog = [e[2]["progress"] for e in events if e[1] == "progress"]
    assert all(0.0 <= p <= 1.0 for p in prog)
    done = events[-1][2]
    assert done["status"] == "completed" and done["rows"] == 4 and done["kind"] == "accuracy"

    j = http.get(f"/api/jobs/{job['id']}").json()
    assert j["status"] == "completed" and j["progress"] == 1.0 and j["error"] is None
    stored = http.get(f"/api/jobs/{job['id']}/accuracy").json()
    assert stored["columns"] == list(COLUMNS) and stored["count"] == 4
    assert stored["rows"] == [{c: a["row"].get(c) for c in COLUMNS} for a in acc]
    text = http.get(f"/api/jobs/{job['id']}/accuracy", params={"format": "csv"})
    assert text.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(text.text)))
    assert list(rows[0].keys()) == list(COLUMNS) and len(rows) == 4
    assert float(rows[1]["tol"]) == 1e-3 and rows[3]["tol"] == "" and float(rows[3]["dt"]) == 0.1
    assert float(rows[2]["wall_s"]) == pytest.approx(stored["rows"][2]["wall_s"])
    # listed with its kind; the filter works; a run is not a study
    listed = {x["id"]: x for x in http.get("/api/jobs").json()["jobs"]}
    assert listed[job["id"]]["kind"] == "accuracy"
    only = http.get("/api/jobs", params={"kind": "accuracy"}).json()["jobs"]
    assert only and all(x["kind"] == "accuracy" for x in only)
    assert http.get(f"/api/jobs/{job['id']}/scene").json()["n"] == 50
    assert http.get(f"/api/jobs/{job['id']}/archive").status_code == 404


BAD = [
    ("tols not numbers", {"tols": ["a"]}, "tols[0]"),
    ("negative tol", {"tols": [1e-3, -1e-4]}, "tols[1]"),
    ("empty tols", {"tols": []}, "tols"),
    ("too many tols", {"tols": [10.0 ** -k for k in range(1, 15)], "ref_tol": 1e-16}, "tols"),
    ("ref_tol not tighter", {"ref_tol": 1e-3}, "ref_tol"),
    ("zero dt", {"dts": [0.1, 0.0]}, "dts[1]"),
    ("too many dts", {"dts": [0.01 * k for k in range(1, 20)]}, "dts"),
    ("one epsilon", {"epsilons": [0.01]}, "epsilons"),
    ("unknown key", {"tolerances": [1e-3]}, "tolerances"),
    ("bool as ref_tol", {"ref_tol": True}, "ref_tol"),
    ("n above MAX_N", {"scene": {**TINY, "n": 50_000}}, "scene.n"),
    ("bad scene field", {"scene": {**TINY, "phi": 1.5}}, "scene.phi"),
    ("no gas stage", {"scene": {**TINY, "stages": TINY["stages"][:2]}}, "scene.stages"),
    ("no scene", {"scene": None}, "scene"),
]


@pytest.mark.parametrize("name,change,field", BAD, ids=[b[0] for b in BAD])
def test_bad_study_bodies_get_422_naming_the_field(http, name, change, field):
    before = http.get("/api/jobs").json()["count"]
    body = {**STUDY, **change}
    if change.get("scene", 0) is None:
        body.pop("scene")
    r = http.post("/api/accuracy", json=body)
    assert r.status_code == 422, (name, r.text)
    fields = [d["field"] for d in r.json()["detail"]]
    assert field in fields, (name, r.json())
    assert all(set(d) == {"field", "msg"} for d in r.json()["detail"])
    assert http.get("/api/jobs").json()["count"] == before


def test_study_body_must_be_a_json_object(http):
    assert http.post("/api/accuracy", json=[1, 2]).status_code == 422
    assert http.post("/api/accuracy", content=b'{"scene": ',
                     headers={"Content-Type": "application/json"}).status_code == 400
    assert http.post("/api/accuracy", content=b"scene=1",
                     headers={"Content-Type": "application/x-www-form-urlencoded"}
                     ).status_code == 415


def test_cancel_a_study_inside_a_run_within_two_seconds(http):
    jid = http.post("/api/accuracy", json=long_study()).json()["id"]
    # wait until the reference run itself reports progress (cancel reaches inside a run)
    first_event(http, jid, "progress", where=lambda d: d.get("run_progress", 0) > 0)
    job = cancel_within_two_seconds(http, jid)
    # a cancel is not an error
    assert job["error"] is None and "cancel" in (job["message"] or "")
    done = follow(http, jid)[-1]
    assert done[1] == "done" and done[2]["stop_reason"] == "cancelled"
    assert http.get(f"/api/jobs/{jid}/accuracy").json()["count"] == 0
    # it ended cooperatively (not by killing the worker): both workers are ready at once
    assert http.get("/api/health").json()["ready"] == 2


def test_cancelled_run_is_not_an_error(http):
    jid = http.post("/api/jobs", json=long_scene(seed=11)).json()["id"]
    first_event(http, jid, "progress")
    assert http.post(f"/api/jobs/{jid}/cancel").status_code == 200
    job = wait_done(http, jid, timeout=10)
    assert job["status"] == "cancelled" and job["error"] is None
    assert job["message"] == "cancelled by request"
    listed = {x["id"]: x for x in http.get("/api/jobs").json()["jobs"]}
    assert listed[jid]["error"] is None
    # queued, then cancelled: no error either
    blockers = [http.post("/api/jobs", json=long_scene(seed=s)).json()["id"] for s in (12, 13)]
    queued = http.post("/api/jobs", json=small_scene()).json()["id"]
    try:
        for b in blockers:
            first_event(http, b, "progress")
        job = http.post(f"/api/jobs/{queued}/cancel").json()
        assert job["status"] == "cancelled" and job["error"] is None
        assert job["message"] == "cancelled while queued"
    finally:
        for b in blockers:
            http.post(f"/api/jobs/{b}/cancel")
    for b in blockers:
        assert wait_done(http, b, timeout=10)["status"] == "cancelled"


def test_delete_finished_job_and_409_while_running(lab, http):
    jid = http.post("/api/jobs", json=small_scene(n=60, n_below=45, probes={})).json()["id"]
    assert wait_done(http, jid)["status"] == "completed"
    job_dir = lab.data_dir / "jobs" / jid
    assert job_dir.is_dir()  # its snapshots
    r = http.delete(f"/api/jobs/{jid}")
    assert r.status_code == 204
    assert http.get(f"/api/jobs/{jid}").status_code == 404
    assert http.get(f"/api/jobs/{jid}/events").status_code == 404
    assert jid not in {x["id"] for x in http.get("/api/jobs").json()["jobs"]}
    assert not job_dir.exists()
    assert http.delete(f"/api/jobs/{jid}").status_code == 404
    # queued or running: 409, cancel first; then it can go
    running = http.post("/api/jobs", json=long_scene(seed=14)).json()["id"]
    first_event(http, running, "progress")
    r = http.delete(f"/api/jobs/{running}")
    assert r.status_code == 409 and "cancel" in r.json()["detail"]
    assert http.post(f"/api/jobs/{running}/cancel").status_code == 200
    assert wait_done(http, running, timeout=10)["status"] == "cancelled"
    assert http.delete(f"/api/jobs/{running}").status_code == 204
    wait_for(lambda: http.get(f"/api/jobs/{running}").status_code == 404, 5, "deleted")


def test_delete_a_finished_study(study, http):
    job, _ = study
    assert http.delete(f"/api/jobs/{job['id']}").status_code == 204
    assert http.get(f"/api/jobs/{job['id']}/accuracy").status_code == 404


def test_interrupted_study_runs_again_after_a_restart(tmp_path):
    """SIGKILL while a study runs (after its first row): the restarted lab runs it again from
    the start; the stored rows are the first attempt's plus the rerun's others, each once."""
    scene = {**TINY, "n": 60, "name": "restart study"}
    body = {"scene": scene, "tols": [1e-3, 1e-4], "dts": [0.1, 0.002], "ref_tol": 1e-8}
    server = LabServer(tmp_path / "data", workers=1).start()
    try:
        with server.client() as http:
            jid = http.post("/api/accuracy", json=body).json()["id"]
            first = first_event(http, jid, "accuracy", timeout=90)
            assert first[2]["index"] == 0
            server.kill()
        server.start()
        with server.client() as http:
            job = wait_done(http, jid, timeout=120)
            assert job["status"] == "completed" and job["attempts"] == 2, job
            events = follow(http, jid)
            ids = [e[0] for e in events]
            assert ids == sorted(ids) and len(set(ids)) == len(ids)
            assert any("again from the start" in (e[2].get("message") or "")
                       for e in events if e[1] == "status")
            idx = [e[2]["index"] for e in events if e[1] == "accuracy"]
            assert idx == [0, 1, 2, 3, 4]
            rows = http.get(f"/api/jobs/{jid}/accuracy").json()["rows"]
            assert rows[0] == first[2]["row"]  # the first attempt's reference row is kept
            assert [r["role"] for r in rows] == ["reference", "tol", "tol", "dt", "dt"]
    finally:
        server.stop()
