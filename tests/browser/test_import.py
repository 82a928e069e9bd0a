"""Importing a run archive from the Runs tab in Chromium against a real lab: the first
import makes a job and says so; the same file again names the job it already became and
makes no second one."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

from .test_dashboard import open_dashboard

DATA = Path(__file__).resolve().parents[1] / "data" / "analysis_run"


def test_the_same_archive_twice_is_one_run(page, lab, tmp_path):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(DATA.rglob("*")):
            if p.is_file():
                z.write(p, f"analysis_run/{p.relative_to(DATA).as_posix()}")
    archive = tmp_path / "colleague-run.zip"
    archive.write_bytes(buf.getvalue())
    before = lab.api("GET", "/api/jobs?limit=200").json()["count"]
    open_dashboard(page, lab)
    page.click("#tab-runs")
    page.set_input_files("#import-file", str(archive))
    page.wait_for_function("document.getElementById('import-note').textContent"
                           ".startsWith('Imported as ')")
    jobs = lab.api("GET", "/api/jobs?limit=200").json()
    assert jobs["count"] == before + 1
    jid = next(j["id"] for j in jobs["jobs"] if j["origin"] == "imported"
               and j["id"][:8] in page.text_content("#import-note"))
    page.set_input_files("#import-file", str(archive))
    page.wait_for_function("document.getElementById('import-note').textContent"
                           ".startsWith('Already imported as ')")
    assert jid[:8] in page.text_content("#import-note")
    assert lab.api("GET", "/api/jobs?limit=200").json()["count"] == before + 1
