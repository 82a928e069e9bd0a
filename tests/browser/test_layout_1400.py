"""What a user saw at 1400 px: tables that ran off the right edge (the analysis of a run whose α
is not fitted, the runs list with long names and differing fields), and the builder's and the
sweeps' labels (the quasistatic method, its flow menu, the summary of seeds) (see
conftest.py)."""

from __future__ import annotations

import time

import pytest

from foamlab.scene.presets import get_preset

from .conftest import shot, tiny_scene
from .test_dashboard import open_dashboard

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

RIGHT = """(sel) => Math.max(...[...document.querySelectorAll(sel)]
    .map(e => e.getBoundingClientRect().right))"""


def wait_done(lab, ids, timeout=180):
    t0 = time.monotonic()
    for jid in ids:
        while lab.api("GET", f"/api/jobs/{jid}").json()["status"] not in ("completed", "failed"):
            assert time.monotonic() - t0 < timeout, f"job {jid} did not finish"
            time.sleep(0.5)


def test_tables_fit_a_1400px_window(page, lab):
    quick = lab.api("POST", "/api/jobs", json=get_preset("quick")).json()["id"]
    same = []
    for n, phi, seed, eps, nb in ((150, 0.9, 1, 0.01, 60), (160, 0.88, 2, 0.02, 70)):
        s = tiny_scene(n=n, n_below=nb, phi=phi, seed=seed,
                       name="coarsening of a wet foam, with a long descriptive name")
        s["physics"]["epsilon"] = eps
        r = lab.api("POST", "/api/jobs", json=s)
        assert r.status_code == 201, r.text
        same.append(r.json()["id"])
    wait_done(lab, [quick, *same])
    page.set_viewport_size({"width": 1400, "height": 900})
    open_dashboard(page, lab)
    width = page.evaluate("innerWidth")
    # the analysis of a run whose α is not fitted: its long reason wraps in the table
    page.evaluate(f"window.foamlab.live.open('{quick}')")
    page.wait_for_function("document.getElementById('an-job').dataset.state === 'ready'",
                           timeout=60_000)
    assert page.get_attribute("#an-job", "data-alpha") == ""  # the quick preset: not fitted
    assert "scaling state" in page.text_content("#an-job-table tr[data-key=alpha]")
    wrap = page.evaluate(RIGHT, "#an-job .tablewrap")
    right = page.evaluate(RIGHT, "#an-job-table, #an-job-table td")
    assert right <= wrap + 0.5 and right <= width, (right, wrap, width)
    page.locator("#an-job").scroll_into_view_if_needed()
    shot(page, "analysis-1400")
    # the runs list: long names, the differing fields and the downloads stay in the window
    page.click("#tab-runs")
    for jid in same:
        page.wait_for_function(
            "(id) => (document.querySelector(`tr[data-job-id='${id}'] td.differs`)"
            "?.dataset.differs || '') !== ''", arg=jid)
    wrap = page.evaluate(RIGHT, "#panel-runs .tablewrap")
    right = page.evaluate(RIGHT, "#jobs-table, #jobs-table td, #jobs-table td a")
    assert right <= wrap + 0.5 and right <= width, (right, wrap, width)
    # the zip link's right edge, read in one pass of the page once the link is laid out (the
    # list re-renders as it polls: a handle to the link can go stale between two reads)
    zip_right = page.wait_for_function(
        """(id) => { const a = [...document.querySelectorAll(`tr[data-job-id='${id}'] a`)]
            .find(e => e.textContent.trim().toLowerCase().includes('zip'));
            const r = a ? a.getBoundingClientRect() : null;
            return r && r.width > 0 ? r.right : null; }""", arg=same[0]).json_value()
    assert zip_right <= width, (zip_right, width)
    shot(page, "runs-1400")
    assert page.console.errors == []


def test_quasistatic_labels_and_seed_counts(page, lab):
    page.set_viewport_size({"width": 1400, "height": 900})
    open_dashboard(page, lab)
    assert page.is_hidden("#f-method-hint")
    page.select_option("#f-method", "quasistatic")
    page.wait_for_selector("#qs-fields:not([hidden])")
    # the option's label is short enough to be read whole in its menu
    label = page.evaluate("(() => { const s = document.getElementById('f-method');"
                          " return s.options[s.selectedIndex].textContent; })()")
    assert label == "quasistatic (ε → 0)"
    fits = page.evaluate("""(() => { const s = document.getElementById('f-method');
        const c = document.createElement('canvas').getContext('2d');
        c.font = getComputedStyle(s).font;
        const text = c.measureText(s.options[s.selectedIndex].textContent).width;
        return [text, s.clientWidth]; })()""")
    assert fits[0] + 28 <= fits[1], fits  # the text, the padding and the arrow
    # the hint beside it: what the method is and costs
    hint = page.inner_text("#f-method-hint")
    assert page.is_visible("#f-method-hint")
    assert "ε → 0 limit" in hint and "8×" in hint and "30× at N = 3000" in hint
    # the flow menu shows its default, which the lab takes (the scene leaves it out)
    flow = '[data-path="integrator.quasistatic.flow"]'
    assert page.input_value(flow) == "implicit"
    assert "flow" not in (page.evaluate("window.foamlab.builder.scene.integrator.quasistatic")
                          or {})
    shot(page, "builder-quasistatic")
    page.select_option("#f-method", "pc2")
    assert page.is_hidden("#f-method-hint")
    # a quantity over seeds says how many seeds gave it, when some did not
    texts = page.evaluate("""(async () => {
        const { pmSeeds } = await import('/js/analysis.js');
        return [pmSeeds({ value: 0.303, stderr: 0.0205, n: 1, n_missing: 1 }),
                pmSeeds({ value: 0.31, stderr: 0.01, n: 2, n_missing: 0 }),
                pmSeeds({ value: null, stderr: null, n: 0, n_missing: 2 })]; })()""")
    assert texts == ["0.303 ± 0.0205 (1 of 2 seeds)", "0.31 ± 0.01", "–"]
    # the sweeps' axis titles are readable, with units, not column names
    labels = page.evaluate("""(async () => {
        const { axisLabel } = await import('/js/sweeps.js');
        return ['mean_R_over_R_in', 't_star_R2', 't_star', 'phi', 'physics.epsilon', 'wall_s']
          .map(axisLabel); })()""")
    assert labels[0] == "⟨R⟩/⟨R<sub>in</sub>⟩"
    assert labels[1].startswith("t* at ⟨R⟩/⟨R<sub>in</sub>⟩")
    assert "_" not in "".join(labels)
    assert page.console.errors == []
