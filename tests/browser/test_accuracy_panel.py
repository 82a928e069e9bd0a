"""The Accuracy panel against a real lab: start a tiny study for the builder's scene, follow
it until the plot fills, reopen it from the jobs list, delete it; bad inputs name the field."""

from __future__ import annotations

import pytest

from tests.scenes import tiny_coarsening

from .conftest import shot
from .test_dashboard import open_dashboard, plot_points, set_scene_json

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

ACC = "document.getElementById('panel-accuracy').dataset"
TINY = tiny_coarsening("tiny study (browser)", n=50)


def test_study_from_the_accuracy_panel(page, lab):
    open_dashboard(page, lab)
    set_scene_json(page, TINY)
    page.click("#tab-accuracy")
    # every input of the study form is labelled, with its units
    for inp, unit in (("#acc-tols", "⟨R"), ("#acc-dts", "μ"), ("#acc-ref", "⟨R")):
        label = page.inner_text(f"label[for='{inp[1:]}']")
        assert unit in label, label
    # a bad list is caught before sending, next to its input
    page.fill("#acc-tols", "1e-3, abc")
    page.click("#acc-run")
    assert "tols" in page.inner_text("#acc-errors")
    assert page.get_attribute("#acc-tols", "aria-invalid") == "true"
    # the lab's 422 names the field
    page.fill("#acc-tols", "1e-3, 1e-4")
    page.fill("#acc-dts", "0.1")
    page.fill("#acc-ref", "1e-2")
    page.click("#acc-run")
    page.wait_for_function("document.getElementById('acc-errors').textContent.includes('ref_tol')")
    assert page.get_attribute("#acc-ref", "aria-invalid") == "true"
    assert page.evaluate(f"{ACC}.jobId") == ""
    # a good study runs and fills the plot as its rows arrive (the euler run at dt = 0.005
    # takes longest, so the rows before it are drawn while the study still runs)
    page.evaluate("""() => { window.__accSeen = [];
        const p = document.getElementById('panel-accuracy');
        new MutationObserver(() => window.__accSeen.push([p.dataset.status, Number(p.dataset.rows),
            Number(document.getElementById('plot-accuracy').dataset.points || 0)]))
          .observe(p, {attributes: true}); }""")
    page.fill("#acc-dts", "0.005")
    page.fill("#acc-ref", "1e-7")
    page.click("#acc-run")
    page.wait_for_function(f"{ACC}.jobId !== ''")
    assert page.is_hidden("#acc-errors")
    jid = page.evaluate(f"{ACC}.jobId")
    page.wait_for_function(f"{ACC}.status === 'completed'", timeout=90_000)
    page.wait_for_function(f"Number({ACC}.rows) === 4")
    page.wait_for_function("Number(document.getElementById('plot-accuracy').dataset.points) >= 3")
    assert plot_points(page, "plot-accuracy") >= 3  # two pc2 tolerances and the euler dt
    names = page.evaluate("document.getElementById('plot-accuracy').data.map(t => t.name)")
    assert sorted(names) == ["euler", "pc2"], names
    assert page.evaluate("document.getElementById('plot-accuracy').layout.xaxis.type") == "log"
    assert page.evaluate("document.getElementById('plot-accuracy').layout.yaxis.type") == "log"
    assert page.locator("#acc-table tbody tr").count() == 4
    # the default measure is one that converges (<R> at equal N), explained beside the plot;
    # choosing another explains that one and redraws
    assert page.input_value("#acc-err") == "err_mean_R_same_N"
    assert page.evaluate("document.getElementById('plot-accuracy').layout.yaxis.title.text"
                         ).startswith("error of ⟨R⟩ at equal N")
    assert "same N" in page.inner_text("#acc-err-help")
    assert page.is_visible("#acc-measures")
    assert page.locator("#acc-measures dt[data-selected]").get_attribute(
        "data-measure") == "err_mean_R_same_N"
    for col in ("dt_star_removal", "err_mean_R", "err_N", "err_z"):
        assert page.locator(f"#acc-measures dt[data-measure='{col}']").count() == 1
    page.select_option("#acc-err", "err_mean_R")
    assert "quantised" in page.inner_text("#acc-err-help")
    assert page.locator("#acc-measures dt[data-selected]").get_attribute(
        "data-measure") == "err_mean_R"
    page.select_option("#acc-err", "dt_star_removal")
    assert "removal" in page.evaluate(
        "document.getElementById('plot-accuracy').layout.yaxis.title.text")
    page.select_option("#acc-err", "err_mean_R_same_N")
    seen = page.evaluate("window.__accSeen")
    assert any(st == "running" and 0 < n < 4 for st, n, _ in seen), seen
    assert any(st == "running" and pts > 0 for st, _, pts in seen), seen  # drawn while running
    assert page.evaluate("document.getElementById('acc-progress').value") == 1
    assert "Done" in page.inner_text("#acc-progress-text")
    job = lab.api("GET", f"/api/jobs/{jid}").json()
    assert job["kind"] == "accuracy" and job["status"] == "completed"
    assert job["params"]["tols"] == [1e-3, 1e-4] and job["params"]["dts"] == [0.005]
    with page.expect_download() as dl:
        page.click("#acc-downloads a:text('accuracy.csv')")
    assert open(dl.value.path()).readline().startswith("method,tol,dt,epsilon,role,wall_s")
    shot(page, "accuracy-study")

    # reopened from the jobs list in a fresh page (no sessionStorage)
    page.evaluate("sessionStorage.clear()")
    open_dashboard(page, lab)
    page.click("#tab-runs")
    row = f'tr[data-job-id="{jid}"]'
    page.wait_for_selector(f'{row}[data-kind="accuracy"][data-status="completed"]')
    assert "accuracy study" in page.inner_text(row)
    assert page.is_disabled(f"{row} input[type=checkbox]")  # nothing to overlay
    page.click(f'{row} button:text("Open")')
    page.wait_for_function(f"{ACC}.jobId === '{jid}' && Number({ACC}.rows) === 4")
    assert page.is_visible("#panel-accuracy")
    page.wait_for_function("Number(document.getElementById('plot-accuracy').dataset.points) >= 3")
    assert page.input_value("#acc-tols") == "1e-3, 1e-4"
    assert page.input_value("#acc-ref") == "1e-7"

    # deleted from the jobs list (after confirming)
    page.click("#tab-runs")
    page.once("dialog", lambda d: d.accept())
    page.click(f'{row} button:text("Delete")')
    page.wait_for_selector(row, state="detached")
    assert lab.api("GET", f"/api/jobs/{jid}").status_code == 404
    page.click("#tab-accuracy")
    assert page.evaluate(f"{ACC}.jobId") == ""
    assert [e for e in page.console.errors if "422" not in e] == []
