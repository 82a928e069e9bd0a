"""``foamlab report DIR``: one self-contained HTML page for a CLI run folder.

The page holds the dashboard's plots (bubbles coloured by R/<R>, <R>/R_in, N, <A>, z with
z_c = 2D, the radius PDF, G'(omega) and G''(omega)) with plotly.js and the dashboard's plot code
(``frontend/js/plots.js``) inlined, so it opens offline, can be mailed, and needs no server.
Input: what ``foamlab run SCENE --out DIR`` writes (see :mod:`foamlab.io.rundir`).
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np

from .assets import frontend_dir, plotly_js_text
from .rundir import dumps

MAX_SNAPSHOTS = 12          # snapshots embedded (evenly spaced, the last always)
MAX_SNAPSHOT_VALUES = 2_000_000  # numbers embedded over all snapshots


class ReportError(ValueError):
    pass


def _round(a: np.ndarray, digits: int = 6) -> list:
    """Floats to ``digits`` significant digits (float32-like precision) for a compact page."""
    out = []
    for v in np.asarray(a, dtype=np.float64).ravel().tolist():
        out.append(None if not math.isfinite(v) else float(f"{v:.{digits}g}"))
    return out


def read_series(path: Path) -> dict[str, list]:
    import csv

    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    cols = list(rows[0].keys())
    out: dict[str, list] = {}
    for c in cols:
        vals = []
        for r in rows:
            try:
                v = float(r[c])
                vals.append(v if math.isfinite(v) else None)
            except (TypeError, ValueError):
                vals.append(None)
        out[c] = vals
    return out


def _snapshot_files(run: Path) -> list[Path]:
    return sorted((run / "snapshots").glob("snapshot_*.npz"))


def pick_snapshots(files: list[Path], n_values: list[int]) -> list[int]:
    """Indices of the snapshots to embed: evenly spaced, the last always, within budget."""
    if not files:
        return []
    k = min(MAX_SNAPSHOTS, len(files))
    idx = sorted({round(i * (len(files) - 1) / max(k - 1, 1)) for i in range(k)})
    last = idx[-1]
    while len(idx) > 1 and sum(n_values[i] for i in idx) > MAX_SNAPSHOT_VALUES:
        idx = [last] if len(idx) <= 2 else sorted(set(idx[::2]) | {last})
    return idx


def load_snapshot(path: Path) -> dict:
    with np.load(path) as z:
        pos = np.asarray(z["positions"], dtype=np.float64)
        radii = np.asarray(z["radii"], dtype=np.float64)
        box = np.asarray(z["box"], dtype=np.float64)
        d = {
            "index": int(z["index"]) if "index" in z else int(path.stem.split("_")[-1]),
            "t": float(z["t"]) if "t" in z else None,
            "t_star": float(z["t_star"]) if "t_star" in z else None,
            "tilt": float(z["tilt"]) if "tilt" in z else 0.0,
        }
    dim = int(pos.shape[1]) if pos.ndim == 2 and pos.shape[0] else int(len(box))
    d.update(dim=dim, n=int(len(radii)), box=_round(box, 12), positions=_round(pos),
             radii=_round(radii))
    return d


def collect(run: Path) -> dict:
    """Everything the page shows, as JSON-ready data."""
    run = Path(run)
    if not run.is_dir():
        raise ReportError(f"{run} is not a folder")
    if not (run / "series.csv").is_file():
        raise ReportError(f"{run} has no series.csv: not a `foamlab run --out` folder")

    def opt_json(name, default):
        p = run / name
        if not p.is_file():
            return default
        try:
            return json.loads(p.read_text())
        except json.JSONDecodeError as exc:
            raise ReportError(f"{p}: not valid JSON ({exc.msg})") from None

    files = _snapshot_files(run)
    sizes = []
    for f in files:
        with np.load(f) as z:
            sizes.append(int(np.asarray(z["radii"]).size) * 4)
    snaps = [load_snapshot(files[i]) for i in pick_snapshots(files, sizes)]
    scene = opt_json("scene.json", {})
    return {
        "folder": run.resolve().name,
        "scene": scene,
        "summary": opt_json("summary.json", {}),
        "series": read_series(run / "series.csv"),
        "gstar": opt_json("gstar.json", []),
        "pdfs": opt_json("radius_pdf.json", []),
        "snapshots": snaps,
        "snapshots_total": len(files),
    }


def _script_safe(text: str) -> str:
    """Text that cannot end the <script> element it sits in."""
    return text.replace("</", "<\\/").replace("<!--", "<\\!--")


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v)) if v is not None else "–"


def summary_rows(data: dict) -> list[tuple[str, str]]:
    sc, sm = data["scene"], data["summary"]
    integ = sc.get("integrator", {})
    stages = "; ".join(" + ".join(st.get("effects", [])) for st in sc.get("stages", []))
    rows = [
        ("scene", _fmt(sc.get("name"))),
        ("dimension, n, φ", f"{_fmt(sc.get('dim'))}D, {_fmt(sc.get('n'))}, "
                            f"{_fmt(sc.get('phi'))}"),
        ("⟨R_in⟩, cv", f"{_fmt(sc.get('radius', {}).get('mean'))}, "
                       f"{_fmt(sc.get('radius', {}).get('cv'))}"),
        ("ε, seed", f"{_fmt(sc.get('physics', {}).get('epsilon'))}, {_fmt(sc.get('seed'))}"),
        ("integrator", f"{_fmt(integ.get('method'))}, tol {_fmt(integ.get('tol'))}"
                       + (f", dt {_fmt(integ.get('dt'))}" if integ.get("dt") else "")),
        ("stages", html.escape(stages) or "none"),
    ]
    if sm:
        rows += [
            ("result", f"{_fmt(sm.get('stop_reason'))}"
                       + (f" — {_fmt(sm.get('message'))}" if sm.get("message") else "")),
            ("N", f"{_fmt(sm.get('n_initial'))} → {_fmt(sm.get('n_final'))}"),
            ("t*, t at the end", f"{_fmt(sm.get('t_star_end'))}, {_fmt(sm.get('t_end'))}"),
            ("wall time", f"{_fmt(sm.get('wall_s'))} s, "
                          f"{_fmt((sm.get('integrator') or {}).get('accepted'))} steps"),
        ]
    return rows


PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<style>
body {{ font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 0; color: #1b1f24;
  background: #f6f7f9; font-size: 14px; }}
header {{ background: #fff; border-bottom: 1px solid #d5d9de; padding: .6rem 1rem; }}
h1 {{ font-size: 1.2rem; margin: 0; }}
main {{ padding: .8rem 1rem 2rem; }}
table {{ border-collapse: collapse; background: #fff; border: 1px solid #d5d9de; }}
th, td {{ text-align: left; padding: .25rem .6rem; border-bottom: 1px solid #eceff3; }}
th {{ color: #5b6470; font-weight: 600; }}
.controls {{ display: flex; gap: .6rem; align-items: center; flex-wrap: wrap; margin: .8rem 0; }}
.controls label {{ color: #5b6470; font-size: .85rem; }}
.plots {{ display: grid; grid-template-columns: repeat(auto-fill, minmax(340px, 1fr));
  gap: .6rem; }}
figure {{ margin: 0; background: #fff; border: 1px solid #d5d9de; border-radius: 8px;
  padding: .3rem; }}
figure.big {{ grid-row: span 2; }}
figcaption {{ font-size: .8rem; color: #5b6470; padding: 0 .3rem .2rem; }}
.plotdiv {{ width: 100%; height: 270px; }} .square {{ height: 560px; }}
.help {{ color: #5b6470; font-size: .82rem; }}
</style>
<script>{plotly}</script>
<script>{plots}</script>
</head><body>
<header><h1>{title}</h1><span class="help">foamlab report of <code>{folder}</code> — a
self-contained page (plotly.js inlined); t in μ₀/σ₀, t* = εt, lengths in box units.</span>
</header>
<main>
<table aria-label="run summary"><tbody>{rows}</tbody></table>
<div class="controls">
  <label for="x-mode">Time axis</label>
  <select id="x-mode"><option value="t_star">t* (log)</option><option value="t">t (linear)</option>
  <option value="t_log">t (log)</option></select>
  <label for="w-units">ω in</label>
  <select id="w-units"><option value="mech">σ₀/μ₀</option>
  <option value="tstar">1/t*</option></select>
  <label for="snap-pick">Snapshot</label><select id="snap-pick"></select>
  <span class="help" id="snap-note"></span>
</div>
<div class="plots">
<figure class="big"><div id="plot-bubbles" class="plotdiv square"></div>
<figcaption>Bubbles, coloured by R/⟨R⟩</figcaption></figure>
<figure><div id="plot-R" class="plotdiv"></div>
<figcaption>Mean radius ⟨R⟩(t)/R<sub>in</sub></figcaption></figure>
<figure><div id="plot-N" class="plotdiv"></div>
<figcaption>Bubble number N(t)</figcaption></figure>
<figure><div id="plot-A" class="plotdiv"></div>
<figcaption>Mean contact area ⟨A⟩(t)</figcaption></figure>
<figure><div id="plot-z" class="plotdiv"></div>
<figcaption>Contact number z(t), jamming z<sub>c</sub> = 2D</figcaption></figure>
<figure><div id="plot-pdf" class="plotdiv"></div>
<figcaption>Radius PDF of R/⟨R⟩</figcaption></figure>
<figure><div id="plot-gstar" class="plotdiv"></div>
<figcaption>G′(ω) (solid), G″(ω) (dashed) per age</figcaption></figure>
</div>
</main>
<script id="foamlab-data" type="application/json">{data}</script>
<script>
(function () {{
  "use strict";
  const D = JSON.parse(document.getElementById("foamlab-data").textContent);
  const P = window.FoamPlots;
  const $ = (id) => document.getElementById(id);
  const pick = $("snap-pick");
  D.snapshots.forEach((s, i) => {{
    const o = document.createElement("option");
    o.value = String(i);
    o.textContent = "#" + s.index + " · t* " + P.fmt(s.t_star) + " · N " + s.n;
    pick.append(o);
  }});
  pick.value = String(D.snapshots.length - 1);
  $("snap-note").textContent = D.snapshots_total > D.snapshots.length
    ? D.snapshots.length + " of " + D.snapshots_total + " snapshots embedded" : "";
  const dim = D.scene.dim || 2;
  function draw() {{
    const runs = [{{ label: D.scene.name || "run", series: D.series, dim }}];
    const xmode = $("x-mode").value;
    for (const k of ["R", "N", "A", "z"]) P.series("plot-" + k, k, runs, {{ xmode }});
    P.pdf("plot-pdf", D.pdfs);
    P.gstar("plot-gstar", D.gstar, {{ units: $("w-units").value }});
  }}
  function drawSnap() {{ P.bubbles("plot-bubbles", D.snapshots[Number(pick.value)] || null); }}
  $("x-mode").addEventListener("change", draw);
  $("w-units").addEventListener("change", draw);
  pick.addEventListener("change", drawSnap);
  draw();
  drawSnap();
  document.body.dataset.ready = "1";
}})();
</script>
</body></html>
"""


def render(data: dict, title: str | None = None) -> str:
    plots_js = (frontend_dir() / "js" / "plots.js").read_text(encoding="utf-8")
    title = title or f"foamlab — {data['scene'].get('name') or data['folder']}"
    rows = "".join(f"<tr><th scope=\"row\">{html.escape(k)}</th><td>{v}</td></tr>"
                   for k, v in summary_rows(data))
    return PAGE.format(title=html.escape(title), folder=html.escape(data["folder"]),
                       plotly=_script_safe(plotly_js_text()), plots=_script_safe(plots_js),
                       rows=rows, data=_script_safe(dumps(data)))


def make_report(run: Path, out: Path | None = None, title: str | None = None) -> Path:
    """Write the report page (default ``RUN/report.html``) and return its path."""
    run = Path(run)
    data = collect(run)
    out = Path(out) if out else run / "report.html"
    out.write_text(render(data, title), encoding="utf-8")
    return out
