// Live run view: follows /api/jobs/{id}/events (SSE) and draws the foam and its curves.
//
// Resume: every event has an increasing id. EventSource resends the last id itself
// (Last-Event-ID) when a connection drops; across a page reload the data so far and the
// last id are kept in sessionStorage, and the stream is reopened with ?after=<last id>.
// The stream is followed by api.js's followJob (each event id handled once).
//
// Snapshots: while "Follow the run" is on (the default), the bubble view and the radius PDF
// show each snapshot as it arrives, and the series plots mark its time; dragging the slider
// looks back at an earlier one (following stops, the slider's label says so) until Follow is
// pressed again. The time left is estimated by eta.js from the progress frames.

import { api, el, followJob, fmtDuration, TERMINAL } from "./api.js";
import { Eta, etaText } from "./eta.js";

const FP = () => window.FoamPlots;
const STORE_KEY = "foamlab.live";

function emptyRun(id) {
  return { id, lastId: 0, name: "", status: "", scene: null, series: {}, rows: 0, pdfs: [],
           gstar: [], progress: null, progressAt: 0, stage: null, done: false, summary: null,
           error: null, message: null, resumedFrom: null };
}

export class Live {
  constructor(root, { onChange, onStatus }) {
    this.root = root;
    this.onChange = onChange || (() => {});
    this.onStatus = onStatus || (() => {});
    this.snaps = new Map(); // index -> {index, t, t_star, n} of the snapshots known
    this.follow = true;
    this.eta = new Eta();
    this.run = null;
    this.es = null;
    this.snap = null;  // the snapshot to show (the newest while following)
    this.shown = null; // the one the bubble view draws: the label and the marker name it
    this.renderTimer = null;
    this.saveTimer = null;
    this.tick = null;
    this.$ = (id) => document.getElementById(id);
    this.$("live-cancel").addEventListener("click", () => this.cancel());
    this.$("x-mode").addEventListener("change", () => this.render(true));
    this.$("w-units").addEventListener("change", () => this.render(true));
    const scrub = this.$("snap-scrub");
    scrub.addEventListener("focus", () => this.refreshSnapList());
    scrub.addEventListener("pointerdown", () => this.refreshSnapList());
    scrub.addEventListener("input", () => this.scrubTo(Number(scrub.value)));
    this.$("snap-follow").addEventListener("click", () => this.setFollow(!this.follow));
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
    this.shown = null;
    this.snaps = new Map();
    this.eta = new Eta();
    this.follow = true;
    this.wanted = undefined;
    this.renderSnapControls();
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
    this.shown = null;
    this.render(true);
  }

  close() {
    if (this.es) this.es.close();
    this.es = null;
    clearInterval(this.tick);
    this.tick = null;
    // and the deferred requests for this run (a snapshot list refresh, a scrubbed snapshot)
    clearTimeout(this.listTimer);
    this.listTimer = null;
    clearTimeout(this.scrubTimer);
    this.scrubTimer = null;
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
          this.eta.add(d);
          if (!TERMINAL.has(r.status)) {
            r.status = "running";
          }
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
          this.addSnap(d);
          if (this.follow) {
            if (d.encoding === "base64") this.snap = FP().decodeSnapshot(d);
            else this.fetchSnapshot(d.index); // too large to ride the stream: fetch it
          }
          this.renderSnapControls();
          this.refreshSnapListSoon(); // the stream carries a throttled subset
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
  addSnap(d) {
    if (!this.snaps.has(d.index)) {
      this.snaps.set(d.index, { index: d.index, t: d.t, t_star: d.t_star, n: d.n });
    }
  }

  /** The known snapshots in order. */
  snapList() { return [...this.snaps.values()].sort((a, b) => a.index - b.index); }

  setFollow(on) {
    this.follow = on;
    if (on) {
      this.wanted = undefined;
      const list = this.snapList();
      const last = list[list.length - 1];
      if (last && (!this.snap || this.snap.index !== last.index)) this.fetchSnapshot(last.index);
      this.refreshSnapList().then(() => {
        const l = this.snapList();
        const newest = l[l.length - 1];
        if (this.follow && newest && (!this.snap || this.snap.index < newest.index)) {
          this.fetchSnapshot(newest.index);
        }
      });
    }
    this.renderSnapControls();
    this.scheduleRender();
  }

  /** The user dragged the slider to position `i`: stop following, show that snapshot. */
  scrubTo(i) {
    const list = this.snapList();
    const s = list[Math.max(0, Math.min(list.length - 1, i))];
    if (!s) return;
    this.follow = false;
    this.wanted = s.index;
    this.renderSnapControls();
    clearTimeout(this.scrubTimer);
    this.scrubTimer = setTimeout(() => this.fetchSnapshot(s.index), 60);
  }

  renderSnapControls() {
    const list = this.snapList();
    const scrub = this.$("snap-scrub"), btn = this.$("snap-follow"), label = this.$("snap-label");
    // following, the label names the snapshot the bubble view draws (this.shown, set where
    // it is drawn), not the newest announced: a snapshot is announced before it is drawn
    const shownIdx = this.follow ? (this.shown ? this.shown.index : null)
      : (this.wanted ?? (this.shown ? this.shown.index : null));
    const pos = list.findIndex((s) => s.index === shownIdx);
    scrub.max = String(Math.max(0, list.length - 1));
    scrub.disabled = list.length < 2;
    if (this.follow) scrub.value = String(pos >= 0 ? pos : Math.max(0, list.length - 1));
    else if (pos >= 0) scrub.value = String(pos);
    const running = this.run && !TERMINAL.has(this.run.status) && !this.run.done;
    btn.disabled = !this.run;
    btn.setAttribute("aria-pressed", String(this.follow));
    btn.textContent = !this.run ? "Follow the run"
      : this.follow ? (running ? "Following the run" : "Showing the last")
        : (running ? "Follow the run" : "Show the last");
    btn.classList.toggle("on", this.follow);
    const cur = list[pos];
    let text = "no snapshot yet";
    if (cur) {
      text = `#${cur.index} · t* ${FP().fmt(cur.t_star)} · N ${cur.n}`;
      const newest = pos === list.length - 1;
      if (this.follow && !newest) text += " — it follows the run (a newer one is loading)";
      else if (this.follow) text += running ? " — the newest: it follows the run" : " — the last";
      else text += running ? " — held here: press Follow to track the run" : " — press Show the last to return";
    } else if (list.length) {
      text = `${list.length} snapshot${list.length > 1 ? "s" : ""}; loading…`;
    }
    label.textContent = text;
    scrub.setAttribute("aria-valuetext", cur ? `snapshot ${cur.index}, t* ${FP().fmt(cur.t_star)}` : "none");
    this.root.dataset.follow = this.follow ? "1" : "0";
    this.root.dataset.snapshots = String(list.length);
  }

  refreshSnapListSoon() {
    if (this.listTimer) return;
    this.listTimer = setTimeout(() => { this.listTimer = null; this.refreshSnapList(); }, 1500);
  }

  async refreshSnapList() {
    const r = this.run;
    if (!r) return;
    try {
      const list = await api.snapshots(r.id);
      if (this.run !== r) return;
      for (const s of list) this.addSnap(s);
      this.renderSnapControls();
    } catch {
      /* not fatal */
    }
  }

  async loadLatestSnapshot() {
    const r = this.run;
    try {
      const list = await api.snapshots(r.id);
      if (this.run !== r || !list.length) return;
      for (const s of list) this.addSnap(s);
      this.renderSnapControls();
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
      // a late answer must not replace what the user (or following) asked for since
      if (!this.follow && this.wanted !== undefined && this.wanted !== k) return;
      if (this.follow && this.snap && this.snap.index > k) return;
      this.snap = FP().decodeSnapshot(d);
      this.addSnap(d);
      this.renderSnapControls();
      this.scheduleRender();
    } catch {
      /* not fatal */
    }
  }

  /** Radius PDFs to draw: those up to the shown snapshot, the shown one last (bold). */
  pdfsShown() {
    const r = this.run;
    if (!r) return [];
    const s = this.shown;
    const shown = s && s.radius_pdf ? { t: s.t, t_star: s.t_star, ...s.radius_pdf } : null;
    if (!shown) return r.pdfs;
    const before = r.pdfs.filter((p) => p.t < shown.t);
    return [...before.slice(-5), shown];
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
        const est = this.eta.estimate(r.scene);
        const since = live ? (performance.now() - r.progressAt) / 1000 : 0;
        parts.push(etaText(est, since, fmtDuration));
        this.root.dataset.etaLo = est ? String(Math.max(0, est.lo - since)) : "";
        this.root.dataset.etaHi = est ? String(Math.max(0, est.hi - since)) : "";
        this.root.dataset.etaSettled = est && est.settled ? "1" : "0";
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
    // every change of the open run's status, whichever way it came, is reported
    const st = r ? `${r.id}:${r.status}` : "";
    if (st !== this.lastStatus) {
      this.lastStatus = st;
      if (r && r.status) this.onStatus(r.status);
    }
    this.root.dataset.status = r ? r.status : "";
    this.root.dataset.seriesCount = String(r ? r.rows : 0);
    this.root.dataset.gstarCount = String(r ? r.gstar.length : 0);
    // spectra marked untrusted (not converged, or G0 < 0) and unjammed ones (docs/model.md §4)
    this.root.dataset.gstarUntrusted = String(r ? r.gstar.filter(
      (s) => s.converged === false || s.shear_stable === false).length : 0);
    this.root.dataset.gstarUnjammed = String(r ? r.gstar.filter((s) => s.unjammed).length : 0);
    this.$("live-name").textContent = r ? `${r.name || r.id.slice(0, 8)} · ${r.id.slice(0, 8)}` : "No run open";
    const badge = this.$("live-status");
    badge.textContent = r ? r.status : "";
    badge.className = `badge ${r ? r.status : ""}`;
    this.$("live-cancel").disabled = !r || TERMINAL.has(r.status) || !r.status;
    this.$("live-message").textContent = this.messageText();
    this.renderProgress();
    this.renderDownloads(all);
    if (!window.Plotly || !window.FoamPlots) {
      this.shown = this.snap;
      this.root.dataset.snapshot = this.shown ? String(this.shown.index) : "";
      return;
    }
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
    // the bubble view, the snapshot label, the slider and the series plots' marker change
    // together, here, to the same snapshot; the bubbles are drawn again only when it changed
    // (the costly figure: other events must not hold up the next snapshot)
    const snap = this.snap;
    if (all || snap !== this.shown || !this.bubblesDrawn) {
      safely("bubbles", () => P.bubbles("plot-bubbles", snap));
      this.bubblesDrawn = true;
    }
    this.shown = snap;
    this.root.dataset.snapshot = snap ? String(snap.index) : "";
    this.renderSnapControls();
    const running = r && !TERMINAL.has(r.status) && !r.done;
    const marker = snap ? { t: snap.t, t_star: snap.t_star,
                            label: !this.follow ? "snapshot shown"
                              : running ? "snapshot (newest)" : "snapshot (last)" } : null;
    for (const key of ["R", "N", "A", "z"]) {
      safely(key, () => P.series(`plot-${key}`, key, runs, { xmode, marker }));
    }
    safely("pdf", () => P.pdf("plot-pdf", this.pdfsShown()));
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
      el("a", { href: `${base}/gstar?format=csv`, download: `${name}-gstar.csv` }, "gstar.csv"),
      el("a", { href: `${base}/archive`, download: `${name}.zip` }, "archive.zip"));
  }
}
