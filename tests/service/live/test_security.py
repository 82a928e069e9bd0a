"""Token, limits and queue: a lab with a token refuses unauthenticated state changes; a full
queue answers 429; settings follow FOAMLAB_* variables and flags."""

from __future__ import annotations

import httpx
import pytest

from foamlab.service.core.config import Settings, effective_allowed_hosts, is_loopback
from foamlab.service.core.security import ensure_token, token_ok
from tests.support.lab import LabServer, first_event, long_scene, small_scene, wait_done


@pytest.fixture(scope="module")
def guarded(tmp_path_factory):
    server = LabServer(tmp_path_factory.mktemp("guarded") / "data", workers=1,
                       token="s3cret-token", env={"FOAMLAB_MAX_QUEUED": "2"}).start()
    yield server
    server.stop()


def test_state_changes_need_the_token(guarded):
    with httpx.Client(base_url=guarded.url, timeout=30) as anon:
        assert anon.post("/api/jobs", json=small_scene()).status_code == 401
        assert anon.post("/api/jobs", json=small_scene(),
                         headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert anon.get("/api/health").json()["auth_required"] is True
        assert anon.get("/api/jobs").status_code == 200  # reads stay open
        assert anon.get("/api/jobs").json()["count"] == 0  # nothing was created
    with guarded.client() as http:
        r = http.post("/api/jobs", json=small_scene(n=100, n_below=50, probes={}))
        assert r.status_code == 201
        jid = r.json()["id"]
        with httpx.Client(base_url=guarded.url, timeout=30) as anon:
            assert anon.post(f"/api/jobs/{jid}/cancel").status_code == 401
            assert anon.post("/api/accuracy", json={"scene": small_scene()}).status_code == 401
        assert wait_done(http, jid)["status"] == "completed"
        with httpx.Client(base_url=guarded.url, timeout=30) as anon:
            assert anon.delete(f"/api/jobs/{jid}").status_code == 401
            assert anon.get(f"/api/jobs/{jid}").status_code == 200  # still there
        assert http.delete(f"/api/jobs/{jid}").status_code == 204


def test_full_queue_answers_429_with_a_message(guarded):
    with guarded.client() as http:
        running = http.post("/api/jobs", json=long_scene()).json()["id"]
        first_event(http, running, "progress")
        queued = [http.post("/api/jobs", json=long_scene(seed=s)).json()["id"] for s in (8, 9)]
        r = http.post("/api/jobs", json=long_scene(seed=10))
        assert r.status_code == 429 and "queued" in r.json()["detail"]
        assert http.get("/api/health").json()["status"] == "ok"
        for jid in [*queued, running]:
            assert http.post(f"/api/jobs/{jid}/cancel").status_code == 200
        assert wait_done(http, running, timeout=10)["status"] == "cancelled"
        again = http.post("/api/jobs", json=small_scene(n=100, n_below=50, probes={}))
        assert again.status_code == 201


def test_settings_from_environment_and_token_rules(tmp_path, monkeypatch):
    monkeypatch.setenv("FOAMLAB_WORKERS", "3")
    monkeypatch.setenv("FOAMLAB_MAX_N", "1234")
    s = Settings(data_dir=tmp_path)
    assert s.workers == 3 and s.max_n == 1234 and s.host == "127.0.0.1" and s.port == 8000
    assert Settings(workers=5).workers == 5  # explicit values (the flags) win
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4")
    # loopback: no token needed, Host header pinned; elsewhere: a token is made and kept
    same, note = ensure_token(s)
    assert same.token is None and note is None and "127.0.0.1" in effective_allowed_hosts(s)
    public, note = ensure_token(Settings(host="0.0.0.0", data_dir=tmp_path))
    assert public.token and public.auth_required and "token" in note
    assert (tmp_path / "token").stat().st_mode & 0o077 == 0
    again, _ = ensure_token(Settings(host="0.0.0.0", data_dir=tmp_path))
    assert again.token == public.token
    assert effective_allowed_hosts(public) is None
    assert token_ok(public, f"Bearer {public.token}") and not token_ok(public, None)
    assert not token_ok(public, f"Basic {public.token}")
