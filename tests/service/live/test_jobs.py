"""Submit -> follow the stream to its end -> fetch results; the streamed data equals the
stored data and the CLI's run-folder format."""

from __future__ import annotations

import csv
import io
import json
import zipfile

import numpy as np
import pytest

from foamlab.engine.observables import SERIES_COLUMNS
from tests.support.lab import follow, small_scene, wait_done


@pytest.fixture(scope="module")
def finished(lab):
    """One small job run to its end, with the events streamed while it ran."""
    with lab.client() as http:
        r = http.post("/api/jobs", json=small_scene())
        assert r.status_code == 201, r.text
        job = r.json()
        assert job["status"] in ("queued", "running")
        assert r.headers["location"] == f"/api/jobs/{job['id']}"
        events = follow(http, job["id"])
        return job["id"], events


def test_stream_runs_to_done_with_increasing_ids(finished, http):
    jid, events = finished
    ids = [e[0] for e in events]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    kinds = [e[1] for e in events]
    assert kinds[0] == "status" and events[0][2]["status"] == "queued"
    assert kinds[-1] == "done" and events[-1][2]["status"] == "completed"
    assert {"status", "progress", "series", "snapshot", "gstar", "done"} <= set(kinds)
    job = http.get(f"/api/jobs/{jid}").json()
    assert job["status"] == "completed" and job["progress"] == 1.0
    assert job["started_at"] >= job["created_at"] and job["finished_at"] >= job["started_at"]
    assert job["summary"]["ok"] is True and job["summary"]["stop_reason"] == "completed"


def test_streamed_series_equals_stored_series(finished, http):
    jid, events = finished
    streamed = [e[2] for e in events if e[1] == "series"]
    assert [d["index"] for d in streamed] == list(range(len(streamed)))
    stored = http.get(f"/api/jobs/{jid}/series").json()
    assert stored["columns"] == list(SERIES_COLUMNS)
    assert stored["rows"] == len(streamed)
    for c in SERIES_COLUMNS:
        assert stored["series"][c] == [d["row"][c] for d in streamed]
    # CSV: the CLI's format, same numbers
    text = http.get(f"/api/jobs/{jid}/series", params={"format": "csv"}).text
    rows = list(csv.DictReader(io.StringIO(text)))
    assert [float(r["t_star"]) for r in rows] == [d["row"]["t_star"] for d in streamed]
    assert rows[0]["t"] == "0.0"
    # N falls to the stop condition, and the rows are the engine's (t = 0 first)
    assert streamed[0]["row"]["N"] == 150 and streamed[-1]["row"]["N"] < 60


def test_snapshots_compact_in_stream_exact_on_request(finished, http):
    from foamlab.client import decode_snapshot

    jid, events = finished
    snaps = http.get(f"/api/jobs/{jid}/snapshots").json()
    job = http.get(f"/api/jobs/{jid}").json()
    assert len(snaps) == job["summary"]["snapshots"] == 20
    streamed = [e[2] for e in events if e[1] == "snapshot"]
    assert 1 <= len(streamed) <= len(snaps)  # throttled: a subset, the last one included
    assert streamed[-1]["index"] == snaps[-1]["index"]
    last = decode_snapshot(streamed[-1])
    assert last["positions"].dtype == np.float32 and last["positions"].shape == (last["n"], 2)
    r = http.get(f"/api/jobs/{jid}/snapshots/{snaps[-1]['index']}", params={"format": "npz"})
    with np.load(io.BytesIO(r.content), allow_pickle=False) as z:
        full = {k: z[k] for k in z.files}
    assert full["positions"].dtype == np.float64
    np.testing.assert_array_equal(last["positions"], full["positions"].astype(np.float32))
    np.testing.assert_array_equal(last["ids"], full["ids"])
    js = http.get(f"/api/jobs/{jid}/snapshots/{snaps[-1]['index']}").json()
    assert js["radii"] == full["radii"].tolist()
    assert http.get(f"/api/jobs/{jid}/snapshots/9999").status_code == 404


def test_gstar_stored_equals_streamed(finished, http):
    jid, events = finished
    streamed = [e[2] for e in events if e[1] == "gstar"]
    stored = http.get(f"/api/jobs/{jid}/gstar").json()
    assert stored == streamed and len(stored) >= 1
    keys = {"t", "t_star", "omega", "omega_t_star", "g_prime", "g_double_prime", "g0",
            "g_aff", "tau_r", "n_rattlers", "damping"}
    assert keys <= set(stored[0])


def test_archive_holds_the_cli_run_folder(finished, http, tmp_path):
    from foamlab.io.rundir import read_series_csv

    jid, _ = finished
    r = http.get(f"/api/jobs/{jid}/archive")
    assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
    z = zipfile.ZipFile(io.BytesIO(r.content))
    names = set(z.namelist())
    assert {"scene.json", "series.csv", "summary.json", "gstar.json", "radius_pdf.json",
            "provenance.json", "job.json"} <= names
    assert sum(n.startswith("snapshots/snapshot_") for n in names) == 20
    z.extractall(tmp_path)
    series = read_series_csv(tmp_path / "series.csv")
    stored = http.get(f"/api/jobs/{jid}/series").json()["series"]
    for c in SERIES_COLUMNS:
        np.testing.assert_array_equal(series[c], np.array(stored[c], dtype=float))
    prov = json.loads(z.read("provenance.json"))
    for key in ("foamlab", "numpy", "numba", "scipy", "python", "machine", "timings",
                "service", "seed"):
        assert key in prov, key
    assert prov["timings"]["run_s"] > 0 and prov["service"]["fastapi"]
    scene = json.loads(z.read("scene.json"))
    assert scene == http.get(f"/api/jobs/{jid}/scene").json()


def test_archive_reimports_as_a_finished_job(finished, http):
    jid, _ = finished
    blob = http.get(f"/api/jobs/{jid}/archive").content
    r = http.post("/api/jobs/import", content=blob, headers={"Content-Type": "application/zip"})
    assert r.status_code == 201, r.text
    new = r.json()
    assert new["origin"] == "imported" and new["status"] == "completed"
    assert http.get(f"/api/jobs/{new['id']}/series").json()["series"] == \
        http.get(f"/api/jobs/{jid}/series").json()["series"]
    assert http.get(f"/api/jobs/{new['id']}/gstar").json() == \
        http.get(f"/api/jobs/{jid}/gstar").json()
    assert len(http.get(f"/api/jobs/{new['id']}/snapshots").json()) == 20
    kinds = [e[1] for e in follow(http, new["id"])]
    assert kinds[-1] == "done" and "series" in kinds


def test_list_presets_schema_health_dashboard(finished, http):
    jid, _ = finished
    listed = http.get("/api/jobs").json()
    assert jid in [j["id"] for j in listed["jobs"]]
    assert http.get("/api/jobs", params={"status": "completed"}).status_code == 200
    presets = http.get("/api/presets").json()["presets"]
    assert "quick" in presets and presets["quick"]["n"] == 300
    schema = http.get("/api/schema/scene").json()
    assert "properties" in schema and "stages" in schema["properties"]
    h = http.get("/api/health").json()
    assert h["status"] == "ok" and h["workers"] == 2 and h["auth_required"] is False
    page = http.get("/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert http.get("/docs").status_code == 200
    assert "/api/jobs/{job_id}/events" in http.get("/api/openapi.json").json()["paths"]


def test_submit_preset_by_name(http):
    r = http.post("/api/jobs", params={"preset": "quick"})
    assert r.status_code == 201 and r.json()["name"] == "quick"
    r2 = http.post(f"/api/jobs/{r.json()['id']}/cancel")
    assert r2.status_code in (200, 409)
    job = wait_done(http, r.json()["id"])
    assert job["status"] in ("cancelled", "completed")
