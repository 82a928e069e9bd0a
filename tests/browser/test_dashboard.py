"""The dashboard in a real browser against a real lab (see conftest.py)."""

from __future__ import annotations

import csv
import io
import json
import math

import pytest

from .conftest import long_scene, shot, tiny_scene

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

LIVE = "document.getElementById('live').dataset"


def open_dashboard(page, lab):
    page.goto(lab.url + "/")
    page.wait_for_function("document.querySelectorAll('#preset option').length > 0")
    page.wait_for_function("!!document.querySelector('[data-path=\"stages[2].until.n_below\"]')")


def set_scene_json(page, scene: dict, close: bool = False):
    """Through the builder's JSON editor (what a user pasting a scene does); ``close`` folds
    the editor again afterwards, as a user would leave it."""
    if not page.is_visible("#scene-json"):
        page.click("#json-details summary")
    page.fill("#scene-json", json.dumps(scene))
    page.click("#json-apply")
    if close:
        page.click("#json-details summary")


def plot_points(page, div: str) -> int:
    return page.evaluate(
        f"(document.getElementById('{div}').data || []).reduce((a, t) => a + "
        "(t.x ? t.x.filter(v => v !== null).length : 0), 0)")


def wait_status(page, status: str, timeout=90_000):
    page.wait_for_function(f"{LIVE}.status === '{status}'", timeout=timeout)


def test_page_loads_without_console_errors(page, lab):
    open_dashboard(page, lab)
    assert page.evaluate("typeof window.Plotly") == "object", \
        "plotly.js did not load: the lab must serve /vendor/plotly.min.js " \
        "(foamlab.io.assets.add_vendor_routes)"
    assert page.evaluate("typeof window.FoamPlots") == "object"
    names = page.eval_on_selector_all("#preset option", "os => os.map(o => o.value)")
    assert "quick" in names and any(n.startswith("paper-phi-") for n in names)
    assert page.is_hidden("#banner")
    # every input of the builder has a label
    unlabelled = page.evaluate("""[...document.querySelectorAll(
        '#scene-form input, #scene-form select, #scene-form textarea')]
        .filter(i => i.type !== 'hidden' && !(i.labels && i.labels.length)
                     && !i.getAttribute('aria-label')).map(i => i.id || i.dataset.path)""")
    assert unlabelled == []
    # the effect toggles say what runs
    assert "off (cost nothing)" in page.inner_text('[data-path="stages[1]"]')
    shot(page, "dashboard-1280x800")
    # keyboard: arrow keys move between the tabs
    page.focus("#tab-live")
    page.keyboard.press("ArrowRight")
    assert page.evaluate("document.activeElement.id") == "tab-runs"
    assert page.is_visible("#panel-runs") and page.is_hidden("#panel-live")
    page.keyboard.press("ArrowLeft")
    assert page.is_visible("#panel-live")
    # narrow window: one column, nothing wider than the window
    page.set_viewport_size({"width": 420, "height": 860})
    page.wait_for_timeout(300)
    assert page.evaluate("document.documentElement.scrollWidth <= window.innerWidth + 1")
    shot(page, "dashboard-narrow", full_page=True)
    assert page.console.errors == []


def test_preset_run_fills_plots_and_completes(page, lab):
    open_dashboard(page, lab)
    page.select_option("#preset", "quick")
    page.fill("#f-n", "150")
    page.fill('[data-path="stages[2].until.n_below"]', "60")
    page.click("#run-btn")
    page.wait_for_function(f"{LIVE}.jobId !== ''")
    page.wait_for_function(f"Number({LIVE}.seriesCount) > 3", timeout=60_000)
    wait_status(page, "completed")
    jid = page.evaluate(f"{LIVE}.jobId")
    job = lab.api("GET", f"/api/jobs/{jid}").json()
    assert job["status"] == "completed" and job["n"] == 150
    rows = lab.api("GET", f"/api/jobs/{jid}/series").json()["rows"]
    assert int(page.evaluate(f"{LIVE}.seriesCount")) == rows
    page.wait_for_function("document.getElementById('plot-bubbles').data && "
                           "document.getElementById('plot-bubbles').data.length > 1")
    for div in ("plot-R", "plot-N", "plot-A", "plot-z", "plot-pdf", "plot-gstar"):
        assert plot_points(page, div) > 3, div
    assert page.evaluate("document.getElementById('plot-gstar').layout.xaxis.type") == "log"
    assert page.evaluate("document.getElementById('plot-N').layout.yaxis.type") == "log"
    assert "z<sub>c</sub>" in json.dumps(page.evaluate(
        "document.getElementById('plot-z').layout.annotations"))
    assert page.evaluate("document.getElementById('live-progress').value") == 1
    assert "Done" in page.inner_text("#live-message")
    # downloads: the series CSV has the docs/model.md §2 columns
    with page.expect_download() as dl:
        page.click("#live-downloads a:text('series.csv')")
    head = open(dl.value.path()).readline()
    assert head.startswith("t,t_star,N,mean_R")
    # the G* CSV is the API's table; the one the page builds for overlaid runs has its
    # columns and values
    with page.expect_download() as dl:
        page.click("#live-downloads a:text('gstar.csv')")
    api_csv = lab.api("GET", f"/api/jobs/{jid}/gstar?format=csv").text
    assert open(dl.value.path(), newline="").read() == api_csv
    spectra = lab.api("GET", f"/api/jobs/{jid}/gstar").json()
    js_csv = page.evaluate("async (s) => (await import('/js/api.js')).gstarCsv(s)", spectra)
    rows_api = list(csv.DictReader(io.StringIO(api_csv)))
    rows_js = list(csv.DictReader(io.StringIO(js_csv)))
    assert len(rows_api) == len(rows_js) > 3
    assert list(rows_js[0]) == list(rows_api[0])
    for ra, rj in zip(rows_api, rows_js, strict=True):
        for col, va in ra.items():
            try:
                fa, fj = float(va), float(rj[col])
            except ValueError:
                assert rj[col] == va, col
                continue
            assert fj == fa or (math.isnan(fa) and math.isnan(fj)), col
    # omega in 1/t* units
    page.select_option("#w-units", "tstar")
    page.wait_for_timeout(300)
    assert "1/t*" in page.evaluate(
        "document.getElementById('plot-gstar').layout.xaxis.title.text")
    page.evaluate("window.scrollTo(0, 0)")
    shot(page, "run-completed")
    assert page.console.errors == []


def test_cancel_running_job(page, lab):
    open_dashboard(page, lab)
    set_scene_json(page, long_scene())
    page.click("#run-btn")
    page.wait_for_function(f"{LIVE}.status === 'running' && Number({LIVE}.lastEventId) > 2",
                           timeout=60_000)
    assert page.is_enabled("#live-cancel")
    page.click("#live-cancel")
    wait_status(page, "cancelled", timeout=30_000)
    jid = page.evaluate(f"{LIVE}.jobId")
    assert lab.api("GET", f"/api/jobs/{jid}").json()["status"] == "cancelled"
    assert page.is_disabled("#live-cancel")
    assert "Cancelled" in page.inner_text("#live-message")
    assert "Failed" not in page.inner_text("#live-message")
    job = lab.api("GET", f"/api/jobs/{jid}").json()
    # cooperative ("cancelled by request") or, when the worker is inside a long G* probe, the
    # lab's forced stop ("cancelled: worker stopped by force"): a cancel either way, no error
    assert job["error"] is None and job["message"].startswith("cancelled")
    # in the jobs list a cancel does not look like an error (no warning sign)
    page.click("#tab-runs")
    row = f'tr[data-job-id="{jid}"][data-status="cancelled"]'
    page.wait_for_selector(row)
    assert "⚠" not in page.inner_text(row)
    page.click("#tab-live")
    shot(page, "cancelled")
    assert page.console.errors == []


def test_bad_field_shows_its_error(page, lab):
    open_dashboard(page, lab)
    n_jobs = len(lab.api("GET", "/api/jobs").json()["jobs"])
    # client-side check (schema range) next to the field
    page.fill("#f-phi", "1.5")
    page.click("#run-btn")
    err = page.locator("#f-phi >> xpath=ancestor::div[contains(@class,'field')]"
                       "//*[@class='field-error']")
    assert "< 1" in err.inner_text()
    assert page.get_attribute("#f-phi", "aria-invalid") == "true"
    page.fill("#f-phi", "0.9")
    # the lab's 422: stage 2 (relaxation) without a stop condition -> stages[1].until
    page.fill('[data-path="stages[1].until.relaxed.rtol"]', "")
    page.fill('[data-path="stages[1].until.relaxed.window"]', "")
    page.click("#run-btn")
    slot = page.locator('[data-err-slot="stages[1].until"]')
    page.wait_for_function("document.querySelector('[data-err-slot=\"stages[1].until\"]')"
                           ".textContent.length > 0")
    assert "stop condition" in slot.inner_text()
    assert "stages[1].until" in page.inner_text("#form-errors")
    assert len(lab.api("GET", "/api/jobs").json()["jobs"]) == n_jobs  # nothing was queued
    shot(page, "bad-field")
    # the console shows the failed POST (422) as a resource error; nothing else
    assert [e for e in page.console.errors if "422" not in e] == []


def test_a_scene_with_an_initial_state_greys_out_the_placement(page, lab):
    """A scene that gives its bubbles (``initial``) places none: the builder shows n and φ
    read-only and leaves the radius distribution blank, saying why; a preset makes them
    editable again. Pasted without the fields that have defaults (seed, tol), the scene runs
    as given, those fields left to the lab's defaults."""
    open_dashboard(page, lab)
    for f in ("#f-n", "#f-phi", "#f-rmean", "#f-cv"):
        assert page.is_enabled(f), f
    chain = {"name": "four bubbles given", "dim": 2,
             "initial": {"box": [4.0, 4.0],
                         "positions": [[0.5, 2.0], [1.5, 2.0], [2.5, 2.0], [3.5, 2.0]],
                         "radii": [0.8, 0.5, 0.7, 0.45]},
             "physics": {"epsilon": 0.01, "r_min": 0.05},
             "integrator": {"method": "quasistatic"},
             "stages": [{"effects": ["elastic", "gas_film"], "until": {"t_star": 0.05}}],
             "output": {"series_dt_star": 0.01, "snapshots": 2}}
    set_scene_json(page, chain)
    # the preset list names what the form shows now, so choosing a preset is a change
    chosen = "s => s.selectedOptions[0].textContent"
    assert page.eval_on_selector("#preset", chosen) == "— pasted scene —"
    for f in ("#f-n", "#f-phi", "#f-rmean", "#f-cv"):
        assert page.is_disabled(f), f
        assert "initial state" in page.get_attribute(f, "title"), f
    assert page.input_value("#f-rmean") == "" and page.input_value("#f-cv") == ""
    # n and phi as the lab derives them from the state (the scene leaves them out)
    phi = math.pi * sum(r ** 2 for r in chain["initial"]["radii"]) / 16.0
    assert page.input_value("#f-n") == "" and page.input_value("#f-phi") == ""
    assert page.get_attribute("#f-n", "placeholder") == "4 (from initial)"
    assert page.get_attribute("#f-phi", "placeholder") == f"{phi:.4g} (from initial)"
    assert page.get_attribute("#f-rmean", "placeholder") == "from initial.radii"
    assert page.input_value("#f-seed") == ""
    assert page.get_attribute("#f-seed", "placeholder").startswith("default ")
    shot(page, "initial-state-scene")
    n_jobs = len(lab.api("GET", "/api/jobs").json()["jobs"])
    page.click("#run-btn")
    wait_status(page, "completed")
    jobs = lab.api("GET", "/api/jobs").json()["jobs"]
    assert len(jobs) == n_jobs + 1
    ours = [j for j in jobs if j.get("name") == "four bubbles given"]
    assert ours and ours[0]["status"] == "completed", jobs[:2]
    page.select_option("#preset", "quick")
    assert page.eval_on_selector("#preset", chosen).startswith("quick")
    for f in ("#f-n", "#f-phi", "#f-rmean", "#f-cv"):
        assert page.is_enabled(f), f
    assert page.input_value("#f-rmean") != ""
    page.select_option("#preset", "")  # the pasted scene, back from the list
    assert page.input_value("#f-name") == "four bubbles given"
    assert page.is_disabled("#f-n")
    assert page.console.errors == []


def test_reload_mid_run_resumes_the_stream(page, lab):
    open_dashboard(page, lab)
    set_scene_json(page, tiny_scene(n=700, n_below=150, name="resume me"))
    page.click("#run-btn")
    page.wait_for_function(f"Number({LIVE}.seriesCount) >= 3", timeout=60_000)
    jid = page.evaluate(f"{LIVE}.jobId")
    assert lab.api("GET", f"/api/jobs/{jid}").json()["status"] == "running", \
        "the run ended before the reload: make the test scene longer"
    # the last id the page had seen when it was unloaded (events keep arriving until then)
    page.evaluate("addEventListener('pagehide', () => sessionStorage.setItem('test-seen', "
                  "document.getElementById('live').dataset.lastEventId))")
    page.reload()
    page.wait_for_function(f"{LIVE}.jobId === '{jid}'")
    # the builder shows the running job's scene, not the default preset
    page.wait_for_function("document.getElementById('f-name').value === 'resume me'")
    assert page.input_value("#f-n") == "700"
    assert "open run" in page.inner_text("#submit-note")
    resumed = page.evaluate(f"{LIVE}.resumedFrom")
    before = int(page.evaluate("sessionStorage.getItem('test-seen')"))
    # reconnected after the last id kept with the data (not from 0, not past what was seen)
    assert resumed and 0 < int(resumed) <= before
    wait_status(page, "completed", timeout=120_000)
    series = lab.api("GET", f"/api/jobs/{jid}/series").json()
    assert int(page.evaluate(f"{LIVE}.seriesCount")) == series["rows"]
    page_t = page.evaluate("window.foamlab.live.run.series.t")
    assert page_t == pytest.approx(series["series"]["t"], rel=1e-12)  # no loss, no duplicates
    assert plot_points(page, "plot-R") > 3
    shot(page, "resumed")
    assert page.console.errors == []


def test_runs_overlay_and_accuracy_panel(page, lab, tmp_path):
    ids = []
    for phi in (0.86, 0.92):
        r = lab.api("POST", "/api/jobs", json=tiny_scene(phi=phi, name="overlay"))
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    open_dashboard(page, lab)
    page.click("#tab-runs")
    for jid in ids:
        page.wait_for_selector(f'tr[data-job-id="{jid}"][data-status="completed"]',
                               timeout=90_000)
    for jid in ids:
        page.check(f'tr[data-job-id="{jid}"] input[type=checkbox]')
    page.wait_for_function("document.getElementById('plot-overlay').dataset.traces === '2'")
    names = page.evaluate("document.getElementById('plot-overlay').data.map(t => t.name)")
    assert sorted(names) == ["φ=0.86", "φ=0.92"], names
    assert plot_points(page, "plot-overlay") > 6
    page.select_option("#ov-qty", "gstar")
    page.wait_for_function("(document.getElementById('plot-overlay').data || [])"
                           ".some(t => (t.name || '').includes('φ='))")
    shot(page, "overlay")
    # reopen a finished run from storage
    page.click(f'tr[data-job-id="{ids[0]}"] button:text("Open")')
    wait_status(page, "completed")
    page.wait_for_function(f"Number({LIVE}.seriesCount) > 3")
    # the accuracy study, from a file the user picks
    csv = tmp_path / "accuracy.csv"
    csv.write_text("method,tol,dt,wall_s,steps,rejected,err_mean_R,err_N,err_z\n"
                   "pc2,1e-4,,0.5,1000,20,3e-3,1e-2,2e-2\npc2,1e-5,,1.2,2400,30,4e-4,2e-3,5e-3\n"
                   "pc2,1e-6,,3.1,6000,41,5e-5,3e-4,6e-4\neuler,,0.1,0.8,9000,0,1e-2,5e-2,4e-2\n"
                   "euler,,0.01,7.5,90000,0,1e-3,5e-3,4e-3\n")
    page.click("#tab-accuracy")
    page.set_input_files("#acc-file", str(csv))
    page.wait_for_function("(document.getElementById('plot-accuracy').data || []).length === 2")
    assert page.evaluate("document.getElementById('plot-accuracy').layout.xaxis.type") == "log"
    assert page.evaluate("document.getElementById('plot-accuracy').layout.yaxis.type") == "log"
    assert page.locator("#acc-table tbody tr").count() == 5
    shot(page, "accuracy")
    assert page.console.errors == []
