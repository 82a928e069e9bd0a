// Live run view: follows /api/jobs/{id}/events (SSE) and draws the foam and its curves.
//
// Resume: every event has an increasing id. EventSource resends the last id itself
// (Last-Event-ID) when a connection drops; across a page reload the data so far and the
// last id are kept in sessionStorage, and the stream is reopened with ?after=<last id>.
// The stream is followed by api.js's followJob (each event id handled once).

import { api, downloadText, el, followJob, fmtDuration, gstarCsv, TERMINAL } from "./api.js";

const FP = () => window.FoamPlots;
const STORE_KEY = "foamlab.live";

function emptyRun(id) {
  return { id, lastId: 0, name: "", status: "", scene: null, series: {}, rows: 0, pdfs: [],
           gstar: [], progress: null, progressAt: 0, stage: null, done: false, summary: null,
           error: null, message: null, resumedFrom: null };
}

export class Live {
  constructor(root, { onChange }) {
    this.root = root;
    this.onChange = onChange || (() => {});
    this.run = null;
    this.es = null;
    this.snap = null;
    this.snapChoice = "latest";
    this.renderTimer = null;
    this.saveTimer = null;
    this.tick = null;
    this.$ = (id) => document.getElementById(id);
    this.$("live-cancel").addEventListener("click", () => this.cancel());
    this.$("x-mode").addEventListener("change", () => this.render(true));
    this.$("w-units").addEventListener("change", () => this.render(true));
    const pick = this.$("snap-pick");
    pick.addEventListener("focus", () => this.refreshSnapList());
    pick.addEventListener("pointerdown", () => this.refreshSnapList());
    pick.addEventListener("change", () => this.pickSnapshot(pick.value));
    window.addEventListener("pagehide", () => this.save(true));
    this.render(true);
  }

  /** Reopen the run kept in sessionStorage (after a reload); true if there was one. */
  restore() {
    let saved = null;
    try {
      saved = JSON.parse(sessionStorage.getItem(STORE_KEY) || "null");
    } catch {
      saved = null;
    }
    if (!saved || !saved.id) return false;
    const run = Object.assign(emptyRun(saved.id), saved);
    this.open(saved.id, { run });
    return true;
  }

  /** Follow a job; `run` carries data restored from sessionStorage. */
  async open(id, { run } = {}) {
    this.close();
    this.run = run || emptyRun(id);
    this.snap = null;
    this.snapChoice = "latest";
    this.$("snap-pick").replaceChildren(el("option", { value: "latest", text: "latest" }));
    this.root.dataset.jobId = id;
    this.render(true);
    const r = this.run;
    api.job(id).then((job) => {
      if (this.run !== r) return;
      r.name = job.name;
      r.error = job.error;
      r.message = job.message;
      if (!r.status || TERMINAL.has(job.status)) r.status = job.status;
      if (TERMINAL.has(job.status) && r.progress === null) r.progress = { progress: job.progress };
      this.render();
    }).catch(() => {});
    api.scene(id).then((sc) => { if (this.run === r) { r.scene = sc; this.render(); } })
      .catch(() => {});
    if (run && run.lastId > 0) {
      // the newest snapshot is not kept in sessionStorage: fetch it
      this.loadLatestSnapshot();
    }
    if (!(run && run.done)) this.connect();
    this.save(true);
    this.onChange(this.run);
  }

  /** A job was deleted from the lab: if it is the open run, close it and forget it. */
  deleted(id) {
    if (!this.run || this.run.id !== id) return;
    this.close();
    this.run = null;
    this.root.dataset.jobId = "";
    try { sessionStorage.removeItem(STORE_KEY); } catch { /* storage unavailable */ }
    this.snap = null;
    this.render(true);
  }

  close() {
    if (this.es) this.es.close();
    this.es = null;
    clearInterval(this.tick);
    this.tick = null;
  }

  connect() {
    const r = this.run;
    this.es = followJob(r.id, {
      after: r.lastId,
      onConnect: (after) => {
        if (after > 0) r.resumedFrom = after;
        this.root.dataset.resumedFrom = after > 0 ? String(after) : "";
      },
      onEvent: (lastId) => {
        r.lastId = lastId;
        this.root.dataset.lastEventId = String(lastId);
        this.scheduleRender();
        this.save();
      },
      onOpen: () => { this.$("live-message").textContent = this.messageText(); },
      // the stream broke: the job as the lab has it; over without a "done": end here
      onJob: (job) => {
        if (TERMINAL.has(job.status)) {
          r.status = job.status;
          r.error = job.error;
        }
        this.render();
      },
      onEnded: () => { r.done = true; this.afterEnd(); },
      onLost: () => { this.$("live-message").textContent = "Connection to the lab lost; retrying…"; },
      handlers: {
        status: (d) => {
          if (d.status) r.status = d.status;
          if (d.stage) r.stage = d.stage;
          if (d.error) r.error = d.error;
        },
        progress: (d) => {
          r.progress = d;
          r.progressAt = performance.now();
          if (!TERMINAL.has(r.status)) r.status = "running";
        },
        series: (d) => {
          const row = d.row || d;
          for (const [k, v] of Object.entries(row)) (r.series[k] = r.series[k] || []).push(v);
          r.rows += 1;
        },
        snapshot: (d) => {
          if (d.radius_pdf) {
            r.pdfs.push({ t: d.t, t_star: d.t_star, ...d.radius_pdf });
            if (r.pdfs.length > 40) r.pdfs.splice(0, r.pdfs.length - 40);
          }
          if (d.encoding === "base64") {
            if (this.snapChoice === "latest") this.snap = FP().decodeSnapshot(d);
          } else if (this.snapChoice === "latest") {
            this.fetchSnapshot(d.index); // too large to ride the stream: fetch it
          }
          this.addSnapOption(d.index, d.t_star, d.n);
        },
        gstar: (d) => { r.gstar.push(d); },
        done: (d) => {
          r.done = true;
          r.summary = d;
          r.status = d.status || (d.ok === false ? "failed" : "completed");
          // progress events are throttled: the summary has the final numbers
          const last = r.progress || {};
          r.progress = { ...last, progress: r.status === "completed" ? 1 : (last.progress ?? 0),
                         N: d.n_final ?? last.N, t_star: d.t_star_end ?? last.t_star,
                         wall_s: d.wall_s ?? last.wall_s };
          this.afterEnd();
        },
      },
    });
    clearInterval(this.tick);
    this.tick = setInterval(() => this.renderProgress(), 1000);
  }

  afterEnd() {
    const r = this.run;
    clearInterval(this.tick);
    this.tick = null;
    api.job(r.id).then((job) => {
      if (this.run !== r) return;
      r.status = job.status;
      r.error = job.error;
      r.message = job.message;
      this.render();
      this.save(true);
    }).catch(() => {});
    this.refreshSnapList();
    this.render(true);
    this.save(true);
    this.onChange(r);
  }

  async cancel() {
    if (!this.run) return;
    const btn = this.$("live-cancel");
    btn.disabled = true;
    try {
      const job = await api.cancel(this.run.id);
      this.run.status = job.status === "cancelled" ? "cancelled" : this.run.status;
      this.$("live-message").textContent = "Cancel requested…";
    } catch (err) {
      this.$("live-message").textContent = `Cancel failed: ${err.message}`;
    }
    this.render();
    this.onChange(this.run);
  }

  // ---- snapshots -------------------------------------------------------------------------
  addSnapOption(k, tStar, n) {
    const pick = this.$("snap-pick");
    if (pick.querySelector(`option[value="${k}"]`)) return;
    pick.append(el("option", { value: String(k), text: `#${k} · t* ${FP().fmt(tStar)} · N ${n}` }));
  }

  async refreshSnapList() {
    const r = this.run;
    if (!r) return;
    try {
      const list = await api.snapshots(r.id);
      if (this.run !== r) return;
      for (const s of list) this.addSnapOption(s.index, s.t_star, s.n);
      const pick = this.$("snap-pick");
      const opts = [...pick.options].slice(1).sort((a, b) => Number(a.value) - Number(b.value));
      const cur = pick.value;
      pick.replaceChildren(pick.options[0], ...opts);
      pick.value = cur;
    } catch {
      /* not fatal */
    }
  }

  async loadLatestSnapshot() {
    const r = this.run;
    try {
      const list = await api.snapshots(r.id);
      if (this.run !== r || !list.length) return;
      for (const s of list) this.addSnapOption(s.index, s.t_star, s.n);
      if (!this.snap) await this.fetchSnapshot(list[list.length - 1].index);
    } catch {
      /* not fatal */
    }
  }

  async fetchSnapshot(k) {
    const r = this.run;
    try {
      const d = await api.snapshot(r.id, k);
      if (this.run !== r) return;
      this.snap = FP().decodeSnapshot(d);
      this.scheduleRender();
    } catch {
      /* not fatal */
    }
  }

  pickSnapshot(v) {
    this.snapChoice = v;
    if (v === "latest") this.loadLatestSnapshotForce();
    else this.fetchSnapshot(Number(v));
  }

  async loadLatestSnapshotForce() {
    this.snap = null;
    await this.loadLatestSnapshot();
  }

  // ---- persistence -----------------------------------------------------------------------
  save(now) {
    if (!this.run) return;
    const write = () => {
      this.saveTimer = null;
      const r = this.run;
      const keep = { id: r.id, lastId: r.lastId, name: r.name, status: r.status, series: r.series,
                     rows: r.rows, pdfs: r.pdfs.slice(-8), gstar: r.gstar, progress: r.progress,
                     stage: r.stage, done: r.done, summary: r.summary };
      try {
        sessionStorage.setItem(STORE_KEY, JSON.stringify(keep));
      } catch {
        // too big for sessionStorage: keep only the id; a reload replays from the start
        try {
          sessionStorage.setItem(STORE_KEY, JSON.stringify({ id: r.id, lastId: 0 }));
        } catch { /* storage unavailable */ }
      }
    };
    if (now) { clearTimeout(this.saveTimer); write(); return; }
    if (!this.saveTimer) this.saveTimer = setTimeout(write, 500);
  }

  // ---- drawing ---------------------------------------------------------------------------
  scheduleRender() {
    if (this.renderTimer) return;
    this.renderTimer = setTimeout(() => { this.renderTimer = null; this.render(); }, 250);
  }

  messageText() {
    const r = this.run;
    if (!r) return "Pick a preset or build a scene, then press Run; or open a run from the Runs tab.";
    if (r.status === "failed") return `Failed: ${r.error || r.summary?.message || "see the lab log"}`;
    if (r.status === "cancelled") return `Cancelled${r.message ? ` (${r.message})` : ""}.`;
    if (r.status === "completed" && r.summary) {
      const s = r.summary;
      return `Done: ${s.stop_reason} after ${fmtDuration(s.wall_s)}, N ${s.n_initial} → ${s.n_final}, ` +
             `t* = ${FP().fmt(s.t_star_end)}, ${s.integrator?.accepted ?? "?"} steps` +
             `${s.message ? ` — ${s.message}` : ""}.`;
    }
    if (r.status === "queued") return "Waiting for a free worker…";
    return "";
  }

  renderProgress() {
    const r = this.run;
    const bar = this.$("live-progress"), text = this.$("live-progress-text");
    if (!r) { bar.value = 0; text.textContent = ""; return; }
    const p = r.progress ? Math.max(0, Math.min(1, r.progress.progress || 0)) : 0;
    bar.value = r.status === "completed" ? 1 : p;
    const parts = [`${(100 * bar.value).toFixed(1)} %`];
    if (r.progress && r.progress.wall_s !== undefined) {
      const live = !TERMINAL.has(r.status) && r.progressAt > 0;
      const el_s = r.progress.wall_s + (live ? (performance.now() - r.progressAt) / 1000 : 0);
      parts.push(`elapsed ${fmtDuration(el_s)}`);
      if (!TERMINAL.has(r.status)) {
        parts.push(p > 0.005 ? `~${fmtDuration(r.progress.wall_s * (1 - p) / p)} left` : "estimating…");
      }
      const nst = r.scene?.stages?.length;
      if (r.progress.stage !== undefined) parts.push(`stage ${r.progress.stage + 1}${nst ? `/${nst}` : ""}`);
      parts.push(`N ${r.progress.N}`, `t* ${FP().fmt(r.progress.t_star)}`);
    } else if (r.status === "queued") {
      parts.push("queued");
    }
    text.textContent = parts.join(" · ");
  }

  render(all) {
    const r = this.run;
    this.root.dataset.status = r ? r.status : "";
    this.root.dataset.seriesCount = String(r ? r.rows : 0);
    this.root.dataset.gstarCount = String(r ? r.gstar.length : 0);
    this.root.dataset.snapshot = this.snap ? String(this.snap.index) : "";
    this.$("live-name").textContent = r ? `${r.name || r.id.slice(0, 8)} · ${r.id.slice(0, 8)}` : "No run open";
    const badge = this.$("live-status");
    badge.textContent = r ? r.status : "";
    badge.className = `badge ${r ? r.status : ""}`;
    this.$("live-cancel").disabled = !r || TERMINAL.has(r.status) || !r.status;
    this.$("live-message").textContent = this.messageText();
    this.renderProgress();
    this.renderDownloads(all);
    if (!window.Plotly || !window.FoamPlots) return;
    const xmode = this.$("x-mode").value;
    const runs = r ? [{ label: r.name, series: r.series, dim: r.scene?.dim || this.snap?.dim || 2 }] : [];
    const P = FP();
    // one failing figure must not stop the others (or the stream)
    const safely = (name, fn) => {
      try {
        fn();
      } catch (err) {
        console.error(`foamlab: drawing ${name} failed:`, err);
      }
    };
    safely("bubbles", () => P.bubbles("plot-bubbles", this.snap));
    for (const key of ["R", "N", "A", "z"]) {
      safely(key, () => P.series(`plot-${key}`, key, runs, { xmode }));
    }
    safely("pdf", () => P.pdf("plot-pdf", r ? r.pdfs : []));
    safely("gstar", () => P.gstar("plot-gstar", r ? r.gstar : [], { units: this.$("w-units").value }));
  }

  renderDownloads(force) {
    const box = this.$("live-downloads");
    const r = this.run;
    const key = r ? `${r.id}:${r.gstar.length}` : "";
    if (!force && box.dataset.key === key) return;
    box.dataset.key = key;
    if (!r) { box.replaceChildren(); return; }
    const base = `/api/jobs/${r.id}`;
    const name = `foamlab-${r.id.slice(0, 8)}`;
    box.replaceChildren(
      el("a", { href: `${base}/series?format=csv`, download: `${name}-series.csv` }, "series.csv"),
      el("a", { href: `${base}/series`, download: `${name}-series.json` }, "series.json"),
      el("a", { href: `${base}/gstar`, download: `${name}-gstar.json` }, "gstar.json"),
      el("a", { href: "#", onclick: (e) => { e.preventDefault();
        downloadText(`${name}-gstar.csv`, gstarCsv(r.gstar), "text/csv"); } }, "gstar.csv"),
      el("a", { href: `${base}/archive`, download: `${name}.zip` }, "archive.zip"));
  }
}
