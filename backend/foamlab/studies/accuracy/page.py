"""The study's HTML page (``accuracy.html`` of ``foamlab accuracy``): error versus wall time,
one panel per measure, drawn by the dashboard's own plot (``FoamPlots.accuracy`` of
``frontend/js/plots.js``) in a self-contained page like ``foamlab report``
(:func:`foamlab.io.page.render_page`), with the rows as a table under the plots."""

from __future__ import annotations

import html
from pathlib import Path

from ...io.page import render_page
from .table import COLUMNS

# the convergent measures first (the dashboard's Accuracy panel defaults to the first); the
# others are quantised by removals and contacts (docs/accuracy.md)
PANELS = (("err_mean_R_same_N", "⟨R⟩ at equal N: max relative error"),
          ("dt_star_removal", "removal times: max shift in t*"),
          ("err_mean_R", "⟨R⟩(t*) over all rows: max relative error"),
          ("err_N", "N(t*): max relative error"),
          ("err_z", "z(t*): max relative error"))

HELP = {
    "err_mean_R_same_N": "over the rows where the run and the reference have the same N: the "
                         "smooth error of the coarsening dynamics; it falls with the tolerance "
                         "(about tol^(2/3) for pc2) and in proportion to dt for euler.",
    "dt_star_removal": "the largest shift of the times at which N first fell below each level "
                       "both runs reached; steps land on each bubble's crossing of r_min, so "
                       "removal times converge at the integrator's order.",
    "err_mean_R": "also counts rows where one run has removed a bubble and the other not yet: "
                  "about 1/N there whatever the tolerance, so it does not fall steadily.",
    "err_N": "0, or at least 1/N when a removal falls on the other side of a row time.",
    "err_z": "one contact opening or closing costs 2/(N z); marginal contacts flip with any "
             "perturbation, so it has a floor.",
}

SCRIPT = """  for (const [col] of D.panels) P.accuracy("plot-" + col, D.rows, col);"""


def _cell(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def render(rows: list[dict], title: str) -> str:
    """The page: one log–log panel per measure of :data:`PANELS`, each explained in its
    caption (:data:`HELP`; zero errors cannot be shown on a log axis and are left out; the
    table and the CSV have them)."""
    figures = "".join(f'<figure><div id="plot-{col}" class="plotdiv"></div>'
                      f"<figcaption><strong>{html.escape(text)}</strong> "
                      f"(<code>{col}</code>): {html.escape(HELP[col])}</figcaption></figure>"
                      for col, text in PANELS)
    intro = ("<p>Each run is compared with the reference run at its own series rows. N, z "
             "and, through the removals, ⟨R⟩ jump, so errors over all rows are quantised (0 "
             "or about 1/N): the first two panels are the measures that fall with the "
             "tolerance.</p>")
    head = "".join(f'<th scope="col">{c}</th>' for c in COLUMNS)
    body_rows = "".join("<tr>" + "".join(f'<td class="mono">{_cell(r.get(c))}</td>'
                                         for c in COLUMNS) + "</tr>" for r in rows)
    body = (f'{intro}<div class="plots">{figures}</div>\n'
            f'<div class="controls"></div><table aria-label="accuracy study"><thead><tr>{head}'
            f"</tr></thead><tbody>{body_rows}</tbody></table>")
    note = ("foamlab accuracy — error versus wall time (log–log), one curve per method; labels "
            "give tol or dt. A self-contained page (plotly.js inlined).")
    data = {"rows": rows, "panels": [list(p) for p in PANELS]}
    return render_page(title=title, note=note, body=body, data=data, script=SCRIPT)


def write_page(rows: list[dict], path: Path, title: str) -> None:
    Path(path).write_text(render(rows, title), encoding="utf-8")
