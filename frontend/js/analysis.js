// Analysis panels (docs/analysis.md): for the run open in the live view, α with its fit
// window drawn on the ⟨R⟩ log–log plot, the consistency exponents, τc and the z crossing;
// for the sweep open in the Sweeps tab, τc against φ with the fit τc ∝ (φ − φc)^(−β) and
// α per φ. Both come from the lab (/api/jobs/{id}/analysis, /api/sweeps/{id}/analysis)
// once the run or the sweep has finished.

import { ApiError, TERMINAL, request as call } from "./api.js";

const $ = (id) => document.getElementById(id);
const CONFIG = { responsive: true, displaylogo: false, modeBarButtonsToRemove: ["lasso2d", "select2d"] };
const FONT = { family: "system-ui, -apple-system, 'Segoe UI', sans-serif", size: 12 };

/** "0.418 ± 0.007" (3 significant digits), "–" for null. */
export function pm(q, digits = 3) {
  if (!q || q.value === null || q.value === undefined) return "–";
  const f = (v) => String(parseFloat(Number(v).toPrecision(digits)));
  return q.stderr === null || q.stderr === undefined ? f(q.value) : `${f(q.value)} ± ${f(q.stderr)}`;
}

/** pm() of a quantity combined over seeds, saying how many gave it when some did not:
 *  "0.303 ± 0.0205 (1 of 2 seeds)" (docs/analysis.md: n used, n_missing null). */
export function pmSeeds(q, digits = 3) {
  const text = pm(q, digits);
  if (!q || !q.n_missing || q.value === null || q.value === undefined) return text;
  return `${text} (${q.n} of ${q.n + q.n_missing} seeds)`;
}

function layout(x, y, extra) {
  return { font: FONT, margin: { l: 62, r: 14, t: 20, b: 48 }, hovermode: "closest",
           paper_bgcolor: "rgba(0,0,0,0)", plot_bgcolor: "#fff", uirevision: "keep",
           legend: { font: { size: 11 }, bgcolor: "rgba(255,255,255,0.7)" },
           xaxis: { title: { text: x }, exponentformat: "power", automargin: true, ...(extra?.xaxis || {}) },
           yaxis: { title: { text: y }, exponentformat: "power", automargin: true, ...(extra?.yaxis || {}) },
           shapes: extra?.shapes || [],
           annotations: extra?.empty ? [{ text: extra.empty, xref: "paper", yref: "paper", x: 0.5, y: 0.5,
                                           showarrow: false, font: { size: 13, color: "#666" } }] : [] };
}

function rows(table, entries) {
  const body = table.querySelector("tbody") || table.appendChild(document.createElement("tbody"));
  body.replaceChildren();
  for (const [name, value, note, key] of entries) {
    const tr = document.createElement("tr");
    if (key) tr.dataset.key = key;
    const th = document.createElement("th"); th.scope = "row"; th.textContent = name;
    const td = document.createElement("td"); td.className = "mono"; td.textContent = value;
    const tn = document.createElement("td"); tn.className = "help"; tn.textContent = note || "";
    tr.append(th, td, tn);
    body.append(tr);
  }
}

export class Analysis {
  constructor() {
    this.jobKey = "";
    this.sweepKey = "";
  }

  // ---- one run ---------------------------------------------------------------------------
  /** Show the analysis of job ``id`` (status ``status``); pending while it runs. */
  async job(id, status) {
    const box = $("an-job");
    const key = `${id}:${status}`;
    if (!id) { this.clearJob(); return; }
    if (key === this.jobKey) return;
    this.jobKey = key;
    box.dataset.jobId = id;
    if (!TERMINAL.has(status)) {
      this.clearJob(id, "pending", "The analysis (α, τc, z crossing) appears when the run has finished.");
      return;
    }
    box.dataset.state = "loading";
    $("an-job-note").textContent = "Analysing…";
    let a, series;
    try {
      [a, series] = await Promise.all([call("GET", `/api/jobs/${id}/analysis`),
                                       call("GET", `/api/jobs/${id}/series`)]);
    } catch (err) {
      if (this.jobKey !== key) return;
      const why = err instanceof ApiError && err.status === 404 ? "this job has no run to analyse"
        : err.message;
      this.clearJob(id, "error", `No analysis: ${why}`);
      return;
    }
    if (this.jobKey !== key) return; // another run was opened meanwhile
    this.renderJob(a, series.series);
  }

  clearJob(id = "", state = "", note = "") {
    const box = $("an-job");
    Object.assign(box.dataset, { jobId: id, state, alpha: "" });
    $("an-job-note").textContent = note;
    rows($("an-job-table"), []);
    if (window.Plotly) window.Plotly.purge($("plot-an-R"));
    if (!id) this.jobKey = "";
  }

  renderJob(a, series) {
    const box = $("an-job");
    const al = a.alpha, c = a.consistency, tc = a.tau_c, z = a.z;
    box.dataset.state = "ready";
    box.dataset.alpha = al.value === null ? "" : String(al.value);
    const win = al.value !== null ? al.window : null;
    $("an-job-note").textContent = al.value === null ? `α not fitted: ${al.reason}`
      : `α fitted on t* ∈ [${win[0].toPrecision(3)}, ${win[1].toPrecision(3)}] (${al.n_points} rows): ${al.rule}.`;
    const zText = z.reason ? "–" : z.first_below === null ? `never below z_c = ${z.z_c}`
      : `below z_c = ${z.z_c} first at t* = ${z.first_below.toPrecision(3)}` +
        (z.returns_above ? ", returns above" : ", stays below");
    const ex = a.tau_r.excluded;
    rows($("an-job-table"), [
      ["α  (⟨R⟩ ∝ t*^α)", pm(al), al.value === null ? al.reason : `stderr: fit ${pm({ value: al.stderr_fit })}, window ${pm({ value: al.stderr_window })}`, "alpha"],
      ["α′ (⟨A⟩ ∝ t*^α′)", pm(c.alpha_A), c.ratio_A ? `α′/α = ${pm(c.ratio_A)}` : "", "alpha_A"],
      ["α″ (N ∝ t*^(−Dα″))", pm(c.alpha_N), c.ratio_N ? `α″/α = ${pm(c.ratio_N)}` : "", "alpha_N"],
      ["τc (⟨R⟩/R_in = 2)", pm(tc.R2, 4), tc.R2.reason || "", "tau_c_R2"],
      ["τc (N = N0/2)", pm(tc.N_half, 4), tc.N_half.reason || "", "tau_c_N"],
      ["z against z_c", zText, z.reason ? z.reason : `min ${z.z_min.toPrecision(4)} at t* = ${z.t_star_z_min.toPrecision(3)}`, "z"],
      ["PDF collapse (KS)", pm(a.radius_pdf.ks), a.radius_pdf.ks.reason || `max over ${a.radius_pdf.ks.n_ages} ages in the window`, "ks"],
      ["τr ∝ t*^s", pm(a.tau_r.age_exponent), `${ex.used} of ${ex.total} spectra used; excluded ${ex.not_converged} not converged, ${ex.unjammed} unjammed, ${ex.shear_unstable} shear-unstable, ${ex.no_crossing} no crossing`, "tau_r"],
    ]);
    if (!window.Plotly) return;
    const t = series.t_star || [], r = series.mean_R_over_R_in || [];
    const xs = [], ys = [];
    for (let i = 0; i < t.length; i++) if (t[i] > 0 && r[i] > 0) { xs.push(t[i]); ys.push(r[i]); }
    const traces = [{ x: xs, y: ys, mode: "lines", name: "⟨R⟩/R_in", line: { color: "#1f77b4" } }];
    const shapes = [];
    if (win) {
      const n = 30, lx0 = Math.log10(win[0]), lx1 = Math.log10(win[1]);
      const fx = Array.from({ length: n }, (_, k) => 10 ** (lx0 + (k / (n - 1)) * (lx1 - lx0)));
      traces.push({ x: fx, y: fx.map((x) => al.prefactor * x ** al.value), mode: "lines",
                    name: `fit α = ${pm(al)}`, line: { color: "#d62728", width: 3, dash: "dash" } });
      shapes.push({ type: "rect", xref: "x", yref: "paper", x0: win[0], x1: win[1], y0: 0, y1: 1,
                    fillcolor: "rgba(214,39,40,0.08)", line: { width: 0 } });
    }
    for (const [crit, q, col] of [["⟨R⟩/R_in = 2", tc.R2, "#2ca02c"], ["N = N0/2", tc.N_half, "#9467bd"]]) {
      if (q.value === null) continue;
      shapes.push({ type: "line", xref: "x", yref: "paper", x0: q.value, x1: q.value, y0: 0, y1: 1,
                    line: { color: col, width: 1, dash: "dot" } });
      const k = xs.findIndex((x) => x >= q.value);
      traces.push({ x: [q.value], y: [k >= 0 ? ys[k] : null], mode: "markers",
                    name: `τc (${crit})`, marker: { color: col, size: 8 } });
    }
    const div = $("plot-an-R");
    window.Plotly.react(div, traces, layout("t*", "⟨R⟩/R_in", {
      xaxis: { type: "log" }, yaxis: { type: "log" }, shapes }), CONFIG);
    div.dataset.traces = String(traces.length);
    div.dataset.window = win ? win.join(",") : "";
  }

  // ---- one sweep -------------------------------------------------------------------------
  /** Show the analysis of sweep ``sw`` (its public record, or null for none open). */
  async sweep(sw) {
    const box = $("an-sweep");
    if (!sw) { this.sweepKey = ""; this.clearSweep(); return; }
    const key = `${sw.id}:${sw.status}`;
    if (key === this.sweepKey) return;
    this.sweepKey = key;
    box.dataset.sweepId = sw.id;
    if (!TERMINAL.has(sw.status)) {
      this.clearSweep(sw.id, "pending", "The analysis across the sweep (τc against φ, φc, β, α per φ) appears when every point has ended.");
      return;
    }
    box.dataset.state = "loading";
    $("an-sweep-note").textContent = "Analysing…";
    let a;
    try { a = await call("GET", `/api/sweeps/${sw.id}/analysis`); } catch (err) {
      if (this.sweepKey === key) this.clearSweep(sw.id, "error", `No analysis: ${err.message}`);
      return;
    }
    if (this.sweepKey !== key) return;
    this.renderSweep(a);
  }

  clearSweep(id = "", state = "", note = "") {
    Object.assign($("an-sweep").dataset, { sweepId: id, state, phiC: "" });
    $("an-sweep-note").textContent = note;
    rows($("an-sweep-table"), []);
    if (window.Plotly) { window.Plotly.purge($("plot-an-tauc")); window.Plotly.purge($("plot-an-alpha")); }
  }

  renderSweep(a) {
    const box = $("an-sweep");
    box.dataset.state = "ready";
    const by = a.by, across = a.across || {};
    const div = across.tau_c_divergence || {};
    const r2 = div.R2 || null;
    box.dataset.phiC = r2 && r2.phi_c.value !== null ? String(r2.phi_c.value) : "";
    const entries = a.groups.map((g) => [`${by} = ${g.key}`,
      `α ${pmSeeds(g.alpha)} · τc ${pmSeeds(g.tau_c.R2, 4)} / ${pmSeeds(g.tau_c.N_half, 4)}`,
      `${g.n_runs} run(s); z below z_c in ${g.z.runs_below}`, `group-${g.key}`]);
    for (const [crit, f] of Object.entries(div)) {
      entries.push([`τc ∝ (φ − φc)^(−β), ${crit === "R2" ? "⟨R⟩/R_in = 2" : "N = N0/2"}`,
        f.phi_c.value === null ? "–" : `φc ${pm(f.phi_c, 4)}, β ${pm(f.beta)}`,
        f.reason || `${f.n_points} groups`, `fit-${crit}`]);
    }
    if (across.tau_r_collapse) {
      const col = across.tau_r_collapse, boot = col.bootstrap || {};
      const bs = boot.stderr === null || boot.stderr === undefined ? ""
        : ` (bootstrap over runs ± ${parseFloat(Number(boot.stderr).toPrecision(3))})`;
      entries.push(["τr collapse exponent a", pm(col) + bs, col.reason || "", "collapse"]);
    }
    rows($("an-sweep-table"), entries);
    $("an-sweep-note").textContent = `${a.n_runs} runs in ${a.groups.length} groups by ${by}; seeds combined as mean ± standard error.`;
    if (!window.Plotly) return;
    const num = a.groups.filter((g) => typeof g.key === "number");
    const traces = [];
    for (const [crit, name, col, sym] of [["R2", "⟨R⟩/R_in = 2", "#d62728", "square"], ["N_half", "N = N0/2", "#1f77b4", "circle"]]) {
      const gs = num.filter((g) => g.tau_c[crit].value !== null);
      traces.push({ x: gs.map((g) => g.key), y: gs.map((g) => g.tau_c[crit].value), mode: "markers",
                    name: `τc (${name})`, marker: { color: col, symbol: sym, size: 8 },
                    error_y: { type: "data", array: gs.map((g) => g.tau_c[crit].stderr || 0), visible: true } });
      const f = div[crit];
      if (f && f.phi_c.value !== null && gs.length) {
        const lo = Math.min(...gs.map((g) => g.key)), hi = Math.max(...gs.map((g) => g.key));
        const n = 60, pc = f.phi_c.value;
        const xs = Array.from({ length: n }, (_, k) => lo + (k / (n - 1)) * (hi - lo));
        traces.push({ x: xs, y: xs.map((p) => f.amplitude * (p - pc) ** (-f.beta.value)), mode: "lines",
                      name: `fit: φc ${pm(f.phi_c, 4)}, β ${pm(f.beta)}`, line: { color: col, dash: "dash" } });
      }
    }
    const tdiv = $("plot-an-tauc");
    const anyTau = traces.some((t) => t.x.length);
    window.Plotly.react(tdiv, traces, layout(by, "τc (t*)", { yaxis: { type: "log" },
      empty: anyTau ? "" : "no group reached τc (⟨R⟩/R_in = 2 or N = N0/2)" }), CONFIG);
    tdiv.dataset.traces = String(traces.length);
    const ga = num.filter((g) => g.alpha.value !== null);
    const adiv = $("plot-an-alpha");
    window.Plotly.react(adiv, [{ x: ga.map((g) => g.key), y: ga.map((g) => g.alpha.value), mode: "markers+lines",
      name: "α", marker: { size: 8 }, error_y: { type: "data", array: ga.map((g) => g.alpha.stderr || 0), visible: true } }],
    layout(by, "α", { empty: ga.length ? "" : "α not fitted in any group (see the table)" }), CONFIG);
    adiv.dataset.points = String(ga.length);
  }
}
