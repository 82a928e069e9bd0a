"""The Sweeps view in Chromium against a real lab: a 2x2 sweep from the builder's scene and
the grid editor, its points' table, the overlay coloured by the swept value, the summary plot,
opening a point in the live view, a bad grid entry named, cancel and delete."""

from __future__ import annotations

from .conftest import long_scene, shot
from .test_dashboard import open_dashboard, set_scene_json

MICRO = {"name": "micro sweep", "seed": 1, "dim": 2, "n": 30, "phi": 0.9,
         "physics": {"epsilon": 0.05},
         "stages": [{"effects": ["elastic", "compress"],
                     "compress": {"phi_start": 0.5, "rate": 2.0}},
                    {"effects": ["elastic", "gas_film"], "until": {"t_star": 2.0}}],
         "output": {"series_dt_star": 0.1, "snapshots": 1}}


def open_sweeps(page, lab, scene):
    open_dashboard(page, lab)
    set_scene_json(page, scene, close=True)
    page.click("#tab-sweeps")
    page.wait_for_selector("#panel-sweeps:not([hidden])")


def set_axes(page, axes):
    rows = page.locator("#sw-axes tbody tr")
    while rows.count() > len(axes):
        rows.nth(rows.count() - 1).locator("button").click()
    while rows.count() < len(axes):
        page.click("#sw-add")
    for i, (field, values) in enumerate(axes):
        rows.nth(i).locator(".sw-field").fill(field)
        rows.nth(i).locator(".sw-values").fill(values)


def test_sweep_runs_plots_and_opens_a_point(page, lab):
    open_sweeps(page, lab, MICRO)
    set_axes(page, [("phi", "0.86, 0.9"), ("seed", "1, 2")])
    assert page.text_content("#sw-count") == "4 points"
    page.click("#sw-run")
    page.wait_for_function("document.getElementById('panel-sweeps').dataset.sweepId !== ''")
    page.wait_for_function("document.getElementById('panel-sweeps').dataset.status === "
                           "'completed'", timeout=120_000)
    assert page.locator("#sw-table tbody tr").count() == 4
    assert page.locator("#sw-table tbody tr[data-status=completed]").count() == 4
    page.wait_for_function("document.getElementById('plot-sw-overlay').dataset.traces === '4'")
    # the overlay: 4 lines coloured by phi (two colours), plus the colour bar
    colours = page.evaluate("""() => document.getElementById('plot-sw-overlay').data
        .filter(t => t.mode === 'lines').map(t => t.line.color)""")
    assert len(colours) == 4 and len(set(colours)) == 2
    # summary: final z against phi, one line per seed
    page.select_option("#sw-qty", "final_z")
    page.select_option("#sw-x", "phi")
    page.wait_for_function("document.getElementById('plot-sw-summary').dataset.traces === '2'")
    xs = page.evaluate("() => document.getElementById('plot-sw-summary').data.map(t => t.x)")
    assert xs == [[0.86, 0.9], [0.86, 0.9]]
    # axis titles in words and units, not column names
    assert page.evaluate("""() => ['plot-sw-overlay', 'plot-sw-summary'].map(id =>
        (document.getElementById(id).layout.annotations || []).length)""") == [0, 0]
    titles = page.evaluate("""() => ['plot-sw-overlay', 'plot-sw-summary'].map(id => {
        const l = document.getElementById(id).layout;
        return [l.xaxis.title.text, l.yaxis.title.text]; })""")
    assert titles == [["t* = εt (coarsening age)", "⟨R⟩/⟨R<sub>in</sub>⟩"],
                      ["φ (gas fraction)", "final z"]], titles
    page.select_option("#sw-obs", "N")
    shot(page, "sweeps-completed", full_page=True)
    # open point 2 in the live view
    job_id = page.get_attribute("#sw-table tbody tr:nth-child(3)", "data-job-id")
    page.locator("#sw-table tbody tr:nth-child(3) .sw-open").click()
    page.wait_for_selector("#panel-live:not([hidden])")
    page.wait_for_function(f"document.getElementById('live').dataset.jobId === '{job_id}'")
    page.wait_for_function("document.getElementById('live').dataset.status === 'completed'")
    # back in the Sweeps view: delete the sweep with its jobs
    page.click("#tab-sweeps")
    page.click("#sw-delete")
    page.wait_for_function("document.getElementById('panel-sweeps').dataset.sweepId === ''")
    assert page.locator("#sw-table tbody tr").count() == 0
    assert lab.api("GET", f"/api/jobs/{job_id}").status_code == 404
    # the live view let go of the deleted point (no request for it after it is gone)
    assert page.get_attribute("#live", "data-job-id") == ""
    assert page.console.errors == []


def test_bad_grid_entry_is_named(page, lab):
    open_sweeps(page, lab, MICRO)
    set_axes(page, [("physics.epsilon", "0.1, -1")])
    page.click("#sw-run")
    page.wait_for_selector("#sw-errors:not([hidden])")
    text = page.text_content("#sw-errors")
    assert "grid.physics.epsilon[1]" in text and "greater than or equal to 0" in text
    shot(page, "sweeps-bad-grid")
    assert page.get_attribute("#panel-sweeps", "data-sweep-id") == ""


def test_cancel_stops_the_sweep(page, lab):
    open_sweeps(page, lab, long_scene())
    set_axes(page, [("seed", "1, 2, 3")])
    page.click("#sw-run")
    page.wait_for_function("document.getElementById('panel-sweeps').dataset.status === "
                           "'running'", timeout=60_000)
    page.click("#sw-cancel")
    page.wait_for_function("document.getElementById('panel-sweeps').dataset.status === "
                           "'cancelled'", timeout=20_000)
    assert page.locator("#sw-table tbody tr[data-status=cancelled]").count() == 3
    # no point finished: both plots say so
    notes = page.evaluate("""() => ['plot-sw-overlay', 'plot-sw-summary'].map(id =>
        (document.getElementById(id).layout.annotations || []).map(a => a.text))""")
    assert notes == [["no finished point yet"], ["no finished point yet"]], notes
    shot(page, "sweeps-cancelled")
    page.click("#sw-delete")
    page.wait_for_function("document.getElementById('panel-sweeps').dataset.sweepId === ''")
    assert page.console.errors == []
