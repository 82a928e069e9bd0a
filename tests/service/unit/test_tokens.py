"""An empty or blank token is no token: a lab off loopback then makes one, and an empty
bearer never passes a write."""

from __future__ import annotations

import pytest

from foamlab.service.core.config import Settings
from foamlab.service.core.security import ensure_token, token_ok
from tests.support.lab import small_scene

from .fakes import lab_client, settings_for, wait_finished


@pytest.mark.parametrize("blank", ["", "   ", "\t\n"])
def test_blank_token_counts_as_none(tmp_path, monkeypatch, blank):
    monkeypatch.setenv("FOAMLAB_TOKEN", blank)
    s = Settings(data_dir=tmp_path)
    assert s.token is None and not s.auth_required
    assert Settings(token=blank, data_dir=tmp_path).token is None
    public, note = ensure_token(Settings(host="0.0.0.0", data_dir=tmp_path))
    assert public.token and public.token.strip() == public.token and len(public.token) >= 24
    assert public.auth_required and "token" in note
    # a blank token that slipped past the settings (model_copy skips validators) is no key
    sneaked = public.model_copy(update={"token": blank})
    assert ensure_token(sneaked)[0].token == public.token  # the kept one, not the blank
    assert not token_ok(sneaked, "Bearer ") and not token_ok(sneaked, f"Bearer {blank}")


def test_an_empty_token_file_is_replaced(tmp_path):
    (tmp_path / "token").write_text("\n")
    public, _ = ensure_token(Settings(host="0.0.0.0", data_dir=tmp_path))
    assert public.token and (tmp_path / "token").read_text().strip() == public.token


@pytest.mark.parametrize("header", ["Bearer ", "Bearer", "Bearer    ", "bearer\t", " ", ""])
def test_an_empty_bearer_never_matches(header):
    s = Settings(token="s3cret")
    assert not token_ok(s, header)
    assert token_ok(s, "Bearer s3cret") and token_ok(s, "bearer  s3cret ")


def test_exposed_lab_with_empty_token_refuses_empty_bearer(tmp_path):
    settings, _ = ensure_token(settings_for(tmp_path / "data", host="0.0.0.0", token=""))
    with lab_client(settings) as client:
        assert client.get("/api/health").json()["auth_required"] is True
        for header in ("Bearer ", "Bearer", ""):
            r = client.post("/api/jobs", json=small_scene(), headers={"Authorization": header})
            assert r.status_code == 401, (header, r.text)
        assert client.get("/api/jobs").json()["count"] == 0
        ok = client.post("/api/jobs", json=small_scene(),
                         headers={"Authorization": f"Bearer {settings.token}"})
        assert ok.status_code == 201
        wait_finished(client, ok.json()["id"])  # end the fake run before the lab stops
