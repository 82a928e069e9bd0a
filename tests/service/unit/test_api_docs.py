"""/docs and /redoc load every asset from the lab itself (no CDN), so they work offline."""

from __future__ import annotations

import re

import pytest

from foamlab.service.api.docs import ASSETS, STATIC_URL, assets_dir


def test_the_docs_assets_are_installed():
    assert assets_dir() is not None, (
        "the API docs need the fastapi-offline package: pip install fastapi-offline")


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_pages_reference_only_local_assets(client, page):
    r = client.get(page)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    html = r.text
    refs = re.findall(r'(?:src|href)="([^"]+)"', html) + re.findall(r"url: '([^']+)'", html)
    assert refs, html
    assert all(u.startswith("/") for u in refs), refs  # nothing from another host
    assert "http://" not in html and "https://" not in html.replace(
        "https://github.com", "")  # (a comment may name a project page)
    assert "/api/openapi.json" in html
    for u in refs:
        if u.startswith(STATIC_URL):
            a = client.get(u)
            assert a.status_code == 200 and len(a.content) > 1000, u


def test_every_asset_is_served(client):
    for name in ASSETS:
        assert client.get(f"{STATIC_URL}/{name}").status_code == 200
