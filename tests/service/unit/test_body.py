"""Request bodies in process: the size limit (413 before any route), strict JSON and the
nesting limit (read through the settings dependency, overridden here)."""

from __future__ import annotations

import pytest

from foamlab.service.api.deps import get_settings
from tests.support.lab import small_scene

from .fakes import lab_client, settings_for

JSON = {"Content-Type": "application/json"}


def jobs_count(client) -> int:
    return client.get("/api/jobs").json()["count"]


@pytest.mark.parametrize("body,ctype,status", [
    (b'{"n": 100,', "application/json", 400),
    (b'{"phi": NaN}', "application/json", 422),
    (b"", "application/json", 422),
    (b'{"name": "\xff"}', "application/json", 400),
    (b"{}", "text/plain", 415),
    (b"[1, 2]", "application/json", 422),
])
def test_bad_bodies_get_their_4xx_and_create_nothing(client, body, ctype, status):
    r = client.post("/api/jobs", content=body, headers={"Content-Type": ctype})
    assert r.status_code == status, r.text
    assert jobs_count(client) == 0


def test_body_size_limit_by_length_and_while_reading(tmp_path):
    with lab_client(settings_for(tmp_path / "data", max_body_bytes=4096)) as client:
        big = b"{" + b" " * 5000 + b"}"
        r = client.post("/api/jobs", content=big, headers=JSON)
        assert r.status_code == 413 and "4096" in r.json()["detail"]

        def chunks():
            for _ in range(10):
                yield b" " * 1000

        r = client.post("/api/jobs", content=chunks(), headers=JSON)
        assert r.status_code == 413
        assert client.post("/api/jobs", json=small_scene()).status_code == 201  # 2 kB pass
        assert jobs_count(client) == 1


def test_nesting_limit_comes_from_the_settings(client):
    nested = b'{"name": ' + b"[" * 10 + b"]" * 10 + b"}"
    assert client.post("/api/jobs", content=nested, headers=JSON).status_code == 422
    settings = client.app.state.settings
    client.app.dependency_overrides[get_settings] = \
        lambda: settings.model_copy(update={"max_json_depth": 8})
    try:
        r = client.post("/api/jobs", content=b'{"name": ' + b"[" * 8 + b"]" * 8 + b"}",
                        headers=JSON)
        assert r.status_code == 422
        assert "deeper than 8 levels" in r.json()["detail"][0]["msg"]
    finally:
        client.app.dependency_overrides.clear()


def test_scene_errors_name_the_field(client, monkeypatch):
    monkeypatch.setenv("FOAMLAB_MAX_N", "100")
    r = client.post("/api/jobs", json=small_scene(n=150))
    assert r.status_code == 422
    assert [d["field"] for d in r.json()["detail"]] == ["n"]
    r = client.post("/api/jobs", json={**small_scene(n=50, n_below=20), "bubbles": 3})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "bubbles"
    assert jobs_count(client) == 0
