// Accuracy panel: error versus wall time (log–log) of `foamlab accuracy`'s accuracy.csv.
// The lab has no accuracy job kind: the file is opened in the browser (File API).

import { el } from "./api.js";

const FP = () => window.FoamPlots;
const NUMERIC = new Set(["tol", "dt", "epsilon", "wall_s", "steps", "rejected", "err_mean_R", "err_N", "err_z"]);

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

export class Accuracy {
  constructor() {
    this.$ = (id) => document.getElementById(id);
    this.data = null;
    this.$("acc-file").addEventListener("change", (e) => this.load(e.target.files[0]));
    this.$("acc-err").addEventListener("change", () => this.draw());
    const drop = this.$("acc-drop");
    drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("drag"); });
    drop.addEventListener("dragleave", () => drop.classList.remove("drag"));
    drop.addEventListener("drop", (e) => {
      e.preventDefault();
      drop.classList.remove("drag");
      if (e.dataTransfer.files[0]) this.load(e.dataTransfer.files[0]);
    });
  }

  async load(file) {
    if (!file) return;
    const note = this.$("acc-note");
    try {
      const parsed = parseCsv(await file.text());
      const need = ["method", "wall_s"];
      const missing = need.filter((c) => !parsed.columns.includes(c));
      if (missing.length) throw new Error(`missing column(s) ${missing.join(", ")}`);
      const errs = parsed.columns.filter((c) => c.startsWith("err"));
      if (!errs.length) throw new Error("no error columns (err_mean_R, err_N, err_z)");
      const sel = this.$("acc-err");
      const prev = sel.value;
      sel.replaceChildren(...errs.map((c) => el("option", { value: c, text: c })));
      if (errs.includes(prev)) sel.value = prev;
      this.data = parsed;
      note.textContent = `${file.name}: ${parsed.rows.length} runs, methods ${[...new Set(parsed.rows.map((r) => r.method))].join(", ")}`;
      this.draw();
      this.table();
    } catch (err) {
      note.textContent = `Could not read ${file.name}: ${err.message}`;
    }
  }

  draw() {
    if (!this.data || !window.Plotly) return;
    FP().accuracy("plot-accuracy", this.data.rows, this.$("acc-err").value);
  }

  table() {
    const t = this.$("acc-table");
    const cols = this.data.columns;
    t.querySelector("thead").replaceChildren(el("tr", {}, ...cols.map((c) => el("th", { scope: "col", text: c }))));
    t.querySelector("tbody").replaceChildren(...this.data.rows.map((r) =>
      el("tr", {}, ...cols.map((c) => el("td", { class: typeof r[c] === "number" ? "mono" : "",
        text: typeof r[c] === "number" ? FP().fmt(r[c], 4) : r[c] })))));
  }

  redraw() { this.draw(); }
}
