"""The study's HTML page (``accuracy.html`` of ``foamlab accuracy``): error versus wall time,
one panel per measure, drawn by the dashboard's own plot (``FoamPlots.accuracy`` of
``frontend/js/plots.js``) in a self-contained page like ``foamlab report``
(:func:`foamlab.io.page.render_page`), with the rows as a table under the plots."""

from __future__ import annotations

import html
from pathlib import Path

from ...io.page import render_page
from .table import COLUMNS

PANELS = (("err_mean_R", "⟨R⟩(t*): max relative error"),
          ("err_N", "N(t*): max relative error"),
          ("err_z", "z(t*): max relative error"),
          ("dt_star_removal", "removal times: max shift in t*"))

SCRIPT = """  for (const [col] of D.panels) P.accuracy("plot-" + col, D.rows, col);"""


def _cell(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def render(rows: list[dict], title: str) -> str:
    """The page: one log–log panel per measure of :data:`PANELS` (zero errors cannot be shown
    on a log axis and are left out; the table and the CSV have them)."""
    figures = "".join(f'<figure><div id="plot-{col}" class="plotdiv"></div>'
                      f"<figcaption>{html.escape(text)}</figcaption></figure>"
                      for col, text in PANELS)
    head = "".join(f'<th scope="col">{c}</th>' for c in COLUMNS)
    body_rows = "".join("<tr>" + "".join(f'<td class="mono">{_cell(r.get(c))}</td>'
                                         for c in COLUMNS) + "</tr>" for r in rows)
    body = (f'<div class="plots">{figures}</div>\n'
            f'<div class="controls"></div><table aria-label="accuracy study"><thead><tr>{head}'
            f"</tr></thead><tbody>{body_rows}</tbody></table>")
    note = ("foamlab accuracy — error versus wall time (log–log), one curve per method; labels "
            "give tol or dt. A self-contained page (plotly.js inlined).")
    data = {"rows": rows, "panels": [list(p) for p in PANELS]}
    return render_page(title=title, note=note, body=body, data=data, script=SCRIPT)


def write_page(rows: list[dict], path: Path, title: str) -> None:
    Path(path).write_text(render(rows, title), encoding="utf-8")
