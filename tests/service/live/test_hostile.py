"""Hostile input against a real ``foamlab serve``: an empty FOAMLAB_TOKEN off loopback makes
a token (an empty bearer passes nothing), and a cross-site page's requests change nothing."""

from __future__ import annotations

import http.client
import json

import httpx

from tests.support.lab import LabServer, small_scene


def test_empty_token_off_loopback_gets_a_real_token(tmp_path):
    lab = LabServer(tmp_path / "data", workers=1, env={"FOAMLAB_HOST": "0.0.0.0"})
    lab.env["FOAMLAB_TOKEN"] = ""  # as `FOAMLAB_TOKEN= foamlab serve --host 0.0.0.0`
    lab.start()
    try:
        with httpx.Client(base_url=lab.url, timeout=30) as anon:
            assert anon.get("/api/health").json()["auth_required"] is True
            for header in ("Bearer ", "Bearer", "Bearer  \t"):
                # http.client sends trailing blanks as given (httpx refuses them)
                con = http.client.HTTPConnection("127.0.0.1", lab.port, timeout=30)
                con.request("POST", "/api/jobs?preset=quick", headers={"Authorization": header})
                assert con.getresponse().status == 401, header
                con.close()
            assert anon.get("/api/jobs").json()["count"] == 0
        token = (tmp_path / "data" / "token").read_text().strip()
        assert len(token) >= 24 and "Bearer" not in token
        assert "the token is in" in lab.log()
    finally:
        lab.stop()


def test_cross_site_page_changes_nothing(lab, http):
    before = http.get("/api/jobs", params={"limit": 1000}).json()["count"]
    page = {"Origin": "https://evil.example", "Sec-Fetch-Site": "cross-site",
            "Sec-Fetch-Mode": "no-cors"}
    body = json.dumps(small_scene()).encode()
    tries = [("/api/jobs", body, {"Content-Type": "text/plain"}),
             ("/api/jobs", body, {}),
             ("/api/jobs?preset=quick", b"", {}),
             ("/api/accuracy", json.dumps({"scene": small_scene()}).encode(),
              {"Content-Type": "text/plain"}),
             ("/api/jobs/import", b"PK\x05\x06" + b"\0" * 18, {"Content-Type": "text/plain"})]
    for url, content, headers in tries:
        r = http.post(url, content=content, headers={**page, **headers})
        assert r.status_code == 403 and "cross-site" in r.json()["detail"], (url, r.text)
        if content:  # the same body without the site headers (an older browser): 415
            r = http.post(url, content=content, headers=headers)
            assert r.status_code == 415, (url, r.text)
    own = {"Origin": lab.url, "Sec-Fetch-Site": "same-origin", "Content-Type": "application/json"}
    r = http.post("/api/jobs", content=json.dumps(small_scene(n=100, n_below=50, probes={})),
                  headers=own)
    assert r.status_code == 201, r.text
    jobs = http.get("/api/jobs", params={"limit": 1000}).json()["count"]
    assert jobs == before + 1  # only the lab's own page's submit
    assert http.get("/api/health").json()["status"] == "ok"
