"""GET /api/jobs/{id}/analysis and /api/sweeps/{id}/analysis through the app (fake executor,
no engine): the committed run folder imported as a job gives the same analysis as
foamlab.analysis on the folder; 404 for unknown ids, 409 while not finished."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import pytest

from foamlab.analysis import analyse_folder
from tests.scenes import tiny_coarsening
from tests.service.unit.fakes import FakeExecutor, lab_client, settings_for, wait_finished
from tests.support.lab import wait_for

DATA = Path(__file__).resolve().parents[1] / "data" / "analysis_run"
NOID = "0" * 32


def zipped_run() -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(DATA.rglob("*")):
            if p.is_file():
                z.write(p, p.relative_to(DATA).as_posix())
    return buf.getvalue()


@pytest.fixture()
def client(tmp_path):
    with lab_client(settings_for(tmp_path / "data"), FakeExecutor()) as c:
        yield c


@pytest.fixture()
def held(tmp_path):
    fake = FakeExecutor(hold=True, workers=4)
    with lab_client(settings_for(tmp_path / "data"), fake) as c:
        yield c, fake


def test_imported_run_analysis_matches_the_folder(client):
    r = client.post("/api/jobs/import", content=zipped_run(),
                    headers={"Content-Type": "application/zip"})
    assert r.status_code == 201, r.text
    jid = r.json()["id"]
    r = client.get(f"/api/jobs/{jid}/analysis")
    assert r.status_code == 200, r.text
    got = r.json()
    want = analyse_folder(DATA)
    assert got["job_id"] == jid and got["kind"] == "run"
    assert got["alpha"]["value"] == pytest.approx(want["alpha"]["value"], rel=1e-12)
    assert got["alpha"]["window"] == pytest.approx(want["alpha"]["window"], rel=1e-12)
    assert got["tau_c"]["R2"]["value"] == pytest.approx(want["tau_c"]["R2"]["value"])
    assert got["z"]["z_c"] == 4.0
    assert got["tau_r"]["excluded"] == want["tau_r"]["excluded"]
    assert got["radius_pdf"]["ks"]["value"] == pytest.approx(want["radius_pdf"]["ks"]["value"])
    assert len(got["radius_pdf"]["curves"]) == len(want["radius_pdf"]["curves"])


def test_unknown_ids_are_404(client):
    assert client.get(f"/api/jobs/{NOID}/analysis").status_code == 404
    assert client.get("/api/jobs/nope/analysis").status_code == 404
    assert client.get(f"/api/sweeps/{NOID}/analysis").status_code == 404


def test_unfinished_job_and_sweep_are_409_then_200(held):
    client, fake = held
    r = client.post("/api/jobs", json=tiny_coarsening())
    assert r.status_code == 201, r.text
    jid = r.json()["id"]
    wait_for(lambda: client.get(f"/api/jobs/{jid}").json()["status"] == "running")
    r = client.get(f"/api/jobs/{jid}/analysis")
    assert r.status_code == 409 and "running" in r.json()["detail"]
    fake.release(jid)
    wait_finished(client, jid)
    r = client.get(f"/api/jobs/{jid}/analysis")
    assert r.status_code == 200 and r.json()["status"] == "completed"

    r = client.post("/api/sweeps", json={"base": tiny_coarsening(),
                                         "grid": {"phi": [0.86, 0.9], "seed": [1, 2]}})
    assert r.status_code == 201, r.text
    sw = r.json()
    r = client.get(f"/api/sweeps/{sw['id']}/analysis")
    assert r.status_code == 409 and "every point" in r.json()["detail"]
    for j in sw["jobs"]:
        wait_for(lambda j=j: j["job_id"] in fake.running)
        fake.release(j["job_id"])
        wait_finished(client, j["job_id"])
    r = client.get(f"/api/sweeps/{sw['id']}/analysis")
    assert r.status_code == 200, r.text
    a = r.json()
    assert a["kind"] == "sweep" and a["by"] == "phi" and a["n_runs"] == 4
    assert [g["key"] for g in a["groups"]] == [0.86, 0.9]
    assert [g["n_runs"] for g in a["groups"]] == [2, 2]
    assert len(a["points"]) == 4 and "tau_c_divergence" in a["across"]


def test_client_methods(client):
    from foamlab.client import Client, LabError

    jid = client.post("/api/jobs/import", content=zipped_run(),
                      headers={"Content-Type": "application/zip"}).json()["id"]
    with Client("http://localhost", transport=client._transport) as c:
        a = c.analysis(jid)
        assert a["alpha"]["value"] == pytest.approx(analyse_folder(DATA)["alpha"]["value"])
        with pytest.raises(LabError) as exc:
            c.sweep_analysis(NOID)
        assert exc.value.status == 404
