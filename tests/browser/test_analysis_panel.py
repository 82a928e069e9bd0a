"""The Analysis panels in Chromium against a real lab: the committed run folder imported and
opened shows α (the value foamlab.analysis gives on the folder) with its window drawn on the
⟨R⟩ log-log plot, τc and the z crossing; a finished sweep shows τc and α per φ."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import pytest

from foamlab.analysis import analyse_folder

from .conftest import shot
from .test_dashboard import open_dashboard, set_scene_json
from .test_sweeps import MICRO, set_axes

DATA = Path(__file__).resolve().parents[1] / "data" / "analysis_run"


def import_run(lab) -> str:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(DATA.rglob("*")):
            if p.is_file():
                z.write(p, p.relative_to(DATA).as_posix())
    r = lab.api("POST", "/api/jobs/import", content=buf.getvalue(),
                headers={"Content-Type": "application/zip"})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_run_analysis_panel(page, lab):
    jid = import_run(lab)
    want = analyse_folder(DATA)["alpha"]
    open_dashboard(page, lab)
    page.click("#tab-runs")
    page.click(f"[data-job-action='open:{jid}']")
    page.wait_for_function(f"document.getElementById('an-job').dataset.jobId === '{jid}'")
    page.wait_for_function("document.getElementById('an-job').dataset.state === 'ready'")
    alpha = float(page.get_attribute("#an-job", "data-alpha"))
    assert alpha == pytest.approx(want["value"], rel=1e-9)
    row = page.text_content("#an-job-table tr[data-key=alpha] td.mono")
    assert "±" in row and row.startswith(f"{want['value']:.3g}"[:4])
    assert "31.59" in page.text_content("#an-job-table tr[data-key=tau_c_R2]")
    assert "never below z_c = 4" in page.text_content("#an-job-table tr[data-key=z]")
    assert "1 shear-unstable" in page.text_content("#an-job-table tr[data-key=tau_r]")
    # the fit drawn over its window, the window shaded
    win = page.get_attribute("#plot-an-R", "data-window")
    assert [float(v) for v in win.split(",")] == pytest.approx(want["window"])
    fit = page.evaluate("""() => { const d = document.getElementById('plot-an-R');
        const t = d.data.find(t => t.name.startsWith('fit'));
        return {x0: t.x[0], x1: t.x[t.x.length - 1], rect: d.layout.shapes[0].type,
                axis: d.layout.xaxis.type}; }""")
    assert fit["x0"] == pytest.approx(want["window"][0]) and fit["x1"] == \
        pytest.approx(want["window"][1])
    assert fit["rect"] == "rect" and fit["axis"] == "log"
    assert "α fitted on t*" in page.text_content("#an-job-note")
    shot(page, "analysis-run", full_page=True)
    assert not page.console.errors


def test_sweep_analysis_panel(page, lab):
    open_dashboard(page, lab)
    set_scene_json(page, MICRO, close=True)
    page.click("#tab-sweeps")
    set_axes(page, [("phi", "0.86, 0.9")])
    page.click("#sw-run")
    page.wait_for_function("document.getElementById('panel-sweeps').dataset.status === "
                           "'completed'", timeout=120_000)
    page.wait_for_function("document.getElementById('an-sweep').dataset.state === 'ready'")
    keys = page.eval_on_selector_all("#an-sweep-table tr", "rs => rs.map(r => r.dataset.key)")
    assert keys[:2] == ["group-0.86", "group-0.9"]
    assert "fit-R2" in keys and "fit-N_half" in keys
    # two φ groups: too few for φc (the fit says why)
    assert "at least 4" in page.text_content("#an-sweep-table tr[data-key=fit-R2]")
    assert page.get_attribute("#an-sweep", "data-phi-c") == ""
    assert page.get_attribute("#plot-an-tauc", "data-traces") == "2"
    shot(page, "analysis-sweep", full_page=True)
    assert not page.console.errors
