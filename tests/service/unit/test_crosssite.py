"""A web page in the user's browser cannot change the lab: state changes from another site
(Origin, Sec-Fetch-Site) get 403, bodies a page may send without a preflight (no type,
text/plain, forms) get 415, and nothing is created; the lab's own pages and programs pass."""

from __future__ import annotations

import io
import json
import zipfile

import pytest

from tests.support.lab import small_scene

from .fakes import FakeExecutor, lab_client, settings_for, wait_finished

SCENE = small_scene()
EVIL = {"Origin": "https://evil.example", "Sec-Fetch-Site": "cross-site"}


def count(client) -> int:
    return client.get("/api/jobs").json()["count"]


def archive_of(client) -> bytes:
    jid = client.post("/api/jobs", json=SCENE).json()["id"]
    wait_finished(client, jid)
    return client.get(f"/api/jobs/{jid}/archive").content


BODY = json.dumps(SCENE).encode()
STUDY = json.dumps({"scene": SCENE}).encode()

REFUSED = [
    # (name, url, body, headers, status)
    ("scene, no Content-Type", "/api/jobs", BODY, {}, 415),
    ("scene as text/plain", "/api/jobs", BODY, {"Content-Type": "text/plain"}, 415),
    ("preset as text/plain", "/api/jobs?preset=quick", b"", {"Content-Type": "text/plain"},
     415),
    ("preset from another site", "/api/jobs?preset=quick", b"", EVIL, 403),
    ("preset, Sec-Fetch-Site only", "/api/jobs?preset=quick", b"",
     {"Sec-Fetch-Site": "cross-site"}, 403),
    ("preset, same-site page", "/api/jobs?preset=quick", b"", {"Sec-Fetch-Site": "same-site"},
     403),
    ("preset, Origin only", "/api/jobs?preset=quick", b"", {"Origin": "http://evil.example"},
     403),
    ("preset, Origin null", "/api/jobs?preset=quick", b"", {"Origin": "null"}, 403),
    ("preset, other port", "/api/jobs?preset=quick", b"", {"Origin": "http://localhost:8001"},
     403),
    ("json from another site", "/api/jobs", BODY, {**EVIL, "Content-Type": "application/json"},
     403),
    ("study, no Content-Type", "/api/accuracy", STUDY, {}, 415),
    ("study as text/plain", "/api/accuracy", STUDY, {"Content-Type": "text/plain"}, 415),
    ("study from another site", "/api/accuracy", STUDY,
     {**EVIL, "Content-Type": "application/json"}, 403),
    ("study as a form", "/api/accuracy", b"scene=1",
     {"Content-Type": "application/x-www-form-urlencoded"}, 415),
]


@pytest.mark.parametrize("name,url,body,headers,status", REFUSED, ids=[r[0] for r in REFUSED])
def test_cross_site_writes_are_refused(client, name, url, body, headers, status):
    r = client.post(url, content=body, headers=headers)
    assert r.status_code == status, (name, r.text)
    assert isinstance(r.json()["detail"], str) and r.json()["detail"]
    assert count(client) == 0


@pytest.mark.parametrize("headers,status", [
    ({}, 415),
    ({"Content-Type": "text/plain"}, 415),
    ({"Content-Type": "multipart/form-data; boundary=x"}, 415),
    ({"Content-Type": "application/zip", **EVIL}, 403),
    ({"Content-Type": "application/zip"}, 201),
])
def test_import_needs_a_zip_type_from_this_site(client, headers, status):
    blob = archive_of(client)
    r = client.post("/api/jobs/import", content=blob, headers=headers)
    assert r.status_code == status, r.text
    assert count(client) == 1 + (status == 201)


def test_cancel_and_delete_from_another_site_are_refused(tmp_path):
    fake = FakeExecutor(hold=True)
    with lab_client(settings_for(tmp_path / "data"), fake) as client:
        jid = client.post("/api/jobs", json=SCENE).json()["id"]
        assert client.post(f"/api/jobs/{jid}/cancel", headers=EVIL).status_code == 403
        assert client.get(f"/api/jobs/{jid}").json()["cancel_requested"] is False
        assert client.request("DELETE", f"/api/jobs/{jid}",
                              headers={"Origin": "https://evil.example"}).status_code == 403
        own = {"Origin": "http://localhost", "Sec-Fetch-Site": "same-origin"}
        assert client.post(f"/api/jobs/{jid}/cancel", headers=own).status_code == 200
        wait_finished(client, jid)
        assert client.request("DELETE", f"/api/jobs/{jid}", headers=EVIL).status_code == 403
        assert client.request("DELETE", f"/api/jobs/{jid}", headers=own).status_code == 204


def test_own_pages_and_programs_pass(client):
    own = {"Origin": "http://localhost", "Sec-Fetch-Site": "same-origin",
           "Content-Type": "application/json"}
    assert client.post("/api/jobs", content=BODY, headers=own).status_code == 201
    assert client.post("/api/jobs?preset=quick", headers={"Origin": "http://localhost:80"}
                       ).status_code == 201
    assert client.post("/api/jobs", json=SCENE).status_code == 201  # no browser headers
    assert client.post("/api/jobs", content=BODY, headers={
        "Content-Type": "application/json", "Sec-Fetch-Site": "none"}).status_code == 201
    assert count(client) == 4
    for job in client.get("/api/jobs").json()["jobs"]:
        wait_finished(client, job["id"])  # end the fake runs before the lab stops
    # reads stay open (a page cannot read the answer: the lab sends no CORS headers)
    r = client.get("/api/jobs", headers=EVIL)
    assert r.status_code == 200 and "access-control-allow-origin" not in r.headers


@pytest.mark.parametrize("origin,host,same", [
    ("http://127.0.0.1:8000", "127.0.0.1:8000", True),
    ("http://LOCALHOST", "localhost:80", True),
    ("https://lab.example", "lab.example:443", True),
    ("http://[::1]:8000", "[::1]:8000", True),
    ("http://127.0.0.1:8001", "127.0.0.1:8000", False),
    ("https://127.0.0.1:8000", "127.0.0.1:8000", True),  # scheme: a TLS proxy in front
    ("http://localhost:8000", "127.0.0.1:8000", False),
    ("null", "127.0.0.1:8000", False),
    ("file://", "127.0.0.1:8000", False),
    ("http://127.0.0.1:8000.evil.example", "127.0.0.1:8000", False),
    ("http://127.0.0.1:8000", "", False),
])
def test_same_origin(origin, host, same):
    from foamlab.service.api.crosssite import same_origin

    assert same_origin(origin, host) is same


def test_zip_sniffing_reads_no_member():
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("a", "b")
    from foamlab.service.archive import looks_like_zip
    assert looks_like_zip(buf.getvalue()) and not looks_like_zip(b"PK\x03\x04junk")
