"""A corpus of bad requests: each gets its 4xx (never a 500), creates no job, and the server
stays healthy."""

from __future__ import annotations

import pytest

from tests.support.lab import small_scene, wait_done

BIG = 2 * 2**20  # the shared lab's FOAMLAB_MAX_BODY_BYTES
JSON = {"Content-Type": "application/json"}
MISSING = "0123456789abcdef0123456789abcdef"


def _scene(**changes):
    s = small_scene()
    s.update(changes)
    return s


def _no_stop():
    s = small_scene()
    s["stages"][1].pop("until")
    return s


def _chunks(n_bytes: int):
    chunk = b" " * 65536
    for _ in range(n_bytes // len(chunk) + 1):
        yield chunk


# (name, method, url, kwargs, status, field named in the 422 detail)
CORPUS = [
    ("malformed JSON", "POST", "/api/jobs", {"content": b'{"n": 100,', "headers": JSON}, 400,
     None),
    ("NaN", "POST", "/api/jobs", {"content": b'{"n": 100, "phi": NaN}', "headers": JSON}, 422,
     None),
    ("Infinity", "POST", "/api/jobs", {"content": b'{"phi": -Infinity}', "headers": JSON}, 422,
     None),
    ("deep nesting", "POST", "/api/jobs", {"content": b"[" * 200_000 + b"]" * 200_000,
                                           "headers": JSON}, 422, None),
    ("moderately deep nesting", "POST", "/api/jobs",
     {"content": b'{"name": ' + b"[" * 500 + b"]" * 500 + b"}", "headers": JSON}, 422, None),
    ("huge body (Content-Length)", "POST", "/api/jobs",
     {"content": b"{" + b" " * BIG + b"}", "headers": JSON}, 413, None),
    ("huge body (chunked)", "POST", "/api/jobs",
     {"content": _chunks(BIG + 10), "headers": JSON}, 413, None),
    ("huge integer", "POST", "/api/jobs", {"content": b'{"n": 1' + b"0" * 5000 + b"}",
                                           "headers": JSON}, 422, None),
    ("empty body", "POST", "/api/jobs", {"content": b"", "headers": JSON}, 422, None),
    ("not UTF-8", "POST", "/api/jobs", {"content": b'{"name": "\xff\xfe"}', "headers": JSON},
     400, None),
    ("a list, not a scene", "POST", "/api/jobs", {"json": [1, 2, 3]}, 422, "(scene)"),
    ("wrong type", "POST", "/api/jobs", {"json": _scene(n="many")}, 422, "n"),
    ("unknown field", "POST", "/api/jobs", {"json": _scene(bubbles=3)}, 422, "bubbles"),
    ("n above the limit", "POST", "/api/jobs", {"json": _scene(n=10**6)}, 422, "n"),
    ("stage without stop", "POST", "/api/jobs", {"json": _no_stop()}, 422, "stages[1]"),
    ("phi out of range", "POST", "/api/jobs", {"json": _scene(phi=1.5)}, 422, "phi"),
    ("text/plain body", "POST", "/api/jobs", {"content": b"{}",
                                              "headers": {"Content-Type": "text/plain"}}, 415,
     None),
    ("unknown preset", "POST", "/api/jobs?preset=nope", {}, 422, "preset"),
    ("unknown job", "GET", f"/api/jobs/{MISSING}", {}, 404, None),
    ("path-like job id", "GET", "/api/jobs/..%2F..%2Fetc%2Fpasswd", {}, 404, None),
    ("unknown job events", "GET", f"/api/jobs/{MISSING}/events", {}, 404, None),
    ("cancel unknown job", "POST", f"/api/jobs/{MISSING}/cancel", {}, 404, None),
    ("bad snapshot format", "GET", f"/api/jobs/{MISSING}/snapshots/0?format=pickle", {}, 404,
     None),
    ("bad list filter", "GET", "/api/jobs?status=sleeping", {}, 422, None),
    ("bad import", "POST", "/api/jobs/import", {"content": b"PK\x03\x04 not a zip"}, 422,
     None),
    ("unknown route", "GET", "/api/nothing", {}, 404, None),
    ("foreign Host header", "GET", "/api/health", {"headers": {"Host": "evil.example"}}, 400,
     None),
]


@pytest.mark.parametrize("name,method,url,kw,status,field", CORPUS, ids=[c[0] for c in CORPUS])
def test_bad_request_gets_its_4xx(http, name, method, url, kw, status, field):
    before = http.get("/api/jobs", params={"limit": 1000}).json()["count"]
    r = http.request(method, url, **kw)
    assert r.status_code == status, (name, r.status_code, r.text[:300])
    if field is not None:
        detail = r.json()["detail"]
        assert any(d["field"].startswith(field) and d["msg"] for d in detail), detail
    assert http.get("/api/health").json()["status"] == "ok"
    assert http.get("/api/jobs", params={"limit": 1000}).json()["count"] == before


def test_bad_last_event_id_and_finished_cancel(http):
    scene = small_scene(n=100, n_below=50)
    scene["probes"] = {}
    jid = http.post("/api/jobs", json=scene).json()["id"]
    r = http.get(f"/api/jobs/{jid}/events", headers={"Last-Event-ID": "abc"})
    assert r.status_code == 400
    assert wait_done(http, jid)["status"] == "completed"
    assert http.post(f"/api/jobs/{jid}/cancel").status_code == 409
    assert http.get(f"/api/jobs/{jid}/snapshots/0", params={"format": "pickle"}).status_code \
        == 422
