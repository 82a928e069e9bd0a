"""GET /api/jobs/{id}/analysis and /api/sweeps/{id}/analysis through the app (fake executor,
no engine): the committed run folder imported as a job gives the same analysis as
foamlab.analysis on the folder; 404 for unknown ids, 409 while not finished."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest

from foamlab.analysis import analyse_folder
from tests.scenes import tiny_coarsening
from tests.service.unit.fakes import (
    FakeExecutor,
    httpx_transport,
    lab_client,
    settings_for,
    wait_finished,
)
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
    with Client("http://localhost", transport=httpx_transport(client)) as c:
        a = c.analysis(jid)
        assert a["alpha"]["value"] == pytest.approx(analyse_folder(DATA)["alpha"]["value"])
        with pytest.raises(LabError) as exc:
            c.sweep_analysis(NOID)
        assert exc.value.status == 404


PHI_C, BETA, A_COLLAPSE = 0.873, 0.45, 0.55


def power_law_run(task) -> list[tuple]:
    """A run whose <R>/R_in is 1 up to τ = 0.5 (φ − φc)^(−β) (×1 ± 1 % by seed) and
    ∝ (t*/τ)^0.45 after it, N = N0 (R/R_in)^-2, with G* records whose τr follows
    τr = τ_a T(t*/τ_a), τ_a = (φ − φc)^(−0.55), T(x) = x/(1 + x)^0.55."""
    from foamlab.engine.observables import SERIES_COLUMNS

    phi, seed = task.scene["phi"], task.scene["seed"]
    tau = 0.5 * (phi - PHI_C) ** (-BETA) * (1 + 0.01 * (seed - 2))
    out = []
    ts = np.round(np.arange(0.0, 150.01, 0.25), 10)
    for k, t in enumerate(ts):
        r = 1.0 if t < tau else (t / tau) ** 0.45
        row = {c: 0.0 for c in SERIES_COLUMNS}
        row.update(t=t * 100, t_star=t, N=3000 * r ** -2, mean_R=0.006 * r,
                   mean_R_over_R_in=r, mean_A=0.004 * r, z=4.4, phi=phi)
        out.append(("frame", "series", {"index": k, "row": row}))
    ta = (phi - PHI_C) ** (-A_COLLAPSE)
    for i, age in enumerate((0.5, 2.0, 8.0, 32.0, 128.0)):
        x = age / ta
        out.append(("frame", "gstar", {
            "index": i, "t": age * 100, "t_star": age, "omega": [0.1, 1.0],
            "g_prime": [1.0, 2.0], "g_double_prime": [0.5, 0.4], "converged": True,
            "unjammed": False, "shear_stable": True,
            "tau_r": ta * x / (1 + x) ** 0.55 / 0.01}))  # mechanical time (ε = 0.01)
    out.append(("frame", "done", {"ok": True, "stop_reason": "completed", "wall_s": 0.01}))
    out.append(("end", None))
    return out


def test_sweep_analysis_fits_phi_c_beta_and_the_collapse(tmp_path):
    with lab_client(settings_for(tmp_path / "data"),
                    FakeExecutor(script=power_law_run, workers=4)) as client:
        base = {**tiny_coarsening(), "physics": {"epsilon": 0.01}}
        r = client.post("/api/sweeps", json={"base": base, "grid": {
            "phi": [0.876, 0.88, 0.89, 0.9, 0.95], "seed": [1, 2, 3]}})
        assert r.status_code == 201, r.text
        sw = r.json()
        for j in sw["jobs"]:
            wait_finished(client, j["job_id"])
        r = client.get(f"/api/sweeps/{sw['id']}/analysis")
        assert r.status_code == 200, r.text
        a = r.json()
    assert [g["n_runs"] for g in a["groups"]] == [3] * 5
    assert all(g["differs_in"] == [] for g in a["groups"])
    assert a["groups"][0]["alpha"]["value"] == pytest.approx(0.45, abs=1e-6)
    div = a["across"]["tau_c_divergence"]
    for crit in ("R2", "N_half"):
        assert div[crit]["phi_c"]["value"] == pytest.approx(PHI_C, abs=5e-4)
        assert div[crit]["beta"]["value"] == pytest.approx(BETA, abs=0.02)
        assert div[crit]["bootstrap"]["phi_c_stderr"] is not None
    col = a["across"]["tau_r_collapse"]
    assert col["n_groups"] == 5 and col["n_points"] == 75
    assert col["value"] == pytest.approx(A_COLLAPSE, abs=0.05)
    assert col["stderr"] is not None


def test_an_ended_jobs_analysis_is_computed_once(client, monkeypatch):
    from foamlab.service.api.routes import analysis as route

    jid = client.post("/api/jobs/import", content=zipped_run(),
                      headers={"Content-Type": "application/zip"}).json()["id"]
    calls = []
    real = route.analyse_run
    monkeypatch.setattr(route, "analyse_run", lambda run: calls.append(1) or real(run))
    first = client.get(f"/api/jobs/{jid}/analysis").json()
    second = client.get(f"/api/jobs/{jid}/analysis").json()
    assert first == second and len(calls) == 1
