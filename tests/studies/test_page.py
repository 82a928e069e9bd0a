"""accuracy.html: drawn by the dashboard's own plot code (plots.js inlined like `foamlab
report`), with the rows embedded; it renders offline with one curve per method."""

import json
import re

import pytest

from foamlab.studies.accuracy.page import PANELS, render
from tests.io.offline import offline_page

from .test_table import ROWS

TOL_ROW = {**ROWS[0], "role": "tol", "tol": 1e-4, "wall_s": 0.05, "err_mean_R": 1e-3,
           "err_N": 2e-2, "err_z": 1e-2, "err_mean_R_same_N": 5e-4, "dt_star_removal": 3e-3}
EULER_ROW = {**ROWS[1], "dt": 0.1, "ok": True, "wall_s": 0.2, "err_mean_R": 1e-2,
             "err_N": 5e-2, "err_z": 3e-2, "err_mean_R_same_N": 4e-3, "dt_star_removal": 1e-2}
STUDY = [ROWS[0], TOL_ROW, EULER_ROW, ROWS[1]]


def embedded(page: str) -> dict:
    m = re.search(r'<script id="foamlab-data" type="application/json">(.*?)</script>', page,
                  re.S)
    assert m
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_page_inlines_the_plot_code_and_holds_the_rows():
    page = render(STUDY, "tiny <study>")
    assert not re.search(r"<script[^>]+src=", page)
    assert "window.FoamPlots" in page and "function accuracy(" in page  # plots.js inlined
    assert "<title>tiny &lt;study&gt;</title>" in page
    data = embedded(page)
    assert len(data["rows"]) == len(STUDY)
    assert data["rows"][3]["err_N"] is None  # NaN travels as null
    assert data["rows"][1]["err_mean_R"] == pytest.approx(1e-3)
    for col, _ in PANELS:
        assert f'id="plot-{col}"' in page
    assert "UnstableStep" in page  # the table under the plots


@pytest.mark.browser
@pytest.mark.timeout(120)
def test_page_draws_one_curve_per_method(tmp_path):
    path = tmp_path / "accuracy.html"
    path.write_text(render(STUDY, "tiny study"))
    errors = []
    with offline_page(path, errors) as pg:
        for col, _ in PANELS:
            traces = pg.evaluate(f"document.getElementById('plot-{col}').data.map("
                                 "t => [t.name, t.x.length])")
            # the reference (zero error) and the failed run (NaN) cannot be drawn on log axes
            assert sorted(traces) == [["euler", 1], ["pc2", 1]], (col, traces)
    assert errors == []
