// Runs: the jobs list (runs and accuracy studies: status, progress, cancel, open, delete),
// overlays of several runs, downloads.

import { api, downloadText, el, gstarCsv, TERMINAL } from "./api.js";

const FP = () => window.FoamPlots;

/** Flatten a scene to "path" -> value (arrays of numbers kept whole, initial skipped). */
function flatten(obj, prefix, out) {
  for (const [k, v] of Object.entries(obj || {})) {
    const p = prefix ? `${prefix}.${k}` : k;
    if (k === "initial" && v) { out[p] = "explicit"; continue; }
    if (Array.isArray(v)) {
      if (v.every((x) => typeof x !== "object" || x === null)) out[p] = JSON.stringify(v);
      else v.forEach((x, i) => flatten(x, `${p}[${i}]`, out));
    } else if (v && typeof v === "object") flatten(v, p, out);
    else out[p] = v;
  }
  return out;
}

const SHORT = { phi: "φ", "physics.epsilon": "ε", "radius.cv": "cv", "integrator.tol": "tol",
                "integrator.method": "method", "probes.gstar.damping": "damping" };

/** Per scene, the [short name, value text] of every field in which the scenes differ
 *  (the name excluded). */
export function differingFields(scenes) {
  const flats = scenes.map((s) => flatten(s, "", {}));
  const keys = [...new Set(flats.flatMap((f) => Object.keys(f)))]
    .filter((k) => k !== "name" && new Set(flats.map((f) => JSON.stringify(f[k]))).size > 1);
  return flats.map((f) => keys.map((k) => {
    const v = f[k];
    const short = SHORT[k] || k.replace(/^stages\[(\d+)\]\./, "s$1.");
    return [short, typeof v === "number" ? FP().fmt(v, 4) : v ?? "–"];
  }));
}

/** Legend labels: the parameters that differ between the scenes (name only if nothing does). */
export function differingLabels(scenes) {
  const fields = differingFields(scenes);
  return scenes.map((s, i) => {
    const f = fields[i];
    if (!f.length) return `${s.name || "run"} #${i + 1}`;
    return f.slice(0, 4).map(([k, v]) => `${k}=${v}`).join(", ") + (f.length > 4 ? " …" : "");
  });
}

const SVG_NS = "http://www.w3.org/2000/svg";
/** An inline SVG "i in a circle" (no font needed), with `title` as its tooltip and name. */
export function infoIcon(title) {
  const svg = document.createElementNS(SVG_NS, "svg");
  svg.setAttribute("viewBox", "0 0 16 16");
  svg.setAttribute("class", "icon info");
  svg.setAttribute("role", "img");
  svg.setAttribute("aria-label", title);
  const t = document.createElementNS(SVG_NS, "title");
  t.textContent = title;
  const c = document.createElementNS(SVG_NS, "circle");
  for (const [k, v] of Object.entries({ cx: 8, cy: 8, r: 7, fill: "none", stroke: "currentColor",
                                        "stroke-width": 1.4 })) c.setAttribute(k, v);
  const dot = document.createElementNS(SVG_NS, "circle");
  for (const [k, v] of Object.entries({ cx: 8, cy: 4.6, r: 1.05, fill: "currentColor" })) dot.setAttribute(k, v);
  const bar = document.createElementNS(SVG_NS, "rect");
  for (const [k, v] of Object.entries({ x: 7.1, y: 6.7, width: 1.8, height: 5.6, rx: .6,
                                        fill: "currentColor" })) bar.setAttribute(k, v);
  svg.append(t, c, dot, bar);
  return svg;
}

export class Runs {
  constructor({ onOpen, onOpenStudy, onDeleted, isActive, onStatusChange }) {
    this.onOpen = onOpen;
    this.onStatusChange = onStatusChange || (() => {});
    this.scenes = new Map(); // id -> scene (a job's scene never changes)
    this.statuses = new Map(); // id -> last status seen
    this.onOpenStudy = onOpenStudy || (() => {});
    this.onDeleted = onDeleted || (() => {});
    this.isActive = isActive;
    this.jobs = [];
    this.selected = new Set();
    this.cache = new Map(); // id -> {scene, series, gstar, status}
    this.current = null;
    this.$ = (id) => document.getElementById(id);
    this.$("jobs-refresh").addEventListener("click", () => this.refresh());
    for (const id of ["ov-qty", "ov-x", "ov-age"]) {
      this.$(id).addEventListener("change", () => this.drawOverlay());
    }
    this.$("ov-csv").addEventListener("click", () => this.overlayCsv());
    this.$("import-file").addEventListener("change", (e) => this.importFile(e.target.files[0]));
    this.timer = setInterval(() => { if (this.isActive() || this.hasLive()) this.refresh(); }, 2000);
  }

  hasLive() { return this.jobs.some((j) => !TERMINAL.has(j.status)); }

  setCurrent(id) { this.current = id; this.renderTable(); }

  async refresh() {
    try {
      const data = await api.jobs();
      this.jobs = data.jobs || [];
      let changed = false;
      for (const j of this.jobs) {
        if (this.statuses.get(j.id) !== j.status) changed = true;
        this.statuses.set(j.id, j.status);
      }
      if (changed) this.onStatusChange();
      this.renderTable();
      this.loadScenes();
    } catch {
      /* the health indicator shows a dead lab */
    }
  }

  renderTable() {
    const tbody = this.$("jobs-table").querySelector("tbody");
    if (!this.jobs.length) {
      tbody.replaceChildren(el("tr", {}, el("td", { colspan: "10", class: "help",
        text: "No runs yet: build a scene and press Run." })));
      return;
    }
    const focusedId = document.activeElement?.dataset?.jobAction;
    const diffs = this.differences();
    tbody.replaceChildren(...this.jobs.map((j) => this.row(j, diffs)));
    if (focusedId) tbody.querySelector(`[data-job-action="${focusedId}"]`)?.focus();
  }

  /** Fetch the scenes of the runs listed (once each), then show how same-named runs differ. */
  async loadScenes() {
    const missing = this.jobs.filter((j) => j.kind !== "accuracy" && !this.scenes.has(j.id));
    if (!missing.length || this.loadingScenes) return;
    this.loadingScenes = true;
    try {
      for (let i = 0; i < missing.length; i += 8) {
        await Promise.all(missing.slice(i, i + 8).map((j) => api.scene(j.id)
          .then((sc) => this.scenes.set(j.id, sc)).catch(() => this.scenes.set(j.id, null))));
      }
    } finally {
      this.loadingScenes = false;
    }
    this.renderTable();
  }

  /** id -> {text, title}: for runs sharing a name, the scene fields in which they differ. */
  differences() {
    const groups = new Map();
    for (const j of this.jobs) {
      if (j.kind === "accuracy") continue;
      const sc = this.scenes.get(j.id);
      if (!sc) continue;
      if (!groups.has(j.name)) groups.set(j.name, []);
      groups.get(j.name).push([j.id, sc]);
    }
    const out = new Map();
    for (const members of groups.values()) {
      if (members.length < 2) continue;
      const fields = differingFields(members.map(([, sc]) => sc));
      members.forEach(([id], i) => {
        const f = fields[i];
        const all = f.map(([k, v]) => `${k}=${v}`);
        out.set(id, f.length
          ? { text: all.slice(0, 5).join(" ") + (all.length > 5 ? " …" : ""), title: all.join("\n") }
          : { text: "same scene", title: "the same scene as the other runs of this name", same: true });
      });
    }
    return out;
  }

  row(j, diffs) {
    const base = `/api/jobs/${j.id}`, name = `foamlab-${j.id.slice(0, 8)}`;
    const study = j.kind === "accuracy";
    const cb = el("input", { type: "checkbox", "aria-label": `overlay ${j.name} (${j.id.slice(0, 8)})`,
                             checked: this.selected.has(j.id), "data-job-action": `ov:${j.id}`,
                             disabled: study, title: study ? "an accuracy study has no series to overlay" : null });
    cb.addEventListener("change", () => {
      if (cb.checked) this.selected.add(j.id); else this.selected.delete(j.id);
      this.drawOverlay();
    });
    const created = new Date(j.created_at * 1000);
    const live = !TERMINAL.has(j.status);
    const open = () => (study ? this.onOpenStudy(j.id) : this.onOpen(j.id));
    const actions = el("td", {},
      el("button", { type: "button", class: "small", "data-job-action": `open:${j.id}`,
                     onclick: open }, live ? "Follow" : "Open"),
      live ? el("button", { type: "button", class: "small danger", "data-job-action": `cancel:${j.id}`,
                            disabled: j.cancel_requested,
                            onclick: async () => { try { await api.cancel(j.id); } catch { /* 409 */ }
                                                   this.refresh(); } }, "Cancel")
        : el("button", { type: "button", class: "small danger", "data-job-action": `delete:${j.id}`,
                         "aria-label": `delete ${j.name} (${j.id.slice(0, 8)})`,
                         onclick: () => this.remove(j) }, "Delete"));
    const dl = study
      ? el("td", { class: "dl" },
        el("a", { href: `${base}/accuracy?format=csv`, download: `${name}-accuracy.csv` }, "CSV"),
        el("a", { href: `${base}/accuracy`, download: `${name}-accuracy.json` }, "JSON"))
      : el("td", { class: "dl" },
        el("a", { href: `${base}/series?format=csv`, download: `${name}-series.csv` }, "CSV"),
        el("a", { href: `${base}/series`, download: `${name}-series.json` }, "JSON"),
        el("a", { href: `${base}/gstar`, download: `${name}-gstar.json` }, "G*"),
        el("a", { href: `${base}/archive`, download: `${name}.zip` }, "zip"));
    // a cancelled job is not an error: only failures get the warning sign
    const note = j.status === "failed" && j.error ? el("span", { class: "help", title: j.error, text: " ⚠" })
      : j.message ? el("span", { class: "help note", title: j.message }, infoIcon(j.message)) : null;
    const tr = el("tr", { "data-job-id": j.id, "data-status": j.status, "data-kind": j.kind || "run",
                          class: j.id === this.current ? "current" : "" },
      el("td", {}, cb),
      el("td", { class: "name", title: j.id }, j.name, j.origin === "imported" ? el("span", { class: "help", text: " (imported)" }) : null),
      this.differsCell(j, diffs),
      el("td", {}, study ? "accuracy study" : "run"),
      el("td", {}, el("span", { class: `badge ${j.status}`, text: j.status }), note),
      el("td", {}, el("span", { class: "bar", role: "progressbar", "aria-valuemin": "0", "aria-valuemax": "100",
                                "aria-valuenow": String(Math.round(100 * j.progress)) },
                      el("span", { style: `width:${(100 * j.progress).toFixed(1)}%` })),
         ` ${(100 * j.progress).toFixed(0)} %`),
      el("td", {}, `${j.n} (${j.dim}D)`),
      el("td", { class: "created", title: created.toISOString() }, created.toLocaleString()),
      actions, dl);
    return tr;
  }

  differsCell(j, diffs) {
    const d = diffs ? diffs.get(j.id) : null;
    if (j.kind === "accuracy") {
      const p = j.params || {};
      const txt = p.tols ? `tols ${p.tols.map((v) => FP().fmt(v, 2)).join(",")}` : "";
      return el("td", { class: "differs", "data-differs": txt }, txt);
    }
    if (!d) return el("td", { class: "differs", "data-differs": "" });
    return el("td", { class: "differs", title: d.title, "data-differs": d.text },
              d.same ? el("span", { class: "same", text: d.text }) : d.text);
  }

  /** Delete a finished job from the lab (its events and files), after asking. */
  async remove(j) {
    const what = j.kind === "accuracy" ? "accuracy study" : "run";
    if (!window.confirm(`Delete the ${what} "${j.name}" (${j.id.slice(0, 8)}) and all its data from the lab?`)) return;
    try {
      await api.remove(j.id);
    } catch (err) {
      this.$("import-note").textContent = `Delete failed: ${err.message}`;
    }
    this.selected.delete(j.id);
    this.cache.delete(j.id);
    this.onDeleted(j.id);
    await this.refresh();
    this.drawOverlay();
  }

  async dataOf(id) {
    const job = this.jobs.find((j) => j.id === id);
    const hit = this.cache.get(id);
    if (hit && hit.status === job?.status && TERMINAL.has(hit.status)) return hit;
    const [scene, series, gstar] = await Promise.all([api.scene(id), api.series(id), api.gstar(id)]);
    const d = { scene, series: series.series, gstar, status: job?.status };
    this.cache.set(id, d);
    return d;
  }

  async drawOverlay() {
    const ids = this.jobs.map((j) => j.id).filter((id) => this.selected.has(id)).reverse();
    const note = this.$("ov-note");
    if (!window.Plotly) return;
    if (!ids.length) {
      note.textContent = "Tick runs in the table (⊕) to overlay them; the legend shows the parameters that differ.";
      FP().series("plot-overlay", "R", [], {});
      this.overlay = [];
      return;
    }
    const data = await Promise.all(ids.map((id) => this.dataOf(id).catch(() => null)));
    const ok = data.map((d, i) => (d ? { ...d, id: ids[i] } : null)).filter(Boolean);
    const labels = differingLabels(ok.map((d) => d.scene));
    ok.forEach((d, i) => { d.label = labels[i]; });
    this.overlay = ok;
    const qty = this.$("ov-qty").value;
    const ageSel = this.$("ov-age");
    const ages = [...new Set(ok.flatMap((d) => d.gstar.map((s) => s.t_star_target ?? s.t_star)))].sort((a, b) => a - b);
    const prev = ageSel.value;
    ageSel.replaceChildren(...ages.map((a) => el("option", { value: String(a), text: `t* ≈ ${FP().fmt(a)}` })));
    if (ages.map(String).includes(prev)) ageSel.value = prev;
    ageSel.disabled = qty !== "gstar";
    note.textContent = `${ok.length} run${ok.length > 1 ? "s" : ""}; legend: ${labels.join(" | ")}`;
    if (qty === "gstar") {
      const age = Number(ageSel.value);
      const spectra = [];
      ok.forEach((d) => {
        if (!d.gstar.length) return;
        const best = d.gstar.reduce((a, b) => (Math.abs((b.t_star_target ?? b.t_star) - age)
          < Math.abs((a.t_star_target ?? a.t_star) - age) ? b : a));
        spectra.push({ ...best, label: `${d.label} (t* ${FP().fmt(best.t_star)})` });
      });
      FP().gstar("plot-overlay", spectra, { uirevision: "ov" });
    } else {
      FP().series("plot-overlay", qty, ok.map((d) => ({ label: d.label, series: d.series, dim: d.scene.dim })),
                  { xmode: this.$("ov-x").value, uirevision: "ov" });
    }
    document.getElementById("plot-overlay").dataset.traces = String(ok.length);
  }

  overlayCsv() {
    const ov = this.overlay || [];
    if (!ov.length) return;
    if (this.$("ov-qty").value === "gstar") {
      downloadText("foamlab-overlay-gstar.csv",
        ov.map((d) => `# ${d.id} ${d.label}\n${gstarCsv(d.gstar)}`).join(""), "text/csv");
      return;
    }
    const cols = Object.keys(ov[0].series);
    const lines = [["job", "label", ...cols].join(",")];
    for (const d of ov) {
      const n = d.series[cols[0]].length;
      for (let i = 0; i < n; i++) {
        lines.push([d.id, `"${d.label.replace(/"/g, "'")}"`, ...cols.map((c) => d.series[c][i] ?? "")].join(","));
      }
    }
    downloadText("foamlab-overlay-series.csv", lines.join("\n") + "\n", "text/csv");
  }

  async importFile(file) {
    const note = this.$("import-note");
    if (!file) return;
    note.textContent = `Importing ${file.name}…`;
    try {
      const known = new Set(this.jobs.map((j) => j.id));
      const job = await api.importArchive(file);
      // the lab answers an archive it already holds with that job (no second copy)
      note.textContent = known.has(job.id)
        ? `Already imported as ${job.id.slice(0, 8)}: the same file; no copy made.`
        : `Imported as ${job.id.slice(0, 8)}.`;
      await this.refresh();
    } catch (err) {
      const msg = err.fieldErrors ? err.fieldErrors().map((e) => e.msg).join("; ") : err.message;
      note.textContent = `Import failed: ${msg}`;
    }
    this.$("import-file").value = "";
  }
}
