"""``?format=`` on every result endpoint (CSV where it says so, 422 for an unknown one) and
negative snapshot indices counting from the end, in the API and the client alike."""

from __future__ import annotations

import csv
import io

import httpx
import numpy as np
import pytest

from foamlab.client import Client
from foamlab.service.api.routes.jobs import GSTAR_CSV_COLUMNS
from tests.support.lab import small_scene

from .fakes import wait_finished


@pytest.fixture()
def done(client):
    jid = client.post("/api/jobs", json=small_scene()).json()["id"]
    assert wait_finished(client, jid)["status"] == "completed"
    return jid


def test_gstar_csv_is_one_row_per_frequency(client, done):
    r = client.get(f"/api/jobs/{done}/gstar", params={"format": "csv"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert tuple(rows[0]) == GSTAR_CSV_COLUMNS
    assert [float(x["omega"]) for x in rows] == [0.1, 1.0]
    assert [float(x["g_prime"]) for x in rows] == [1.0, 2.0]
    assert [float(x["g_double_prime"]) for x in rows] == [0.5, 0.4]
    assert {x["index"] for x in rows} == {"0"} and {x["t_star"] for x in rows} == {"0.1"}
    assert rows[0]["tau_r"] == "nan"  # the scripted spectrum has none
    assert client.get(f"/api/jobs/{done}/gstar").json()[0]["g_prime"] == [1.0, 2.0]


@pytest.mark.parametrize("path", ["series", "gstar", "snapshots/0"])
def test_unknown_format_is_422_naming_it(client, done, path):
    r = client.get(f"/api/jobs/{done}/{path}", params={"format": "xlsx"})
    assert r.status_code == 422, r.text
    (err,) = r.json()["detail"]  # the lab's shape, as for scene errors
    assert set(err) == {"field", "msg"} and err["field"] == "format", err
    assert "'json'" in err["msg"] and err["msg"].endswith("(query parameter)"), err


def test_a_path_parameter_of_the_wrong_type_is_422_naming_it(client, done):
    r = client.get(f"/api/jobs/{done}/snapshots/first")
    assert r.status_code == 422, r.text
    (err,) = r.json()["detail"]
    assert err["field"] == "k" and "integer" in err["msg"] and "path parameter" in err["msg"]


def test_series_csv_still_served(client, done):
    r = client.get(f"/api/jobs/{done}/series", params={"format": "csv"})
    assert r.status_code == 200 and "t_star" in r.text.splitlines()[0].split(",")


def test_negative_snapshot_index_counts_from_the_end(client, done):
    last = client.get(f"/api/jobs/{done}/snapshots/-1").json()
    assert last["index"] == 3 and len(last["radii"]) == 27
    first = client.get(f"/api/jobs/{done}/snapshots/-4").json()
    assert first["index"] == 0
    r = client.get(f"/api/jobs/{done}/snapshots/-5")
    assert r.status_code == 404 and "-5" in r.text
    npz = client.get(f"/api/jobs/{done}/snapshots/-2", params={"format": "npz"})
    assert npz.status_code == 200 and "snapshot_0002.npz" in npz.headers["content-disposition"]


def test_client_snapshot_asks_the_lab_with_the_same_index(client, done):
    """The client passes a negative index through (one rule, the lab's)."""
    asked = []

    def handler(request: httpx.Request) -> httpx.Response:
        asked.append(request.url.path)
        r = client.request(request.method, request.url.raw_path.decode())
        return httpx.Response(r.status_code, content=r.content, headers=r.headers)

    with Client("http://lab", transport=httpx.MockTransport(handler)) as lab:
        snap = lab.snapshot(done, -1)
        assert len(snap["radii"]) == 27 and int(snap["index"]) == 3
        assert np.asarray(lab.snapshot(done, 0)["radii"]).shape == (30,)
    assert asked == [f"/api/jobs/{done}/snapshots/-1", f"/api/jobs/{done}/snapshots/0"]


def test_gstar_csv_carries_the_trust_fields_of_each_spectrum():
    from foamlab.service.api.routes.jobs import gstar_csv

    spec = {"index": 0, "t": 1.0, "t_star": 1.0, "omega": [0.1, 1.0], "g_prime": [1.0, 2.0],
            "g_double_prime": [0.5, 0.4], "g0": 0.9, "g_aff": 3.0, "tau_r": None,
            "converged": False, "unjammed": False, "shear_stable": True, "max_force": 5.7e-9,
            "min_eigenvalue": None, "fire_steps": 200000, "newton_steps": 0, "pushes": 0,
            "reason": 'not converged: largest force 5.7e-09 F0, above "relax_ftol"'}
    rows = list(csv.DictReader(io.StringIO(gstar_csv([spec]))))
    assert len(rows) == 2
    for row in rows:
        assert row["converged"] == "false" and row["unjammed"] == "false"
        assert float(row["max_force"]) == 5.7e-9 and row["min_eigenvalue"] == "nan"
        assert row["fire_steps"] == "200000" and row["reason"] == spec["reason"]
        assert row["tau_r"] == "nan"
