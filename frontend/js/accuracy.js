// Accuracy panel: work–precision studies, error versus wall time (log–log).
//
// Two sources of rows: a study the lab runs (POST /api/accuracy for the builder's scene,
// followed live over /api/jobs/{id}/events: one `accuracy` event per finished run; finished
// studies are reopened from /api/jobs/{id}/accuracy), or accuracy.csv from `foamlab accuracy`
// opened in the browser (File API; nothing is uploaded).

import { api, ApiError, el, followJob, fmtDuration, TERMINAL } from "./api.js";

const FP = () => window.FoamPlots;
const NUMERIC = new Set(["tol", "dt", "epsilon", "wall_s", "steps", "rejected", "evaluations",
                         "n_final", "t_star_end", "grid_points", "err_mean_R", "err_N", "err_z",
                         "err_mean_R_same_N", "dt_star_removal"]);
const TABLE_COLUMNS = ["method", "tol", "dt", "epsilon", "role", "wall_s", "steps", "rejected",
                       "n_final", "ok", "err_mean_R", "err_N", "err_z", "err_mean_R_same_N",
                       "dt_star_removal", "note"];
const STORE_KEY = "foamlab.accuracy";
/** The error measures, in the order offered; the first present is the default. The
 * convergent ones come first: the others are quantised by removals (1/N) and contacts. */
export const MEASURES = [
  { col: "err_mean_R_same_N", label: "⟨R⟩ at equal N",
    help: "Largest relative error of ⟨R⟩ over the rows where the run and the reference have the same N: the smooth part of the error. It falls with the tolerance (about tol^(2/3) for pc2) and in proportion to dt for euler." },
  { col: "dt_star_removal", label: "removal times (Δt*)",
    help: "Largest shift in t* of the times at which N first fell below each level both runs reached. Steps land on the crossing of r_min, so removal times converge at the integrator's order (second for pc2, first for euler)." },
  { col: "err_mean_R", label: "⟨R⟩ over all rows",
    help: "Largest relative error of ⟨R⟩ over every row. A removal on the other side of a row time in one run changes ⟨R⟩ by about 1/N, so this is either small or about 1/N, whatever the tolerance: it does not fall steadily (quantised)." },
  { col: "err_N", label: "N(t*)",
    help: "Largest relative error of the bubble count: 0, or at least 1/N when a removal falls on the other side of a row time (quantised)." },
  { col: "err_z", label: "z(t*)",
    help: "Largest relative error of the mean contact number: one contact that opens or closes costs 2/(N z), and marginal contacts flip with any perturbation, so it has a floor (quantised)." },
];
const MEASURE = Object.fromEntries(MEASURES.map((m) => [m.col, m]));
const INPUTS = { tols: "acc-tols", dts: "acc-dts", ref_tol: "acc-ref", epsilons: "acc-eps" };

/** Parse a simple CSV (header row; quoted fields without embedded newlines). */
export function parseCsv(text) {
  const lines = text.replace(/\r/g, "").split("\n").filter((l) => l.trim() && !l.startsWith("#"));
  const split = (l) => {
    const out = [];
    let cur = "", q = false;
    for (const ch of l) {
      if (ch === '"') q = !q;
      else if (ch === "," && !q) { out.push(cur); cur = ""; }
      else cur += ch;
    }
    out.push(cur);
    return out.map((s) => s.trim());
  };
  if (!lines.length) return { columns: [], rows: [] };
  const columns = split(lines[0]);
  const rows = lines.slice(1).map((l) => {
    const v = split(l);
    const r = {};
    columns.forEach((c, i) => {
      const s = v[i] ?? "";
      r[c] = NUMERIC.has(c) || (c.startsWith("err") && s !== "") ? (s === "" ? NaN : Number(s)) : s;
    });
    return r;
  });
  return { columns, rows };
}

/** "1e-3, 1e-4" -> [0.001, 0.0001]; null where a value is not a number. */
function numberList(text) {
  const parts = text.split(/[,;\s]+/).filter((s) => s.trim() !== "");
  const vals = parts.map(Number);
  return vals.some((v) => !Number.isFinite(v)) ? null : vals;
}

/** JSON rows of the lab (NaN as null) in the form the plot and table use. */
function fromLab(row) {
  const r = {};
  for (const [k, v] of Object.entries(row)) r[k] = v === null && NUMERIC.has(k) ? NaN : v;
  return r;
}

export class Accuracy {
  constructor({ getScene, onSubmitted, onSceneErrors } = {}) {
    this.$ = (id) => document.getElementById(id);
    this.getScene = getScene || (() => null);
    this.onSubmitted = onSubmitted || (() => {});
    this.onSceneErrors = onSceneErrors || (() => {});
    this.data = null;      // {columns, rows, source}
    this.study = null;     // the lab's study shown: {id, status, lastId, rows: Map index -> row, ...}
    this.es = null;
    this.timer = null;
    this.panel = this.$("panel-accuracy");
    this.$("acc-file").addEventListener("change", (e) => this.load(e.target.files[0]));
    this.$("acc-err").addEventListener("change", () => {
      this.$("acc-err").dataset.chosen = this.$("acc-err").value;
      this.explain();
      this.draw();
    });
    this.$("acc-form").addEventListener("submit", (e) => { e.preventDefault(); this.submit(); });
    this.$("acc-cancel").addEventListener("click", () => this.cancel());
    for (const id of Object.values(INPUTS)) {
      this.$(id).addEventListener("input", () => this.$(id).removeAttribute("aria-invalid"));
    }
    this.explain();
    const drop = this.$("acc-drop");
    drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("drag"); });
    drop.addEventListener("dragleave", () => drop.classList.remove("drag"));
    drop.addEventListener("drop", (e) => {
      e.preventDefault();
      drop.classList.remove("drag");
      if (e.dataTransfer.files[0]) this.load(e.dataTransfer.files[0]);
    });
  }

  // ---- a study of the lab --------------------------------------------------------------
  /** The request body from the inputs, or field errors. */
  body() {
    const errs = [];
    const list = (key, { required } = {}) => {
      const text = this.$(INPUTS[key]).value.trim();
      if (!text) {
        if (required) errs.push({ field: key, msg: "give at least one value" });
        return [];
      }
      const v = numberList(text);
      if (!v) errs.push({ field: key, msg: "comma-separated numbers, e.g. 1e-3, 1e-4" });
      return v || [];
    };
    const tols = list("tols", { required: true });
    const dts = list("dts");
    const ref = numberList(this.$("acc-ref").value.trim() || "x");
    if (!ref || ref.length !== 1) errs.push({ field: "ref_tol", msg: "one number, e.g. 1e-8" });
    const eps = list("epsilons");
    const scene = this.getScene();
    if (!scene) errs.push({ field: "scene", msg: "the scene builder has no scene yet" });
    const body = { scene, tols, dts, ref_tol: ref ? ref[0] : null };
    if (eps.length) body.epsilons = eps;
    return { body, errs };
  }

  showErrors(errs) {
    const box = this.$("acc-errors");
    for (const id of Object.values(INPUTS)) this.$(id).removeAttribute("aria-invalid");
    if (!errs.length) { box.hidden = true; box.replaceChildren(); return; }
    for (const e of errs) {
      const key = Object.keys(INPUTS).find((k) => e.field === k || e.field.startsWith(`${k}[`));
      if (key) this.$(INPUTS[key]).setAttribute("aria-invalid", "true");
    }
    box.replaceChildren(
      el("strong", { text: errs.length === 1 ? "The study has a problem:" : `The study has ${errs.length} problems:` }),
      el("ul", {}, ...errs.map((e) => el("li", {}, el("code", { text: e.field }), ` ${e.msg}`))));
    box.hidden = false;
    // scene fields are also marked in the builder, next to the field they name
    const sceneErrs = errs.filter((e) => e.field === "scene" || e.field.startsWith("scene."))
      .map((e) => ({ field: e.field === "scene" ? "(scene)" : e.field.slice(6), msg: e.msg }));
    if (sceneErrs.length) this.onSceneErrors(sceneErrs);
  }

  async submit() {
    const { body, errs } = this.body();
    if (errs.length) { this.showErrors(errs); return; }
    this.showErrors([]);
    const btn = this.$("acc-run");
    btn.disabled = true;
    try {
      const job = await api.submitAccuracy(body);
      this.onSubmitted(job);
      this.open(job.id);
    } catch (err) {
      this.showErrors(err instanceof ApiError ? err.fieldErrors().map((e) =>
        ({ field: e.field === "(scene)" && err.status !== 422 ? "(request)" : e.field, msg: e.msg }))
        : [{ field: "(request)", msg: err.message || String(err) }]);
    } finally {
      btn.disabled = false;
    }
  }

  async cancel() {
    const s = this.study;
    if (!s) return;
    this.$("acc-cancel").disabled = true;
    try {
      await api.cancel(s.id);
      this.$("acc-progress-text").textContent = "Cancel requested…";
    } catch (err) {
      this.$("acc-progress-text").textContent = `Cancel failed: ${err.message}`;
    }
  }

  close() {
    if (this.es) this.es.close();
    this.es = null;
  }

  /** Show a study of the lab: a finished one from storage, a live one from its stream. */
  async open(id) {
    this.close();
    const s = { id, status: "", lastId: 0, rows: new Map(), progress: null, name: "", done: false,
                error: null, message: null };
    this.study = s;
    this.data = { columns: TABLE_COLUMNS, rows: [], source: "lab" };
    try { sessionStorage.setItem(STORE_KEY, id); } catch { /* storage unavailable */ }
    this.setErrOptions(TABLE_COLUMNS);
    this.render();
    let job;
    try {
      job = await api.job(id);
    } catch (err) {
      this.$("acc-note").textContent = `Could not open study ${id.slice(0, 8)}: ${err.message}`;
      if (err.status === 404) this.forget(id);
      return;
    }
    if (this.study !== s) return;
    s.name = job.name;
    s.status = job.status;
    s.error = job.error;
    s.message = job.message;
    if (job.params) this.fillInputs(job.params);
    if (TERMINAL.has(job.status)) {
      const res = await api.accuracy(id);
      if (this.study !== s) return;
      res.rows.forEach((r, i) => s.rows.set(i, fromLab(r)));
      s.done = true;
      s.progress = { progress: job.status === "completed" ? 1 : job.progress, label: "" };
      this.render();
      return;
    }
    this.connect();
  }

  forget(id) {
    try {
      if (sessionStorage.getItem(STORE_KEY) === id) sessionStorage.removeItem(STORE_KEY);
    } catch { /* storage unavailable */ }
  }

  /** Reopen the study kept in sessionStorage (after a reload). */
  restore() {
    let id = null;
    try { id = sessionStorage.getItem(STORE_KEY); } catch { id = null; }
    if (id) this.open(id);
  }

  /** A job was deleted from the lab: drop it here if it is shown. */
  deleted(id) {
    this.forget(id);
    if (this.study && this.study.id === id) {
      this.close();
      this.study = null;
      this.data = null;
      this.render();
    }
  }

  fillInputs(p) {
    // 1e-3 rather than 0.001 for small values; exact (no rounding), so a rerun is the same
    const num = (x) => (Math.abs(x) < 0.01 && x !== 0 ? x.toExponential().replace(/e([+-])/, (m, sg) => (sg === "-" ? "e-" : "e")) : String(x));
    const join = (v) => (v || []).map(num).join(", ");
    this.$("acc-tols").value = join(p.tols);
    this.$("acc-dts").value = join(p.dts);
    if (p.ref_tol !== undefined) this.$("acc-ref").value = num(p.ref_tol);
    this.$("acc-eps").value = join(p.epsilons);
  }

  connect() {
    const s = this.study;
    // events are replayed from the start (a study has few); rows are keyed by their index
    this.es = followJob(s.id, {
      after: s.lastId,
      onEvent: (lastId) => { s.lastId = lastId; this.scheduleRender(); },
      onEnded: () => this.open(s.id), // ended while we were away: read the stored rows
      handlers: {
        status: (d) => { if (d.status) s.status = d.status; },
        progress: (d) => { s.progress = d; if (!TERMINAL.has(s.status)) s.status = "running"; },
        accuracy: (d) => { s.rows.set(d.index, fromLab(d.row)); },
        done: (d) => {
          s.done = true;
          s.status = d.status || s.status;
          s.summary = d;
          if (s.status === "completed") s.progress = { ...(s.progress || {}), progress: 1 };
          api.job(s.id).then((job) => {
            if (this.study !== s) return;
            s.status = job.status;
            s.error = job.error;
            s.message = job.message;
            this.render();
          }).catch(() => {});
          this.onSubmitted(null);
        },
      },
    });
  }

  scheduleRender() {
    if (this.timer) return;
    this.timer = setTimeout(() => { this.timer = null; this.render(); }, 200);
  }

  render() {
    const s = this.study;
    if (s) {
      const rows = [...s.rows.entries()].sort((a, b) => a[0] - b[0]).map((e) => e[1]);
      this.data = { columns: TABLE_COLUMNS, rows, source: "lab" };
    }
    this.panel.dataset.jobId = s ? s.id : "";
    this.panel.dataset.status = s ? s.status : "";
    this.panel.dataset.rows = String(s ? s.rows.size : (this.data ? this.data.rows.length : 0));
    this.$("acc-title").textContent = s ? `${s.name || "study"} · ${s.id.slice(0, 8)}` : "";
    const badge = this.$("acc-badge");
    badge.textContent = s ? s.status : "";
    badge.className = `badge ${s ? s.status : ""}`;
    this.$("acc-cancel").disabled = !s || TERMINAL.has(s.status) || !s.status;
    const bar = this.$("acc-progress"), text = this.$("acc-progress-text");
    const p = s && s.progress ? s.progress : null;
    bar.value = p ? Math.max(0, Math.min(1, p.progress || 0)) : 0;
    if (!s) text.textContent = "";
    else if (s.status === "failed") text.textContent = `Failed: ${s.error || "see the lab log"}`;
    else if (s.status === "cancelled") text.textContent = `Cancelled${s.message ? ` (${s.message})` : ""}; ${s.rows.size} runs kept.`;
    else if (s.status === "completed") {
      text.textContent = `Done: ${s.rows.size} runs${s.message ? ` — ${s.message}` : ""}` +
        (p && p.wall_s ? `, ${fmtDuration(p.wall_s)}` : "");
    } else if (s.status === "queued") text.textContent = "Waiting for a free worker…";
    else if (p) {
      const run = p.total ? `run ${Math.min(p.done + 1, p.total)}/${p.total}: ` : "";
      const inRun = p.run_progress > 0 ? ` (${(100 * p.run_progress).toFixed(0)} %)` : "";
      text.textContent = `${(100 * bar.value).toFixed(0)} % · ${run}${p.label || ""}${inRun}` +
        (p.wall_s !== undefined ? ` · ${fmtDuration(p.wall_s)}` : "");
    }
    const dl = this.$("acc-downloads");
    if (s) {
      const base = `/api/jobs/${s.id}/accuracy`, name = `foamlab-${s.id.slice(0, 8)}-accuracy`;
      if (dl.dataset.key !== s.id) {
        dl.dataset.key = s.id;
        dl.replaceChildren(el("a", { href: `${base}?format=csv`, download: `${name}.csv` }, "accuracy.csv"),
                           el("a", { href: base, download: `${name}.json` }, "accuracy.json"));
      }
    } else if (dl.dataset.key) {
      dl.dataset.key = "";
      dl.replaceChildren();
    }
    this.draw();
    this.table();
  }

  // ---- a CSV file ------------------------------------------------------------------------
  /** The measures a table offers (known ones in the order of MEASURES, then any other error
   * column); keeps the measure chosen if offered, else the first: a convergent one. */
  setErrOptions(columns) {
    const known = MEASURES.map((m) => m.col).filter((c) => columns.includes(c));
    const other = columns.filter((c) => c.startsWith("err") && !MEASURE[c]);
    const errs = [...known, ...other];
    const sel = this.$("acc-err");
    const prev = sel.dataset.chosen || "";
    sel.replaceChildren(...errs.map((c) => el("option", { value: c,
      text: MEASURE[c] ? `${MEASURE[c].label} (${c})` : c })));
    sel.value = errs.includes(prev) ? prev : (errs[0] || "");
    this.explain();
    return errs;
  }

  /** The chosen measure's meaning, beside the selector; the list under the plot marks it. */
  explain() {
    const sel = this.$("acc-err");
    const m = MEASURE[sel.value];
    this.$("acc-err-help").textContent = m ? m.help : "";
    for (const dt of this.panel.querySelectorAll("#acc-measures [data-measure]")) {
      dt.toggleAttribute("data-selected", dt.dataset.measure === sel.value);
    }
  }

  async load(file) {
    if (!file) return;
    const note = this.$("acc-note");
    try {
      const parsed = parseCsv(await file.text());
      const need = ["method", "wall_s"];
      const missing = need.filter((c) => !parsed.columns.includes(c));
      if (missing.length) throw new Error(`missing column(s) ${missing.join(", ")}`);
      if (!parsed.columns.some((c) => c.startsWith("err"))) {
        throw new Error("no error columns (err_mean_R, err_N, err_z)");
      }
      this.close();
      this.study = null;
      try { sessionStorage.removeItem(STORE_KEY); } catch { /* storage unavailable */ }
      this.setErrOptions(parsed.columns);
      this.data = { ...parsed, source: file.name };
      note.textContent = `${file.name}: ${parsed.rows.length} runs, methods ${[...new Set(parsed.rows.map((r) => r.method))].join(", ")}`;
      this.render();
    } catch (err) {
      note.textContent = `Could not read ${file.name}: ${err.message}`;
    }
    this.$("acc-file").value = "";
  }

  draw() {
    if (!window.Plotly || !window.FoamPlots) return;
    const div = this.$("plot-accuracy");
    FP().accuracy("plot-accuracy", this.data ? this.data.rows : [], this.$("acc-err").value);
    div.dataset.points = String((div.data || []).reduce((a, t) => a + (t.x ? t.x.length : 0), 0));
  }

  table() {
    const t = this.$("acc-table");
    if (!this.data) {
      t.querySelector("thead").replaceChildren();
      t.querySelector("tbody").replaceChildren();
      return;
    }
    const cols = this.data.columns;
    t.querySelector("thead").replaceChildren(el("tr", {}, ...cols.map((c) => el("th", { scope: "col", text: c }))));
    t.querySelector("tbody").replaceChildren(...this.data.rows.map((r) =>
      el("tr", {}, ...cols.map((c) => el("td", { class: typeof r[c] === "number" ? "mono" : "",
        text: typeof r[c] === "number" ? FP().fmt(r[c], 4) : String(r[c] ?? "") })))));
  }

  redraw() { this.draw(); }
}
