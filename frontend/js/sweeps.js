// Sweeps: submit the builder's scene with a grid (rows of field + values), follow a sweep
// (its points' status and progress from /api/sweeps/{id}/events), overlay one observable of
// every finished point coloured by a swept field, plot a summary quantity against a swept
// field, open a point in the live view, cancel or delete the sweep.

import { ApiError, TERMINAL, request as call } from "./api.js";

const $ = (id) => document.getElementById(id);
// the grey note of an empty plot (plots.js)
const emptyNote = (text) => window.FoamPlots.emptyNote(text);

/** "0.86, 0.9, 1e-3, true, pc2" -> [0.86, 0.9, 0.001, true, "pc2"] (JSON where it parses). */
export function parseValues(text) {
  return text.split(",").map((t) => t.trim()).filter((t) => t !== "").map((t) => {
    try { return JSON.parse(t); } catch { return t; }
  });
}

// axis titles: the series columns (docs/model.md §2) and the sweep summary table's (§6), with units
const COLUMN_LABELS = {
  t_star: "t* = εt (coarsening age)",
  mean_R_over_R_in: "⟨R⟩/⟨R<sub>in</sub>⟩",
  N: "N (bubbles)",
  z: "z (contacts per bubble, rattlers removed)",
  mean_A: "⟨A⟩ (box units<sup>D−1</sup>)",
  phi: "φ (gas fraction)",
  pressure: "p (σ<sub>0</sub>/box length)",
  t_star_R2: "t* at ⟨R⟩/⟨R<sub>in</sub>⟩ = 2",
  final_z: "final z",
  n_final: "final N (bubbles)",
  final_mean_R_over_R_in: "final ⟨R⟩/⟨R<sub>in</sub>⟩",
  t_star_end: "final t*",
  wall_s: "wall time (s)",
  // swept scene fields
  n: "n (bubbles at the start)",
  seed: "seed",
  "physics.epsilon": "ε (coarsening rate)",
  "physics.r_min": "r<sub>min</sub> (⟨R<sub>in</sub>⟩)",
  "radius.cv": "radius cv",
  "radius.mean": "⟨R<sub>in</sub>⟩ (box units)",
  "integrator.tol": "tol (⟨R<sub>in</sub>⟩)",
  "integrator.dt": "dt (μ<sub>0</sub>/σ<sub>0</sub>)",
};
/** An axis title for a column or a swept field (its path where no label is known). */
export const axisLabel = (key) => COLUMN_LABELS[key] || key;

/** A colour of the Viridis scale for u in [0, 1]. */
function viridis(u) {
  const stops = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const x = Math.min(1, Math.max(0, Number.isFinite(u) ? u : 0)) * (stops.length - 1);
  const i = Math.min(stops.length - 2, Math.floor(x));
  const f = x - i;
  const c = stops[i].map((a, k) => Math.round(a + f * (stops[i + 1][k] - a)));
  return `rgb(${c.join(",")})`;
}

export class Sweeps {
  constructor({ getScene, onOpen, onSubmitted, onSceneErrors, onReload, onDeleted }) {
    this.getScene = getScene;
    this.onReload = onReload || (() => {});
    this.onDeleted = onDeleted || (() => {}); // a point's job is about to be deleted
    this.onOpen = onOpen;
    this.onSubmitted = onSubmitted || (() => {});
    this.onSceneErrors = onSceneErrors || (() => {});
    this.panel = $("panel-sweeps");
    this.sweep = null;
    this.series = new Map(); // job id -> series columns (finished points only)
    this.table = null;
    this.es = null;
    this.timer = null;
    this.pending = Promise.resolve(); // the last reload
    this.deleting = null; // the sweep being deleted: no more requests for it
    this.analysing = Promise.resolve(); // the analysis request the last reload started
    this.axes = [{ field: "phi", values: "0.86, 0.9" }, { field: "seed", values: "1, 2" }];
    this.renderAxes();
    $("sw-add").addEventListener("click", () => { this.axes.push({ field: "", values: "" }); this.renderAxes(true); });
    $("sw-form").addEventListener("submit", (e) => { e.preventDefault(); this.submit(); });
    $("sw-grid").addEventListener("input", () => this.countFromJson());
    $("sw-pick").addEventListener("change", () => { const id = $("sw-pick").value; if (id) this.open(id); else this.close(); });
    $("sw-refresh").addEventListener("click", () => this.refreshList());
    $("sw-cancel").addEventListener("click", () => this.cancel());
    $("sw-delete").addEventListener("click", () => this.remove());
    for (const id of ["sw-obs", "sw-colour"]) $(id).addEventListener("change", () => this.drawOverlay());
    for (const id of ["sw-qty", "sw-x"]) $(id).addEventListener("change", () => this.drawSummary());
  }

  // ---- the grid editor ---------------------------------------------------------------------
  renderAxes(focusLast) {
    const body = $("sw-axes").querySelector("tbody");
    body.replaceChildren();
    this.axes.forEach((ax, i) => {
      const tr = document.createElement("tr");
      const f = document.createElement("input");
      f.value = ax.field; f.placeholder = "physics.epsilon"; f.className = "mono sw-field";
      f.setAttribute("aria-label", `field of axis ${i + 1}`);
      const v = document.createElement("input");
      v.value = ax.values; v.placeholder = "0.01, 0.05"; v.className = "mono sw-values";
      v.setAttribute("aria-label", `values of axis ${i + 1}`);
      f.addEventListener("input", () => { ax.field = f.value.trim(); this.writeGrid(); });
      v.addEventListener("input", () => { ax.values = v.value; this.writeGrid(); });
      const del = document.createElement("button");
      del.type = "button"; del.className = "small"; del.textContent = "×";
      del.setAttribute("aria-label", `remove axis ${i + 1}`);
      del.addEventListener("click", () => { this.axes.splice(i, 1); this.renderAxes(); });
      for (const c of [f, v, del]) { const td = document.createElement("td"); td.append(c); tr.append(td); }
      body.append(tr);
      if (focusLast && i === this.axes.length - 1) f.focus();
    });
    this.writeGrid();
  }

  gridFromRows() {
    const grid = {};
    for (const ax of this.axes) if (ax.field) grid[ax.field] = parseValues(ax.values);
    return grid;
  }

  writeGrid() {
    $("sw-grid").value = JSON.stringify(this.gridFromRows());
    this.countFromJson();
  }

  countFromJson() {
    let n = null;
    try {
      const g = JSON.parse($("sw-grid").value);
      n = 1;
      for (const [k, v] of Object.entries(g)) {
        if (k === "zip") for (const grp of Array.isArray(v) ? v : [v]) n *= Object.values(grp)[0]?.length || 0;
        else n *= Array.isArray(v) ? v.length : 0;
      }
    } catch { n = null; }
    $("sw-count").textContent = n === null ? "grid JSON does not parse" : `${n} point${n === 1 ? "" : "s"}`;
  }

  showErrors(errs) {
    const box = $("sw-errors");
    box.replaceChildren();
    if (!errs || !errs.length) { box.hidden = true; return; }
    const ul = document.createElement("ul");
    for (const e of errs) {
      const li = document.createElement("li");
      const code = document.createElement("code");
      code.textContent = e.field;
      li.append(code, `: ${e.msg}`);
      ul.append(li);
    }
    box.append(ul);
    box.hidden = false;
  }

  async submit() {
    const base = this.getScene();
    let grid;
    try { grid = JSON.parse($("sw-grid").value); } catch (e) {
      this.showErrors([{ field: "grid", msg: `not valid JSON (${e.message})` }]);
      return;
    }
    if (!base) { this.showErrors([{ field: "base", msg: "the builder has no scene yet" }]); return; }
    $("sw-run").disabled = true;
    $("sw-note").textContent = "submitting…";
    try {
      const sw = await call("POST", "/api/sweeps", { base, grid });
      this.showErrors([]);
      $("sw-note").textContent = `queued ${sw.points} points`;
      this.onSubmitted(sw);
      await this.refreshList();
      this.open(sw.id);
    } catch (err) {
      $("sw-note").textContent = "";
      const errs = err instanceof ApiError ? err.fieldErrors() : [{ field: "(lab)", msg: err.message }];
      this.showErrors(errs);
      const sceneErrs = errs.filter((e) => e.field.startsWith("base."))
        .map((e) => ({ field: e.field.slice(5), msg: e.msg }));
      if (sceneErrs.length) this.onSceneErrors(sceneErrs);
    } finally {
      $("sw-run").disabled = false;
    }
  }

  // ---- the list and one sweep ------------------------------------------------------------------
  async refreshList() {
    let d;
    try { d = await call("GET", "/api/sweeps?limit=200"); } catch { return; }
    const pick = $("sw-pick");
    const cur = this.sweep ? this.sweep.id : pick.value;
    pick.replaceChildren(new Option("(no sweep)", ""));
    for (const s of d.sweeps) {
      const o = new Option(`${s.name} · ${s.points} points · ${s.status}`, s.id);
      pick.append(o);
    }
    pick.value = d.sweeps.some((s) => s.id === cur) ? cur : "";
  }

  close() {
    if (this.es) { this.es.close(); this.es = null; }
    if (this.timer) { clearTimeout(this.timer); this.timer = null; }
    this.sweep = null;
    this.series.clear();
    this.table = null;
    Object.assign(this.panel.dataset, { sweepId: "", status: "", points: "0", done: "0" });
    $("sw-table").querySelector("thead").replaceChildren();
    $("sw-table").querySelector("tbody").replaceChildren();
    $("sw-status").textContent = "";
    $("sw-cancel").disabled = $("sw-delete").disabled = true;
    $("sw-downloads").replaceChildren();
    if (window.Plotly) { window.Plotly.purge($("plot-sw-overlay")); window.Plotly.purge($("plot-sw-summary")); }
    this.onReload(null);
  }

  async open(id) {
    this.close();
    $("sw-pick").value = id;
    try {
      localStorage.setItem("foamlab.sweep", id);
    } catch { /* private mode */ }
    await this.track(this.reload(id));
    if (!this.sweep) return;
    const dl = $("sw-downloads");
    for (const [fmt, text] of [["csv", "sweep.csv"], ["json", "sweep.json"]]) {
      const a = document.createElement("a");
      a.href = `/api/sweeps/${id}/table?format=${fmt}`; a.textContent = text;
      a.download = text;
      dl.append(a, " ");
    }
    if (!TERMINAL.has(this.sweep.status)) this.follow(id);
  }

  follow(id) {
    this.es = new EventSource(`/api/sweeps/${id}/events`);
    const soon = () => { if (!this.timer) this.timer = setTimeout(() => { this.timer = null; this.track(this.reload(id)); }, 400); };
    for (const kind of ["point_status", "point_progress", "point_done"]) this.es.addEventListener(kind, soon);
    this.es.addEventListener("done", () => { if (this.es) this.es.close(); this.es = null; this.track(this.reload(id)); });
  }

  track(p) { this.pending = p.catch(() => {}); return p; }

  async reload(id) {
    if (this.deleting === id) return;
    let sw;
    try { sw = await call("GET", `/api/sweeps/${id}`); } catch (err) {
      if (err instanceof ApiError && err.status === 404) { this.close(); this.refreshList(); }
      return;
    }
    if ($("sw-pick").value !== id) return; // another sweep was opened meanwhile
    this.sweep = sw;
    const done = sw.jobs.filter((j) => TERMINAL.has(j.status)).length;
    Object.assign(this.panel.dataset, { sweepId: sw.id, status: sw.status, points: String(sw.points), done: String(done) });
    $("sw-status").textContent = sw.status;
    $("sw-status").className = `badge ${sw.status}`;
    $("sw-progress").value = sw.progress;
    $("sw-progress-text").textContent = `${done}/${sw.points} ended, ${(100 * sw.progress).toFixed(0)}%`;
    $("sw-cancel").disabled = TERMINAL.has(sw.status);
    $("sw-delete").disabled = !TERMINAL.has(sw.status);
    this.fillSelects(sw.fields);
    this.renderTable(sw);
    const fresh = sw.jobs.filter((j) => j.status === "completed" && !this.series.has(j.job_id));
    await Promise.all(fresh.map(async (j) => {
      try { this.series.set(j.job_id, (await call("GET", `/api/jobs/${j.job_id}/series`)).series); } catch { /* later */ }
    }));
    if (fresh.length || !this.table || TERMINAL.has(sw.status)) {
      try { this.table = await call("GET", `/api/sweeps/${id}/table`); } catch { /* keep the last */ }
    }
    this.drawOverlay();
    this.drawSummary();
    this.analysing = Promise.resolve(this.onReload(sw)).catch(() => {});
    if (TERMINAL.has(sw.status)) this.refreshList();
  }

  fillSelects(fields) {
    for (const sel of [$("sw-colour"), $("sw-x")]) {
      const cur = sel.value;
      if ([...sel.options].map((o) => o.value).join() === fields.join()) continue;
      sel.replaceChildren(...fields.map((f) => new Option(f, f)));
      if (fields.includes(cur)) sel.value = cur;
    }
  }

  renderTable(sw) {
    const head = $("sw-table").querySelector("thead");
    const cols = ["#", ...sw.fields, "Status", "Progress", "N final", "t* end", ""];
    const tr = document.createElement("tr");
    for (const c of cols) { const th = document.createElement("th"); th.scope = "col"; th.textContent = c; tr.append(th); }
    head.replaceChildren(tr);
    const body = $("sw-table").querySelector("tbody");
    body.replaceChildren();
    for (const j of sw.jobs) {
      const row = document.createElement("tr");
      row.dataset.jobId = j.job_id;
      row.dataset.status = j.status;
      const cells = [String(j.index), ...sw.fields.map((f) => JSON.stringify(j.values[f]))];
      for (const c of cells) { const td = document.createElement("td"); td.className = "mono"; td.textContent = c; row.append(td); }
      const st = document.createElement("td");
      const badge = document.createElement("span");
      badge.className = `badge ${j.status}`; badge.textContent = j.status;
      st.append(badge);
      if (j.error) st.title = j.error;
      const pr = document.createElement("td");
      const bar = document.createElement("progress");
      bar.max = 1; bar.value = TERMINAL.has(j.status) && j.status === "completed" ? 1 : j.progress;
      bar.setAttribute("aria-label", `progress of point ${j.index}`);
      pr.append(bar);
      const nf = document.createElement("td"); nf.className = "mono";
      nf.textContent = j.summary && j.summary.n_final != null ? String(j.summary.n_final) : "–";
      const te = document.createElement("td"); te.className = "mono";
      te.textContent = j.summary && j.summary.t_star_end != null ? j.summary.t_star_end.toPrecision(4) : "–";
      const act = document.createElement("td");
      const open = document.createElement("button");
      open.type = "button"; open.className = "small sw-open"; open.textContent = "Open";
      open.title = "follow this point in the live view";
      open.addEventListener("click", () => this.onOpen(j.job_id));
      act.append(open);
      row.append(st, pr, nf, te, act);
      body.append(row);
    }
  }

  // ---- plots -------------------------------------------------------------------------------
  colourRange(field) {
    const vals = this.sweep.jobs.map((j) => j.values[field]).filter((v) => typeof v === "number");
    return vals.length ? [Math.min(...vals), Math.max(...vals)] : null;
  }

  drawOverlay() {
    if (!window.Plotly || !this.sweep) return;
    const obs = $("sw-obs").value;
    const field = $("sw-colour").value;
    const range = this.colourRange(field);
    const cats = [...new Set(this.sweep.jobs.map((j) => JSON.stringify(j.values[field])))];
    const traces = [];
    for (const j of this.sweep.jobs) {
      const s = this.series.get(j.job_id);
      if (!s) continue;
      const v = j.values[field];
      const u = range && typeof v === "number"
        ? (range[1] > range[0] ? (v - range[0]) / (range[1] - range[0]) : 0.5)
        : cats.indexOf(JSON.stringify(v)) / Math.max(1, cats.length - 1);
      const x = [], y = [];
      s.t_star.forEach((t, i) => { if (t > 0 && s[obs][i] != null) { x.push(t); y.push(s[obs][i]); } });
      traces.push({ x, y, mode: "lines", name: `#${j.index} ${j.label}`,
                    line: { color: viridis(u), width: 1.5 } });
    }
    if (range && traces.length) { // a colour bar for the swept value
      traces.push({ x: [null], y: [null], mode: "markers", showlegend: false, hoverinfo: "skip",
                    marker: { color: [range[0]], cmin: range[0], cmax: range[1], colorscale: "Viridis",
                              showscale: true, colorbar: { title: { text: axisLabel(field) }, thickness: 12 } } });
    }
    $("sw-overlay-cap").textContent = `${$("sw-obs").selectedOptions[0].textContent} of ${this.series.size} finished points, coloured by ${field}`;
    $("plot-sw-overlay").dataset.traces = String(this.series.size);
    window.Plotly.react($("plot-sw-overlay"), traces, {
      margin: { l: 55, r: 10, t: 10, b: 40 }, xaxis: { type: "log", title: { text: axisLabel("t_star") } },
      yaxis: { title: { text: axisLabel(obs) }, automargin: true }, showlegend: traces.length <= 12,
      annotations: this.series.size ? [] : emptyNote("no finished point yet"),
      legend: { font: { size: 10 }, orientation: "h", y: -0.18 },
    }, { displaylogo: false, responsive: true });
  }

  drawSummary() {
    if (!window.Plotly || !this.sweep || !this.table) return;
    const qty = $("sw-qty").value;
    const xf = $("sw-x").value;
    const field = $("sw-colour").value;
    const others = this.sweep.fields.filter((f) => f !== xf);
    // one line per combination of the other swept fields
    const groups = new Map();
    for (const r of this.table.points) {
      if (r.status !== "completed") continue;
      const key = others.map((f) => `${f}=${JSON.stringify(r[f])}`).join(", ") || qty;
      if (!groups.has(key)) groups.set(key, []);
      groups.get(key).push(r);
    }
    const traces = [...groups.entries()].map(([key, rows]) => {
      rows.sort((a, b) => (a[xf] > b[xf] ? 1 : -1));
      return { x: rows.map((r) => r[xf]), y: rows.map((r) => r[qty]), mode: "lines+markers", name: key };
    });
    const missing = this.table.points.filter((r) => r.status === "completed" && r[qty] == null).length;
    $("sw-plot-note").textContent = missing
      ? `${missing} finished point(s) have no ${$("sw-qty").selectedOptions[0].textContent} (not reached in the run)` : "";
    $("sw-summary-cap").textContent = `${$("sw-qty").selectedOptions[0].textContent} against ${xf}` + (field ? "" : "");
    $("plot-sw-summary").dataset.traces = String(traces.length);
    window.Plotly.react($("plot-sw-summary"), traces, {
      margin: { l: 55, r: 10, t: 10, b: 40 }, xaxis: { title: { text: axisLabel(xf) }, automargin: true },
      yaxis: { title: { text: axisLabel(qty) }, automargin: true }, legend: { font: { size: 10 } },
      annotations: traces.some((t) => t.x.length) ? [] : emptyNote("no finished point yet"),
    }, { displaylogo: false, responsive: true });
  }

  // ---- actions -----------------------------------------------------------------------------
  async cancel() {
    if (!this.sweep) return;
    $("sw-cancel").disabled = true;
    try { await call("POST", `/api/sweeps/${this.sweep.id}/cancel`); } catch (err) {
      $("sw-note").textContent = `cancel: ${err.message}`;
    }
    this.track(this.reload(this.sweep.id));
  }

  async remove() {
    if (!this.sweep) return;
    const id = this.sweep.id;
    // no request for this sweep after it is gone: stop following it, wait for the last one
    this.deleting = id;
    if (this.timer) { clearTimeout(this.timer); this.timer = null; }
    if (this.es) { this.es.close(); this.es = null; }
    await this.pending;
    await this.analysing;
    // the other views (live, accuracy, analysis) let go of the points' jobs first, so that
    // none of them asks for a job after it is gone
    for (const j of this.sweep.jobs || []) this.onDeleted(j.job_id);
    try { await call("DELETE", `/api/sweeps/${id}`); } catch (err) {
      this.deleting = null;
      $("sw-note").textContent = `delete: ${err.message}`;
      return;
    }
    $("sw-note").textContent = "sweep deleted";
    this.close();
    await this.refreshList();
  }

  redraw() {
    if (window.Plotly) for (const d of this.panel.querySelectorAll(".js-plotly-plot")) window.Plotly.Plots.resize(d);
  }

  async restore() {
    await this.refreshList();
    let id = null;
    try { id = localStorage.getItem("foamlab.sweep"); } catch { /* private mode */ }
    if (id && [...$("sw-pick").options].some((o) => o.value === id)) this.open(id);
  }
}
