"""``foamlab report DIR``: a self-contained HTML page for a CLI run folder."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from foamlab.cli import main
from foamlab.scene.presets import get_preset
from tests.browser.conftest import ARTIFACTS

from .offline import offline_page

FOAMLAB = str(Path(sys.executable).with_name("foamlab"))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    scene = get_preset("quick")
    scene.update(n=150, name="report test")
    scene["stages"][2]["until"]["n_below"] = 60
    scene["probes"]["gstar"]["damping"] = "mean_field"  # the report does not depend on it
    d = tmp_path_factory.mktemp("report")
    (d / "scene.json").write_text(json.dumps(scene))
    out = d / "run"
    res = subprocess.run([FOAMLAB, "run", str(d / "scene.json"), "--out", str(out), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture(scope="module")
def report(run_dir):
    res = subprocess.run([FOAMLAB, "report", str(run_dir)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    path = run_dir / "report.html"
    assert str(path) in res.stdout
    return path


def embedded(page: str) -> dict:
    m = re.search(r'<script id="foamlab-data" type="application/json">(.*?)</script>', page,
                  re.S)
    assert m
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_report_is_self_contained_and_holds_the_data(report, run_dir):
    page = report.read_text()
    # no external resources: no script with a src, and outside the inlined scripts no tag
    # that loads anything over http(s) (plotly.js itself holds link texts in strings)
    assert not re.search(r"<script[^>]+src=", page)
    markup = re.sub(r"<script\b[^>]*>.*?</script>", "", page, flags=re.S)
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", markup)
    assert "<link" not in markup and "@import" not in markup
    # plotly.js and the dashboard's plot code are inlined
    assert "plotly.js v" in page[:5_000_000] or "Plotly" in page
    assert "window.FoamPlots" in page
    data = embedded(page)
    series = data["series"]
    csv_rows = (run_dir / "series.csv").read_text().strip().splitlines()
    assert len(series["t"]) == len(csv_rows) - 1
    assert series["N"][0] == 150 and series["N"][-1] < 60
    assert data["gstar"] and {"omega", "g_prime", "g_double_prime"} <= set(data["gstar"][0])
    assert data["pdfs"] and "density" in data["pdfs"][0]
    snaps = data["snapshots"]
    assert 1 <= len(snaps) <= 12 and snaps[-1]["n"] == series["N"][-1]
    assert len(snaps[-1]["positions"]) == 2 * snaps[-1]["n"]
    assert data["summary"]["stop_reason"] == "n_below" or data["summary"]["ok"]
    assert "report test" in page


def test_report_errors_name_the_problem(tmp_path, capsys):
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert main(["report", str(tmp_path)]) == 2
    assert "series.csv" in capsys.readouterr().err


def test_report_out_option(run_dir, tmp_path):
    out = tmp_path / "page.html"
    assert main(["report", str(run_dir), "--out", str(out), "--title", "my <run>", "--quiet"]) == 0
    text = out.read_text()
    assert "<title>my &lt;run&gt;</title>" in text


@pytest.mark.browser
@pytest.mark.timeout(120)
def test_report_renders_without_console_errors(report):
    errors = []
    with offline_page(report, errors) as pg:
        counts = pg.evaluate("""['plot-bubbles','plot-R','plot-N','plot-A','plot-z','plot-pdf',
            'plot-gstar'].map(id => (document.getElementById(id).data || []).length)""")
        assert all(c > 0 for c in counts), counts
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        pg.screenshot(path=str(ARTIFACTS / "report.png"), full_page=True)
        pg.select_option("#snap-pick", index=0)
        pg.wait_for_timeout(200)
    assert errors == []


@pytest.fixture(scope="module")
def unrelaxed_run(tmp_path_factory):
    """A run whose G* probes linearise about unrelaxed states: every spectrum is marked."""
    scene = get_preset("quick")
    scene.update(n=120, name="unrelaxed report")
    scene["stages"][2]["until"]["n_below"] = 80
    scene["probes"]["gstar"].update(relax=False, at_t_star=[1])
    scene["probes"]["gstar"]["omega"]["points"] = 10
    d = tmp_path_factory.mktemp("report_unrelaxed")
    (d / "scene.json").write_text(json.dumps(scene))
    out = d / "run"
    res = subprocess.run([FOAMLAB, "run", str(d / "scene.json"), "--out", str(out), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert main(["report", str(out), "--quiet"]) == 0
    return out / "report.html"


def test_report_marks_unconverged_spectra(unrelaxed_run):
    page = unrelaxed_run.read_text()
    (g,) = embedded(page)["gstar"]
    assert g["converged"] is False and g["tau_r"] is None and "largest force" in g["reason"]
    assert "1 taken, 1 not trusted" in page


@pytest.mark.browser
@pytest.mark.timeout(120)
def test_report_draws_unconverged_spectra_grey_with_the_reason(unrelaxed_run):
    errors = []
    with offline_page(unrelaxed_run, errors) as pg:
        traces = pg.evaluate("""document.getElementById('plot-gstar').data.map(t => (
            {color: t.line.color, dash: t.line.dash, hover: t.hovertemplate, name: t.name}))""")
        assert len(traces) == 2
        assert all(t["color"] == "#9a9a9a" and t["dash"] in ("dot", "dashdot") for t in traces)
        assert all("largest force" in t["hover"] for t in traces)
        assert "not converged" in traces[0]["name"]
    assert errors == []
