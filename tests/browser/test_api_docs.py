"""/docs (Swagger UI) and /redoc render the API's operations in a browser with every request
outside the lab blocked: they work on a machine without internet."""

from __future__ import annotations

from urllib.parse import urlsplit

import pytest

from .conftest import shot

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]

# operations a reader looks for (their paths as the pages show them)
PATHS = ("/api/jobs", "/api/jobs/{job_id}/events", "/api/jobs/{job_id}/gstar")


def offline(page):
    """Let through only requests to 127.0.0.1; return the list of those blocked."""
    blocked: list[str] = []

    def route(r):
        if urlsplit(r.request.url).hostname == "127.0.0.1":
            r.continue_()
        else:
            blocked.append(r.request.url)
            r.abort("internetdisconnected")

    page.context.route("**/*", route)
    return blocked


def test_swagger_ui_renders_the_operations_offline(page, lab):
    blocked = offline(page)
    page.goto(lab.url + "/docs")
    page.wait_for_selector(".opblock-summary-path", timeout=20_000)
    shown = page.eval_on_selector_all(
        ".opblock-summary-path", "els => els.map(e => e.dataset.path || e.textContent)")
    shown = {s.replace("\u200b", "").strip() for s in shown}
    assert set(PATHS) <= shown, sorted(shown)
    assert page.inner_text(".info .title").startswith("foamlab")
    shot(page, "api-docs-swagger")
    assert not blocked, blocked
    assert not page.console.errors, page.console.errors


def test_redoc_renders_the_operations_offline(page, lab):
    blocked = offline(page)
    page.goto(lab.url + "/redoc")
    page.wait_for_selector("[data-section-id^='tag/jobs']", timeout=20_000)
    text = page.inner_text("body")
    assert "Queue a scene" in text and "/api/jobs/{job_id}/gstar" in text
    shot(page, "api-docs-redoc")
    assert not blocked, blocked
    # ReDoc's menu footer has an <img> from cdn.redoc.ly: the page's Content-Security-Policy
    # refuses it before any request is made (so `blocked` stays empty); nothing else is refused
    errors = [e for e in page.console.errors
              if not ("Content Security Policy" in e and "cdn.redoc.ly/redoc/logo-mini.svg" in e)]
    assert not errors, errors
