"""``foamlab report DIR``: one self-contained HTML page for a CLI run folder.

The page (:mod:`.page`) holds the dashboard's plots (bubbles coloured by R/<R>, <R>/R_in, N,
<A>, z with z_c = 2D, the radius PDF, G'(omega) and G''(omega)) with plotly.js and the
dashboard's plot code (``frontend/js/plots.js``) inlined, so it opens offline, can be mailed,
and needs no server.
Input: what ``foamlab run SCENE --out DIR`` writes (see :mod:`foamlab.io.rundir`).
"""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

from .page import render_page
from .rundir import REPORT_HTML, SERIES_CSV, RunFolder, RunFolderError, read_series_csv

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
    """A series.csv as JSON-ready columns (non-numbers and non-finite values as None)."""
    return {c: [v if math.isfinite(v) else None for v in a.tolist()]
            for c, a in read_series_csv(path).items()}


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
    try:
        folder = RunFolder(run)
        files = folder.snapshot_files()
        sizes = []
        for f in files:
            with np.load(f) as z:
                sizes.append(int(np.asarray(z["radii"]).size) * 4)
        return {
            "folder": folder.path.resolve().name,
            "scene": folder.scene(),
            "summary": folder.summary(),
            "series": read_series(folder.path / SERIES_CSV),
            "gstar": folder.gstar(),
            "pdfs": folder.radius_pdfs(),
            "snapshots": [load_snapshot(files[i]) for i in pick_snapshots(files, sizes)],
            "snapshots_total": len(files),
        }
    except RunFolderError as exc:
        raise ReportError(str(exc)) from None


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
    spectra = data.get("gstar") or []
    if spectra:
        untrusted = sum(1 for g in spectra
                        if g.get("converged") is False or g.get("shear_stable") is False)
        unjammed = sum(1 for g in spectra if g.get("unjammed"))
        rows.append(("G* spectra", f"{len(spectra)} taken, {untrusted} not trusted "
                     f"(not converged or G0 < 0: grey, dotted), {unjammed} unjammed (G = 0)"))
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


BODY = """<table aria-label="run summary"><tbody>{rows}</tbody></table>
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
<figcaption>G′(ω) (solid), G″(ω) (dashed) per age; grey dotted: not converged or G0 &lt; 0
(the reason on hover)</figcaption></figure>
</div>"""

SCRIPT = """  const pick = $("snap-pick");
  D.snapshots.forEach((s, i) => {
    const o = document.createElement("option");
    o.value = String(i);
    o.textContent = "#" + s.index + " · t* " + P.fmt(s.t_star) + " · N " + s.n;
    pick.append(o);
  });
  pick.value = String(D.snapshots.length - 1);
  $("snap-note").textContent = D.snapshots_total > D.snapshots.length
    ? D.snapshots.length + " of " + D.snapshots_total + " snapshots embedded" : "";
  const dim = D.scene.dim || 2;
  function draw() {
    const runs = [{ label: D.scene.name || "run", series: D.series, dim }];
    const xmode = $("x-mode").value;
    for (const k of ["R", "N", "A", "z"]) P.series("plot-" + k, k, runs, { xmode });
    P.pdf("plot-pdf", D.pdfs);
    P.gstar("plot-gstar", D.gstar, { units: $("w-units").value });
  }
  function drawSnap() { P.bubbles("plot-bubbles", D.snapshots[Number(pick.value)] || null); }
  $("x-mode").addEventListener("change", draw);
  $("w-units").addEventListener("change", draw);
  pick.addEventListener("change", drawSnap);
  draw();
  drawSnap();"""


def render(data: dict, title: str | None = None) -> str:
    title = title or f"foamlab — {data['scene'].get('name') or data['folder']}"
    rows = "".join(f"<tr><th scope=\"row\">{html.escape(k)}</th><td>{v}</td></tr>"
                   for k, v in summary_rows(data))
    note = (f"foamlab report of <code>{html.escape(data['folder'])}</code> — a "
            "self-contained page (plotly.js inlined); t in μ₀/σ₀, t* = εt, lengths in box units.")
    return render_page(title=title, note=note, body=BODY.format(rows=rows), data=data,
                       script=SCRIPT)


def make_report(run: Path, out: Path | None = None, title: str | None = None) -> Path:
    """Write the report page (default ``RUN/report.html``) and return its path."""
    run = Path(run)
    data = collect(run)
    out = Path(out) if out else run / REPORT_HTML
    out.write_text(render(data, title), encoding="utf-8")
    return out
