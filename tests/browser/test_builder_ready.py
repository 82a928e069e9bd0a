"""The scene builder while it loads: disabled (fields and Run) until the preset and the scene
schema are in place, so that nothing typed in the first seconds is overwritten by the preset
arriving; what is typed once it is ready is what the lab gets (see conftest.py)."""

from __future__ import annotations

import json

import pytest

from .conftest import shot

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

LIVE = "document.getElementById('live').dataset"


def test_builder_is_disabled_until_the_preset_is_in_place(page, lab):
    held = []
    page.route("**/api/presets", lambda route: held.append(route))  # answered below
    page.goto(lab.url + "/")
    page.wait_for_function("document.querySelectorAll('#run-btn, #f-n, #f-name').length === 3")
    page.wait_for_timeout(1000)  # the page is up; the presets are not
    assert held, "the page did not ask for the presets"
    for sel in ("#run-btn", "#f-n", "#f-name", "#preset", "#json-apply"):
        assert page.is_disabled(sel), f"{sel} is editable before the preset is in place"
    assert page.get_attribute("#scene-form", "aria-busy") == "true"
    assert "Loading" in page.inner_text("#submit-note")
    shot(page, "builder-loading")
    held[0].continue_()
    page.wait_for_function("document.getElementById('scene-form').dataset.ready === '1'")
    for sel in ("#run-btn", "#f-n", "#f-name", "#preset"):
        assert page.is_enabled(sel), sel
    assert page.get_attribute("#scene-form", "aria-busy") == "false"
    assert page.input_value("#f-n") == "300"  # the quick preset, in place
    assert "Loading" not in page.inner_text("#submit-note")
    # typed once ready: that is what is submitted (nothing replaces it any more)
    page.fill("#f-n", "160")
    page.fill("#f-name", "typed after ready")
    page.wait_for_timeout(500)
    assert page.input_value("#f-n") == "160"
    with page.expect_request(lambda r: r.url.endswith("/api/jobs") and r.method == "POST") as req:
        page.click("#run-btn")
    sent = json.loads(req.value.post_data)
    assert sent["n"] == 160 and sent["name"] == "typed after ready"
    page.wait_for_function(f"{LIVE}.jobId !== ''")
    jid = page.evaluate(f"{LIVE}.jobId")
    stored = lab.api("GET", f"/api/jobs/{jid}/scene").json()
    assert stored["n"] == 160 and stored["name"] == "typed after ready"
    page.wait_for_function(f"{LIVE}.status === 'completed'", timeout=120_000)
    assert page.console.errors == []
